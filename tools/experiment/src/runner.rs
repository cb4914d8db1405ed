//! Runs an experiment's runs against real processes: `chirond` and `chiron-sim-hal` are
//! started per run under a unique iceoryx2 service prefix, plugins, gains, references and the
//! drive command go through the control service, and the daemon's telemetry is recorded while
//! the simulator writes its ground-truth CSV.

use crate::analysis::RunRecord;
use crate::experiment::{Controller, RunSpec, ScenarioDir, Stiffness};
use crate::record::{DaemonSample, SimTrace};
use chiron_ipc_types::control::{AxisGains, ControlRequest, ControlResponse, Request};
use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{DaemonStatus, HoldCause, ServiceNames, Telemetry};
use chiron_rt::child;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Control period of the simulated HAL, s.
pub const PERIOD_S: f64 = 0.002;

/// Where the runner finds the repository and the two binaries.
#[derive(Debug, Clone)]
pub struct Setup {
    /// Repository root (holds `config/`).
    pub repo: PathBuf,
    /// The `chirond` binary.
    pub chirond: PathBuf,
    /// The `chiron-sim-hal` binary.
    pub sim_hal: PathBuf,
    /// Run the simulator in lockstep with the daemon (default) instead of real time.
    pub lockstep: bool,
    /// Seed of the random terrain parts.
    pub seed: u64,
    /// Fault injection for tests: kill `chirond` (SIGKILL) once the simulation time of a run
    /// passes this many seconds (`CHIRON_EXPERIMENT_KILL_DAEMON_AT`), to prove a daemon that
    /// dies mid-run gives a clear error and a partial report.
    pub kill_daemon_at_s: Option<f64>,
    /// Run `chirond`'s RT thread SCHED_FIFO (priority 60, as deployed) instead of normal
    /// scheduling. Off by default: in lockstep the RT thread is busy for the whole run, and a
    /// FIFO thread busy for seconds triggers the kernel's RT throttling, which stalls every RT
    /// process on the machine. Lockstep results do not depend on the scheduling class.
    pub rt_fifo: bool,
}

/// Walks up from `start` to the folder holding `config/scenarios` and `Cargo.toml`.
pub fn find_repo_root(start: &Path) -> Option<PathBuf> {
    start
        .ancestors()
        .find(|d| d.join("config/scenarios").is_dir() && d.join("Cargo.toml").is_file())
        .map(Path::to_path_buf)
}

/// Finds binary `name`: the environment variable `env` if set, else beside this executable,
/// else in the repository's `target/{release,debug}`, else on `PATH`. The error names every
/// place looked at.
pub fn find_binary(name: &str, env: &str, repo: &Path) -> anyhow::Result<PathBuf> {
    if let Ok(p) = std::env::var(env)
        && !p.is_empty()
    {
        let p = PathBuf::from(p);
        anyhow::ensure!(p.is_file(), "{env}={} is not a file", p.display());
        return Ok(p);
    }
    let mut dirs = child::exe_dirs();
    dirs.extend(["release", "debug"].map(|profile| repo.join("target").join(profile)));
    if let Some(path) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&path));
    }
    child::find_binary(name, &dirs).map_err(|e| {
        let package = if name == "chirond" {
            "chiron-daemon"
        } else {
            "chiron-sim-hal"
        };
        anyhow::anyhow!("{e} (build it with `cargo build --release -p {package}` or set {env})")
    })
}

/// Why a run stopped short.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// `chirond` exited while the run was going on.
    #[error(
        "chirond died mid-run ({status}) at simulation time {time_s:.3} s; last log lines:\n{log}"
    )]
    DaemonDied {
        /// Exit status text.
        status: String,
        /// Last simulation time seen, s.
        time_s: f64,
        /// Tail of chirond's log.
        log: String,
    },
    /// `chiron-sim-hal` exited early.
    #[error(
        "chiron-sim-hal exited early ({status}) at simulation time {time_s:.3} s; last log lines:\n{log}"
    )]
    SimDied {
        /// Exit status text.
        status: String,
        /// Last simulation time seen, s.
        time_s: f64,
        /// Tail of the simulator's log.
        log: String,
    },
    /// The daemon refused a control request or did not answer.
    #[error("control request {what} failed: {reason}")]
    Control {
        /// The request.
        what: String,
        /// Refusal text or timeout.
        reason: String,
    },
    /// Anything else (start-up, files).
    #[error("{0:#}")]
    Other(#[from] anyhow::Error),
}

