//! The real-time loop of `chirond`: wait for a state sample → validate → map to model order →
//! plugins → command → publish, with the daemon-side watchdog.
//!
//! Between waking on a sample and publishing its command nothing allocates, locks, blocks or
//! logs: every buffer is fixed-size and preallocated, counters are atomics in [`Shared`], timing
//! samples leave through a lock-free ring, events are reported as counters/flags for the non-RT
//! thread to log.

use crate::config::WaitStrategy;
use crate::plugin::{CycleInput, Dynamics, Plugin, PluginRequest, PluginState, RunError};
use crate::ports::RtPorts;
use crate::robot::{JointMap, MapError, RobotDescription};
use crate::shared::Shared;
use crate::stats::CycleTiming;
use chiron_hal::clock::{monotonic_ns, sleep_until};
use chiron_hal::drive::{clamp_effort, safe_setpoint};
use chiron_ipc_types::{
    JointCommand, JointList, JointMode, JointSetpoint, LoopState, MAX_JOINTS, RobotState,
    SCHEMA_VERSION, Telemetry, Zeroed,
};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Settings of the loop.
#[derive(Debug, Clone, Copy)]
pub struct LoopConfig {
    /// Expected HAL period, ns (the HAL's own announced period wins once known).
    pub period_ns: u64,
    /// HAL silent for this many periods → HAL lost.
    pub hal_lost_periods: u32,
    /// Silence after which a lockstep HAL counts as lost, ns.
    pub lockstep_hal_lost_ns: u64,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Spin-then-wait margin, ns.
    pub spin_margin_ns: u64,
    /// Damping of safe commands, N·m·s/rad.
    pub safe_damping: f64,
    /// Misses within `overrun_window` cycles that stop the plugins (0: never).
    pub overrun_limit: u32,
    /// Window of the escalation, cycles.
    pub overrun_window: u32,
    /// Random id of this daemon.
    pub commander_id: u64,
}

/// A request from the non-RT control service to the RT thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtCommand {
    /// Start plugin (index in configuration order) on the next cycle.
    Start(usize),
    /// Stop plugin now.
    Stop(usize),
    /// A run-time request for the plugins.
    Plugin(PluginRequest),
}

/// A command on its way to the RT thread, with its id and when it takes effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlItem {
    /// Id the acknowledgement carries back.
    pub id: u64,
    /// What to do.
    pub cmd: RtCommand,
    /// HAL time (s) from which it applies; 0 or a past time = at once
    /// (see `chiron_ipc_types::control::ControlRequest::apply_at_s`).
    pub apply_at_s: f64,
}

impl ControlItem {
    /// An item applied as soon as the RT thread sees it.
    pub fn now(id: u64, cmd: RtCommand) -> Self {
        ControlItem {
            id,
            cmd,
            apply_at_s: 0.0,
        }
    }
}

/// Scheduled items the RT thread holds at once (fixed storage: the RT path never allocates).
pub const MAX_SCHEDULED: usize = chiron_ipc_types::service::MAX_PENDING_CONTROL_REQUESTS;

/// The RT thread's answer to an [`RtCommand`] with the same id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtAck {
    /// Id of the command.
    pub id: u64,
    /// Outcome (a static reason when refused).
    pub result: Result<(), &'static str>,
    /// HAL time (s) of the state before whose cycle it was applied (the last answered state for
    /// one applied between cycles); 0 when refused before being applied.
    pub applied_at_s: f64,
}

/// The lock-free queues between the RT thread and the non-RT threads.
pub struct RtChannels {
    /// Timing samples out.
    pub timing: rtrb::Producer<CycleTiming>,
    /// Telemetry samples out.
    pub telemetry: rtrb::Producer<Telemetry>,
    /// Control commands in.
    pub commands: rtrb::Consumer<ControlItem>,
    /// Acknowledgements out.
    pub acks: rtrb::Producer<RtAck>,
}

