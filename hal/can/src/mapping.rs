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

/// How errors name the built-in mapping [`DEFAULT_CONFIG_YAML`].
const BUILTIN_CONFIG_NAME: &str = "<built-in config/hal/can.yaml>";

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
    /// Name of the bus (in `buses`) the drive is on; may be left out when there is one bus.
    #[serde(default)]
    pub bus: Option<String>,
}

/// The flags that choose the mapping, shared by `chiron-can-hal` and `chiron-virtual-drives`
/// (`#[command(flatten)]`) so that both read the same file the same way.
#[derive(Debug, Clone, clap::Args)]
pub struct MappingArgs {
    /// HAL configuration and joint mapping (default: the built-in config/hal/can.yaml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Bus interface, overriding the file's: a SocketCAN interface (can0) or
    /// udp://127.0.0.1:PORT; repeat it for each bus of a multi-bus mapping, in order, or give
    /// NAME=INTERFACE.
    #[arg(long)]
    pub bus: Vec<String>,
}

impl MappingArgs {
    /// The mapping `--config` names (the built-in one without it) with the `--bus` overrides
    /// applied ([`CanConfig::set_interfaces`]), and the name errors give it (the path, or the
    /// built-in file's name).
    pub fn load(&self) -> anyhow::Result<(CanConfig, String)> {
        let (mut config, origin) = match &self.config {
            Some(p) => (CanConfig::from_file(p)?, p.display().to_string()),
            None => (CanConfig::builtin(), BUILTIN_CONFIG_NAME.to_string()),
        };
        config
            .set_interfaces(&self.bus)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok((config, origin))
    }
}

/// One CAN bus of the HAL: its own bus thread, its own SYNC.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// Name the joints refer to (`bus:` of a joint) and errors use.
    pub name: String,
    /// A SocketCAN interface (`can0`) or `udp://127.0.0.1:PORT`.
    pub interface: String,
    /// Bit rate, bit/s (classic CAN: at most 1 000 000); the bandwidth check uses it.
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// CPU core the bus thread is pinned to (default: not pinned).
    #[serde(default)]
    pub core: Option<usize>,
}

fn default_bitrate() -> u32 {
    1_000_000
}

/// A CAN IMU node and its (vendor) PDO layout: three synchronous TxPDOs sent after each SYNC,
/// all little endian, values in the IMU link's frame:
/// TxPDO1 (0x180+n, 8 bytes) orientation x, y, z, w as i16 × `quaternion_lsb`;
/// TxPDO2 (0x280+n, 6 bytes) angular velocity x, y, z as i16 × `gyro_lsb_rad_s`;
/// TxPDO3 (0x380+n, 6 bytes) linear acceleration x, y, z as i16 × `accel_lsb_m_s2`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// Bus name (may be left out when there is one bus).
    #[serde(default)]
    pub bus: Option<String>,
    /// CANopen node id, 1..=127, not used by a drive.
    pub node_id: u8,
    /// Quaternion component per LSB (default 1/32767).
    #[serde(default = "default_quat_lsb")]
    pub quaternion_lsb: f64,
    /// Angular velocity per LSB, rad/s (default 0.001).
    #[serde(default = "default_gyro_lsb")]
    pub gyro_lsb_rad_s: f64,
    /// Linear acceleration per LSB, m/s² (default 0.001).
    #[serde(default = "default_accel_lsb")]
    pub accel_lsb_m_s2: f64,
}

fn default_quat_lsb() -> f64 {
    1.0 / 32767.0
}
fn default_gyro_lsb() -> f64 {
    0.001
}
fn default_accel_lsb() -> f64 {
    0.001
}

/// The IMU after validation: which bus (index into [`CanConfig::bus_list`]) and its layout.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedImu {
    /// Bus index.
    pub bus: usize,
    /// Node id.
    pub node_id: u8,
    /// Quaternion component per LSB.
    pub quaternion_lsb: f64,
    /// rad/s per LSB.
    pub gyro_lsb_rad_s: f64,
    /// m/s² per LSB.
    pub accel_lsb_m_s2: f64,
}

