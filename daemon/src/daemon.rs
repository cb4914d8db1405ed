//! `chirond run`: builds the robot and plugins from the configuration, starts the RT thread,
//! and runs the non-RT duties on the main thread — timing histograms, status publishing,
//! systemd notification, signal handling, event logging.

use crate::config::{DaemonConfig, Sched};
use crate::control_service::ControlServer;
use crate::notify::Notifier;
use crate::plugin::PluginState;
use crate::plugins::{self, BuildContext};
use crate::ports::{NrtPorts, RtPorts};
use crate::robot::{MapError, RobotDescription};
use crate::rt_loop::{LoopConfig, PluginSlot, RtChannelEnds, RtChannels, RtLoop};
use crate::safety::SafetySettings;
use crate::shared::Shared;
use crate::stats::TimingHistograms;
use anyhow::Context;
use chiron_ipc_types::{
    DaemonStatus, HalMode, HoldCause, LoopState, MAX_PLUGINS, PluginStatus, ServiceNames, Zeroed,
    encode_name, random_id,
};
use chiron_rt::clock::monotonic_ns;
use chiron_rt::thread::{self as rt, RtRequest};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What a daemon run did (printed as JSON at exit).
#[derive(Debug, Clone)]
pub struct DaemonSummary {
    /// The last status the daemon published: its commander id and its counters (cycles,
    /// deadline misses, skipped and rejected states, HAL-lost events, HAL epochs seen).
    pub status: DaemonStatus,
    /// Timing histograms (JSON).
    pub histograms_json: String,
}

impl DaemonSummary {
    /// One-line JSON.
    pub fn to_json(&self) -> String {
        let st = &self.status;
        format!(
            "{{\"event\":\"daemon_exit\",\"commander_id\":{},\"cycles\":{},\"deadline_misses\":{},\"skipped_states\":{},\"rejected_states\":{},\"hal_lost_events\":{},\"hal_epochs_seen\":{},\"timing\":{}}}",
            st.commander_id,
            st.cycles,
            st.deadline_misses,
            st.skipped_states,
            st.rejected_states,
            st.hal_lost_events,
            st.hal_epochs_seen,
            self.histograms_json
        )
    }
}

/// The folder relative paths in the configuration are taken from.
fn config_dir(cfg: &DaemonConfig) -> &std::path::Path {
    std::path::Path::new(&cfg.source)
        .parent()
        .unwrap_or(std::path::Path::new("."))
}

/// Builds the configured plugins (allocation happens here, before the RT loop starts).
pub fn build_plugins(
    cfg: &DaemonConfig,
    robot: &RobotDescription,
) -> Result<Vec<PluginSlot>, crate::config::ConfigError> {
    let mut slots = Vec::new();
    if cfg.plugins.len() > MAX_PLUGINS {
        return Err(cfg.error(
            "plugins",
            format!("at most {MAX_PLUGINS} plugins, got {}", cfg.plugins.len()),
        ));
    }
    for (name, pc) in &cfg.plugins {
        let Some(build) = plugins::constructor(&pc.kind) else {
            return Err(cfg.error(
                &format!("plugins.{name}.type"),
                format!(
                    "unknown plugin type '{}' (known: {})",
                    pc.kind,
                    plugins::known_kinds()
                ),
            ));
        };
        let plugin = build(&BuildContext {
            robot,
            params: &pc.params,
            config_dir: config_dir(cfg),
        })
        .map_err(|m| cfg.error(&format!("plugins.{name}.params"), m))?;
        if encode_name::<{ chiron_ipc_types::PLUGIN_NAME_LEN }>(name).is_none() {
            return Err(cfg.error(
                &format!("plugins.{name}"),
                "plugin name too long (24 bytes at most)",
            ));
        }
        slots.push(PluginSlot {
            name: name.clone(),
            plugin,
            state: PluginState::Stopped,
            want_running: pc.autostart,
            autostart: pc.autostart,
        });
    }
    Ok(slots)
}

