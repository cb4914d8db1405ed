//! The CAN HAL configuration (`config/hal/can.yaml`): bus, timing and fault policy, and the
//! joint mapping — joint name → CANopen node id, encoder counts per rad, torque unit,
//! direction, offset and limits — checked against the robot model's joints.
//!
//! Unit conversion (per joint, `dir` = ±1):
//! `q [rad] = dir · counts / counts_per_rad + offset_rad`,
//! `qd [rad/s] = dir · counts_per_s / counts_per_rad`,
//! `tau [N·m] = dir · units · rated_torque_nm / 1000` (CiA 402 torques are in ‰ of rated).

use serde::Deserialize;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use crate::codec::MAX_NODE_ID;
use crate::transport::BusSpec;

/// The default configuration for CENTAURO, embedded so the binary runs with no file.
pub const DEFAULT_CONFIG_YAML: &str = include_str!("../../../config/hal/can.yaml");

/// Cyclic synchronous mode of operation (object 0x6060).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OperationMode {
    /// Cyclic synchronous torque (10): the HAL evaluates the joint impedance law and sends torque.
    Torque,
    /// Cyclic synchronous position (8): the drive tracks `q_ref` (plus torque offset).
    Position,
    /// Cyclic synchronous velocity (9): the drive tracks `qd_ref`.
    Velocity,
}

impl OperationMode {
    /// The CiA 402 mode number written to 0x6060.
    pub fn code(self) -> i8 {
        match self {
            OperationMode::Torque => 10,
            OperationMode::Position => 8,
            OperationMode::Velocity => 9,
        }
    }
}

/// What the HAL does with a drive in fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultResetPolicy {
    /// Only on request (`CanBackend::reset_faults`).
    Manual,
    /// Automatically, `auto_fault_reset_delay_ms` after the fault appeared.
    Auto,
}

/// One joint of the mapping, as written in the file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMapping {
    /// URDF joint name.
    pub name: String,
    /// CANopen node id of the joint's drive, 1..=127.
    pub node_id: u8,
    /// Encoder counts per joint radian (after the gearbox), > 0.
    pub counts_per_rad: f64,
    /// Joint torque, N·m, that 1000 drive torque units (‰ of rated) stand for, > 0.
    pub rated_torque_nm: f64,
    /// +1 or -1: sign between drive and URDF joint axis.
    #[serde(default = "one")]
    pub direction: i8,
    /// Joint position when the drive reads 0 counts, rad.
    #[serde(default)]
    pub offset_rad: f64,
    /// Lower position limit, rad (default: the URDF's).
    #[serde(default)]
    pub position_min: Option<f64>,
    /// Upper position limit, rad (default: the URDF's).
    #[serde(default)]
    pub position_max: Option<f64>,
    /// Velocity limit, rad/s (default: the URDF's).
    #[serde(default)]
    pub velocity_max: Option<f64>,
    /// Effort limit the HAL clamps to, N·m (default: the URDF's).
    #[serde(default)]
    pub effort_max: Option<f64>,
}

fn one() -> i8 {
    1
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    /// Bus: a SocketCAN interface name (`can0`) or `udp://127.0.0.1:PORT`.
    pub bus: String,
    /// Cyclic synchronous mode for every drive.
    #[serde(default = "default_mode")]
    pub mode: OperationMode,
    /// Consecutive cycles without a drive's TxPDOs after which the drive counts as lost (K).
    #[serde(default = "default_missed")]
    pub missed_cycles_limit: u32,
    /// Time after SYNC within which the TxPDOs must arrive to count for this cycle, µs.
    #[serde(default = "default_gather")]
    pub gather_deadline_us: u64,
    /// Time a drive may take from start of enabling to "operation enabled", ms.
    #[serde(default = "default_transition")]
    pub state_transition_timeout_ms: u64,
    /// Time a drive may take to display the mode written to 0x6060, ms.
    #[serde(default = "default_mode_switch")]
    pub mode_switch_timeout_ms: u64,
    /// Time to wait for one SDO response, ms.
    #[serde(default = "default_sdo_timeout")]
    pub sdo_timeout_ms: u64,
    /// Retries of an SDO request that timed out before the drive counts as lost.
    #[serde(default = "default_sdo_retries")]
    pub sdo_retries: u32,
    /// Heartbeat period configured into every drive (object 0x1017), ms.
    #[serde(default = "default_hb")]
    pub heartbeat_producer_ms: u16,
    /// Heartbeat consumer timeout: no heartbeat for this long → drive lost, ms.
    #[serde(default = "default_hb_timeout")]
    pub heartbeat_timeout_ms: u64,
    /// First reconnect delay after a lost bus socket, ms (doubles up to the maximum).
    #[serde(default = "default_backoff_min")]
    pub reconnect_backoff_min_ms: u64,
    /// Largest reconnect delay, ms.
    #[serde(default = "default_backoff_max")]
    pub reconnect_backoff_max_ms: u64,
    /// Fault reset policy.
    #[serde(default = "default_reset")]
    pub fault_reset: FaultResetPolicy,
    /// Delay before an automatic fault reset, ms.
    #[serde(default = "default_reset_delay")]
    pub auto_fault_reset_delay_ms: u64,
    /// Model joints the HAL does not drive (sensor mounts etc.); they are not published.
    #[serde(default)]
    pub ignore_joints: Vec<String>,
    /// The joint mapping, in the order of the published joint list.
    pub joints: Vec<JointMapping>,
}

