//! Bad neighbours (issue 14): processes on the same machine that are not the daemon.
//!
//! * A command with the wrong `commander_id` (or none, or a wrong schema version) is refused by
//!   the HAL's commander gate (`hal/src/commander.rs`) and not applied, while the commander it
//!   follows keeps the joints. (tests/tests/foundation.rs `a_second_commander_is_refused` covers
//!   a second *daemon*, refused by iceoryx2's single publisher slot before the HAL sees
//!   anything; this test sends through the slot itself, the case the gate is for.)
//! * A foreign uid cannot publish commands or send requests to a daemon and HAL running as root
//!   under the default iceoryx2 root path (`/tmp/iceoryx2`, no `CHIRON_IPC_ROOT`: the set-up of
//!   a development machine). tests/tests/privilege.rs covers the installed layout (service
//!   user, `CHIRON_IPC_ROOT`, the operator socket). Under the default root the refusal's text
//!   is iceoryx2's `InternalError` (node creation in root's 0750 `/tmp/iceoryx2`), not the
//!   "is not usable by uid" message `CHIRON_IPC_ROOT` gets: printed here, not asserted.
//! * Extra subscribers on every pub-sub service: slots held by a process that was killed are
//!   reclaimed, so the daemon and the HAL start. Slots held by a live process of the same user
//!   DO keep them from starting (NOT FIXED: iceoryx2 0.10 has no port reservation); they stop
//!   with an error naming the service, and the requirement itself is an ignored test.
//!
//! Needs root (useradd, setpriv, SCHED_FIFO); otherwise the tests print that they did NOT run.

use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{
    HalMode, JointCommand, JointMode, JointSetpoint, LoopState, SCHEMA_VERSION, ServiceNames,
    Zeroed,
};
use chiron_system_tests::witness::monotonic_ns;
use chiron_system_tests::{
    Monitor, Proc, Scratch, TOLERANT_DAEMON_ARGS, bin, chironctl, cleanup_dead_nodes,
    prefix_and_dir, start_daemon, start_tolerant_dummy_hal, with_args,
};
use iceoryx2::port::subscriber::Subscriber;
use std::process::Command;
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);

/// One test at a time: each starts real-time processes on a 2-core machine, and the commander
/// test's stand-in must not miss a cycle.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// Says on the terminal (past the harness's capture) that a test did not run.
fn not_run(test: &str, why: &str) {
    let text = format!("\nneighbours test {test} NOT RUN here: {why}\n");
    // SAFETY: write(2) of a valid buffer to stderr.
    unsafe { libc::write(2, text.as_ptr().cast(), text.len()) };
}

fn is_root() -> bool {
    // SAFETY: geteuid never fails.
    unsafe { libc::geteuid() == 0 }
}

fn dummy_hal(prefix: &str, dir: &Scratch) -> Proc {
    start_tolerant_dummy_hal(prefix, dir, &["--prio", "70"])
}

/// chirond with homing (autostart) and impedance_control.
fn daemon(prefix: &str, dir: &Scratch) -> Proc {
    let cfg = dir.0.join("chirond.yaml");
    std::fs::write(
        &cfg,
        "plugins:\n  homing: {type: homing, autostart: true, params: {min_duration: 0.3}}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n",
    )
    .expect("write chirond.yaml");
    start_daemon(
        prefix,
        dir,
        &with_args(
            &["--config", cfg.to_str().expect("utf-8 path")],
            &TOLERANT_DAEMON_ARGS,
        ),
    )
}

fn is_safe(mode: u32) -> bool {
    mode == HalMode::Safe as u32 || mode == HalMode::Damp as u32
}

fn torque_command(commander_id: u64, schema: u32, tau: f64) -> JointCommand {
    let mut c = JointCommand::zeroed();
    c.header.schema_version = schema;
    c.header.commander_id = commander_id;
    for j in c.joints.iter_mut() {
        *j = JointSetpoint {
            mode: JointMode::Torque as u32,
            tau_ff: tau,
            ..JointSetpoint::OFF
        };
    }
    c
}

