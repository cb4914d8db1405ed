//! Chiron's shared-memory contract between the HAL processes and `chirond`.
//!
//! Every message is `#[repr(C)]` plain old data of fixed size (no pointers, no heap), so one
//! iceoryx2 sample is one contiguous block that both sides read in place. Each type carries an
//! explicit, versioned iceoryx2 type name (`chiron::RobotState_v1`, …): a change of layout must
//! bump [`SCHEMA_VERSION`] and the type names, and the layout tests at the bottom of this file
//! pin sizes and alignments so such a change cannot happen by accident.
//!
//! Units: SI throughout — rad, rad/s, N·m, N, m, m/s, m/s², ns (CLOCK_MONOTONIC).
//! Frames: `world` is the inertial frame (z up); `base` is the robot's floating-base link
//! (the pelvis); the IMU values are in the IMU link's own frame.

pub mod control;
pub mod defaults;
pub mod drive;
pub mod hal_ports;
pub mod service;

use iceoryx2::prelude::ZeroCopySend;

/// Version of the message layout; carried in every header and in every type name.
pub const SCHEMA_VERSION: u32 = 2;
/// Maximum number of joints any message can carry (CENTAURO has 39 actuated joints).
pub const MAX_JOINTS: usize = 64;
/// Maximum bytes of a joint name, UTF-8, NUL-padded.
pub const JOINT_NAME_LEN: usize = 48;
/// Number of legs the ground-truth and telemetry fields describe.
pub const MAX_LEGS: usize = 4;
/// Maximum number of plugins reported in a daemon status sample.
pub const MAX_PLUGINS: usize = 8;
/// Maximum bytes of a plugin name.
pub const PLUGIN_NAME_LEN: usize = 24;

/// Bits of [`StateHeader::flags`].
pub mod state_flags {
    /// The IMU block holds a valid reading.
    pub const IMU_VALID: u32 = 1 << 0;
    /// The ground-truth block holds simulator values (never set by a hardware HAL).
    pub const GROUND_TRUTH_VALID: u32 = 1 << 1;
    /// The HAL runs in lockstep: it waits for the command of each cycle before stepping.
    pub const LOCKSTEP: u32 = 1 << 2;
}

/// Bits of [`JointState::status`].
pub mod joint_status {
    /// The joint's drive is enabled and tracking commands.
    pub const ENABLED: u32 = 1 << 0;
    /// The drive reports a fault (the joint is disabled).
    pub const FAULT: u32 = 1 << 1;
    /// The joint is in one of the HAL's safe states: HAL hold (position hold at the posture
    /// measured at entry) or HAL damp (damping only); [`crate::HalStatus::mode`] says which.
    pub const SAFE: u32 = 1 << 2;
    /// The last command for this joint was rejected (non-finite value, unknown mode, negative
    /// gain); the HAL entered HAL hold instead of applying the command.
    pub const COMMAND_REJECTED: u32 = 1 << 3;
    /// No fresh feedback from this joint's drive for the HAL's configured number of cycles: the
    /// position, velocity and effort are the last ones received, not a measurement of this cycle.
    pub const STALE: u32 = 1 << 4;
}

/// The HAL's command-timeout state, published in every state sample and in [`HalStatus`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HalMode {
    /// Commands arrive on time and are applied.
    Normal = 0,
    /// The command for the last cycle(s) is missing or stale; the last command is held (at most
    /// `hold_cycles` cycles).
    Hold = 1,
    /// HAL hold, the HAL's safe state: no fresh command for longer than the hold budget, a
    /// non-finite command, or a drive fault ([`HalStatus::cause`] says which). Every joint
    /// holds the posture measured at entry with the robot's position-hold gains, ramped in from
    /// the applied torque (DESIGN.md, "Safety model"); a joint without hold gains is damped.
    Safe = 2,
    /// HAL damp, the last resort: joint damping only (a controlled descent), after HAL hold
    /// has lasted past its time limit under policy `damp`, or where no hold gains are known.
    Damp = 3,
}

impl HalMode {
    /// Decodes the wire value; unknown values read as [`HalMode::Damp`] (the most conservative
    /// reading: the HAL's state is not known to hold the robot).
    pub fn from_u32(value: u32) -> Self {
        match value {
            0 => HalMode::Normal,
            1 => HalMode::Hold,
            2 => HalMode::Safe,
            _ => HalMode::Damp,
        }
    }

    /// Lower-case name for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            HalMode::Normal => "normal",
            HalMode::Hold => "hold",
            HalMode::Safe => "safe",
            HalMode::Damp => "damp",
        }
    }
}

/// Why the HAL left normal operation ([`HalStatus::cause`], [`HalStatus::last_cause`]).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HalCause {
    /// Normal operation: commands arrive on time and are applied.
    None = 0,
    /// The HAL has not received a single command since it started (no daemon yet).
    NoCommandYet = 1,
    /// No fresh command for longer than `hold_cycles` periods: the daemon died, stalled or
    /// missed its deadlines.
    DaemonSilent = 2,
    /// A command carried a non-finite value, an unknown mode or a negative gain.
    NonFiniteCommand = 3,
    /// A command for another joint count (another robot): never applied.
    WrongJointCount = 4,
    /// The HAL's own hardware asked for its safe state (a drive fault, a drive or bus lost).
    DriveFault = 5,
}

