//! Issue 11, "fail safe without falling down", with real processes (`chirond` and
//! `chiron-sim-hal`): the fault matrix (faults × controllers: the base height 2 s after the
//! fault, the largest per-cycle change of any joint's applied torque, and whether a torque
//! plugin runs afterwards), a plugin switch while standing, a NaN in the torque path, and the
//! RT thread made to panic.
//!
//! Faults are injected through chirond's test-only `inject-fault` request (enabled by
//! `CHIRON_FAULT_INJECTION=1` in the daemon's environment). Cells whose fault allows it run in
//! lockstep with the requests scheduled at HAL times (`chironctl --at`), so they are
//! deterministic; daemon SIGSTOP and `kill -9` need real time.

use chiron_ipc_types::LoopState;
use chiron_system_tests::{
    Monitor, Proc, Scratch, bin, chironctl, chironctl_at, chironctl_ok, cleanup_dead_nodes,
    notify_socket, prefix_and_dir, read_csv, start_sim_hal,
};
use std::collections::HashMap;
use std::process::Child;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);
/// The daemon's default torque rate (N·m/s) and the control period (s).
const TORQUE_RATE: f64 = 5000.0;
const PERIOD: f64 = 0.002;
/// HAL times of the cell's script, s.
const T_CONTROLLER: f64 = 1.0;
const T_FAULT: f64 = 3.0;
const T_AFTER: f64 = T_FAULT + 2.0;

fn config(dir: &Scratch, stiffness: &str) -> String {
    let path = dir.0.join("chirond.yaml");
    std::fs::write(
        &path,
        format!(
            "plugins:\n  homing: {{type: homing, autostart: true, params: {{min_duration: 0.3}}}}\n  impedance_control: {{type: impedance_control, params: {{stiffness: {stiffness}}}}}\n  omnisteering: {{type: omnisteering}}\n"
        ),
    )
    .unwrap();
    path.display().to_string()
}

fn ctl_json(prefix: &str, args: &[&str]) -> (bool, serde_json::Value) {
    let o = chironctl(prefix, args);
    (o.ok(), o.json)
}

fn status(prefix: &str) -> serde_json::Value {
    let (ok, v) = ctl_json(prefix, &["status"]);
    assert!(ok, "status: {v}");
    v
}