/// The hold and torque-rate settings of `cfg`, resolved per model joint; an override naming a
/// joint the model lacks is an error naming it.
pub fn safety_settings(
    cfg: &DaemonConfig,
    robot: &RobotDescription,
) -> Result<SafetySettings, crate::config::ConfigError> {
    let sf = &cfg.safety;
    let mut s = SafetySettings::defaults();
    s.torque_rate = [sf.torque_rate; chiron_ipc_types::MAX_JOINTS];
    for (name, rate) in &sf.torque_rate_joints {
        match robot.index_of(name) {
            Some(m) if m < s.torque_rate.len() => s.torque_rate[m] = *rate,
            _ => {
                return Err(cfg.error(
                    &format!("safety.torque_rate_joints.{name}"),
                    format!("the model has no joint '{name}'"),
                ));
            }
        }
    }
    s.hold_ramp_s = sf.hold_ramp_s;
    s.wheel_deceleration = sf.wheel_deceleration;
    s.weight_support = sf.weight_support;
    s.hold_damping = cfg.watchdog.safe_damping;
    Ok(s)
}

/// Environment variable that enables the test-only fault-injection request.
pub const FAULT_INJECTION_ENV: &str = "CHIRON_FAULT_INJECTION";

/// Runs the daemon until SIGINT/SIGTERM. Errors: bad configuration, robot or ports (e.g. a
/// second commander) — all before the first cycle — and a dead or stalled RT thread (the
/// daemon then stops sending `WATCHDOG=1` and returns the error, so `chirond` exits
/// non-zero and systemd restarts it).
pub fn run(cfg: DaemonConfig, names: ServiceNames) -> anyhow::Result<DaemonSummary> {
    let robot = RobotDescription::load(&cfg)?;
    let safety = safety_settings(&cfg, &robot)?;
    let fault_injection = fault_injection_enabled();
    let plugins = build_plugins(&cfg, &robot)?;
    let plugin_names: Vec<String> = plugins.iter().map(|p| p.name.clone()).collect();
    let plugin_kinds: Vec<(String, String)> = plugins
        .iter()
        .map(|p| (p.name.clone(), p.plugin.kind().to_string()))
        .collect();
    let joint_names = JointNames {
        model: robot.names().map(str::to_string).collect(),
        origin: robot.urdf_origin.clone(),
    };
    warn_about_robot(&robot, safety);
    let signals = Signals::register()?;
    let _cpu_latency = hold_cpu_latency(cfg.watchdog.cpu_dma_latency_us);

    let shared = Arc::new(Shared::default());
    let (channels, rings) = rt_channels();
    let commander_id = random_id();
    let loop_cfg = loop_config(&cfg, commander_id, safety, fault_injection);
    let rt_thread = start_rt_thread(
        rt_request(&cfg),
        &names,
        RtLoopParts {
            robot,
            plugins,
            shared: Arc::clone(&shared),
            channels,
            loop_cfg,
        },
    )?;

    let nrt_ports = NrtPorts::open(&names)?;
    let control = ControlServer::open(&names, plugin_kinds, rings.commands, rings.acks)?;
    tracing::info!(
        commander_id,
        prefix = %names.state.trim_end_matches("/robot/state"),
        plugins = %plugin_names.join(","),
        "chirond started, waiting for a HAL"
    );
    let mut supervisor = Supervisor {
        status: initial_status(commander_id, &plugin_names),
        rt_stall_ns: (cfg.safety.rt_stall_s * 1e9) as u64,
        shared,
        nrt_ports,
        control,
        notifier: Notifier::from_env(),
        watchdog_every: Notifier::watchdog_interval().map(|d| d / 2),
        hist: TimingHistograms::new(),
        timing: rings.timing,
        telemetry: rings.telemetry,
        signals,
        joint_names,
        seen: Seen::new(),
    };
    let nrt_period = Duration::from_secs_f64(cfg.threads.nrt_main.period.clamp(0.001, 0.1));
    if let Some(e) = supervisor.run_until_stopped(&rt_thread, nrt_period) {
        // Not joined: a stalled thread would never return. The process exit ends it.
        anyhow::bail!("{e}");
    }
    Ok(supervisor.finish(rt_thread))
}

