//! HAL hold with real processes: `chiron-sim-hal` in real time (not lockstep) and `chirond`
//! standing (homing); the daemon dies (`kill -9`) or stalls (SIGSTOP 2 s, then SIGCONT). The
//! HAL must enter HAL hold (cause: daemon silent), the robot must not sink (base height 2 s
//! after the fault within 3 cm of its height before it) and the applied torque of every joint
//! must change by at most [`MAX_STEP_NM`] per cycle while the HAL holds. Under
//! `--safe-policy damp` the HAL ramps down to damping after `--safe-hold-s`: a controlled descent.
//!
//! The figures (heights, largest per-cycle torque step, the joint it happened on) are printed.

use chiron_ipc_types::{HalCause, HalDampReason, HalMode, LoopState};
use chiron_system_tests::{Monitor, Proc, Scratch, bin, cleanup_dead_nodes, unique_prefix};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One real-time simulation at a time: the machine has two cores.
static ONE_SIM: Mutex<()> = Mutex::new(());

const SECOND: Duration = Duration::from_secs(1);
/// Stated bound on the per-cycle change of any joint's applied torque while the HAL holds,
/// N·m per 2 ms cycle (2500 N·m/s). HAL hold ramps its gains in over 0.3 s from the applied
/// torque; today's damping-only safe mode stepped the knees from ~100 N·m to 0 in one cycle.
const MAX_STEP_NM: f64 = 5.0;
/// The robot did not sink: base height 2 s after the fault within this of before, m.
const MAX_SINK_M: f64 = 0.03;

/// Telemetry CSV: header names and rows of numbers.
fn read_csv(path: &std::path::Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header row")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .filter(|r: &Vec<f64>| r.len() == header.len())
        .collect();
    (header, rows)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Kill9,
    Stop2s,
}

struct Outcome {
    z_before: f64,
    z_after_2s: f64,
    /// Largest per-cycle applied-torque change while holding, N·m, and the joint.
    max_step: f64,
    max_step_joint: String,
    /// Same figure over the 0.5 s of normal standing before the fault, for comparison.
    max_step_before: f64,
    hal_exit: serde_json::Value,
    /// Largest step in the 0.5 s after the daemon resumed (SIGCONT), the daemon's ramp.
    max_step_after_resume: Option<f64>,
}

