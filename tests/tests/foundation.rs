//! Foundation system tests: real `chirond` and `chiron-dummy-hal` processes over real iceoryx2
//! shared memory (each test under its own service prefix).

use chiron_ipc_types::{HalMode, LoopState, joint_status};
use chiron_system_tests::{
    Monitor, Proc, Scratch, bin, cleanup_dead_nodes, notify_socket, prefix_and_dir, repo_root,
    start_dummy_hal, unique_prefix, write_config,
};
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

fn daemon(prefix: &str, dir: &Scratch, extra: &[&str], env: &[(&str, &str)]) -> Proc {
    Proc::start("chirond", &bin("chirond"), extra, prefix, env, &dir.0)
}

fn dummy_hal(prefix: &str, dir: &Scratch, extra: &[&str]) -> Proc {
    start_dummy_hal(prefix, dir, extra)
}

#[test]
fn ten_seconds_at_2ms_commands_echo_states_and_both_sides_count_the_same_misses() {
    let (prefix, dir) = prefix_and_dir("tenseconds");
    let mut mon = Monitor::new(&prefix);
    let mut d = daemon(&prefix, &dir, &[], &[]);
    let mut h = dummy_hal(&prefix, &dir, &["--prio", "70", "--max-cycles", "5000"]);

    // Watch the streams while the HAL runs its 5000 cycles (10 s at 2 ms).
    let mut states = Vec::new();
    let mut commands = Vec::new();
    let end = Instant::now() + 40 * SECOND;
    while h.wait_exit(Duration::from_micros(300)).is_none() {
        mon.states(&mut states);
        mon.commands(&mut commands);
        assert!(Instant::now() < end, "HAL did not finish its 5000 cycles");
    }
    mon.states(&mut states);
    mon.commands(&mut commands);
    let hal = h
        .json_event("hal_exit")
        .unwrap_or_else(|| panic!("no HAL summary: {}", h.stderr()));
    assert_eq!(
        d.stop(5 * SECOND),
        Some(0),
        "daemon exit; stderr: {}",
        d.stderr()
    );
    let dm = d
        .json_event("daemon_exit")
        .unwrap_or_else(|| panic!("no daemon summary: {}", d.stderr()));

    assert_eq!(hal["cycles"], 5000);
    // Every command answers exactly one state of this HAL, in order, echoing its sequence.
    let epoch = states[0].header.hal_epoch;
    let mut last = 0;
    // commands whose state the monitor saw too: the stamp echo is checked on each of them, and
    // they must be most of the run (a monitor that missed the states checks nothing)
    let mut echoed = 0usize;
    for c in &commands {
        assert_eq!(c.header.hal_epoch, epoch);
        assert!(c.header.sequence > last, "command sequences must increase");
        last = c.header.sequence;
        if let Some(s) = states
            .iter()
            .find(|s| s.header.sequence == c.header.sequence)
        {
            assert_eq!(
                c.header.state_stamp_ns, s.header.stamp_ns,
                "command must echo its state's stamp"
            );
            echoed += 1;
        }
    }
    assert!(
        echoed > 2500,
        "the stamp echo was checked on only {echoed} of {} commands ({} states seen)",
        commands.len(),
        states.len()
    );
    assert!(
        commands.len() > 2500,
        "monitor saw only {} commands",
        commands.len()
    );
    // Both watchdogs count the same misses (stamped late, or never answered), by one rule on
    // data both see, however the machine stalls either process; the VM may miss some.
    assert_eq!(
        hal["missed_commands"], dm["deadline_misses"],
        "HAL {hal} vs daemon {dm}"
    );
    let applied = hal["commands_applied"].as_u64().unwrap();
    let missed = hal["missed_commands"].as_u64().unwrap();
    // Cycles before the daemon's first answer (it answers once it has mapped the joints) are
    // no daemon's misses; the daemon must answer within 1 s of the HAL's first state.
    let before_first = hal["cycles_before_first_command"].as_u64().unwrap();
    assert!(
        before_first < 500,
        "the daemon took {before_first} cycles to answer: {hal}"
    );
    // Stamped in time but seen after the HAL's check (the machine stalled between the two):
    // the HAL held the previous command; no miss of the daemon's.
    let late_arrivals = hal["late_arrivals"].as_u64().unwrap();
    assert!(
        applied + missed + late_arrivals + before_first >= 4999,
        "every cycle is applied, missed, a late arrival, or before the first command: {hal}"
    );
    assert!(dm["cycles"].as_u64().unwrap() >= applied);
    eprintln!("10 s run: HAL {hal}\ndaemon {dm}");
}

