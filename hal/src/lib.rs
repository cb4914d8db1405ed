//! The HAL-side runtime of Chiron, shared by every HAL process (dummy, MuJoCo sim, CAN).
//!
//! A HAL owns the control clock. Each period it publishes one [`RobotState`] sample and
//! notifies, then takes the daemon's [`JointCommand`](chiron_ipc_types::JointCommand) whose
//! sequence matches, applies the joint drive law
//! (`tau = tau_ff + kp (q_ref - q) + kd (qd_ref - qd)`, clamped to each joint's effort limit)
//! and enforces the command-timeout policy: a missing or stale command → hold the last
//! one for `hold_cycles` periods → **HAL hold** (position hold at the posture measured at entry
//! with the robot's hold gains, ramped in from the applied torque; also entered at once on a
//! non-finite command or a drive fault) → after `safe_hold_s`, under policy `damp`, **HAL damp**
//! (damping only) — until a fresh command arrives ([`timeout`]).
//!
//! A concrete HAL implements [`RobotBackend`] (read sensors, advance one period under given
//! set-points) and hands it to [`runtime::run`], which does the ports, pacing, timeout policy,
//! counters and clean shutdown.
//!
//! Modules: [`timeout`] (hold/safe states, miss accounting), [`runtime`] (the cycle),
//! [`robot`] (URDF joint list, hold gains), [`cli`] (flags every HAL binary shares),
//! [`commander`] (who commands), [`dummy`] (the dummy robot). Re-exported from
//! `chiron-ipc-types`: [`drive`] (drive law, clamps), [`ports`] (the HAL's iceoryx2 ports),
//! [`defaults`] (built-in robot). The monotonic clock, RT thread set-up and logging set-up are
//! in `chiron-rt`.

pub mod cli;
pub mod commander;
pub mod dummy;
pub mod robot;
pub mod runtime;
pub mod timeout;

/// The built-in robot description (no file needed), shared with the daemon.
pub use chiron_ipc_types::defaults;
/// The drive law and effort clamp: the meaning of a [`JointSetpoint`], defined next to the
/// message in `chiron-ipc-types` because the daemon uses it too.
pub use chiron_ipc_types::drive;
/// The HAL end of the iceoryx2 services (state out, command in, joint list, status).
pub use chiron_ipc_types::hal_ports as ports;

pub use chiron_ipc_types as ipc;
use chiron_ipc_types::{JointInfo, JointSetpoint, RobotState};

/// What a concrete HAL (dummy, simulator, CAN bus) provides to the shared runtime.
///
/// The runtime calls, once per control period: [`RobotBackend::read_state`] → publish →
/// wait for the command → [`RobotBackend::advance`] with the set-points the timeout policy
/// chose. Implementations must not block longer than a period in either call.
pub trait RobotBackend {
    /// Short kind name published in the joint list ("dummy", "sim", "can").
    fn kind(&self) -> &'static str;

    /// The joints in the order of every state and command sample (names, limits).
    fn joints(&self) -> &[JointInfo];

    /// Fills joints, IMU, ground truth, `header.flags` (IMU/ground-truth bits) and
    /// `header.hal_time_s` of `state`. The runtime fills the rest of the header. Every joint's
    /// `applied_effort` must be the effort applied (or demanded from the drive) in the last
    /// period after the drive law and effort clamp: HAL hold ramps in from it, and the daemon
    /// starts its ramps from it.
    fn read_state(&mut self, state: &mut RobotState);

    /// Advances the robot by one control period of `period_s` seconds under `setpoints`
    /// (one per joint, in joint order, already validated: finite values, known modes; in HAL
    /// hold and HAL damp they are the hold/damping impedance set-points). Simulators integrate;
    /// hardware HALs send
    /// the set-points to the drives. Use [`drive::joint_effort`] to evaluate the drive law.
    fn advance(&mut self, setpoints: &[JointSetpoint], period_s: f64);

    /// HAL-specific counters merged into the published [`chiron_ipc_types::HalStatus`]
    /// (malformed frames, bus errors, drive faults). Default: nothing to add.
    fn fill_status(&self, _status: &mut chiron_ipc_types::HalStatus) {}

    /// True when the backend itself requires the safe state (e.g. a drive fault on the bus):
    /// HAL hold with cause [`chiron_ipc_types::HalCause::DriveFault`]. Default: never.
    fn requires_safe_mode(&self) -> bool {
        false
    }
}