/// A running child process ([`child::Supervised`]: stdout to one file, stderr to its log),
/// stopped (SIGTERM, up to 3 s, then SIGKILL) when dropped.
struct Proc(child::Supervised);

impl Proc {
    fn spawn(mut cmd: Command, log: &Path, stdout: &Path) -> anyhow::Result<Proc> {
        Ok(Proc(child::Supervised::spawn(&mut cmd, stdout, log)?))
    }

    /// The exit status as text once it has exited.
    fn exited(&mut self) -> Option<String> {
        match self.0.exited() {
            Ok(Some(s)) => Some(s.to_string()),
            Ok(None) => None,
            Err(e) => Some(format!("wait failed: {e}")),
        }
    }

    /// The last lines of its log (stderr).
    fn log_tail(&self) -> String {
        self.0.stderr_tail(12)
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL.
    fn stop(&mut self, grace: Duration) {
        self.0.stop(libc::SIGTERM, grace);
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
    }
}

type ControlClientPort =
    iceoryx2::port::client::Client<Ipc, ControlRequest, (), ControlResponse, ()>;
type PendingControl =
    iceoryx2::pending_response::PendingResponse<Ipc, ControlRequest, (), ControlResponse, ()>;

/// Simulation time ahead of its HAL time at which a scheduled request is sent, s: the daemon
/// holds it and applies it exactly at its time, so the runner's own pace never matters.
pub const SCHEDULE_LEAD_S: f64 = 1.0;

/// Scheduled requests the runner keeps waiting for their answer at most (below the control
/// service's per-client limit).
const MAX_OUTSTANDING: usize = chiron_ipc_types::service::MAX_PENDING_CONTROL_REQUESTS - 8;

/// Simulation time recorded after a run's first fault hold (or its first tilt beyond the
/// fall limit) before the run ends, s.
pub const TRIP_RECORD_S: f64 = 1.0;

/// Period of the drive ramp's velocity updates, s of simulation time.
pub const DRIVE_UPDATE_S: f64 = 0.05;

/// One request of a run's plan: what it is called in errors, when it applies.
#[derive(Debug, Clone)]
pub struct PlannedRequest {
    /// Name in errors (`SET_STIFFNESS leg 2`, …).
    pub what: String,
    /// HAL (simulation) time at which it applies, s.
    pub at_s: f64,
    /// The request (its `apply_at_s` is `at_s`).
    pub req: ControlRequest,
    /// A refusal is expected and harmless (stopping homing that has stopped by itself).
    pub may_refuse: bool,
}

/// A planned request sent and waiting for its answer.
struct Outstanding {
    plan: PlannedRequest,
    pending: PendingControl,
    sent: Instant,
}
type TelemetrySub = iceoryx2::port::subscriber::Subscriber<Ipc, Telemetry, ()>;
type StatusSub = iceoryx2::port::subscriber::Subscriber<Ipc, DaemonStatus, ()>;

/// A safety trip, fault or hold entry of the daemon seen in its status during a run.
#[derive(Debug, Clone, PartialEq)]
pub struct TripEvent {
    /// HAL (simulation) time at which the hold began (`DaemonStatus::hold_since_s`), s.
    pub time_s: f64,
    /// The hold's cause (`HoldCause::as_str`: `attitude_trip`, `controller_error`, …).
    pub cause: String,
    /// The daemon's count of fault hold entries after this one.
    pub hold_entries: u64,
}

/// The runner's side of the daemon's services: control client and telemetry recorder.
struct Link {
    _node: iceoryx2::node::Node<Ipc>,
    client: ControlClientPort,
    telemetry: TelemetrySub,
    status: StatusSub,
    /// Fault holds seen in the daemon's status, in order.
    trips: Vec<TripEvent>,
    /// Hold entries and cause of the last status seen.
    last_hold: (u64, u32),
    samples: Vec<DaemonSample>,
    last_seq: Option<u64>,
    lost: u64,
    outstanding: Vec<Outstanding>,
    /// Scheduled requests applied later than their time (the runner sent them too late).
    late: u64,
}

fn err(what: &str, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("{what}: {e:?}")
}

impl Link {
    fn open(names: &ServiceNames, node_name: &str) -> anyhow::Result<Link> {
        let node = service::create_node(node_name)?;
        let client = service::control(&node, names)?
            .client_builder()
            .create()
            .map_err(|e| err("control client", e))?;
        let telemetry = service::telemetry(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| err("telemetry subscriber", e))?;
        let status = service::daemon_status(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| err("status subscriber", e))?;
        Ok(Link {
            _node: node,
            client,
            telemetry,
            status,
            trips: Vec::new(),
            last_hold: (0, 0),
            samples: Vec::new(),
            last_seq: None,
            lost: 0,
            outstanding: Vec::new(),
            late: 0,
        })
    }

