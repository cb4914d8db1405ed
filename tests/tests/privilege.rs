//! Least privilege (issue 19), as the systemd units set it up, without systemd: throw-away
//! users and a group (useradd/groupadd, removed at the end even when an assertion fails), and
//! `setpriv` giving each process what the unit gives it (`User=`, `AmbientCapabilities=` /
//! `CapabilityBoundingSet=CAP_SYS_NICE CAP_IPC_LOCK`, `NoNewPrivileges=yes`,
//! `SecureBits=noroot-locked`), a runtime
//! directory owned by the service user with mode 0750 (`RuntimeDirectory=`), the iceoryx2 root
//! path inside it (`CHIRON_IPC_ROOT`) and the daemon's control socket (`CHIRON_CONTROL_SOCKET`).
//!
//! * the daemon and the dummy HAL, both as the service user, run the loop (RT thread on
//!   SCHED_FIFO through the capability alone);
//! * an operator in the group gets the status and changes a stiffness through `chironctl`
//!   (checked in the daemon's telemetry), and is refused an invalid one with the reason;
//! * neither the operator nor a third user can read the state, publish a command or open
//!   iceoryx2's shared memory; the third user cannot send requests either; each gets a clear
//!   error;
//! * the daemon without the RT capabilities says so once and still runs;
//! * daemon and HAL each in the namespaces the units give them (own network, IPC, /tmp,
//!   read-only root) still meet, and the operator still controls the daemon;
//! * every system call the daemon and the HAL make in a run (traced with strace) is one their
//!   unit's `SystemCallFilter=` allows, their sockets are of the families
//!   `RestrictAddressFamilies=` allows, and no mapping is writable and executable
//!   (`MemoryDenyWriteExecute=`).
//!
//! Not reproduced here: PrivateDevices=, ProtectKernel*= and the other settings only systemd
//! applies (systemd is not PID 1 on the test machine).
//!
//! Needs root (useradd, setpriv); otherwise each test prints that it did NOT run, and why.

use chiron_system_tests::{
    Proc, Scratch, TOLERANT_DAEMON_ARGS, TOLERANT_HAL_ARGS, bin, free_udp_port, run_ok,
    unique_prefix, with_args, write_config,
};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

const SECOND: Duration = Duration::from_secs(1);
const CAPS: &str = "+sys_nice,+ipc_lock";

/// Says on the terminal (past the test harness's capture) that a test did not run, as the
/// suite's skip marker line `CHIRON SKIPPED TEST: <test>: <why>` that `scripts/test` collects
/// into its closing "N tests skipped" summary.
fn not_run(test: &str, why: &str) {
    let text = format!("\nCHIRON SKIPPED TEST: privilege::{test}: {why}\n");
    eprint!("{text}");
    // SAFETY: write(2) of a valid buffer to stderr; the harness captures only print macros.
    unsafe { libc::write(2, text.as_ptr().cast(), text.len()) };
}

/// Why this machine cannot run the tests, if it cannot.
fn cannot_run() -> Option<String> {
    // SAFETY: geteuid never fails.
    if unsafe { libc::geteuid() } != 0 {
        return Some("needs root (creates users and groups, switches to them with setpriv)".into());
    }
    for tool in [
        "useradd", "userdel", "groupadd", "groupdel", "setpriv", "prlimit",
    ] {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if !found {
            return Some(format!("{tool} is not installed"));
        }
    }
    None
}

static N: AtomicU32 = AtomicU32::new(0);

/// Throw-away accounts: a group, the service user (primary group = the group), an operator
/// (member of the group) and an outsider. Removed on drop, with their leftover shared memory.
struct Accounts {
    group: String,
    service: String,
    operator: String,
    outsider: String,
}

/// Runs `cmd args`, which must succeed.
fn run_cmd(cmd: &str, args: &[&str]) {
    run_ok(Command::new(cmd).args(args), &format!("{cmd} {args:?}"));
}

fn uid_of(user: &str) -> u32 {
    let out = Command::new("id").args(["-u", user]).output().unwrap();
    String::from_utf8_lossy(&out.stdout).trim().parse().unwrap()
}

impl Accounts {
    fn create() -> Accounts {
        let tag = format!(
            "{}{}",
            std::process::id() % 100_000,
            N.fetch_add(1, Ordering::Relaxed)
        );
        let a = Accounts {
            group: format!("chxg{tag}"),
            service: format!("chxs{tag}"),
            operator: format!("chxo{tag}"),
            outsider: format!("chxx{tag}"),
        };
        // Created one by one so that Drop removes whatever exists if a later step fails.
        run_cmd("groupadd", &["--system", &a.group]);
        let nologin = "/usr/sbin/nologin";
        for (user, extra) in [
            (&a.service, vec!["-g", a.group.as_str()]),
            (&a.operator, vec!["-g", "nogroup", "-G", a.group.as_str()]),
            (&a.outsider, vec!["-g", "nogroup"]),
        ] {
            let mut args = vec!["--system", "-M", "-N", "-d", "/nonexistent", "-s", nologin];
            args.extend(extra);
            args.push(user);
            run_cmd("useradd", &args);
        }
        a
    }

