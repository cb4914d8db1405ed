//! Command assembly: the cycle's model-order set-points become the HAL-order joint command,
//! with the limits every command passes whoever produced it — position references clamped to
//! the joint range, feed-forward torques to the URDF effort limit, and the final torque-rate
//! limit ([`RateLimiter`], bumpless from the torque the HAL applied). Joints the model does not
//! map get the safe set-point; so does any set-point that is not valid after the limits.

use crate::robot::{JointMap, RobotDescription};
use crate::safety::RateLimiter;
use chiron_ipc_types::drive::{clamp_effort, safe_setpoint};
use chiron_ipc_types::{
    HalMode, JointCommand, JointMode, JointSetpoint, MAX_JOINTS, SCHEMA_VERSION, StateHeader,
};

/// What one cycle's command is assembled from (model order, first `map.count` joints).
pub struct CycleSetpoints<'a> {
    /// Set-points from the plugins or the hold.
    pub out: &'a [JointSetpoint],
    /// Measured positions, rad.
    pub q: &'a [f64],
    /// Measured velocities, rad/s.
    pub qd: &'a [f64],
    /// Torque the HAL applied last cycle, N·m.
    pub applied: &'a [f64],
}

/// The cycle's constants of the assembly.
#[derive(Debug, Clone, Copy)]
pub struct Settings {
    /// Damping of the safe set-point, N·m·s/rad.
    pub safe_damping: f64,
    /// The HAL's period, ns.
    pub period_ns: u64,
}

/// Fills `command` (HAL order, `header.joint_count` joints) from `sp`: limits applied, model
/// order → HAL order through `map`, unmapped joints given the safe set-point. The rate
/// limiter advances by one period; it passes the HAL's applied torque on only while the HAL
/// applies commands (mode normal).
pub fn assemble(
    command: &mut JointCommand,
    header: &StateHeader,
    map: &JointMap,
    robot: &RobotDescription,
    limiter: &mut RateLimiter,
    settings: Settings,
    sp: CycleSetpoints<'_>,
) {
    let Settings {
        safe_damping,
        period_ns,
    } = settings;
    let n_hal = (header.joint_count as usize).min(MAX_JOINTS);
    let safe = safe_setpoint(safe_damping);
    for s in &mut command.joints[..n_hal] {
        *s = safe;
    }
    let period_s = period_ns as f64 * 1e-9;
    limiter.begin_cycle(
        period_s,
        HalMode::from_u32(header.hal_mode) == HalMode::Normal,
    );
    for m in 0..map.count {
        let info = &robot.joints[m];
        let mut s = sp.out[m];
        if !s.is_valid() {
            // only reachable through a hold output bug: never send it
            s = safe;
        }
        let mode = JointMode::from_u32(s.mode);
        if mode == Some(JointMode::Impedance)
            && info.position_min <= info.position_max
            && s.q_ref.is_finite()
        {
            s.q_ref = s.q_ref.clamp(info.position_min, info.position_max);
        }
        if mode == Some(JointMode::Torque) {
            s.tau_ff = clamp_effort(s.tau_ff, info.effort_max);
        }
        limiter.limit(m, &mut s, sp.q[m], sp.qd[m], sp.applied[m], info.effort_max);
        if !s.is_valid() {
            s = safe;
        }
        command.joints[map.model_to_hal[m] as usize] = s;
    }
    command.header.joint_count = n_hal as u32;
}

/// Fills `command` with the safe set-point (damping `safe_damping`, N·m·s/rad) for `n_hal`
/// joints (a HAL whose joints the model cannot map).
pub fn assemble_safe(command: &mut JointCommand, n_hal: usize, safe_damping: f64) {
    let safe = safe_setpoint(safe_damping);
    for s in &mut command.joints[..n_hal] {
        *s = safe;
    }
    command.header.joint_count = n_hal as u32;
}

/// Stamps `command` as the answer to the state with `header`, from `commander_id`,
/// published at `stamp_ns` (monotonic).
pub fn stamp(command: &mut JointCommand, header: &StateHeader, commander_id: u64, stamp_ns: u64) {
    command.header.schema_version = SCHEMA_VERSION;
    command.header.hal_epoch = header.hal_epoch;
    command.header.sequence = header.sequence;
    command.header.state_stamp_ns = header.stamp_ns;
    command.header.commander_id = commander_id;
    command.header.stamp_ns = stamp_ns;
}