#[test]
fn hal_killed_is_reported_lost_within_three_periods_and_a_new_hal_is_picked_up() {
    let (prefix, dir) = prefix_and_dir("halkill");
    let mut mon = Monitor::new(&prefix);
    // three periods, configured (the default is 10): the bound asserted below
    let cfg = write_config(&dir, "watchdog:\n  hal_lost_periods: 3\n");
    let mut d = daemon(&prefix, &dir, &["--config", &cfg], &[]);
    let mut h1 = dummy_hal(&prefix, &dir, &["--prio", "70"]);
    let s1 = mon.wait_daemon("running on the first HAL", 10 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.cycles > 200 && s.plugins[0].state == 1
    });
    h1.kill9();
    let lost = mon.wait_daemon("HAL lost", 5 * SECOND, |s| s.hal_lost_events >= 1);
    assert_eq!(lost.loop_state, LoopState::HalLost as u32);
    assert_eq!(
        lost.plugins[0].state, 0,
        "plugins are stopped while the HAL is lost"
    );
    // The daemon declares the HAL lost after 3 silent periods (6 ms); allow 2 ms wake-up jitter.
    let log = d.stderr();
    let silence_ms: f64 = log
        .lines()
        .find(|l| l.contains("HAL lost"))
        .and_then(|l| l.split("silence_ms=\"").nth(1))
        .and_then(|r| r.split('"').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no HAL-lost line with silence in the daemon log:\n{log}"));
    assert!(
        (6.0..8.0).contains(&silence_ms),
        "HAL declared lost after {silence_ms} ms of silence"
    );

    cleanup_dead_nodes();
    let mut h2 = dummy_hal(&prefix, &dir, &["--prio", "70"]);
    let s2 = mon.wait_daemon("running on the second HAL", 10 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32
            && s.hal_epoch != s1.hal_epoch
            && s.plugins[0].state == 1
    });
    assert_eq!(
        s2.commander_id, s1.commander_id,
        "the same daemon process serves the new HAL"
    );
    assert_eq!(s2.hal_epochs_seen, 2);
    let c0 = s2.cycles;
    mon.wait_daemon("cycles continue", 5 * SECOND, |s| s.cycles > c0 + 200);
    h2.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0));
}

