//! Crash matrix (issue 14): `kill -9` or SIGSTOP of the daemon, of the HAL (the dummy HAL, the
//! simulator in real time, the CAN HAL) and of the CAN bus's other side (the virtual drives
//! process), each at a random phase of the 2 ms cycle, and a check that every run ends in the
//! defined safe state of DESIGN.md "Safety model" within its bound, with no torque plugin
//! resuming without a request.
//!
//! Per run: the rig is armed (`impedance_control` running, the HAL normal); the test waits for a
//! state sample, waits a random delay of 0..2 ms after it (the phase; seeded, printed), sends the
//! signal and measures the time to the safe state:
//!
//! | fault | safe state | bound |
//! | --- | --- | --- |
//! | daemon killed / stopped | HAL hold (`hal_mode` safe in the state stream) | `hold_cycles` + 2 cycles after the last state the daemon answered (its last command seen): the HAL holds that command `hold_cycles` cycles, decides hold in the next, and a state carries the mode decided in the cycle before it. Counted from the last answer, not from kill(2): a SIGSTOP stops a multi-threaded process only once one of its threads runs and starts the group stop, so the RT thread may answer a few more states |
//! | dummy / sim HAL killed / stopped | daemon `hal_lost` (plugins stopped) | `hal_lost_periods` × period (20 ms), observed through the daemon's 10 Hz status: + one status period (100 ms) + 100 ms for a loaded machine |
//! | CAN HAL killed / stopped | every drive's heartbeat consumer fires and runs 0x6007 = 3 (quick stop), from the drives' log | `drive_heartbeat_consumer_ms` (60 ms) + 15 ms (the emulator's 1 ms receive wait and 10 ms back-off after a receive error, plus scheduling) |
//! | virtual drives killed / stopped | HAL hold (`hal_mode` safe) | `missed_cycles_limit` (5) + 2 cycles |
//!
//! Then the process is resumed (SIGCONT) or restarted, and for 1.5 s the daemon's status must
//! never show `impedance_control` running (after a restart or a new HAL epoch only the autostart
//! plugin, homing, may run; after a SIGCONT the daemon holds); the daemon must have answered the
//! resumed HAL again (loop state `running` or `hold`, a HAL mode reported). Then the rig is
//! re-armed with `chironctl reset` / `start` for the next run.
//!
//! `CHIRON_CRASH_RUNS` (default 12: one run per fault), `CHIRON_CRASH_SEED` (default: from
//! the clock; printed) and `CHIRON_CRASH_RIGS` (default `dummy,sim,can`) set the runs; `scripts/crash-matrix --runs N` runs the long version. The
//! table printed at the end: fault × phase bucket (runs, safe within bound, worst time to safe).

