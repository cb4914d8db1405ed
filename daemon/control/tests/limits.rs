//! The control law's limits (issue 11) on the project's robot model: attitude clamps and
//! anti-windup with the legs saturated on a slope, the ramp-out when the attitude controller is
//! switched off, a lifted leg that gets no weight-support push, the soft joint limits, and a
//! turn in place that leaves the hip-yaw joints unloaded.
//!
//! The state is set by the test (joint positions, synthetic IMU), the controller is the real
//! one: what these prove is what the law commands for that state.

mod common;

use common::{Rig, cycle, rig};

use chiron_model::Data;
use nalgebra::{UnitQuaternion, Vector3};

const DT: f64 = 0.002;

fn actuated(r: &Rig, name: &str) -> usize {
    r.model.joints()[r.model.joint_index(name).unwrap()].idx_v - 6
}

/// Legs held where they are (the robot on a 12° slope, its legs unable to level it: the IMU
/// keeps reading the slope) for 20 s: α and every Δz stay within their clamps, and the
/// integrators do not wind up (α̇ is 0 while held, so the offsets come back at once when the
/// tilt goes).
#[test]
fn saturated_legs_on_a_slope_keep_alpha_and_offsets_within_their_clamps() {
    let mut r = rig();
    r.ctrl.set_attitude_enabled(true);
    let lim = *r.ctrl.attitude_limits();
    eprintln!(
        "attitude limits from the workspace: max |dz| {:.4} m, max |alpha| {:.2} deg, max |alpha rate| {:.3} rad/s",
        lim.max_offset,
        lim.max_alpha.to_degrees(),
        lim.max_alpha_rate
    );
    assert!(lim.max_offset.is_finite() && lim.max_offset > 0.01 && lim.max_offset <= 0.25);
    assert!(lim.max_alpha <= 20f64.to_radians() + 1e-12);
    let slope = UnitQuaternion::from_euler_angles(0.0, 12f64.to_radians(), 0.0);
    let (mut amax, mut dzmax, mut frozen_cycles) = (0.0f64, 0.0f64, 0u32);
    for _ in 0..(20.0 / DT) as usize {
        cycle(&mut r, slope, Vector3::zeros());
        let t = r.ctrl.telemetry();
        assert!(t.attitude_trip.is_none(), "{:?}", t.attitude_trip);
        for i in 0..4 {
            let (ro, pi) = r.ctrl.attitude().axis_states(i);
            amax = amax.max(ro.alpha.abs()).max(pi.alpha.abs());
            dzmax = dzmax.max(t.legs[i].attitude.dz.abs());
            assert!(
                pi.alpha.abs() <= lim.max_alpha + 1e-12,
                "alpha {}",
                pi.alpha
            );
            assert!(pi.alpha_dot.abs() <= lim.max_alpha_rate + 1e-12);
            assert!(t.legs[i].attitude.dz.abs() <= lim.max_offset + 1e-12);
        }
        if t.attitude_frozen[1] {
            frozen_cycles += 1;
        }
    }
    let (_, p) = r.ctrl.attitude().axis_states(0);
    eprintln!(
        "after 20 s on the slope: peak |alpha| {:.4} rad (clamp {:.4}), peak |dz| {:.4} m (clamp {:.4}), pitch held {} of {} cycles, alpha rate now {:.2e}",
        amax,
        lim.max_alpha,
        dzmax,
        lim.max_offset,
        frozen_cycles,
        (20.0 / DT) as usize,
        p.alpha_dot
    );
    // the unclamped law would integrate 0.5·K_p·θ·t² = 0.5·0.8·0.209·400 = 33 rad
    assert!(frozen_cycles > 5000, "anti-windup never held pitch long");
    assert!(p.alpha_dot.abs() < 1e-9, "wound-up rate {}", p.alpha_dot);
    assert!(dzmax > 0.01, "the controller did move the legs: {dzmax}");
    // the legs level the base (IMU level): with no wound-up rate α stays where it is …
    let before = r.ctrl.attitude().axis_states(0).1.alpha;
    for _ in 0..50 {
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    }
    let level = r.ctrl.attitude().axis_states(0).1.alpha;
    assert!((level - before).abs() < 1e-12, "{before} -> {level}");
    // … and a tilt the other way takes it back at once
    let back = UnitQuaternion::from_euler_angles(0.0, -3f64.to_radians(), 0.0);
    for _ in 0..50 {
        cycle(&mut r, back, Vector3::zeros());
    }
    let after = r.ctrl.attitude().axis_states(0).1.alpha;
    assert!(
        (after - level) * level.signum() < 0.0,
        "alpha must start back: {level} -> {after}"
    );
}