fn default_mode() -> OperationMode {
    OperationMode::Torque
}
fn default_missed() -> u32 {
    5
}
fn default_gather() -> u64 {
    1000
}
fn default_transition() -> u64 {
    1000
}
fn default_mode_switch() -> u64 {
    2000
}
fn default_sdo_timeout() -> u64 {
    50
}
fn default_sdo_retries() -> u32 {
    3
}
fn default_hb() -> u16 {
    100
}
fn default_hb_timeout() -> u64 {
    350
}
fn default_backoff_min() -> u64 {
    10
}
fn default_backoff_max() -> u64 {
    1000
}
fn default_reset() -> FaultResetPolicy {
    FaultResetPolicy::Manual
}
fn default_reset_delay() -> u64 {
    500
}

/// A configuration error; the message names the file and the field or joint.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ConfigError {
    /// The file (or "<built-in>").
    pub file: String,
    /// What is wrong.
    pub message: String,
}

/// One joint of the robot model, as the URDF gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelJoint {
    /// Joint name.
    pub name: String,
    /// Lower limit, rad (-inf for continuous joints).
    pub position_min: f64,
    /// Upper limit, rad (+inf for continuous joints).
    pub position_max: f64,
    /// Velocity limit, rad/s.
    pub velocity_max: f64,
    /// Effort limit, N·m.
    pub effort_max: f64,
}

impl From<&chiron_ipc_types::JointInfo> for ModelJoint {
    fn from(j: &chiron_ipc_types::JointInfo) -> Self {
        ModelJoint {
            name: j.name().to_string(),
            position_min: j.position_min,
            position_max: j.position_max,
            velocity_max: j.velocity_max,
            effort_max: j.effort_max,
        }
    }
}

/// Reads the actuated (revolute, continuous, prismatic) joints of a URDF file.
pub fn model_joints_from_urdf(path: &Path) -> Result<Vec<ModelJoint>, ConfigError> {
    let robot = urdf_rs::read_file(path).map_err(|e| ConfigError {
        file: path.display().to_string(),
        message: format!("cannot read URDF: {e}"),
    })?;
    let mut out = Vec::new();
    for j in &robot.joints {
        use urdf_rs::JointType as T;
        let (lo, hi) = match j.joint_type {
            T::Revolute | T::Prismatic => (j.limit.lower, j.limit.upper),
            T::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
            _ => continue,
        };
        out.push(ModelJoint {
            name: j.name.clone(),
            position_min: lo,
            position_max: hi,
            velocity_max: j.limit.velocity,
            effort_max: j.limit.effort,
        });
    }
    Ok(out)
}

/// One joint after validation, with every limit resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedJoint {
    /// Joint name.
    pub name: String,
    /// Node id 1..=127.
    pub node_id: u8,
    /// Encoder counts per rad.
    pub counts_per_rad: f64,
    /// N·m per 1000 torque units.
    pub rated_torque_nm: f64,
    /// ±1.
    pub direction: f64,
    /// Offset, rad.
    pub offset_rad: f64,
    /// Lower limit, rad.
    pub position_min: f64,
    /// Upper limit, rad.
    pub position_max: f64,
    /// Velocity limit, rad/s.
    pub velocity_max: f64,
    /// Effort limit, N·m.
    pub effort_max: f64,
}

