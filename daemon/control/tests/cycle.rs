//! The full control cycle on the project's robot model.

mod common;

use common::{Rig, rig};

use chiron_control::bench::{bench_cycle, builtin_homing, homing_configuration, percentile};
use chiron_control::suspension::relative_jdot_v;
use chiron_model::{Data, LoadOptions, Model};
use nalgebra::{DVector, UnitQuaternion, Vector3};

/// One control cycle, the IMU reading `imu` and no angular velocity.
fn cycle(r: &mut Rig, imu: UnitQuaternion<f64>) {
    common::cycle(r, imu, Vector3::zeros());
}

#[test]
fn contact_forces_at_homing_sum_to_weight_and_favour_legs_near_the_com() {
    let mut r = rig();
    cycle(&mut r, UnitQuaternion::identity());
    let f = *r.ctrl.contact_forces();
    let mg = r.model.total_mass() * 9.81;
    assert!((f.sum() - mg).abs() < 1e-6 * mg, "{f} vs {mg}");
    // horizontal distance of each contact to the COM
    let com = r.data.com();
    let mut d = [0.0; 4];
    for (i, name) in ["contact_1", "contact_2", "contact_3", "contact_4"]
        .iter()
        .enumerate()
    {
        let id = r.model.frame_id(name).unwrap();
        let p = r.data.frame_pose(&r.model, id).translation;
        d[i] = ((p.x - com.x).powi(2) + (p.y - com.y).powi(2)).sqrt();
        assert!(f[i] > 0.0, "leg {i} must push: {f}");
    }
    for i in 0..4 {
        for j in 0..4 {
            if d[i] < d[j] - 1e-4 {
                assert!(
                    f[i] > f[j],
                    "leg {i} (d {}) nearer than leg {j} (d {}) but {f}",
                    d[i],
                    d[j]
                );
            }
        }
    }
    // the COM is forward of the pelvis: the front legs (1, 2) carry more
    assert!(f[0] > f[2] && f[1] > f[3], "{f}");
}

#[test]
fn static_torques_balance_gravity_with_the_estimated_contacts() {
    // at rest on the references, eq. 3.21 gives τ = g_a − J_c,aᵀ F_c; the whole static
    // equation g = [0; τ] + J_cᵀ F_c (eq. 3.25) must then hold on every row
    let mut r = rig();
    cycle(&mut r, UnitQuaternion::identity());
    let nv = r.model.nv();
    let g = r.data.gravity_forces().clone();
    let f = *r.ctrl.contact_forces();
    let mut jac = Data::new_jacobian(&r.model);
    let mut resid = g.clone();
    for a in 0..r.tau.len() {
        resid[6 + a] -= r.tau[a];
    }
    for (i, name) in ["contact_1", "contact_2", "contact_3", "contact_4"]
        .iter()
        .enumerate()
    {
        let id = r.model.frame_id(name).unwrap();
        r.data.frame_jacobian(&r.model, id, &mut jac);
        for c in 0..nv {
            resid[c] -= jac[(2, c)] * f[i];
        }
    }
    assert!(resid.norm() < 1e-6 * g.norm(), "residual {resid}");
    // and the legs really are loaded: knee torques are far from zero
    let knee = r.model.joints()[r.model.joint_index("knee_pitch_1").unwrap()].idx_v - 6;
    assert!(r.tau[knee].abs() > 10.0, "{}", r.tau[knee]);
}