/// Field-by-field equality of two set-points (the wire type has no `PartialEq`).
#[cfg(test)]
pub(crate) fn same_setpoint(a: &JointSetpoint, b: &JointSetpoint) -> bool {
    a.mode == b.mode
        && a.tau_ff.to_bits() == b.tau_ff.to_bits()
        && a.q_ref.to_bits() == b.q_ref.to_bits()
        && a.qd_ref.to_bits() == b.qd_ref.to_bits()
        && a.kp.to_bits() == b.kp.to_bits()
        && a.kd.to_bits() == b.kd.to_bits()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DaemonConfig;
    use crate::safety::SafetySettings;
    use chiron_ipc_types::{JointList, RobotState, Zeroed};

    fn robot() -> RobotDescription {
        let cfg = DaemonConfig::parse("plugins: {}\n", "t.yaml").unwrap();
        RobotDescription::load(&cfg).unwrap()
    }

    /// The robot's joints, published by the HAL in reverse order.
    fn reversed(robot: &RobotDescription) -> (JointMap, StateHeader) {
        let n = robot.joints.len();
        let mut list = JointList::zeroed();
        list.schema_version = SCHEMA_VERSION;
        list.joint_count = n as u32;
        for (h, j) in robot.joints.iter().rev().enumerate() {
            list.joints[h] = *j;
        }
        let map = JointMap::build(robot, &list).unwrap();
        let mut header = RobotState::zeroed().header;
        header.joint_count = n as u32;
        header.hal_mode = HalMode::Normal as u32;
        (map, header)
    }

    /// The command [`assemble`] makes of `out` with the joints at rest at q = 0 and `applied`
    /// the torques applied last cycle (N·m), safe damping 20 N·m·s/rad, a 2 ms period.
    fn assemble_at_rest(
        robot: &RobotDescription,
        (map, header): (&JointMap, &StateHeader),
        limiter: &mut RateLimiter,
        out: &[JointSetpoint],
        applied: &[f64],
    ) -> JointCommand {
        let zeros = vec![0.0; robot.joints.len()];
        let mut command = JointCommand::zeroed();
        assemble(
            &mut command,
            header,
            map,
            robot,
            limiter,
            Settings {
                safe_damping: 20.0,
                period_ns: 2_000_000,
            },
            CycleSetpoints {
                out,
                q: &zeros,
                qd: &zeros,
                applied,
            },
        );
        command
    }

    #[test]
    fn limits_apply_and_model_order_becomes_hal_order() {
        let robot = robot();
        let n = robot.joints.len();
        let (map, header) = reversed(&robot);
        let mut settings = SafetySettings::defaults();
        settings.torque_rate = [f64::INFINITY; MAX_JOINTS];
        let mut limiter = RateLimiter::new(&settings);
        // joint 0: a position reference far past its limit; joint 1: a torque past its
        // effort limit; joint 2: a NaN (replaced by the safe set-point)
        let bounded = (0..n)
            .find(|&m| robot.joints[m].position_max.is_finite())
            .unwrap();
        let mut out = vec![safe_setpoint(1.0); n];
        out[bounded] = JointSetpoint {
            mode: JointMode::Impedance as u32,
            q_ref: 1e3,
            kp: 100.0,
            ..JointSetpoint::OFF
        };
        let torque_joint = (bounded + 1) % n;
        out[torque_joint] = JointSetpoint {
            mode: JointMode::Torque as u32,
            tau_ff: 1e9,
            ..JointSetpoint::OFF
        };
        let nan_joint = (bounded + 2) % n;
        out[nan_joint].kd = f64::NAN;
        let mut applied = vec![0.0; n];
        applied[torque_joint] = robot.joints[torque_joint].effort_max;
        let command = assemble_at_rest(&robot, (&map, &header), &mut limiter, &out, &applied);
        assert_eq!(command.header.joint_count, n as u32);
        let hal = |m: usize| command.joints[n - 1 - m];
        assert_eq!(hal(bounded).q_ref, robot.joints[bounded].position_max);
        assert_eq!(
            hal(torque_joint).tau_ff,
            robot.joints[torque_joint].effort_max
        );
        // the safe set-point (its q_ref, irrelevant at kp = 0, clamped into the joint's range)
        let s = hal(nan_joint);
        assert_eq!(
            (s.mode, s.kp, s.kd, s.tau_ff, s.qd_ref),
            (JointMode::Impedance as u32, 0.0, 20.0, 0.0, 0.0)
        );
        assert!(command.joints[..n].iter().all(|s| s.is_valid()));
    }

    #[test]
    fn the_rate_limit_starts_from_the_applied_torque() {
        let robot = robot();
        let n = robot.joints.len();
        let (map, header) = reversed(&robot);
        let settings = SafetySettings::defaults();
        let mut limiter = RateLimiter::new(&settings);
        let m = (0..n).find(|&m| robot.joints[m].effort_max > 10.0).unwrap();
        let mut out = vec![safe_setpoint(1.0); n];
        out[m] = JointSetpoint {
            mode: JointMode::Torque as u32,
            tau_ff: 10.0,
            ..JointSetpoint::OFF
        };
        let command = assemble_at_rest(&robot, (&map, &header), &mut limiter, &out, &vec![0.0; n]);
        let step = limiter.rate(m) * 2e-3 * crate::safety::LIMITER_SHARE;
        let tau = command.joints[n - 1 - m].tau_ff;
        assert!(step < 10.0, "the default rate limits a 10 N·m step");
        assert!(
            (tau - step).abs() < 1e-9,
            "tau {tau}, one period's step {step}"
        );
    }

    #[test]
    fn the_stamp_echoes_the_state() {
        let mut header = RobotState::zeroed().header;
        header.hal_epoch = 9;
        header.sequence = 77;
        header.stamp_ns = 123;
        let mut command = JointCommand::zeroed();
        assemble_safe(&mut command, 3, 5.0);
        stamp(&mut command, &header, 42, 456);
        let h = command.header;
        assert_eq!(
            (
                h.schema_version,
                h.hal_epoch,
                h.sequence,
                h.state_stamp_ns,
                h.commander_id,
                h.stamp_ns,
                h.joint_count
            ),
            (SCHEMA_VERSION, 9, 77, 123, 42, 456, 3)
        );
        assert!(
            command.joints[..3]
                .iter()
                .all(|s| same_setpoint(s, &safe_setpoint(5.0)))
        );
    }
}