/// One configured plugin.
pub struct PluginSlot {
    /// Instance name (config key).
    pub name: String,
    /// The plugin.
    pub plugin: Box<dyn Plugin>,
    /// Life-cycle state.
    pub state: PluginState,
    /// Start on the next cycle with a mapped HAL.
    pub want_running: bool,
}

/// The RT loop and all its preallocated buffers.
pub struct RtLoop {
    ports: RtPorts,
    robot: RobotDescription,
    plugins: Vec<PluginSlot>,
    shared: Arc<Shared>,
    channels: RtChannels,
    cfg: LoopConfig,
    dynamics: Dynamics,
    telemetry: Telemetry,
    restart_running: bool,
    /// Fault state (safety trip, overrun escalation): sticky across HAL loss and new epochs
    /// until a plugin is started explicitly.
    fault: bool,
    /// The current HAL's joints do not match the model (cleared by a new epoch).
    map_fault: bool,
    state: RobotState,
    command: JointCommand,
    list: JointList,
    map: Option<JointMap>,
    epoch: u64,
    last_sequence: u64,
    last_state_wall_ns: u64,
    last_stamp_ns: u64,
    period_ns: u64,
    hal_present: bool,
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    tau: [f64; MAX_JOINTS],
    out: [JointSetpoint; MAX_JOINTS],
    recent_misses: [u64; 2],
    window_start_cycle: u64,
    /// Items waiting for their HAL time (`None` = free slot).
    scheduled: [Option<ControlItem>; MAX_SCHEDULED],
}

/// `sleep_then_spin`: how long past the HAL's expected publish time the RT thread polls
/// before it falls back to the event (a HAL that is this late is late anyway; the event then
/// wakes the thread without burning the core).
pub const SPIN_LIMIT_NS: u64 = 200_000;

/// Result of waiting for a state sample.
enum Wait {
    /// A sample is in `self.state`; the time the thread had it, ns.
    Sample(u64),
    /// Nothing arrived before the wait ended.
    Nothing,
}

impl RtLoop {
    /// Builds the loop (allocation happens here, never in [`RtLoop::run`]'s cycles).
    pub fn new(
        ports: RtPorts,
        robot: RobotDescription,
        plugins: Vec<PluginSlot>,
        shared: Arc<Shared>,
        channels: RtChannels,
        cfg: LoopConfig,
    ) -> Self {
        let dynamics = Dynamics::new(robot.model.clone());
        RtLoop {
            ports,
            robot,
            plugins,
            shared,
            channels,
            cfg,
            dynamics,
            telemetry: Telemetry::zeroed(),
            restart_running: false,
            scheduled: [None; MAX_SCHEDULED],
            fault: false,
            map_fault: false,
            state: RobotState::zeroed(),
            command: JointCommand::zeroed(),
            list: JointList::zeroed(),
            map: None,
            epoch: 0,
            last_sequence: 0,
            last_state_wall_ns: 0,
            last_stamp_ns: 0,
            period_ns: cfg.period_ns,
            hal_present: false,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
            out: [JointSetpoint::OFF; MAX_JOINTS],
            recent_misses: [0; 2],
            window_start_cycle: 0,
        }
    }

    /// Publishes `state` unless a fault overrides it.
    fn set_state(&self, state: LoopState) {
        let s = if self.fault || self.map_fault {
            LoopState::Fault
        } else {
            state
        };
        self.shared.set_loop_state(s);
    }

    /// Runs until `shared.stop` is set, then stops the plugins and sends a final safe command.
    pub fn run(&mut self) {
        self.shared.set_loop_state(LoopState::WaitingForHal);
        while !self.shared.stop.load(Ordering::Relaxed) {
            self.step();
        }
        self.shutdown();
    }

    /// One iteration of the loop: apply control commands, wait for a state sample (bounded by
    /// the watchdog), answer it or check the HAL's silence. This is the RT path: it allocates
    /// nothing, takes no lock and logs nothing (see `tests/rt_no_alloc.rs`).
    pub fn step(&mut self) {
        self.shared
            .heartbeat_ns
            .store(monotonic_ns(), Ordering::Relaxed);
        self.apply_commands();
        match self.wait_for_state() {
            Wait::Sample(wake_ns) => self.cycle(wake_ns),
            Wait::Nothing => self.check_hal_silence(),
        }
    }

