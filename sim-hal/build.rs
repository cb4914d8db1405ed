//! Checks that the MuJoCo shared library is in place and bakes its folder into the rpath of every
//! binary of this crate, so `chiron-sim-hal` (and its tests and benches) run without
//! LD_LIBRARY_PATH. The folder comes from MUJOCO_DYNAMIC_LINK_DIR, which the workspace's
//! `.cargo/config.toml` points at `.deps/mujoco/lib-from-scripts-setup-mujoco.sh` (filled by `scripts/setup-mujoco.sh`).

use std::path::PathBuf;

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") else {
        panic!(
            "\n\nchiron-sim-hal: MUJOCO_DYNAMIC_LINK_DIR is not set. The workspace's .cargo/config.toml sets it to \
             .deps/mujoco/lib-from-scripts-setup-mujoco.sh; run `scripts/setup-mujoco.sh` from the repository root to fetch MuJoCo 3.17.0 there.\n\n"
        );
    };
    let dir = PathBuf::from(dir);
    let lib = dir.join("libmujoco.so");
    println!("cargo::rerun-if-changed={}", lib.display());
    if !lib.exists() {
        panic!(
            "\n\nchiron-sim-hal: the MuJoCo library {} is missing.\n\
             Run `scripts/setup-mujoco.sh` from the repository root: it fetches the PyPI wheel mujoco==3.17.0 \
             and unpacks libmujoco.so into .deps/mujoco/lib-from-scripts-setup-mujoco.sh.\n\n",
            lib.display()
        );
    }
    let abs = dir.canonicalize().unwrap_or(dir);
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", abs.display());
}