impl ResolvedJoint {
    /// Drive counts → joint position, rad.
    pub fn position_from_counts(&self, counts: i32) -> f64 {
        self.direction * counts as f64 / self.counts_per_rad + self.offset_rad
    }
    /// Joint position, rad → drive counts (saturated to i32).
    pub fn counts_from_position(&self, q: f64) -> i32 {
        sat_i32(((q - self.offset_rad) * self.counts_per_rad * self.direction).round())
    }
    /// Drive counts/s → joint velocity, rad/s.
    pub fn velocity_from_counts(&self, counts_per_s: i32) -> f64 {
        self.direction * counts_per_s as f64 / self.counts_per_rad
    }
    /// Joint velocity, rad/s → counts/s (saturated).
    pub fn counts_from_velocity(&self, qd: f64) -> i32 {
        sat_i32((qd * self.counts_per_rad * self.direction).round())
    }
    /// Drive torque units (‰ rated) → joint torque, N·m.
    pub fn torque_from_units(&self, units: i16) -> f64 {
        self.direction * units as f64 * self.rated_torque_nm / 1000.0
    }
    /// Joint torque, N·m → drive torque units (saturated to i16).
    pub fn units_from_torque(&self, tau: f64) -> i16 {
        let u = (tau * 1000.0 / self.rated_torque_nm * self.direction).round();
        if u.is_nan() {
            0
        } else {
            u.clamp(i16::MIN as f64, i16::MAX as f64) as i16
        }
    }
}

fn sat_i32(v: f64) -> i32 {
    if v.is_nan() {
        0
    } else {
        v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }
}