    /// Waits for the next state sample (event or spin-then-wait), bounded by the watchdog.
    /// Silence after which the current HAL counts as lost, ns.
    fn lost_after_ns(&self) -> u64 {
        let periods = self.period_ns * self.cfg.hal_lost_periods as u64;
        if self.state.header.flags & chiron_ipc_types::state_flags::LOCKSTEP != 0 {
            periods.max(self.cfg.lockstep_hal_lost_ns)
        } else {
            periods
        }
    }

    fn wait_for_state(&mut self) -> Wait {
        let now = monotonic_ns();
        let lost_after = self.lost_after_ns();
        // Wake at the latest when the HAL would count as lost (or every 50 ms when none is there).
        let wait_until = if self.hal_present {
            self.last_state_wall_ns + lost_after + 1
        } else {
            now + 50_000_000
        };
        if let Some(t) = self.take_newest_state() {
            return Wait::Sample(t);
        }
        if self.cfg.wait == WaitStrategy::SpinThenWait && self.hal_present {
            let expected = self.last_stamp_ns + self.period_ns;
            let wake = expected.saturating_sub(self.cfg.spin_margin_ns);
            if wake > now {
                sleep_until(wake.min(wait_until));
            }
            loop {
                if let Some(t) = self.take_newest_state() {
                    let _ = self.ports.state_event.try_wait(|_| {});
                    return Wait::Sample(t);
                }
                if monotonic_ns() >= wait_until || self.shared.stop.load(Ordering::Relaxed) {
                    return Wait::Nothing;
                }
                std::hint::spin_loop();
            }
        }
        if self.cfg.wait == WaitStrategy::SleepThenSpin
            && self.hal_present
            && self.state.header.flags & chiron_ipc_types::state_flags::LOCKSTEP == 0
        {
            // the HAL publishes right after its next cycle start, the last state's deadline
            let due = self.state.header.deadline_ns;
            let wake = due.saturating_sub(self.cfg.spin_margin_ns);
            if wake > now {
                sleep_until(wake.min(wait_until));
            }
            let spin_end = due.saturating_add(SPIN_LIMIT_NS).min(wait_until);
            loop {
                if let Some(t) = self.take_newest_state() {
                    let _ = self.ports.state_event.try_wait(|_| {});
                    return Wait::Sample(t);
                }
                if monotonic_ns() >= spin_end || self.shared.stop.load(Ordering::Relaxed) {
                    break;
                }
                std::hint::spin_loop();
            }
        }
        let now = monotonic_ns();
        let timeout = wait_until.saturating_sub(now).max(1_000);
        chiron_ipc_types::service::wait_event(
            &self.ports.state_event,
            Duration::from_nanos(timeout),
        );
        match self.take_newest_state() {
            Some(t) => Wait::Sample(t),
            None => Wait::Nothing,
        }
    }

    /// Drains the state subscriber, keeping the newest sample; returns the time it was taken.
    fn take_newest_state(&mut self) -> Option<u64> {
        let mut got = false;
        while let Ok(Some(sample)) = self.ports.state.receive() {
            self.state = *sample.payload();
            got = true;
        }
        got.then(monotonic_ns)
    }

    fn check_hal_silence(&mut self) {
        if !self.hal_present {
            return;
        }
        let silence = monotonic_ns().saturating_sub(self.last_state_wall_ns);
        if silence > self.lost_after_ns() {
            self.hal_present = false;
            self.shared.hal_lost_events.fetch_add(1, Ordering::Relaxed);
            self.shared
                .last_hal_silence_ns
                .store(silence, Ordering::Relaxed);
            self.set_state(LoopState::HalLost);
            // Stop the plugins; those that ran are resumed when a HAL is back.
            self.stop_running(true);
        }
    }

