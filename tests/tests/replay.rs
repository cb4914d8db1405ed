//! `chirond replay` on a real recording: a real `chirond` (impedance control from a controller
//! file) on `chiron-sim-hal` (MuJoCo, real time, rough terrain, 5000 cycles = 10 s), recorded
//! by `chiron-monitor` from before the HAL's first state, with an immediate and a scheduled
//! control request during the run. Then, from the recording alone (the controller files are
//! deleted first: the recording must carry them):
//! * the replay through the daemon's own RT loop reproduces every recorded command byte for
//!   byte, and compares (nearly) all of them;
//! * a copy with one state value changed (knee_pitch_1's position at the first sequence from
//!   3000 on that the daemon answered, +1 mrad) diverges exactly at that cycle, and the replay
//!   exits 1;
//! * `--override` with the high-stiffness stack writes the new commands next to the recorded
//!   ones (CSV), and they differ.

use chiron_system_tests::{
    Monitor, TOLERANT_HAL_ARGS, bin, prefix_and_dir, repo_root, run_ok, spawn_chironctl,
    start_daemon, start_monitor, start_sim_hal, with_args,
};
use std::path::Path;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);
const CYCLES: u64 = 5000;
/// The state to alter: the first one from this sequence on that the daemon answered (a state
/// the daemon skipped, a newer one having arrived while it was late, changes nothing).
const ALTER_FROM_SEQUENCE: u64 = 3000;

/// `chironctl --json --timeout 30 ARGS` in the background.
fn chironctl(prefix: &str, args: &[&str]) -> std::process::Child {
    spawn_chironctl(prefix, &with_args(&["--timeout", "30"], args))
}