    /// `setpriv` arguments that run a command as `user` with its groups, optionally with the
    /// units' capabilities, always with no_new_privs.
    fn as_user(user: &str, caps: bool) -> Vec<String> {
        let mut v = vec![
            format!("--reuid={user}"),
            format!("--regid={}", primary_group(user)),
            "--init-groups".to_string(),
        ];
        // SecureBits=noroot-locked, as the units set it.
        v.push("--securebits=+noroot,+noroot_locked".into());
        if caps {
            v.push(format!("--inh-caps={CAPS}"));
            v.push(format!("--ambient-caps={CAPS}"));
            v.push(format!("--bounding-set=-all,{CAPS}"));
        } else {
            v.push("--bounding-set=-all".into());
        }
        v.push("--no-new-privs".into());
        v
    }
}

fn primary_group(user: &str) -> String {
    let out = Command::new("id").args(["-gn", user]).output().unwrap();
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

impl Drop for Accounts {
    fn drop(&mut self) {
        // The test's processes are gone by now: every Proc is declared after the Accounts (so
        // dropped, and killed, first) and the other commands ran to completion.
        for u in [&self.service, &self.operator, &self.outsider] {
            let uid = Command::new("id")
                .args(["-u", u])
                .output()
                .ok()
                .and_then(|o| {
                    String::from_utf8_lossy(&o.stdout)
                        .trim()
                        .parse::<u32>()
                        .ok()
                });
            if let Some(uid) = uid {
                // Not the global management segment: its name is fixed (prefix + constant), so
                // every process with the `chiron_` prefix shares it, other tests' too (0666).
                for f in shm_files_of(uid) {
                    if !f.to_string_lossy().ends_with("global_mgmt") {
                        let _ = std::fs::remove_file(f);
                    }
                }
            }
            let _ = Command::new("userdel").arg(u).output();
        }
        let _ = Command::new("groupdel").arg(&self.group).output();
    }
}

/// Files in /dev/shm owned by `uid`.
fn shm_files_of(uid: u32) -> Vec<PathBuf> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.metadata().map(|m| m.uid() == uid).unwrap_or(false))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// One installation: the runtime directory (0750, service user and group), the iceoryx2 root
/// path and the control socket inside it, a daemon configuration.
struct Install {
    dir: Scratch,
    run: PathBuf,
    prefix: String,
    config: String,
}

impl Install {
    fn new(name: &str, acc: &Accounts) -> Install {
        Self::new_in(Scratch::new(name), name, acc)
    }

    /// The installation in `dir` (removed with it).
    fn new_in(dir: Scratch, name: &str, acc: &Accounts) -> Install {
        // Scratch folders are created 0755 by root: the users reach the configuration and
        // their output files; the runtime directory below is what protects the installation.
        std::fs::set_permissions(&dir.0, std::fs::Permissions::from_mode(0o755)).unwrap();
        let run = dir.0.join("run");
        std::fs::create_dir(&run).unwrap();
        run_cmd(
            "chown",
            &[
                &format!("{}:{}", acc.service, acc.group),
                run.to_str().unwrap(),
            ],
        );
        std::fs::set_permissions(&run, std::fs::Permissions::from_mode(0o750)).unwrap();
        let config = write_config(
            &dir,
            "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low, stab_control_enable: 0}}\n",
        );
        std::fs::set_permissions(&config, std::fs::Permissions::from_mode(0o644)).unwrap();
        Install {
            dir,
            run,
            prefix: unique_prefix(name),
            config,
        }
    }

    fn ipc_root(&self) -> String {
        self.run.join("iceoryx2").display().to_string()
    }

    fn socket(&self) -> String {
        self.run.join("control.sock").display().to_string()
    }

    /// Environment of every process of this installation.
    fn env(&self) -> Vec<(&'static str, String)> {
        vec![
            ("CHIRON_IPC_ROOT", self.ipc_root()),
            ("CHIRON_SERVICE_PREFIX", self.prefix.clone()),
        ]
    }

    /// `chirond --config CONFIG` with [`TOLERANT_DAEMON_ARGS`] as `user` ([`Install::start_in`]).
    fn start_daemon(
        &self,
        sandbox: bool,
        user: &str,
        caps: bool,
        config: &str,
        extra_env: &[(&str, String)],
    ) -> Proc {
        let args = with_args(&["--config", config], &TOLERANT_DAEMON_ARGS);
        self.start_in(
            sandbox,
            "chirond",
            user,
            caps,
            &bin("chirond"),
            &args,
            extra_env,
        )
    }

    /// `chiron-dummy-hal --prio 70` with [`TOLERANT_HAL_ARGS`] as `user`, with its
    /// capabilities ([`Install::start_in`]).
    fn start_dummy_hal(&self, sandbox: bool, user: &str) -> Proc {
        let args = with_args(&["--prio", "70"], &TOLERANT_HAL_ARGS);
        let hal = bin("chiron-dummy-hal");
        self.start_in(sandbox, "dummy-hal", user, true, &hal, &args, &[])
    }