    fn cycle(&mut self, wake_ns: u64) {
        let header = self.state.header;
        self.last_state_wall_ns = wake_ns;
        self.last_stamp_ns = header.stamp_ns;
        if header.period_ns > 0 {
            self.period_ns = header.period_ns;
        }
        self.shared
            .hal_mode
            .store(header.hal_mode, Ordering::Relaxed);

        if header.hal_epoch != self.epoch {
            self.new_epoch(header.hal_epoch);
        } else if header.sequence > self.last_sequence + 1 && self.last_sequence > 0 {
            let gap = header.sequence - self.last_sequence - 1;
            self.shared.skipped_states.fetch_add(gap, Ordering::Relaxed);
            self.add_misses(gap);
        } else if header.sequence <= self.last_sequence {
            // An old or repeated sample (never answered twice).
            return;
        }
        self.last_sequence = header.sequence;
        self.apply_due(header.hal_time_s);
        if !self.hal_present {
            self.hal_present = true;
        }
        if self.map.is_none() {
            self.try_map();
        }

        let n_hal = (header.joint_count as usize).min(MAX_JOINTS);
        let valid = header.schema_version == SCHEMA_VERSION && state_is_finite(&self.state, n_hal);
        let mapped = self.map.filter(|m| m.count == n_hal || m.count <= n_hal);
        match (valid, mapped) {
            (true, Some(map)) => {
                self.set_state(LoopState::Running);
                for m in 0..map.count {
                    let j = &self.state.joints[map.model_to_hal[m] as usize];
                    self.q[m] = j.position;
                    self.qd[m] = j.velocity;
                    self.tau[m] = j.effort;
                }
                self.run_plugins(map.count);
                self.assemble_command(&map);
            }
            (false, _) => {
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                self.safe_command(n_hal);
            }
            (true, None) => self.safe_command(n_hal),
        }
        self.publish(wake_ns);
    }

    fn new_epoch(&mut self, epoch: u64) {
        // The first HAL's clock is the one scheduled requests were written against.
        if self.epoch != 0 {
            self.drop_scheduled();
        }
        self.epoch = epoch;
        self.map = None;
        self.last_sequence = 0;
        self.shared.hal_epoch.store(epoch, Ordering::Relaxed);
        self.shared.hal_epochs_seen.fetch_add(1, Ordering::Relaxed);
        self.shared.map_error.store(0, Ordering::Relaxed);
        self.map_fault = false;
        self.set_state(LoopState::WaitingForHal);
        self.stop_running(true);
        for slot in &mut self.plugins {
            slot.plugin.reset();
        }
    }

    fn try_map(&mut self) {
        // A lockstep HAL waits for our answer, so waiting a little for its joint list (published
        // just before its first state) makes the first cycles, and so the whole run,
        // deterministic. Only at a new epoch; never in steady state.
        let lockstep = self.state.header.flags & chiron_ipc_types::state_flags::LOCKSTEP != 0;
        let give_up = monotonic_ns() + if lockstep { 200_000_000 } else { 0 };
        loop {
            while let Ok(Some(sample)) = self.ports.joints.receive() {
                self.list = *sample.payload();
            }
            if self.list.hal_epoch == self.epoch || monotonic_ns() >= give_up {
                break;
            }
            sleep_until(monotonic_ns() + 100_000);
        }
        if self.list.hal_epoch != self.epoch {
            return;
        }
        match JointMap::build(&self.robot, &self.list) {
            Ok(map) => {
                self.map = Some(map);
                self.shared.map_error.store(0, Ordering::Relaxed);
            }
            Err(e) => {
                let code = match e {
                    MapError::UnknownHalJoint(i) => (1u64 << 32) | i as u64,
                    MapError::MissingJoint(i) => (2u64 << 32) | i as u64,
                };
                self.shared.map_error.store(code, Ordering::Relaxed);
                self.map_fault = true;
                self.set_state(LoopState::Fault);
            }
        }
    }