/// The PM QoS request `watchdog.cpu_dma_latency_us` (kept until `run` returns; the kernel
/// drops it if the process dies). One that cannot be made is a warning: the loop runs, its
/// cycles start colder.
fn hold_cpu_latency(latency_us: Option<u32>) -> Option<chiron_rt::cpu_latency::CpuLatencyRequest> {
    let us = latency_us?;
    match chiron_rt::cpu_latency::CpuLatencyRequest::hold(us) {
        Ok(r) => {
            tracing::info!(latency_us = us, "CPU wake-up latency request held");
            Some(r)
        }
        Err(e) => {
            tracing::warn!(
                "cannot request a CPU wake-up latency of {us} µs ({e}); idle cores may sleep deeply and cycles start colder"
            );
            None
        }
    }
}

/// Whether the test-only fault-injection request is enabled ([`FAULT_INJECTION_ENV`]`=1`);
/// warns when it is.
fn fault_injection_enabled() -> bool {
    let on = std::env::var(FAULT_INJECTION_ENV).is_ok_and(|v| v == "1");
    if on {
        tracing::warn!("{FAULT_INJECTION_ENV}=1: test-only fault injection enabled");
    }
    on
}

/// Warns about what the robot description lacks: the contact frames of the hold's weight
/// support, joints without `motor_pd` gains.
fn warn_about_robot(robot: &RobotDescription, safety: SafetySettings) {
    if !crate::safety::DaemonHold::new(safety, &robot.gains, &robot.model).has_contacts() {
        tracing::warn!(
            "the model lacks the contact frames {:?}: the daemon hold uses gravity feed-forward only (no weight support)",
            crate::safety::CONTACT_FRAMES
        );
    }
    let missing = robot.joints_without_gains();
    if !missing.is_empty() {
        tracing::warn!(
            "joints without motor_pd gains (homing leaves them damped): {}",
            missing.join(", ")
        );
    }
}

/// The signal flags: SIGINT/SIGTERM (stop), SIGUSR1 (dump the timing histograms).
struct Signals {
    term: Arc<AtomicBool>,
    usr1: Arc<AtomicBool>,
}

impl Signals {
    /// Registers the handlers.
    fn register() -> anyhow::Result<Self> {
        let term = Arc::new(AtomicBool::new(false));
        let usr1 = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&term))?;
        }
        signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&usr1))?;
        Ok(Signals { term, usr1 })
    }
}

/// The lock-free rings between the RT thread (timing, telemetry, acknowledgements out;
/// control commands in) and the non-RT thread, allocated before the RT loop starts.
fn rt_channels() -> (RtChannels, RtChannelEnds) {
    RtChannels::with_capacities(8192, 2048, 512)
}

/// The RT loop's settings from the configuration's `threads.rt_main`, `watchdog` and
/// `safety` sections (also what `chirond replay` runs the recorded loop with).
pub fn loop_config(
    cfg: &DaemonConfig,
    commander_id: u64,
    safety: SafetySettings,
    fault_injection: bool,
) -> LoopConfig {
    LoopConfig {
        period_ns: (cfg.threads.rt_main.period * 1e9) as u64,
        hal_lost_periods: cfg.watchdog.hal_lost_periods,
        lockstep_hal_lost_ns: (cfg.watchdog.lockstep_hal_lost_s * 1e9) as u64,
        wait: cfg.watchdog.wait,
        spin_margin_ns: cfg.watchdog.spin_margin_us as u64 * 1000,
        safe_damping: cfg.watchdog.safe_damping,
        overrun_limit: cfg.watchdog.overrun_limit,
        overrun_window: cfg.watchdog.overrun_window,
        commander_id,
        safety,
        stall_cycles: cfg.safety.stall_cycles,
        fault_injection,
    }
}