#[test]
fn relative_jdot_v_matches_finite_difference() {
    let model = Model::from_urdf_file(common::project_urdf(), &LoadOptions::default()).unwrap();
    let mut data = Data::new(&model);
    let mut q = homing_configuration(&model, &builtin_homing());
    q[3] = 0.05; // tilted, rotating base too
    let mut v = DVector::zeros(model.nv());
    for i in 0..model.nv() {
        v[i] = 0.3 * ((i as f64) * 0.7).sin();
    }
    let base = model.frame_id("base_link").unwrap();
    let c = model.frame_id("contact_2").unwrap();
    data.update(&model, q.as_slice(), v.as_slice()).unwrap();
    let an = relative_jdot_v(&data, &model, base, c);
    let dt = 1e-6;
    let mut jac = Data::new_jacobian(&model);
    let mut qp = q.clone();
    let mut qm = q.clone();
    assert!(model.integrate(q.as_slice(), v.as_slice(), dt, qp.as_mut_slice()));
    assert!(model.integrate(q.as_slice(), v.as_slice(), -dt, qm.as_mut_slice()));
    data.update_kinematics(&model, qp.as_slice(), v.as_slice())
        .unwrap();
    data.relative_jacobian(&model, base, c, &mut jac);
    let xp = &jac * &v;
    data.update_kinematics(&model, qm.as_slice(), v.as_slice())
        .unwrap();
    data.relative_jacobian(&model, base, c, &mut jac);
    let xm = &jac * &v;
    let fd = (xp - xm) / (2.0 * dt);
    assert!(
        (fd - an).norm() < 1e-5 * an.norm().max(1.0),
        "fd {fd} vs {an}"
    );
}

#[test]
fn step_reference_is_filtered_and_the_spring_pulls_towards_it() {
    let mut r = rig();
    cycle(&mut r, UnitQuaternion::identity());
    let before = r.ctrl.telemetry().legs[0];
    assert!(before.pose_error.norm() < 1e-9, "{}", before.pose_error);
    // the thesis's step: +0.10 m in z
    r.ctrl
        .set_leg_offset(0, Vector3::new(0.0, 0.0, 0.10))
        .unwrap();
    cycle(&mut r, UnitQuaternion::identity());
    let t = r.ctrl.telemetry().legs[0];
    // reference filter: rate 10/s, dt 2 ms → α = 1 − e^−0.02
    let alpha = 1.0 - (-0.02f64).exp();
    assert!(
        (t.pose_error[2] - alpha * 0.10).abs() < 1e-9,
        "{}",
        t.pose_error
    );
    // F_z = k_z x̃_z (at rest, no bias): 3000 N/m · α · 0.1 m
    assert!(
        (t.wrench[2] - 3000.0 * alpha * 0.10).abs() < 1e-6,
        "{}",
        t.wrench
    );
    assert!(r.ctrl.telemetry().legs[1].pose_error.norm() < 1e-9);
}

#[test]
fn a_stepped_reference_jumps_at_once() {
    let mut r = rig();
    cycle(&mut r, UnitQuaternion::identity());
    r.ctrl
        .step_leg_offset(0, Vector3::new(0.0, 0.0, 0.10))
        .unwrap();
    cycle(&mut r, UnitQuaternion::identity());
    let t = r.ctrl.telemetry().legs[0];
    // the whole 0.10 m in the first cycle, so F_z = k_z · 0.1 m at rest
    assert!((t.pose_error[2] - 0.10).abs() < 1e-9, "{}", t.pose_error);
    assert!((t.wrench[2] - 3000.0 * 0.10).abs() < 1e-6, "{}", t.wrench);
    assert!(r.ctrl.step_leg_offset(7, Vector3::zeros()).is_err());
}

#[test]
fn gain_changes_are_filtered_and_invalid_gains_refused() {
    let mut r = rig();
    let mut g = r.ctrl.leg_gains(2).unwrap();
    let k0 = g.stiffness[2];
    g.stiffness[2] = 7000.0;
    r.ctrl.set_leg_gains(2, g).unwrap();
    cycle(&mut r, UnitQuaternion::identity());
    let alpha = 1.0 - (-0.01f64).exp(); // gain filter rate 5/s
    let k1 = r.ctrl.leg_gains(2).unwrap().stiffness[2];
    assert!((k1 - (k0 + alpha * (7000.0 - k0))).abs() < 1e-9, "{k1}");
    let mut bad = g;
    bad.stiffness[0] = f64::NAN;
    assert!(r.ctrl.set_leg_gains(2, bad).is_err());
    bad.stiffness[0] = -1.0;
    assert!(r.ctrl.set_leg_gains(2, bad).is_err());
    assert!(r.ctrl.set_leg_gains(7, g).is_err());
}

