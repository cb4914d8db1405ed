//! The daemon's view of its robot: the actuated joints of the URDF (names, limits, in model
//! order), their joint-impedance gains (`motor_pd`) and the homing posture (`q_init`) from the
//! CENTAURO-shaped robot YAML — and the mapping between model order and a HAL's joint order.

use crate::config::{ConfigError, DaemonConfig};
use chiron_ipc_types::defaults::{DEFAULT_ROBOT_YAML, DEFAULT_URDF, DEFAULT_URDF_ORIGIN};
use chiron_ipc_types::{JointInfo, JointList, MAX_JOINTS};

/// Joints, gains and homing posture of the robot the daemon controls.
#[derive(Debug, Clone)]
pub struct RobotDescription {
    /// The rigid-body model (floating base).
    pub model: chiron_model::Model,
    /// URDF text.
    pub urdf: String,
    /// Where it came from.
    pub urdf_origin: String,
    /// Actuated joints in model order.
    pub joints: Vec<JointInfo>,
    /// Joint-impedance gains per joint (kp N·m/rad, kd N·m·s/rad); joints without an entry get
    /// (0, 0) and are reported by [`RobotDescription::joints_without_gains`].
    pub gains: Vec<(f64, f64)>,
    /// Homing position per joint, rad; `None` where the YAML has none (homing holds it).
    pub homing: Vec<Option<f64>>,
    /// What an operator may request (`operator_bounds:` of the robot YAML; defaults where
    /// the file has none).
    pub operator_bounds: chiron_control::config::OperatorBounds,
}

impl RobotDescription {
    /// Loads the URDF and the robot YAML named by `cfg` (built-in defaults where omitted).
    pub fn load(cfg: &DaemonConfig) -> Result<Self, ConfigError> {
        let (urdf, origin) = match &cfg.robot.urdf_path {
            Some(p) => (
                std::fs::read_to_string(p)
                    .map_err(|e| cfg.error("robot.urdf_path", format!("{}: {e}", p.display())))?,
                p.display().to_string(),
            ),
            None => (DEFAULT_URDF.to_string(), DEFAULT_URDF_ORIGIN.to_string()),
        };
        let model = chiron_model::Model::from_urdf_str(
            &urdf,
            &origin,
            &chiron_model::LoadOptions::default(),
        )
        .map_err(|e| cfg.error("robot.urdf_path", e.to_string()))?;
        let joints = model_joints(&model).map_err(|m| cfg.error("robot.urdf_path", m))?;
        let (yaml, yaml_origin) = match &cfg.robot.robot_config_path {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|e| {
                    cfg.error("robot.robot_config_path", format!("{}: {e}", p.display()))
                })?,
                p.display().to_string(),
            ),
            None => (
                DEFAULT_ROBOT_YAML.to_string(),
                "<built-in config/robots/centauro/centauro.yaml>".to_string(),
            ),
        };
        let (gains, homing) = parse_robot_yaml(&yaml, &yaml_origin, &joints)?;
        let operator_bounds = chiron_control::config::OperatorBounds::from_robot_yaml(
            &yaml,
            std::path::Path::new(&yaml_origin),
        )?;
        Ok(RobotDescription {
            model,
            urdf,
            urdf_origin: origin,
            joints,
            gains,
            homing,
            operator_bounds,
        })
    }

    /// Joint names, model order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.joints.iter().map(|j| j.name())
    }

    /// Index of a joint by name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name() == name)
    }

    /// Joints that have no `motor_pd` entry.
    pub fn joints_without_gains(&self) -> Vec<&str> {
        self.joints
            .iter()
            .zip(&self.gains)
            .filter(|(_, g)| **g == (0.0, 0.0))
            .map(|(j, _)| j.name())
            .collect()
    }
}

/// The model's actuated joints in model (velocity) order, as the joint list entries the HAL's
/// must match. Model joint `m` has velocity index `6 + m`.
pub fn model_joints(model: &chiron_model::Model) -> Result<Vec<JointInfo>, String> {
    let mut joints: Vec<&chiron_model::Joint> = model.joints().iter().collect();
    joints.sort_by_key(|j| j.idx_v);
    if joints.len() > MAX_JOINTS {
        return Err(format!(
            "{} actuated joints; the message format carries at most {MAX_JOINTS}",
            joints.len()
        ));
    }
    joints
        .iter()
        .enumerate()
        .map(|(m, j)| {
            if j.idx_v != 6 + m {
                return Err(format!(
                    "joint '{}' has velocity index {}, expected {}",
                    j.name,
                    j.idx_v,
                    6 + m
                ));
            }
            let vel = if j.velocity > 0.0 {
                j.velocity
            } else {
                f64::INFINITY
            };
            JointInfo::new(&j.name, j.lower, j.upper, vel, j.effort).ok_or_else(|| {
                format!("joint name '{}' is too long for the message format", j.name)
            })
        })
        .collect()
}

