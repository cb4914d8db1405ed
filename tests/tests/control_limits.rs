//! The control law's limits (issue 11) with real processes: `chirond` running
//! `impedance_control` on `chiron-sim-hal` in lockstep. A push lifts the robot off the ground
//! and holds it up: the legs whose wheels have been in the air (simulator ground truth) for
//! 0.3 s get no weight-support push (the daemon's contact-force estimate for them is 0).

use chiron_ipc_types::service;
use chiron_ipc_types::{LoopState, ServiceNames, Telemetry};
use chiron_system_tests::{
    DummyRig, Monitor, TOLERANT_HAL_ARGS, chironctl, chironctl_ok, chironctl_refused,
    prefix_and_dir, read_csv, start_sim_hal, start_tolerant_daemon, with_args, write_config,
};
use std::collections::HashMap;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

#[test]
fn a_robot_lifted_off_the_ground_gets_no_weight_support_push_while_held() {
    let name = "lifted";
    let (prefix, dir) = prefix_and_dir(name);
    let cfg = write_config(
        &dir,
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low}}\n",
    );
    let mut mon = Monitor::new(&prefix);
    let mut d = start_tolerant_daemon(&prefix, &dir, &cfg);
    mon.wait_daemon_up();
    // telemetry of the daemon (its contact-force estimate per leg), recorded by this test
    let node = service::create_node("chiron-test-lifted").unwrap();
    let names = ServiceNames::new(&prefix);
    let tel = service::telemetry(&node, &names)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let csv = dir.0.join("sim.csv");
    let cycles = 5000u64; // 10 s
    let max = cycles.to_string();
    let mut h = start_sim_hal(
        &prefix,
        &dir,
        &with_args(
            &[
                "--lockstep",
                "--max-cycles",
                &max,
                "--telemetry",
                csv.to_str().unwrap(),
            ],
            &TOLERANT_HAL_ARGS,
        ),
    );
    mon.wait_daemon("running on the simulator", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.cycles > 10
    });
    let mut samples: Vec<Telemetry> = Vec::new();
    const PUSHES: [(f64, f64, f64); 1] = [(3.0, 1200.0, 1.5)];
    let mut next_push = 0;
    let mut push_sent_at = f64::INFINITY;
    let end = Instant::now() + 300 * SECOND;
    while h.wait_exit(Duration::from_millis(1)).is_none() && Instant::now() < end {
        while let Ok(Some(s)) = tel.receive() {
            samples.push(*s.payload());
        }
        // stand 3 s (simulated), then lift the robot off the ground like a crane: 1200 N up
        // (weight 1149 N) for 1.5 s, then let go; with a torque about y against the pitch a
        // force at the base origin puts on a robot whose centre of mass is 8 cm ahead
        if let Some(t) = samples.last().map(|s| s.hal_time_s)
            && next_push < PUSHES.len()
            && t > PUSHES[next_push].0
        {
            let (_, fz, du) = PUSHES[next_push];
            push_sent_at = t;
            let (f, ty, d) = (fz.to_string(), (-0.08 * fz).to_string(), du.to_string());
            chironctl_ok(
                &prefix,
                &[
                    "push",
                    "0",
                    "0",
                    &f,
                    "--torque",
                    "0",
                    &ty,
                    "0",
                    "--duration",
                    &d,
                ],
            );
            next_push += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    while let Ok(Some(s)) = tel.receive() {
        samples.push(*s.payload());
    }
    assert_eq!(next_push, PUSHES.len(), "the pushes were not all sent");
    let code = h.wait_exit(10 * SECOND).expect("sim finishes");
    assert_eq!(code, Some(0), "sim-hal: {}", h.stderr());
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());
    let rows = read_csv(&csv);
    // ground truth by simulated time (the HAL time of each telemetry sample)
    let dt = 0.002;
    // per leg: how long the wheel has been off the ground at each row
    let mut airborne_for = vec![[0.0f64; 4]; rows.len()];
    for (k, r) in rows.iter().enumerate() {
        for i in 0..4 {
            let off = r[&format!("contact_{}", i + 1)] == 0.0 && r[&format!("fz_{}", i + 1)] < 1.0;
            airborne_for[k][i] = if off {
                if k > 0 {
                    airborne_for[k - 1][i] + dt
                } else {
                    dt
                }
            } else {
                0.0
            };
        }
    }
    let stretch =
        |r: &HashMap<String, f64>, i: usize| r["base_z"] - r[&format!("wheel_z_{}", i + 1)];
    let stand = &rows[(2.9 / dt) as usize];
    let stand_stretch: Vec<f64> = (0..4).map(|i| stretch(stand, i)).collect();
    let (mut checked, mut pushed_in_air, mut max_extra) = (0usize, 0usize, 0.0f64);
    let (mut worst, mut swung_up_pushed) = (0.0f64, 0usize);
    // the push is applied from the sample after the request: its end, give or take a cycle
    let push_end = push_sent_at + PUSHES[0].2;
    let mut held_stretch = 0.0f64;
    for s in &samples {
        // the CSV's row k is the period ending at (k + 1) dt
        let k = ((s.hal_time_s / dt).round() as usize)
            .saturating_sub(1)
            .min(rows.len() - 1);
        let r = &rows[k];
        for i in 0..4 {
            if airborne_for[k][i] > 0.0 {
                max_extra = max_extra.max(stretch(r, i) - stand_stretch[i]);
            }
            // 0.3 s in the air: the detector has seen it (the leg dropped 0.15 m) and the
            // push has ramped out (at 3000 N/s, ~0.12 s). Counted while the robot is held up;
            // after the release, in free fall, the gravity compensation swings the legs above
            // their references, which the detector takes for a landing (counted apart)
            if airborne_for[k][i] >= 0.3 {
                if s.hal_time_s <= push_end {
                    checked += 1;
                    held_stretch = held_stretch.max(stretch(r, i) - stand_stretch[i]);
                    worst = worst.max(s.legs[i].contact_fz.abs());
                    if s.legs[i].contact_fz != 0.0 {
                        pushed_in_air += 1;
                    }
                } else if s.legs[i].contact_fz != 0.0 {
                    swung_up_pushed += 1;
                }
            }
        }
    }
    let air_time = airborne_for
        .iter()
        .map(|a| a.iter().cloned().fold(0.0, f64::max))
        .fold(0.0, f64::max);
    let last = rows.last().unwrap();
    let apex = rows
        .iter()
        .max_by(|a, b| a["base_z"].total_cmp(&b["base_z"]))
        .unwrap();
    let apex_stretch: Vec<f64> = (0..4)
        .map(|i| stretch(apex, i) - stand_stretch[i])
        .collect();
    eprintln!(
        "lifted: longest time a wheel was off the ground {air_time:.3} s, base apex {:.3} m; {checked} samples of a leg 0.3 s or more in the air while the robot is held up, {pushed_in_air} with a weight-support push (largest |F_z| {worst:.2} N); {swung_up_pushed} samples of a leg in the air in free fall after the release with a push; legs stretched at most {max_extra:.3} m beyond standing, at most {held_stretch:.3} m once 0.3 s in the air while held, at the apex {apex_stretch:.3?} m; base z standing {:.4} m, at the end {:.4} m, roll {:.4} pitch {:.4} rad",
        apex["base_z"], stand["base_z"], last["base_z"], last["roll"], last["pitch"]
    );
    assert!(
        checked > 100,
        "the robot never got airborne for long (longest {air_time} s)"
    );
    assert_eq!(
        pushed_in_air, 0,
        "legs in the air got a push (largest {worst} N)"
    );
    // Not asserted, printed above: how far the legs stretch (they follow the ground down by
    // the detector's 0.15 m before they count as lifted), and what happens after the release.
    // This lift throws the robot 1.5 m up (the legs push off as it rises) and the fall is not
    // survivable; and in free fall the gravity compensation swings the legs above their
    // references, which the detector takes for a landing, so the push comes back before the
    // wheels touch (a known limit: telling free fall from touch-down needs the base's
    // vertical acceleration or the joint torques, which the control law does not get).
}

