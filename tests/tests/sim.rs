//! `chirond` + `chiron-sim-hal` (MuJoCo) as real processes: standing, driving, the active
//! suspension holding the base, lockstep determinism, swapping HALs, bad input.

use chiron_ipc_types::LoopState;
use chiron_system_tests::{
    Monitor, Scratch, TOLERANT_DAEMON_ARGS, bin, chironctl_ok, prefix_and_dir, read_csv,
    shared_dir, start_daemon, start_tolerant_daemon, start_tolerant_dummy_hal,
    start_tolerant_sim_hal, with_args,
};
use std::collections::HashMap;
use std::time::Duration;

const SECOND: Duration = Duration::from_secs(1);
const WEIGHT_N: f64 = 117.118 * 9.81;

fn write_config(dir: &Scratch, plugins: &str) -> String {
    let path = dir.0.join("chirond.yaml");
    std::fs::write(&path, format!("plugins:\n{plugins}")).unwrap();
    path.display().to_string()
}

/// Runs chirond + a lockstep sim for `cycles`; `before` runs once the daemon serves the sim.
fn lockstep_run(
    name: &str,
    plugins: &str,
    sim_args: &[&str],
    cycles: u64,
    before: impl FnOnce(&str),
) -> (Scratch, Vec<HashMap<String, f64>>, serde_json::Value) {
    let (prefix, dir) = prefix_and_dir(name);
    let cfg = write_config(&dir, plugins);
    let mut mon = Monitor::new(&prefix);
    let mut d = start_tolerant_daemon(&prefix, &dir, &cfg);
    mon.wait_daemon_up();
    let csv = dir.0.join("sim.csv");
    let max = cycles.to_string();
    let mut args = vec![
        "--lockstep",
        "--max-cycles",
        &max,
        "--telemetry",
        csv.to_str().unwrap(),
    ];
    args.extend_from_slice(sim_args);
    let mut h = start_tolerant_sim_hal(&prefix, &dir, &args);
    mon.wait_daemon("running on the simulator", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.cycles > 10
    });
    before(&prefix);
    let code = h.wait_exit(300 * SECOND).expect("sim finishes");
    assert_eq!(code, Some(0), "sim-hal: {}", h.stderr());
    let hal = h.json_event("hal_exit").expect("HAL summary");
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());
    let rows = read_csv(&csv);
    assert_eq!(rows.len() as u64, cycles);
    (dir, rows, hal)
}

#[test]
fn homing_stands_ten_seconds_on_flat_ground() {
    let (_d, rows, hal) = lockstep_run(
        "stand",
        "  homing: {type: homing, autostart: true}\n",
        &[],
        5000,
        |_| {},
    );
    // Lockstep: every cycle is stepped with its own command (wall-clock lateness is counted
    // but does not matter here).
    assert_eq!(hal["commands_applied"], hal["cycles"], "{hal}");
    assert_eq!(hal["safe_mode_entries"], 0, "{hal}");
    let z0 = rows[250]["base_z"];
    for r in &rows[250..] {
        // Stated bounds: base within 2 cm of its height at 0.5 s, tilt under 1°.
        assert!(
            (r["base_z"] - z0).abs() < 0.02,
            "t={} z={} (z0 {z0})",
            r["time_s"],
            r["base_z"]
        );
        assert!(
            r["roll"].abs() < 1f64.to_radians() && r["pitch"].abs() < 1f64.to_radians(),
            "t={} tilt",
            r["time_s"]
        );
    }
    let last = rows.last().unwrap();
    assert!(
        last["base_z"] > 0.7 && last["base_z"] < 0.9,
        "standing height {}",
        last["base_z"]
    );
    let fz: f64 = (1..=4).map(|i| last[&format!("fz_{i}")]).sum();
    assert!(
        (fz - WEIGHT_N).abs() < 0.05 * WEIGHT_N,
        "wheels carry {fz} N of {WEIGHT_N}"
    );
    assert!((1..=4).all(|i| last[&format!("contact_{i}")] == 1.0));
}