/// The RT thread's scheduling (`threads.rt_main`): SCHED_FIFO priority, core, locked and
/// pre-faulted memory.
fn rt_request(cfg: &DaemonConfig) -> RtRequest {
    let rt_cfg = &cfg.threads.rt_main;
    RtRequest {
        fifo_priority: (rt_cfg.sched == Sched::Fifo).then_some(rt_cfg.prio),
        core_id: rt_cfg.core_id,
        lock_memory: true,
        prefault_stack_bytes: 512 * 1024,
    }
}

/// What the RT thread is given to build its loop from.
struct RtLoopParts {
    robot: RobotDescription,
    plugins: Vec<PluginSlot>,
    shared: Arc<Shared>,
    channels: RtChannels,
    loop_cfg: LoopConfig,
}

/// Starts the RT thread (real-time set-up, RT ports, then the loop) and waits until its ports
/// are open; an RT set-up that fell short is a warning, ports that cannot open are the error.
fn start_rt_thread(
    request: RtRequest,
    names: &ServiceNames,
    parts: RtLoopParts,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<Vec<String>, String>>();
    let rt_names = names.clone();
    let rt_thread = std::thread::Builder::new()
        .name("chirond-rt".into())
        .stack_size(2 * 1024 * 1024)
        .spawn(move || {
            let warnings = rt::apply(&request);
            let ports = match RtPorts::open(&rt_names) {
                Ok(p) => p,
                Err(e) => {
                    let _ = ready_tx.send(Err(e.to_string()));
                    return;
                }
            };
            let _ = ready_tx.send(Ok(warnings));
            let RtLoopParts {
                robot,
                plugins,
                shared,
                channels,
                loop_cfg,
            } = parts;
            let mut rt_loop = RtLoop::new(ports, robot, plugins, shared, channels, loop_cfg);
            rt_loop.run();
        })
        .context("cannot start the RT thread")?;
    match ready_rx.recv() {
        Ok(Ok(warnings)) => {
            if !warnings.is_empty() {
                tracing::warn!(
                    "real-time set-up incomplete, running on: {}",
                    warnings.join("; ")
                );
            }
            Ok(rt_thread)
        }
        Ok(Err(e)) => {
            let _ = rt_thread.join();
            anyhow::bail!(e);
        }
        Err(_) => anyhow::bail!("the RT thread ended during start-up"),
    }
}

/// The status message before the first cycle: this daemon's id and its plugins' names.
fn initial_status(commander_id: u64, plugin_names: &[String]) -> DaemonStatus {
    let mut status = DaemonStatus::zeroed();
    status.commander_id = commander_id;
    status.plugin_count = plugin_names.len() as u32;
    for (i, n) in plugin_names.iter().enumerate() {
        status.plugins[i] = PluginStatus {
            name: encode_name(n).unwrap_or([0; 24]),
            state: 0,
            reserved: 0,
        };
    }
    status
}

/// The model's joint names and where the model came from, to name joints in a mismatch.
struct JointNames {
    model: Vec<String>,
    origin: String,
}

/// What the non-RT thread saw last, so that each change is logged (or notified) once.
struct Seen {
    ready_sent: bool,
    last_watchdog: u64,
    last_status: u64,
    last_state: LoopState,
    last_epoch: u64,
    last_lost: u64,
    last_map_error: u64,
    last_iteration: u64,
    last_cause: u32,
}

impl Seen {
    /// Nothing seen yet; the clocks start now.
    fn new() -> Self {
        let now = monotonic_ns();
        Seen {
            ready_sent: false,
            last_watchdog: now,
            last_status: 0,
            last_state: LoopState::WaitingForHal,
            last_epoch: 0,
            last_lost: 0,
            last_map_error: 0,
            last_iteration: now,
            last_cause: 0,
        }
    }
}

/// The non-RT thread's duties: it watches the RT thread, forwards timing and telemetry,
/// serves the control service, notifies systemd, logs the RT loop's events and publishes
/// the daemon status.
struct Supervisor {
    shared: Arc<Shared>,
    nrt_ports: NrtPorts,
    control: ControlServer,
    notifier: Notifier,
    watchdog_every: Option<Duration>,
    hist: TimingHistograms,
    status: DaemonStatus,
    timing: rtrb::Consumer<crate::stats::CycleTiming>,
    telemetry: rtrb::Consumer<chiron_ipc_types::Telemetry>,
    signals: Signals,
    joint_names: JointNames,
    rt_stall_ns: u64,
    seen: Seen,
}