impl HalCause {
    /// Decodes the wire value; unknown values read as [`HalCause::DriveFault`] (a cause the HAL
    /// cannot clear by itself).
    pub fn from_u32(value: u32) -> Self {
        match value {
            0 => HalCause::None,
            1 => HalCause::NoCommandYet,
            2 => HalCause::DaemonSilent,
            3 => HalCause::NonFiniteCommand,
            4 => HalCause::WrongJointCount,
            _ => HalCause::DriveFault,
        }
    }

    /// Lower-case name for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            HalCause::None => "none",
            HalCause::NoCommandYet => "no_command_yet",
            HalCause::DaemonSilent => "daemon_silent",
            HalCause::NonFiniteCommand => "non_finite_command",
            HalCause::WrongJointCount => "wrong_joint_count",
            HalCause::DriveFault => "drive_fault",
        }
    }
}

/// Why the HAL is in [`HalMode::Damp`] rather than [`HalMode::Safe`] ([`HalStatus::damp_reason`]).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HalDampReason {
    /// Not damping (or damping not chosen over hold).
    None = 0,
    /// HAL hold lasted `safe_hold_s` under policy `damp`: a controlled descent.
    HoldTimeout = 1,
    /// No joint of this HAL has position-hold gains (no robot gains file matches).
    NoHoldGains = 2,
}

impl HalDampReason {
    /// Decodes the wire value; unknown values read as [`HalDampReason::NoHoldGains`].
    pub fn from_u32(value: u32) -> Self {
        match value {
            0 => HalDampReason::None,
            1 => HalDampReason::HoldTimeout,
            _ => HalDampReason::NoHoldGains,
        }
    }

    /// Lower-case name for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            HalDampReason::None => "none",
            HalDampReason::HoldTimeout => "hold_timeout",
            HalDampReason::NoHoldGains => "no_hold_gains",
        }
    }
}

/// What the HAL does once HAL hold has lasted `safe_hold_s` without any daemon
/// ([`HalStatus::safe_policy`], the HAL's `--safe-policy`).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HalSafePolicy {
    /// Keep holding the posture (the default).
    Hold = 0,
    /// Ramp down to damping only ([`HalMode::Damp`]): a controlled descent.
    Damp = 1,
}

impl HalSafePolicy {
    /// Decodes the wire value; unknown values read as [`HalSafePolicy::Damp`].
    pub fn from_u32(value: u32) -> Self {
        match value {
            0 => HalSafePolicy::Hold,
            _ => HalSafePolicy::Damp,
        }
    }

    /// Lower-case name for logs, JSON and the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            HalSafePolicy::Hold => "hold",
            HalSafePolicy::Damp => "damp",
        }
    }
}

/// Header of a [`RobotState`] sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::StateHeader_v1")]
pub struct StateHeader {
    /// Always [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Number of valid entries in [`RobotState::joints`], in the order of the [`JointList`].
    pub joint_count: u32,
    /// Random id chosen at each HAL start; a new value means a new HAL process.
    pub hal_epoch: u64,
    /// Cycle counter of the HAL, +1 per published sample, starting at 1.
    pub sequence: u64,
    /// CLOCK_MONOTONIC time at which the sample was published, ns.
    pub stamp_ns: u64,
    /// Control period the HAL runs at, ns.
    pub period_ns: u64,
    /// CLOCK_MONOTONIC time by which the command answering this sample must be published, ns
    /// (the HAL's next cycle start). Both sides count a command stamped later as a deadline miss.
    pub deadline_ns: u64,
    /// Bits of [`state_flags`].
    pub flags: u32,
    /// [`HalMode`] as `u32`, after this cycle's command handling.
    pub hal_mode: u32,
    /// Commands the HAL has counted as missing or late (deadline misses), since its start.
    pub missed_commands: u64,
    /// Simulated time for simulators, else time since HAL start, s.
    pub hal_time_s: f64,
}

impl StateHeader {
    /// The header of sample `sequence` of a HAL in normal operation (commands on time, none
    /// missed, a valid IMU reading): `joint_count` joints, published at `stamp_ns`
    /// (CLOCK_MONOTONIC, ns), period `period_ns`, the answer due one period later; HAL time
    /// `sequence` periods (s).
    pub fn healthy(
        joint_count: usize,
        hal_epoch: u64,
        sequence: u64,
        stamp_ns: u64,
        period_ns: u64,
    ) -> StateHeader {
        StateHeader {
            schema_version: SCHEMA_VERSION,
            joint_count: joint_count as u32,
            hal_epoch,
            sequence,
            stamp_ns,
            period_ns,
            deadline_ns: stamp_ns + period_ns,
            flags: state_flags::IMU_VALID,
            hal_mode: HalMode::Normal as u32,
            missed_commands: 0,
            hal_time_s: sequence as f64 * period_ns as f64 * 1e-9,
        }
    }
}

