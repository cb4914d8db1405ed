//! Robot model: floating-base rigid-body dynamics from URDF.
//!
//! Every controller of the thesis needs, each cycle, the mass matrix `M(q)`, the bias forces
//! `h = C(q, q̇) q̇ + g(q)`, the gravity forces `g(q)`, frame poses, world-aligned and
//! relative (base → contact) Jacobians, `J̇ q̇` and the centre of mass. This crate computes
//! them with Pinocchio's split: an immutable [`Model`] built once from a URDF, and a
//! [`Data`] workspace allocated once and updated each cycle without allocating.
//!
//! ```no_run
//! use chiron_model::{Data, LoadOptions, Model};
//! let model = Model::from_urdf_file("config/robots/centauro/centauro.urdf", &LoadOptions::default())?;
//! let mut data = Data::new(&model);                  // allocates, once
//! let mut jac = Data::new_jacobian(&model);          // 6×nv, once
//! let (base, contact) = (model.frame_id("base_link").unwrap(), model.frame_id("contact_1").unwrap());
//! let q = model.neutral_configuration();
//! let v = nalgebra::DVector::zeros(model.nv());
//! data.update(&model, q.as_slice(), v.as_slice())?;  // FK + CRBA + RNEA + LTDL: no allocation
//! let m = data.mass_matrix();                        // M(q)
//! data.relative_jacobian(&model, base, contact, &mut jac); // leg Jacobian in the base frame
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Conventions
//!
//! * **World frame**: z up; gravity `(0, 0, −9.81)` m/s² unless [`LoadOptions::gravity`]
//!   says otherwise.
//! * **Configuration `q`** (length [`Model::nq`]), floating base:
//!   `[base position in world (3, m), base orientation quaternion x, y, z, w (4), joints]`,
//!   one coordinate per joint (rad or m; continuous joints too). The quaternion is
//!   normalised on use. The base pose is that of the base link: the child of the URDF's
//!   `world → base` floating joint (for CENTAURO, `base_link`), or the root link when the URDF
//!   has no floating joint. With [`BaseKind::Fixed`] there are no base coordinates and
//!   the base stays where the URDF puts it (a floating root joint is then welded at its
//!   origin).
//! * **Velocity `v`** (length [`Model::nv`]): `[base linear velocity (3, m/s), base angular
//!   velocity (3, rad/s), joint velocities]`, the base twist expressed **in the base frame**
//!   (Pinocchio's free-flyer convention: an IMU's gyro reading is the angular part).
//!   [`Model::v_names`] names each entry; it is the order of every vector and matrix here.
//! * **Joint order** is model order: a depth-first walk of the URDF tree from the base, a
//!   link's children in the order their joints appear in the file. Look joints up by name
//!   ([`Model::joint_index`]); never assume the file order.
//! * **Frames** are the URDF links, including links welded by fixed joints (their inertia is
//!   merged into the moving body they belong to, their frame stays addressable:
//!   `contact_1`, `imu_link`). Look them up with [`Model::frame_id`].
//! * **Jacobians** are 6×nv, linear rows first. Frame Jacobians are *world-aligned*: the
//!   linear velocity of the frame origin and the angular velocity, both in world axes.
//!   Relative Jacobians (frame b w.r.t. frame a) are expressed in frame a.
//! * **`J̇ q̇`** is the *classical* acceleration of the frame origin at zero joint
//!   acceleration (it includes `ω × ṗ`), world-aligned, linear first.
//! * **Base forces**: the base entries of `M q̈ + h` are the wrench on the base expressed in
//!   the base frame (force first).
//!
//! # Verification
//!
//! `tests/pinocchio_agreement.rs` checks M, h, g, RNEA torques, COM and its Jacobian,
//! kinetic energy, frame poses, Jacobians, twists and `J̇q̇` to 1e-9 against fixtures that
//! `tools/pinocchio_fixture.py` writes with Pinocchio (`pip install pin`; rerun it after
//! changing `config/robots/centauro/`). `tests/properties.rs` holds the proptest
//! properties, `tests/no_alloc.rs` proves the per-cycle path allocation-free, and
//! `benches/model.rs` times the full update (`cargo bench -p chiron-model`).
//!
//! Mesh files are never opened; mimic tags are ignored (mimic joints are independent).
//! Massless links are fine (their inertia tensor, if any, is ignored); a link with mass must
//! have a physically valid inertia.

// Index loops mirror the equations (rows, DOFs, bodies) and are kept on purpose.
#![allow(clippy::needless_range_loop)]
#![warn(missing_docs)]

mod chain;
mod data;
mod error;
mod inspect;
mod load;
mod model;
mod spatial;

pub use chain::FrameChain;
pub use data::{Data, FrameMotion, UpdateError};
pub use error::{FactorizationError, InspectError, ModelError, ModelErrorKind, StateError};
pub use inspect::{
    BenchSummary, FullUpdate, NamedJointState, NamedState, bench_full_update, inspect_json,
    inspect_model_json, random_state, summarize_us,
};
pub use model::{
    BASE_V_NAMES, BaseKind, Frame, FrameId, Joint, JointKind, LoadOptions, Model, STANDARD_GRAVITY,
};
pub use spatial::{Se3, skew};

// Re-exported so that users name the same nalgebra version as this crate.
pub use nalgebra;