fn yaml_err(origin: &str, field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::at(origin, 0, field, message)
}

/// Per joint: (kp N·m/rad, kd N·m·s/rad) gains and the homing position (rad), if any.
pub type GainsAndHoming = (Vec<(f64, f64)>, Vec<Option<f64>>);

/// Parses `motor_pd` (glob → [kp, kd]) and `q_init` (name → rad) for `joints`.
pub fn parse_robot_yaml(
    text: &str,
    origin: &str,
    joints: &[JointInfo],
) -> Result<GainsAndHoming, ConfigError> {
    let doc: serde_yaml::Value =
        serde_yaml::from_str(text).map_err(|e| ConfigError::yaml(origin, "(document)", &e))?;
    let mut rows = Vec::new();
    if let Some(map) = doc.get("motor_pd").and_then(|v| v.as_mapping()) {
        for (k, v) in map {
            let key = k.as_str().ok_or_else(|| {
                yaml_err(origin, "motor_pd", "keys must be joint names or patterns")
            })?;
            let pair = v
                .as_sequence()
                .filter(|s| s.len() == 2)
                .ok_or_else(|| yaml_err(origin, &format!("motor_pd.{key}"), "expected [kp, kd]"))?;
            let kp = pair[0].as_f64().ok_or_else(|| {
                yaml_err(origin, &format!("motor_pd.{key}"), "kp must be a number")
            })?;
            let kd = pair[1].as_f64().ok_or_else(|| {
                yaml_err(origin, &format!("motor_pd.{key}"), "kd must be a number")
            })?;
            rows.push((key.to_string(), kp, kd));
        }
    }
    let mut patterns = Vec::with_capacity(rows.len());
    for (key, kp, kd) in rows {
        let pattern = glob::Pattern::new(&key).map_err(|e| {
            yaml_err(
                origin,
                &format!("motor_pd.{key}"),
                format!("bad pattern: {e}"),
            )
        })?;
        if !(kp.is_finite() && kp >= 0.0 && kd.is_finite() && kd >= 0.0) {
            return Err(yaml_err(
                origin,
                &format!("motor_pd.{key}"),
                "gains must be finite and >= 0",
            ));
        }
        patterns.push((key, pattern, kp, kd));
    }
    // An exact name wins over patterns; otherwise the first matching pattern in file order.
    let gains = joints
        .iter()
        .map(|j| {
            patterns
                .iter()
                .find(|(k, ..)| k == j.name())
                .or_else(|| patterns.iter().find(|(_, p, ..)| p.matches(j.name())))
                .map(|&(_, _, kp, kd)| (kp, kd))
                .unwrap_or((0.0, 0.0))
        })
        .collect();
    let mut homing = vec![None; joints.len()];
    if let Some(map) = doc.get("q_init").and_then(|v| v.as_mapping()) {
        for (k, v) in map {
            let name = k
                .as_str()
                .ok_or_else(|| yaml_err(origin, "q_init", "keys must be joint names"))?;
            let q = v.as_f64().filter(|q| q.is_finite()).ok_or_else(|| {
                yaml_err(
                    origin,
                    &format!("q_init.{name}"),
                    "must be a finite number (rad)",
                )
            })?;
            match joints.iter().position(|j| j.name() == name) {
                Some(i) => {
                    homing[i] = Some(q.clamp(joints[i].position_min, joints[i].position_max))
                }
                None => {
                    return Err(yaml_err(
                        origin,
                        &format!("q_init.{name}"),
                        "no such joint in the URDF",
                    ));
                }
            }
        }
    }
    Ok((gains, homing))
}

/// Index maps between model order and a HAL's joint order, fixed-size (built without
/// allocation when a new HAL epoch appears).
#[derive(Debug, Clone, Copy)]
pub struct JointMap {
    /// For each model joint, its index in the HAL's samples.
    pub model_to_hal: [u16; MAX_JOINTS],
    /// Number of joints (model = HAL).
    pub count: usize,
    /// HAL epoch this map belongs to.
    pub epoch: u64,
}

/// Why a HAL's joints do not fit the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapError {
    /// The HAL has a joint the model lacks (index into the HAL list).
    UnknownHalJoint(usize),
    /// A model joint the HAL does not have (model index).
    MissingJoint(usize),
}