/// One joint's measured state.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::JointState_v2")]
pub struct JointState {
    /// Position, rad (revolute) or m (prismatic).
    pub position: f64,
    /// Velocity, rad/s or m/s.
    pub velocity: f64,
    /// Measured (or applied, for simulators) effort, N·m or N.
    pub effort: f64,
    /// Effort the HAL applied (or demanded from the drive) in its last cycle, after its own
    /// drive law, hold/safe handling and effort clamp, N·m or N. The daemon starts every torque
    /// ramp from this value, so a change of who commands the joint is bumpless.
    pub applied_effort: f64,
    /// Bits of [`joint_status`].
    pub status: u32,
    /// Padding, always 0.
    pub reserved: u32,
}

/// Inertial measurement unit reading, in the IMU link frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::Imu_v1")]
pub struct Imu {
    /// Orientation of the IMU link in `world`, unit quaternion (x, y, z, w).
    pub orientation_xyzw: [f64; 4],
    /// Angular velocity in the IMU frame, rad/s.
    pub angular_velocity: [f64; 3],
    /// Specific force (proper acceleration, gravity included: +9.81 z when level and at rest)
    /// in the IMU frame, m/s².
    pub linear_acceleration: [f64; 3],
}

/// Simulator ground truth; valid only when [`state_flags::GROUND_TRUTH_VALID`] is set.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::GroundTruth_v1")]
pub struct GroundTruth {
    /// Base link position in `world`, m.
    pub base_position: [f64; 3],
    /// Base link orientation in `world`, unit quaternion (x, y, z, w).
    pub base_orientation_xyzw: [f64; 4],
    /// Base twist expressed in the base frame: linear m/s (x, y, z) then angular rad/s (x, y, z).
    pub base_twist_local: [f64; 6],
    /// Contact force on each wheel (leg order 1..4) in `world`, N.
    pub contact_force: [[f64; 3]; MAX_LEGS],
    /// 1 where the wheel touches the ground, else 0.
    pub in_contact: [u32; MAX_LEGS],
}

/// One state sample, published by the HAL once per control period.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::RobotState_v2")]
pub struct RobotState {
    /// Sequence, stamps and flags.
    pub header: StateHeader,
    /// IMU reading.
    pub imu: Imu,
    /// Simulator ground truth (see the header flags).
    pub ground_truth: GroundTruth,
    /// Joint states; the first `header.joint_count` are valid.
    pub joints: [JointState; MAX_JOINTS],
}

/// How the HAL drives one joint.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointMode {
    /// Drive disabled (zero torque).
    Off = 0,
    /// Pure torque: `tau = tau_ff`.
    Torque = 1,
    /// Joint impedance: `tau = tau_ff + kp (q_ref - q) + kd (qd_ref - qd)`.
    Impedance = 2,
}

impl JointMode {
    /// Decodes the wire value; `None` for an unknown mode (the HAL treats it as a bad command).
    pub fn from_u32(value: u32) -> Option<Self> {
        match value {
            0 => Some(JointMode::Off),
            1 => Some(JointMode::Torque),
            2 => Some(JointMode::Impedance),
            _ => None,
        }
    }
}

/// Header of a [`JointCommand`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::CommandHeader_v1")]
pub struct CommandHeader {
    /// Always [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Number of valid entries in [`JointCommand::joints`] (HAL joint order).
    pub joint_count: u32,
    /// Echo of the HAL epoch of the state this command answers.
    pub hal_epoch: u64,
    /// Echo of the sequence of the state this command answers.
    pub sequence: u64,
    /// Echo of the stamp of the state this command answers, ns.
    pub state_stamp_ns: u64,
    /// CLOCK_MONOTONIC time of publication, ns.
    pub stamp_ns: u64,
    /// Random id of the commanding daemon process.
    pub commander_id: u64,
    /// Flags, 0 for now.
    pub flags: u32,
    /// Padding, always 0.
    pub reserved: u32,
}

/// One joint's set-point.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::JointSetpoint_v1")]
pub struct JointSetpoint {
    /// [`JointMode`] as `u32`.
    pub mode: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// Feed-forward effort, N·m (N for prismatic joints).
    pub tau_ff: f64,
    /// Position reference, rad (m).
    pub q_ref: f64,
    /// Velocity reference, rad/s (m/s).
    pub qd_ref: f64,
    /// Stiffness, N·m/rad (N/m).
    pub kp: f64,
    /// Damping, N·m·s/rad (N·s/m).
    pub kd: f64,
}

impl JointSetpoint {
    /// Drive disabled, all values zero.
    pub const OFF: JointSetpoint = JointSetpoint {
        mode: JointMode::Off as u32,
        reserved: 0,
        tau_ff: 0.0,
        q_ref: 0.0,
        qd_ref: 0.0,
        kp: 0.0,
        kd: 0.0,
    };

    /// True when every numeric field is finite and the gains are non-negative.
    pub fn is_valid(&self) -> bool {
        JointMode::from_u32(self.mode).is_some()
            && self.tau_ff.is_finite()
            && self.q_ref.is_finite()
            && self.qd_ref.is_finite()
            && self.kp.is_finite()
            && self.kd.is_finite()
            && self.kp >= 0.0
            && self.kd >= 0.0
    }
}