fn ctl_json(prefix: &str, args: &[&str]) -> (i32, serde_json::Value) {
    let o = chironctl(prefix, args);
    (o.code, o.json)
}

/// Requests inside the control service's own sanity ranges but outside the robot's
/// `operator_bounds` (config/robots/centauro/centauro.yaml) are refused with a reason naming
/// the bound; requests inside are accepted (the dummy HAL, impedance_control running).
#[test]
fn requests_outside_the_robots_operator_bounds_are_refused_naming_the_bound() {
    let mut rig = DummyRig::start(
        "opbounds",
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n",
    );
    rig.start_plugin("impedance_control", 1);
    for (args, bound) in [
        (
            vec!["stiffness", "1", "1e4", "1e4", "500", "2e3", "2e3", "8000"],
            "operator_bounds.stiffness_angular",
        ),
        (
            vec!["stiffness", "1", "3e4", "1e4", "500", "2e3", "2e3", "0"],
            "operator_bounds.stiffness_linear",
        ),
        (
            vec!["damping", "1", "0.7", "0.7", "3", "0.7", "0.7", "0.7"],
            "operator_bounds.damping_ratio",
        ),
        (
            vec!["attitude-gains", "20", "0.7", "0.8", "0.7"],
            "operator_bounds.attitude_gain",
        ),
        (
            vec!["drive", "1.8", "0", "0"],
            "operator_bounds.drive_linear_speed",
        ),
        (
            vec!["drive", "0", "0", "1.5"],
            "operator_bounds.drive_angular_speed",
        ),
        (
            vec!["reference", "1", "0", "0", "0.2"],
            "operator_bounds.reference_offset",
        ),
        (
            vec!["reference", "1", "0", "0", "-0.14", "--step"],
            "operator_bounds.reference_step",
        ),
    ] {
        chironctl_refused(&rig.prefix, &args, bound);
    }
    // inside the bounds: accepted; the plugin still runs
    for args in [
        vec!["stiffness", "1", "1e4", "1e4", "800", "2e3", "2e3", "0"],
        vec!["reference", "1", "0", "0", "0.1", "--step"],
        vec!["drive", "1.0", "0", "-0.5"],
        vec!["attitude-gains", "0.8", "0.7", "0.8", "1.0"],
    ] {
        let (code, v) = ctl_json(&rig.prefix, &args);
        assert_eq!(code, 0, "{args:?} must be accepted: {v}");
    }
    rig.stop();
}