/// Runs the sim (real time) + chirond homing, injects `fault` once the robot stands, and
/// measures. `hal_extra`: extra HAL flags. `hold_s`: how long after the fault to keep the HAL.
fn run(name: &str, fault: Fault, hal_extra: &[&str], hold_s: f64) -> Outcome {
    let _one = ONE_SIM.lock().unwrap_or_else(|e| e.into_inner());
    let prefix = unique_prefix(name);
    let dir = Scratch::new(name);
    let mut mon = Monitor::new(&prefix);
    let csv = dir.0.join("sim.csv");
    let mut args = vec!["--prio", "70", "--telemetry", csv.to_str().unwrap()];
    args.extend_from_slice(hal_extra);
    let mut hal = Proc::start(
        "sim-hal",
        &bin("chiron-sim-hal"),
        &args,
        &prefix,
        &[],
        &dir.0,
    );
    let mut d = Proc::start("chirond", &bin("chirond"), &[], &prefix, &[], &dir.0);
    mon.wait_daemon("homing running on the simulator", 30 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    mon.wait_hal("HAL normal", 10 * SECOND, |s| s.mode == HalMode::Normal as u32);
    // Homing takes 2 s; stand 4 s more.
    std::thread::sleep(6 * SECOND);
    let h = mon.hal().expect("HAL status");
    assert_eq!(h.mode, HalMode::Normal as u32, "standing under the daemon: {h:?}");
    let mut states = Vec::new();
    mon.states(&mut states);
    states.clear();
    std::thread::sleep(Duration::from_millis(20));
    mon.states(&mut states);
    let fault_t = states.last().expect("state samples").header.hal_time_s;

    match fault {
        Fault::Kill9 => d.kill9(),
        Fault::Stop2s => d.signal(libc::SIGSTOP),
    }
    let t0 = Instant::now();
    let held = mon.wait_hal("HAL hold after the daemon went silent", 3 * SECOND, |s| {
        s.mode == HalMode::Safe as u32 || s.mode == HalMode::Damp as u32
    });
    eprintln!(
        "{name}: HAL mode {} cause {} {:?} after the fault",
        HalMode::from_u32(held.mode).as_str(),
        HalCause::from_u32(held.cause).as_str(),
        t0.elapsed()
    );
    assert_eq!(held.cause, HalCause::DaemonSilent as u32, "{held:?}");
    assert!(held.hold_joints > 0, "hold gains loaded: {held:?}");
    let mut resume_t = None;
    if fault == Fault::Stop2s {
        std::thread::sleep((2 * SECOND).saturating_sub(t0.elapsed()));
        let mut st = Vec::new();
        mon.states(&mut st);
        resume_t = st.last().map(|s| s.header.hal_time_s);
        d.signal(libc::SIGCONT);
    }
    std::thread::sleep(Duration::from_secs_f64(hold_s).saturating_sub(t0.elapsed()));
    let code = hal.stop(10 * SECOND);
    assert_eq!(code, Some(0), "sim-hal: {}", hal.stderr());
    let hal_exit = hal.json_event("hal_exit").expect("HAL summary");
    if fault == Fault::Stop2s {
        d.stop(5 * SECOND);
    }
    drop(d);
    cleanup_dead_nodes();

    let (header, rows) = read_csv(&csv);
    let col = |n: &str| header.iter().position(|h| h == n).expect(n);
    let (t, z) = (col("time_s"), col("base_z"));
    let taus: Vec<usize> = (0..header.len())
        .filter(|&i| header[i].starts_with("tau_"))
        .collect();
    // Rows are stamped after their period: the last row at or before a time.
    let at = |time: f64| {
        rows.iter()
            .rposition(|r| r[t] <= time + 1e-9)
            .unwrap_or_else(|| panic!("no telemetry at t={time}"))
    };
    let i_fault = at(fault_t);
    let i_2s = at(fault_t + 2.0);
    assert!(
        rows[i_2s][t] > fault_t + 1.9,
        "the simulation ran at least 2 s past the fault (rows to t={})",
        rows.last().unwrap()[t]
    );
    let z_before = rows[i_fault][z];
    let z_after_2s = rows[i_2s][z];
    let max_step_in = |a: usize, b: usize| {
        let mut best = (0.0, String::new());
        for k in a.max(1)..=b.min(rows.len() - 1) {
            for &c in &taus {
                let s = (rows[k][c] - rows[k - 1][c]).abs();
                if s > best.0 {
                    best = (s, header[c].clone());
                }
            }
        }
        best
    };
    // While the HAL holds: from the fault to the resume (SIGCONT) or to the end.
    let i_end = match resume_t {
        Some(rt) => at(rt),
        None => rows.len() - 1,
    };
    let (max_step, max_step_joint) = max_step_in(i_fault, i_end);
    let (max_step_before, _) = max_step_in(at(fault_t - 0.5), i_fault);
    let max_step_after_resume = resume_t.map(|rt| max_step_in(at(rt), at(rt + 0.5)).0);
    Outcome {
        z_before,
        z_after_2s,
        max_step,
        max_step_joint,
        max_step_before,
        hal_exit,
        max_step_after_resume,
    }
}

fn report(name: &str, o: &Outcome) {
    eprintln!(
        "{name}: base z before {:.4} m, 2 s after {:.4} m (change {:+.4} m); largest applied-torque step while holding {:.3} N·m/cycle ({}); standing before: {:.3}; after resume: {:?}",
        o.z_before,
        o.z_after_2s,
        o.z_after_2s - o.z_before,
        o.max_step,
        o.max_step_joint,
        o.max_step_before,
        o.max_step_after_resume
    );
    eprintln!("{name}: HAL exit {}", o.hal_exit);
}

#[test]
fn the_hal_holds_the_robot_up_when_the_daemon_dies_or_stalls() {
    // (a) kill -9: the HAL holds (policy hold, the default) until it is stopped 3 s later.
    let o = run("holdkill", Fault::Kill9, &[], 3.0);
    report("kill -9", &o);
    assert_eq!(o.hal_exit["final_mode"], "safe", "{}", o.hal_exit);
    assert_eq!(o.hal_exit["final_cause"], "daemon_silent", "{}", o.hal_exit);
    assert!(
        (o.z_after_2s - o.z_before).abs() <= MAX_SINK_M,
        "kill -9: base z {} → {} m",
        o.z_before,
        o.z_after_2s
    );
    assert!(
        o.max_step <= MAX_STEP_NM,
        "kill -9: applied torque stepped {} N·m in one cycle ({})",
        o.max_step,
        o.max_step_joint
    );

    // (b) SIGSTOP for 2 s, then SIGCONT: hold, then the daemon's commands return the HAL to
    // normal.
    let o = run("holdstop", Fault::Stop2s, &[], 4.0);
    report("SIGSTOP 2 s", &o);
    assert_eq!(o.hal_exit["last_cause"], "daemon_silent", "{}", o.hal_exit);
    assert!(o.hal_exit["safe_mode_entries"].as_u64().unwrap() >= 1);
    assert!(
        (o.z_after_2s - o.z_before).abs() <= MAX_SINK_M,
        "SIGSTOP: base z {} → {} m",
        o.z_before,
        o.z_after_2s
    );
    assert!(
        o.max_step <= MAX_STEP_NM,
        "SIGSTOP: applied torque stepped {} N·m in one cycle ({})",
        o.max_step,
        o.max_step_joint
    );
}

#[test]
fn under_policy_damp_the_hal_descends_after_safe_hold_s() {
    // Hold 1 s, then ramp down to damping: the robot sinks (a controlled descent), no step.
    let o = run(
        "holddamp",
        Fault::Kill9,
        &["--safe-policy", "damp", "--safe-hold-s", "1"],
        4.0,
    );
    report("kill -9, policy damp", &o);
    assert_eq!(o.hal_exit["final_mode"], "damp", "{}", o.hal_exit);
    assert_eq!(
        o.hal_exit["damp_reason"],
        HalDampReason::HoldTimeout.as_str(),
        "{}",
        o.hal_exit
    );
    assert_eq!(o.hal_exit["damp_entries"], 1, "{}", o.hal_exit);
    assert!(
        o.max_step <= MAX_STEP_NM,
        "policy damp: applied torque stepped {} N·m in one cycle ({})",
        o.max_step,
        o.max_step_joint
    );
    assert!(
        o.z_after_2s < o.z_before - MAX_SINK_M,
        "damping only lets the robot down: base z {} → {} m",
        o.z_before,
        o.z_after_2s
    );
}
