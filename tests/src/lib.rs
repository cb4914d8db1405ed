//! Helpers shared by Chiron's system tests: locating the workspace binaries, unique iceoryx2
//! service prefixes per test, child processes with captured output, and a monitor that reads
//! the daemon's and the HAL's status services.
//!
//! The binaries must be built first (`cargo build --workspace --bins`; `scripts/test` does it).

pub mod witness;

use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{
    DaemonStatus, HalStatus, JointCommand, LoopState, RobotState, ServiceNames,
};
use chiron_rt::child::{Supervised, find_binary};
use iceoryx2::port::subscriber::Subscriber;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The folder holding the workspace binaries of the profile the tests were built with.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test>-<hash>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// Path of a workspace binary of the tests' own build ([`bin_dir`]); panics with the command
/// to run if it was not built.
pub fn bin(name: &str) -> PathBuf {
    find_binary(name, &[bin_dir()]).unwrap_or_else(|e| {
        panic!("{e}: run `cargo build --workspace --bins` before the system tests")
    })
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The shared reference folder (`../shared` beside the repository), if present.
pub fn shared_dir() -> Option<PathBuf> {
    let mut dir = repo_root();
    loop {
        let cand = dir.join("shared");
        if cand.join("reference").is_dir() {
            return Some(cand);
        }
        if !dir.pop() {
            return None;
        }
    }
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A service prefix no other test (or test run) uses.
pub fn unique_prefix(test: &str) -> String {
    format!(
        "chiron_test_{test}_{}_{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// A unique service prefix ([`unique_prefix`]) and a fresh scratch directory for test `name`:
/// the two things every system test starts from.
pub fn prefix_and_dir(name: &str) -> (String, Scratch) {
    (unique_prefix(name), Scratch::new(name))
}

/// A scratch folder for one test, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    /// Creates `/tmp/chiron-<name>-<pid>-<n>`.
    pub fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!(
            "chiron-{name}-{}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&p).expect("scratch dir");
        Scratch(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process whose stdout/stderr go to files ([`chiron_rt::child::Supervised`]);
/// killed (SIGKILL) on drop.
pub struct Proc {
    /// Name for messages.
    pub name: String,
    child: Supervised,
}

impl Proc {
    /// Starts `program args` with `CHIRON_SERVICE_PREFIX=prefix` and extra `env`, its output
    /// in `dir`.
    pub fn start(
        name: &str,
        program: &Path,
        args: &[&str],
        prefix: &str,
        env: &[(&str, &str)],
        dir: &Path,
    ) -> Proc {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut cmd = Command::new(program);
        cmd.args(args)
            .env("CHIRON_SERVICE_PREFIX", prefix)
            .env("RUST_LOG", "info")
            // An installation's settings (README "Users and permissions") must not leak in.
            .env_remove("CHIRON_CONTROL_SOCKET")
            .env_remove("CHIRON_IPC_ROOT");
        for (k, v) in env {
            cmd.env(k, v);
        }
        let stdout = dir.join(format!("{name}-{n}.out"));
        let stderr = dir.join(format!("{name}-{n}.err"));
        let child = Supervised::spawn(&mut cmd, &stdout, &stderr).unwrap_or_else(|e| panic!("{e}"));
        Proc {
            name: name.to_string(),
            child,
        }
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.pid()
    }

    /// Sends a signal.
    pub fn signal(&self, sig: i32) {
        self.child.signal(sig);
    }

    /// Waits up to `timeout` for the exit; returns the exit code (None: still running or killed
    /// by a signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<Option<i32>> {
        self.child.wait_exit(timeout).map(|s| s.code())
    }

    /// SIGINT, then wait (SIGKILL after `timeout`). Returns the exit code.
    pub fn stop(&mut self, timeout: Duration) -> Option<i32> {
        self.child
            .stop(libc::SIGINT, timeout)
            .and_then(|s| s.code())
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        self.child.kill();
    }

    /// Captured stdout so far.
    pub fn stdout(&self) -> String {
        self.child.stdout()
    }

    /// Captured stderr so far.
    pub fn stderr(&self) -> String {
        self.child.stderr()
    }

    /// The last JSON line on stdout whose `event` is `event`.
    pub fn json_event(&self, event: &str) -> Option<serde_json::Value> {
        self.stdout()
            .lines()
            .rev()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find(|v| v["event"] == event)
    }

    /// Waits (`timeout` at most) until stdout has a JSON line whose `event` is `event`;
    /// returns it, or panics with the process's stderr.
    pub fn wait_event(&self, event: &str, timeout: Duration) -> serde_json::Value {
        let end = Instant::now() + timeout;
        loop {
            if let Some(v) = self.json_event(event) {
                return v;
            }
            assert!(
                Instant::now() < end,
                "{}: no {event} after {timeout:?}: {}",
                self.name,
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.exited() {
            self.kill9();
        }
    }
}

/// Reads the daemon's and the HAL's status and the state/command streams from the test process.
pub struct Monitor {
    daemon: Subscriber<Ipc, DaemonStatus, ()>,
    hal: Subscriber<Ipc, HalStatus, ()>,
    state: Subscriber<Ipc, RobotState, ()>,
    command: Subscriber<Ipc, JointCommand, ()>,
    last_daemon: Option<DaemonStatus>,
    last_hal: Option<HalStatus>,
    _node: iceoryx2::node::Node<Ipc>,
}

impl Monitor {
    /// Opens the services under `prefix` (creating them if nobody has yet).
    pub fn new(prefix: &str) -> Monitor {
        let names = ServiceNames::new(prefix);
        let node = service::create_node("chiron-test-monitor").expect("node");
        let daemon = service::daemon_status(&node, &names)
            .expect("daemon status")
            .subscriber_builder()
            .create()
            .expect("sub");
        let hal = service::hal_status(&node, &names)
            .expect("hal status")
            .subscriber_builder()
            .create()
            .expect("sub");
        let state = service::state(&node, &names)
            .expect("state")
            .subscriber_builder()
            .create()
            .expect("sub");
        let command = service::command(&node, &names)
            .expect("command")
            .subscriber_builder()
            .create()
            .expect("sub");
        Monitor {
            daemon,
            hal,
            state,
            command,
            last_daemon: None,
            last_hal: None,
            _node: node,
        }
    }

    /// Newest daemon status (None if none yet).
    pub fn daemon(&mut self) -> Option<DaemonStatus> {
        while let Ok(Some(s)) = self.daemon.receive() {
            self.last_daemon = Some(*s.payload());
        }
        self.last_daemon
    }

    /// Newest HAL status.
    pub fn hal(&mut self) -> Option<HalStatus> {
        while let Ok(Some(s)) = self.hal.receive() {
            self.last_hal = Some(*s.payload());
        }
        self.last_hal
    }

    /// Every state sample received since the last call (the service buffers 4).
    pub fn states(&mut self, out: &mut Vec<RobotState>) {
        while let Ok(Some(s)) = self.state.receive() {
            out.push(*s.payload());
        }
    }

    /// Every command received since the last call.
    pub fn commands(&mut self, out: &mut Vec<JointCommand>) {
        while let Ok(Some(s)) = self.command.receive() {
            out.push(*s.payload());
        }
    }

    /// The newest command after letting 100 ms of older ones drain (what the daemon sends now).
    pub fn latest_command(&mut self) -> Option<JointCommand> {
        let mut cmds = Vec::new();
        std::thread::sleep(Duration::from_millis(100));
        self.commands(&mut cmds);
        cmds.clear();
        std::thread::sleep(Duration::from_millis(50));
        self.commands(&mut cmds);
        cmds.last().copied()
    }

    /// Waits (10 s at most) until the daemon serves: its status names a commander.
    pub fn wait_daemon_up(&mut self) -> DaemonStatus {
        self.wait_daemon("daemon up", Duration::from_secs(10), |s| {
            s.commander_id != 0
        })
    }

    /// Waits (`timeout` at most) until the daemon's loop runs and has made 500 cycles (a HAL
    /// serves it), `what` naming the HAL in a failure.
    pub fn wait_running(&mut self, what: &str, timeout: Duration) -> DaemonStatus {
        self.wait_daemon(what, timeout, |s| {
            s.loop_state == LoopState::Running as u32 && s.cycles > 500
        })
    }

    /// Polls the daemon status until `pred` holds; returns it, or panics naming `what`.
    pub fn wait_daemon(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&DaemonStatus) -> bool,
    ) -> DaemonStatus {
        let what = format!("daemon: {what}");
        poll_until(&what, timeout, || self.daemon(), pred)
    }

    /// Polls the HAL status until `pred` holds.
    pub fn wait_hal(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&HalStatus) -> bool,
    ) -> HalStatus {
        let what = format!("HAL: {what}");
        poll_until(&what, timeout, || self.hal(), pred)
    }
}

/// Calls `read` every 10 ms until it gives a status for which `pred` holds; panics after
/// `timeout` naming `what` and the last status seen.
fn poll_until<T: Copy + std::fmt::Debug>(
    what: &str,
    timeout: Duration,
    mut read: impl FnMut() -> Option<T>,
    pred: impl Fn(&T) -> bool,
) -> T {
    let end = Instant::now() + timeout;
    let mut last = None;
    loop {
        if let Some(s) = read() {
            if pred(&s) {
                return s;
            }
            last = Some(s);
        }
        assert!(
            Instant::now() < end,
            "timed out after {timeout:?} waiting for {what}; last status: {last:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Removes shared-memory resources of dead processes (after a `kill -9`): creating a node
/// cleans up dead nodes.
pub fn cleanup_dead_nodes() {
    if let Ok(node) = service::create_node("chiron-test-cleanup") {
        drop(node);
    }
}

/// `chirond` arguments for a test whose subject is not the watchdog: the HAL counts as lost
/// after 250 silent periods (0.5 s) instead of the shipped 10, the daemon counts itself stalled
/// after 250 missed states instead of 8. CI's shared VM freezes a process for 20 ms and more
/// (a 20.9 ms compute in a daemon's status), which the shipped limits rightly call a fault and
/// which then ends a test about something else in hold. The shipped limits are the subject of
/// `foundation.rs`, `crash_matrix.rs`, `hal_hold.rs` and `safety.rs`, which do not use these.
/// `scripts/stall --freeze chirond` reproduces the freezes here.
pub const TOLERANT_DAEMON_ARGS: [&str; 4] = [
    "--set",
    "watchdog.hal_lost_periods=250",
    "--set",
    "safety.stall_cycles=250",
];

/// HAL arguments that go with [`TOLERANT_DAEMON_ARGS`]: hold the last command 250 cycles
/// (0.5 s) before HAL hold instead of the shipped 2.
pub const TOLERANT_HAL_ARGS: [&str; 2] = ["--hold-cycles", "250"];

/// `args` followed by `extra` (a test's own arguments plus a tolerance set above).
pub fn with_args<'a>(args: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
    args.iter().chain(extra).copied().collect()
}

/// Starts `chirond ARGS` under `prefix`, its output in `dir` (no extra environment).
pub fn start_daemon(prefix: &str, dir: &Scratch, args: &[&str]) -> Proc {
    Proc::start("chirond", &bin("chirond"), args, prefix, &[], &dir.0)
}

/// Starts `chiron-dummy-hal ARGS` under `prefix`, its output in `dir`.
pub fn start_dummy_hal(prefix: &str, dir: &Scratch, args: &[&str]) -> Proc {
    Proc::start(
        "dummy-hal",
        &bin("chiron-dummy-hal"),
        args,
        prefix,
        &[],
        &dir.0,
    )
}

/// Starts `chiron-sim-hal ARGS` (the MuJoCo robot) under `prefix`, its output in `dir`.
pub fn start_sim_hal(prefix: &str, dir: &Scratch, args: &[&str]) -> Proc {
    Proc::start("sim-hal", &bin("chiron-sim-hal"), args, prefix, &[], &dir.0)
}

/// A telemetry CSV (`chiron-sim-hal --telemetry FILE`, a header row of names) as one
/// name → value map per row; a cell that is not a number reads as NaN.
pub fn read_csv(path: &Path) -> Vec<HashMap<String, f64>> {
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

/// Starts `chiron-monitor ARGS --rt-prio 20` under `prefix` and waits (20 s at most) for its
/// `monitor_ready` line. Its subscriber thread at SCHED_FIFO 20 (below the daemon and the HAL)
/// so that a loaded machine does not make it lose samples.
pub fn start_monitor(prefix: &str, dir: &Scratch, args: &[&str]) -> Proc {
    let args = with_args(args, &["--rt-prio", "20"]);
    let p = Proc::start(
        "monitor",
        &bin("chiron-monitor"),
        &args,
        prefix,
        &[],
        &dir.0,
    );
    p.wait_event("monitor_ready", Duration::from_secs(20));
    p
}

/// Runs `cmd` to its end; it must exit 0 (a panic names `what` and shows its stdout and
/// stderr otherwise). Returns its output.
pub fn run_ok(cmd: &mut Command, what: &str) -> std::process::Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what} ({}): {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A UDP port on loopback that is free now (the OS's pick; released for the test to bind).
pub fn free_udp_port() -> u16 {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind a UDP port");
    socket.local_addr().expect("its address").port()
}

/// A TCP port on loopback that is free now (the OS's pick; released for the test to listen on).
pub fn free_tcp_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a TCP port");
    listener.local_addr().expect("its address").port()
}

/// A datagram socket standing in for systemd's `NOTIFY_SOCKET`, bound at `notify.sock` in
/// `dir`, reads timing out after `timeout`; returns its path (for the environment) and it.
pub fn notify_socket(
    dir: &Scratch,
    timeout: Duration,
) -> (String, std::os::unix::net::UnixDatagram) {
    let path = dir.0.join("notify.sock");
    let sock = std::os::unix::net::UnixDatagram::bind(&path).expect("bind notify socket");
    sock.set_read_timeout(Some(timeout)).unwrap();
    (path.display().to_string(), sock)
}

/// Writes `yaml` as `chirond.yaml` in `dir`; returns its path.
pub fn write_config(dir: &Scratch, yaml: &str) -> String {
    let path = dir.0.join("chirond.yaml");
    std::fs::write(&path, yaml).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path.display().to_string()
}

/// `chirond --config CONFIG` with [`TOLERANT_DAEMON_ARGS`] (a test whose subject is not the
/// watchdog) under `prefix`.
pub fn start_tolerant_daemon(
    prefix: &str,
    dir: &Scratch,
    config: &(impl AsRef<Path> + ?Sized),
) -> Proc {
    let config = config.as_ref().to_str().expect("UTF-8 config path");
    start_daemon(
        prefix,
        dir,
        &with_args(&["--config", config], &TOLERANT_DAEMON_ARGS),
    )
}

/// `chiron-dummy-hal ARGS` with [`TOLERANT_HAL_ARGS`] under `prefix`.
pub fn start_tolerant_dummy_hal(prefix: &str, dir: &Scratch, args: &[&str]) -> Proc {
    start_dummy_hal(prefix, dir, &with_args(args, &TOLERANT_HAL_ARGS))
}

/// `chiron-sim-hal ARGS` with [`TOLERANT_HAL_ARGS`] under `prefix`.
pub fn start_tolerant_sim_hal(prefix: &str, dir: &Scratch, args: &[&str]) -> Proc {
    start_sim_hal(prefix, dir, &with_args(args, &TOLERANT_HAL_ARGS))
}

/// chirond and the dummy HAL under a fresh prefix (a test whose subject is not the watchdog:
/// both with the tolerant limits), and a monitor that has seen homing (plugin 0) run.
pub struct DummyRig {
    /// The service prefix of this robot.
    pub prefix: String,
    /// `chirond --config chirond.yaml` with [`TOLERANT_DAEMON_ARGS`].
    pub daemon: Proc,
    /// `chiron-dummy-hal --prio 70` with [`TOLERANT_HAL_ARGS`].
    pub hal: Proc,
    /// A monitor of the daemon and the HAL.
    pub mon: Monitor,
    /// The scratch directory (the configuration, the processes' output).
    pub dir: Scratch,
}

impl DummyRig {
    /// Writes `config` (YAML) as the daemon's configuration, starts both processes, waits
    /// (10 s at most) until homing runs.
    pub fn start(name: &str, config: &str) -> DummyRig {
        let (prefix, dir) = prefix_and_dir(name);
        let cfg = write_config(&dir, config);
        let mut mon = Monitor::new(&prefix);
        let daemon = start_tolerant_daemon(&prefix, &dir, &cfg);
        let hal = start_tolerant_dummy_hal(&prefix, &dir, &["--prio", "70"]);
        mon.wait_daemon("homing running", Duration::from_secs(10), |s| {
            s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
        });
        DummyRig {
            prefix,
            daemon,
            hal,
            mon,
            dir,
        }
    }

    /// `chironctl start NAME`, which must succeed, then waits (5 s at most) until the plugin
    /// at `index` in the daemon's status runs.
    pub fn start_plugin(&mut self, name: &str, index: usize) {
        chironctl_ok(&self.prefix, &["start", name]);
        self.mon
            .wait_daemon(&format!("{name} running"), Duration::from_secs(5), |s| {
                s.plugins[index].state == 1
            });
    }

    /// Stops the HAL, then the daemon, which must exit 0.
    pub fn stop(mut self) {
        self.hal.stop(Duration::from_secs(5));
        assert_eq!(self.daemon.stop(Duration::from_secs(5)), Some(0));
    }
}

/// What one `chironctl --json ARGS` run gave.
#[derive(Debug, Clone)]
pub struct CtlOutput {
    /// Exit code (-1: killed by a signal).
    pub code: i32,
    /// Its stdout as JSON (`Null` when it printed none).
    pub json: serde_json::Value,
    /// Its stderr (the reason of a refusal).
    pub stderr: String,
}

impl CtlOutput {
    /// Exit code 0.
    pub fn ok(&self) -> bool {
        self.code == 0
    }
}

/// Runs `chironctl --json ARGS` against the daemon under `prefix`, over iceoryx2 (an
/// installation's control socket and IPC root, if set in the environment, are not used).
pub fn chironctl(prefix: &str, args: &[&str]) -> CtlOutput {
    let out = Command::new(bin("chironctl"))
        .arg("--json")
        .args(args)
        .env("CHIRON_SERVICE_PREFIX", prefix)
        .env_remove("CHIRON_CONTROL_SOCKET")
        .env_remove("CHIRON_IPC_ROOT")
        .output()
        .expect("run chironctl");
    let stdout = String::from_utf8_lossy(&out.stdout);
    CtlOutput {
        code: out.status.code().unwrap_or(-1),
        json: serde_json::from_str(stdout.trim()).unwrap_or(serde_json::Value::Null),
        stderr: String::from_utf8_lossy(&out.stderr).to_string(),
    }
}

/// [`chironctl`], which must succeed; its JSON.
pub fn chironctl_ok(prefix: &str, args: &[&str]) -> serde_json::Value {
    let o = chironctl(prefix, args);
    assert!(o.ok(), "chironctl {args:?}: {}{}", o.json, o.stderr);
    o.json
}

/// [`chironctl`], which must be refused: exit code 1, `ok: false` and a reason that contains
/// `reason`; its JSON.
pub fn chironctl_refused(prefix: &str, args: &[&str], reason: &str) -> serde_json::Value {
    let o = chironctl(prefix, args);
    eprintln!("{args:?} -> {}", o.json["reason"]);
    assert_eq!(
        o.code, 1,
        "{args:?} must be refused: {}{}",
        o.json, o.stderr
    );
    assert_eq!(o.json["ok"], false, "{args:?}: {}", o.json);
    assert!(
        o.json["reason"].as_str().unwrap_or("").contains(reason),
        "{args:?}: the reason should name {reason:?}: {}",
        o.json
    );
    o.json
}

/// `chironctl --json ARGS` in the background against the daemon under `prefix`, over
/// iceoryx2 (as [`chironctl`]); stdout and stderr piped (`wait_with_output` for the answer).
pub fn spawn_chironctl(prefix: &str, args: &[&str]) -> Child {
    Command::new(bin("chironctl"))
        .arg("--json")
        .args(args)
        .env("CHIRON_SERVICE_PREFIX", prefix)
        .env_remove("CHIRON_CONTROL_SOCKET")
        .env_remove("CHIRON_IPC_ROOT")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run chironctl")
}

/// `chironctl --json --at AT --timeout 120 ARGS` in the background: a request scheduled at
/// HAL time `at`, answered once applied (`wait_with_output` for the answer).
pub fn chironctl_at(prefix: &str, at: f64, args: &[&str]) -> Child {
    let at = at.to_string();
    spawn_chironctl(prefix, &with_args(&["--at", &at, "--timeout", "120"], args))
}

/// The state (`running`, `stopped`, `failed`) of plugin `name` in a `chironctl status` JSON.
pub fn plugin_state<'a>(status: &'a serde_json::Value, name: &str) -> &'a str {
    status["plugins"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["name"] == name))
        .and_then(|p| p["state"].as_str())
        .unwrap_or_else(|| panic!("no plugin {name} in {status}"))
}
