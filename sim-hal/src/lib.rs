//! `chiron-sim-hal`: the MuJoCo-backed simulated CENTAURO and the thesis's terrains.
//!
//! * [`config`] — the simulated robot (URDF, wheels, IMU link, collision boxes, joint
//!   damping/friction, physics options) and the robot YAML (`motor_pd`, `q_init`).
//! * [`scenario`] — terrains (flat, rough §4.2, moving blocks eq. 4.1 §4.3, step §5.4.1, ramp)
//!   and base-wrench disturbances, YAML files in `config/scenarios/` selected by name + seed.
//! * [`sim`] — the simulation core: model building (URDF via `MjSpec`, meshes stripped,
//!   `fusestatic` off, wheel cylinders, IMU site and sensors), the drive law at every 0.5 ms
//!   substep, sensor and ground-truth readout. Deterministic: same seed → same trajectory.
//! * [`backend`] — [`backend::SimRobot`], the [`chiron_hal::RobotBackend`] the shared HAL
//!   runtime drives, with optional CSV telemetry ([`telemetry`]).

pub mod backend;
pub mod config;
pub mod scenario;
pub mod sim;
pub mod telemetry;

/// The joint drive law (shared with every HAL): `tau = tau_ff + kp (q_ref − q) + kd (qd_ref − qd)`,
/// clamped to the joint's effort limit.
pub use chiron_hal::drive;

use std::path::PathBuf;

/// Errors of the simulator set-up; each names the file, link, joint or field at fault.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be read.
    #[error("cannot read {0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// A YAML file is malformed (serde_yaml's message carries line, column and field).
    #[error("{0}: {1}")]
    Yaml(PathBuf, serde_yaml::Error),
    /// A scenario name with no file.
    #[error("unknown scenario '{name}': no {name}.yaml in {dir} (known: {known:?})")]
    UnknownScenario {
        /// The requested name.
        name: String,
        /// The scenario folder searched.
        dir: PathBuf,
        /// Scenario names found there.
        known: Vec<String>,
    },
    /// The configuration does not fit the robot.
    #[error("{0}")]
    Config(String),
    /// MuJoCo refused the model.
    #[error("MuJoCo model: {0}")]
    Model(String),
}

/// The repository root, found by walking up from `start` to the folder holding `config/scenarios`.
pub fn find_repo_root(start: &std::path::Path) -> Option<PathBuf> {
    let mut dir = start.to_path_buf();
    loop {
        if dir.join("config").join("scenarios").is_dir() {
            return Some(dir);
        }
        if !dir.pop() {
            return None;
        }
    }
}