#[test]
fn omnisteering_drives_five_metres_straight_at_half_a_metre_per_second() {
    let plugins =
        "  homing: {type: homing, autostart: true}\n  omnisteering: {type: omnisteering}\n";
    let (_d, rows, _) = lockstep_run("drive", plugins, &[], 7000, |p| {
        chironctl_ok(p, &["start", "omnisteering"]);
        chironctl_ok(p, &["drive", "0.5", "0", "0"]);
    });
    let last = rows.last().unwrap();
    assert!(
        last["base_x"] >= 5.0,
        "drove only {} m in {} s",
        last["base_x"],
        last["time_s"]
    );
    assert!(
        last["base_y"].abs() < 0.05 && last["yaw"].abs() < 0.02,
        "not straight: y {} yaw {}",
        last["base_y"],
        last["yaw"]
    );
    // Speed over the last 5 s (after the 0.5 m/s² ramp).
    let i = rows.len() - 2500;
    let v = (last["base_x"] - rows[i]["base_x"]) / (last["time_s"] - rows[i]["time_s"]);
    assert!((v - 0.5).abs() < 0.05, "cruise speed {v} m/s");
    eprintln!(
        "drove {:.2} m, cruise {v:.3} m/s, lateral drift {:.4} m",
        last["base_x"], last["base_y"]
    );
}

#[test]
fn impedance_control_low_stiffness_holds_the_base_on_flat_ground() {
    let plugins = "  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low}}\n";
    let (_d, rows, hal) = lockstep_run("impedance", plugins, &[], 5000, |_| {});
    assert_eq!(hal["safe_mode_entries"], 0, "{hal}");
    let z0 = rows[0]["base_z"];
    let settled = &rows[1000..];
    let zmin = settled
        .iter()
        .map(|r| r["base_z"])
        .fold(f64::INFINITY, f64::min);
    let zmax = settled
        .iter()
        .map(|r| r["base_z"])
        .fold(f64::NEG_INFINITY, f64::max);
    eprintln!("impedance (low): spawn z {z0:.4}, settled z in [{zmin:.4}, {zmax:.4}]");
    // Stated bound: after 2 s the base stays within 5 cm of its spawn height and moves < 1 cm.
    assert!(
        (zmin - z0).abs() < 0.05 && (zmax - z0).abs() < 0.05,
        "z {zmin}..{zmax} vs {z0}"
    );
    assert!(zmax - zmin < 0.01, "base height wanders {} m", zmax - zmin);
    for r in settled {
        assert!(
            r["roll"].abs() < 2f64.to_radians() && r["pitch"].abs() < 2f64.to_radians(),
            "tilt at t={}",
            r["time_s"]
        );
    }
    let fz: f64 = (1..=4)
        .map(|i| settled.last().unwrap()[&format!("fz_{i}")])
        .sum();
    assert!(
        (fz - WEIGHT_N).abs() < 0.05 * WEIGHT_N,
        "wheels carry {fz} N"
    );
}

#[test]
fn lockstep_runs_with_the_same_seed_are_identical() {
    let plugins = "  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low}}\n";
    let args = ["--scenario", "rough", "--seed", "7"];
    let (d1, r1, _) = lockstep_run("determinism_a", plugins, &args, 1500, |_| {});
    let (d2, r2, _) = lockstep_run("determinism_b", plugins, &args, 1500, |_| {});
    let a = std::fs::read(d1.0.join("sim.csv")).unwrap();
    let b = std::fs::read(d2.0.join("sim.csv")).unwrap();
    if a != b {
        let first = r1.iter().zip(&r2).position(|(x, y)| x != y).unwrap_or(0);
        panic!(
            "runs differ from row {first} (t = {} s)",
            r1[first]["time_s"]
        );
    }
}

