//! The meaning of a [`JointSetpoint`]: the joint drive law every HAL applies, the effort clamp
//! and the safe-mode set-point. It lives next to the message because both sides use it: the
//! HALs to drive their joints, the daemon to predict the torque its command will produce.
//!
//! `tau = tau_ff + kp (q_ref - q) + kd (qd_ref - qd)`, clamped to ±`effort_max` — the joint
//! impedance a CENTAURO drive runs on its motor board.

use crate::{JointMode, JointSetpoint};

/// Effort (N·m for revolute, N for prismatic joints) the drive law produces for set-point `sp`
/// at position `q` (rad) and velocity `qd` (rad/s), clamped to ±`effort_max`. A non-finite
/// result (e.g. a NaN measured state) yields 0: a drive never outputs NaN.
pub fn joint_effort(sp: &JointSetpoint, q: f64, qd: f64, effort_max: f64) -> f64 {
    let tau = match JointMode::from_u32(sp.mode) {
        Some(JointMode::Torque) => sp.tau_ff,
        Some(JointMode::Impedance) => sp.tau_ff + sp.kp * (sp.q_ref - q) + sp.kd * (sp.qd_ref - qd),
        Some(JointMode::Off) | None => 0.0,
    };
    clamp_effort(tau, effort_max)
}

/// Clamps `tau` to ±`effort_max` (a non-positive or non-finite limit means "no effort at all");
/// NaN becomes 0.
pub fn clamp_effort(tau: f64, effort_max: f64) -> f64 {
    if !tau.is_finite() || effort_max.is_nan() || effort_max <= 0.0 {
        return 0.0;
    }
    tau.clamp(-effort_max, effort_max)
}

/// The safe-mode set-point: zero feed-forward, zero stiffness, damping `kd` (N·m·s/rad) towards
/// zero velocity.
pub fn safe_setpoint(kd: f64) -> JointSetpoint {
    JointSetpoint {
        mode: JointMode::Impedance as u32,
        kd,
        ..JointSetpoint::OFF
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imp(tau_ff: f64, q_ref: f64, qd_ref: f64, kp: f64, kd: f64) -> JointSetpoint {
        JointSetpoint {
            mode: JointMode::Impedance as u32,
            reserved: 0,
            tau_ff,
            q_ref,
            qd_ref,
            kp,
            kd,
        }
    }

    #[test]
    fn impedance_law_matches_hand_computation() {
        // 1 + 100 (0.5 - 0.25) + 10 (0 - 2) = 1 + 25 - 20 = 6
        assert_eq!(
            joint_effort(&imp(1.0, 0.5, 0.0, 100.0, 10.0), 0.25, 2.0, 50.0),
            6.0
        );
    }

    #[test]
    fn effort_is_clamped_both_ways() {
        assert_eq!(
            joint_effort(&imp(0.0, 10.0, 0.0, 1000.0, 0.0), 0.0, 0.0, 80.0),
            80.0
        );
        assert_eq!(
            joint_effort(&imp(-500.0, 0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 80.0),
            -80.0
        );
    }

    #[test]
    fn torque_and_off_modes() {
        let mut sp = imp(3.0, 1.0, 1.0, 100.0, 100.0);
        sp.mode = JointMode::Torque as u32;
        assert_eq!(joint_effort(&sp, 0.0, 0.0, 10.0), 3.0);
        sp.mode = JointMode::Off as u32;
        assert_eq!(joint_effort(&sp, 0.0, 0.0, 10.0), 0.0);
        sp.mode = 77;
        assert_eq!(joint_effort(&sp, 0.0, 0.0, 10.0), 0.0);
    }

    #[test]
    fn nan_never_reaches_a_drive() {
        assert_eq!(
            joint_effort(&imp(f64::NAN, 0.0, 0.0, 0.0, 0.0), 0.0, 0.0, 10.0),
            0.0
        );
        assert_eq!(
            joint_effort(&imp(0.0, 0.0, 0.0, 10.0, 0.0), f64::NAN, 0.0, 10.0),
            0.0
        );
        assert_eq!(
            joint_effort(&imp(0.0, 0.0, 0.0, 0.0, 1.0), 0.0, f64::INFINITY, 10.0),
            0.0
        );
        assert_eq!(clamp_effort(5.0, f64::NAN), 0.0);
    }

    #[test]
    fn safe_setpoint_only_damps() {
        let sp = safe_setpoint(20.0);
        assert_eq!(joint_effort(&sp, 1.0, 0.5, 100.0), -10.0);
        assert_eq!(joint_effort(&sp, -3.0, 0.0, 100.0), 0.0);
    }
}
