//! Built-in robot description, embedded at build time so every binary — the daemon and each
//! HAL — runs with no file and both sides agree on the same robot.

/// Chiron's own CENTAURO-like robot (`config/robots/centauro/centauro.urdf`).
pub const DEFAULT_URDF: &str = include_str!("../../config/robots/centauro/centauro.urdf");
/// Where [`DEFAULT_URDF`] comes from, for messages.
pub const DEFAULT_URDF_ORIGIN: &str = "<built-in config/robots/centauro/centauro.urdf>";
/// Joint gains and homing posture of the built-in robot (`config/robots/centauro/centauro.yaml`).
pub const DEFAULT_ROBOT_YAML: &str = include_str!("../../config/robots/centauro/centauro.yaml");