/// One command, published by `chirond` once per state sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::JointCommand_v1")]
pub struct JointCommand {
    /// Echoed sequence and stamps.
    pub header: CommandHeader,
    /// Set-points; the first `header.joint_count` are valid.
    pub joints: [JointSetpoint; MAX_JOINTS],
}

/// Static description of one joint as the HAL sees it.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::JointInfo_v1")]
pub struct JointInfo {
    /// UTF-8 name, NUL-padded (the URDF joint name).
    pub name: [u8; JOINT_NAME_LEN],
    /// Lower position limit, rad (m); `-inf` when unbounded.
    pub position_min: f64,
    /// Upper position limit, rad (m); `+inf` when unbounded.
    pub position_max: f64,
    /// Velocity limit, rad/s (m/s).
    pub velocity_max: f64,
    /// Effort limit the HAL clamps to, N·m (N).
    pub effort_max: f64,
}

impl JointInfo {
    /// Builds an entry; `None` if the name is longer than [`JOINT_NAME_LEN`] bytes.
    pub fn new(
        name: &str,
        position_min: f64,
        position_max: f64,
        velocity_max: f64,
        effort_max: f64,
    ) -> Option<Self> {
        Some(JointInfo {
            name: encode_name(name)?,
            position_min,
            position_max,
            velocity_max,
            effort_max,
        })
    }

    /// The joint name (empty if the bytes are not UTF-8).
    pub fn name(&self) -> &str {
        decode_name(&self.name)
    }
}

/// The joint list a HAL announces once at start (service with history, so late readers get it).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::JointList_v1")]
pub struct JointList {
    /// Always [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Number of valid entries in `joints`.
    pub joint_count: u32,
    /// HAL epoch this list belongs to.
    pub hal_epoch: u64,
    /// Control period, ns.
    pub period_ns: u64,
    /// HAL kind ("dummy", "sim", "can"), NUL-padded.
    pub hal_kind: [u8; 16],
    /// Joints in state/command order.
    pub joints: [JointInfo; MAX_JOINTS],
}

impl JointList {
    /// The list a HAL of kind `hal_kind` publishes for `hal_epoch`: `joints` in state/command
    /// order (the first [`MAX_JOINTS`] of them), its control period `period_ns` (ns). A kind
    /// that does not fit the 16-byte field (or holds a NUL) is left empty.
    pub fn new(hal_kind: &str, hal_epoch: u64, period_ns: u64, joints: &[JointInfo]) -> JointList {
        let n = joints.len().min(MAX_JOINTS);
        let mut list = JointList::zeroed();
        list.schema_version = SCHEMA_VERSION;
        list.joint_count = n as u32;
        list.hal_epoch = hal_epoch;
        list.period_ns = period_ns;
        list.hal_kind = encode_name(hal_kind).unwrap_or([0; 16]);
        list.joints[..n].copy_from_slice(&joints[..n]);
        list
    }

    /// HAL kind as text.
    pub fn hal_kind(&self) -> &str {
        decode_name(&self.hal_kind)
    }

    /// The valid joint entries.
    pub fn joints(&self) -> &[JointInfo] {
        &self.joints[..(self.joint_count as usize).min(MAX_JOINTS)]
    }
}

/// HAL state and counters, published by the HAL every few hundred ms (non-RT readers).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::HalStatus_v2")]
pub struct HalStatus {
    /// HAL epoch.
    pub hal_epoch: u64,
    /// HAL kind ("dummy", "sim", "can"), NUL-padded.
    pub hal_kind: [u8; 16],
    /// [`HalMode`] as `u32`.
    pub mode: u32,
    /// [`HalCause`] as `u32`: why the HAL is not in normal operation now ([`HalCause::None`]
    /// in [`HalMode::Normal`]).
    pub cause: u32,
    /// State samples published.
    pub cycles: u64,
    /// Commands applied on time.
    pub commands_applied: u64,
    /// Cycles whose command was missing or stale (deadline misses seen by the HAL).
    pub missed_commands: u64,
    /// Times the HAL entered one of its safe states (HAL hold or, directly, HAL damp) from
    /// normal operation or from holding the last command.
    pub safe_mode_entries: u64,
    /// Commands rejected for non-finite values or unknown modes.
    pub rejected_commands: u64,
    /// HAL cycles that started later than one period after the previous one.
    pub overruns: u64,
    /// Malformed bus frames dropped (CAN HAL).
    pub malformed_frames: u64,
    /// Bus errors (CAN HAL).
    pub bus_errors: u64,
    /// Drives in fault (CAN HAL).
    pub drive_faults: u64,
    /// Real-time factor (simulated time / wall time) over the last report interval.
    pub real_time_factor: f64,
    /// [`HalDampReason`] as `u32`: why the HAL damps instead of holding ([`HalDampReason::None`]
    /// unless [`HalStatus::mode`] is [`HalMode::Damp`]).
    pub damp_reason: u32,
    /// [`HalSafePolicy`] as `u32`: what the HAL does after `safe_hold_s` of hold.
    pub safe_policy: u32,
    /// [`HalCause`] as `u32` of the most recent departure from normal operation; kept after
    /// the HAL returns to normal so a status reader sees what happened.
    pub last_cause: u32,
    /// Joints that have position-hold gains (the others get damping only in HAL hold).
    pub hold_joints: u32,
    /// Time spent in the current safe episode (HAL hold, then possibly HAL damp), s of HAL
    /// time (control periods × period); 0 in normal operation.
    pub safe_elapsed_s: f64,
    /// Configured time of HAL hold without any daemon before `safe_policy` applies, s.
    pub safe_hold_s: f64,
    /// Configured ramp from the applied torque into hold (and from hold down to damping), s.
    pub hold_ramp_s: f64,
    /// Times the HAL entered HAL damp.
    pub damp_entries: u64,
    /// Commands refused because of a wrong `schema_version`, no `commander_id`, or a second
    /// commander while the one the HAL follows still answers (see `chiron_hal::commander`).
    pub foreign_commands: u64,
}

