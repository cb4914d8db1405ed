//! HAL hold with real processes: `chiron-sim-hal` in real time (not lockstep) and `chirond`
//! standing (homing); the daemon dies (`kill -9`) or stalls (SIGSTOP 2 s, then SIGCONT). The
//! HAL must enter HAL hold (cause: daemon silent), the robot must not sink (base height 2 s
//! after the fault within 3 cm of its height before it) and the applied torque of every joint
//! must change by at most [`MAX_STEP_NM`] per cycle while the HAL holds. Under
//! `--safe-policy damp` the HAL ramps down to damping after `--safe-hold-s`: a controlled descent.
//! Hold is run with the default (pure drive impedance) and with `--hold-feedforward applied`.
//!
//! The figures (heights, largest per-cycle torque step, the joint it happened on) are printed.

use chiron_ipc_types::{HalCause, HalDampReason, HalMode, LoopState};
use chiron_system_tests::{
    Monitor, cleanup_dead_nodes, prefix_and_dir, start_daemon, start_sim_hal,
};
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
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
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
    /// HAL time of the fault and of the resume (SIGCONT), s.
    fault_t: f64,
    resume_t: Option<f64>,
    /// Per telemetry row: time s, base z m, largest |Δ applied torque| over the joints since
    /// the previous row (N·m per cycle) and that joint's column.
    rows: Vec<(f64, f64, f64, usize)>,
    header: Vec<String>,
    hal_exit: serde_json::Value,
}

impl Outcome {
    /// Asserts the hold: the base sank at most [`MAX_SINK_M`] in the 2 s after the fault and
    /// no applied torque stepped more than [`MAX_STEP_NM`] in one cycle from the fault until
    /// `until` (HAL time, s); `what` names the case.
    fn assert_held(&self, what: &str, until: f64) {
        let (z0, z2) = (self.z(self.fault_t), self.z(self.fault_t + 2.0));
        assert!(
            (z2 - z0).abs() <= MAX_SINK_M,
            "{what}: base z {z0} → {z2} m"
        );
        let (step, joint) = self.max_step(self.fault_t, until);
        assert!(
            step <= MAX_STEP_NM,
            "{what}: applied torque stepped {step} N·m in one cycle ({joint})"
        );
    }

    /// Index of the last row at or before `time` (rows are stamped after their period).
    fn at(&self, time: f64) -> usize {
        self.rows
            .iter()
            .rposition(|r| r.0 <= time + 1e-9)
            .unwrap_or_else(|| panic!("no telemetry at t={time}"))
    }

    /// Base height at HAL time `time`, m.
    fn z(&self, time: f64) -> f64 {
        self.rows[self.at(time)].1
    }

    /// Largest per-cycle applied-torque change in (from, to], N·m, and the joint.
    fn max_step(&self, from: f64, to: f64) -> (f64, String) {
        let (a, b) = (self.at(from) + 1, self.at(to));
        self.rows[a.min(b)..=b]
            .iter()
            .map(|r| (r.2, r.3))
            .fold((0.0, 0), |m, x| if x.0 > m.0 { x } else { m })
            .pipe(|(v, c)| (v, self.header[c].clone()))
    }

    fn end_t(&self) -> f64 {
        self.rows.last().map(|r| r.0).unwrap_or(0.0)
    }
}

trait Pipe: Sized {
    fn pipe<R>(self, f: impl FnOnce(Self) -> R) -> R {
        f(self)
    }
}
impl<T> Pipe for T {}