#[test]
fn daemon_killed_puts_the_hal_in_safe_mode_and_a_restarted_daemon_takes_over() {
    let (prefix, dir) = prefix_and_dir("daemonkill");
    let mut mon = Monitor::new(&prefix);
    let mut h = dummy_hal(&prefix, &dir, &["--prio", "70", "--hold-cycles", "2"]);
    let mut d1 = daemon(&prefix, &dir, &[], &[]);
    mon.wait_hal("normal mode", 10 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.commands_applied > 100
    });
    let mut states = Vec::new();
    mon.states(&mut states);
    states.clear();
    // a sample received just before the kill stays in the list: the last normal one is it or
    // a later one
    let t0 = Instant::now();
    while states.is_empty() {
        mon.states(&mut states);
        assert!(t0.elapsed() < SECOND, "no state sample before the kill");
        std::thread::sleep(Duration::from_micros(100));
    }
    d1.kill9();
    // Each state sample carries the HAL's mode: find the first safe one and count cycles.
    let end = Instant::now() + 3 * SECOND;
    let mut safe_at = None;
    while safe_at.is_none() && Instant::now() < end {
        mon.states(&mut states);
        safe_at = states
            .iter()
            .position(|s| s.header.hal_mode == HalMode::Safe as u32);
        std::thread::sleep(Duration::from_micros(500));
    }
    let safe_at =
        safe_at.unwrap_or_else(|| panic!("HAL never reported safe mode after the daemon died"));
    let safe = &states[safe_at];
    assert_ne!(
        safe.joints[0].status & joint_status::SAFE,
        0,
        "joints flagged safe"
    );
    // Hold 2 cycles, then safe: the mode is in the next sample, so at most 4 cycles after the last command.
    let last_normal = states[..safe_at]
        .iter()
        .rev()
        .find(|s| s.header.hal_mode == HalMode::Normal as u32);
    let n = last_normal.unwrap_or_else(|| {
        panic!(
            "no normal sample before the first safe one (monitor saw sequences {:?})",
            states.iter().map(|s| s.header.sequence).collect::<Vec<_>>()
        )
    });
    // the monitor saw every sample from the last normal one to the first safe one (its
    // service buffers 4), so the count below is the HAL's, not the monitor's
    let seen: Vec<u64> = states[..=safe_at]
        .iter()
        .map(|s| s.header.sequence)
        .filter(|&q| q >= n.header.sequence)
        .collect();
    assert_eq!(
        seen,
        (n.header.sequence..=safe.header.sequence).collect::<Vec<_>>(),
        "the monitor missed samples between the last normal and the first safe one"
    );
    assert!(
        safe.header.sequence - n.header.sequence <= 4,
        "safe {} cycles after normal",
        safe.header.sequence - n.header.sequence
    );
    let before = mon.wait_hal("safe entry counted", 3 * SECOND, |s| {
        s.safe_mode_entries >= 1
    });

    cleanup_dead_nodes();
    let mut d2 = daemon(&prefix, &dir, &[], &[]);
    mon.wait_hal("normal again under the new daemon", 10 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.commands_applied > before.commands_applied + 100
    });
    assert_eq!(d2.stop(5 * SECOND), Some(0));
    h.stop(5 * SECOND);
}

/// Whether process `pid` has `/dev/cpu_dma_latency` open.
fn holds_cpu_latency_request(pid: u32) -> bool {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|fds| {
            fds.filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                .any(|l| l == std::path::Path::new("/dev/cpu_dma_latency"))
        })
        .unwrap_or(false)
}

#[test]
fn the_daemon_holds_a_cpu_latency_request_only_when_configured() {
    assert!(
        std::path::Path::new("/dev/cpu_dma_latency").exists(),
        "this test needs the kernel's PM QoS device /dev/cpu_dma_latency"
    );
    let (prefix, dir) = prefix_and_dir("cpulatency");
    let mut mon = Monitor::new(&prefix);
    let mut d = daemon(
        &prefix,
        &dir,
        &["--set", "watchdog.cpu_dma_latency_us=0"],
        &[],
    );
    let first = mon
        .wait_daemon("daemon up", 10 * SECOND, |s| s.commander_id != 0)
        .commander_id;
    assert!(
        holds_cpu_latency_request(d.pid()),
        "watchdog.cpu_dma_latency_us: 0 holds the request:\n{}",
        d.stderr()
    );
    assert!(
        d.stderr().contains("CPU wake-up latency request held"),
        "{}",
        d.stderr()
    );
    // While someone holds 0 µs, the device reads the aggregate request: 0.
    let value = std::fs::read("/dev/cpu_dma_latency").unwrap();
    assert_eq!(i32::from_ne_bytes(value[..4].try_into().unwrap()), 0);
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());

    let mut off = daemon(&prefix, &dir, &[], &[]);
    mon.wait_daemon("daemon up without the request", 10 * SECOND, |s| {
        s.commander_id != 0 && s.commander_id != first
    });
    assert!(
        !holds_cpu_latency_request(off.pid()),
        "the built-in default (`null`) makes no request:\n{}",
        off.stderr()
    );
    assert_eq!(off.stop(5 * SECOND), Some(0), "{}", off.stderr());
}