    /// Starts `binary args` as `user` through setpriv, with no RT rlimits (prlimit) so that only
    /// the capabilities can give SCHED_FIFO and mlockall; with `sandbox`, inside the namespaces the units give each process:
    /// its own network namespace (`PrivateNetwork=yes`), IPC namespace (`PrivateIPC=yes`),
    /// `/tmp` (`PrivateTmp=yes`) and a read-only root file system with the runtime directory
    /// left writable (`ProtectSystem=strict`, `RuntimeDirectory=`).
    #[allow(clippy::too_many_arguments)]
    fn start_in(
        &self,
        sandbox: bool,
        name: &str,
        user: &str,
        caps: bool,
        binary: &Path,
        args: &[&str],
        extra_env: &[(&str, String)],
    ) -> Proc {
        let mut argv: Vec<String> = Vec::new();
        if sandbox {
            // A checkout under /tmp (a CI clone made with mktemp -d) would vanish under the
            // private /tmp with the binaries and the MuJoCo library in it: it is moved aside
            // before the tmpfs is mounted and put back at its path after (an installed unit
            // runs from /usr/local/bin and does not need this).
            let repo = Path::new(env!("CARGO_MANIFEST_DIR"))
                .parent()
                .and_then(|p| p.canonicalize().ok())
                .filter(|p| p.starts_with("/tmp"))
                .map(|p| p.display().to_string())
                .unwrap_or_default();
            let script = format!(
                "repo='{repo}'; \
                 if [ -n \"$repo\" ]; then mkdir -p \"$0/.repo\" && mount --bind \"$repo\" \"$0/.repo\" || exit 1; fi; \
                 mount -t tmpfs tmpfs /tmp || exit 1; \
                 if [ -n \"$repo\" ]; then mkdir -p \"$repo\" && mount --move \"$0/.repo\" \"$repo\" || exit 1; fi; \
                 mount --bind \"$0\" \"$0\" && mount -o remount,bind,ro / && exec \"$@\""
            );
            argv.extend(
                [
                    "--net",
                    "--ipc",
                    "--mount",
                    "--propagation",
                    "private",
                    "--",
                    "sh",
                    "-c",
                ]
                .map(String::from),
            );
            argv.push(script);
            argv.push(self.run.display().to_string());
            argv.push("prlimit".into());
        }
        argv.extend([
            "--rtprio=0:0".into(),
            "--memlock=65536:65536".into(),
            "setpriv".into(),
        ]);
        argv.extend(Accounts::as_user(user, caps));
        argv.push("--".into());
        argv.push(binary.display().to_string());
        argv.extend(args.iter().map(|a| a.to_string()));
        let argv_ref: Vec<&str> = argv.iter().map(String::as_str).collect();
        let mut env = self.env();
        env.extend(extra_env.iter().map(|(k, v)| (*k, v.clone())));
        let env_ref: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();
        Proc::start(
            name,
            Path::new(if sandbox {
                "/usr/bin/unshare"
            } else {
                "/usr/bin/prlimit"
            }),
            &argv_ref,
            &self.prefix,
            &env_ref,
            &self.dir.0,
        )
    }

