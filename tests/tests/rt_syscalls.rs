//! The RT thread's system calls in steady state: `chirond` (homing and `impedance_control`
//! running) against the dummy HAL, its RT thread (`chirond-rt`) traced with
//! `strace -c -p <tid>` for `CHIRON_RT_SYSCALLS_S` seconds (20 in the suite;
//! `scripts/rt-syscalls` runs a minute). The only calls allowed are the expected wait/notify
//! ones ([`EXPECTED`]); the table (calls per cycle) is printed. (Without `-f`: given a thread
//! id, `strace -f` attaches every thread of the process, and the main thread's sleeps would
//! mix in.)
//!
//! The clock (`clock_gettime`) is a vDSO call, not a system call: it never shows. Needs strace
//! and ptrace rights over the daemon (root here); otherwise the test prints that it did NOT
//! run, and why.

use chiron_system_tests::{
    Monitor, prefix_and_dir, start_tolerant_daemon, start_tolerant_dummy_hal, write_config,
};
use std::process::Command;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

/// The system calls the RT thread may make in steady state, and why.
const EXPECTED: &[(&str, &str)] = &[
    (
        "ppoll",
        "waiting for the HAL's state event, bounded by the watchdog (service::wait_event): the event wait, and the spin's fallback for a late state",
    ),
    (
        "recvfrom",
        "consuming the state event (iceoryx2 listener try_wait: a datagram on its socket; an error while the spin finds none yet)",
    ),
    (
        "restart_syscall",
        "the wait strace interrupted when it attached, resumed by the kernel (once)",
    ),
    (
        "sendto",
        "the command event, only while a listener waits on it (a lockstep HAL; not the dummy HAL)",
    ),
    (
        "clock_nanosleep",
        "the default wait (sleep_then_spin) sleeping on the clock until shortly before the state is due; the joint-list wait at a new epoch",
    ),
];

/// Says on the terminal (past the harness's capture) that the test did not run.
fn not_run(why: &str) {
    let text = format!("\nrt_syscalls NOT RUN here: {why}\n");
    // SAFETY: write(2) of a valid buffer to stderr; the harness captures only print macros.
    unsafe { libc::write(2, text.as_ptr().cast(), text.len()) };
}

/// The tid of `pid`'s thread named `name`.
fn thread_id(pid: u32, name: &str) -> Option<u32> {
    let dir = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    dir.flatten().find_map(|e| {
        let comm = std::fs::read_to_string(e.path().join("comm")).ok()?;
        (comm.trim() == name)
            .then(|| e.file_name().to_str()?.parse().ok())
            .flatten()
    })
}

/// `(syscall, calls, errors)` rows of an `strace -c` summary.
fn parse_summary(text: &str) -> Vec<(String, u64, u64)> {
    let mut rows = Vec::new();
    for line in text.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        if t.len() < 5 || t[0].starts_with('-') || t[0] == "%" {
            continue;
        }
        let name = t[t.len() - 1];
        if name == "total" {
            continue;
        }
        let Ok(calls) = t[3].parse::<u64>() else {
            continue;
        };
        let errors = if t.len() >= 6 {
            t[4].parse().unwrap_or(0)
        } else {
            0
        };
        rows.push((name.to_string(), calls, errors));
    }
    rows
}

#[test]
fn the_rt_thread_makes_only_wait_and_notify_syscalls_in_steady_state() {
    let has_strace = Command::new("sh")
        .args(["-c", "command -v strace"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has_strace {
        not_run("strace is not installed (scripts/setup-deps.sh installs it)");
        return;
    }
    // SAFETY: geteuid never fails.
    if unsafe { libc::geteuid() } != 0 {
        not_run("needs root to ptrace the daemon's RT thread");
        return;
    }
    let seconds: u64 = std::env::var("CHIRON_RT_SYSCALLS_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);

    let (prefix, dir) = prefix_and_dir("rtsyscalls");
    let cfg = write_config(
        &dir,
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low, stab_control_enable: 0}}\n",
    );
    let mut mon = Monitor::new(&prefix);
    let d = start_tolerant_daemon(&prefix, &dir, &cfg);
    let _h = start_tolerant_dummy_hal(&prefix, &dir, &["--prio", "70"]);
    let before = mon.wait_daemon("both plugins running", 15 * SECOND, |s| {
        s.plugins[0].state == 1 && s.plugins[1].state == 1 && s.cycles > 500
    });
    let tid = thread_id(d.pid(), "chirond-rt").expect("chirond has an RT thread named chirond-rt");

    let log = dir.0.join("rt.strace");
    let mut strace = Command::new("strace")
        .args(["-c", "-o"])
        .arg(&log)
        .args(["-p", &tid.to_string()])
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start strace");
    // strace attaches within a moment; the interval counts from the status after that
    std::thread::sleep(Duration::from_millis(500));
    let start = mon.wait_daemon("a status", 5 * SECOND, |_| true);
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(seconds));
    let end = mon.wait_daemon("a newer status", 5 * SECOND, |s| {
        s.stamp_ns > start.stamp_ns
    });
    let traced = t0.elapsed();
    // SAFETY: kill(2) on the strace this test started; SIGINT makes it detach and summarise.
    unsafe { libc::kill(strace.id() as i32, libc::SIGINT) };
    let exited = strace.wait().expect("strace exits");
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let rows = parse_summary(&text);
    let cycles = end.cycles - start.cycles;
    eprintln!(
        "RT thread (tid {tid}) traced {:.1} s, {cycles} cycles (strace {exited}):",
        traced.as_secs_f64()
    );
    eprintln!(
        "  {:<16} {:>9} {:>7} {:>10}",
        "syscall", "calls", "errors", "per cycle"
    );
    for (name, calls, errors) in &rows {
        eprintln!(
            "  {name:<16} {calls:>9} {errors:>7} {:>10.3}",
            *calls as f64 / cycles.max(1) as f64
        );
    }
    assert!(
        !rows.is_empty(),
        "no strace summary (did strace attach?): {text}"
    );
    assert!(
        cycles as f64 > 0.5 * traced.as_secs_f64() / 0.002,
        "the traced loop kept cycling at 2 ms: {cycles} cycles in {traced:?} (before the trace: {})",
        before.cycles
    );
    let unexpected: Vec<&(String, u64, u64)> = rows
        .iter()
        .filter(|(name, _, _)| !EXPECTED.iter().any(|(e, _)| e == name))
        .collect();
    assert!(
        unexpected.is_empty(),
        "the RT thread made system calls outside the wait/notify set {:?}: {unexpected:?}",
        EXPECTED.iter().map(|(n, _)| *n).collect::<Vec<_>>()
    );
    // the thread blocks every cycle (sleep_then_spin: on the clock, then a short spin, then on
    // the event when the state is late; event: on the event), it does not spin a period away
    let calls = |n: &str| rows.iter().find(|r| r.0 == n).map_or(0, |r| r.1);
    assert!(
        (calls("ppoll") + calls("clock_nanosleep")) as f64 > 0.5 * cycles as f64,
        "one blocking wait per cycle: {rows:?}"
    );
    assert!(calls("restart_syscall") <= 1, "{rows:?}");
}