#[test]
fn a_second_commander_is_refused() {
    let (prefix, dir) = prefix_and_dir("twocommanders");
    let mut mon = Monitor::new(&prefix);
    let mut d1 = daemon(&prefix, &dir, &[], &[]);
    mon.wait_daemon("first daemon up", 10 * SECOND, |s| s.commander_id != 0);
    let mut d2 = daemon(&prefix, &dir, &[], &[]);
    let code = d2.wait_exit(10 * SECOND).expect("second daemon must exit");
    assert_eq!(code, Some(2));
    assert!(d2.stderr().contains("another commander"), "{}", d2.stderr());
    assert_eq!(d1.stop(5 * SECOND), Some(0));
}

#[test]
fn nan_state_samples_never_produce_a_nan_torque() {
    let (prefix, dir) = prefix_and_dir("nanstate");
    let mut mon = Monitor::new(&prefix);
    let mut d = daemon(&prefix, &dir, &[], &[]);
    let mut h = dummy_hal(
        &prefix,
        &dir,
        &["--nan-state-at", "300,301,302,900", "--max-cycles", "1200"],
    );
    let mut commands = Vec::new();
    while h.wait_exit(Duration::from_micros(300)).is_none() {
        mon.commands(&mut commands);
    }
    mon.commands(&mut commands);
    let hal = h.json_event("hal_exit").expect("HAL summary");
    assert_eq!(d.stop(5 * SECOND), Some(0));
    let dm = d.json_event("daemon_exit").expect("daemon summary");
    assert_eq!(dm["rejected_states"], 4, "{dm}");
    assert_eq!(
        hal["rejected_commands"], 0,
        "the daemon never sent a non-finite set-point: {hal}"
    );
    for c in &commands {
        for sp in &c.joints[..c.header.joint_count as usize] {
            assert!(
                sp.is_valid(),
                "command {} has a non-finite set-point",
                c.header.sequence
            );
        }
    }
    // The answer to a NaN sample is the daemon hold at the last valid posture (a fault): joint
    // impedance, finite, on every joint.
    let c = commands
        .iter()
        .find(|c| c.header.sequence == 301)
        .unwrap_or_else(|| {
            let near: Vec<u64> = commands
                .iter()
                .map(|c| c.header.sequence)
                .filter(|s| (290..=312).contains(s))
                .collect();
            panic!(
                "no command answering NaN sample 301 seen ({} commands seen; sequences 290-312 \
                 seen: {near:?}; daemon: {dm}; HAL: {hal})",
                commands.len()
            )
        });
    assert!(
        c.joints[..c.header.joint_count as usize]
            .iter()
            .all(|sp| sp.mode == chiron_ipc_types::JointMode::Impedance as u32),
        "the answer to NaN sample 301 is joint impedance on every joint: {:?}",
        &c.joints[..c.header.joint_count as usize]
    );
}

#[test]
fn under_systemd_notify_socket_the_daemon_sends_ready_and_watchdog() {
    let (prefix, dir) = prefix_and_dir("sdnotify");
    let (sock_path, sock) = notify_socket(&dir, Duration::from_millis(200));
    let mut d = daemon(
        &prefix,
        &dir,
        &[],
        &[
            ("NOTIFY_SOCKET", sock_path.as_str()),
            ("WATCHDOG_USEC", "200000"),
        ],
    );
    // Before a HAL answers there is no READY.
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(600) {
        if let Ok(n) = sock.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
    }
    assert!(
        !got.iter().any(|m| m.contains("READY=1")),
        "READY before the first cycle: {got:?}"
    );
    let mut h = dummy_hal(&prefix, &dir, &[]);
    let end = Instant::now() + 10 * SECOND;
    while Instant::now() < end
        && !(got.iter().any(|m| m.contains("READY=1"))
            && got.iter().any(|m| m.contains("WATCHDOG=1")))
    {
        if let Ok(n) = sock.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
    }
    assert!(got.iter().any(|m| m.contains("READY=1")), "{got:?}");
    assert!(got.iter().any(|m| m.contains("WATCHDOG=1")), "{got:?}");
    assert!(got.iter().any(|m| m.contains("STATUS=")), "{got:?}");
    h.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0));
}