    fn run_plugins(&mut self, n: usize) {
        // Idle: every joint damped (the same safe damping as the HAL's safe mode).
        let idle = safe_setpoint(self.cfg.safe_damping);
        for sp in &mut self.out[..n] {
            *sp = idle;
        }
        if self.fault || self.map_fault {
            return;
        }
        let input = CycleInput {
            time_s: self.state.header.hal_time_s,
            period_s: self.period_ns as f64 * 1e-9,
            q: &self.q[..n],
            qd: &self.qd[..n],
            tau: &self.tau[..n],
            imu: &self.state.imu,
        };
        let wants_dynamics = self.plugins.iter().any(|s| {
            (s.state == PluginState::Running || s.want_running) && s.plugin.needs_dynamics()
        });
        if wants_dynamics && !self.dynamics.update(&input) {
            // The model cannot be evaluated at this state: nothing runs this cycle (idle damping).
            self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let mut changed = false;
        let mut trip = false;
        let restart = std::mem::take(&mut self.restart_running);
        for slot in &mut self.plugins {
            let restart_this = restart && slot.state == PluginState::Running;
            if (slot.want_running && slot.state != PluginState::Running) || restart_this {
                slot.want_running = false;
                slot.state = match slot.plugin.start(&input, &mut self.dynamics) {
                    Ok(()) => PluginState::Running,
                    Err(_) => PluginState::Failed,
                };
                changed = true;
            }
            if slot.state == PluginState::Running {
                match slot
                    .plugin
                    .run(&input, &mut self.dynamics, &mut self.out[..n])
                {
                    Ok(()) => slot.plugin.telemetry(&mut self.telemetry),
                    Err(RunError::Failed(_)) => {
                        slot.plugin.stop();
                        slot.state = PluginState::Failed;
                        changed = true;
                    }
                    Err(RunError::SafetyTrip(_)) => {
                        slot.plugin.stop();
                        slot.state = PluginState::Failed;
                        trip = true;
                        changed = true;
                    }
                }
            }
        }
        if trip {
            // Defined safe state: every plugin stopped, safe damping on every joint.
            self.stop_running(false);
            for sp in &mut self.out[..n] {
                *sp = idle;
            }
            self.shared.safety_trips.fetch_add(1, Ordering::Relaxed);
            self.fault = true;
            self.set_state(LoopState::Fault);
        }
        if changed {
            self.publish_plugin_states();
        }
    }

    /// Takes the control service's commands: applies those due now (start/stop/requests) and
    /// acknowledges them; keeps scheduled ones for [`RtLoop::apply_due`].
    fn apply_commands(&mut self) {
        let now_s = self.state.header.hal_time_s;
        while let Ok(item) = self.channels.commands.pop() {
            if item.apply_at_s > 0.0 && !self.is_due(item.apply_at_s, now_s) {
                match self.scheduled.iter_mut().find(|s| s.is_none()) {
                    Some(slot) => *slot = Some(item),
                    None => self.ack(item.id, Err("too many scheduled requests"), 0.0),
                }
                continue;
            }
            let result = self.execute(item.cmd);
            self.ack(item.id, result, now_s);
        }
    }

    /// Whether an item for HAL time `at_s` applies to the state of HAL time `now_s`: within a
    /// quarter period, so a time the HAL reaches by summing periods is not missed by rounding.
    fn is_due(&self, at_s: f64, now_s: f64) -> bool {
        at_s <= now_s + 0.25e-9 * self.period_ns as f64
    }

    /// Applies the scheduled items due at HAL time `now_s`, earliest first and, at equal times,
    /// in the order they were sent (ids grow).
    fn apply_due(&mut self, now_s: f64) {
        loop {
            let mut next: Option<(usize, f64, u64)> = None;
            for (i, slot) in self.scheduled.iter().enumerate() {
                if let Some(item) = slot
                    && self.is_due(item.apply_at_s, now_s)
                    && next.is_none_or(|(_, at, id)| (item.apply_at_s, item.id) < (at, id))
                {
                    next = Some((i, item.apply_at_s, item.id));
                }
            }
            let Some((i, _, _)) = next else { return };
            if let Some(item) = self.scheduled[i].take() {
                let result = self.execute(item.cmd);
                self.ack(item.id, result, now_s);
            }
        }
    }

    /// Refuses every scheduled item (a new HAL restarts its clock: their times mean nothing).
    fn drop_scheduled(&mut self) {
        for i in 0..MAX_SCHEDULED {
            if let Some(item) = self.scheduled[i].take() {
                self.ack(
                    item.id,
                    Err("a new HAL started before the request's time"),
                    0.0,
                );
            }
        }
    }

    fn ack(&mut self, id: u64, result: Result<(), &'static str>, applied_at_s: f64) {
        let _ = self.channels.acks.push(RtAck {
            id,
            result,
            applied_at_s: if result.is_ok() { applied_at_s } else { 0.0 },
        });
    }

    /// Carries out one command.
    fn execute(&mut self, cmd: RtCommand) -> Result<(), &'static str> {
        let result = match cmd {
            RtCommand::Start(i) => match self.plugins.get_mut(i) {
                Some(slot) if slot.state == PluginState::Running => Ok(()),
                Some(slot) => {
                    slot.want_running = true;
                    if self.fault {
                        self.fault = false;
                        self.set_state(if self.hal_present {
                            LoopState::Running
                        } else {
                            LoopState::WaitingForHal
                        });
                    }
                    Ok(())
                }
                None => Err("no such plugin"),
            },
            RtCommand::Stop(i) => match self.plugins.get_mut(i) {
                Some(slot) => {
                    slot.want_running = false;
                    if slot.state == PluginState::Running {
                        slot.plugin.stop();
                        slot.state = PluginState::Stopped;
                        // The plugins still running take over from the current posture.
                        self.restart_running = true;
                    }
                    Ok(())
                }
                None => Err("no such plugin"),
            },
            RtCommand::Plugin(req) => {
                // Every plugin that understands the request gets it (a stopped one keeps it
                // for when it starts); it is accepted when any of them accepts it.
                let mut result = Err("no configured plugin accepts this request");
                for slot in &mut self.plugins {
                    match (slot.plugin.handle(&req), result) {
                        (Some(Ok(())), _) => result = Ok(()),
                        (Some(Err(e)), Err(_)) => result = Err(e),
                        _ => {}
                    }
                }
                result
            }
        };
        self.publish_plugin_states();
        result
    }