/// State of the daemon's RT loop, in [`DaemonStatus::loop_state`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopState {
    /// Waiting for a HAL (no state seen yet, or the joint list is not mapped yet).
    WaitingForHal = 0,
    /// Answering every state sample.
    Running = 1,
    /// The HAL has been silent for longer than the watchdog allows; plugins stopped.
    HalLost = 2,
    /// Shutting down.
    Stopping = 3,
    /// A fault the daemon cannot hold the robot through: the HAL's joints do not match the
    /// model, or the RT thread died; safe (damping) commands, or none.
    Fault = 4,
    /// Daemon hold: a fault stopped the plugins (attitude trip, controller error, non-finite
    /// torque, overrun escalation, last plugin stopped, joint FAULT/STALE, IMU lost, HAL took
    /// over); every joint holds the posture measured at entry with gravity and weight-support
    /// feed-forward. The cause is [`DaemonStatus::hold_cause`]; left only by a start or reset
    /// request (DESIGN.md, "Safety model").
    Hold = 5,
}

impl LoopState {
    /// Decodes the wire value.
    pub fn from_u32(value: u32) -> Self {
        match value {
            0 => LoopState::WaitingForHal,
            1 => LoopState::Running,
            2 => LoopState::HalLost,
            3 => LoopState::Stopping,
            5 => LoopState::Hold,
            _ => LoopState::Fault,
        }
    }

    /// Lower-case name for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            LoopState::WaitingForHal => "waiting_for_hal",
            LoopState::Running => "running",
            LoopState::HalLost => "hal_lost",
            LoopState::Stopping => "stopping",
            LoopState::Fault => "fault",
            LoopState::Hold => "hold",
        }
    }
}

/// Why the daemon holds the robot ([`DaemonStatus::hold_cause`]): the fault that put it into
/// daemon hold, or [`HoldCause::Idle`] when no plugin has been started (the daemon holds the
/// posture instead of letting the robot sink).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldCause {
    /// Not holding: plugins command the joints.
    None = 0,
    /// No plugin runs and none has faulted (daemon start, new HAL epoch, after a reset).
    Idle = 1,
    /// The attitude controller's safety limit tripped.
    AttitudeTrip = 2,
    /// A running controller failed its cycle (singular matrix, model error, refused start).
    ControllerError = 3,
    /// A non-finite value in the torque path (a plugin's set-point).
    NonFiniteCommand = 4,
    /// Too many deadline misses within the overrun window.
    OverrunEscalation = 5,
    /// The last running plugin was stopped by a request.
    LastPluginStopped = 6,
    /// A joint reported FAULT ([`DaemonStatus::hold_joint`] names it, HAL order).
    JointFault = 7,
    /// A joint reported STALE feedback ([`DaemonStatus::hold_joint`]).
    JointStale = 8,
    /// The IMU reading became invalid while a plugin that needs it ran.
    ImuInvalid = 9,
    /// A state sample with NaN/inf values (joint, IMU or HAL time).
    NonFiniteState = 10,
    /// The HAL entered its own hold or damping while the daemon commanded (the daemon stalled
    /// or its commands were lost).
    HalTookOver = 11,
    /// The HAL was silent past the watchdog.
    HalLost = 12,
}

impl HoldCause {
    /// Decodes the wire value; unknown values read as [`HoldCause::ControllerError`].
    pub fn from_u32(value: u32) -> Self {
        match value {
            0 => HoldCause::None,
            1 => HoldCause::Idle,
            2 => HoldCause::AttitudeTrip,
            4 => HoldCause::NonFiniteCommand,
            5 => HoldCause::OverrunEscalation,
            6 => HoldCause::LastPluginStopped,
            7 => HoldCause::JointFault,
            8 => HoldCause::JointStale,
            9 => HoldCause::ImuInvalid,
            10 => HoldCause::NonFiniteState,
            11 => HoldCause::HalTookOver,
            12 => HoldCause::HalLost,
            _ => HoldCause::ControllerError,
        }
    }

