//! Paths shared by the integration tests (included with `mod common;`).
#![allow(dead_code)]

use std::path::PathBuf;

/// The project's robot URDF.
pub fn project_urdf() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/centauro/centauro.urdf"
    ))
}

/// The project's controller config folder.
pub fn controllers_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/controllers"
    ))
}

/// The read-only `shared/` folder beside the repository (walks up from the crate).
pub fn shared() -> PathBuf {
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = dir.join("shared");
        if cand.join("reference").is_dir() {
            return cand;
        }
        if !dir.pop() {
            panic!("no shared/ folder above {}", env!("CARGO_MANIFEST_DIR"));
        }
    }
}
