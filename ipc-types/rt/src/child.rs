//! Child processes of Chiron's tools and tests — the experiment runner and the demo start
//! `chirond` and `chiron-sim-hal`, the system tests start every binary — supervised the same
//! way: stdin closed, stdout and stderr to files (read back for diagnostics and JSON events),
//! a signal then a grace time then SIGKILL to stop, and the workspace binaries found in one
//! order.
//!
//! Not for the RT path: spawning, waiting and file reads all block.

use std::io;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A running child whose stdout and stderr go to files.
pub struct Supervised {
    child: Child,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Supervised {
    /// Starts `cmd` with stdin closed and stdout/stderr written to the files `stdout` and
    /// `stderr` (created or truncated). An inherited `NOTIFY_SOCKET` is removed from its
    /// environment (a child `chirond` must not talk to systemd as if it were the unit's main
    /// process); one set on `cmd` itself is kept.
    pub fn spawn(cmd: &mut Command, stdout: &Path, stderr: &Path) -> io::Result<Supervised> {
        let create = |path: &Path| {
            std::fs::File::create(path)
                .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))
        };
        let out = create(stdout)?;
        let err = create(stderr)?;
        let program = cmd.get_program().to_string_lossy().to_string();
        let set_here = cmd
            .get_envs()
            .any(|(k, v)| k == "NOTIFY_SOCKET" && v.is_some());
        if !set_here {
            cmd.env_remove("NOTIFY_SOCKET");
        }
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|e| io::Error::new(e.kind(), format!("cannot start {program}: {e}")))?;
        Ok(Supervised {
            child,
            stdout: stdout.to_path_buf(),
            stderr: stderr.to_path_buf(),
        })
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends signal `sig` (e.g. `libc::SIGSTOP`). The caller must not signal a child it has
    /// already seen exit ([`Supervised::stop`] checks).
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid; no memory is touched.
        unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
    }

    /// The exit status if the child has exited (reaped now), `None` while it runs.
    pub fn exited(&mut self) -> io::Result<Option<ExitStatus>> {
        self.child.try_wait()
    }

    /// Waits up to `timeout` for the exit; `None` if it still runs. Polls in steps of at most
    /// 10 ms and never past `timeout` (callers poll a 4-sample stream between short waits).
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            let now = Instant::now();
            if now >= end {
                return None;
            }
            std::thread::sleep((end - now).min(Duration::from_millis(10)));
        }
    }

    /// Signal `sig`, wait up to `grace`, then SIGKILL. The status if it exited within the
    /// grace time (`None`: it had to be killed).
    pub fn stop(&mut self, sig: i32, grace: Duration) -> Option<ExitStatus> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return Some(status);
        }
        self.signal(sig);
        let status = self.wait_exit(grace);
        if status.is_none() {
            self.kill();
        }
        status
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// What it has written to stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    /// What it has written to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// The last `lines` lines of its stderr (for an error message).
    pub fn stderr_tail(&self, lines: usize) -> String {
        let text = self.stderr();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }
}

/// The folders a workspace binary of the running program's build sits in: the running
/// executable's folder and the one above it (tests run from `target/<profile>/deps`).
pub fn exe_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        dirs.push(dir.to_path_buf());
        if let Some(up) = dir.parent() {
            dirs.push(up.to_path_buf());
        }
    }
    dirs
}

/// The first file called `name` in `dirs`; the error lists the paths tried.
pub fn find_binary(name: &str, dirs: &[PathBuf]) -> Result<PathBuf, String> {
    let mut tried = Vec::new();
    for d in dirs {
        let p = d.join(name);
        if p.is_file() {
            return Ok(p);
        }
        tried.push(p.display().to_string());
    }
    Err(format!(
        "cannot find the '{name}' binary; looked at: {}",
        tried.join(", ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("chiron-rt-child-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn output_goes_to_the_files_and_the_exit_status_is_kept() {
        let d = scratch("out");
        let mut c = Supervised::spawn(
            Command::new("sh").args(["-c", "echo out; echo one >&2; echo two >&2; exit 3"]),
            &d.join("o"),
            &d.join("e"),
        )
        .unwrap();
        let status = c.wait_exit(Duration::from_secs(10)).expect("exits");
        assert_eq!(status.code(), Some(3));
        assert_eq!(c.stdout(), "out\n");
        assert_eq!(c.stderr_tail(1), "two");
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn stop_signals_then_kills_a_child_that_ignores_the_signal() {
        let d = scratch("stop");
        let mut c = Supervised::spawn(
            Command::new("sh").args([
                "-c",
                "trap '' INT; echo ready; while :; do sleep 0.01; done",
            ]),
            &d.join("o"),
            &d.join("e"),
        )
        .unwrap();
        // the signal must come after the trap is set
        while !c.stdout().contains("ready") {
            std::thread::sleep(Duration::from_millis(5));
        }
        let t0 = Instant::now();
        assert!(c.stop(libc::SIGINT, Duration::from_millis(200)).is_none());
        assert!(t0.elapsed() >= Duration::from_millis(200));
        assert!(c.exited().unwrap().is_some(), "killed and reaped");
        let mut polite = Supervised::spawn(
            Command::new("sleep").arg("30"),
            &d.join("o2"),
            &d.join("e2"),
        )
        .unwrap();
        let s = polite
            .stop(libc::SIGTERM, Duration::from_secs(10))
            .expect("exits on TERM");
        assert!(s.code().is_none(), "ended by the signal: {s:?}");
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn an_inherited_notify_socket_is_removed_and_one_set_on_the_command_kept() {
        let d = scratch("notify");
        let print = "echo \"[${NOTIFY_SOCKET-unset}]\"";
        // not set on the command: the spawn records its removal (whatever this process has)
        let mut inherited = Command::new("sh");
        inherited.args(["-c", print]);
        let mut c = Supervised::spawn(&mut inherited, &d.join("i"), &d.join("i.e")).unwrap();
        c.wait_exit(Duration::from_secs(10)).expect("exits");
        assert!(
            inherited
                .get_envs()
                .any(|(k, v)| k == "NOTIFY_SOCKET" && v.is_none()),
            "removed from the child's environment"
        );
        assert_eq!(c.stdout(), "[unset]\n");
        // set on the command: kept
        let mut set = Command::new("sh");
        set.args(["-c", print]).env("NOTIFY_SOCKET", "/run/x.sock");
        let mut c = Supervised::spawn(&mut set, &d.join("s"), &d.join("s.e")).unwrap();
        c.wait_exit(Duration::from_secs(10)).expect("exits");
        assert_eq!(c.stdout(), "[/run/x.sock]\n");
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn a_missing_program_or_binary_is_an_error_that_names_it() {
        let d = scratch("missing");
        let e = Supervised::spawn(
            &mut Command::new("/no/such/program"),
            &d.join("o"),
            &d.join("e"),
        )
        .err()
        .expect("refused");
        assert!(e.to_string().contains("/no/such/program"), "{e}");
        let e = find_binary("no-such-binary", std::slice::from_ref(&d)).unwrap_err();
        assert!(
            e.contains("no-such-binary") && e.contains(&d.display().to_string()),
            "{e}"
        );
        std::fs::remove_dir_all(d).unwrap();
    }
}