/// Runs the sim (real time) + chirond homing, injects `fault` once the robot stands, and
/// records. `hal_extra`: extra HAL flags. `hold_s`: how long after the fault to keep the HAL.
fn run(name: &str, fault: Fault, hal_extra: &[&str], hold_s: f64) -> Outcome {
    let _one = ONE_SIM.lock().unwrap_or_else(|e| e.into_inner());
    let (prefix, dir) = prefix_and_dir(name);
    let mut mon = Monitor::new(&prefix);
    let csv = dir.0.join("sim.csv");
    let mut args = vec!["--prio", "70", "--telemetry", csv.to_str().unwrap()];
    args.extend_from_slice(hal_extra);
    let mut hal = start_sim_hal(&prefix, &dir, &args);
    let mut d = start_daemon(&prefix, &dir, &[]);
    mon.wait_daemon("homing running on the simulator", 30 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    mon.wait_hal("HAL normal", 10 * SECOND, |s| {
        s.mode == HalMode::Normal as u32
    });
    // Homing takes 2 s; stand 4 s more.
    std::thread::sleep(6 * SECOND);
    let h = mon.hal().expect("HAL status");
    assert_eq!(
        h.mode,
        HalMode::Normal as u32,
        "standing under the daemon: {h:?}"
    );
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
        "{name}: HAL status says mode {} cause {} {:?} after the fault",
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

    let (header, data) = read_csv(&csv);
    let col = |n: &str| header.iter().position(|h| h == n).expect(n);
    let (t, z) = (col("time_s"), col("base_z"));
    let taus: Vec<usize> = (0..header.len())
        .filter(|&i| header[i].starts_with("tau_"))
        .collect();
    let mut rows = Vec::with_capacity(data.len());
    for k in 0..data.len() {
        let (mut step, mut at) = (0.0, taus[0]);
        if k > 0 {
            for &c in &taus {
                let s = (data[k][c] - data[k - 1][c]).abs();
                assert!(s.is_finite(), "{} at row {k} is not finite", header[c]);
                if s > step {
                    (step, at) = (s, c);
                }
            }
        }
        rows.push((data[k][t], data[k][z], step, at));
    }
    let o = Outcome {
        fault_t,
        resume_t,
        rows,
        header,
        hal_exit,
    };
    assert!(
        o.end_t() > fault_t + 1.9,
        "the simulation ran at least 2 s past the fault (rows to t={})",
        o.end_t()
    );
    o
}

fn report(name: &str, o: &Outcome, hold_until: f64) {
    let (z0, z2) = (o.z(o.fault_t), o.z(o.fault_t + 2.0));
    let (step, joint) = o.max_step(o.fault_t, hold_until);
    let (before, _) = o.max_step(o.fault_t - 0.5, o.fault_t);
    eprintln!(
        "{name}: base z at the fault {z0:.4} m, 2 s after {z2:.4} m (change {:+.4} m), at the end {:.4} m; \
         largest applied-torque step fault..+{:.2} s {step:.2e} N·m/cycle ({joint}); standing before {before:.2e}",
        z2 - z0,
        o.rows.last().unwrap().1,
        hold_until - o.fault_t,
    );
    if let Some(rt) = o.resume_t {
        let (s, j) = o.max_step(rt, rt + 0.5);
        eprintln!(
            "{name}: after the resume (the daemon's ramp, not the HAL's): {s:.2e} N·m/cycle ({j})"
        );
    }
    eprintln!("{name}: HAL exit {}", o.hal_exit);
}

#[test]
fn the_hal_holds_the_robot_up_when_the_daemon_dies_or_stalls() {
    // (a) kill -9: the HAL holds (policy hold, the default) until it is stopped 3 s later.
    let o = run("holdkill", Fault::Kill9, &[], 3.0);
    report("kill -9", &o, o.end_t());
    assert_eq!(o.hal_exit["final_mode"], "safe", "{}", o.hal_exit);
    assert_eq!(o.hal_exit["final_cause"], "daemon_silent", "{}", o.hal_exit);
    o.assert_held("kill -9", o.end_t());

    // (a') kill -9 with the torque applied at entry kept as feed-forward.
    let o = run(
        "holdkillff",
        Fault::Kill9,
        &["--hold-feedforward", "applied"],
        3.0,
    );
    report("kill -9, feed-forward applied", &o, o.end_t());
    assert_eq!(o.hal_exit["hold_feedforward"], "applied", "{}", o.hal_exit);
    o.assert_held("kill -9 (ff)", o.end_t());

    // (b) SIGSTOP for 2 s, then SIGCONT: hold, then the daemon's commands return the HAL to
    // normal.
    let o = run("holdstop", Fault::Stop2s, &[], 4.0);
    let resume = o.resume_t.expect("resume time");
    report("SIGSTOP 2 s", &o, resume);
    assert_eq!(o.hal_exit["last_cause"], "daemon_silent", "{}", o.hal_exit);
    assert_eq!(o.hal_exit["final_mode"], "normal", "{}", o.hal_exit);
    assert!(o.hal_exit["safe_mode_entries"].as_u64().unwrap() >= 1);
    o.assert_held("SIGSTOP", resume);
}

#[test]
fn under_policy_damp_the_hal_descends_after_safe_hold_s() {
    // Hold 1 s, then ramp (0.3 s) down to damping: the robot sinks (a controlled descent).
    let o = run(
        "holddamp",
        Fault::Kill9,
        &["--safe-policy", "damp", "--safe-hold-s", "1"],
        4.0,
    );
    // The switches: hold entry, 1 s of hold, the 0.3 s ramp down, plus 0.1 s. After that the
    // joints carry only -kd qd, which follows the descent's own motion (its stop included).
    let switches_end = o.fault_t + 1.0 + 0.3 + 0.1;
    report("kill -9, policy damp", &o, switches_end);
    let (whole, joint) = o.max_step(o.fault_t, o.end_t());
    eprintln!(
        "kill -9, policy damp: largest step over the whole descent {whole:.2} N·m/cycle ({joint})"
    );
    assert_eq!(o.hal_exit["final_mode"], "damp", "{}", o.hal_exit);
    assert_eq!(
        o.hal_exit["damp_reason"],
        HalDampReason::HoldTimeout.as_str(),
        "{}",
        o.hal_exit
    );
    assert_eq!(o.hal_exit["damp_entries"], 1, "{}", o.hal_exit);
    let (step, joint) = o.max_step(o.fault_t, switches_end);
    assert!(
        step <= MAX_STEP_NM,
        "policy damp: applied torque stepped {step} N·m in one cycle ({joint})"
    );
    let (z0, z09, z2) = (o.z(o.fault_t), o.z(o.fault_t + 0.9), o.z(o.fault_t + 2.0));
    assert!(
        (z09 - z0).abs() <= MAX_SINK_M,
        "held for the first second: {z0} → {z09} m"
    );
    assert!(
        z2 < z0 - MAX_SINK_M,
        "damping only lets the robot down: base z {z0} → {z2} m"
    );
}