#[test]
fn attitude_moves_references_and_trips_on_the_safety_limit() {
    let mut r = rig();
    r.ctrl.set_attitude_enabled(true);
    // base rolled 0.1 rad (left side up): left legs' (1, 3) contacts rise, right legs' sink
    for _ in 0..50 {
        cycle(&mut r, UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0));
    }
    let t = *r.ctrl.telemetry();
    assert!(t.attitude_trip.is_none());
    assert!((t.roll_pitch.0 - 0.1).abs() < 1e-12);
    assert!(
        t.legs[0].attitude.dz > 0.0 && t.legs[2].attitude.dz > 0.0,
        "{:?}",
        t.legs[0].attitude
    );
    assert!(t.legs[1].attitude.dz < 0.0 && t.legs[3].attitude.dz < 0.0);
    // 25° > 20°: trip, offsets freeze
    cycle(
        &mut r,
        UnitQuaternion::from_euler_angles(25f64.to_radians(), 0.0, 0.0),
    );
    let t2 = *r.ctrl.telemetry();
    assert!(t2.attitude_trip.is_some());
    assert_eq!(t2.legs[0].attitude.dz, t.legs[0].attitude.dz);
    assert_eq!(t2.legs[0].attitude.dz_dot, 0.0);
}

#[test]
fn driving_sets_wheel_speeds_and_steering() {
    let mut r = rig();
    r.ctrl.set_drive_velocity(0.3, 0.0, 0.0).unwrap();
    for _ in 0..400 {
        cycle(&mut r, UnitQuaternion::identity());
    }
    let ji = r.ctrl.joint_impedance();
    let wheel = r.model.joints()[r.model.joint_index("j_wheel_1").unwrap()].idx_v - 6;
    let k = ji.joints.iter().position(|&j| j == wheel).unwrap();
    // 0.5 m/s² ramp reached 0.3 m/s after 0.6 s: 0.3 / 0.124 rad/s
    assert!(
        (ji.qd_ref[k].abs() - 0.3 / 0.124).abs() < 1e-9,
        "{}",
        ji.qd_ref[k]
    );
    assert!(r.ctrl.set_drive_velocity(f64::INFINITY, 0.0, 0.0).is_err());
}

#[test]
fn bench_cycle_runs_on_both_robots() {
    let us = bench_cycle(common::project_urdf(), 20).unwrap();
    assert_eq!(us.len(), 20);
    assert!(us.iter().all(|t| *t > 0.0 && t.is_finite()));
    let real = common::shared().join("reference/centauro/centauro.urdf");
    let us = bench_cycle(&real, 5).unwrap();
    assert_eq!(us.len(), 5);
    assert!(percentile(&us, 99.0) >= percentile(&us, 50.0));
    assert!(bench_cycle("/nonexistent.urdf", 1).is_err());
}