impl Supervisor {
    /// Runs the duties every `period` until a stop signal (`None`) or a fatal RT-thread fault
    /// (its description).
    fn run_until_stopped(
        &mut self,
        rt_thread: &std::thread::JoinHandle<()>,
        period: Duration,
    ) -> Option<String> {
        loop {
            if self.signals.term.load(Ordering::Relaxed) {
                self.shared.stop.store(true, Ordering::Relaxed);
                return None;
            }
            let now = monotonic_ns();
            if let Some(e) = self.rt_thread_fault(rt_thread, now) {
                self.enter_fault(&e, now);
                return Some(e);
            }
            self.drain_rings();
            self.read_hal_status();
            self.control.poll(&self.shared, &self.hist);
            let cycles = self.shared.cycles.load(Ordering::Relaxed);
            let state = self.shared.loop_state();
            let epoch = self.shared.hal_epoch.load(Ordering::Relaxed);
            self.notify_ready_and_watchdog(cycles, now);
            self.log_new_epoch(epoch);
            self.log_hal_lost();
            self.log_joint_mismatch();
            self.log_hold_cause();
            if state != self.seen.last_state {
                let _ = self.notifier.notify(&format!("STATUS={}", state.as_str()));
                self.seen.last_state = state;
            }
            if self.signals.usr1.swap(false, Ordering::Relaxed) {
                tracing::info!("timing histograms:\n{}", self.hist.dump());
            }
            if now - self.seen.last_status >= 100_000_000 {
                self.seen.last_status = now;
                self.publish_status(now);
            }
            std::thread::sleep(period);
        }
    }

    /// The RT thread is watched: ended (a panic) or silent past `safety.rt_stall_s` is fatal.
    /// A gap in this thread's own iterations (the whole process was stopped) defers the check.
    fn rt_thread_fault(
        &mut self,
        rt_thread: &std::thread::JoinHandle<()>,
        now: u64,
    ) -> Option<String> {
        let own_gap = now.saturating_sub(self.seen.last_iteration);
        self.seen.last_iteration = now;
        let heartbeat_age = now.saturating_sub(self.shared.heartbeat_ns.load(Ordering::Relaxed));
        if rt_thread.is_finished() {
            Some("the RT thread ended (panicked)".to_string())
        } else if own_gap < self.rt_stall_ns / 4 && heartbeat_age > self.rt_stall_ns {
            Some(format!(
                "the RT thread stopped cycling ({:.0} ms without a heartbeat)",
                heartbeat_age as f64 * 1e-6
            ))
        } else {
            None
        }
    }

    /// The fatal fault `e`: the loop state and status say so, systemd is told, and no more
    /// `WATCHDOG=1` is sent.
    fn enter_fault(&mut self, e: &str, now: u64) {
        self.shared.rt_dead.store(true, Ordering::Relaxed);
        self.shared.set_loop_state(LoopState::Fault);
        tracing::error!(
            "{e}: fault; no more WATCHDOG=1, exiting non-zero (the HAL holds the robot)"
        );
        let _ = self.notifier.notify(&format!("STATUS=fault: {e}"));
        self.publish_status(now);
    }

    /// Timing samples into the histograms; telemetry onto its service.
    fn drain_rings(&mut self) {
        while let Ok(t) = self.timing.pop() {
            self.hist.record(&t);
        }
        while let Ok(t) = self.telemetry.pop() {
            if let Ok(sample) = self.nrt_ports.telemetry.loan_uninit() {
                let _ = sample.write_payload(t).send();
            }
        }
    }

