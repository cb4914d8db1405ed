//! A counting global allocator: a thousand full control cycles (model update, four legs,
//! contact estimate, attitude, joint impedance, omnisteering, torque assembly) allocate nothing,
//! and neither do the setters refusing a bad set-point (their `ControlError` is plain data).
//! Its own test binary so no other test's allocations are counted.

mod common;

use common::{Rig, rig_with_attitude};

use chiron_control::ControlError;
use chiron_control::attitude::AxisGains;
use chiron_control::suspension::CycleInput;
use chiron_model::Data;
use chiron_rt::alloc_count::{CountingAlloc, Scope};
use nalgebra::{UnitQuaternion, Vector3};

// every thread's allocations count
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new(Scope::Process);

#[test]
fn thousand_full_cycles_allocate_nothing() {
    let Rig {
        model,
        mut data,
        mut ctrl,
        q: q0,
        mut v,
        mut tau,
    } = rig_with_attitude(true);
    let mut q = q0.clone();
    ctrl.set_leg_offset(0, Vector3::new(0.0, 0.0, 0.05))
        .unwrap();
    ctrl.set_drive_velocity(0.2, 0.1, 0.1).unwrap();
    // sanity: the counter counts
    ALLOC.start();
    let probe = vec![1u8; 16];
    ALLOC.stop();
    assert!(ALLOC.count() >= 1);
    drop(probe);
    ALLOC.reset();

    let leg2: Vec<(usize, usize)> = ["hip_yaw_2", "hip_pitch_2", "knee_pitch_2", "ankle_pitch_2"]
        .iter()
        .map(|n| {
            let j = &model.joints()[model.joint_index(n).unwrap()];
            (j.idx_q, j.idx_v)
        })
        .collect();
    let base = model.frame_id("base_link").unwrap();
    let c2 = model.frame_id("contact_2").unwrap();
    let mut jac = Data::new_jacobian(&model);
    let mut q0 = q0;
    let mut ok = 0usize;
    let mut lifted = false;
    let mut ramped = false;
    ALLOC.start();
    for k in 0..1000 {
        // issue 11 paths: a leg found lifted (its wheel dropping away below the base) and the
        // attitude ramp-out after switching it off
        if (300..500).contains(&k) {
            // leg 2's wheel drops 1.5 mm per cycle below the base (resolved rates)
            data.relative_jacobian(&model, base, c2, &mut jac);
            let j3 = nalgebra::Matrix3x4::from_fn(|row, col| jac[(row, leg2[col].1)]);
            if let Ok(p) = j3.pseudo_inverse(1e-9) {
                let dq = p * Vector3::new(0.0, 0.0, -0.0015);
                for (c, (iq, _)) in leg2.iter().enumerate() {
                    q0[*iq] += dq[c];
                }
            }
        }
        if k == 600 {
            ctrl.set_attitude_enabled(false);
        }
        let s = (k as f64 * 0.01).sin();
        for i in 7..q.len() {
            q[i] = q0[i] + 1e-3 * s;
        }
        for i in 6..v.len() {
            v[i] = 1e-2 * s;
        }
        let input = CycleInput {
            q: q.as_slice(),
            v: v.as_slice(),
            imu_orientation: UnitQuaternion::from_euler_angles(0.02 * s, -0.02 * s, 0.0),
            imu_angular_velocity: Vector3::new(0.01 * s, -0.01 * s, 0.0),
        };
        if data.update(&model, q.as_slice(), v.as_slice()).is_ok()
            && ctrl.cycle(&model, &mut data, &input, &mut tau).is_ok()
        {
            ok += 1;
        }
        lifted |= !ctrl.telemetry().legs[1].in_contact;
        ramped |= ctrl.telemetry().attitude_ramping_out;
    }
    // refused set-points (an operator's bad request reaches these on the RT thread)
    let mut bad = ctrl.leg_gains(0).unwrap();
    bad.stiffness[2] = f64::NAN;
    let refused_gains = ctrl.set_leg_gains(0, bad);
    let no_leg = ctrl.set_leg_offset(7, Vector3::zeros());
    let bad_step = ctrl.step_leg_offset(9, Vector3::zeros());
    let bad_reference = ctrl.set_leg_reference(0, Vector3::new(f64::INFINITY, 0.0, 0.0), None);
    let bad_drive = ctrl.set_drive_velocity(f64::NAN, 0.0, 0.0);
    let axis = |kp| AxisGains { kp, zeta: 0.7 };
    let bad_attitude = ctrl.set_attitude_gains(axis(-1.0), axis(1.0));
    ALLOC.stop();
    assert!(
        matches!(
            refused_gains,
            Err(ControlError::ComponentOutOfRange { index: 2, .. })
        ),
        "{refused_gains:?}"
    );
    assert_eq!(no_leg, Err(ControlError::NoLeg(7)));
    assert_eq!(bad_step, Err(ControlError::NoLeg(9)));
    assert!(matches!(bad_reference, Err(ControlError::NonFinite(_))));
    assert!(matches!(bad_drive, Err(ControlError::NonFinite(_))));
    assert!(matches!(
        bad_attitude,
        Err(ControlError::OutOfRange { value: -1.0, .. })
    ));
    let n = ALLOC.count();
    assert_eq!(ok, 1000, "every cycle must succeed");
    assert_eq!(
        n, 0,
        "{n} allocations in 1000 cycles and the refused set-points"
    );
    assert!(ctrl.telemetry().attitude_trip.is_none());
    assert!(tau.iter().all(|t| t.is_finite()));
    assert!(lifted, "the lifted-leg path did not run");
    assert!(ramped, "the ramp-out path did not run");
}