/// Our commander's torque and the intruder's, N·m (both within every joint's effort limit).
const TAU_OURS: f64 = 1.0;
const TAU_INTRUDER: f64 = 7.0;

#[test]
fn commands_with_a_wrong_commander_id_are_refused_by_the_hal() {
    let _serial = serial();
    if !is_root() {
        not_run(
            "commands_with_a_wrong_commander_id...",
            "needs root: the stand-in daemon thread runs SCHED_FIFO to answer every 2 ms cycle",
        );
        return;
    }
    let (prefix, dir) = prefix_and_dir("nbgate");
    let names = ServiceNames::new(&prefix);
    let mut mon = Monitor::new(&prefix);
    let mut hal = dummy_hal(&prefix, &dir);

    // A stand-in daemon in this process: it answers every state with commander id OURS; from
    // the second second on, after each answer it also sends, through the same (only) publisher
    // slot, the intruder's answer with another id, one without an id and one with a foreign
    // schema version, each commanding TAU_INTRUDER. Runs at SCHED_FIFO 80 so it never misses a
    // cycle (a HAL in hold would rightly admit a new commander).
    const OURS: u64 = 0x0123_4567_89ab_cdef;
    const INTRUDER: u64 = 0x0bad_0bad_0bad_0bad;
    let thread_names = names.clone();
    let stand_in = std::thread::spawn(move || -> Result<(u64, u64, u64, Vec<f64>), String> {
        let param = libc::sched_param { sched_priority: 80 };
        // SAFETY: sched_setscheduler on the calling thread with a valid parameter.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            return Err("SCHED_FIFO refused".into());
        }
        let node = service::create_node("chiron-nb-standin").map_err(|e| e.to_string())?;
        let publisher = service::command(&node, &thread_names)
            .map_err(|e| e.to_string())?
            .publisher_builder()
            .create()
            .map_err(|e| format!("command publisher: {e:?}"))?;
        let state: Subscriber<Ipc, chiron_ipc_types::RobotState, ()> =
            service::state(&node, &thread_names)
                .map_err(|e| e.to_string())?
                .subscriber_builder()
                .create()
                .map_err(|e| format!("state subscriber: {e:?}"))?;
        let t0 = Instant::now();
        let (mut answered, mut intrusions, mut safe_states) = (0u64, 0u64, 0u64);
        let mut applied = Vec::new();
        // 0..1 s ours alone, 1..3 s the contest, 3..5 s ours alone (the HAL status read then
        // covers the whole contest while the HAL still has its commander)
        while t0.elapsed() < 5 * SECOND {
            let mut newest = None;
            while let Ok(Some(s)) = state.receive() {
                newest = Some(*s.payload());
            }
            let Some(s) = newest else {
                std::thread::sleep(Duration::from_micros(100));
                continue;
            };
            let fill = |mut c: JointCommand| {
                c.header.joint_count = s.header.joint_count;
                c.header.hal_epoch = s.header.hal_epoch;
                c.header.sequence = s.header.sequence;
                c.header.state_stamp_ns = s.header.stamp_ns;
                c.header.stamp_ns = monotonic_ns();
                publisher.send_copy(c).map(|_| ())
            };
            fill(torque_command(OURS, SCHEMA_VERSION, TAU_OURS))
                .map_err(|e| format!("send: {e:?}"))?;
            answered += 1;
            let contest = t0.elapsed() > SECOND && t0.elapsed() < 3 * SECOND;
            if contest && is_safe(s.header.hal_mode) {
                safe_states += 1;
            }
            if contest {
                for c in [
                    torque_command(INTRUDER, SCHEMA_VERSION, TAU_INTRUDER),
                    torque_command(0, SCHEMA_VERSION, TAU_INTRUDER),
                    torque_command(OURS, SCHEMA_VERSION + 1, TAU_INTRUDER),
                ] {
                    fill(c).map_err(|e| format!("send: {e:?}"))?;
                    intrusions += 1;
                }
                // the effort applied in the previous cycle, as the HAL reports it
                if t0.elapsed() > SECOND + Duration::from_millis(20) {
                    applied.push(s.joints[0].applied_effort);
                }
            }
        }
        Ok((answered, intrusions, safe_states, applied))
    });
    // the status is published every few hundred ms: read one from after the contest, while
    // the stand-in still answers
    std::thread::sleep(Duration::from_millis(4300));
    let st = mon.hal().expect("HAL status");
    let (answered, intrusions, safe_states, applied) = stand_in
        .join()
        .expect("stand-in thread")
        .unwrap_or_else(|e| panic!("stand-in daemon: {e}"));
    eprintln!(
        "stand-in answered {answered} states, sent {intrusions} refused-to-be commands; HAL: \
         applied {}, foreign {}, safe entries {}, missed {}",
        st.commands_applied, st.foreign_commands, st.safe_mode_entries, st.missed_commands
    );
    hal.stop(5 * SECOND);
    assert!(
        st.safe_mode_entries == 0 && safe_states == 0,
        "the HAL entered its safe state during the run ({safe_states} safe states in the \
         contest; the stand-in missed cycles: this run cannot tell the gate from a legitimate \
         hand-over): {st:?}"
    );
    assert!(intrusions > 1000, "{intrusions} intruding commands sent");
    // Every intruding command is refused and counted (a few of the last may be sent after the
    // HAL's last status, and some were drained after their cycle: refused all the same).
    assert!(
        st.foreign_commands >= intrusions * 9 / 10 && st.foreign_commands <= intrusions,
        "foreign commands counted {} of {intrusions} sent",
        st.foreign_commands
    );
    // the contest lasts 2 s (1000 cycles) minus the first 20 ms
    assert!(applied.len() > 800, "{} samples", applied.len());
    let intruded = applied
        .iter()
        .filter(|&&t| (t - TAU_OURS).abs() > 1e-9)
        .count();
    assert_eq!(
        intruded,
        0,
        "joint 0's applied effort was not ours in {intruded} of {} cycles (values {:?})",
        applied.len(),
        applied
            .iter()
            .filter(|&&t| (t - TAU_OURS).abs() > 1e-9)
            .take(5)
            .collect::<Vec<_>>()
    );
    cleanup_dead_nodes();
}