fn one() -> i8 {
    1
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    /// The single bus of a one-bus mapping: a SocketCAN interface name (`can0`) or
    /// `udp://127.0.0.1:PORT` (1 Mbit/s assumed). Leave empty when `buses` is given.
    #[serde(default)]
    pub bus: String,
    /// The buses of a multi-bus mapping (each joint names its bus).
    #[serde(default)]
    pub buses: Vec<BusConfig>,
    /// The CAN IMU node, if the robot has one on the bus.
    #[serde(default)]
    pub imu: Option<ImuConfig>,
    /// Consecutive HAL cycles without a joint's TxPDOs after which its feedback is flagged
    /// `joint_status::STALE` and the HAL goes to its safe state (also when the bus thread stalls).
    #[serde(default = "default_stale")]
    pub stale_cycles: u32,
    /// Node id the master uses for its own heartbeat (COB-ID 0x700 + id), 1..=127.
    #[serde(default = "default_master_node")]
    pub master_node_id: u8,
    /// Heartbeat period the master produces (its 0x1017), ms; 0 = none (then no drive can
    /// watch the master: refused unless `drive_heartbeat_consumer_ms` is 0 too).
    #[serde(default = "default_master_hb")]
    pub master_heartbeat_ms: u16,
    /// Heartbeat consumer time written into every drive's 0x1016 for the master, ms: no master
    /// heartbeat for this long → the drive's abort-connection reaction (0x6007). 0 = off.
    #[serde(default = "default_consumer")]
    pub drive_heartbeat_consumer_ms: u16,
    /// Synchronous window length written to 0x1007, µs (0 = unused).
    #[serde(default = "default_sync_window")]
    pub sync_window_us: u32,
    /// Abort connection option code written to 0x6007 (0 none, 1 fault, 2 disable voltage,
    /// 3 quick stop).
    #[serde(default = "default_abort_option")]
    pub abort_connection_option: i16,
    /// Quick stop option code written to 0x605A (e.g. 2: quick-stop ramp, then switch on
    /// disabled; 6: quick-stop ramp, stay in quick stop active).
    #[serde(default = "default_quick_stop_option")]
    pub quick_stop_option: i16,
    /// Control period, µs: written to every drive's 0x1006 and used by the bandwidth check.
    /// `chiron-can-hal` sets it from `--period`.
    #[serde(default = "default_period_us")]
    pub period_us: u32,
    /// Largest worst-case bus load the bandwidth check accepts, fraction of the period (0..=1].
    #[serde(default = "default_max_load")]
    pub max_bus_load: f64,
    /// SCHED_FIFO priority of the bus threads (1..=99; 0 = normal scheduling).
    #[serde(default = "default_bus_prio")]
    pub bus_fifo_priority: i32,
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

/// The serde defaults of [`CanConfig`]'s fields (`#[serde(default = "NAME")]` names a
/// function): one `NAME: TYPE = VALUE` line per field, the value in the field's unit.
macro_rules! serde_defaults {
    ($($name:ident: $ty:ty = $value:expr;)*) => {
        $(fn $name() -> $ty {
            $value
        })*
    };
}

serde_defaults! {
    default_period_us: u32 = 2000;
    default_stale: u32 = 3;
    default_master_node: u8 = 127;
    default_master_hb: u16 = 20;
    default_consumer: u16 = 60;
    default_sync_window: u32 = 1500;
    default_abort_option: i16 = 3;
    default_quick_stop_option: i16 = 2;
    default_max_load: f64 = 0.9;
    default_bus_prio: i32 = 80;
    default_mode: OperationMode = OperationMode::Torque;
    default_missed: u32 = 5;
    default_gather: u64 = 1000;
    default_transition: u64 = 1000;
    default_mode_switch: u64 = 2000;
    default_sdo_timeout: u64 = 50;
    default_sdo_retries: u32 = 3;
    default_hb: u16 = 100;
    default_hb_timeout: u64 = 350;
    default_backoff_min: u64 = 10;
    default_backoff_max: u64 = 1000;
    default_reset: FaultResetPolicy = FaultResetPolicy::Manual;
    default_reset_delay: u64 = 500;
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

/// The joints of the robot model a binary checks the mapping against: the URDF file `urdf`,
/// or the built-in robot (`None`).
pub fn model_joints(urdf: Option<&Path>) -> anyhow::Result<Vec<ModelJoint>> {
    let joints = chiron_hal::robot::joints_from_urdf(urdf)?;
    Ok(joints.iter().map(ModelJoint::from).collect())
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
    /// Index of the joint's bus in [`CanConfig::bus_list`].
    pub bus: usize,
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
        Self::from_yaml(DEFAULT_CONFIG_YAML, BUILTIN_CONFIG_NAME)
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
        let buses = self.bus_list();
        if !self.bus.is_empty() && !self.buses.is_empty() {
            return Err(err(
                "fields `bus` and `buses`: give one bus in `bus` or several in `buses`, not both"
                    .into(),
            ));
        }
        if buses.is_empty() {
            return Err(err("field `bus`: no bus given".into()));
        }
        let mut bus_names: HashSet<&str> = HashSet::new();
        for (i, b) in buses.iter().enumerate() {
            BusSpec::parse(&b.interface)
                .map_err(|e| err(format!("buses[{i}] (`{}`): interface {e}", b.name)))?;
            if !bus_names.insert(b.name.as_str()) {
                return Err(err(format!("buses[{i}]: bus name `{}` used twice", b.name)));
            }
            if b.bitrate == 0 || b.bitrate > 1_000_000 {
                return Err(err(format!(
                    "buses[{i}] (`{}`): bitrate {} outside 1..=1000000 bit/s (classic CAN)",
                    b.name, b.bitrate
                )));
            }
        }
        if self.stale_cycles == 0 {
            return Err(err("field `stale_cycles`: must be at least 1".into()));
        }
        if self.master_node_id == 0 || self.master_node_id > MAX_NODE_ID {
            return Err(err(format!(
                "field `master_node_id`: {} outside 1..=127",
                self.master_node_id
            )));
        }
        if self.drive_heartbeat_consumer_ms > 0
            && self.drive_heartbeat_consumer_ms <= self.master_heartbeat_ms
        {
            return Err(err(format!(
                "field `drive_heartbeat_consumer_ms`: {} ms must be longer than the master's heartbeat period `master_heartbeat_ms` ({} ms)",
                self.drive_heartbeat_consumer_ms, self.master_heartbeat_ms
            )));
        }
        if self.drive_heartbeat_consumer_ms > 0 && self.master_heartbeat_ms == 0 {
            return Err(err(
                "field `master_heartbeat_ms`: 0 (no master heartbeat) while the drives are told to watch it".into(),
            ));
        }
        if !(0..=3).contains(&self.abort_connection_option) {
            return Err(err(format!(
                "field `abort_connection_option`: {} (0x6007) is not 0 none, 1 fault, 2 disable voltage or 3 quick stop",
                self.abort_connection_option
            )));
        }
        if !(0..=8).contains(&self.quick_stop_option) {
            return Err(err(format!(
                "field `quick_stop_option`: {} (0x605A) outside 0..=8",
                self.quick_stop_option
            )));
        }
        if !(self.max_bus_load > 0.0 && self.max_bus_load <= 1.0) {
            return Err(err("field `max_bus_load`: must be in (0, 1]".into()));
        }
        if !(0..=99).contains(&self.bus_fifo_priority) {
            return Err(err("field `bus_fifo_priority`: must be 0..=99".into()));
        }
        let bus_index = |name: &Option<String>, at: &str| -> Result<usize, ConfigError> {
            match name {
                None if buses.len() == 1 => Ok(0),
                None => Err(err(format!(
                    "{at}: no `bus` given and the mapping has {} buses",
                    buses.len()
                ))),
                Some(n) => buses
                    .iter()
                    .position(|b| &b.name == n)
                    .ok_or_else(|| err(format!("{at}: bus `{n}` is not one of `buses`"))),
            }
        };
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
            if j.node_id == self.master_node_id {
                return Err(err(format!(
                    "{at}: node_id {} is the master's (`master_node_id`)",
                    j.node_id
                )));
            }
            let bus = bus_index(&j.bus, &at)?;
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
                bus,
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

impl CanConfig {
    /// The buses: `buses`, or the single `bus` (named `bus0`, 1 Mbit/s) of a one-bus mapping.
    pub fn bus_list(&self) -> Vec<BusConfig> {
        if !self.buses.is_empty() {
            return self.buses.clone();
        }
        if self.bus.is_empty() {
            return Vec::new();
        }
        vec![BusConfig {
            name: "bus0".into(),
            interface: self.bus.clone(),
            bitrate: default_bitrate(),
            core: None,
        }]
    }

    /// Replaces the bus interfaces from the command line: one value per bus, in order, all
    /// of them (a partial list is refused: it would leave buses on the file's interfaces), or
    /// `NAME=INTERFACE` for single buses.
    pub fn set_interfaces(&mut self, values: &[String]) -> Result<(), String> {
        if values.is_empty() {
            return Ok(());
        }
        if self.buses.is_empty() {
            match values {
                [one] => {
                    self.bus = one
                        .split_once('=')
                        .map_or(one.as_str(), |(_, v)| v)
                        .to_string();
                    return Ok(());
                }
                _ => {
                    return Err(format!(
                        "{} --bus values for a one-bus mapping",
                        values.len()
                    ));
                }
            }
        }
        let given = values
            .iter()
            .filter(|v| v.split_once('=').is_none_or(|(n, _)| n.contains("://")))
            .count();
        if given > 0 && given != self.buses.len() {
            let names: Vec<&str> = self.buses.iter().map(|b| b.name.as_str()).collect();
            return Err(format!(
                "{given} --bus values for {} buses ({}): give one per bus, in order, or NAME=INTERFACE",
                self.buses.len(),
                names.join(", ")
            ));
        }
        let mut positional = 0;
        for v in values {
            match v.split_once('=') {
                Some((name, iface)) if !name.contains("://") => {
                    let b = self
                        .buses
                        .iter_mut()
                        .find(|b| b.name == name)
                        .ok_or_else(|| format!("--bus {v}: no bus named `{name}`"))?;
                    b.interface = iface.to_string();
                }
                _ => {
                    let b = self.buses.get_mut(positional).ok_or_else(|| {
                        format!("--bus {v}: more --bus values than buses ({})", positional)
                    })?;
                    b.interface = v.clone();
                    positional += 1;
                }
            }
        }
        Ok(())
    }

    /// Checks and resolves the IMU node (`None` when the mapping has none).
    pub fn resolve_imu(&self, file: &str) -> Result<Option<ResolvedImu>, ConfigError> {
        let Some(imu) = &self.imu else {
            return Ok(None);
        };
        let err = |message: String| ConfigError {
            file: file.to_string(),
            message,
        };
        let buses = self.bus_list();
        let bus = match &imu.bus {
            None if buses.len() == 1 => 0,
            None => {
                return Err(err(
                    "field `imu`: no `bus` given and the mapping has several buses".into(),
                ));
            }
            Some(n) => buses
                .iter()
                .position(|b| &b.name == n)
                .ok_or_else(|| err(format!("field `imu`: bus `{n}` is not one of `buses`")))?,
        };
        if imu.node_id == 0 || imu.node_id > MAX_NODE_ID || imu.node_id == self.master_node_id {
            return Err(err(format!(
                "field `imu`: node_id {} outside 1..=127 or the master's",
                imu.node_id
            )));
        }
        if let Some(j) = self.joints.iter().find(|j| j.node_id == imu.node_id) {
            return Err(err(format!(
                "field `imu`: node_id {} already used by joint `{}`",
                imu.node_id, j.name
            )));
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !(pos(imu.quaternion_lsb) && pos(imu.gyro_lsb_rad_s) && pos(imu.accel_lsb_m_s2)) {
            return Err(err("field `imu`: every LSB scale must be > 0".into()));
        }
        Ok(Some(ResolvedImu {
            bus,
            node_id: imu.node_id,
            quaternion_lsb: imu.quaternion_lsb,
            gyro_lsb_rad_s: imu.gyro_lsb_rad_s,
            accel_lsb_m_s2: imu.accel_lsb_m_s2,
        }))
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

    /// The error `resolve` gives for the mapping `text`, parsed as file `file`.
    fn resolve_err(text: &str, file: &str) -> String {
        CanConfig::from_yaml(text, file)
            .unwrap()
            .resolve(None, file)
            .unwrap_err()
            .to_string()
    }

    /// A second joint for [`tiny`]'s mapping.
    fn joint(name: &str, node_id: u32) -> String {
        format!(
            "  - {{ name: {name}, node_id: {node_id}, counts_per_rad: 1000, rated_torque_nm: 10, effort_max: 1, velocity_max: 1, position_min: 0, position_max: 1 }}"
        )
    }

    #[test]
    fn duplicated_and_invalid_ids_are_named() {
        let e = resolve_err(&tiny(&joint("b", 1)), "x.yaml");
        assert!(
            e.contains("x.yaml") && e.contains("`b`") && e.contains("already used by joint `a`"),
            "{e}"
        );
        let e = resolve_err(&tiny(&joint("b", 128)), "x.yaml");
        assert!(e.contains("node_id 128"), "{e}");
        let e = resolve_err(&tiny(&joint("a", 2)), "x.yaml");
        assert!(e.contains("mapped twice"), "{e}");
    }

    #[test]
    fn unknown_fields_and_bad_values_are_named() {
        let e = CanConfig::from_yaml(&tiny("bogus: 3\n"), "y.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("y.yaml") && e.contains("bogus"), "{e}");
        let text = tiny("").replace("counts_per_rad: 1000", "counts_per_rad: -5");
        let e = resolve_err(&text, "y.yaml");
        assert!(e.contains("counts_per_rad"), "{e}");
        let text = tiny("").replace("udp://127.0.0.1:1", "tcp://x");
        let e = resolve_err(&text, "y.yaml");
        assert!(e.contains("bus"), "{e}");
    }

    #[test]
    fn unmapped_and_unknown_model_joints_are_named() {
        let model_joint = |name: &str| ModelJoint {
            name: name.into(),
            position_min: -1.0,
            position_max: 1.0,
            velocity_max: 1.0,
            effort_max: 5.0,
        };
        let model = vec![model_joint("a"), model_joint("c")];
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
    fn bus_interfaces_from_the_command_line() {
        let mut cfg = CanConfig::builtin();
        let e = cfg.set_interfaces(&["can0".into()]).unwrap_err();
        assert!(
            e.contains("1 --bus values for 10 buses (torso, leg1"),
            "{e}"
        );
        let all: Vec<String> = (0..10).map(|i| format!("can{i}")).collect();
        cfg.set_interfaces(&all).unwrap();
        assert_eq!(cfg.buses[9].interface, "can9");
        cfg.set_interfaces(&["leg2=vcan7".into()]).unwrap();
        assert_eq!(cfg.buses[2].interface, "vcan7");
        assert!(cfg.set_interfaces(&["nope=can1".into()]).is_err());
        let mut one = CanConfig::from_yaml(&tiny(""), "t").unwrap();
        one.set_interfaces(&["udp://127.0.0.1:9".into()]).unwrap();
        assert_eq!(one.bus, "udp://127.0.0.1:9");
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