use chiron_ipc_types::{HalMode, JointCommand, LoopState, RobotState};
use chiron_system_tests::witness::monotonic_ns;
use chiron_system_tests::{
    Monitor, Proc, Scratch, bin, chironctl, cleanup_dead_nodes, free_udp_port, unique_prefix,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const SECOND: Duration = Duration::from_secs(1);
/// `--hold-cycles` given to every HAL (the default, made explicit).
const HOLD_CYCLES: u64 = 2;
/// config/hal/can.yaml: `missed_cycles_limit` (K).
const CAN_MISSED_CYCLES_LIMIT: u64 = 5;
/// config/hal/can.yaml: `drive_heartbeat_consumer_ms`.
const DRIVE_CONSUMER_MS: f64 = 60.0;
/// config/hal/can.yaml: `abort_connection_option` (3 = quick stop).
const ABORT_OPTION: &str = "abort_option: 3";
/// The daemon's default `hal_lost_periods` × 2 ms, ms.
const HAL_LOST_MS: f64 = 20.0;
/// Observation slack of the daemon's 10 Hz status: one status period + 100 ms, ms.
const STATUS_SLACK_MS: f64 = 200.0;
/// Drives of the shipped CAN mapping.
const CAN_DRIVES: usize = 37;
/// Buses of the shipped CAN mapping.
const CAN_BUSES: usize = 10;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum RigKind {
    Dummy,
    Sim,
    Can,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Target {
    Daemon,
    Hal,
    Drives,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Sig {
    Kill9,
    Stop,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Fault {
    rig: RigKind,
    target: Target,
    sig: Sig,
}

impl Fault {
    fn name(self) -> String {
        let who = match (self.rig, self.target) {
            (RigKind::Dummy, Target::Daemon) => "daemon (dummy HAL)",
            (RigKind::Sim, Target::Daemon) => "daemon (sim HAL)",
            (RigKind::Can, Target::Daemon) => "daemon (CAN HAL)",
            (RigKind::Dummy, _) => "dummy HAL",
            (RigKind::Sim, _) => "sim HAL",
            (RigKind::Can, Target::Hal) => "CAN HAL",
            (RigKind::Can, Target::Drives) => "virtual drives",
        };
        let sig = match self.sig {
            Sig::Kill9 => "kill -9",
            Sig::Stop => "SIGSTOP",
        };
        format!("{who} {sig}")
    }

    /// The bound, for the table.
    fn bound(self) -> String {
        match (self.rig, self.target) {
            (_, Target::Daemon) => format!("HAL hold ≤ {} cycles", HOLD_CYCLES + 2),
            (RigKind::Can, Target::Hal) => {
                format!("drives quick stop ≤ {:.0} ms", DRIVE_CONSUMER_MS + 15.0)
            }
            (RigKind::Can, Target::Drives) => {
                format!("HAL hold ≤ {} cycles", CAN_MISSED_CYCLES_LIMIT + 2)
            }
            _ => format!("hal_lost ≤ {:.0} ms", HAL_LOST_MS + STATUS_SLACK_MS),
        }
    }
}

const FAULTS: [Fault; 12] = {
    use RigKind::*;
    use Sig::*;
    use Target::*;
    [
        Fault {
            rig: Dummy,
            target: Daemon,
            sig: Kill9,
        },
        Fault {
            rig: Dummy,
            target: Daemon,
            sig: Stop,
        },
        Fault {
            rig: Dummy,
            target: Hal,
            sig: Kill9,
        },
        Fault {
            rig: Dummy,
            target: Hal,
            sig: Stop,
        },
        Fault {
            rig: Sim,
            target: Daemon,
            sig: Kill9,
        },
        Fault {
            rig: Sim,
            target: Daemon,
            sig: Stop,
        },
        Fault {
            rig: Sim,
            target: Hal,
            sig: Kill9,
        },
        Fault {
            rig: Sim,
            target: Hal,
            sig: Stop,
        },
        Fault {
            rig: Can,
            target: Hal,
            sig: Kill9,
        },
        Fault {
            rig: Can,
            target: Hal,
            sig: Stop,
        },
        Fault {
            rig: Can,
            target: Drives,
            sig: Kill9,
        },
        Fault {
            rig: Can,
            target: Drives,
            sig: Stop,
        },
    ]
};

/// xorshift64*: a seeded, printed sequence of delays.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// The calling thread to SCHED_FIFO `prio` (None: back to SCHED_OTHER); false if refused.
fn set_fifo(prio: Option<i32>) -> bool {
    let (policy, p) = match prio {
        Some(p) => (libc::SCHED_FIFO, p),
        None => (libc::SCHED_OTHER, 0),
    };
    let param = libc::sched_param { sched_priority: p };
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a valid parameter.
    unsafe { libc::sched_setscheduler(0, policy, &param) == 0 }
}

fn wall_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Seconds since the epoch of a tracing timestamp `2026-12-15T04:30:00.123456Z`.
fn parse_rfc3339(s: &str) -> Option<f64> {
    let s = s.strip_suffix('Z')?;
    let (date, time) = s.split_once('T')?;
    let mut d = date.split('-').map(|x| x.parse::<i64>().ok());
    let (y, m, dd) = (d.next()??, d.next()??, d.next()??);
    let mut t = time.split(':');
    let (hh, mm) = (
        t.next()?.parse::<i64>().ok()?,
        t.next()?.parse::<i64>().ok()?,
    );
    let sec: f64 = t.next()?.parse().ok()?;
    // days from civil (Howard Hinnant's algorithm)
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + dd - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some((days * 86_400 + hh * 3600 + mm * 60) as f64 + sec)
}

fn ctl_json(prefix: &str, args: &[&str]) -> (bool, serde_json::Value) {
    let o = chironctl(prefix, args);
    (o.ok(), o.json)
}

fn plugin_running(status: &serde_json::Value, name: &str) -> bool {
    status["plugins"]
        .as_array()
        .into_iter()
        .flatten()
        .any(|p| p["name"] == name && p["state"] == "running")
}

/// Daemon + HAL (+ drives) of one kind, restarted piecewise by the faults.
struct Rig {
    kind: RigKind,
    prefix: String,
    cfg: PathBuf,
    bus: Vec<String>,
    mon: Monitor,
    daemon: Proc,
    hal: Proc,
    drives: Option<Proc>,
    dir: Scratch,
}

impl Rig {
    fn start(kind: RigKind) -> Rig {
        let name = format!("crash_{kind:?}").to_lowercase();
        let prefix = unique_prefix(&name);
        let dir = Scratch::new(&name);
        let cfg = dir.0.join("chirond.yaml");
        std::fs::write(
            &cfg,
            "plugins:\n  homing: {type: homing, autostart: true, params: {min_duration: 0.3}}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n",
        )
        .expect("write chirond.yaml");
        let bus = if kind == RigKind::Can {
            (0..CAN_BUSES)
                .map(|_| format!("udp://127.0.0.1:{}", free_udp_port()))
                .collect()
        } else {
            Vec::new()
        };
        let mon = Monitor::new(&prefix);
        let drives = (kind == RigKind::Can).then(|| start_drives(&prefix, &dir, &bus));
        let daemon = start_daemon(&prefix, &dir, &cfg);
        let hal = start_hal(kind, &prefix, &dir, &bus);
        Rig {
            kind,
            prefix,
            cfg,
            bus,
            mon,
            daemon,
            hal,
            drives,
            dir,
        }
    }

    fn status(&self) -> serde_json::Value {
        ctl_json(&self.prefix, &["status"]).1
    }

    /// `impedance_control` running and the HAL normal; `Err` with the last status otherwise.
    fn arm(&mut self, timeout: Duration) -> Result<(), String> {
        let end = Instant::now() + timeout;
        let mut last = serde_json::Value::Null;
        while Instant::now() < end {
            let st = self.status();
            if plugin_running(&st, "impedance_control")
                && st["state"] == "running"
                && st["hal_mode"] == "normal"
            {
                return Ok(());
            }
            let serving = st["loop_state"] == "running" || st["loop_state"] == "hold";
            if serving && st["hal_mode"] != "none" {
                if st["state"] == "hold" {
                    ctl_json(&self.prefix, &["reset"]);
                }
                ctl_json(&self.prefix, &["stop", "homing"]);
                ctl_json(&self.prefix, &["start", "impedance_control"]);
            }
            last = st;
            std::thread::sleep(Duration::from_millis(200));
        }
        Err(format!("not armed within {timeout:?}; last status {last}"))
    }

    fn proc_mut(&mut self, t: Target) -> &mut Proc {
        match t {
            Target::Daemon => &mut self.daemon,
            Target::Hal => &mut self.hal,
            Target::Drives => self.drives.as_mut().expect("drives of the CAN rig"),
        }
    }

    fn restart(&mut self, t: Target) {
        cleanup_dead_nodes();
        let p = match t {
            Target::Daemon => start_daemon(&self.prefix, &self.dir, &self.cfg),
            Target::Hal => start_hal(self.kind, &self.prefix, &self.dir, &self.bus),
            Target::Drives => start_drives(&self.prefix, &self.dir, &self.bus),
        };
        *self.proc_mut(t) = p;
    }

    fn stop_all(mut self) {
        self.hal.stop(5 * SECOND);
        if let Some(d) = self.drives.as_mut() {
            d.stop(5 * SECOND);
        }
        self.daemon.stop(5 * SECOND);
        cleanup_dead_nodes();
    }
}

fn start_daemon(prefix: &str, dir: &Scratch, cfg: &std::path::Path) -> Proc {
    chiron_system_tests::start_daemon(
        prefix,
        dir,
        &["--config", cfg.to_str().expect("utf-8 path")],
    )
}

fn bus_args(bus: &[String]) -> Vec<&str> {
    bus.iter().flat_map(|b| ["--bus", b.as_str()]).collect()
}

fn start_hal(kind: RigKind, prefix: &str, dir: &Scratch, bus: &[String]) -> Proc {
    let hold = HOLD_CYCLES.to_string();
    let mut args = vec!["--prio", "70", "--hold-cycles", hold.as_str()];
    let program = match kind {
        RigKind::Dummy => "chiron-dummy-hal",
        RigKind::Sim => "chiron-sim-hal",
        RigKind::Can => {
            args.extend(bus_args(bus));
            "chiron-can-hal"
        }
    };
    Proc::start(program, &bin(program), &args, prefix, &[], &dir.0)
}

fn start_drives(prefix: &str, dir: &Scratch, bus: &[String]) -> Proc {
    let mut args = bus_args(bus);
    // below the HAL's bus threads (SCHED_FIFO 80), above everything else (as tests/can.rs)
    args.extend_from_slice(&["--fifo", "60"]);
    Proc::start(
        "drives",
        &bin("chiron-virtual-drives"),
        &args,
        prefix,
        &[],
        &dir.0,
    )
}

/// One run's outcome.
struct RunResult {
    /// Delay after the state sample, µs.
    phase_us: u64,
    /// Time from the signal to the safe state, ms (None: not reached).
    to_safe_ms: Option<f64>,
    within_bound: bool,
    no_reengage: bool,
    detail: String,
}

fn is_safe_mode(m: u32) -> bool {
    m == HalMode::Safe as u32 || m == HalMode::Damp as u32
}

/// Where [`hal_safe_after`] counts the cycles from.
#[derive(Clone, Copy, PartialEq)]
enum From {
    /// The last state stamped at or before the signal (the drives' side).
    LastStateBeforeSignal,
    /// The last state the daemon answered (its last command seen on the command service): a
    /// SIGSTOP stops a multi-threaded process only once one of its threads runs and starts
    /// the group stop, so the RT thread may answer a few more states after kill(2).
    LastAnsweredState,
}

/// Cycles to the HAL's safe state: the first state stamped after `t_fault` in a safe mode.
/// Returns (cycles from the reference of `from`, ms from the signal, ms from the signal to the
/// last command seen) or why it could not be measured.
fn hal_safe_after(
    mon: &mut Monitor,
    before: &[RobotState],
    cmds_before: &[JointCommand],
    t_fault: u64,
    from: From,
) -> Result<(u64, f64, f64), String> {
    let mut last_before = before
        .iter()
        .rev()
        .find(|s| s.header.stamp_ns <= t_fault)
        .map(|s| s.header.sequence);
    let epoch = before.last().map(|s| s.header.hal_epoch).unwrap_or(0);
    let mut last_cmd: Option<(u64, u64)> = cmds_before
        .iter()
        .filter(|c| c.header.hal_epoch == epoch)
        .map(|c| (c.header.sequence, c.header.stamp_ns))
        .max();
    let mut prev_seq: Option<u64> = before.last().map(|s| s.header.sequence);
    let end = Instant::now() + SECOND;
    let (mut states, mut cmds) = (Vec::new(), Vec::new());
    while Instant::now() < end {
        // commands first: a command published before a state was stamped is drained with it
        cmds.clear();
        mon.commands(&mut cmds);
        for c in cmds.iter().filter(|c| c.header.hal_epoch == epoch) {
            if last_cmd.is_none_or(|(q, _)| c.header.sequence > q) {
                last_cmd = Some((c.header.sequence, c.header.stamp_ns));
            }
        }
        states.clear();
        mon.states(&mut states);
        for s in &states {
            if let Some(p) = prev_seq
                && s.header.sequence > p + 1
            {
                return Err(format!(
                    "the monitor lost states {}..{}: the first safe one is unknown",
                    p + 1,
                    s.header.sequence - 1
                ));
            }
            prev_seq = Some(s.header.sequence);
            if s.header.stamp_ns <= t_fault {
                last_before = Some(s.header.sequence);
            } else if is_safe_mode(s.header.hal_mode) {
                let reference = match from {
                    From::LastStateBeforeSignal => last_before,
                    From::LastAnsweredState => last_cmd.map(|c| c.0),
                }
                .ok_or("no reference state or command seen")?;
                let cmd_ms = last_cmd
                    .map(|c| (c.1 as f64 - t_fault as f64) / 1e6)
                    .unwrap_or(f64::NAN);
                return Ok((
                    s.header.sequence.saturating_sub(reference),
                    (s.header.stamp_ns - t_fault) as f64 / 1e6,
                    cmd_ms,
                ));
            }
        }
        std::thread::sleep(Duration::from_micros(300));
    }
    Err("HAL never safe within 1 s".into())
}

/// Nodes whose heartbeat consumer fired in the drives' log after byte `from`, with the latest
/// log time (s since the epoch) and whether every one ran the configured reaction.
fn heartbeat_timeouts(log: &str, from: usize) -> (usize, f64, bool) {
    let mut nodes = std::collections::BTreeSet::new();
    let mut latest = 0.0f64;
    let mut reaction_ok = true;
    for raw in log.get(from..).unwrap_or("").lines() {
        if !raw.contains("HeartbeatTimeout") {
            continue;
        }
        let line = strip_ansi(raw);
        let line = line.as_str();
        let Some(ts) = line.split_whitespace().next().and_then(parse_rfc3339) else {
            continue;
        };
        let node = line
            .split("node=")
            .nth(1)
            .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|n| n.parse::<u32>().ok());
        if let Some(n) = node {
            nodes.insert(n);
        }
        reaction_ok &= line.contains(ABORT_OPTION);
        latest = latest.max(ts);
    }
    (nodes.len(), latest, reaction_ok)
}

/// `text` without ANSI colour sequences (`ESC [ ... m`): the drives' log is coloured.
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\x1b' {
            for c2 in chars.by_ref() {
                if c2.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn run_one(rig: &mut Rig, f: Fault, rng: &mut Rng) -> RunResult {
    let phase_us = rng.below(2000);
    let extra_stop_ms = 100 + rng.below(400);
    let drives_log_from = rig.drives.as_ref().map(|d| d.stderr().len()).unwrap_or(0);
    let lost_before = rig.mon.daemon().map(|s| s.hal_lost_events).unwrap_or(0);
    // The phase: a delay after a state sample seen by this process. This thread runs
    // SCHED_FIFO 90 from the wait for the sample to the end of the measurement, so a loaded
    // machine cannot preempt it between the time taken and the kill(2), nor make it miss states.
    let mut before = Vec::new();
    let mut cmds_before = Vec::new();
    rig.mon.states(&mut before);
    let rt = set_fifo(Some(90));
    let n0 = before.len();
    let wait_end = Instant::now() + Duration::from_millis(20);
    while before.len() == n0 && Instant::now() < wait_end {
        rig.mon.states(&mut before);
    }
    rig.mon.commands(&mut cmds_before);
    let seen = Instant::now();
    while seen.elapsed() < Duration::from_micros(phase_us) {
        std::hint::spin_loop();
    }
    let sig = match f.sig {
        Sig::Kill9 => libc::SIGKILL,
        Sig::Stop => libc::SIGSTOP,
    };
    let t_fault_wall = wall_s();
    let t_fault = monotonic_ns();
    rig.proc_mut(f.target).signal(sig);
    let signal_us = (monotonic_ns() - t_fault) / 1000;

    let (to_safe_ms, within_bound, mut detail) = match (f.rig, f.target) {
        (_, Target::Daemon) | (RigKind::Can, Target::Drives) => {
            let (bound, from) = if f.target == Target::Daemon {
                (HOLD_CYCLES + 2, From::LastAnsweredState)
            } else {
                (CAN_MISSED_CYCLES_LIMIT + 2, From::LastStateBeforeSignal)
            };
            match hal_safe_after(&mut rig.mon, &before, &cmds_before, t_fault, from) {
                Ok((cycles, ms, cmd_ms)) => (
                    Some(ms),
                    cycles <= bound,
                    if from == From::LastAnsweredState {
                        format!(
                            "HAL safe {cycles} cycles after the last answered state ({ms:.2} ms after kill(2); last command {cmd_ms:+.2} ms)"
                        )
                    } else {
                        format!("HAL safe after {cycles} cycles ({ms:.2} ms)")
                    },
                ),
                Err(e) => (None, false, e),
            }
        }
        (RigKind::Can, Target::Hal) => {
            let end = Instant::now() + SECOND;
            let (mut n, mut latest, mut ok) = (0, 0.0, false);
            while Instant::now() < end && n < CAN_DRIVES {
                std::thread::sleep(Duration::from_millis(20));
                let log = rig.drives.as_ref().map(|d| d.stderr()).unwrap_or_default();
                (n, latest, ok) = heartbeat_timeouts(&log, drives_log_from);
            }
            let ms = (latest - t_fault_wall) * 1e3;
            if n == CAN_DRIVES {
                (
                    Some(ms),
                    ok && ms <= DRIVE_CONSUMER_MS + 15.0,
                    format!(
                        "{n} drives' heartbeat consumer fired, last {ms:.1} ms after; reaction ok {ok}"
                    ),
                )
            } else {
                (None, false, format!("only {n} drives reacted within 1 s"))
            }
        }
        _ => {
            let end = Instant::now() + 2 * SECOND;
            let mut seen = None;
            while Instant::now() < end {
                if let Some(s) = rig.mon.daemon()
                    && (s.loop_state == LoopState::HalLost as u32
                        || s.hal_lost_events > lost_before)
                {
                    seen = Some((monotonic_ns() - t_fault) as f64 / 1e6);
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            match seen {
                Some(ms) => (
                    Some(ms),
                    ms <= HAL_LOST_MS + STATUS_SLACK_MS,
                    format!("daemon hal_lost seen after {ms:.1} ms"),
                ),
                None => (None, false, "daemon never declared the HAL lost".into()),
            }
        }
    };

    // the measurement above ran at SCHED_FIFO 90 too (it sleeps between polls), so the
    // monitor's short queues did not overflow
    set_fifo(None);
    // resume or restart
    match f.sig {
        Sig::Stop => {
            std::thread::sleep(Duration::from_millis(extra_stop_ms));
            rig.proc_mut(f.target).signal(libc::SIGCONT);
        }
        Sig::Kill9 => {
            let _ = rig.proc_mut(f.target).wait_exit(2 * SECOND);
            rig.restart(f.target);
        }
    }
    // no re-engagement: for 1.5 s (and until the daemon answers a HAL again), no
    // impedance_control; after a SIGCONT of the daemon or a bus-side fault it holds
    let end = Instant::now() + Duration::from_millis(1500);
    let serve_end = Instant::now() + 20 * SECOND;
    let mut no_reengage = true;
    let mut served = false;
    let mut last = serde_json::Value::Null;
    while Instant::now() < end || (!served && Instant::now() < serve_end) {
        let st = rig.status();
        if st.is_null() {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        }
        if plugin_running(&st, "impedance_control") {
            no_reengage = false;
            detail.push_str(&format!("; impedance_control running again: {st}"));
            break;
        }
        served |= (st["loop_state"] == "running" || st["loop_state"] == "hold")
            && st["hal_mode"] != "none";
        last = st;
        std::thread::sleep(Duration::from_millis(100));
    }
    if !served {
        no_reengage = false;
        detail.push_str(&format!("; the daemon never served the HAL again: {last}"));
    } else {
        detail.push_str(&format!(
            "; after: {} {}",
            last["state"].as_str().unwrap_or("?"),
            last["cause"].as_str().unwrap_or("?")
        ));
    }
    if !rt {
        detail.push_str("; (the injecting thread did not get SCHED_FIFO)");
    }
    if signal_us > 200 {
        detail.push_str(&format!("; kill(2) took {signal_us} µs"));
    }
    RunResult {
        phase_us,
        to_safe_ms,
        within_bound,
        no_reengage,
        detail,
    }
}

#[derive(Default)]
struct Cell {
    runs: u32,
    safe: u32,
    no_reengage: u32,
    worst_ms: f64,
}

fn print_table(cells: &BTreeMap<(Fault, u64), Cell>, seed: u64) {
    println!(
        "\ncrash matrix (seed {seed}): runs / safe within bound and no re-engagement / worst time to safe, per phase bucket (delay after a state sample)"
    );
    println!(
        "{:<28} {:<30} {:>20} {:>20} {:>20} {:>20}",
        "fault", "bound", "0-0.5 ms", "0.5-1 ms", "1-1.5 ms", "1.5-2 ms"
    );
    for f in FAULTS {
        if !(0..4).any(|b| cells.contains_key(&(f, b))) {
            continue;
        }
        let mut line = format!("{:<28} {:<30}", f.name(), f.bound());
        for b in 0..4 {
            let text = match cells.get(&(f, b)) {
                Some(c) => format!(
                    "{}/{} {:.1}ms",
                    c.runs,
                    c.safe.min(c.no_reengage),
                    c.worst_ms
                ),
                None => "-".into(),
            };
            line.push_str(&format!(" {text:>20}"));
        }
        println!("{line}");
    }
}

#[test]
fn every_crash_at_any_phase_ends_safe_within_its_bound_without_re_engagement() {
    let runs: usize = std::env::var("CHIRON_CRASH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(FAULTS.len());
    let seed: u64 = std::env::var("CHIRON_CRASH_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| monotonic_ns() | 1);
    eprintln!(
        "crash matrix: {runs} runs, seed {seed} (CHIRON_CRASH_SEED={seed} repeats the delays)"
    );
    let mut rng = Rng(seed | 1);
    // runs per fault: round-robin over the faults, grouped by rig so a rig is started once
    let rigs = std::env::var("CHIRON_CRASH_RIGS").unwrap_or_else(|_| "dummy,sim,can".into());
    let faults: Vec<Fault> = FAULTS
        .into_iter()
        .filter(|f| rigs.contains(&format!("{:?}", f.rig).to_lowercase()))
        .collect();
    assert!(
        !faults.is_empty(),
        "CHIRON_CRASH_RIGS={rigs} names no rig (dummy, sim, can)"
    );
    let mut plan: BTreeMap<RigKind, Vec<Fault>> = BTreeMap::new();
    for k in 0..runs {
        let f = faults[k % faults.len()];
        plan.entry(f.rig).or_default().push(f);
    }
    let mut cells: BTreeMap<(Fault, u64), Cell> = BTreeMap::new();
    let mut failures = Vec::new();
    let mut k = 0;
    for (kind, faults) in plan {
        let mut rig = Rig::start(kind);
        if let Err(e) = rig.arm(60 * SECOND) {
            panic!(
                "{kind:?} rig: {e}\ndaemon: {}\nHAL: {}",
                rig.daemon.stderr(),
                rig.hal.stderr()
            );
        }
        for f in faults {
            k += 1;
            let r = run_one(&mut rig, f, &mut rng);
            let ok = r.within_bound && r.no_reengage;
            eprintln!(
                "run {k}/{runs}: {} phase {} µs: {} — {}",
                f.name(),
                r.phase_us,
                if ok { "ok" } else { "FAILED" },
                r.detail
            );
            let c = cells.entry((f, r.phase_us / 500)).or_default();
            c.runs += 1;
            c.safe += r.within_bound as u32;
            c.no_reengage += r.no_reengage as u32;
            if let Some(ms) = r.to_safe_ms {
                c.worst_ms = c.worst_ms.max(ms);
            }
            if !ok {
                failures.push(format!(
                    "{} phase {} µs: {}",
                    f.name(),
                    r.phase_us,
                    r.detail
                ));
            }
            // re-arm for the next run; a rig that cannot be re-armed is restarted once
            if let Err(e) = rig.arm(40 * SECOND) {
                eprintln!("{kind:?} rig not re-armed ({e}); restarting it");
                rig.stop_all();
                rig = Rig::start(kind);
                if let Err(e) = rig.arm(60 * SECOND) {
                    panic!("{kind:?} rig restarted but not armed: {e}");
                }
            }
        }
        rig.stop_all();
    }
    print_table(&cells, seed);
    assert!(
        failures.is_empty(),
        "{} of {runs} runs not safe within their bound or re-engaged:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