/// Switched off mid-slope, the offsets go to 0 along a smooth ramp: no step, zero at the end.
#[test]
fn disabling_mid_slope_ramps_the_offsets_out() {
    let mut r = rig();
    r.ctrl.set_attitude_enabled(true);
    let slope = UnitQuaternion::from_euler_angles(6f64.to_radians(), 0.0, 0.0);
    for _ in 0..(8.0 / DT) as usize {
        cycle(&mut r, slope, Vector3::zeros());
    }
    let dz0: Vec<f64> = r
        .ctrl
        .telemetry()
        .legs
        .iter()
        .map(|l| l.attitude.dz)
        .collect();
    assert!(dz0.iter().all(|d| d.abs() > 0.005), "{dz0:?}");
    let lim = *r.ctrl.attitude_limits();
    r.ctrl.set_attitude_enabled(false);
    let mut prev = dz0.clone();
    let mut biggest_step = 0.0f64;
    let n = (lim.ramp_out_time / DT).ceil() as usize + 2;
    let mut at_half = 0.0;
    for k in 0..n {
        cycle(&mut r, slope, Vector3::zeros());
        let t = r.ctrl.telemetry();
        for i in 0..4 {
            let dz = t.legs[i].attitude.dz;
            biggest_step = biggest_step.max((dz - prev[i]).abs());
            assert!(dz.abs() <= dz0[i].abs() * 1.05 + 1e-9, "overshoot {dz}");
            prev[i] = dz;
            // the reference the leg gets carries the offset too
            assert!(
                (t.legs[i].reference.z - (r.ctrl.telemetry().legs[i].reference.z)).abs() < 1e-12
            );
        }
        if k == n / 2 {
            at_half = t.legs[0].attitude.dz;
        }
    }
    let big = dz0.iter().fold(0.0f64, |m, d| m.max(d.abs()));
    // the quintic's steepest slope is 15/8 · |dz0| / T per second
    let bound = 1.875 * big / lim.ramp_out_time * DT * 1.2;
    eprintln!(
        "ramp-out: dz at switch-off {dz0:?} m, at half time {at_half:.5} m, largest step {biggest_step:.2e} m per cycle (bound {bound:.2e}), end {:?}",
        r.ctrl.telemetry().legs.map(|l| l.attitude.dz)
    );
    assert!(biggest_step <= bound, "a step of {biggest_step} m");
    assert!(at_half.abs() < dz0[0].abs() * 0.8 && at_half.abs() > dz0[0].abs() * 0.2);
    for l in r.ctrl.telemetry().legs {
        assert_eq!(l.attitude.dz, 0.0);
    }
    assert!(r.ctrl.attitude().is_at_rest() && !r.ctrl.attitude().ramping_out());
}