#[test]
fn swapping_the_dummy_hal_for_the_simulator_under_one_running_daemon() {
    let (prefix, dir) = prefix_and_dir("swap");
    let mut mon = Monitor::new(&prefix);
    let mut d = start_daemon(&prefix, &dir, &with_args(&[], &TOLERANT_DAEMON_ARGS));
    let mut dummy = start_tolerant_dummy_hal(&prefix, &dir, &["--prio", "70"]);
    let s1 = mon.wait_daemon("running on the dummy", 10 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    assert_eq!(dummy.stop(5 * SECOND), Some(0));
    mon.wait_daemon("HAL lost", 5 * SECOND, |s| s.hal_lost_events >= 1);
    let mut sim = start_tolerant_sim_hal(&prefix, &dir, &["--lockstep"]);
    let s2 = mon.wait_daemon("running on the simulator", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32
            && s.hal_epoch != s1.hal_epoch
            && s.plugins[0].state == 1
            && s.cycles > s1.cycles + 500
    });
    assert_eq!(s2.commander_id, s1.commander_id, "same daemon process");
    assert_eq!(s2.hal_epochs_seen, 2, "re-initialised on the new epoch");
    assert_eq!(sim.stop(10 * SECOND), Some(0));
    assert_eq!(d.stop(5 * SECOND), Some(0));
}

#[test]
fn bad_simulator_input_is_a_clear_error() {
    let dir = Scratch::new("simbad");
    let out = std::process::Command::new(bin("chiron-sim-hal"))
        .args(["--scenario", "lunar_surface", "--check"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("lunar_surface"), "{err}");
    let out = std::process::Command::new(bin("chiron-sim-hal"))
        .args(["--wheel-joints", "a,b,c,d", "--check"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("'a'") || err.contains("`a`") || err.contains(" a "),
        "wheel joint not named: {err}"
    );
    drop(dir);
}

#[test]
fn a_model_joint_the_simulated_robot_lacks_is_named_and_answered_safely() {
    let shared = shared_dir()
        .expect("../shared/reference is needed for this test (CI copies it beside the clone)");
    let (prefix, dir) = prefix_and_dir("mismatch");
    // The daemon controls the real CENTAURO (with neck joints); the simulator runs our robot.
    let urdf = shared.join("reference/centauro/centauro.urdf");
    let path = dir.0.join("chirond.yaml");
    std::fs::write(
        &path,
        format!("robot:\n  urdf_path: {}\nplugins: {{}}\n", urdf.display()),
    )
    .unwrap();
    let mut mon = Monitor::new(&prefix);
    let mut d = start_tolerant_daemon(&prefix, &dir, &path);
    let mut sim = start_tolerant_sim_hal(&prefix, &dir, &["--lockstep", "--max-cycles", "300"]);
    let s = mon.wait_daemon("fault on the mismatch", 20 * SECOND, |s| {
        s.loop_state == LoopState::Fault as u32
    });
    assert!(s.cycles > 0, "the daemon still answers (safe commands)");
    sim.wait_exit(60 * SECOND);
    let hal = sim.json_event("hal_exit").expect("HAL summary");
    assert_eq!(hal["rejected_commands"], 0);
    assert_eq!(d.stop(5 * SECOND), Some(0));
    let log = d.stderr();
    assert!(
        log.contains("velodyne_joint") || log.contains("d435_head_joint"),
        "the missing joint is named:\n{log}"
    );
}

#[test]
fn a_push_requested_at_run_time_moves_the_simulated_robot() {
    let plugins = "  homing: {type: homing, autostart: true}\n";
    let (_d, quiet, _) = lockstep_run("nopush", plugins, &[], 2500, |_| {});
    // 2000 N down on the base for 1 s (simulated): the joint-impedance legs give way.
    let (_d2, pushed, _) = lockstep_run("push", plugins, &[], 8000, |p| {
        chironctl_ok(p, &["push", "0", "0", "-2000", "--duration", "1.0"]);
    });
    let zmin = |rows: &[HashMap<String, f64>]| {
        rows.iter()
            .map(|r| r["base_z"])
            .fold(f64::INFINITY, f64::min)
    };
    eprintln!(
        "lowest base: quiet {:.4} m, pushed {:.4} m",
        zmin(&quiet),
        zmin(&pushed)
    );
    assert!(
        zmin(&pushed) < zmin(&quiet) - 0.005,
        "the push had no visible effect"
    );
    // It ends: the base comes back up once the push is over.
    let last = pushed.last().unwrap()["base_z"];
    assert!(
        last > zmin(&pushed) + 0.005,
        "the base stays down after the push ({last})"
    );
}