    /// Runs `program args` as `user` (no capabilities) to completion: (exit code, stdout, stderr).
    fn run_as(
        &self,
        user: &str,
        program: &Path,
        args: &[&str],
        socket: bool,
    ) -> (i32, String, String) {
        let mut cmd = Command::new("setpriv");
        cmd.args(Accounts::as_user(user, false))
            .arg("--")
            .arg(program)
            .args(args)
            .env_remove("CHIRON_CONTROL_SOCKET")
            .env("RUST_LOG", "warn");
        for (k, v) in self.env() {
            cmd.env(k, v);
        }
        if socket {
            cmd.env("CHIRON_CONTROL_SOCKET", self.socket());
        }
        let out = cmd.output().expect("setpriv");
        (
            out.status.code().unwrap_or(-1),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    }

    /// `chironctl --json ARGS` as `user`, over the control socket or over iceoryx2.
    fn ctl(&self, user: &str, socket: bool, args: &[&str]) -> (i32, serde_json::Value, String) {
        let mut a = args.to_vec();
        a.push("--json");
        let (code, out, err) = self.run_as(user, &bin("chironctl"), &a, socket);
        let v = serde_json::from_str(out.trim()).unwrap_or(serde_json::Value::Null);
        (code, v, err)
    }

    /// `chiron-ipc-probe ARGS` as `user`: (exit code, JSON answer).
    fn probe(&self, user: &str, args: &[&str]) -> (i32, serde_json::Value) {
        let probe = PathBuf::from(env!("CARGO_BIN_EXE_chiron-ipc-probe"));
        let (code, out, err) = self.run_as(user, &probe, args, false);
        let v = serde_json::from_str(out.trim())
            .unwrap_or_else(|_| serde_json::json!({"unparsed": out, "stderr": err}));
        (code, v)
    }

    /// Polls `chironctl status` as `user` until the loop runs.
    fn wait_running(&self, user: &str, socket: bool, d: &Proc) -> serde_json::Value {
        let end = Instant::now() + 15 * SECOND;
        loop {
            let (code, v, err) = self.ctl(user, socket, &["status", "--timeout", "1"]);
            if code == 0 && v["loop_state"] == "running" {
                return v;
            }
            assert!(
                Instant::now() < end,
                "the loop never ran: {code} {v} {err}\ndaemon stderr:\n{}",
                d.stderr()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

/// The operator sets leg `leg`'s (0..3) Cartesian stiffness to zero through the socket; the
/// daemon's telemetry (read as the service user) shows the leg's stiffness eigenvalues K_ω,
/// non-zero before, fall to zero.
fn stiffness_reaches_the_loop(inst: &Install, acc: &Accounts, leg: usize) {
    let l = leg.to_string();
    let (code, before) = inst.probe(&acc.service, &["telemetry", &l, "1e300", "2000"]);
    assert_eq!(code, 0, "{before}");
    let max_before = before["stiffness_eigen"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k.as_f64().unwrap().abs())
        .fold(0.0, f64::max);
    assert!(max_before > 100.0, "the preset stiffness: {before}");
    let leg1 = (leg + 1).to_string();
    let (code, v, err) = inst.ctl(
        &acc.operator,
        true,
        &["stiffness", &leg1, "0", "0", "0", "0", "0", "0"],
    );
    assert_eq!(code, 0, "{v} {err}");
    let below = (max_before * 1e-3).to_string();
    let (code, v) = inst.probe(&acc.service, &["telemetry", &l, &below, "5000"]);
    assert_eq!(code, 0, "stiffness not applied (before: {before}): {v}");
}

/// Scheduling policy (`libc::SCHED_*`) of the daemon's RT thread (`chirond-rt`).
fn rt_thread_policy(pid: u32) -> Option<i32> {
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let t = t.ok()?.path();
        let comm = std::fs::read_to_string(t.join("comm")).unwrap_or_default();
        if comm.trim() == "chirond-rt" {
            let stat = std::fs::read_to_string(t.join("stat")).ok()?;
            // Fields after "(comm)": field 3 (state) is index 0, field 41 (policy) index 38.
            let rest = &stat[stat.rfind(')')? + 2..];
            return rest.split(' ').nth(38)?.parse().ok();
        }
    }
    None
}

#[test]
fn one_user_runs_the_loop_group_members_control_it_and_nobody_else_gets_in() {
    if let Some(why) = cannot_run() {
        not_run("one_user_runs_the_loop...", &why);
        return;
    }
    let acc = Accounts::create();
    let inst = Install::new("privilege", &acc);
    let socket_env = [("CHIRON_CONTROL_SOCKET", inst.socket())];
    let mut d = inst.start_daemon(false, &acc.service, true, &inst.config, &socket_env);
    let mut h = inst.start_dummy_hal(false, &acc.service);

    // The operator (group member) reads the status through the socket.
    let status = inst.wait_running(&acc.operator, true, &d);
    assert!(status["cycles"].as_u64().unwrap() > 0, "{status}");
    // With the two capabilities the RT set-up is complete: SCHED_FIFO, no warning.
    assert_eq!(
        rt_thread_policy(d.pid()),
        Some(libc::SCHED_FIFO),
        "the RT thread must run SCHED_FIFO with CAP_SYS_NICE alone; daemon stderr:\n{}",
        d.stderr()
    );
    assert!(
        !d.stderr().contains("real-time set-up incomplete"),
        "{}",
        d.stderr()
    );

    // The socket and the runtime directory: the service user's, group-only.
    let sock = std::fs::metadata(inst.socket()).expect("the daemon creates its control socket");
    assert_eq!(sock.permissions().mode() & 0o777, 0o660);
    assert_eq!(sock.uid(), uid_of(&acc.service));

    // The operator changes a stiffness; the daemon's telemetry shows it (read as the service
    // user, the only one who can read it).
    let (code, _, err) = inst.ctl(&acc.operator, true, &["start", "impedance_control"]);
    assert_eq!(code, 0, "{err}");
    stiffness_reaches_the_loop(&inst, &acc, 0);
    // ... and its requests are validated like anyone's.
    let (code, v, _) = inst.ctl(
        &acc.operator,
        true,
        &["stiffness", "1", "nan", "1e4", "500", "2e3", "2e3", "0"],
    );
    assert_eq!(code, 1, "{v}");
    assert!(v["reason"].as_str().unwrap_or("").contains("finite"), "{v}");

    // The probe works for the service user (so its refusals below mean something) ...
    let (code, v) = inst.probe(&acc.service, &["state", "2000"]);
    assert_eq!(code, 0, "the service user must read the state: {v}");
    // ... and the single command slot is the daemon's, even for its own user.
    let (code, v) = inst.probe(&acc.service, &["command"]);
    assert_eq!(code, 1, "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("ExceedsMaxSupportedPublishers"),
        "{v}"
    );

    // iceoryx2's shared memory: owner-only files of the service user.
    let shm: Vec<PathBuf> = shm_files_of(uid_of(&acc.service))
        .into_iter()
        .filter(|p| !p.to_string_lossy().ends_with("global_mgmt"))
        .collect();
    assert!(shm.len() >= 10, "the services' segments: {shm:?}");
    for f in &shm {
        let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{}", f.display());
    }
    let shm_args: Vec<&str> = std::iter::once("open")
        .chain(shm.iter().map(|p| p.to_str().unwrap()))
        .collect();

    for (who, user) in [("group member", &acc.operator), ("outsider", &acc.outsider)] {
        // Reading the state, publishing a command: refused before iceoryx2 is even reached.
        for mode in [&["state", "1000"][..], &["command"][..]] {
            let (code, v) = inst.probe(user, mode);
            assert_eq!(code, 1, "{who} {mode:?} must be refused: {v}");
            let e = v["error"].as_str().unwrap();
            assert!(
                e.contains("is not usable by uid") && e.contains("Permission denied"),
                "{who} {mode:?}: unclear error: {e}"
            );
        }
        // The shared memory itself, bypassing Chiron's check.
        let (code, v) = inst.probe(user, &shm_args);
        assert_eq!(code, 1, "{who} opened shared memory: {v}");
        assert!(
            v["error"].as_str().unwrap().contains("Permission denied"),
            "{v}"
        );
        // chironctl over iceoryx2 instead of the socket.
        let (code, _, err) = inst.ctl(user, false, &["status"]);
        assert_eq!(code, 2, "{who}: {err}");
        assert!(err.contains("is not usable by uid"), "{who}: {err}");
    }

    // The outsider cannot talk to the daemon at all.
    for args in [
        &["status"][..],
        &["stiffness", "1", "1e4", "1e4", "100", "2e3", "2e3", "0"][..],
    ] {
        let (code, _, err) = inst.ctl(&acc.outsider, true, args);
        assert_eq!(code, 2, "outsider {args:?}: {err}");
        assert!(
            err.contains("permission denied on chirond's control socket")
                && err.contains("usermod -aG chiron"),
            "outsider {args:?}: unclear error: {err}"
        );
    }
    // Nothing the outsider tried changed the loop.
    let (code, status, err) = inst.ctl(&acc.operator, true, &["status"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(status["loop_state"], "running", "{status}");
    assert_eq!(status["safety_trips"], 0, "{status}");

    h.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());
    assert!(
        !Path::new(&inst.socket()).exists(),
        "the daemon removes its socket at exit"
    );
}

#[test]
fn without_the_rt_capabilities_the_daemon_says_so_once_and_runs() {
    if let Some(why) = cannot_run() {
        not_run("without_the_rt_capabilities...", &why);
        return;
    }
    let acc = Accounts::create();
    let inst = Install::new("nocaps", &acc);
    // Under normal scheduling the daemon is preempted for tens of ms on this shared VM (CI: a
    // 40 ms silence, the HAL declared lost, the loop in hold for good). The subject here is
    // that it runs and says why it is not real-time, not its watchdog: 50 periods (100 ms)
    // before the HAL counts as lost and 50 missed states before the daemon counts itself
    // stalled, instead of the shipped 10 and 8.
    let tolerant = inst.dir.0.join("chirond-nocaps.yaml");
    let shared = std::fs::read_to_string(&inst.config).unwrap();
    std::fs::write(
        &tolerant,
        format!("watchdog: {{hal_lost_periods: 50}}\nsafety: {{stall_cycles: 50}}\n{shared}"),
    )
    .unwrap();
    std::fs::set_permissions(&tolerant, std::fs::Permissions::from_mode(0o644)).unwrap();
    let mut d = inst.start_daemon(false, &acc.service, false, tolerant.to_str().unwrap(), &[]);
    let mut h = inst.start_dummy_hal(false, &acc.service);
    // The daemon's own user talks to it over iceoryx2 (no socket in this installation).
    let first = inst.wait_running(&acc.service, false, &d);
    std::thread::sleep(SECOND);
    let (code, later, err) = inst.ctl(&acc.service, false, &["status"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        later["cycles"].as_u64().unwrap() > first["cycles"].as_u64().unwrap(),
        "the loop keeps running: {first} then {later}"
    );
    assert_eq!(rt_thread_policy(d.pid()), Some(libc::SCHED_OTHER));
    let stderr = d.stderr();
    assert_eq!(
        stderr.matches("real-time set-up incomplete").count(),
        1,
        "said exactly once:\n{stderr}"
    );
    assert!(
        stderr.contains("CAP_SYS_NICE") && stderr.contains("CAP_IPC_LOCK"),
        "names the missing capabilities:\n{stderr}"
    );
    h.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());
}

#[test]
fn in_the_units_namespaces_daemon_and_hal_still_meet_and_obey_the_operator() {
    if let Some(why) = cannot_run() {
        not_run("in_the_units_namespaces...", &why);
        return;
    }
    let acc = Accounts::create();
    // The runtime directory must lie outside /tmp, which each process gets privately.
    let base = PathBuf::from(format!(
        "/run/chiron-test-sandbox-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&base).unwrap();
    let inst = Install::new_in(Scratch(base), "sandbox", &acc);
    let socket_env = [("CHIRON_CONTROL_SOCKET", inst.socket())];
    let mut d = inst.start_daemon(true, &acc.service, true, &inst.config, &socket_env);
    let mut h = inst.start_dummy_hal(true, &acc.service);
    let status = inst.wait_running(&acc.operator, true, &d);
    assert!(status["cycles"].as_u64().unwrap() > 0, "{status}");
    // Each really is in namespaces of its own.
    for ns in ["net", "ipc", "mnt"] {
        let mine = std::fs::read_link(format!("/proc/self/ns/{ns}")).unwrap();
        let theirs = std::fs::read_link(format!("/proc/{}/ns/{ns}", d.pid())).unwrap();
        let hal = std::fs::read_link(format!("/proc/{}/ns/{ns}", h.pid())).unwrap();
        assert!(
            mine != theirs && theirs != hal,
            "{ns}: {mine:?} {theirs:?} {hal:?}"
        );
    }
    assert_eq!(rt_thread_policy(d.pid()), Some(libc::SCHED_FIFO));
    let (code, _, err) = inst.ctl(&acc.operator, true, &["start", "impedance_control"]);
    assert_eq!(code, 0, "{err}");
    stiffness_reaches_the_loop(&inst, &acc, 1);
    h.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0), "{}", d.stderr());
}

/// Every system call in `systemd-analyze syscall-filter`'s group `name`, recursively.
fn expand_syscall_group(name: &str, out: &mut std::collections::BTreeSet<String>) {
    let listing = Command::new("systemd-analyze")
        .args(["syscall-filter", name])
        .output()
        .expect("systemd-analyze syscall-filter");
    let text = String::from_utf8_lossy(&listing.stdout).to_string();
    for line in text.lines().skip(1) {
        let item = line.trim();
        if item.is_empty() || item.starts_with('#') {
            continue;
        }
        if item.starts_with('@') {
            expand_syscall_group(item, out);
        } else {
            out.insert(item.to_string());
        }
    }
}

/// The system calls a unit's `SystemCallFilter=` lines allow: the allow-list minus the
/// `~` deny-lists.
fn unit_syscall_filter(unit: &str) -> std::collections::BTreeSet<String> {
    let text = std::fs::read_to_string(
        chiron_system_tests::repo_root()
            .join("config/systemd")
            .join(unit),
    )
    .unwrap();
    let mut allow = std::collections::BTreeSet::new();
    let mut deny = std::collections::BTreeSet::new();
    for value in text
        .lines()
        .filter_map(|l| l.strip_prefix("SystemCallFilter="))
    {
        let (set, list) = match value.strip_prefix('~') {
            Some(rest) => (&mut deny, rest),
            None => (&mut allow, value),
        };
        for item in list.split_whitespace() {
            if item.starts_with('@') {
                expand_syscall_group(item, set);
            } else {
                set.insert(item.to_string());
            }
        }
    }
    assert!(!allow.is_empty(), "{unit} has an allow-list");
    allow.difference(&deny).cloned().collect()
}

/// System call names in an `strace -f` log.
fn traced_syscalls(log: &Path) -> std::collections::BTreeSet<String> {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    text.lines()
        .filter_map(|l| {
            let rest = l.split_once(' ')?.1.trim_start();
            let name: String = rest
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            (!name.is_empty() && rest[name.len()..].starts_with('(')).then_some(name)
        })
        .collect()
}

/// Name, state and wait channel of each thread of `pid` (for a failure message).
fn threads(pid: u32) -> String {
    let mut out = String::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let p = t.path();
        let rd = |f: &str| std::fs::read_to_string(p.join(f)).unwrap_or_default();
        let stat = rd("stat");
        let state = stat
            .rsplit(')')
            .next()
            .unwrap_or("")
            .split_whitespace()
            .next()
            .unwrap_or("?")
            .to_string();
        out += &format!("[{} {} {}] ", rd("comm").trim(), state, rd("wchan"));
    }
    out
}

/// The last 40 lines of a file.
fn tail(p: &Path) -> String {
    let t = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = t.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

/// Starts `command` (program and arguments) under `strace -f`, its trace written to `log`,
/// the tracer at SCHED_FIFO 90: above the traced RT threads, which otherwise starve it; its
/// children (the traced programs) start on normal scheduling as usual (`--reset-on-fork`).
fn start_traced(
    name: &str,
    log: &Path,
    command: &[&str],
    prefix: &str,
    env: &[(&str, &str)],
    dir: &Scratch,
) -> Proc {
    let log = log.to_str().unwrap();
    let args: Vec<&str> = [
        "--reset-on-fork",
        "-f",
        "90",
        "/usr/bin/strace",
        "-f",
        "-qq",
        "-o",
        log,
    ]
    .into_iter()
    .chain(command.iter().copied())
    .collect();
    Proc::start(name, Path::new("/usr/bin/chrt"), &args, prefix, env, &dir.0)
}

/// The pid of the program `strace -f -o log` runs: the first line of its log is that
/// program's execve.
fn traced_pid(log: &Path) -> Option<u32> {
    let end = Instant::now() + 5 * SECOND;
    while Instant::now() < end {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(line) = text.lines().find(|l| l.contains("execve(")) {
            return line.split_whitespace().next()?.parse().ok();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn the_system_calls_of_daemon_and_dummy_hal_pass_the_units_filters() {
    syscalls_within_filters(
        "dummy",
        "chiron-dummy-hal",
        &[],
        "chiron-hal-dummy.service",
        None,
    );
}

#[test]
fn the_system_calls_of_the_simulator_pass_its_units_filter() {
    syscalls_within_filters("sim", "chiron-sim-hal", &[], "chiron-hal-sim.service", None);
}

/// The CAN HAL on the UDP frame bus (this kernel has no SocketCAN): the unit's AF_INET and
/// loopback allowance, its system calls.
#[test]
fn the_system_calls_of_the_can_hal_pass_its_units_filter() {
    // the shipped mapping's ten buses (config/hal/can.yaml), one UDP frame bus each
    let buses: Vec<String> = (0..10)
        .map(|_| format!("udp://127.0.0.1:{}", free_udp_port()))
        .collect();
    // strace slows the traced HAL several-fold: the shipped mapping with feedback allowed to
    // be 50 cycles old (instead of 3 and 5), so that what is traced is the loop, not a stale-
    // feedback hold (this test is about system calls, tests/tests/can.rs about timing)
    let mapping = Scratch::new("syscalls-can-mapping");
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/hal/can.yaml"
    ))
    .expect("the shipped CAN mapping");
    let relaxed: String = shipped
        .lines()
        .map(|l| {
            if l.starts_with("stale_cycles:") {
                "stale_cycles: 50".to_string()
            } else if l.starts_with("missed_cycles_limit:") {
                "missed_cycles_limit: 50".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(
        relaxed,
        shipped.trim_end(),
        "the mapping's timing keys were found"
    );
    let cfg = mapping.0.join("can.yaml");
    std::fs::write(&cfg, relaxed).unwrap();
    let cfg = cfg.display().to_string();
    // and a 10 ms period: a traced daemon and HAL at 2 ms beside the other tests on two
    // cores miss most deadlines and the HAL takes over (hold), which is not what is traced here
    let mut hal_args: Vec<&str> = vec!["--config", &cfg, "--period", "0.01"];
    hal_args.extend(buses.iter().flat_map(|b| ["--bus", b.as_str()]));
    // the emulated drives above the traced HAL's normal-priority threads (as in tests/can.rs)
    let mut drive_args: Vec<&str> = buses.iter().flat_map(|b| ["--bus", b.as_str()]).collect();
    drive_args.extend_from_slice(&["--fifo", "60"]);
    syscalls_within_filters(
        "can",
        "chiron-can-hal",
        &hal_args,
        "chiron-hal-can.service",
        Some(&drive_args),
    );
}

/// Runs chirond and `hal` (both under `strace -f`; with `chiron-virtual-drives` started with
/// `drive_args` if given), exercises the loop, the control socket, plugins, gains and SIGUSR1, stops both and
/// checks their system calls, socket families and mappings against `chirond.service` and
/// `hal_unit`.
/// SIGKILLs the given processes when dropped (those that already exited are reaped by their
/// strace, and a pid is not reused within a test's few seconds).
struct KillOnDrop([u32; 2]);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        for pid in self.0 {
            // SAFETY: kill(2) on a process this test started (through strace).
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        }
    }
}

/// One traced run at a time: strace slows the traced programs several-fold, and two traced
/// robots at once on two cores leave the CAN HAL's feedback stale (the daemon then holds, as
/// it must, and the loop this test exercises never runs).
static TRACED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn syscalls_within_filters(
    name: &str,
    hal_bin: &str,
    hal_args: &[&str],
    hal_unit: &str,
    drive_args: Option<&[&str]>,
) {
    let _one_at_a_time = TRACED.lock().unwrap_or_else(|p| p.into_inner());
    let missing = ["strace", "systemd-analyze"].into_iter().find(|tool| {
        !Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    });
    if let Some(tool) = missing {
        not_run(
            &format!("the_system_calls ({name})"),
            &format!("{tool} is not installed"),
        );
        return;
    }
    let dir = Scratch::new(&format!("syscalls-{name}"));
    let prefix = unique_prefix(&format!("syscalls_{name}"));
    let root = dir.0.join("iceoryx2").display().to_string();
    let sock = dir.0.join("control.sock").display().to_string();
    let env = [
        ("CHIRON_IPC_ROOT", root.as_str()),
        ("CHIRON_CONTROL_SOCKET", sock.as_str()),
    ];
    let cfg = write_config(
        &dir,
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low, stab_control_enable: 1}}\n",
    );
    let dlog = dir.0.join("chirond.strace");
    let hlog = dir.0.join("hal.strace");
    let chirond = bin("chirond").display().to_string();
    let hal = bin(hal_bin).display().to_string();
    let _drives = drive_args.map(|args| {
        Proc::start(
            "drives",
            &bin("chiron-virtual-drives"),
            args,
            &prefix,
            &[],
            &dir.0,
        )
    });
    let mut d = start_traced(
        "strace-chirond",
        &dlog,
        &[
            &chirond,
            "--config",
            &cfg,
            TOLERANT_DAEMON_ARGS[0],
            TOLERANT_DAEMON_ARGS[1],
            TOLERANT_DAEMON_ARGS[2],
            TOLERANT_DAEMON_ARGS[3],
        ],
        &prefix,
        &env,
        &dir,
    );
    let hal_cmd: Vec<&str> = [hal.as_str(), "--prio", "70"]
        .into_iter()
        .chain(hal_args.iter().copied())
        .chain(TOLERANT_HAL_ARGS)
        .collect();
    let mut h = start_traced("strace-hal", &hlog, &hal_cmd, &prefix, &env, &dir);
    let daemon_pid = traced_pid(&dlog).expect("strace starts chirond");
    let hal_pid = traced_pid(&hlog).expect("strace starts the HAL");
    // Killing strace (what dropping its `Proc` does) leaves its tracee running: a failed
    // assertion below must not leave a SCHED_FIFO daemon and HAL behind for the rest of the
    // suite.
    let _tracees = KillOnDrop([daemon_pid, hal_pid]);
    // Exercise what a run does: the loop, the socket relay, plugin switches, gains, SIGUSR1.
    let ctl = |args: &[&str]| {
        let out = Command::new(bin("chironctl"))
            .args(args)
            .env("CHIRON_SERVICE_PREFIX", &prefix)
            .env("CHIRON_IPC_ROOT", &root)
            .env("CHIRON_CONTROL_SOCKET", &sock)
            .output()
            .unwrap();
        (
            out.status.code(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    };
    let end = Instant::now() + 30 * SECOND;
    loop {
        let (_, status) = ctl(&["status", "--timeout", "1"]);
        if status.contains("\"running\"") {
            break;
        }
        assert!(
            Instant::now() < end,
            "the loop never ran under strace; last status: {status}\n{}",
            d.stderr()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    // A start is refused while the last sample has no valid IMU reading or a stale joint (the
    // traced CAN HAL, several-fold slower, misses one now and then): ask again, bounded. 30 s:
    // a clean-clone CI run saw 10 s of refusals (reason not printed then; it is now, with the
    // daemon's status). This wait is the test's precondition; what it checks is the calls.
    let end = Instant::now() + 30 * SECOND;
    loop {
        let (code, out) = ctl(&["start", "impedance_control"]);
        if code == Some(0) {
            break;
        }
        if Instant::now() >= end {
            let (_, status) = ctl(&["status", "--timeout", "1"]);
            panic!("start impedance_control refused for 30 s: {out}\nstatus: {status}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(
        ctl(&["stiffness", "1", "1e4", "1e4", "800", "2e3", "2e3", "0"]).0,
        Some(0)
    );
    assert_eq!(ctl(&["stats"]).0, Some(0));
    // SAFETY: kill(2) on the chirond process this test started (through strace).
    unsafe { libc::kill(daemon_pid as i32, libc::SIGUSR1) };
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: as above, the HAL this test started.
    unsafe { libc::kill(hal_pid as i32, libc::SIGINT) };
    assert!(
        h.wait_exit(10 * SECOND).is_some(),
        "the HAL stops: {} strace: {}\n{}",
        threads(hal_pid),
        threads(h.pid()),
        tail(&hlog)
    );
    // SAFETY: as above.
    unsafe { libc::kill(daemon_pid as i32, libc::SIGINT) };
    assert!(
        d.wait_exit(10 * SECOND).is_some(),
        "chirond {daemon_pid} stops: {} strace: {}\n{}\n{}",
        threads(daemon_pid),
        threads(d.pid()),
        tail(&dlog),
        d.stderr()
    );
    for (log, unit) in [(&dlog, "chirond.service"), (&hlog, hal_unit)] {
        let used = traced_syscalls(log);
        assert!(
            used.len() > 20,
            "{}: too few calls traced: {used:?}",
            log.display()
        );
        let allowed = unit_syscall_filter(unit);
        let outside: Vec<&String> = used.difference(&allowed).collect();
        eprintln!(
            "{unit}: {} system calls used, all within its filter: {}",
            used.len(),
            outside.is_empty()
        );
        assert!(
            outside.is_empty(),
            "{unit}'s SystemCallFilter= would refuse {outside:?} (used: {used:?})"
        );
        // The socket families used, against RestrictAddressFamilies=.
        let trace = std::fs::read_to_string(log).unwrap();
        let families: std::collections::BTreeSet<&str> = trace
            .match_indices("socket(")
            .filter_map(|(i, _)| trace[i + 7..].split([',', ')']).next())
            .collect();
        let unit_text = std::fs::read_to_string(
            chiron_system_tests::repo_root()
                .join("config/systemd")
                .join(unit),
        )
        .unwrap();
        let allowed_families: Vec<&str> = unit_text
            .lines()
            .filter_map(|l| l.strip_prefix("RestrictAddressFamilies="))
            .flat_map(str::split_whitespace)
            .collect();
        // MemoryDenyWriteExecute=: no mapping is asked to be writable and executable at once.
        let wx: Vec<&str> = trace
            .lines()
            .filter(|l| {
                (l.contains("mmap(") || l.contains("mprotect("))
                    && l.contains("PROT_WRITE")
                    && l.contains("PROT_EXEC")
            })
            .collect();
        assert!(wx.is_empty(), "{unit}: W+X mappings: {wx:?}");
        eprintln!("{unit}: socket families {families:?}, allowed {allowed_families:?}");
        assert!(!families.is_empty(), "iceoryx2 opens Unix sockets");
        for f in &families {
            assert!(
                allowed_families.contains(f),
                "{unit}: RestrictAddressFamilies= would refuse {f}"
            );
        }
    }
}

/// Removes a user and its group on drop.
struct UserGuard(String);

impl Drop for UserGuard {
    fn drop(&mut self) {
        let _ = Command::new("userdel").arg(&self.0).output();
        let _ = Command::new("groupdel").arg(&self.0).output();
    }
}

#[test]
fn the_install_script_creates_the_system_user_and_group_once() {
    if let Some(why) = cannot_run() {
        not_run("the_install_script...", &why);
        return;
    }
    let name = format!(
        "chxi{}{}",
        std::process::id() % 100_000,
        N.fetch_add(1, Ordering::Relaxed)
    );
    let _guard = UserGuard(name.clone());
    let script = chiron_system_tests::repo_root().join("scripts/install-systemd.sh");
    let entry = || {
        let out = Command::new("getent")
            .args(["passwd", &name])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    };
    let mut first = String::new();
    for run in 0..2 {
        let _out = run_ok(
            Command::new(&script)
                .arg("--users-only")
                .env("CHIRON_USER", &name),
            &format!("run {run}"),
        );
        let e = entry();
        if run == 0 {
            first = e.clone();
        }
        assert_eq!(e, first, "the second run keeps the user as it is");
    }
    // name:x:uid:gid:comment:home:shell — a system account without login or home.
    let f: Vec<&str> = first.split(':').collect();
    assert_eq!(f.len(), 7, "{first}");
    assert_eq!(f[0], name);
    assert!(f[2].parse::<u32>().unwrap() < 1000, "a system uid: {first}");
    assert_eq!(
        (f[5], f[6]),
        ("/nonexistent", "/usr/sbin/nologin"),
        "{first}"
    );
    assert_eq!(primary_group(&name), name, "primary group of the same name");
    assert!(!Path::new("/nonexistent").exists(), "no home created");
}