    fn push_telemetry(&mut self, wake_ns: u64, publish_ns: u64) {
        let h = &self.state.header;
        self.telemetry.sequence = h.sequence;
        self.telemetry.hal_time_s = h.hal_time_s;
        self.telemetry.wake_us = wake_ns.saturating_sub(h.stamp_ns) as f64 * 1e-3;
        self.telemetry.compute_us = publish_ns.saturating_sub(wake_ns) as f64 * 1e-3;
        let _ = self.channels.telemetry.push(self.telemetry);
    }

    /// Model-order set-points → HAL-order command, with effort and position limits applied.
    fn assemble_command(&mut self, map: &JointMap) {
        let n_hal = (self.state.header.joint_count as usize).min(MAX_JOINTS);
        let safe = safe_setpoint(self.cfg.safe_damping);
        for sp in &mut self.command.joints[..n_hal] {
            *sp = safe;
        }
        for m in 0..map.count {
            let info = &self.robot.joints[m];
            let mut sp = self.out[m];
            if !sp.is_valid() {
                sp = safe;
            }
            sp.tau_ff = clamp_effort(sp.tau_ff, info.effort_max);
            if JointMode::from_u32(sp.mode) == Some(JointMode::Impedance) {
                sp.q_ref = sp.q_ref.clamp(info.position_min, info.position_max);
            }
            self.command.joints[map.model_to_hal[m] as usize] = sp;
        }
        self.command.header.joint_count = n_hal as u32;
    }

    fn safe_command(&mut self, n_hal: usize) {
        let safe = safe_setpoint(self.cfg.safe_damping);
        for sp in &mut self.command.joints[..n_hal] {
            *sp = safe;
        }
        self.command.header.joint_count = n_hal as u32;
    }