    /// `READY=1` after the first answered cycle; `WATCHDOG=1` at half systemd's interval
    /// while the RT heartbeat is younger than 0.5 s.
    fn notify_ready_and_watchdog(&mut self, cycles: u64, now: u64) {
        if !self.seen.ready_sent && cycles > 0 {
            self.seen.ready_sent = true;
            let _ = self.notifier.notify("READY=1\nSTATUS=running");
            tracing::info!("first cycle answered; READY");
        }
        let healthy =
            now.saturating_sub(self.shared.heartbeat_ns.load(Ordering::Relaxed)) < 500_000_000;
        if let Some(every) = self.watchdog_every
            && healthy
            && now - self.seen.last_watchdog >= every.as_nanos() as u64
        {
            let _ = self.notifier.notify("WATCHDOG=1");
            self.seen.last_watchdog = now;
        }
    }

    /// Logs a new HAL epoch (the plugins were re-initialised).
    fn log_new_epoch(&mut self, epoch: u64) {
        if epoch != self.seen.last_epoch && epoch != 0 {
            tracing::info!(
                hal_epoch = format!("{epoch:016x}"),
                "new HAL epoch: plugins re-initialised"
            );
            self.seen.last_epoch = epoch;
        }
    }

    /// Logs a HAL-lost declaration with the silence that caused it.
    fn log_hal_lost(&mut self) {
        let lost = self.shared.hal_lost_events.load(Ordering::Relaxed);
        if lost != self.seen.last_lost {
            let silence = self.shared.last_hal_silence_ns.load(Ordering::Relaxed) as f64 * 1e-6;
            tracing::warn!(
                silence_ms = format!("{silence:.2}"),
                "HAL lost: plugins stopped, waiting for a HAL"
            );
            self.seen.last_lost = lost;
        }
    }

    /// Keeps the HAL's last status message for `chironctl status`.
    fn read_hal_status(&mut self) {
        while let Ok(Some(sample)) = self.nrt_ports.hal_status.receive() {
            self.shared.hal_report.store(sample.payload());
        }
    }

    /// Logs a new joint-map error, naming the joint (the HAL's from its joint list, or the
    /// model's).
    fn log_joint_mismatch(&mut self) {
        let map_error = self.shared.map_error.load(Ordering::Relaxed);
        if let Some(error) = (map_error != self.seen.last_map_error)
            .then(|| MapError::from_code(map_error))
            .flatten()
        {
            let mut list = None;
            while let Ok(Some(sample)) = self.nrt_ports.joints.receive() {
                list = Some(*sample.payload());
            }
            let what = describe_mismatch(error, list.as_ref(), &self.joint_names);
            tracing::error!(
                "joint mismatch: {what}; answering with safe commands until a matching HAL appears"
            );
        }
        self.seen.last_map_error = map_error;
    }

    /// Logs entering a fault hold (with the joint, for a joint cause) and leaving it.
    fn log_hold_cause(&mut self) {
        let cause = self.shared.hold_cause.load(Ordering::Relaxed);
        if cause != self.seen.last_cause {
            let c = HoldCause::from_u32(cause);
            if c.is_fault() {
                let joint = self.shared.hold_joint.load(Ordering::Relaxed) as usize;
                let joint = if c == HoldCause::JointFault || c == HoldCause::JointStale {
                    format!(" (HAL joint #{joint})")
                } else {
                    String::new()
                };
                tracing::warn!(
                    "daemon hold: {}{joint}; every plugin stopped, the robot held at its posture until `chironctl start` or `chironctl reset`",
                    c.as_str()
                );
            } else if HoldCause::from_u32(self.seen.last_cause).is_fault() {
                tracing::info!("daemon hold left ({})", c.as_str());
            }
            self.seen.last_cause = cause;
        }
    }

    /// Publishes the daemon status as of `now`.
    fn publish_status(&mut self, now: u64) {
        fill_status(&mut self.status, &self.shared, &self.hist, now);
        if let Ok(sample) = self.nrt_ports.status.loan_uninit() {
            let _ = sample.write_payload(self.status).send();
        }
    }