    /// Lower-case name for logs and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            HoldCause::None => "none",
            HoldCause::Idle => "idle",
            HoldCause::AttitudeTrip => "attitude_trip",
            HoldCause::ControllerError => "controller_error",
            HoldCause::NonFiniteCommand => "non_finite_command",
            HoldCause::OverrunEscalation => "overrun_escalation",
            HoldCause::LastPluginStopped => "last_plugin_stopped",
            HoldCause::JointFault => "joint_fault",
            HoldCause::JointStale => "joint_stale",
            HoldCause::ImuInvalid => "imu_invalid",
            HoldCause::NonFiniteState => "non_finite_state",
            HoldCause::HalTookOver => "hal_took_over",
            HoldCause::HalLost => "hal_lost",
        }
    }

    /// True for a fault (everything but `None` and `Idle`).
    pub fn is_fault(self) -> bool {
        !matches!(self, HoldCause::None | HoldCause::Idle)
    }
}

/// One plugin's entry in [`DaemonStatus`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::PluginStatus_v1")]
pub struct PluginStatus {
    /// Plugin name, NUL-padded.
    pub name: [u8; PLUGIN_NAME_LEN],
    /// 0 stopped, 1 running, 2 failed.
    pub state: u32,
    /// Padding.
    pub reserved: u32,
}

/// Daemon status, published by a non-RT thread of `chirond` (about 10 Hz).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::DaemonStatus_v2")]
pub struct DaemonStatus {
    /// CLOCK_MONOTONIC time of publication, ns.
    pub stamp_ns: u64,
    /// Random id of this daemon process.
    pub commander_id: u64,
    /// Epoch of the HAL currently served (0 if none).
    pub hal_epoch: u64,
    /// [`LoopState`] as `u32`.
    pub loop_state: u32,
    /// [`HalMode`] last reported by the HAL.
    pub hal_mode: u32,
    /// Commands published.
    pub cycles: u64,
    /// Cycles whose command was published later than one period after the state stamp.
    pub deadline_misses: u64,
    /// State samples skipped (sequence gaps) — the daemon answered a later one.
    pub skipped_states: u64,
    /// State samples rejected for NaN/inf (answered with a safe command).
    pub rejected_states: u64,
    /// Times the HAL was declared lost.
    pub hal_lost_events: u64,
    /// HAL epochs seen (re-initialisations).
    pub hal_epochs_seen: u64,
    /// [`HoldCause`] as `u32`: why the daemon holds the robot (0 = it does not).
    pub hold_cause: u32,
    /// The joint (HAL order) a joint FAULT/STALE cause concerns; `u32::MAX` otherwise.
    pub hold_joint: u32,
    /// Times the daemon entered hold for a fault (idle holds not counted).
    pub hold_entries: u64,
    /// HAL time (s) at which the current hold began; 0 when not holding.
    pub hold_since_s: f64,
    /// Wake-up latency after the state stamp, p50 / p99 / max, µs.
    pub wake_us: [f64; 3],
    /// Compute time, p50 / p99 / max, µs.
    pub compute_us: [f64; 3],
    /// State stamp → command publish, p50 / p99 / max, µs.
    pub state_to_command_us: [f64; 3],
    /// Number of valid entries in `plugins`.
    pub plugin_count: u32,
    /// Padding.
    pub reserved: u32,
    /// Plugins and their states.
    pub plugins: [PluginStatus; MAX_PLUGINS],
}

/// Per-leg telemetry in [`Telemetry`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::LegTelemetry_v1")]
pub struct LegTelemetry {
    /// Pose error (reference − actual) of the contact frame w.r.t. the base: m (x, y, z), rad (angle-axis).
    pub pose_error: [f64; 6],
    /// Impedance wrench at the contact point, base frame: N (x, y, z), N·m (x, y, z).
    pub impedance_wrench: [f64; 6],
    /// Stiffness eigenvalues K_ω (eq. 3.30), diagonal.
    pub stiffness_eigen: [f64; 6],
    /// Estimated vertical contact force (eq. 3.28), N.
    pub contact_fz: f64,
    /// Attitude height offset Δz added to the leg's reference (eq. 5.3), m.
    pub attitude_dz: f64,
    /// Contact-frame height reference in the base frame, m.
    pub z_reference: f64,
    /// Contact-frame actual height in the base frame, m.
    pub z_actual: f64,
}

/// One control-cycle telemetry sample, handed by the RT thread to a non-RT publisher.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::Telemetry_v1")]
pub struct Telemetry {
    /// Sequence of the state this cycle answered.
    pub sequence: u64,
    /// HAL time of the state, s.
    pub hal_time_s: f64,
    /// Base roll and pitch from the IMU, rad.
    pub base_roll_pitch: [f64; 2],
    /// Attitude controller commanded angles (roll, pitch), rad.
    pub attitude_command: [f64; 2],
    /// Wake-up latency of this cycle, µs.
    pub wake_us: f64,
    /// Compute time of this cycle, µs.
    pub compute_us: f64,
    /// Legs 1..4.
    pub legs: [LegTelemetry; MAX_LEGS],
}