    fn publish(&mut self, wake_ns: u64) {
        let h = self.state.header;
        let stamp = self.send_command();
        let cycles = self.shared.cycles.fetch_add(1, Ordering::Relaxed) + 1;
        if stamp > h.deadline_ns {
            self.add_misses(1);
        }
        let t = CycleTiming {
            wake_ns: wake_ns.saturating_sub(h.stamp_ns),
            compute_ns: stamp.saturating_sub(wake_ns),
            state_to_command_ns: stamp.saturating_sub(h.stamp_ns),
        };
        if self.channels.timing.push(t).is_err() {
            self.shared.timing_dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.push_telemetry(wake_ns, stamp);
        self.escalate(cycles);
    }

    fn add_misses(&mut self, n: u64) {
        self.shared.deadline_misses.fetch_add(n, Ordering::Relaxed);
        self.recent_misses[1] += n;
    }

    /// Overrun escalation: too many misses in a window → plugins stopped, fault state.
    fn escalate(&mut self, cycles: u64) {
        if self.cfg.overrun_limit == 0 {
            return;
        }
        if cycles - self.window_start_cycle >= self.cfg.overrun_window as u64 {
            self.window_start_cycle = cycles;
            self.recent_misses = [self.recent_misses[1], 0];
        }
        if self.recent_misses[0] + self.recent_misses[1] > self.cfg.overrun_limit as u64
            && !self.fault
        {
            self.fault = true;
            self.set_state(LoopState::Fault);
            self.stop_running(false);
        }
    }

    fn publish_plugin_states(&self) {
        for (i, slot) in self
            .plugins
            .iter()
            .enumerate()
            .take(self.shared.plugin_states.len())
        {
            self.shared.plugin_states[i].store(slot.state as u32, Ordering::Relaxed);
        }
    }

    fn shutdown(&mut self) {
        self.shared.set_loop_state(LoopState::Stopping);
        self.stop_running(false);
        // A final safe command for the newest state, so the HAL damps at once instead of holding.
        if self.hal_present && self.state.header.hal_epoch == self.epoch {
            let _ = self.take_newest_state();
            let n = (self.state.header.joint_count as usize).min(MAX_JOINTS);
            self.safe_command(n);
            self.send_command();
        }
    }

    /// Stops every running plugin (`resume`: start them again on the next cycle with a HAL).
    fn stop_running(&mut self, resume: bool) {
        for slot in &mut self.plugins {
            if slot.state == PluginState::Running {
                slot.plugin.stop();
                slot.state = PluginState::Stopped;
                slot.want_running = resume;
            }
        }
        self.publish_plugin_states();
    }

    /// Stamps `self.command` as the answer to `self.state`, publishes it and notifies the
    /// HAL. Returns the publish stamp, ns.
    fn send_command(&mut self) -> u64 {
        let h = self.state.header;
        self.command.header.schema_version = SCHEMA_VERSION;
        self.command.header.hal_epoch = h.hal_epoch;
        self.command.header.sequence = h.sequence;
        self.command.header.state_stamp_ns = h.stamp_ns;
        self.command.header.commander_id = self.cfg.commander_id;
        let stamp = monotonic_ns();
        self.command.header.stamp_ns = stamp;
        if let Ok(sample) = self.ports.command.loan_uninit() {
            let _ = sample.write_payload(self.command).send();
        }
        let _ = self.ports.command_event.notify();
        stamp
    }

    /// Plugin names and states (non-RT use after the loop ended, or for tests).
    pub fn plugin_states(&self) -> impl Iterator<Item = (&str, PluginState)> {
        self.plugins.iter().map(|s| (s.name.as_str(), s.state))
    }
}

/// True when every joint value and the IMU reading are finite.
fn state_is_finite(s: &RobotState, n: usize) -> bool {
    s.joints[..n]
        .iter()
        .all(|j| j.position.is_finite() && j.velocity.is_finite() && j.effort.is_finite())
        && s.imu.orientation_xyzw.iter().all(|v| v.is_finite())
        && s.imu.angular_velocity.iter().all(|v| v.is_finite())
        && s.imu.linear_acceleration.iter().all(|v| v.is_finite())
}