/// A throw-away user, removed on drop.
struct Outsider {
    name: String,
    uid: u32,
}

impl Outsider {
    fn create() -> Result<Outsider, String> {
        let name = format!("chironnb{}", std::process::id() % 100_000);
        let out = Command::new("useradd")
            .args([
                "--system",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                &name,
            ])
            .output()
            .map_err(|e| format!("useradd: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "useradd {name}: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        let id = Command::new("id")
            .args(["-u", &name])
            .output()
            .map_err(|e| e.to_string())?;
        let uid = String::from_utf8_lossy(&id.stdout)
            .trim()
            .parse()
            .map_err(|e| format!("id -u {name}: {e}"))?;
        Ok(Outsider { name, uid })
    }

    /// `program args` as this user (no groups, no capabilities), with `prefix`.
    fn run(&self, program: &str, args: &[&str], prefix: &str) -> (i32, String) {
        let out = Command::new("setpriv")
            .args([
                &format!("--reuid={}", self.uid),
                &format!("--regid={}", self.uid),
                "--clear-groups",
                "--inh-caps=-all",
                "--",
                program,
            ])
            .args(args)
            .env("CHIRON_SERVICE_PREFIX", prefix)
            .env_remove("CHIRON_IPC_ROOT")
            .env_remove("CHIRON_CONTROL_SOCKET")
            .env("HOME", "/nonexistent")
            .output()
            .expect("setpriv");
        (
            out.status.code().unwrap_or(-1),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    }
}

impl Drop for Outsider {
    fn drop(&mut self) {
        let _ = Command::new("userdel").arg(&self.name).output();
    }
}

fn ctl_json(prefix: &str, args: &[&str]) -> (bool, serde_json::Value) {
    let o = chironctl(prefix, args);
    (o.ok(), o.json)
}

#[test]
fn a_foreign_uid_cannot_publish_commands_or_send_requests() {
    let _serial = serial();
    if !is_root() {
        not_run("a_foreign_uid_cannot...", "needs root (useradd, setpriv)");
        return;
    }
    for tool in ["useradd", "userdel", "setpriv"] {
        if !Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
        {
            not_run(
                "a_foreign_uid_cannot...",
                &format!("{tool} is not installed"),
            );
            return;
        }
    }
    let outsider = Outsider::create().unwrap_or_else(|e| panic!("{e}"));
    let (prefix, dir) = prefix_and_dir("nbuid");
    let mut mon = Monitor::new(&prefix);
    let mut d = daemon(&prefix, &dir);
    let mut h = dummy_hal(&prefix, &dir);
    mon.wait_daemon("running", 15 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32
    });
    let (ok, v) = ctl_json(&prefix, &["start", "impedance_control"]);
    assert!(ok, "start impedance_control (as root): {v}");
    let before = mon.wait_hal("commands applied", 5 * SECOND, |s| {
        s.mode == HalMode::Normal as u32 && s.commands_applied > 100
    });

    // The outsider's binaries must be reachable, or the refusals below would mean nothing. A
    // checkout in a private folder (a `mktemp -d` clone is 0700) hides target/ from other
    // users: the probe is copied into a world-readable folder of its own.
    let probe_dir = std::env::temp_dir().join(format!("chiron-nbuid-{}", std::process::id()));
    std::fs::create_dir_all(&probe_dir).unwrap();
    let probe = probe_dir.join("chiron-ipc-probe");
    std::fs::copy(bin("chiron-ipc-probe"), &probe).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&probe_dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::fs::set_permissions(&probe, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    struct RemoveOnDrop(std::path::PathBuf);
    impl Drop for RemoveOnDrop {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
    let _probe_dir = RemoveOnDrop(probe_dir);
    let (code, out) = outsider.run(
        "/bin/sh",
        &["-c", &format!("test -x {}", probe.display())],
        &prefix,
    );
    assert_eq!(
        code,
        0,
        "the outsider cannot reach {}: {out}",
        probe.display()
    );

    // A command: refused (iceoryx2's files are the owner's, 0600/0750).
    let (code, out) = outsider.run(probe.to_str().unwrap(), &["command"], &prefix);
    eprintln!("outsider probe command: exit {code}: {}", out.trim());
    assert_eq!(code, 1, "the outsider published a command: {out}");
    // Requests: stop the plugin, set a stiffness, reset.
    for args in [
        &["stop", "impedance_control"][..],
        &["stiffness", "1", "1e4", "1e4", "100", "2e3", "2e3", "0"][..],
        &["reset"][..],
    ] {
        let mut full = vec!["--timeout", "2"];
        full.extend_from_slice(args);
        let (code, out) = outsider.run(bin("chironctl").to_str().unwrap(), &full, &prefix);
        eprintln!("outsider chironctl {args:?}: exit {code}: {}", out.trim());
        assert_ne!(
            code, 0,
            "the outsider's request {args:?} went through: {out}"
        );
    }
    // Nothing the outsider tried reached the loop.
    std::thread::sleep(Duration::from_millis(300));
    let (ok, st) = ctl_json(&prefix, &["status"]);
    assert!(ok, "{st}");
    assert_eq!(st["state"], "running", "{st}");
    assert!(
        st["plugins"]
            .as_array()
            .into_iter()
            .flatten()
            .any(|p| p["name"] == "impedance_control" && p["state"] == "running"),
        "impedance_control still runs: {st}"
    );
    let after = mon.hal().expect("HAL status");
    assert_eq!(after.foreign_commands, before.foreign_commands, "{after:?}");
    assert_eq!(after.mode, HalMode::Normal as u32, "{after:?}");
    h.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());
}

/// Subscribers on every pub-sub service of `prefix` until each refuses one more (at most 64
/// per service); returns them with the count per service.
struct Squatter {
    _node: iceoryx2::node::Node<Ipc>,
    _subs: Vec<Box<dyn std::any::Any>>,
    counts: Vec<(&'static str, usize)>,
}

fn squat(prefix: &str) -> Squatter {
    let names = ServiceNames::new(prefix);
    let node = service::create_node("chiron-nb-squatter").expect("node");
    let mut subs: Vec<Box<dyn std::any::Any>> = Vec::new();
    let mut counts = Vec::new();
    macro_rules! fill {
        ($label:expr, $svc:expr) => {{
            let svc = $svc.expect($label);
            let mut n = 0;
            while n < 64 {
                match svc.subscriber_builder().create() {
                    Ok(s) => {
                        subs.push(Box::new(s));
                        n += 1;
                    }
                    Err(_) => break,
                }
            }
            subs.push(Box::new(svc));
            counts.push(($label, n));
        }};
    }
    fill!("state", service::state(&node, &names));
    fill!("command", service::command(&node, &names));
    fill!("joints", service::joints(&node, &names));
    fill!("hal_status", service::hal_status(&node, &names));
    fill!("daemon_status", service::daemon_status(&node, &names));
    fill!("telemetry", service::telemetry(&node, &names));
    Squatter {
        _node: node,
        _subs: subs,
        counts,
    }
}

/// Starts daemon + dummy HAL under `prefix` and reports whether both run the loop within 15 s
/// (the daemon answering, the HAL applying commands), with their logs otherwise.
fn loop_runs(prefix: &str, dir: &Scratch) -> Result<(), String> {
    let mut d = daemon(prefix, dir);
    let mut h = dummy_hal(prefix, dir);
    let end = Instant::now() + 15 * SECOND;
    let mut last = serde_json::Value::Null;
    let result = loop {
        let (ok, st) = ctl_json(prefix, &["status"]);
        if ok
            && st["loop_state"] == "running"
            && st["hal_mode"] == "normal"
            && st["cycles"].as_u64().unwrap_or(0) > 500
        {
            break Ok(());
        }
        let daemon_exit = d.wait_exit(Duration::ZERO);
        let hal_exit = h.wait_exit(Duration::ZERO);
        if daemon_exit.is_some() || hal_exit.is_some() {
            // one refused to start: give the other a moment to say why it stops too
            let daemon_exit = daemon_exit.or_else(|| d.wait_exit(2 * SECOND));
            let hal_exit = hal_exit.or_else(|| h.wait_exit(2 * SECOND));
            break Err(format!(
                "chirond exited ({daemon_exit:?}): {}\nthe HAL exited ({hal_exit:?}): {}",
                d.stderr(),
                h.stderr()
            ));
        }
        if Instant::now() > end {
            break Err(format!(
                "not running within 15 s; status {last}\nchirond: {}\nHAL: {}",
                d.stderr(),
                h.stderr()
            ));
        }
        last = st;
        std::thread::sleep(Duration::from_millis(200));
    };
    h.stop(5 * SECOND);
    d.stop(5 * SECOND);
    result
}

/// Slots held by a process that died (`kill -9`) are reclaimed: creating a node removes dead
/// nodes' ports, so the daemon and the HAL start. The squatter is a child process (this test
/// binary re-run with `CHIRON_NB_SQUAT=<prefix>`).
#[test]
fn subscriber_slots_of_a_killed_squatter_do_not_keep_the_daemon_or_hal_from_starting() {
    let _serial = serial();
    if let Ok(prefix) = std::env::var("CHIRON_NB_SQUAT") {
        // the child: hold every slot until killed
        let s = squat(&prefix);
        println!(
            "{}",
            serde_json::json!({"counts": s.counts.iter().map(|(n, c)| format!("{n}:{c}")).collect::<Vec<_>>()})
        );
        use std::io::Write;
        let _ = std::io::stdout().flush();
        std::thread::sleep(Duration::from_secs(120));
        return;
    }
    let (prefix, dir) = prefix_and_dir("nbsquatdead");
    let exe = std::env::current_exe().expect("test binary");
    let mut child = Proc::start(
        "squatter",
        &exe,
        &[
            "--exact",
            "subscriber_slots_of_a_killed_squatter_do_not_keep_the_daemon_or_hal_from_starting",
            "--nocapture",
        ],
        &prefix,
        &[("CHIRON_NB_SQUAT", &prefix)],
        &dir.0,
    );
    let end = Instant::now() + 20 * SECOND;
    while !child.stdout().contains("counts") {
        assert!(
            Instant::now() < end,
            "squatter did not start: {}",
            child.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!(
        "squatter holds: {}",
        child
            .stdout()
            .lines()
            .find(|l| l.contains("counts"))
            .unwrap_or("")
    );
    child.kill9();
    let r = loop_runs(&prefix, &dir);
    cleanup_dead_nodes();
    r.unwrap_or_else(|e| panic!("after the squatter was killed: {e}"));
}

/// A live process of the service's own user holds every subscriber slot: the daemon and the
/// HAL refuse to start, each with an error that names the exhausted service (no panic, no
/// silent hang). What the issue asks for (they start all the same) is
/// `the_loop_starts_with_every_subscriber_slot_held_by_a_live_squatter`, ignored: NOT FIXED.
#[test]
fn a_live_squatter_on_every_subscriber_slot_gets_a_clear_refusal_naming_the_service() {
    let _serial = serial();
    let (prefix, dir) = prefix_and_dir("nbsquatlive");
    let s = squat(&prefix);
    eprintln!("squatter (this process) holds subscribers: {:?}", s.counts);
    let r = loop_runs(&prefix, &dir);
    drop(s);
    cleanup_dead_nodes();
    let e = match r {
        Ok(()) => panic!(
            "daemon and HAL ran with every subscriber slot taken: the slots are no longer \
             exhaustible; un-ignore the_loop_starts_with_every_subscriber_slot_held_by_a_live_squatter \
             and drop this test"
        ),
        Err(e) => e,
    };
    eprintln!("{e}");
    assert!(
        e.contains("chirond: error: cannot create a port on")
            && e.contains("/robot/state': ExceedsMaxSupportedSubscribers"),
        "the daemon's refusal names the state service: {e}"
    );
    assert!(
        e.contains("chiron-dummy-hal: error: cannot create a port on")
            && e.contains("/robot/command': ExceedsMaxSupportedSubscribers"),
        "the HAL's refusal names the command service: {e}"
    );
}

/// The requirement: extra subscribers of the same user cannot keep the daemon or the
/// HAL from starting. iceoryx2 0.10 has no reservation of ports and no per-user limit; its only
/// knob is each service's `max_subscribers` (ipc-types/src/service.rs), which raises the number
/// a squatter must open but cannot make the slots unexhaustible. Other users cannot open the
/// services at all (`a_foreign_uid_cannot_publish_commands_or_send_requests`,
/// tests/tests/privilege.rs), and a killed squatter's slots are reclaimed
/// (`subscriber_slots_of_a_killed_squatter_...`), so what remains is a live process of the
/// service's own user.
#[test]
#[ignore = "NOT FIXED: a live process of the service user can hold every subscriber slot (iceoryx2 0.10 has no port reservation); run with --ignored to see it fail"]
fn the_loop_starts_with_every_subscriber_slot_held_by_a_live_squatter() {
    let _serial = serial();
    let (prefix, dir) = prefix_and_dir("nbsquatlive2");
    let s = squat(&prefix);
    let r = loop_runs(&prefix, &dir);
    drop(s);
    cleanup_dead_nodes();
    r.unwrap_or_else(|e| panic!("with every subscriber slot held by a live squatter: {e}"));
}