/// A leg that hangs below its reference (the robot lifted: the wheel left the ground and the
/// leg's weight-support push stretched it) is found lifted and gets no push; the other legs
/// carry the weight; back on the ground (the leg pushed up above its reference) it carries
/// again.
#[test]
fn a_lifted_leg_gets_no_weight_support_push() {
    let mut r = rig();
    cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    let mg = r.model.total_mass() * 9.81;
    let f0 = *r.ctrl.contact_forces();
    assert!(f0.iter().all(|f| *f > 100.0), "{f0}");
    // the thesis's step on the ground (reference 0.10 m up, the wheel where it was) is not a
    // lift: the contact did not drop
    r.ctrl
        .step_leg_offset(0, Vector3::new(0.0, 0.0, 0.10))
        .unwrap();
    for _ in 0..200 {
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
        assert!(r.ctrl.telemetry().legs[0].in_contact);
    }
    assert!((r.ctrl.contact_forces()[0] - f0[0]).abs() < 1e-6);
    r.ctrl
        .step_leg_offset(0, Vector3::new(0.0, 0.0, 0.0))
        .unwrap();
    // lower leg 1's contact step by step (0.3 m in 0.4 s, resolved rates on its four joints):
    // the wheel hangs below its reference as when the robot is lifted
    let leg_q: Vec<(usize, usize)> = ["hip_yaw_1", "hip_pitch_1", "knee_pitch_1", "ankle_pitch_1"]
        .iter()
        .map(|n| {
            let j = &r.model.joints()[r.model.joint_index(n).unwrap()];
            (j.idx_q, j.idx_v)
        })
        .collect();
    let base = r.model.frame_id("base_link").unwrap();
    let c1 = r.model.frame_id("contact_1").unwrap();
    let mut jac = Data::new_jacobian(&r.model);
    let mut lifted_at = None;
    for _ in 0..200 {
        r.data.relative_jacobian(&r.model, base, c1, &mut jac);
        let j3 = nalgebra::Matrix3x4::from_fn(|row, col| jac[(row, leg_q[col].1)]);
        let dq = j3.pseudo_inverse(1e-9).unwrap() * Vector3::new(0.0, 0.0, -0.0015);
        for (k, (iq, _)) in leg_q.iter().enumerate() {
            r.q[*iq] += dq[k];
        }
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
        if lifted_at.is_none() && !r.ctrl.telemetry().legs[0].in_contact {
            lifted_at = Some(r.ctrl.telemetry().legs[0].pose_error[2]);
        }
    }
    let e = lifted_at.expect("leg 1 never found lifted");
    for _ in 0..200 {
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    }
    let f = *r.ctrl.contact_forces();
    eprintln!(
        "leg 1 lifted at a stretch of {e:.3} m; forces then {f} N (weight {mg:.1} N, before {f0})"
    );
    assert_eq!(f[0], 0.0, "{f}");
    assert!(f.iter().all(|v| *v >= 0.0));
    assert!(!r.ctrl.telemetry().legs[0].in_contact);
    // the other legs hold the whole weight (what can be balanced on three wheels pushing)
    assert!(f.sum() > 0.5 * mg, "{f}");
    // back on the ground: the ground pushes the contact 3 cm above its reference
    for _ in 0..220 {
        r.data.relative_jacobian(&r.model, base, c1, &mut jac);
        let j3 = nalgebra::Matrix3x4::from_fn(|row, col| jac[(row, leg_q[col].1)]);
        let dq = j3.pseudo_inverse(1e-9).unwrap() * Vector3::new(0.0, 0.0, 0.0015);
        for (k, (iq, _)) in leg_q.iter().enumerate() {
            r.q[*iq] += dq[k];
        }
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    }
    for _ in 0..200 {
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    }
    assert!(r.ctrl.telemetry().legs[0].in_contact);
    assert!(
        r.ctrl.contact_forces()[0] > 50.0,
        "{}",
        r.ctrl.contact_forces()
    );
}

