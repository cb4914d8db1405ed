//! `chirond run`: builds the robot and plugins from the configuration, starts the RT thread,
//! and runs the non-RT duties on the main thread — timing histograms, status publishing,
//! systemd notification, signal handling, event logging.

use crate::config::{DaemonConfig, Sched};
use crate::control::ControlServer;
use crate::notify::Notifier;
use crate::plugin::PluginState;
use crate::plugins::{self, BuildContext};
use crate::ports::{NrtPorts, RtPorts};
use crate::robot::{MapError, RobotDescription};
use crate::rt_loop::{LoopConfig, PluginSlot, RtChannels, RtLoop};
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
    /// This daemon's commander id.
    pub commander_id: u64,
    /// Commands published.
    pub cycles: u64,
    /// Deadline misses (late commands + unanswered states).
    pub deadline_misses: u64,
    /// States skipped.
    pub skipped_states: u64,
    /// NaN/inf states rejected.
    pub rejected_states: u64,
    /// HAL-lost declarations.
    pub hal_lost_events: u64,
    /// HAL epochs served.
    pub hal_epochs_seen: u64,
    /// Timing histograms.
    pub histograms_json: String,
}

impl DaemonSummary {
    /// One-line JSON.
    pub fn to_json(&self) -> String {
        format!(
            "{{\"event\":\"daemon_exit\",\"commander_id\":{},\"cycles\":{},\"deadline_misses\":{},\"skipped_states\":{},\"rejected_states\":{},\"hal_lost_events\":{},\"hal_epochs_seen\":{},\"timing\":{}}}",
            self.commander_id,
            self.cycles,
            self.deadline_misses,
            self.skipped_states,
            self.rejected_states,
            self.hal_lost_events,
            self.hal_epochs_seen,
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
    let fault_injection = std::env::var(FAULT_INJECTION_ENV).is_ok_and(|v| v == "1");
    if fault_injection {
        tracing::warn!("{FAULT_INJECTION_ENV}=1: test-only fault injection enabled");
    }
    let plugins = build_plugins(&cfg, &robot)?;
    let plugin_names: Vec<String> = plugins.iter().map(|p| p.name.clone()).collect();
    let plugin_kinds: Vec<(String, String)> = plugins
        .iter()
        .map(|p| (p.name.clone(), p.plugin.kind().to_string()))
        .collect();
    let model_joint_names: Vec<String> = robot.names().map(str::to_string).collect();
    let robot_origin = robot.urdf_origin.clone();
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

    let term = Arc::new(AtomicBool::new(false));
    let usr1 = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&term))?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&usr1))?;

    let shared = Arc::new(Shared::default());
    let (producer, mut consumer) = rtrb::RingBuffer::new(8192);
    let (telemetry_tx, mut telemetry_rx) = rtrb::RingBuffer::new(2048);
    let (command_tx, command_rx) = rtrb::RingBuffer::new(512);
    let (ack_tx, ack_rx) = rtrb::RingBuffer::new(512);
    let channels = RtChannels {
        timing: producer,
        telemetry: telemetry_tx,
        commands: command_rx,
        acks: ack_tx,
    };
    let commander_id = random_id();
    let rt_cfg = &cfg.threads.rt_main;
    let loop_cfg = LoopConfig {
        period_ns: (rt_cfg.period * 1e9) as u64,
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
    };
    let rt_request = RtRequest {
        fifo_priority: (rt_cfg.sched == Sched::Fifo).then_some(rt_cfg.prio),
        core_id: rt_cfg.core_id,
        lock_memory: true,
        prefault_stack_bytes: 512 * 1024,
    };

    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<Vec<String>, String>>();
    let rt_shared = Arc::clone(&shared);
    let rt_names = names.clone();
    let rt_thread = std::thread::Builder::new()
        .name("chirond-rt".into())
        .stack_size(2 * 1024 * 1024)
        .spawn(move || {
            let warnings = rt::apply(&rt_request);
            let ports = match RtPorts::open(&rt_names) {
                Ok(p) => p,
                Err(e) => {
                    let _ = ready_tx.send(Err(e.to_string()));
                    return;
                }
            };
            let _ = ready_tx.send(Ok(warnings));
            let mut rt_loop = RtLoop::new(ports, robot, plugins, rt_shared, channels, loop_cfg);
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
        }
        Ok(Err(e)) => {
            let _ = rt_thread.join();
            anyhow::bail!(e);
        }
        Err(_) => anyhow::bail!("the RT thread ended during start-up"),
    }

    let nrt_ports = NrtPorts::open(&names)?;
    let mut control = ControlServer::open(&names, plugin_kinds, command_tx, ack_rx)?;
    let notifier = Notifier::from_env();
    let watchdog_every = Notifier::watchdog_interval().map(|d| d / 2);
    let mut hist = TimingHistograms::new();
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
    tracing::info!(
        commander_id,
        prefix = %names.state.trim_end_matches("/robot/state"),
        plugins = %plugin_names.join(","),
        "chirond started, waiting for a HAL"
    );

    let nrt_period = Duration::from_secs_f64(cfg.threads.nrt_main.period.clamp(0.001, 0.1));
    let mut ready_sent = false;
    let mut last_watchdog = monotonic_ns();
    let mut last_status = 0u64;
    let mut last_state = LoopState::WaitingForHal;
    let mut last_epoch = 0u64;
    let mut last_lost = 0u64;
    let mut last_map_error = 0u64;
    let mut last_iteration = monotonic_ns();
    let mut last_cause = 0u32;
    let rt_stall_ns = (cfg.safety.rt_stall_s * 1e9) as u64;
    let mut rt_error: Option<String> = None;
    loop {
        if term.load(Ordering::Relaxed) {
            shared.stop.store(true, Ordering::Relaxed);
            break;
        }
        // The RT thread is watched: ended (a panic) or silent past rt_stall_s is fatal. A gap in
        // this thread's own iterations (the whole process was stopped) defers the check.
        let now = monotonic_ns();
        let own_gap = now.saturating_sub(last_iteration);
        last_iteration = now;
        let heartbeat_age = now.saturating_sub(shared.heartbeat_ns.load(Ordering::Relaxed));
        if rt_thread.is_finished() {
            rt_error = Some("the RT thread ended (panicked)".to_string());
        } else if own_gap < rt_stall_ns / 4 && heartbeat_age > rt_stall_ns {
            rt_error = Some(format!(
                "the RT thread stopped cycling ({:.0} ms without a heartbeat)",
                heartbeat_age as f64 * 1e-6
            ));
        }
        if let Some(e) = &rt_error {
            shared.rt_dead.store(true, Ordering::Relaxed);
            shared.set_loop_state(LoopState::Fault);
            tracing::error!(
                "{e}: fault; no more WATCHDOG=1, exiting non-zero (the HAL holds the robot)"
            );
            let _ = notifier.notify(&format!("STATUS=fault: {e}"));
            fill_status(&mut status, &shared, &hist, now);
            if let Ok(sample) = nrt_ports.status.loan_uninit() {
                let _ = sample.write_payload(status).send();
            }
            break;
        }
        while let Ok(t) = consumer.pop() {
            hist.record(&t);
        }
        while let Ok(t) = telemetry_rx.pop() {
            if let Ok(sample) = nrt_ports.telemetry.loan_uninit() {
                let _ = sample.write_payload(t).send();
            }
        }
        control.poll(&shared, &hist);
        let cycles = shared.cycles.load(Ordering::Relaxed);
        let state = shared.loop_state();
        let epoch = shared.hal_epoch.load(Ordering::Relaxed);

        if !ready_sent && cycles > 0 {
            ready_sent = true;
            let _ = notifier.notify("READY=1\nSTATUS=running");
            tracing::info!("first cycle answered; READY");
        }
        let healthy = now.saturating_sub(shared.heartbeat_ns.load(Ordering::Relaxed)) < 500_000_000;
        if let Some(every) = watchdog_every
            && healthy
            && now - last_watchdog >= every.as_nanos() as u64
        {
            let _ = notifier.notify("WATCHDOG=1");
            last_watchdog = now;
        }
        if epoch != last_epoch && epoch != 0 {
            tracing::info!(
                hal_epoch = format!("{epoch:016x}"),
                "new HAL epoch: plugins re-initialised"
            );
            last_epoch = epoch;
        }
        let lost = shared.hal_lost_events.load(Ordering::Relaxed);
        if lost != last_lost {
            let silence = shared.last_hal_silence_ns.load(Ordering::Relaxed) as f64 * 1e-6;
            tracing::warn!(
                silence_ms = format!("{silence:.2}"),
                "HAL lost: plugins stopped, waiting for a HAL"
            );
            last_lost = lost;
        }
        let map_error = shared.map_error.load(Ordering::Relaxed);
        if let Some(error) = (map_error != last_map_error)
            .then(|| MapError::from_code(map_error))
            .flatten()
        {
            let mut list = None;
            while let Ok(Some(sample)) = nrt_ports.joints.receive() {
                list = Some(*sample.payload());
            }
            let what = if let MapError::UnknownHalJoint(idx) = error {
                let name = list
                    .as_ref()
                    .and_then(|l| l.joints().get(idx).map(|j| j.name().to_string()))
                    .unwrap_or_else(|| format!("#{idx}"));
                format!(
                    "the HAL publishes joint '{name}', which the model ({robot_origin}) does not have"
                )
            } else {
                let idx = match error {
                    MapError::MissingJoint(idx) | MapError::UnknownHalJoint(idx) => idx,
                };
                let name = model_joint_names
                    .get(idx)
                    .cloned()
                    .unwrap_or_else(|| format!("#{idx}"));
                format!(
                    "the model ({robot_origin}) has joint '{name}', which the HAL does not publish"
                )
            };
            tracing::error!(
                "joint mismatch: {what}; answering with safe commands until a matching HAL appears"
            );
        }
        last_map_error = map_error;
        let cause = shared.hold_cause.load(Ordering::Relaxed);
        if cause != last_cause {
            let c = HoldCause::from_u32(cause);
            if c.is_fault() {
                let joint = shared.hold_joint.load(Ordering::Relaxed) as usize;
                let joint = if c == HoldCause::JointFault || c == HoldCause::JointStale {
                    format!(" (HAL joint #{joint})")
                } else {
                    String::new()
                };
                tracing::warn!(
                    "daemon hold: {}{joint}; every plugin stopped, the robot held at its posture until `chironctl start` or `chironctl reset`",
                    c.as_str()
                );
            } else if HoldCause::from_u32(last_cause).is_fault() {
                tracing::info!("daemon hold left ({})", c.as_str());
            }
            last_cause = cause;
        }
        if state != last_state {
            let _ = notifier.notify(&format!("STATUS={}", state.as_str()));
            last_state = state;
        }
        if usr1.swap(false, Ordering::Relaxed) {
            tracing::info!("timing histograms:\n{}", hist.dump());
        }
        if now - last_status >= 100_000_000 {
            last_status = now;
            fill_status(&mut status, &shared, &hist, now);
            if let Ok(sample) = nrt_ports.status.loan_uninit() {
                let _ = sample.write_payload(status).send();
            }
        }
        std::thread::sleep(nrt_period);
    }

    if let Some(e) = rt_error {
        // Not joined: a stalled thread would never return. The process exit ends it.
        anyhow::bail!("{e}");
    }
    let _ = notifier.notify("STOPPING=1");
    let _ = rt_thread.join();
    while let Ok(t) = consumer.pop() {
        hist.record(&t);
    }
    fill_status(&mut status, &shared, &hist, monotonic_ns());
    if let Ok(sample) = nrt_ports.status.loan_uninit() {
        let _ = sample.write_payload(status).send();
    }
    let [w, c, s] = hist.summary();
    let summary = DaemonSummary {
        commander_id,
        cycles: shared.cycles.load(Ordering::Relaxed),
        deadline_misses: shared.deadline_misses.load(Ordering::Relaxed),
        skipped_states: shared.skipped_states.load(Ordering::Relaxed),
        rejected_states: shared.rejected_states.load(Ordering::Relaxed),
        hal_lost_events: shared.hal_lost_events.load(Ordering::Relaxed),
        hal_epochs_seen: shared.hal_epochs_seen.load(Ordering::Relaxed),
        histograms_json: format!(
            "{{\"wake\":{},\"compute\":{},\"state_to_command\":{}}}",
            w.to_json(),
            c.to_json(),
            s.to_json()
        ),
    };
    tracing::info!("timing histograms:\n{}", hist.dump());
    Ok(summary)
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
