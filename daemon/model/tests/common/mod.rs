//! Shared helpers of the integration tests: locating the robot files.
#![allow(dead_code)]

use std::path::PathBuf;

/// Walks up from the crate directory until `rel` exists (the repository root holds
/// `config/`, its parent holds `shared/`; CI clones elsewhere with `shared/` beside it).
pub fn find_up(rel: &str) -> PathBuf {
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let p = dir.join(rel);
        if p.exists() {
            return p;
        }
        assert!(
            dir.pop(),
            "{rel} not found above {}",
            env!("CARGO_MANIFEST_DIR")
        );
    }
}

/// The project's own robot.
pub fn chiron_urdf() -> PathBuf {
    find_up("config/robots/centauro/centauro.urdf")
}

/// The real CENTAURO description in `shared/reference/`.
pub fn reference_urdf() -> PathBuf {
    find_up("shared/reference/centauro/centauro.urdf")
}
