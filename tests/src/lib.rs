//! Helpers shared by Chiron's system tests: locating the workspace binaries, unique iceoryx2
//! service prefixes per test, child processes with captured output, and a monitor that reads
//! the daemon's and the HAL's status services.
//!
//! The binaries must be built first (`cargo build --workspace --bins`; `scripts/test` does it).

pub mod witness;

use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{DaemonStatus, HalStatus, JointCommand, RobotState, ServiceNames};
use iceoryx2::port::subscriber::Subscriber;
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

/// Path of a workspace binary; panics with the command to run if it was not built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is missing: run `cargo build --workspace --bins` before the system tests",
        p.display()
    );
    p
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

/// A child process whose stdout/stderr go to files; killed (SIGKILL) on drop.
pub struct Proc {
    /// Name for messages.
    pub name: String,
    child: Child,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Proc {
    /// Starts `program args` with `CHIRON_SERVICE_PREFIX=prefix` and extra `env`.
    pub fn start(
        name: &str,
        program: &Path,
        args: &[&str],
        prefix: &str,
        env: &[(&str, &str)],
        dir: &Path,
    ) -> Proc {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let stdout = dir.join(format!("{name}-{n}.out"));
        let stderr = dir.join(format!("{name}-{n}.err"));
        let mut cmd = Command::new(program);
        cmd.args(args)
            .env("CHIRON_SERVICE_PREFIX", prefix)
            .env("RUST_LOG", "info")
            .env_remove("NOTIFY_SOCKET")
            // An installation's settings (README "Users and permissions") must not leak in.
            .env_remove("CHIRON_CONTROL_SOCKET")
            .env_remove("CHIRON_IPC_ROOT")
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).expect("stdout file"))
            .stderr(std::fs::File::create(&stderr).expect("stderr file"));
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", program.display()));
        Proc {
            name: name.to_string(),
            child,
            stdout,
            stderr,
        }
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends a signal.
    pub fn signal(&self, sig: i32) {
        // SAFETY: plain kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Waits up to `timeout` for the exit; returns the exit code (None: still running or killed
    /// by a signal).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<Option<i32>> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status.code());
            }
            let now = Instant::now();
            if now >= end {
                return None;
            }
            // Never sleep past `timeout`: callers poll a stream between short waits (a 4-sample
            // buffer at 2 ms holds 8 ms), so a fixed 10 ms sleep here lost every fifth sample.
            std::thread::sleep((end - now).min(Duration::from_millis(10)));
        }
    }

    /// SIGINT, then wait (SIGKILL after `timeout`). Returns the exit code.
    pub fn stop(&mut self, timeout: Duration) -> Option<i32> {
        self.signal(libc::SIGINT);
        match self.wait_exit(timeout) {
            Some(code) => code,
            None => {
                self.kill9();
                None
            }
        }
    }

    /// SIGKILL and reap.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Captured stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    /// Captured stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// The last JSON line on stdout whose `event` is `event`.
    pub fn json_event(&self, event: &str) -> Option<serde_json::Value> {
        self.stdout()
            .lines()
            .rev()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .find(|v| v["event"] == event)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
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

    /// Polls the daemon status until `pred` holds; returns it, or panics naming `what`.
    pub fn wait_daemon(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&DaemonStatus) -> bool,
    ) -> DaemonStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.daemon()
                && pred(&s)
            {
                return s;
            }
            assert!(
                Instant::now() < end,
                "timed out after {timeout:?} waiting for daemon: {what}; last status: {:?}",
                self.last_daemon
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Polls the HAL status until `pred` holds.
    pub fn wait_hal(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&HalStatus) -> bool,
    ) -> HalStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.hal()
                && pred(&s)
            {
                return s;
            }
            assert!(
                Instant::now() < end,
                "timed out after {timeout:?} waiting for HAL: {what}; last status: {:?}",
                self.last_hal
            );
            std::thread::sleep(Duration::from_millis(10));
        }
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

/// `chironctl --json --at AT --timeout 120 ARGS` in the background: a request scheduled at
/// HAL time `at`, answered once applied (`wait_with_output` for the answer).
pub fn chironctl_at(prefix: &str, at: f64, args: &[&str]) -> Child {
    Command::new(bin("chironctl"))
        .args(["--json", "--at", &at.to_string(), "--timeout", "120"])
        .args(args)
        .env("CHIRON_SERVICE_PREFIX", prefix)
        .env_remove("CHIRON_CONTROL_SOCKET")
        .env_remove("CHIRON_IPC_ROOT")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run chironctl")
}

/// The state (`running`, `stopped`, `failed`) of plugin `name` in a `chironctl status` JSON.
pub fn plugin_state<'a>(status: &'a serde_json::Value, name: &str) -> &'a str {
    status["plugins"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["name"] == name))
        .and_then(|p| p["state"].as_str())
        .unwrap_or_else(|| panic!("no plugin {name} in {status}"))
}