/// An external wrench on the simulated robot's base, requested at run time (`chironctl push`);
/// applied by `chiron-sim-hal` from the moment it reads it, for `duration_s`.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::SimDisturbance_v1")]
pub struct SimDisturbance {
    /// Force on the base, world frame, N.
    pub force: [f64; 3],
    /// Torque on the base, world frame, N·m.
    pub torque: [f64; 3],
    /// How long it lasts, s (simulated time).
    pub duration_s: f64,
}

impl Zeroed for SimDisturbance {}

/// A control request the daemon's RT thread applied, with the state it applied at: published
/// once per applied request on [`ServiceNames::applied_requests`] (by the daemon's non-RT
/// control service, from the RT thread's acknowledgement), so a recording can be replayed
/// request for request at the same cycle. Refused requests are not published.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::AppliedRequest_v1")]
pub struct AppliedRequest {
    /// Sequence of the state sample the request applied at ([`StateHeader::sequence`]).
    pub state_sequence: u64,
    /// HAL epoch of that state.
    pub hal_epoch: u64,
    /// HAL time of that state, s ([`control::ControlResponse::applied_at_s`]).
    pub applied_at_s: f64,
    /// 1: applied in that state's cycle before its plugins ran (a scheduled request that came
    /// due), so that state's command is the first it shaped; 0: applied between cycles, after
    /// that state was answered, so the next state's command is the first it shaped.
    pub in_cycle: u32,
    /// Padding, always 0.
    pub reserved: u32,
    /// The request as the client sent it.
    pub request: control::ControlRequest,
}

impl Zeroed for AppliedRequest {}

/// Encodes a name into a fixed NUL-padded buffer; `None` if it does not fit.
pub fn encode_name<const N: usize>(name: &str) -> Option<[u8; N]> {
    let bytes = name.as_bytes();
    if bytes.len() > N || bytes.contains(&0) {
        return None;
    }
    let mut out = [0u8; N];
    out[..bytes.len()].copy_from_slice(bytes);
    Some(out)
}

/// Decodes a NUL-padded name (up to the first NUL); empty if not UTF-8.
pub fn decode_name(bytes: &[u8]) -> &str {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end]).unwrap_or("")
}

/// The iceoryx2 service names of one Chiron instance. A prefix separates instances (and
/// parallel tests) on one machine; the default prefix is [`DEFAULT_PREFIX`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// State samples, HAL → daemon (publish-subscribe).
    pub state: String,
    /// "A state sample was published", HAL → daemon (event).
    pub state_event: String,
    /// Joint commands, daemon → HAL (publish-subscribe, one publisher).
    pub command: String,
    /// "A command was published", daemon → HAL (event; lockstep HALs wait on it).
    pub command_event: String,
    /// The HAL's joint list (publish-subscribe with history 1).
    pub joints: String,
    /// HAL counters (publish-subscribe).
    pub hal_status: String,
    /// Daemon status (publish-subscribe).
    pub daemon_status: String,
    /// Control telemetry (publish-subscribe).
    pub telemetry: String,
    /// Control requests (request-response).
    pub control: String,
    /// Run-time disturbances for a simulated robot (publish-subscribe).
    pub sim_disturbance: String,
    /// Control requests the daemon applied, with the state they applied at
    /// ([`AppliedRequest`], publish-subscribe).
    pub applied_requests: String,
}

/// Default service prefix.
pub const DEFAULT_PREFIX: &str = "chiron";
/// Environment variable every Chiron binary reads for the service prefix.
pub const PREFIX_ENV: &str = "CHIRON_SERVICE_PREFIX";

impl ServiceNames {
    /// Names under `prefix` (e.g. `chiron` → `chiron/robot/state`).
    pub fn new(prefix: &str) -> Self {
        let p = prefix.trim_end_matches('/');
        ServiceNames {
            state: format!("{p}/robot/state"),
            state_event: format!("{p}/robot/state_event"),
            command: format!("{p}/robot/command"),
            command_event: format!("{p}/robot/command_event"),
            joints: format!("{p}/robot/joints"),
            hal_status: format!("{p}/hal/status"),
            daemon_status: format!("{p}/daemon/status"),
            telemetry: format!("{p}/daemon/telemetry"),
            control: format!("{p}/daemon/control"),
            sim_disturbance: format!("{p}/sim/disturbance"),
            applied_requests: format!("{p}/daemon/applied_requests"),
        }
    }

    /// Names under the prefix from [`PREFIX_ENV`], else [`DEFAULT_PREFIX`].
    pub fn from_env() -> Self {
        match std::env::var(PREFIX_ENV) {
            Ok(p) if !p.is_empty() => Self::new(&p),
            _ => Self::new(DEFAULT_PREFIX),
        }
    }
}

/// The clock of every stamp in the contract: CLOCK_MONOTONIC, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the valid timespec we pass; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A random 64-bit id (HAL epoch, commander id), never 0. Seeded from the OS
/// (`RandomState`), the process id and the monotonic clock.
pub fn random_id() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0),
    );
    h.finish().max(1)
}

/// Zeroed value of a plain-old-data message (all fields zero is valid for every message).
pub trait Zeroed: Sized + Copy {
    /// All bytes zero.
    fn zeroed() -> Self {
        // SAFETY: every type implementing this trait is repr(C) with only integer, float and
        // array-of-those fields, for which the all-zero bit pattern is a valid value.
        unsafe { std::mem::zeroed() }
    }
}