/// Waits until the daemon holds `n` requests for later HAL times.
fn wait_pending(prefix: &str, n: u64) {
    let end = Instant::now() + 10 * SECOND;
    loop {
        let s = status(prefix);
        if s["pending_requests"].as_u64() == Some(n) {
            return;
        }
        assert!(Instant::now() < end, "{n} scheduled requests not seen: {s}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Waits until the state stream reaches HAL time `t` (s); false when the HAL ended first.
fn wait_hal_time(mon: &mut Monitor, h: &mut Proc, t: f64) -> bool {
    let end = Instant::now() + 120 * SECOND;
    let mut states = Vec::new();
    loop {
        mon.states(&mut states);
        if states.last().is_some_and(|s| s.header.hal_time_s >= t) {
            return true;
        }
        states.clear();
        if h.wait_exit(Duration::ZERO).is_some() || Instant::now() > end {
            return false;
        }
        std::thread::sleep(Duration::from_micros(300));
    }
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Controller {
    Homing,
    ImpedanceLow,
    ImpedanceHigh,
    Omnisteering,
}

impl Controller {
    fn name(self) -> &'static str {
        match self {
            Controller::Homing => "homing",
            Controller::ImpedanceLow => "impedance low",
            Controller::ImpedanceHigh => "impedance high",
            Controller::Omnisteering => "omnisteering 0.5 m/s",
        }
    }
    fn plugin(self) -> &'static str {
        match self {
            Controller::Homing => "homing",
            Controller::ImpedanceLow | Controller::ImpedanceHigh => "impedance_control",
            Controller::Omnisteering => "omnisteering",
        }
    }
    fn stiffness(self) -> &'static str {
        if self == Controller::ImpedanceHigh {
            "high"
        } else {
            "low"
        }
    }
    /// The controller's script, scheduled at HAL times from `T_CONTROLLER` on: it runs alone.
    fn schedule(self, prefix: &str, kids: &mut Vec<Child>) -> u64 {
        if self == Controller::Homing {
            return 0;
        }
        kids.push(chironctl_at(
            prefix,
            T_CONTROLLER,
            &["start", self.plugin()],
        ));
        kids.push(chironctl_at(
            prefix,
            T_CONTROLLER + 0.01,
            &["stop", "homing"],
        ));
        if self == Controller::Omnisteering {
            kids.push(chironctl_at(
                prefix,
                T_CONTROLLER + 0.02,
                &["drive", "0.5", "0", "0"],
            ));
            return 3;
        }
        2
    }
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Fault {
    AttitudeTrip,
    LastPluginStopped,
    NanBurst,
    SigStop(u64),
    Kill9,
    HalRestart,
    ControllerError,
}

impl Fault {
    fn name(self) -> String {
        match self {
            Fault::AttitudeTrip => "attitude trip".into(),
            Fault::LastPluginStopped => "last plugin stopped".into(),
            Fault::NanBurst => "NaN burst 10".into(),
            Fault::SigStop(ms) => format!("SIGSTOP {ms} ms"),
            Fault::Kill9 => "kill -9 + restart".into(),
            Fault::HalRestart => "HAL restart".into(),
            Fault::ControllerError => "controller error".into(),
        }
    }
}

/// One cell's figures.
struct CellResult {
    dz: f64,
    max_step: f64,
    step_joint: String,
    after: String,
    plugin_after: bool,
    ok: bool,
}

/// Largest |Δτ| between consecutive rows over `rows` (any `tau_*` column), its joint (and the
/// HAL time it happened at, in the joint's text: `joint@t`).
fn max_torque_step(rows: &[HashMap<String, f64>]) -> (f64, String) {
    let mut best = (0.0, String::new());
    for w in rows.windows(2) {
        for (k, v) in &w[1] {
            if let Some(j) = k.strip_prefix("tau_") {
                let d = (v - w[0][k]).abs();
                if d > best.0 {
                    best = (d, format!("{j}@{:.3}", w[1]["time_s"]));
                }
            }
        }
    }
    best
}

fn z_at(rows: &[HashMap<String, f64>], t: f64) -> f64 {
    rows.iter()
        .find(|r| r["time_s"] >= t - 1e-9)
        .map(|r| r["base_z"])
        .unwrap_or(f64::NAN)
}

fn daemon(prefix: &str, dir: &Scratch, cfg: &str) -> Proc {
    Proc::start(
        "chirond",
        &bin("chirond"),
        &["--config", cfg],
        prefix,
        &[("CHIRON_FAULT_INJECTION", "1")],
        &dir.0,
    )
}

/// A fresh prefix and scratch directory for test `name`, and `chirond` with fault injection
/// and [`config`]'s plugins at `stiffness`, serving (its commander id seen by the monitor).
fn serving_daemon(name: &str, stiffness: &str) -> (String, Scratch, Proc, Monitor) {
    let (prefix, dir) = prefix_and_dir(name);
    let cfg = config(&dir, stiffness);
    let mut mon = Monitor::new(&prefix);
    let d = daemon(&prefix, &dir, &cfg);
    mon.wait_daemon_up();
    (prefix, dir, d, mon)
}

fn sim(prefix: &str, dir: &Scratch, csv: &std::path::Path, cycles: u64, lockstep: bool) -> Proc {
    let max = cycles.to_string();
    let mut args = vec!["--max-cycles", &max, "--telemetry", csv.to_str().unwrap()];
    if lockstep {
        args.push("--lockstep");
    } else {
        args.extend_from_slice(&["--prio", "70"]);
    }
    start_sim_hal(prefix, dir, &args)
}

/// Runs one cell: the controller from `T_CONTROLLER`, the fault at `T_FAULT`, the figures
/// until `T_AFTER`.
fn run_cell(c: Controller, f: Fault) -> CellResult {
    let tag = format!("cell_{:?}_{}", c, f.name().replace([' ', '+', '-'], "_"));
    let (prefix, dir) = prefix_and_dir("safety");
    let cfg = config(&dir, c.stiffness());
    let mut mon = Monitor::new(&prefix);
    let mut d = daemon(&prefix, &dir, &cfg);
    mon.wait_daemon_up();
    let mut kids = Vec::new();
    let mut pending = c.schedule(&prefix, &mut kids);
    let fault_req: Option<Vec<&str>> = match f {
        Fault::AttitudeTrip => Some(vec!["inject-fault", "safety-trip", "--cycles", "1"]),
        Fault::LastPluginStopped => Some(vec!["stop", c.plugin()]),
        Fault::NanBurst => Some(vec!["inject-fault", "nan", "--cycles", "10"]),
        Fault::ControllerError => Some(vec!["inject-fault", "controller-error", "--cycles", "1"]),
        _ => None,
    };
    if let Some(args) = &fault_req {
        kids.push(chironctl_at(&prefix, T_FAULT, args));
        pending += 1;
    }
    wait_pending(&prefix, pending);
    let csv = dir.0.join("sim.csv");
    let total = ((T_AFTER + 0.2) / PERIOD) as u64;
    let fault_cycle = (T_FAULT / PERIOD) as u64;
    let mut rows;
    let st;
    let mut rows_after: Vec<HashMap<String, f64>> = Vec::new();
    match f {
        Fault::HalRestart => {
            let mut h1 = sim(&prefix, &dir, &csv, fault_cycle, true);
            assert_eq!(h1.wait_exit(300 * SECOND), Some(Some(0)), "{}", h1.stderr());
            rows = read_csv(&csv);
            mon.wait_daemon("HAL lost", 10 * SECOND, |s| s.hal_lost_events >= 1);
            let csv2 = dir.0.join("sim2.csv");
            let mut h2 = sim(
                &prefix,
                &dir,
                &csv2,
                ((T_AFTER - T_FAULT + 0.2) / PERIOD) as u64,
                true,
            );
            assert!(
                wait_hal_time(&mut mon, &mut h2, T_AFTER - T_FAULT),
                "{}",
                h2.stderr()
            );
            st = status(&prefix);
            assert_eq!(h2.wait_exit(300 * SECOND), Some(Some(0)), "{}", h2.stderr());
            rows_after = read_csv(&csv2);
        }
        Fault::SigStop(_) | Fault::Kill9 => {
            let mut h = sim(&prefix, &dir, &csv, total, false);
            assert!(
                wait_hal_time(&mut mon, &mut h, T_FAULT),
                "the simulator never reached {T_FAULT} s: {}",
                h.stderr()
            );
            if let Fault::SigStop(ms) = f {
                d.signal(libc::SIGSTOP);
                std::thread::sleep(Duration::from_millis(ms));
                d.signal(libc::SIGCONT);
            } else {
                d.kill9();
                cleanup_dead_nodes();
                d = daemon(&prefix, &dir, &cfg);
            }
            assert!(wait_hal_time(&mut mon, &mut h, T_AFTER), "{}", h.stderr());
            st = status(&prefix);
            assert_eq!(h.wait_exit(120 * SECOND), Some(Some(0)), "{}", h.stderr());
            rows = read_csv(&csv);
        }
        _ => {
            let mut h = sim(&prefix, &dir, &csv, total, true);
            assert!(wait_hal_time(&mut mon, &mut h, T_AFTER), "{}", h.stderr());
            st = status(&prefix);
            assert_eq!(h.wait_exit(300 * SECOND), Some(Some(0)), "{}", h.stderr());
            rows = read_csv(&csv);
        }
    }
    for mut k in kids {
        let _ = k.kill();
        let _ = k.wait();
    }
    let _ = d.stop(5 * SECOND);
    // figures: base height 2 s after the fault vs just before it; torque steps from 0.1 s
    // before the fault to the end
    let z_before = z_at(&rows, T_FAULT - PERIOD);
    let z_after = if rows_after.is_empty() {
        z_at(&rows, T_AFTER)
    } else {
        z_at(&rows_after, T_AFTER - T_FAULT)
    };
    let start = rows
        .iter()
        .position(|r| r["time_s"] >= T_FAULT - 0.1)
        .unwrap_or(0);
    let (mut max_step, mut step_joint) = max_torque_step(&rows[start..]);
    if !rows_after.is_empty() {
        let (s2, j2) = max_torque_step(&rows_after);
        if s2 > max_step {
            (max_step, step_joint) = (s2, j2);
        }
    }
    let x_at = |t: f64| {
        rows.iter()
            .find(|r| r["time_s"] >= t - 1e-9)
            .map(|r| r["base_x"])
            .unwrap_or(f64::NAN)
    };
    let v_before = (x_at(T_FAULT) - x_at(T_FAULT - 0.2)) / 0.2;
    let v_end = (x_at(T_AFTER) - x_at(T_AFTER - 0.2)) / 0.2;
    let drive = format!("v {v_before:.3} → {v_end:.3} m/s");
    rows.clear();
    // what runs afterwards: nothing but an autostart plugin on a new epoch (or a new daemon)
    let running: Vec<String> = st["plugins"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|p| p["state"] == "running")
        .map(|p| p["name"].as_str().unwrap_or("").to_string())
        .collect();
    let new_session = matches!(f, Fault::HalRestart | Fault::Kill9);
    let plugin_after = running
        .iter()
        .any(|p| !(new_session && p.as_str() == "homing"));
    let after = format!(
        "{}{}",
        st["cause"].as_str().unwrap_or("?"),
        if running.is_empty() {
            String::new()
        } else {
            format!(" [{}]", running.join(","))
        }
    );
    let dz = z_after - z_before;
    let ok = dz.abs() <= 0.03 && max_step <= TORQUE_RATE * PERIOD + 1e-6 && !plugin_after;
    eprintln!(
        "{tag}: dz {dz:+.4} m (before {z_before:.4}), max step {max_step:.2} N·m ({step_joint}), {drive}, after {after}"
    );
    CellResult {
        dz,
        max_step,
        step_joint,
        after,
        plugin_after,
        ok,
    }
}

fn print_matrix(
    title: &str,
    controllers: &[Controller],
    faults: &[Fault],
    cells: &[Vec<CellResult>],
) {
    let mut out = format!(
        "\n{title}\nper cell: Δz (base height 2 s after the fault − before, m) | largest per-cycle applied-torque change (N·m; limit {:.1}) and its joint | daemon hold cause 2 s after [plugins running] | pass\n",
        TORQUE_RATE * PERIOD
    );
    out.push_str(&format!("| {:<20} |", "fault \\ controller"));
    for c in controllers {
        out.push_str(&format!(" {:<53} |", c.name()));
    }
    out.push('\n');
    for (fi, f) in faults.iter().enumerate() {
        out.push_str(&format!("| {:<20} |", f.name()));
        for cell in &cells[fi] {
            out.push_str(&format!(
                " {:+.3} | {:>6.2} {:<11.11} | {:<20.20} | {:<4} |",
                cell.dz,
                cell.max_step,
                cell.step_joint,
                cell.after,
                if cell.ok { "ok" } else { "FAIL" }
            ));
        }
        out.push('\n');
    }
    eprintln!("{out}");
    println!("{out}");
}

const CONTROLLERS: [Controller; 4] = [
    Controller::Homing,
    Controller::ImpedanceLow,
    Controller::ImpedanceHigh,
    Controller::Omnisteering,
];

fn run_matrix(title: &str, faults: &[Fault]) {
    // CHIRON_SAFETY_FAULTS=<substring> runs only the faults whose name contains it (debugging)
    let only = std::env::var("CHIRON_SAFETY_FAULTS").unwrap_or_default();
    let faults: Vec<Fault> = faults
        .iter()
        .copied()
        .filter(|f| f.name().contains(only.as_str()))
        .collect();
    let faults = &faults[..];
    let cells: Vec<Vec<CellResult>> = faults
        .iter()
        .map(|&f| CONTROLLERS.iter().map(|&c| run_cell(c, f)).collect())
        .collect();
    print_matrix(title, &CONTROLLERS, faults, &cells);
    let failed: Vec<String> = faults
        .iter()
        .zip(&cells)
        .flat_map(|(f, row)| {
            CONTROLLERS
                .iter()
                .zip(row)
                .filter(|(_, r)| !r.ok)
                .map(move |(c, r)| {
                    format!(
                        "{} × {}: dz {:+.3} m, step {:.2} N·m, after {}{}",
                        f.name(),
                        c.name(),
                        r.dz,
                        r.max_step,
                        r.after,
                        if r.plugin_after {
                            " (a plugin runs)"
                        } else {
                            ""
                        }
                    )
                })
        })
        .collect();
    assert!(failed.is_empty(), "failed cells:\n{}", failed.join("\n"));
}

#[test]
fn fault_matrix_lockstep() {
    run_matrix(
        "fault matrix (lockstep)",
        &[
            Fault::AttitudeTrip,
            Fault::LastPluginStopped,
            Fault::NanBurst,
            Fault::ControllerError,
            Fault::HalRestart,
        ],
    );
}

#[test]
fn fault_matrix_real_time_daemon_stalls() {
    run_matrix(
        "fault matrix (real time: daemon SIGSTOP, then SIGCONT)",
        &[
            Fault::SigStop(20),
            Fault::SigStop(200),
            Fault::SigStop(2000),
        ],
    );
}

/// Known to fail in the omnisteering cell (see the branch's report): the restarted daemon's
/// homing takes over a robot that the HAL's hold has just braked from 0.5 m/s, and the HAL's
/// joint impedance acting on that motion moves a knee's applied torque by ~11.5 N·m in one
/// cycle, above the 10 N·m the rate allows (the daemon's own command step stays within it).
#[test]
fn fault_matrix_real_time_daemon_kill_and_restart() {
    run_matrix(
        "fault matrix (real time: daemon kill -9, restarted at once)",
        &[Fault::Kill9],
    );
}

#[test]
fn a_nan_in_the_torque_path_ends_in_daemon_hold_until_a_start() {
    let (prefix, dir, mut d, mut mon) = serving_daemon("nanhold", "low");
    let csv = dir.0.join("sim.csv");
    let mut h = sim(&prefix, &dir, &csv, 100_000, true);
    mon.wait_daemon("homing runs", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    chironctl_ok(&prefix, &["start", "impedance_control"]);
    chironctl_ok(&prefix, &["inject-fault", "nan", "--cycles", "1"]);
    let s = mon.wait_daemon("daemon hold", 10 * SECOND, |s| {
        s.loop_state == LoopState::Hold as u32
    });
    assert_eq!(
        s.hold_cause,
        chiron_ipc_types::HoldCause::NonFiniteCommand as u32
    );
    assert!(
        s.plugins.iter().all(|p| p.state != 1),
        "every plugin stopped"
    );
    let st = status(&prefix);
    assert_eq!(
        (st["state"].as_str(), st["cause"].as_str()),
        (Some("hold"), Some("non_finite_command"))
    );
    // it stays in hold by itself
    std::thread::sleep(SECOND);
    let st = status(&prefix);
    assert_eq!(st["state"], "hold", "{st}");
    let hal = h.json_event("hal_exit");
    assert!(hal.is_none(), "the simulator still runs");
    // the HAL never saw a non-finite command
    chironctl_ok(&prefix, &["start", "impedance_control"]);
    mon.wait_daemon("running again after the start", 10 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.hold_cause == 0
    });
    h.stop(10 * SECOND);
    let hal = h.json_event("hal_exit").expect("HAL summary");
    assert_eq!(hal["rejected_commands"], 0, "{hal}");
    assert_eq!(d.stop(5 * SECOND), Some(0));
}

#[test]
fn a_plugin_switch_while_standing_is_bumpless() {
    let (prefix, dir, mut d, _mon) = serving_daemon("switch", "low");
    let mut kids = vec![
        chironctl_at(&prefix, 1.0, &["start", "impedance_control"]),
        chironctl_at(&prefix, 1.01, &["stop", "homing"]),
        chironctl_at(&prefix, 3.0, &["start", "omnisteering"]),
        chironctl_at(&prefix, 3.01, &["stop", "impedance_control"]),
        chironctl_at(&prefix, 5.0, &["start", "impedance_control"]),
        chironctl_at(&prefix, 5.01, &["stop", "omnisteering"]),
    ];
    wait_pending(&prefix, 6);
    let csv = dir.0.join("sim.csv");
    let mut h = sim(&prefix, &dir, &csv, 3500, true);
    assert_eq!(h.wait_exit(300 * SECOND), Some(Some(0)), "{}", h.stderr());
    for k in &mut kids {
        let _ = k.wait();
    }
    let st = status(&prefix);
    let _ = d.stop(5 * SECOND);
    let rows = read_csv(&csv);
    let start = rows.iter().position(|r| r["time_s"] >= 2.5).unwrap();
    let (step, joint) = max_torque_step(&rows[start..]);
    let z: Vec<f64> = rows[start..].iter().map(|r| r["base_z"]).collect();
    let z0 = z[0];
    let dz = z.iter().map(|v| (v - z0).abs()).fold(0.0, f64::max);
    eprintln!(
        "switch impedance → omnisteering → impedance: largest torque step {step:.2} N·m ({joint}), base height within {dz:.4} m; after: {}",
        st["state"]
    );
    assert_eq!(st["state"], "running", "{st}");
    assert!(
        step <= TORQUE_RATE * PERIOD + 1e-6,
        "torque step {step} N·m at {joint} above the rate"
    );
    assert!(dz <= 0.01, "base height moved {dz} m");
}

#[test]
fn an_rt_thread_panic_exits_non_zero_and_stops_the_watchdog() {
    let (prefix, dir) = prefix_and_dir("rtpanic");
    let (sock_path, sock) = notify_socket(&dir, Duration::from_millis(100));
    let cfg = config(&dir, "low");
    let mut mon = Monitor::new(&prefix);
    let mut d = Proc::start(
        "chirond",
        &bin("chirond"),
        &["--config", &cfg],
        &prefix,
        &[
            ("CHIRON_FAULT_INJECTION", "1"),
            ("NOTIFY_SOCKET", sock_path.as_str()),
            ("WATCHDOG_USEC", "200000"),
        ],
        &dir.0,
    );
    let csv = dir.0.join("sim.csv");
    let mut h = sim(&prefix, &dir, &csv, 100_000, false);
    mon.wait_daemon("homing runs", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    let mut buf = [0u8; 256];
    let mut watchdogs_before = 0;
    let end = Instant::now() + 2 * SECOND;
    while Instant::now() < end {
        if let Ok(n) = sock.recv(&mut buf)
            && std::str::from_utf8(&buf[..n])
                .unwrap_or("")
                .contains("WATCHDOG=1")
        {
            watchdogs_before += 1;
        }
    }
    assert!(
        watchdogs_before >= 5,
        "WATCHDOG=1 while healthy: {watchdogs_before}"
    );
    let _ = ctl_json(&prefix, &["inject-fault", "rt-panic"]);
    let code = d.wait_exit(10 * SECOND).expect("the daemon exits");
    let mut after = Vec::new();
    while let Ok(n) = sock.recv(&mut buf) {
        after.push(String::from_utf8_lossy(&buf[..n]).to_string());
    }
    // messages sent before the exit may still be queued: none may be a WATCHDOG=1 sent after
    // the fault was reported
    let fault_at = after.iter().position(|m| m.contains("STATUS=fault"));
    assert!(fault_at.is_some(), "the fault is reported: {after:?}");
    assert!(
        after[fault_at.unwrap()..]
            .iter()
            .all(|m| !m.contains("WATCHDOG=1")),
        "no WATCHDOG=1 after the fault: {after:?}"
    );
    assert!(matches!(code, Some(c) if c != 0), "exit code {code:?}");
    let log = d.stderr();
    assert!(log.contains("RT thread ended"), "{log}");
    h.stop(10 * SECOND);
}

#[test]
fn an_rt_thread_that_stops_cycling_is_a_fault_and_a_non_zero_exit() {
    let (prefix, dir) = prefix_and_dir("rtstall");
    let cfg = config(&dir, "low");
    let mut mon = Monitor::new(&prefix);
    let mut d = daemon(&prefix, &dir, &cfg);
    let csv = dir.0.join("sim.csv");
    let mut h = sim(&prefix, &dir, &csv, 100_000, false);
    mon.wait_daemon("homing runs", 20 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    let _ = ctl_json(&prefix, &["inject-fault", "rt-stall"]);
    let t0 = Instant::now();
    let code = d.wait_exit(10 * SECOND).expect("the daemon exits");
    let took = t0.elapsed();
    assert!(matches!(code, Some(c) if c != 0), "exit code {code:?}");
    let log = d.stderr();
    assert!(log.contains("RT thread stopped cycling"), "{log}");
    eprintln!("RT stall detected and exited after {took:?} (rt_stall_s 1 s)");
    assert!(took < 3 * SECOND, "took {took:?}");
    // the HAL held the robot meanwhile (HAL hold), and still runs
    let s = mon.wait_hal("HAL hold", 5 * SECOND, |s| s.mode != 0);
    assert_ne!(s.mode, chiron_ipc_types::HalMode::Damp as u32);
    h.stop(10 * SECOND);
}