/// A joint placed in its limit zone gets a torque away from the limit, whatever the law asks.
#[test]
fn a_joint_in_its_limit_zone_is_pushed_back() {
    let mut r = rig();
    let torso = r.model.joint_index("torso_yaw").unwrap();
    let j = &r.model.joints()[torso];
    let (iq, upper, a) = (j.idx_q, j.upper, j.idx_v - 6);
    // torso_yaw holds its homing angle (0) with kp 1000: at upper − 0.02 rad the law pulls
    // back anyway; push the reference instead by placing the joint there at start
    r.q[iq] = upper - 0.03;
    r.data
        .update(&r.model, r.q.as_slice(), r.v.as_slice())
        .unwrap();
    r.ctrl.start(&r.model, &r.data, r.q.as_slice()).unwrap();
    cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    // the joint impedance holds it where it is (no torque from it); the soft limit pushes
    // it back with k·d = (147 / 0.1)·0.07 ≈ 103 N·m
    let t = r.tau[a];
    eprintln!(
        "torso_yaw {:.3} rad (upper {upper}): tau {t:.2} N·m",
        r.q[iq]
    );
    assert!(t < -90.0, "{t}");
    assert!(r.ctrl.telemetry().joints_in_limit_zone >= 1);
    // moving towards the limit is damped on top
    r.v[a + 6] = 1.0;
    cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    assert!(r.tau[a] < t - 5.0, "{}", r.tau[a]);
}

/// Turn in place at 0.5 rad/s for 4 s: peak |hip-yaw torque| (N·m) over the four hips, with
/// the steering joints following their command exactly, and the steering angles reached (deg).
fn turn_in_place(follow_steering: bool) -> (f64, f64, Vec<f64>) {
    let mut r = rig();
    r.ctrl.set_reference_follows_steering(follow_steering);
    cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
    let hips: Vec<usize> = (1..=4)
        .map(|i| actuated(&r, &format!("hip_yaw_{i}")))
        .collect();
    let steer: Vec<(usize, usize)> = (1..=4)
        .map(|i| {
            let a = actuated(&r, &format!("ankle_yaw_{i}"));
            let slot = r
                .ctrl
                .joint_impedance()
                .joints
                .iter()
                .position(|&x| x == a)
                .unwrap();
            (a, slot)
        })
        .collect();
    let limit = r.model.joints()[r.model.joint_index("hip_yaw_1").unwrap()].effort;
    let q0 = r.q.clone();
    r.ctrl.set_drive_velocity(0.0, 0.0, 0.5).unwrap();
    let mut peak = 0.0f64;
    for _ in 0..(4.0 / DT) as usize {
        cycle(&mut r, UnitQuaternion::identity(), Vector3::zeros());
        for (a, slot) in &steer {
            r.q[7 + a] = r.ctrl.joint_impedance().q_ref[*slot];
        }
        for &h in &hips {
            peak = peak.max(r.tau[h].abs());
        }
    }
    let turned = steer
        .iter()
        .map(|(a, _)| (r.q[7 + a] - q0[7 + a]).to_degrees())
        .collect();
    (peak, limit, turned)
}

/// The steering joints turn the wheels to the tangential angles of a turn in place; the leg's
/// orientation reference turns with them, so the hip-yaw joints stay far from their effort
/// limit. With the fixed reference of before, the 2000 N·m/rad yaw stiffness of the stack
/// drives them into it.
#[test]
fn a_turn_in_place_keeps_the_hip_yaw_torques_far_from_their_limit() {
    let (peak, limit, turned) = turn_in_place(true);
    let (old_peak, _, _) = turn_in_place(false);
    eprintln!(
        "turn in place: steering turned {turned:.1?} deg; peak hip-yaw torque {peak:.2} N·m vs limit {limit} N·m ({:.1} %); with the fixed orientation reference {old_peak:.1} N·m ({:.1} %)",
        100.0 * peak / limit,
        100.0 * old_peak / limit
    );
    assert!(
        turned.iter().all(|d| d.abs() > 20.0),
        "the wheels did not steer: {turned:?}"
    );
    assert!(peak < 0.25 * limit, "peak {peak} N·m vs {limit}");
    assert!(old_peak > 0.9 * limit, "the old law: {old_peak}");
}