fn finish(child: std::process::Child, what: &str) {
    let out = child.wait_with_output().expect("chironctl ends");
    assert!(
        out.status.success(),
        "chironctl {what}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `chirond replay args…`; returns the exit code and the JSON it printed.
fn replay(args: &[&str]) -> (i32, serde_json::Value, f64) {
    let t0 = Instant::now();
    let out = std::process::Command::new(bin("chirond"))
        .arg("replay")
        .args(args)
        .output()
        .expect("chirond replay runs");
    let secs = t0.elapsed().as_secs_f64();
    let text = String::from_utf8_lossy(&out.stdout);
    let v = serde_json::from_str(text.lines().last().unwrap_or("")).unwrap_or_else(|e| {
        panic!(
            "chirond replay {args:?} printed no JSON ({e}): {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code().unwrap_or(-1), v, secs)
}

/// The repository's controller files copied into `dir/controllers`, the suspension file on the
/// low-stiffness stack; returns the daemon configuration naming them (relative paths).
fn write_config(dir: &Path) -> std::path::PathBuf {
    let src = repo_root().join("config/controllers");
    let ctl = dir.join("controllers");
    std::fs::create_dir_all(&ctl).unwrap();
    let susp = std::fs::read_to_string(src.join("suspension.yaml")).unwrap();
    let susp = susp.replace(
        "stack_path: stack_problem_medium.yaml",
        "stack_path: stack_problem_low.yaml",
    );
    assert!(susp.contains("stack_path: stack_problem_low.yaml"));
    std::fs::write(ctl.join("suspension.yaml"), susp).unwrap();
    for f in ["stack_problem_low.yaml", "attitude.yaml"] {
        std::fs::copy(src.join(f), ctl.join(f)).unwrap();
    }
    let cfg = dir.join("chirond.yaml");
    std::fs::write(
        &cfg,
        // The tolerant limits of chiron_system_tests::TOLERANT_DAEMON_ARGS, written into the
        // file rather than given with --set: the recording carries this file, and the replay
        // must run the limits the daemon ran (a stall of 50 states is a hold to one, not the
        // other). A 20 ms stall of this shared VM (CI) otherwise ends the run in daemon hold,
        // whose commands do not depend on the measured state, and the altered state below
        // changes nothing. The shipped limits are tested in foundation.rs and safety.rs.
        "watchdog: {hal_lost_periods: 250}\nsafety: {stall_cycles: 250}\nplugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {config: controllers/suspension.yaml}}\n",
    )
    .unwrap();
    cfg
}

#[test]
fn a_recorded_rough_terrain_run_replays_bit_for_bit_and_a_changed_state_diverges_at_its_cycle() {
    let (prefix, dir) = prefix_and_dir("replay");
    let cfg = write_config(&dir.0);
    let file = dir.0.join("run.mcap");
    let mut mon = Monitor::new(&prefix);
    let mut daemon = start_daemon(&prefix, &dir, &["--config", cfg.to_str().unwrap()]);
    mon.wait_daemon_up();
    // The recorder starts before the HAL: the replay needs the epoch from its first state.
    // Its subscriber thread at SCHED_FIFO 20 (below the daemon and the HAL) so a loaded
    // machine does not make it lose samples.
    let mut monitor = start_monitor(
        &prefix,
        &dir,
        &[
            "--record",
            file.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    let max = CYCLES.to_string();
    let mut sim = start_sim_hal(
        &prefix,
        &dir,
        &[
            "--scenario",
            "rough",
            "--seed",
            "7",
            "--prio",
            "70",
            // and holds the last command for 250 cycles (0.5 s) before its own hold, which the
            // daemon answers with daemon hold: as for `hal_lost_periods` above
            TOLERANT_HAL_ARGS[0],
            TOLERANT_HAL_ARGS[1],
            "--max-cycles",
            &max,
        ],
    );
    // Requests during the run: a scheduled one (applied inside the cycle of the state at HAL
    // time 6 s) and an immediate one (applied between two cycles).
    mon.wait_hal("sim running", 60 * SECOND, |h| h.cycles > 500);
    let scheduled = chironctl(
        &prefix,
        &[
            "--at", "6.0", "damping", "2", "0.7", "0.7", "1.0", "0.7", "0.7", "0.7",
        ],
    );
    mon.wait_hal("sim at 4 s", 60 * SECOND, |h| h.cycles > 2000);
    finish(
        chironctl(
            &prefix,
            &[
                "stiffness",
                "1",
                "10000",
                "10000",
                "3000",
                "2000",
                "2000",
                "2000",
            ],
        ),
        "stiffness",
    );
    finish(scheduled, "--at 6.0 damping");
    let code = sim.wait_exit(120 * SECOND).expect("sim finishes");
    assert_eq!(code, Some(0), "sim-hal: {}", sim.stderr());
    let hal = sim.json_event("hal_exit").expect("HAL summary");
    std::thread::sleep(Duration::from_millis(500));
    let d = mon.wait_daemon("status after the run", 5 * SECOND, |_| true);
    assert_eq!(monitor.stop(10 * SECOND), Some(0), "{}", monitor.stderr());
    let summary = monitor.json_event("monitor_exit").expect("monitor summary");
    assert_eq!(daemon.stop(5 * SECOND), Some(0), "{}", daemon.stderr());
    eprintln!("HAL: {hal}");
    eprintln!("monitor: {summary}");
    eprintln!(
        "daemon: cycles {} deadline misses {} skipped states {}",
        d.cycles, d.deadline_misses, d.skipped_states
    );
    assert_eq!(summary["applied_requests"], 2, "{summary}");
    assert_eq!(summary["first_state_sequence"], 1, "{summary}");
    // The controller ran the whole run: a daemon hold (its commands ignore the measured state)
    // would make the altered state below change nothing.
    // (One HAL loss is the simulator's exit, before this status.)
    assert!(
        d.hold_entries == 0 && d.hal_lost_events <= 1,
        "the daemon held during the run (cause {}): {d:?}",
        d.hold_cause
    );

    // From the recording alone: the controller files the daemon read are gone.
    std::fs::remove_dir_all(dir.0.join("controllers")).unwrap();
    let f = file.to_str().unwrap();

    // 1. Every cycle bit-identical.
    let (code, r, secs) = replay(&[f, "--json"]);
    eprintln!("replay ({secs:.2} s wall): {r}");
    assert_eq!(code, 0, "{r}");
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["cycles_diverged"], 0, "{r}");
    assert_eq!(r["applied_requests"], 2, "{r}");
    let compared = r["cycles_compared"].as_u64().unwrap();
    let recorded = r["recorded_commands"].as_u64().unwrap();
    assert_eq!(recorded, d.cycles, "the recording holds every command");
    assert_eq!(r["cycles_identical"].as_u64().unwrap(), compared);
    assert_eq!(
        compared + r["commands_not_compared"].as_u64().unwrap(),
        recorded,
        "{r}"
    );
    assert!(
        compared * 10 >= recorded * 9,
        "only {compared} of {recorded} cycles compared: {r}"
    );

    // 2. One state value changed: the divergence is at that cycle.
    let skipped: Vec<u64> = r["daemon_skipped_states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_u64().unwrap())
        .collect();
    let altered_sequence = (ALTER_FROM_SEQUENCE..)
        .find(|q| !skipped.contains(q))
        .unwrap();
    let altered = dir.0.join("altered.mcap");
    let out = run_ok(
        std::process::Command::new(bin("chiron-replay"))
            .args(["alter", f, altered.to_str().unwrap()])
            .args(["--sequence", &altered_sequence.to_string()])
            .args([
                "--joint",
                "knee_pitch_1",
                "--field",
                "position",
                "--delta",
                "1e-3",
            ]),
        "alter",
    );
    eprintln!("{}", String::from_utf8_lossy(&out.stdout).trim());
    let (code, r, secs) = replay(&[altered.to_str().unwrap(), "--json"]);
    eprintln!("altered replay ({secs:.2} s wall): {r}");
    assert_eq!(code, 1, "a divergence exits 1: {r}");
    assert_eq!(r["ok"], false);
    let first = &r["first_divergence"];
    assert_eq!(first["cycle"], altered_sequence, "{r}");
    assert!(
        first["field"].is_string() && first["recorded"] != first["replayed"],
        "{r}"
    );
    // every cycle from the first compared one up to the altered one identical
    let first_compared = r["first_compared_sequence"].as_u64().unwrap();
    let skipped_before = r["daemon_skipped_states"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s.as_u64().unwrap() < altered_sequence)
        .count() as u64;
    assert_eq!(
        r["identical_before_first_divergence"].as_u64().unwrap(),
        altered_sequence - first_compared - skipped_before,
        "{r}"
    );

    // 2b. The requests matter, at their cycle: without them the replay diverges at the first
    // cycle the first one shaped (the next state's for one applied between cycles).
    let reqs = r["requests"].as_array().unwrap().clone();
    assert_eq!(reqs.len(), 2, "{r}");
    assert!(
        reqs.iter().any(|q| q["in_cycle"] == true) && reqs.iter().any(|q| q["in_cycle"] == false),
        "one scheduled, one immediate: {reqs:?}"
    );
    let first_shaped = reqs
        .iter()
        .map(|q| q["state_sequence"].as_u64().unwrap() + u64::from(q["in_cycle"] == false))
        .min()
        .unwrap();
    let stripped = dir.0.join("stripped.mcap");
    let _out = run_ok(
        std::process::Command::new(bin("chiron-replay")).args([
            "strip-requests",
            f,
            stripped.to_str().unwrap(),
        ]),
        "strip-requests",
    );
    let (code, s, secs) = replay(&[stripped.to_str().unwrap(), "--json"]);
    eprintln!(
        "replay without the requests ({secs:.2} s wall): {}",
        s["first_divergence"]
    );
    assert_eq!(code, 1, "{s}");
    assert_eq!(s["applied_requests"], 0);
    assert_eq!(
        s["first_divergence"]["cycle"], first_shaped,
        "requests {reqs:?}: {s}"
    );

    // 3. --override: the same inputs through the high-stiffness stack.
    let odir = dir.0.join("override");
    std::fs::create_dir_all(&odir).unwrap();
    let src = repo_root().join("config/controllers");
    let susp = std::fs::read_to_string(src.join("suspension.yaml"))
        .unwrap()
        .replace(
            "stack_path: stack_problem_medium.yaml",
            &format!(
                "stack_path: {}",
                src.join("stack_problem_high.yaml").display()
            ),
        )
        .replace(
            "attitude_path: attitude.yaml",
            &format!("attitude_path: {}", src.join("attitude.yaml").display()),
        );
    let ofile = odir.join("suspension_high.yaml");
    std::fs::write(&ofile, susp).unwrap();
    let csv = dir.0.join("high.csv");
    let (code, o, secs) = replay(&[
        f,
        "--json",
        "--override",
        ofile.to_str().unwrap(),
        "--out",
        csv.to_str().unwrap(),
    ]);
    eprintln!("override ({secs:.2} s wall): {o}");
    assert_eq!(code, 0, "{o}");
    let written = o["cycles_written"].as_u64().unwrap();
    let differing = o["cycles_differing"].as_u64().unwrap();
    assert!(written * 10 >= recorded * 9, "{o}");
    assert!(differing * 2 >= written, "most commands differ: {o}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (rec_tau, new_tau, joint) = (col("tau_ff_recorded"), col("tau_ff_override"), col("joint"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let joints = rows.len() as u64 / written;
    assert_eq!(
        rows.len() as u64,
        written * joints,
        "one row per cycle and joint"
    );
    let knee_differs = rows
        .iter()
        .filter(|r| r[joint] == "knee_pitch_1")
        .filter(|r| r[rec_tau].parse::<f64>().unwrap() != r[new_tau].parse::<f64>().unwrap())
        .count();
    eprintln!(
        "override CSV: {} rows, {joints} joints, knee_pitch_1 tau_ff differs in {knee_differs} cycles",
        rows.len()
    );
    assert!(
        knee_differs as u64 * 2 >= written,
        "{knee_differs} of {written}"
    );
}