impl Zeroed for RobotState {}
impl Zeroed for JointCommand {}
impl Zeroed for JointList {}
impl Zeroed for HalStatus {}
impl Zeroed for DaemonStatus {}
impl Zeroed for Telemetry {}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    /// Pins the layout: changing any of these numbers is a schema change and must bump
    /// SCHEMA_VERSION and the `_vN` type names of the changed types.
    /// Pins [`AppliedRequest`]'s layout (a `_v1` type: a change needs a new name).
    #[test]
    fn applied_request_layout_is_pinned() {
        assert_eq!(size_of::<control::ControlRequest>(), 104);
        assert_eq!(size_of::<AppliedRequest>(), 32 + 104);
        assert_eq!(align_of::<AppliedRequest>(), 8);
    }

    #[test]
    fn layout_is_pinned() {
        assert_eq!(SCHEMA_VERSION, 2);
        assert_eq!(size_of::<StateHeader>(), 72);
        assert_eq!(size_of::<JointState>(), 40);
        assert_eq!(size_of::<Imu>(), 80);
        assert_eq!(size_of::<GroundTruth>(), 216);
        assert_eq!(size_of::<RobotState>(), 72 + 80 + 216 + 40 * MAX_JOINTS);
        assert_eq!(size_of::<CommandHeader>(), 56);
        assert_eq!(size_of::<JointSetpoint>(), 48);
        assert_eq!(size_of::<JointCommand>(), 56 + 48 * MAX_JOINTS);
        assert_eq!(size_of::<JointInfo>(), 80);
        assert_eq!(size_of::<JointList>(), 40 + 80 * MAX_JOINTS);
        assert_eq!(size_of::<HalStatus>(), 168);
        assert_eq!(size_of::<PluginStatus>(), 32);
        assert_eq!(size_of::<DaemonStatus>(), 184 + 32 * MAX_PLUGINS);
        assert_eq!(size_of::<LegTelemetry>(), 176);
        assert_eq!(size_of::<Telemetry>(), 64 + 176 * MAX_LEGS);
        for align in [
            align_of::<RobotState>(),
            align_of::<JointCommand>(),
            align_of::<JointList>(),
            align_of::<HalStatus>(),
            align_of::<DaemonStatus>(),
            align_of::<Telemetry>(),
        ] {
            assert_eq!(align, 8);
        }
    }

    #[test]
    fn names_round_trip_and_overflow_is_refused() {
        let info = JointInfo::new("hip_yaw_1", -1.0, 1.0, 5.0, 300.0).unwrap();
        assert_eq!(info.name(), "hip_yaw_1");
        assert!(JointInfo::new(&"x".repeat(JOINT_NAME_LEN + 1), 0.0, 0.0, 0.0, 0.0).is_none());
        assert!(encode_name::<8>("a\0b").is_none());
        assert_eq!(decode_name(&[0xff, 0xfe, 0]), "");
    }

    #[test]
    fn unknown_wire_values_fail_safe() {
        assert_eq!(HalMode::from_u32(7), HalMode::Damp);
        assert_eq!(HalCause::from_u32(99), HalCause::DriveFault);
        assert_eq!(HalDampReason::from_u32(99), HalDampReason::NoHoldGains);
        assert_eq!(HalSafePolicy::from_u32(99), HalSafePolicy::Damp);
        for c in 0..6 {
            assert_eq!(HalCause::from_u32(c) as u32, c);
        }
        assert_eq!(JointMode::from_u32(7), None);
        assert_eq!(LoopState::from_u32(99), LoopState::Fault);
        assert_eq!(LoopState::from_u32(5), LoopState::Hold);
        assert_eq!(HoldCause::from_u32(99), HoldCause::ControllerError);
        for v in 0..=12 {
            assert_eq!(HoldCause::from_u32(v) as u32, v);
        }
    }

    #[test]
    fn setpoint_validation_rejects_non_finite_and_negative_gains() {
        let mut sp = JointSetpoint {
            mode: JointMode::Impedance as u32,
            kp: 10.0,
            kd: 1.0,
            ..JointSetpoint::OFF
        };
        assert!(sp.is_valid());
        sp.tau_ff = f64::NAN;
        assert!(!sp.is_valid());
        sp.tau_ff = 0.0;
        sp.kd = -1.0;
        assert!(!sp.is_valid());
        sp.kd = 1.0;
        sp.mode = 9;
        assert!(!sp.is_valid());
    }

    #[test]
    fn service_names_carry_the_prefix() {
        let n = ServiceNames::new("test_42/");
        assert_eq!(n.state, "test_42/robot/state");
        assert_eq!(n.command, "test_42/robot/command");
        assert_eq!(n.control, "test_42/daemon/control");
    }

    #[test]
    fn zeroed_messages_are_zero() {
        let s = RobotState::zeroed();
        assert_eq!(s.header.sequence, 0);
        assert_eq!(s.joints[MAX_JOINTS - 1].position, 0.0);
    }
}
