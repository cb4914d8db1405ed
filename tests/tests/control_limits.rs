//! The control law's limits (issue 11) with real processes: `chirond` running
//! `impedance_control` on `chiron-sim-hal` in lockstep. A push lifts the robot off the ground:
//! the legs whose wheels are in the air (simulator ground truth) get no weight-support push
//! (the daemon's contact-force estimate for them is 0), they do not stretch towards the ground
//! they lost, and the robot lands and stands again.

use chiron_ipc_types::service;
use chiron_ipc_types::{LoopState, ServiceNames, Telemetry};
use chiron_system_tests::{Monitor, Proc, Scratch, bin, unique_prefix};
use std::collections::HashMap;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

fn read_csv(path: &std::path::Path) -> Vec<HashMap<String, f64>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header row").split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.parse().unwrap_or(f64::NAN)))
                .collect()
        })
        .collect()
}

fn ctl(prefix: &str, args: &[&str]) {
    let out = std::process::Command::new(bin("chironctl"))
        .args(args)
        .env("CHIRON_SERVICE_PREFIX", prefix)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "chironctl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_lifted_robot_gets_no_weight_support_push_and_lands_standing() {
    let name = "lifted";
    let prefix = unique_prefix(name);
    let dir = Scratch::new(name);
    let cfg = dir.0.join("chirond.yaml");
    std::fs::write(
        &cfg,
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low}}\n",
    )
    .unwrap();
    let mut mon = Monitor::new(&prefix);
    let mut d = Proc::start(
        "chirond",
        &bin("chirond"),
        &["--config", cfg.to_str().unwrap()],
        &prefix,
        &[],
        &dir.0,
    );
    mon.wait_daemon("daemon up", 10 * SECOND, |s| s.commander_id != 0);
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
    let mut h = Proc::start(
        "sim-hal",
        &bin("chiron-sim-hal"),
        &[
            "--lockstep",
            "--max-cycles",
            &max,
            "--telemetry",
            csv.to_str().unwrap(),
        ],
        &prefix,
        &[],
        &dir.0,
    );
    mon.wait_daemon("running on the simulator", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.cycles > 10
    });
    let mut samples: Vec<Telemetry> = Vec::new();
    let mut pushed = false;
    let end = Instant::now() + 300 * SECOND;
    while h.wait_exit(Duration::from_millis(1)).is_none() && Instant::now() < end {
        while let Ok(Some(s)) = tel.receive() {
            samples.push(*s.payload());
        }
        // stand 3 s (simulated), then 1800 N up on the base for 0.4 s: the robot leaves the
        // ground (weight 1149 N)
        if !pushed && samples.last().is_some_and(|s| s.hal_time_s > 3.0) {
            ctl(&prefix, &["push", "0", "0", "1800", "--duration", "0.4"]);
            pushed = true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    while let Ok(Some(s)) = tel.receive() {
        samples.push(*s.payload());
    }
    assert!(pushed, "the push was never sent");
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
    let stand = &rows[((2.9 / dt) as usize)];
    let stand_stretch: Vec<f64> = (0..4).map(|i| stretch(stand, i)).collect();
    let (mut checked, mut pushed_in_air, mut max_extra) = (0usize, 0usize, 0.0f64);
    let mut worst = 0.0f64;
    for s in &samples {
        // the CSV's row k is the period ending at (k + 1) dt
        let k = ((s.hal_time_s / dt).round() as usize)
            .saturating_sub(1)
            .min(rows.len() - 1);
        let r = &rows[k];
        for i in 0..4 {
            // 0.2 s in the air: the detector has seen it and the push has ramped out
            if airborne_for[k][i] >= 0.2 {
                checked += 1;
                worst = worst.max(s.legs[i].contact_fz.abs());
                if s.legs[i].contact_fz != 0.0 {
                    pushed_in_air += 1;
                }
                max_extra = max_extra.max(stretch(r, i) - stand_stretch[i]);
            }
        }
    }
    let air_time = airborne_for
        .iter()
        .map(|a| a.iter().cloned().fold(0.0, f64::max))
        .fold(0.0, f64::max);
    let last = rows.last().unwrap();
    eprintln!(
        "lifted: longest time a wheel was off the ground {air_time:.3} s; {checked} leg samples 0.2 s or more in the air, {pushed_in_air} with a weight-support push (largest |F_z| {worst:.2} N); legs stretched at most {max_extra:.3} m beyond standing; base z standing {:.4} m, at the end {:.4} m, roll {:.4} pitch {:.4} rad",
        stand["base_z"], last["base_z"], last["roll"], last["pitch"]
    );
    assert!(
        checked > 100,
        "the robot never got airborne for long (longest {air_time} s)"
    );
    assert_eq!(
        pushed_in_air, 0,
        "legs in the air got a push (largest {worst} N)"
    );
    // without the push the hanging legs stay near their reference (the old law stretched a
    // lifted low-stiffness leg up to F_z / K_z = 0.57 m)
    assert!(max_extra < 0.12, "lifted legs stretched {max_extra} m");
    // landed and standing: base height back within 3 cm, level
    assert!(
        (last["base_z"] - stand["base_z"]).abs() < 0.03,
        "base {} vs {}",
        last["base_z"],
        stand["base_z"]
    );
    assert!(last["roll"].abs() < 0.05 && last["pitch"].abs() < 0.05);
    let last_t = samples.last().unwrap();
    assert!(
        last_t.legs.iter().all(|l| l.contact_fz > 100.0),
        "all four legs carry again"
    );
}