#[test]
fn contact_estimate_off_gives_gravity_only_torque_at_rest() {
    // fixed base in the air (thesis §4.1, Fig. 4.1a): no ground, so no −J_cᵀ F_c term; at rest
    // on the references (no error, no velocity) eq. 3.21 reduces to τ = g_a
    let mut on = rig();
    cycle(&mut on, UnitQuaternion::identity());
    let tau_on = on.tau.clone();
    assert!(on.ctrl.contact_estimate_enabled());

    let mut off = rig();
    off.ctrl.set_contact_estimate_enabled(false);
    assert!(!off.ctrl.contact_estimate_enabled());
    cycle(&mut off, UnitQuaternion::identity());
    let g = off.data.gravity_forces().clone();
    for a in 0..off.tau.len() {
        assert!(
            (off.tau[a] - g[6 + a]).abs() < 1e-9,
            "joint {a}: τ {} vs g {}",
            off.tau[a],
            g[6 + a]
        );
    }
    assert_eq!(*off.ctrl.contact_forces(), nalgebra::Vector4::zeros());
    assert!(
        off.ctrl
            .telemetry()
            .legs
            .iter()
            .all(|l| l.contact_fz == 0.0)
    );
    // with the estimate on, the knees carry the weight: far from the gravity-only torque
    let knee = on.model.joints()[on.model.joint_index("knee_pitch_1").unwrap()].idx_v - 6;
    assert!(
        (tau_on[knee] - off.tau[knee]).abs() > 10.0,
        "on {} off {}",
        tau_on[knee],
        off.tau[knee]
    );

    // switching it back on restores the full law
    off.ctrl.set_contact_estimate_enabled(true);
    for _ in 0..300 {
        cycle(&mut off, UnitQuaternion::identity());
    }
    for (a, (now, on)) in off.tau.iter().zip(&tau_on).enumerate() {
        assert!((now - on).abs() < 1e-6 * (1.0 + on.abs()), "joint {a}");
    }
}

#[test]
fn torques_stay_within_effort_limits_and_reverse_without_wind_up() {
    let mut r = rig();
    cycle(&mut r, UnitQuaternion::identity());
    let mut effort = vec![f64::INFINITY; r.tau.len()];
    for j in r.model.joints() {
        effort[j.idx_v - 6] = j.effort;
    }
    let within = |tau: &[f64]| {
        tau.iter()
            .zip(&effort)
            .all(|(t, e)| !e.is_finite() || t.abs() <= *e + 1e-9)
    };
    // a 50 m reference jump asks for far more than any drive gives, for 200 cycles
    r.ctrl
        .set_leg_offset(0, Vector3::new(0.0, 0.0, 50.0))
        .unwrap();
    for _ in 0..200 {
        cycle(&mut r, UnitQuaternion::identity());
        assert!(within(&r.tau), "{:?}", r.tau);
    }
    let sat: Vec<usize> = (0..r.tau.len())
        .filter(|&a| effort[a].is_finite() && (r.tau[a].abs() - effort[a]).abs() < 1e-9)
        .collect();
    assert!(
        !sat.is_empty(),
        "the jump must saturate a joint: {:?}",
        r.tau
    );
    let signs: Vec<f64> = sat.iter().map(|&a| r.tau[a].signum()).collect();
    // reverse: once the (filtered) reference has crossed back, each saturated joint must reach
    // its opposite limit at once (the controller keeps no torque memory: the rate limit is
    // the daemon's, from the applied torque), not first unwind a torque it never applied
    r.ctrl
        .set_leg_offset(0, Vector3::new(0.0, 0.0, -50.0))
        .unwrap();
    let mut reached = vec![None; sat.len()];
    let mut left = vec![None; sat.len()];
    for k in 0..400 {
        cycle(&mut r, UnitQuaternion::identity());
        assert!(within(&r.tau), "{:?}", r.tau);
        for (i, &a) in sat.iter().enumerate() {
            if left[i].is_none() && r.tau[a] * signs[i] < effort[a] - 1e-9 {
                left[i] = Some(k);
            }
            if reached[i].is_none() && (r.tau[a] + signs[i] * effort[a]).abs() < 1e-9 {
                reached[i] = Some(k);
            }
        }
    }
    for (i, &a) in sat.iter().enumerate() {
        let (Some(l), Some(e)) = (left[i], reached[i]) else {
            panic!(
                "joint {a} did not reverse: left {:?} reached {:?}",
                left[i], reached[i]
            );
        };
        // the reference filter (rate 10/s at 2 ms) moves the reference ~2 % per cycle toward
        // -50 m: a few cycles from leaving one limit to reaching the other
        let bound = 5;
        assert!(e - l <= bound, "joint {a}: {} cycles > {bound}", e - l);
    }
}