    /// After a stop signal: tells systemd, joins the RT thread, publishes the last status and
    /// returns the run's summary.
    fn finish(mut self, rt_thread: std::thread::JoinHandle<()>) -> DaemonSummary {
        let _ = self.notifier.notify("STOPPING=1");
        let _ = rt_thread.join();
        while let Ok(t) = self.timing.pop() {
            self.hist.record(&t);
        }
        self.publish_status(monotonic_ns());
        let [w, c, s] = self.hist.summary();
        let summary = DaemonSummary {
            status: self.status,
            histograms_json: format!(
                "{{\"wake\":{},\"compute\":{},\"state_to_command\":{}}}",
                w.to_json(),
                c.to_json(),
                s.to_json()
            ),
        };
        tracing::info!("timing histograms:\n{}", self.hist.dump());
        summary
    }
}

/// A joint-map error in words: the HAL joint the model lacks (named from the HAL's joint
/// list when it has arrived), or the model joint the HAL does not publish.
fn describe_mismatch(
    error: MapError,
    list: Option<&chiron_ipc_types::JointList>,
    names: &JointNames,
) -> String {
    let origin = &names.origin;
    match error {
        MapError::UnknownHalJoint(idx) => {
            let name = list
                .and_then(|l| l.joints().get(idx).map(|j| j.name().to_string()))
                .unwrap_or_else(|| format!("#{idx}"));
            format!("the HAL publishes joint '{name}', which the model ({origin}) does not have")
        }
        MapError::MissingJoint(idx) => {
            let name = names
                .model
                .get(idx)
                .cloned()
                .unwrap_or_else(|| format!("#{idx}"));
            format!("the model ({origin}) has joint '{name}', which the HAL does not publish")
        }
    }
}