    /// Reads the daemon's status: a new fault hold (more hold entries, or a fault cause that
    /// was not there before) is recorded with its HAL time.
    fn poll_status(&mut self) -> anyhow::Result<()> {
        while let Some(s) = self
            .status
            .receive()
            .map_err(|e| err("status receive", e))?
        {
            let st: &DaemonStatus = s.payload();
            let cause = HoldCause::from_u32(st.hold_cause);
            let (entries, prev_cause) = self.last_hold;
            if cause.is_fault() && (st.hold_entries > entries || st.hold_cause != prev_cause) {
                self.trips.push(TripEvent {
                    time_s: st.hold_since_s,
                    cause: cause.as_str().to_string(),
                    hold_entries: st.hold_entries,
                });
            } else if st.hold_entries > entries {
                // A fault hold began and ended between two status samples (about 10 Hz of wall
                // time): its cause is gone; its time is the newest telemetry time, an upper
                // bound.
                self.trips.push(TripEvent {
                    time_s: self.samples.last().map(|x| x.time_s).unwrap_or(0.0),
                    cause: "unknown (hold ended before the status was read)".into(),
                    hold_entries: st.hold_entries,
                });
            }
            self.last_hold = (st.hold_entries, st.hold_cause);
        }
        Ok(())
    }

    /// Drains the telemetry queue (and reads the status); returns the newest HAL time seen, s.
    fn drain(&mut self) -> anyhow::Result<Option<f64>> {
        self.poll_status()?;
        loop {
            match self
                .telemetry
                .receive()
                .map_err(|e| err("telemetry receive", e))?
            {
                Some(s) => {
                    let t: &Telemetry = s.payload();
                    if let Some(prev) = self.last_seq
                        && t.sequence > prev + 1
                    {
                        self.lost += t.sequence - prev - 1;
                    }
                    self.last_seq = Some(t.sequence);
                    self.samples.push(DaemonSample::from(t));
                }
                None => return Ok(self.samples.last().map(|s| s.time_s)),
            }
        }
    }