#[test]
fn systemd_analyze_verify_accepts_the_unit_files() {
    let dir = Scratch::new("units");
    let src = repo_root().join("config/systemd");
    let bins = chiron_system_tests::bin_dir();
    // The units name /usr/local/bin (where scripts/install-systemd.sh puts the binaries);
    // verify them against this build's binaries, which systemd-analyze checks exist.
    for entry in std::fs::read_dir(&src).unwrap() {
        let p = entry.unwrap().path();
        let text = std::fs::read_to_string(&p).unwrap();
        let mut text = text.replace("/usr/local/bin/", &format!("{}/", bins.display()));
        for b in ["chiron-sim-hal", "chiron-can-hal"] {
            if !bins.join(b).exists() {
                // Not built in this profile yet: point at the dummy HAL so only the unit is checked.
                text = text.replace(
                    &format!("{}/{b}", bins.display()),
                    &format!("{}/chiron-dummy-hal", bins.display()),
                );
            }
        }
        std::fs::write(dir.0.join(p.file_name().unwrap()), text).unwrap();
    }
    let units: Vec<_> = std::fs::read_dir(&dir.0)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(units.len(), 5, "chirond, three HALs and the target");
    let out = std::process::Command::new("systemd-analyze")
        .arg("verify")
        .args(&units)
        .env("SYSTEMD_LOG_LEVEL", "warning")
        .output()
        .expect("systemd-analyze must be installed (Debian package systemd)");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let ours: Vec<&str> = stderr.lines().filter(|l| l.contains("chiron")).collect();
    assert!(
        out.status.success() && ours.is_empty(),
        "systemd-analyze verify failed:\n{stderr}"
    );
    // Least privilege (README "Users and permissions"): every service's exposure, as systemd
    // rates it offline, is at most 3.0 of 10 (9.6 "UNSAFE" when the units ran as root).
    for unit in units
        .iter()
        .filter(|u| u.extension().is_some_and(|e| e == "service"))
    {
        let out = std::process::Command::new("systemd-analyze")
            .args(["security", "--offline=true"])
            .arg(unit)
            .env("SYSTEMD_LOG_LEVEL", "warning")
            .output()
            .expect("systemd-analyze security");
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text
            .lines()
            .find(|l| l.contains("Overall exposure level"))
            .unwrap_or_else(|| panic!("no exposure figure for {}:\n{text}", unit.display()));
        let exposure: f64 = line
            .rsplit(':')
            .next()
            .and_then(|t| t.split_whitespace().next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("cannot read the exposure in: {line}"));
        eprintln!("{}: exposure {exposure}", unit.display());
        assert!(exposure <= 3.0, "{line}\n{text}");
    }
}

#[test]
fn bad_configuration_exits_non_zero_naming_file_line_and_field() {
    let dir = Scratch::new("badconfig");
    let cases = [
        (
            "unknown.yaml",
            "watchdog:\n  hal_lost_period: 3\n",
            ":2:",
            "hal_lost_period",
        ),
        (
            "wrongtype.yaml",
            "threads:\n  rt_main:\n    sched: fifo\n    prio: high\n    period: 0.002\n",
            ":4:",
            "threads.rt_main",
        ),
        (
            "nourdf.yaml",
            "robot:\n  urdf_path: does/not/exist.urdf\n",
            ":2:",
            "robot.urdf_path",
        ),
        (
            "badplugin.yaml",
            "plugins:\n  homing:\n    type: homing\n    params: {duration: -1}\n",
            ":4:",
            "plugins.homing.params",
        ),
        (
            "unknownplugin.yaml",
            "plugins:\n  foo:\n    type: warp_drive\n",
            ":3:",
            "plugins.foo.type",
        ),
    ];
    for (file, text, line, field) in cases {
        let path = dir.0.join(file);
        std::fs::write(&path, text).unwrap();
        for sub in ["run", "check-config"] {
            let out = std::process::Command::new(bin("chirond"))
                .args(["--config", path.to_str().unwrap(), sub])
                .env("CHIRON_SERVICE_PREFIX", unique_prefix("badconfig"))
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{file} {sub}: {err}");
            assert!(
                err.contains(&format!("{}{line}", path.display())),
                "{file}: no file:line in: {err}"
            );
            assert!(
                err.contains(field),
                "{file}: field {field} not named in: {err}"
            );
        }
    }
}
