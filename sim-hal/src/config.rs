//! Configuration of the simulated robot (YAML, serde, `deny_unknown_fields`) and of the robot's
//! own YAML (`motor_pd` gains and `q_init` homing posture, the format of CENTAURO's
//! `centauro.yaml`). Built-in defaults let the simulator run with no file at all.

// the HAL's matcher: the simulator and HAL hold read a robot file's `motor_pd` patterns alike
use chiron_hal::robot::glob_match;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::SimError;

/// Everything the simulator needs to know about the robot and the physics.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// URDF of the robot (relative paths resolve against the config file's folder, or the
    /// repository root for the built-in default).
    pub urdf: PathBuf,
    /// Optional robot YAML with `motor_pd` and `q_init` (CENTAURO's `centauro.yaml` format).
    pub robot_yaml: Option<PathBuf>,
    /// Wheel joints in leg order 1..4 (the ground truth and telemetry index legs this way).
    pub wheel_joints: Vec<String>,
    /// Wheel collision radius, m (CENTAURO: 0.124 m).
    pub wheel_radius: f64,
    /// Wheel collision width, m.
    pub wheel_width: f64,
    /// Link carrying the IMU site (accelerometer, gyro, orientation).
    pub imu_link: String,
    /// Primitive collision boxes for the body (meshes are stripped): a fall is a fall.
    pub body_boxes: Vec<BodyBox>,
    /// Viscous damping of every actuated joint, N·m·s/rad (the drive's own friction model).
    pub joint_damping: f64,
    /// Dry friction (MuJoCo `frictionloss`) of every actuated joint, N·m.
    pub joint_friction: f64,
    /// Reflected rotor inertia (MuJoCo `armature`) of every actuated joint, kg·m².
    pub joint_armature: f64,
    /// Effort limit used for a joint whose URDF gives none, N·m.
    pub default_effort_max: f64,
    /// Physics time step, s (the lab's `sim_opt.xml`: 0.5 ms).
    pub timestep_s: f64,
    /// Physics steps per control period (4 × 0.5 ms = 2 ms).
    pub substeps: u32,
    /// MuJoCo `impratio` (the lab's: 100, with the elliptic friction cone).
    pub impratio: f64,
    /// Sliding friction coefficient of wheel/ground contacts.
    pub ground_friction: f64,
    /// Clearance between the lowest wheel and the ground at spawn, m.
    pub spawn_clearance: f64,
}

/// One primitive collision box attached to a link, in the link frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyBox {
    /// Link (body) name.
    pub link: String,
    /// Half sizes (x, y, z), m.
    pub half_size: [f64; 3],
    /// Centre in the link frame, m.
    #[serde(default)]
    pub pos: [f64; 3],
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            urdf: PathBuf::from("config/robots/centauro/centauro.urdf"),
            robot_yaml: Some(PathBuf::from("config/robots/centauro/centauro.yaml")),
            wheel_joints: (1..=4).map(|i| format!("j_wheel_{i}")).collect(),
            wheel_radius: 0.124,
            wheel_width: 0.06,
            imu_link: "imu_link".into(),
            body_boxes: vec![BodyBox {
                link: "pelvis".into(),
                half_size: [0.30, 0.20, 0.10],
                pos: [0.0, 0.0, 0.05],
            }],
            joint_damping: 1.0,
            joint_friction: 0.0,
            joint_armature: 0.05,
            default_effort_max: 100.0,
            timestep_s: 0.0005,
            substeps: 4,
            impratio: 100.0,
            ground_friction: 1.0,
            spawn_clearance: 0.002,
        }
    }
}

impl SimConfig {
    /// Reads a config file; relative paths in it resolve against the file's folder.
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| SimError::Io(path.to_path_buf(), e))?;
        let mut cfg: SimConfig =
            serde_yaml::from_str(&text).map_err(|e| SimError::Yaml(path.to_path_buf(), e))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        cfg.resolve_paths(dir);
        Ok(cfg)
    }

    /// Makes relative `urdf` / `robot_yaml` paths absolute against `base`.
    pub fn resolve_paths(&mut self, base: &Path) {
        if self.urdf.is_relative() {
            self.urdf = base.join(&self.urdf);
        }
        if let Some(y) = &self.robot_yaml
            && y.is_relative()
        {
            self.robot_yaml = Some(base.join(y));
        }
    }

    /// Physics steps per control period, at least 1.
    pub fn substeps(&self) -> u32 {
        self.substeps.max(1)
    }

    /// Control period, s.
    pub fn period_s(&self) -> f64 {
        self.timestep_s * self.substeps() as f64
    }
}

/// The robot's own YAML: joint PD gains and the homing posture.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct RobotYaml {
    /// Joint-name pattern (`*` wildcard) → `[kp, kd]` (N·m/rad, N·m·s/rad).
    #[serde(default)]
    pub motor_pd: BTreeMap<String, Vec<f64>>,
    /// Joint name → homing position, rad.
    #[serde(default)]
    pub q_init: BTreeMap<String, f64>,
}

impl RobotYaml {
    /// Reads the robot YAML (unknown top-level keys are allowed: the file is shared with other tools).
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| SimError::Io(path.to_path_buf(), e))?;
        let y: RobotYaml =
            serde_yaml::from_str(&text).map_err(|e| SimError::Yaml(path.to_path_buf(), e))?;
        for (pattern, gains) in &y.motor_pd {
            if gains.len() != 2 || gains.iter().any(|g| !g.is_finite() || *g < 0.0) {
                return Err(SimError::Config(format!(
                    "{}: motor_pd.{pattern} must be [kp, kd] with finite non-negative values",
                    path.display()
                )));
            }
        }
        Ok(y)
    }

    /// `[kp, kd]` for `joint`: the most specific matching pattern (fewest wildcards, then longest).
    pub fn gains(&self, joint: &str) -> Option<(f64, f64)> {
        self.motor_pd
            .iter()
            .filter(|(p, _)| glob_match(p, joint))
            .min_by_key(|(p, _)| (p.matches('*').count(), usize::MAX - p.len()))
            .map(|(_, g)| (g[0], g[1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn most_specific_gain_wins() {
        let mut y = RobotYaml::default();
        y.motor_pd.insert("hip_*".into(), vec![1.0, 2.0]);
        y.motor_pd.insert("hip_yaw_*".into(), vec![3.0, 4.0]);
        y.motor_pd.insert("hip_yaw_1".into(), vec![5.0, 6.0]);
        assert_eq!(y.gains("hip_yaw_1"), Some((5.0, 6.0)));
        assert_eq!(y.gains("hip_yaw_2"), Some((3.0, 4.0)));
        assert_eq!(y.gains("hip_pitch_2"), Some((1.0, 2.0)));
        assert_eq!(y.gains("knee"), None);
    }
}