impl JointMap {
    /// Maps `list` onto `robot` by name. No allocation.
    pub fn build(robot: &RobotDescription, list: &JointList) -> Result<JointMap, MapError> {
        let hal = list.joints();
        let mut map = JointMap {
            model_to_hal: [0; MAX_JOINTS],
            count: robot.joints.len(),
            epoch: list.hal_epoch,
        };
        for (h, hj) in hal.iter().enumerate() {
            if !robot.joints.iter().any(|mj| mj.name() == hj.name()) {
                return Err(MapError::UnknownHalJoint(h));
            }
        }
        for (m, mj) in robot.joints.iter().enumerate() {
            match hal.iter().position(|hj| hj.name() == mj.name()) {
                Some(h) => map.model_to_hal[m] = h as u16,
                None => return Err(MapError::MissingJoint(m)),
            }
        }
        Ok(map)
    }
}

impl MapError {
    /// The code the RT thread publishes in [`crate::shared::Shared::map_error`] (a lock-free
    /// `u64`; 0 = no error): the kind in the high 32 bits (1 unknown HAL joint, 2 missing joint),
    /// the joint index in the low 32. Read back with [`MapError::from_code`].
    pub fn code(self) -> u64 {
        match self {
            MapError::UnknownHalJoint(i) => (1u64 << 32) | (i as u64 & 0xffff_ffff),
            MapError::MissingJoint(i) => (2u64 << 32) | (i as u64 & 0xffff_ffff),
        }
    }

    /// The error a [`MapError::code`] stands for; `None` for 0 (no error) or an unknown kind.
    pub fn from_code(code: u64) -> Option<MapError> {
        let idx = (code & 0xffff_ffff) as usize;
        match code >> 32 {
            1 => Some(MapError::UnknownHalJoint(idx)),
            2 => Some(MapError::MissingJoint(idx)),
            _ => None,
        }
    }

    /// Human-readable message naming the joint (non-RT use).
    pub fn describe(&self, robot: &RobotDescription, list: &JointList) -> String {
        match *self {
            MapError::UnknownHalJoint(h) => format!(
                "the HAL ({}) publishes joint '{}', which the model ({}) does not have",
                list.hal_kind(),
                list.joints()[h].name(),
                robot.urdf_origin
            ),
            MapError::MissingJoint(m) => format!(
                "the model ({}) has joint '{}', which the HAL ({}) does not publish",
                robot.urdf_origin,
                robot.joints[m].name(),
                list.hal_kind()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::Zeroed;

    #[test]
    fn map_error_codes_round_trip() {
        for e in [
            MapError::UnknownHalJoint(0),
            MapError::UnknownHalJoint(38),
            MapError::MissingJoint(0),
            MapError::MissingJoint(63),
        ] {
            assert_ne!(e.code(), 0);
            assert_eq!(MapError::from_code(e.code()), Some(e));
        }
        assert_eq!(MapError::from_code(0), None);
        assert_eq!(MapError::from_code(3 << 32), None);
    }

    #[test]
    fn built_in_robot_has_gains_and_homing_for_the_legs() {
        let r = RobotDescription::load(&DaemonConfig::default()).unwrap();
        let hip = r.index_of("hip_pitch_1").unwrap();
        assert_eq!(r.gains[hip], (3000.0, 30.0));
        assert!(r.homing[hip].is_some());
        assert!(
            r.joints_without_gains().is_empty(),
            "{:?}",
            r.joints_without_gains()
        );
    }

    #[test]
    fn joint_map_names_the_mismatch() {
        let r = RobotDescription::load(&DaemonConfig::default()).unwrap();
        let mut list = JointList::zeroed();
        let n = r.joints.len();
        list.joint_count = n as u32;
        for (i, j) in r.joints.iter().rev().enumerate() {
            list.joints[i] = *j;
        }
        let map = JointMap::build(&r, &list).unwrap();
        assert_eq!(map.model_to_hal[0] as usize, n - 1);
        list.joints[0] = JointInfo::new("mystery_joint", 0.0, 1.0, 1.0, 1.0).unwrap();
        let e = JointMap::build(&r, &list).unwrap_err();
        assert!(e.describe(&r, &list).contains("mystery_joint"));
        list.joint_count = (n - 1) as u32;
        list.joints[0] = r.joints[n - 1];
        let e = JointMap::build(&r, &list).unwrap_err();
        assert!(matches!(e, MapError::MissingJoint(_)), "{e:?}");
    }

    #[test]
    fn q_init_for_an_unknown_joint_is_an_error() {
        let r = RobotDescription::load(&DaemonConfig::default()).unwrap();
        let e = parse_robot_yaml("q_init:\n  no_such: 0.1\n", "r.yaml", &r.joints).unwrap_err();
        assert_eq!(e.field, "q_init.no_such");
    }
}