impl CanConfig {
    /// Parses YAML text; `file` names the source in errors.
    pub fn from_yaml(text: &str, file: &str) -> Result<Self, ConfigError> {
        serde_yaml::from_str(text).map_err(|e| ConfigError {
            file: file.to_string(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.display().to_string(),
            message: format!("cannot read: {e}"),
        })?;
        Self::from_yaml(&text, &path.display().to_string())
    }

    /// The built-in CENTAURO configuration.
    pub fn builtin() -> Self {
        Self::from_yaml(DEFAULT_CONFIG_YAML, "<built-in config/hal/can.yaml>")
            .expect("the embedded config parses (tested)")
    }

    /// Checks the mapping (ids, duplicates, units, timing) and, when `model` is given, that
    /// every model joint is mapped or ignored and every mapped joint exists in the model;
    /// limits missing in the file are taken from the model. `file` names the source in errors.
    pub fn resolve(
        &self,
        model: Option<&[ModelJoint]>,
        file: &str,
    ) -> Result<Vec<ResolvedJoint>, ConfigError> {
        let err = |message: String| ConfigError {
            file: file.to_string(),
            message,
        };
        BusSpec::parse(&self.bus).map_err(|e| err(format!("field `bus`: {e}")))?;
        if self.missed_cycles_limit == 0 {
            return Err(err("field `missed_cycles_limit`: must be at least 1".into()));
        }
        if self.joints.is_empty() {
            return Err(err("field `joints`: no joint mapped".into()));
        }
        if self.joints.len() > chiron_ipc_types::MAX_JOINTS {
            return Err(err(format!(
                "field `joints`: {} joints, at most {}",
                self.joints.len(),
                chiron_ipc_types::MAX_JOINTS
            )));
        }
        let model_by_name: HashMap<&str, &ModelJoint> = model
            .unwrap_or(&[])
            .iter()
            .map(|j| (j.name.as_str(), j))
            .collect();
        let mut ids: HashMap<u8, &str> = HashMap::new();
        let mut names: HashSet<&str> = HashSet::new();
        let mut out = Vec::with_capacity(self.joints.len());
        for (i, j) in self.joints.iter().enumerate() {
            let at = format!("joints[{i}] (`{}`)", j.name);
            if j.node_id == 0 || j.node_id > MAX_NODE_ID {
                return Err(err(format!("{at}: node_id {} outside 1..=127", j.node_id)));
            }
            if let Some(other) = ids.insert(j.node_id, &j.name) {
                return Err(err(format!(
                    "{at}: node_id {} already used by joint `{other}`",
                    j.node_id
                )));
            }
            if !names.insert(&j.name) {
                return Err(err(format!("{at}: joint mapped twice")));
            }
            if !(j.counts_per_rad.is_finite() && j.counts_per_rad > 0.0) {
                return Err(err(format!("{at}: counts_per_rad must be > 0")));
            }
            if !(j.rated_torque_nm.is_finite() && j.rated_torque_nm > 0.0) {
                return Err(err(format!("{at}: rated_torque_nm must be > 0")));
            }
            if j.direction != 1 && j.direction != -1 {
                return Err(err(format!(
                    "{at}: direction must be 1 or -1, not {}",
                    j.direction
                )));
            }
            if chiron_ipc_types::JointInfo::new(&j.name, 0.0, 0.0, 0.0, 0.0).is_none() {
                return Err(err(format!(
                    "{at}: name longer than {} bytes",
                    chiron_ipc_types::JOINT_NAME_LEN
                )));
            }
            let m = model_by_name.get(j.name.as_str());
            if model.is_some() && m.is_none() {
                return Err(err(format!("{at}: no such joint in the robot model")));
            }
            let pick = |v: Option<f64>,
                        from_model: Option<f64>,
                        field: &str|
             -> Result<f64, ConfigError> {
                v.or(from_model).ok_or_else(|| {
                    err(format!(
                        "{at}: `{field}` not given and no robot model to take it from"
                    ))
                })
            };
            let r = ResolvedJoint {
                name: j.name.clone(),
                node_id: j.node_id,
                counts_per_rad: j.counts_per_rad,
                rated_torque_nm: j.rated_torque_nm,
                direction: j.direction as f64,
                offset_rad: j.offset_rad,
                position_min: pick(j.position_min, m.map(|m| m.position_min), "position_min")?,
                position_max: pick(j.position_max, m.map(|m| m.position_max), "position_max")?,
                velocity_max: pick(j.velocity_max, m.map(|m| m.velocity_max), "velocity_max")?,
                effort_max: pick(j.effort_max, m.map(|m| m.effort_max), "effort_max")?,
            };
            if r.position_min.is_nan() || r.position_max.is_nan() || r.position_min > r.position_max
            {
                return Err(err(format!("{at}: position_min > position_max")));
            }
            let limits_ok = r.effort_max.is_finite() && r.effort_max > 0.0 && r.velocity_max > 0.0;
            if !limits_ok {
                return Err(err(format!(
                    "{at}: effort_max and velocity_max must be > 0"
                )));
            }
            if r.effort_max * 1000.0 / r.rated_torque_nm > i16::MAX as f64 {
                return Err(err(format!(
                    "{at}: effort_max does not fit the drive's torque range (32.767 × rated)"
                )));
            }
            out.push(r);
        }
        if let Some(model) = model {
            let ignored: HashSet<&str> = self.ignore_joints.iter().map(String::as_str).collect();
            let unmapped: Vec<&str> = model
                .iter()
                .map(|j| j.name.as_str())
                .filter(|n| !names.contains(n) && !ignored.contains(n))
                .collect();
            if !unmapped.is_empty() {
                return Err(err(format!(
                    "model joints not mapped to a drive (map them or list them in `ignore_joints`): {}",
                    unmapped.join(", ")
                )));
            }
            for n in &self.ignore_joints {
                if !model_by_name.contains_key(n.as_str()) {
                    return Err(err(format!(
                        "field `ignore_joints`: `{n}` is not a joint of the robot model"
                    )));
                }
            }
        }
        Ok(out)
    }
}

/// Walks up from `start` to find the directory holding `shared/` (the reference material
/// lives beside the repository); used by tests and by the binaries' defaults.
pub fn find_upwards(start: &Path, rel: &str) -> Option<PathBuf> {
    let mut dir = Some(start);
    while let Some(d) = dir {
        let p = d.join(rel);
        if p.exists() {
            return Some(p);
        }
        dir = d.parent();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference_urdf() -> PathBuf {
        let here = Path::new(env!("CARGO_MANIFEST_DIR"));
        find_upwards(here, "config/robots/centauro/centauro.urdf")
            .or_else(|| find_upwards(here, "shared/reference/centauro/centauro.urdf"))
            .expect("a CENTAURO URDF beside the repository")
    }

    fn tiny(extra: &str) -> String {
        format!(
            "bus: udp://127.0.0.1:1\njoints:\n  - {{ name: a, node_id: 1, counts_per_rad: 1000, rated_torque_nm: 10, effort_max: 20, \
             velocity_max: 1, position_min: -1, position_max: 1 }}\n{extra}"
        )
    }

    #[test]
    fn builtin_config_maps_every_joint_of_the_centauro_model() {
        let model = model_joints_from_urdf(&reference_urdf()).unwrap();
        let cfg = CanConfig::builtin();
        let joints = cfg.resolve(Some(&model), "builtin").unwrap();
        assert!(joints.len() >= 37, "{} joints", joints.len());
        for name in [
            "hip_yaw_1",
            "knee_pitch_4",
            "j_wheel_2",
            "torso_yaw",
            "j_arm2_6",
        ] {
            assert!(joints.iter().any(|j| j.name == name), "{name}");
        }
        let knee = joints.iter().find(|j| j.name == "knee_pitch_1").unwrap();
        let m = model.iter().find(|j| j.name == "knee_pitch_1").unwrap();
        assert_eq!(knee.effort_max, m.effort_max);
        assert!(
            joints
                .iter()
                .find(|j| j.name == "j_wheel_1")
                .unwrap()
                .position_max
                .is_infinite()
        );
    }

    #[test]
    fn duplicated_and_invalid_ids_are_named() {
        let text = tiny(
            "  - { name: b, node_id: 1, counts_per_rad: 1000, rated_torque_nm: 10, effort_max: 1, velocity_max: 1, position_min: 0, position_max: 1 }",
        );
        let e = CanConfig::from_yaml(&text, "x.yaml")
            .unwrap()
            .resolve(None, "x.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x.yaml") && e.contains("`b`") && e.contains("already used by joint `a`"),
            "{e}"
        );
        let text = tiny(
            "  - { name: b, node_id: 128, counts_per_rad: 1000, rated_torque_nm: 10, effort_max: 1, velocity_max: 1, position_min: 0, position_max: 1 }",
        );
        let e = CanConfig::from_yaml(&text, "x.yaml")
            .unwrap()
            .resolve(None, "x.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("node_id 128"), "{e}");
        let text = tiny(
            "  - { name: a, node_id: 2, counts_per_rad: 1000, rated_torque_nm: 10, effort_max: 1, velocity_max: 1, position_min: 0, position_max: 1 }",
        );
        let e = CanConfig::from_yaml(&text, "x.yaml")
            .unwrap()
            .resolve(None, "x.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("mapped twice"), "{e}");
    }

    #[test]
    fn unknown_fields_and_bad_values_are_named() {
        let e = CanConfig::from_yaml(&tiny("bogus: 3\n"), "y.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("y.yaml") && e.contains("bogus"), "{e}");
        let text = tiny("").replace("counts_per_rad: 1000", "counts_per_rad: -5");
        let e = CanConfig::from_yaml(&text, "y.yaml")
            .unwrap()
            .resolve(None, "y.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("counts_per_rad"), "{e}");
        let text = tiny("").replace("udp://127.0.0.1:1", "tcp://x");
        let e = CanConfig::from_yaml(&text, "y.yaml")
            .unwrap()
            .resolve(None, "y.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bus"), "{e}");
    }

    #[test]
    fn unmapped_and_unknown_model_joints_are_named() {
        let model = vec![
            ModelJoint {
                name: "a".into(),
                position_min: -1.0,
                position_max: 1.0,
                velocity_max: 1.0,
                effort_max: 5.0,
            },
            ModelJoint {
                name: "c".into(),
                position_min: -1.0,
                position_max: 1.0,
                velocity_max: 1.0,
                effort_max: 5.0,
            },
        ];
        let cfg = CanConfig::from_yaml(&tiny(""), "z.yaml").unwrap();
        let e = cfg.resolve(Some(&model), "z.yaml").unwrap_err().to_string();
        assert!(e.contains("not mapped") && e.contains('c'), "{e}");
        let cfg = CanConfig::from_yaml(&tiny("ignore_joints: [c]\n"), "z.yaml").unwrap();
        assert_eq!(cfg.resolve(Some(&model), "z.yaml").unwrap().len(), 1);
        let only_c = &model[1..];
        let e = cfg.resolve(Some(only_c), "z.yaml").unwrap_err().to_string();
        assert!(e.contains("`a`") && e.contains("no such joint"), "{e}");
    }

    #[test]
    fn unit_conversions_invert_each_other() {
        let cfg = CanConfig::from_yaml(&tiny(""), "t").unwrap();
        let mut j = cfg.resolve(None, "t").unwrap().remove(0);
        j.direction = -1.0;
        j.offset_rad = 0.25;
        let c = j.counts_from_position(0.75);
        assert_eq!(c, -500);
        assert!((j.position_from_counts(c) - 0.75).abs() < 1e-12);
        assert_eq!(j.units_from_torque(2.5), -250);
        assert!((j.torque_from_units(-250) - 2.5).abs() < 1e-12);
        assert_eq!(j.units_from_torque(1e9), i16::MIN);
        assert_eq!(j.units_from_torque(f64::NAN), 0);
        assert_eq!(j.counts_from_velocity(2.0), -2000);
        assert!((j.velocity_from_counts(-2000) - 2.0).abs() < 1e-12);
    }
}