    /// Sends `req` and waits up to `timeout` for the answer; a refusal is an error with the
    /// daemon's reason.
    fn request(
        &mut self,
        what: &str,
        req: ControlRequest,
        timeout: Duration,
    ) -> Result<String, RunError> {
        let fail = |reason: String| RunError::Control {
            what: what.to_string(),
            reason,
        };
        let pending = self
            .client
            .send_copy(req)
            .map_err(|e| fail(format!("send: {e:?}")))?;
        let t0 = Instant::now();
        loop {
            if let Some(r) = pending
                .receive()
                .map_err(|e| fail(format!("receive: {e:?}")))?
            {
                let r: &ControlResponse = r.payload();
                return if r.ok == 1 {
                    Ok(r.text().to_string())
                } else {
                    Err(fail(format!("refused: {}", r.text())))
                };
            }
            if t0.elapsed() > timeout {
                return Err(fail(format!(
                    "no answer within {:.1} s",
                    timeout.as_secs_f64()
                )));
            }
            self.drain().map_err(RunError::Other)?;
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}

impl Link {
    /// Sends a planned request without waiting; its answer is checked by [`Link::collect`].
    fn send_planned(&mut self, plan: PlannedRequest) -> Result<(), RunError> {
        let pending =
            self.client
                .send_copy(plan.req.at(plan.at_s))
                .map_err(|e| RunError::Control {
                    what: plan.what.clone(),
                    reason: format!("send: {e:?}"),
                })?;
        self.outstanding.push(Outstanding {
            plan,
            pending,
            sent: Instant::now(),
        });
        Ok(())
    }

    /// Checks the answers of sent planned requests: a refusal (unless harmless) or a request
    /// unanswered for `timeout` is an error; one applied after its time counts as late.
    fn collect(&mut self, timeout: Duration) -> Result<(), RunError> {
        let mut i = 0;
        while i < self.outstanding.len() {
            let o = &self.outstanding[i];
            let answer = o.pending.receive().map_err(|e| RunError::Control {
                what: o.plan.what.clone(),
                reason: format!("receive: {e:?}"),
            })?;
            match answer {
                Some(r) => {
                    let r: &ControlResponse = r.payload();
                    if r.ok != 1 && !o.plan.may_refuse {
                        return Err(RunError::Control {
                            what: format!("{} at {:.3} s", o.plan.what, o.plan.at_s),
                            reason: format!("refused: {}", r.text()),
                        });
                    }
                    if r.ok == 1 && r.applied_at_s > o.plan.at_s + 0.5 * PERIOD_S {
                        self.late += 1;
                    }
                    self.outstanding.swap_remove(i);
                }
                None if o.sent.elapsed() > timeout => {
                    return Err(RunError::Control {
                        what: format!("{} at {:.3} s", o.plan.what, o.plan.at_s),
                        reason: format!(
                            "no answer within {:.1} s of wall time",
                            timeout.as_secs_f64()
                        ),
                    });
                }
                None => i += 1,
            }
        }
        Ok(())
    }
}

/// A start/stop request for plugin `name`; a name too long for the message is sent empty, so
/// the daemon refuses it as an unknown plugin (and the run reports that).
fn plugin_req(request: Request) -> ControlRequest {
    request
        .encode()
        .unwrap_or_else(|_| ControlRequest::new(request.kind()))
}

/// The daemon configuration of a run: `config/experiments/chirond.yaml` with `{stiffness}`,
/// `{attitude}`, `{contact}`, `{heading_hold}` and the RT thread's `{rt_sched}`/`{rt_prio}`
/// (`fifo`/60 with `rt_fifo`, else `other`/0; see [`Setup::rt_fifo`]) filled in.
pub fn daemon_config(repo: &Path, spec: &RunSpec, rt_fifo: bool) -> anyhow::Result<String> {
    let path = repo.join("config/experiments/chirond.yaml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", path.display()))?;
    let (stiffness, attitude) = match spec.controller {
        Controller::Rigid => (Stiffness::Low, false),
        Controller::Impedance {
            stiffness,
            attitude,
        } => (
            stiffness,
            attitude.is_some() && spec.attitude_on_at_s.is_none(),
        ),
    };
    Ok(text
        .replace("{stiffness}", stiffness.as_str())
        .replace("{attitude}", if attitude { "1" } else { "0" })
        .replace(
            "{contact}",
            if spec.contact_estimate {
                "true"
            } else {
                "false"
            },
        )
        .replace("{heading_hold}", &format!("{:?}", spec.heading_hold_gain))
        .replace("{rt_sched}", if rt_fifo { "fifo" } else { "other" })
        .replace("{rt_prio}", if rt_fifo { "60" } else { "0" }))
}

/// The scenario folder of a run.
pub fn scenario_dir(repo: &Path, spec: &RunSpec) -> PathBuf {
    match spec.scenario_dir {
        ScenarioDir::Sim => repo.join("config/scenarios"),
        ScenarioDir::Experiments => repo.join("config/experiments/scenarios"),
    }
}

/// Checks that the simulator accepts a run's scenario (`chiron-sim-hal --check`); the error
/// carries the simulator's own message.
pub fn check_scenario(setup: &Setup, spec: &RunSpec) -> anyhow::Result<()> {
    let out = Command::new(&setup.sim_hal)
        .args([
            "--check",
            "--scenario",
            &spec.scenario,
            "--seed",
            &setup.seed.to_string(),
        ])
        .arg("--scenarios-dir")
        .arg(scenario_dir(&setup.repo, spec))
        .current_dir(&setup.repo)
        .output()
        .map_err(|e| anyhow::anyhow!("cannot start {}: {e}", setup.sim_hal.display()))?;
    if !out.status.success() {
        anyhow::bail!(
            "run '{}': chiron-sim-hal rejects scenario '{}': {}",
            spec.config,
            spec.scenario,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

/// Runs one run, writing its files into `dir`; `progress` gets the simulation time (s) since
/// the run started. On error the partial record (what was recorded until then) comes back with
/// the error.
pub fn run_one(
    setup: &Setup,
    spec: &RunSpec,
    dir: &Path,
    progress: &mut dyn FnMut(f64),
) -> (RunRecord, Option<RunError>) {
    let mut rec = RunRecord {
        spec: spec.clone(),
        seed: setup.seed,
        t_ctrl_s: spec.settle_s,
        sim: SimTrace::default(),
        daemon: Vec::new(),
        telemetry_lost: 0,
        late_requests: 0,
        trips: Vec::new(),
        complete: false,
    };
    let sim_csv = dir.join("sim.csv");
    let result = drive(setup, spec, dir, &sim_csv, &mut rec, progress);
    // The simulator has exited (or was stopped) by now: its CSV is complete up to that point.
    match SimTrace::load(&sim_csv) {
        Ok(t) => rec.sim = t,
        Err(e) if result.is_ok() => return (rec, Some(RunError::Other(e))),
        Err(_) => {}
    }
    let _ = crate::record::write_daemon_csv(&dir.join("daemon.csv"), &rec.daemon);
    match result {
        Ok(()) => {
            rec.complete = true;
            (rec, None)
        }
        Err(e) => (rec, Some(e)),
    }
}

fn drive(
    setup: &Setup,
    spec: &RunSpec,
    dir: &Path,
    sim_csv: &Path,
    rec: &mut RunRecord,
    progress: &mut dyn FnMut(f64),
) -> Result<(), RunError> {
    let prefix = format!(
        "chiron_exp_{}_{}",
        std::process::id(),
        chiron_ipc_types::random_id() % 1_000_000_000
    );
    let names = ServiceNames::new(&prefix);
    let cfg_path = dir.join("chirond.yaml");
    let cfg = daemon_config(&setup.repo, spec, setup.rt_fifo)?;
    std::fs::write(&cfg_path, cfg)
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", cfg_path.display()))?;

    let mut d = Command::new(&setup.chirond);
    d.arg("--config")
        .arg(&cfg_path)
        .arg("--service-prefix")
        .arg(&prefix)
        .current_dir(&setup.repo);
    let mut daemon = Proc::spawn(d, &dir.join("chirond.log"), &dir.join("chirond.stdout"))?;
    let mut link = Link::open(&names, &format!("exp_{}", std::process::id()))?;

    // Wait for the daemon's control service.
    let t0 = Instant::now();
    loop {
        if let Some(status) = daemon.exited() {
            return Err(RunError::DaemonDied {
                status,
                time_s: 0.0,
                log: daemon.log_tail(),
            });
        }
        match link.request(
            "STATUS",
            ControlRequest::status(),
            Duration::from_millis(300),
        ) {
            Ok(_) => break,
            Err(e) if t0.elapsed() > Duration::from_secs(20) => {
                return Err(RunError::Other(anyhow::anyhow!(
                    "chirond did not answer the control service within 20 s: {e}"
                )));
            }
            Err(_) => {}
        }
    }

    let total_s = spec.settle_s + spec.duration_s;
    let max_cycles = ((total_s + 0.5) / PERIOD_S).ceil() as u64;
    let mut s = Command::new(&setup.sim_hal);
    s.args([
        "--scenario",
        &spec.scenario,
        "--seed",
        &setup.seed.to_string(),
        "--max-cycles",
        &max_cycles.to_string(),
    ])
    .arg("--scenarios-dir")
    .arg(scenario_dir(&setup.repo, spec))
    .arg("--telemetry")
    .arg(sim_csv)
    .arg("--service-prefix")
    .arg(&prefix)
    .current_dir(&setup.repo);
    if setup.lockstep {
        s.args(["--lockstep", "--lockstep-timeout", "0.5"]);
    }
    let mut sim = Proc::spawn(s, &dir.join("sim-hal.log"), &dir.join("sim-hal.stdout"))?;

    let result = control_loop(setup, spec, &mut link, &mut daemon, &mut sim, rec, progress);
    let result = blame_daemon_death(result, &mut daemon, &link);
    let _ = link.request(
        "SET_DRIVE",
        ControlRequest::drive(0.0, 0.0, 0.0),
        Duration::from_millis(300),
    );
    sim.stop(Duration::from_secs(5));
    let _ = link.drain();
    daemon.stop(Duration::from_secs(5));
    rec.daemon = std::mem::take(&mut link.samples);
    rec.telemetry_lost = link.lost;
    rec.late_requests = link.late;
    rec.trips = std::mem::take(&mut link.trips);
    let _ = crate::record::write_trips_csv(&dir.join("trips.csv"), &rec.trips);
    result
}

/// `r`, the result of [`control_loop`], but a failure while `chirond` is gone is reported as
/// its death (a request to a dead daemon times out before the loop sees the exit): waits up to
/// 0.5 s for the daemon to exit.
fn blame_daemon_death(
    r: Result<(), RunError>,
    daemon: &mut Proc,
    link: &Link,
) -> Result<(), RunError> {
    if let Err(e) = &r
        && !matches!(e, RunError::DaemonDied { .. })
    {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(500) {
            if let Some(status) = daemon.exited() {
                let time_s = link.samples.last().map(|x| x.time_s).unwrap_or(0.0);
                return Err(RunError::DaemonDied {
                    status,
                    time_s,
                    log: format!("{}\n(while: {e})", daemon.log_tail()),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    r
}

fn control_loop(
    setup: &Setup,
    spec: &RunSpec,
    link: &mut Link,
    daemon: &mut Proc,
    sim: &mut Proc,
    rec: &mut RunRecord,
    progress: &mut dyn FnMut(f64),
) -> Result<(), RunError> {
    let mut now = 0.0f64;
    let mut last_new = Instant::now();
    let mut fell_at: Option<f64> = None;
    // Every request of the run, at its simulation time: sent ahead, applied by the daemon at
    // exactly that time, so two runs with the same seed command the same thing on the same
    // cycle.
    let plan = run_plan(&setup.repo, spec)?;
    let mut next = 0usize;
    rec.t_ctrl_s = spec.settle_s;
    let end = spec.settle_s + spec.duration_s;
    loop {
        if let Some(status) = daemon.exited() {
            return Err(RunError::DaemonDied {
                status,
                time_s: now,
                log: daemon.log_tail(),
            });
        }
        if let Some(t) = link.drain()? {
            if t > now {
                last_new = Instant::now();
            }
            now = now.max(t);
        }
        if let Some(status) = sim.exited() {
            if now + 0.1 >= end {
                return Ok(());
            }
            return Err(RunError::SimDied {
                status,
                time_s: now,
                log: sim.log_tail(),
            });
        }
        if last_new.elapsed() > Duration::from_secs(20) {
            return Err(RunError::Other(anyhow::anyhow!(
                "no telemetry from chirond for 20 s (last simulation time {now:.3} s); chirond log:\n{}",
                daemon.log_tail()
            )));
        }
        progress(now);
        if let Some(k) = setup.kill_daemon_at_s
            && now >= k
        {
            daemon.0.kill();
        }
        while next < plan.len()
            && plan[next].at_s <= now + SCHEDULE_LEAD_S
            && link.outstanding.len() < MAX_OUTSTANDING
        {
            link.send_planned(plan[next].clone())?;
            next += 1;
        }
        link.collect(Duration::from_secs(20))?;
        if now >= spec.settle_s {
            // A fault hold: the daemon holds the robot from here on; a second of the hold is
            // recorded (does it stand?), then the run ends (the analysis stops at the trip).
            if let Some(first) = link.trips.iter().find(|t| t.time_s >= spec.settle_s)
                && now >= first.time_s + TRIP_RECORD_S
            {
                return Ok(());
            }
            // Tilted beyond the limit (a fall): as after a trip, a second more is recorded
            // (does the robot come back or go over?), then nothing more is learnt.
            if fell_at.is_none()
                && let Some(last) = link.samples.last()
                && (last.roll_pitch[0].abs() > spec.fall_limit_rad
                    || last.roll_pitch[1].abs() > spec.fall_limit_rad)
            {
                fell_at = Some(last.time_s);
            }
            if fell_at.is_some_and(|t| now >= t + TRIP_RECORD_S) {
                return Ok(());
            }
            if now >= end {
                return Ok(());
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Every control request of a run with its simulation time, in time order (equal times in
/// the order they must apply): the controller's start and gains at the end of homing, the
/// reference step, the attitude switch and the drive ramp's velocity updates.
/// The stiffness tables are read from the controller files under `repo`.
pub fn run_plan(repo: &Path, spec: &RunSpec) -> anyhow::Result<Vec<PlannedRequest>> {
    let t_ctrl = spec.settle_s;
    let mut plan: Vec<PlannedRequest> = controller_requests(repo, spec)?
        .into_iter()
        .map(|(what, req, may_refuse)| PlannedRequest {
            what,
            at_s: t_ctrl,
            req,
            may_refuse,
        })
        .collect();
    if let Some(st) = &spec.step {
        plan.push(PlannedRequest {
            what: "SET_REFERENCE_OFFSET".into(),
            at_s: t_ctrl + st.at_s,
            // A true step (§4.1): the reference jumps, not through the reference filter.
            req: ControlRequest::reference_offset(st.leg as usize, st.offset_m, true),
            may_refuse: false,
        });
    }
    if let Some(on) = spec.attitude_on_at_s {
        plan.push(PlannedRequest {
            what: "SET_ATTITUDE_ENABLED".into(),
            at_s: t_ctrl + on,
            req: ControlRequest::attitude_enabled(true),
            may_refuse: false,
        });
    }
    if let Some(dr) = &spec.drive {
        let updates = (spec.duration_s / DRIVE_UPDATE_S).floor() as usize;
        for k in 0..=updates {
            let tc = k as f64 * DRIVE_UPDATE_S;
            let v = if tc < dr.start_s {
                0.0
            } else {
                dr.speed_m_s * ((tc - dr.start_s) / dr.ramp_s).min(1.0)
            };
            plan.push(PlannedRequest {
                what: format!("SET_DRIVE {v:.3} m/s"),
                // At tc = 0 this follows the controller's start: equal times keep plan order.
                at_s: t_ctrl + tc,
                req: ControlRequest::drive(v, 0.0, 0.0),
                may_refuse: false,
            });
        }
    }
    // Stable: requests of equal time keep the order above.
    plan.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    Ok(plan)
}

/// The requests that start a run's controller: stop homing, start the plugin, set the
/// stiffness and damping of Tables 4.1–4.3 (from the set's controller file under `repo`) on
/// every leg and the attitude gains and switch.
fn controller_requests(
    repo: &Path,
    spec: &RunSpec,
) -> anyhow::Result<Vec<(String, ControlRequest, bool)>> {
    let mut out = vec![(
        "STOP_PLUGIN homing".to_string(),
        plugin_req(Request::StopPlugin {
            name: "homing".into(),
        }),
        // Homing may have stopped by itself.
        true,
    )];
    let plugin = spec.controller.plugin();
    out.push((
        format!("START_PLUGIN {plugin}"),
        plugin_req(Request::StartPlugin {
            name: plugin.into(),
        }),
        false,
    ));
    if let Controller::Impedance {
        stiffness,
        attitude,
    } = spec.controller
    {
        for (leg, g) in stiffness.gains(repo)?.into_iter().enumerate() {
            out.push((
                format!("SET_STIFFNESS leg {leg}"),
                ControlRequest::stiffness(leg, g.stiffness),
                false,
            ));
            out.push((
                format!("SET_DAMPING leg {leg}"),
                ControlRequest::damping(leg, g.damping),
                false,
            ));
        }
        let on = match attitude {
            Some(g) => {
                out.push((
                    "SET_ATTITUDE_GAINS".to_string(),
                    {
                        let axis = AxisGains {
                            kp: g.kp,
                            zeta: g.zeta,
                        };
                        ControlRequest::attitude_gains(axis, axis)
                    },
                    false,
                ));
                spec.attitude_on_at_s.is_none()
            }
            None => false,
        };
        out.push((
            "SET_ATTITUDE_ENABLED".to_string(),
            ControlRequest::attitude_enabled(on),
            false,
        ));
    }
    Ok(out)
}