fn fill_status(status: &mut DaemonStatus, shared: &Shared, hist: &TimingHistograms, now: u64) {
    status.stamp_ns = now;
    status.hal_epoch = shared.hal_epoch.load(Ordering::Relaxed);
    status.loop_state = shared.loop_state() as u32;
    status.hal_mode = HalMode::from_u32(shared.hal_mode.load(Ordering::Relaxed)) as u32;
    status.cycles = shared.cycles.load(Ordering::Relaxed);
    status.deadline_misses = shared.deadline_misses.load(Ordering::Relaxed);
    status.skipped_states = shared.skipped_states.load(Ordering::Relaxed);
    status.rejected_states = shared.rejected_states.load(Ordering::Relaxed);
    status.hal_lost_events = shared.hal_lost_events.load(Ordering::Relaxed);
    status.hal_epochs_seen = shared.hal_epochs_seen.load(Ordering::Relaxed);
    status.hold_cause = shared.hold_cause.load(Ordering::Relaxed);
    status.hold_joint = shared.hold_joint.load(Ordering::Relaxed);
    status.hold_entries = shared.hold_entries.load(Ordering::Relaxed);
    status.hold_since_s = f64::from_bits(shared.hold_since_s.load(Ordering::Relaxed));
    let [w, c, s] = hist.summary();
    status.wake_us = [w.p50, w.p99, w.max];
    status.compute_us = [c.p50, c.p99, c.max];
    status.state_to_command_us = [s.p50, s.p99, s.max];
    for i in 0..status.plugin_count as usize {
        status.plugins[i].state = shared.plugin_states[i].load(Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plugins::impedance::{ImpedanceControl, ImpedanceParams};
    use crate::plugins::parse_params;

    fn impedance_cfg(params: &str) -> DaemonConfig {
        DaemonConfig::parse(
            &format!(
                "plugins:\n  impedance_control: {{type: impedance_control, params: {params}}}\n"
            ),
            "t.yaml",
        )
        .unwrap()
    }

    #[test]
    fn loop_config_converts_the_configured_units() {
        let cfg = DaemonConfig::parse(
            "threads:\n  rt_main: {sched: fifo, prio: 70, period: 0.004}\nwatchdog:\n  spin_margin_us: 120\n  lockstep_hal_lost_s: 0.25\n",
            "t.yaml",
        )
        .unwrap();
        let lc = loop_config(&cfg, 7, SafetySettings::defaults(), true);
        assert_eq!(lc.period_ns, 4_000_000);
        assert_eq!(lc.spin_margin_ns, 120_000);
        assert_eq!(lc.lockstep_hal_lost_ns, 250_000_000);
        assert_eq!((lc.commander_id, lc.fault_injection), (7, true));
        let rq = rt_request(&cfg);
        assert_eq!(rq.fifo_priority, Some(70));
        assert_eq!(rq.core_id, None, "an rt_main without core_id is not pinned");
    }

    #[test]
    fn a_joint_mismatch_names_the_joint_and_the_model() {
        let names = JointNames {
            model: vec!["hip_yaw_1".into(), "knee_pitch_1".into()],
            origin: "robot.urdf".into(),
        };
        assert_eq!(
            describe_mismatch(MapError::MissingJoint(1), None, &names),
            "the model (robot.urdf) has joint 'knee_pitch_1', which the HAL does not publish"
        );
        assert_eq!(
            describe_mismatch(MapError::UnknownHalJoint(3), None, &names),
            "the HAL publishes joint '#3', which the model (robot.urdf) does not have"
        );
    }

    #[test]
    fn contact_estimate_enable_is_parsed_and_defaults_to_on() {
        let cfg = impedance_cfg("{stiffness: low}");
        let robot = RobotDescription::load(&cfg).unwrap();
        for (text, want) in [
            ("{stiffness: low}", true),
            ("{stiffness: low, contact_estimate_enable: true}", true),
            ("{stiffness: low, contact_estimate_enable: false}", false),
        ] {
            let cfg = impedance_cfg(text);
            assert_eq!(build_plugins(&cfg, &robot).unwrap().len(), 1, "{text}");
            let params: ImpedanceParams =
                parse_params(&cfg.plugins["impedance_control"].params).unwrap();
            let sc = params.load(config_dir(&cfg)).unwrap();
            let p = ImpedanceControl::from_params(&robot.model, &sc, &params).unwrap();
            assert_eq!(p.controller().contact_estimate_enabled(), want, "{text}");
        }
    }

    #[test]
    fn heading_hold_gain_overrides_the_suspension_file_and_is_checked() {
        let cfg = impedance_cfg("{stiffness: low}");
        let robot = RobotDescription::load(&cfg).unwrap();
        let gain = |text: &str| {
            let cfg = impedance_cfg(text);
            let params: ImpedanceParams =
                parse_params(&cfg.plugins["impedance_control"].params).unwrap();
            params
                .load(config_dir(&cfg))
                .map(|sc| sc.file.omnisteering.heading_hold_gain)
        };
        assert_eq!(gain("{stiffness: low}"), Ok(0.0), "off by default");
        assert_eq!(gain("{stiffness: low, heading_hold_gain: 2.0}"), Ok(2.0));
        for bad in ["-1.0", ".nan", ".inf"] {
            let e = gain(&format!("{{heading_hold_gain: {bad}}}")).unwrap_err();
            assert!(e.contains("heading_hold_gain"), "{bad}: {e}");
        }
        // The rigid baseline's plugin reads the same parameter.
        let cfg = DaemonConfig::parse(
            "plugins:\n  omnisteering: {type: omnisteering, params: {heading_hold_gain: -3}}\n",
            "t.yaml",
        )
        .unwrap();
        let e = build_plugins(&cfg, &robot).err().unwrap().to_string();
        assert!(
            e.contains("plugins.omnisteering.params") && e.contains("heading_hold_gain"),
            "{e}"
        );
    }

    #[test]
    fn bad_contact_estimate_enable_is_refused_with_the_field_named() {
        let cfg = impedance_cfg("{stiffness: low}");
        let robot = RobotDescription::load(&cfg).unwrap();
        for bad in ["yes", "2", "'false'", "[true]"] {
            let cfg = impedance_cfg(&format!("{{contact_estimate_enable: {bad}}}"));
            let e = match build_plugins(&cfg, &robot) {
                Ok(_) => panic!("{bad} accepted"),
                Err(e) => e.to_string(),
            };
            assert!(
                e.contains("plugins.impedance_control.params")
                    && e.contains("contact_estimate_enable")
                    && e.contains("boolean"),
                "{bad}: {e}"
            );
        }
    }
}
