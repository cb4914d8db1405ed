//! The demo: §4.2's rough-field crossing with the default low stiffness (Table 4.1) against
//! the rigid baseline, and §4.2's claims on those two.

use super::Info;
use super::rough_terrain::Field;
use crate::experiment::Stiffness;

/// The demo (`scripts/demo`).
pub static DEMO: Field = Field {
    info: Info {
        name: "demo",
        thesis: "§4.2, Fig. 4.4-4.5",
        description: "Rough-terrain crossing: default low stiffness (Table 4.1) against the rigid baseline",
    },
    sets: &[Stiffness::Low],
};
