//! The real-time loop of `chirond`: wait for a state sample → validate → map to model order →
//! plugins → command → publish, with the daemon-side watchdog.
//!
//! Between waking on a sample and publishing its command nothing allocates, locks, blocks or
//! logs: every buffer is fixed-size and preallocated, counters are atomics in [`Shared`], timing
//! samples leave through a lock-free ring, events are reported as counters/flags for the non-RT
//! thread to log.
//!
//! Safety (DESIGN.md, "Safety model"): whenever no plugin commands the joints — before the
//! first start, after a fault, after the last plugin stopped — the daemon holds the robot
//! ([`crate::safety::DaemonHold`]); every fault stops every plugin, and only a start or reset
//! request leaves a fault hold. Every command, whoever produced it, passes one torque-rate
//! limiter ([`crate::safety::RateLimiter`]) that starts from the torque the HAL reports as
//! applied, so every change of who commands a joint is bumpless.

use crate::config::WaitStrategy;
use crate::plugin::{CycleInput, Dynamics, Plugin, PluginRequest, PluginState, RunError};
use crate::ports::RtPorts;
use crate::robot::{JointMap, RobotDescription};
use crate::safety::{DaemonHold, RateLimiter, SafetySettings};
use crate::shared::Shared;
use crate::stats::CycleTiming;
use chiron_ipc_types::control::fault_kind;
use chiron_ipc_types::drive::{clamp_effort, safe_setpoint};
use chiron_ipc_types::{
    HalMode, HoldCause, JointCommand, JointList, JointMode, JointSetpoint, LoopState, MAX_JOINTS,
    RobotState, SCHEMA_VERSION, Telemetry, Zeroed, joint_status, state_flags,
};
use chiron_rt::clock::{monotonic_ns, sleep_until};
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
    /// Hold and torque-rate settings.
    pub safety: SafetySettings,
    /// A sequence gap of this many states while plugins run: the daemon stalled (the HAL held
    /// the robot meanwhile) → the plugins stop and the daemon holds.
    pub stall_cycles: u32,
    /// Accept [`RtCommand::InjectFault`] (tests only: `CHIRON_FAULT_INJECTION=1`).
    pub fault_injection: bool,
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
    /// Leave a fault hold without starting a plugin: the daemon keeps holding (cause idle) and
    /// the autostart plugins start.
    Reset,
    /// Test-only fault injection (one of `chiron_ipc_types::control::fault_kind`, for
    /// `cycles` cycles); refused unless [`LoopConfig::fault_injection`].
    InjectFault {
        /// The fault kind.
        kind: u32,
        /// How many cycles (NaN burst, controller error).
        cycles: u32,
    },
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
    /// Started by itself on every new HAL epoch (and after a reset).
    pub autostart: bool,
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
    /// The daemon hold (active whenever no plugin commands the joints).
    hold: DaemonHold,
    /// The final torque-rate limiter.
    limiter: RateLimiter,
    /// The cause the next hold entry takes when no plugin runs (a fault seen while no state
    /// was at hand, or the last plugin stopped); `Idle` otherwise.
    next_cause: HoldCause,
    /// Joint (HAL order) of `next_cause`, `u32::MAX` if none.
    next_joint: u32,
    /// The HAL applied our commands (mode normal) at least once in this epoch.
    hal_normal_seen: bool,
    /// A valid state has been mapped in this epoch (`q`, `qd`, `applied` hold its values).
    have_posture: bool,
    /// A joint reported FAULT/STALE this cycle while no plugin ran: starts wait.
    joints_unhealthy: bool,
    /// Injected: panic (1) or stall (2) at the next iteration.
    armed_rt_fault: u8,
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
    /// Torque the HAL applied last cycle (its `applied_effort`, or the measured effort from a
    /// HAL that reports no applied efforts), model order, N·m.
    applied: [f64; MAX_JOINTS],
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
        let hold = DaemonHold::new(cfg.safety, &robot.gains, &robot.model);
        let limiter = RateLimiter::new(&cfg.safety);
        RtLoop {
            ports,
            robot,
            plugins,
            shared,
            channels,
            cfg,
            dynamics,
            telemetry: Telemetry::zeroed(),
            hold,
            limiter,
            next_cause: HoldCause::Idle,
            next_joint: u32::MAX,
            hal_normal_seen: false,
            have_posture: false,
            joints_unhealthy: false,
            armed_rt_fault: 0,
            scheduled: [None; MAX_SCHEDULED],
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
            applied: [0.0; MAX_JOINTS],
            out: [JointSetpoint::OFF; MAX_JOINTS],
            recent_misses: [0; 2],
            window_start_cycle: 0,
        }
    }

    /// Whether a fault is pending or held (the daemon stays in hold until a request).
    fn faulted(&self) -> bool {
        self.hold.cause().is_fault() || self.next_cause.is_fault()
    }

    /// Publishes `state` unless a fault overrides it, and the hold's cause.
    fn set_state(&self, state: LoopState) {
        let s = if self.map_fault {
            LoopState::Fault
        } else if self.faulted() && !matches!(state, LoopState::Stopping | LoopState::HalLost) {
            LoopState::Hold
        } else {
            state
        };
        self.shared.set_loop_state(s);
        let (cause, joint) = if self.hold.active() {
            (self.hold.cause(), self.hold.joint())
        } else if self.next_cause.is_fault() {
            (self.next_cause, self.next_joint)
        } else {
            (HoldCause::None, u32::MAX)
        };
        self.shared
            .hold_cause
            .store(cause as u32, Ordering::Relaxed);
        self.shared.hold_joint.store(joint, Ordering::Relaxed);
        self.shared
            .hold_since_s
            .store(self.hold.since_s().to_bits(), Ordering::Relaxed);
    }

    /// Whether any plugin runs or is about to start.
    fn any_plugin_active(&self) -> bool {
        self.plugins
            .iter()
            .any(|s| s.state == PluginState::Running || s.want_running)
    }

    /// A fault: every plugin stops (nothing resumes by itself) and the daemon holds, entering
    /// the hold at the current state in this cycle's final stage (or relabelling an idle hold).
    fn fault(&mut self, cause: HoldCause, joint: u32) {
        for slot in &mut self.plugins {
            slot.want_running = false;
        }
        self.stop_running();
        if self.hold.active() {
            if self.hold.escalate(cause, joint) {
                self.shared.hold_entries.fetch_add(1, Ordering::Relaxed);
            }
        } else if !self.next_cause.is_fault() {
            self.next_cause = cause;
            self.next_joint = joint;
        }
        self.set_state(LoopState::Hold);
    }

    /// Enters the hold at the current state (`q`, `qd`, `applied` of the first `n` joints),
    /// with `next_cause`; the model feed-forward is computed when `use_model`.
    fn enter_hold(&mut self, n: usize, use_model: bool) {
        let input = CycleInput {
            time_s: self.state.header.hal_time_s,
            period_s: self.period_ns as f64 * 1e-9,
            q: &self.q[..n],
            qd: &self.qd[..n],
            tau: &self.tau[..n],
            imu: &self.state.imu,
        };
        let model_ok = use_model && self.dynamics.update(&input);
        let cause = self.next_cause;
        self.hold.enter(
            cause,
            self.next_joint,
            &input,
            &self.applied[..n],
            model_ok.then_some(&self.dynamics),
        );
        if cause.is_fault() {
            self.shared.hold_entries.fetch_add(1, Ordering::Relaxed);
        }
        self.next_cause = HoldCause::Idle;
        self.next_joint = u32::MAX;
    }

    /// Runs until `shared.stop` is set, then stops the plugins (the HAL's own hold takes over
    /// when the commands stop).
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
        match self.armed_rt_fault {
            1 => panic!("injected RT thread panic (fault-injection test)"),
            2 => loop {
                // injected stall: the RT thread stops cycling (the main thread must notice)
                std::thread::sleep(Duration::from_secs(1));
            },
            _ => {}
        }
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
        let periods = self
            .period_ns
            .saturating_mul(self.cfg.hal_lost_periods as u64);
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
            self.last_state_wall_ns
                .saturating_add(lost_after)
                .saturating_add(1)
                .min(now + 100_000_000)
        } else {
            now + 50_000_000
        };
        if let Some(t) = self.take_newest_state() {
            return Wait::Sample(t);
        }
        if self.cfg.wait == WaitStrategy::SpinThenWait && self.hal_present {
            let expected = self.last_stamp_ns.saturating_add(self.period_ns);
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
            // Nothing resumes by itself: the plugins stop, and the daemon holds (re-anchored
            // at the state it sees when the HAL is back) until a request.
            let cause = if self.hold.cause().is_fault() {
                self.hold.cause()
            } else if self.next_cause.is_fault() {
                self.next_cause
            } else {
                HoldCause::HalLost
            };
            let joint = self.hold.joint();
            self.hold.release();
            self.next_cause = HoldCause::Idle;
            self.fault(cause, joint);
            self.set_state(LoopState::HalLost);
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

        let mut stalled = false;
        if header.hal_epoch != self.epoch {
            self.new_epoch(header.hal_epoch);
        } else if header.sequence <= self.last_sequence {
            // An old or repeated sample (never answered twice).
            return;
        } else if self.last_sequence > 0 {
            // never overflows: sequence > last_sequence here
            let gap = header.sequence - self.last_sequence - 1;
            if gap > 0 {
                self.shared.skipped_states.fetch_add(gap, Ordering::Relaxed);
                self.add_misses(gap);
                stalled = gap >= self.cfg.stall_cycles as u64;
            }
        }
        self.last_sequence = header.sequence;
        let now_s = if header.hal_time_s.is_finite() {
            header.hal_time_s
        } else {
            0.0
        };
        self.apply_due(now_s);
        if !self.hal_present {
            self.hal_present = true;
        }
        if self.map.is_none() {
            self.try_map();
        }

        let n_hal = (header.joint_count as usize).min(MAX_JOINTS);
        let valid = header.schema_version == SCHEMA_VERSION && state_is_finite(&self.state, n_hal);
        let mapped = self.map.filter(|m| m.count <= n_hal);
        match (valid, mapped) {
            (true, Some(map)) => {
                self.set_state(LoopState::Running);
                let mut any_applied = false;
                for m in 0..map.count {
                    let j = &self.state.joints[map.model_to_hal[m] as usize];
                    any_applied |= j.applied_effort != 0.0;
                }
                for m in 0..map.count {
                    let j = &self.state.joints[map.model_to_hal[m] as usize];
                    self.q[m] = j.position;
                    self.qd[m] = j.velocity;
                    self.tau[m] = j.effort;
                    // a HAL that reports no applied efforts at all: its measured effort
                    self.applied[m] = if any_applied {
                        j.applied_effort
                    } else {
                        j.effort
                    };
                }
                self.have_posture = true;
                let mode = HalMode::from_u32(header.hal_mode);
                if mode == HalMode::Normal {
                    self.hal_normal_seen = true;
                }
                self.safety_checks(&map, stalled, mode);
                self.run_plugins(map.count);
                self.final_stage(&map, true);
            }
            (false, Some(map)) if self.have_posture => {
                // A NaN/inf sample: a fault. Hold at the last valid posture (the HAL applies the
                // hold's joint impedance with its own measurement).
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                self.fault(HoldCause::NonFiniteState, u32::MAX);
                self.final_stage(&map, false);
            }
            (false, _) if self.map_fault => {
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                self.safe_command(n_hal);
            }
            (true, None) if self.map_fault => self.safe_command(n_hal),
            (false, _) => {
                // nothing to hold yet (no valid posture in this epoch): no answer, the HAL
                // keeps its own hold instead of a damping command that would drop the torque
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                return;
            }
            (true, None) => {
                // the joint list is not mapped yet (a daemon taking over a HAL in its hold): no
                // answer until it is, rather than a damping command
                return;
            }
        }
        self.publish(wake_ns);
    }

    /// Faults the state itself reports: a joint FAULT/STALE, the IMU lost under a plugin that
    /// needs it, the HAL having held the robot while the daemon stalled (a sequence gap of
    /// `stall_cycles`), or the HAL in damping while the daemon commands.
    ///
    /// A joint FAULT/STALE is a fault only while a plugin commands the joints. Before that (a
    /// CAN HAL's drives come up one by one and report stale until their first TxPDO) there is
    /// nothing to latch: the daemon holds as it does when idle, and the plugins that want to
    /// start wait (`joints_unhealthy`) until every joint reports fresh feedback without a fault.
    /// No mapped joint of the current state sample reports FAULT or STALE (true before the
    /// joints are mapped: nothing to judge yet).
    fn joints_healthy(&self) -> bool {
        let Some(map) = self.map else { return true };
        (0..map.count).all(|m| {
            let h = map.model_to_hal[m] as usize;
            self.state.joints[h].status & (joint_status::FAULT | joint_status::STALE) == 0
        })
    }

    fn safety_checks(&mut self, map: &JointMap, stalled: bool, mode: HalMode) {
        let running = self.plugins.iter().any(|s| s.state == PluginState::Running);
        self.joints_unhealthy = false;
        for m in 0..map.count {
            let h = map.model_to_hal[m] as usize;
            let status = self.state.joints[h].status;
            let cause = if status & joint_status::FAULT != 0 {
                HoldCause::JointFault
            } else if status & joint_status::STALE != 0 {
                HoldCause::JointStale
            } else {
                continue;
            };
            if running {
                self.fault(cause, h as u32);
            } else {
                self.joints_unhealthy = true;
            }
            return;
        }
        if !running {
            return;
        }
        let imu_valid = self.state.header.flags & state_flags::IMU_VALID != 0;
        if !imu_valid
            && self
                .plugins
                .iter()
                .any(|s| s.state == PluginState::Running && s.plugin.needs_imu())
        {
            self.fault(HoldCause::ImuInvalid, u32::MAX);
        } else if stalled || (self.hal_normal_seen && mode == HalMode::Damp) {
            self.fault(HoldCause::HalTookOver, u32::MAX);
        }
    }

    /// The final stage of every answered cycle: a non-finite set-point is a fault; when no
    /// plugin runs the daemon holds; the rate limit (from the applied torque) and the effort
    /// and position limits apply to whatever commands; model order → HAL order.
    fn final_stage(&mut self, map: &JointMap, measured: bool) {
        let n = map.count;
        if !self.hold.active() && self.out[..n].iter().any(|sp| !sp.is_valid()) {
            // a NaN anywhere in the torque path: never masked, never replaced by an old value
            self.fault(HoldCause::NonFiniteCommand, u32::MAX);
        }
        let plugins_run = self.plugins.iter().any(|s| s.state == PluginState::Running);
        if plugins_run && self.hold.active() {
            self.hold.release();
        }
        if !plugins_run && !self.hold.active() {
            let imu_valid = self.state.header.flags & state_flags::IMU_VALID != 0;
            self.enter_hold(n, measured && imu_valid);
        }
        if self.hold.active() {
            self.hold.output(
                self.period_ns as f64 * 1e-9,
                &self.q[..n],
                &mut self.out[..n],
            );
        }
        self.set_state(LoopState::Running);
        self.assemble_command(map);
    }

    fn new_epoch(&mut self, epoch: u64) {
        // The first HAL's clock is the one scheduled requests were written against.
        if self.epoch != 0 {
            self.drop_scheduled();
        }
        self.epoch = epoch;
        self.map = None;
        self.last_sequence = 0;
        self.hal_normal_seen = false;
        self.have_posture = false;
        // A new HAL is a new robot session: its faults are not ours to keep, nothing that ran
        // before resumes, the autostart plugins start.
        self.hold.release();
        self.next_cause = HoldCause::Idle;
        self.next_joint = u32::MAX;
        self.shared.hal_epoch.store(epoch, Ordering::Relaxed);
        self.shared.hal_epochs_seen.fetch_add(1, Ordering::Relaxed);
        self.shared.map_error.store(0, Ordering::Relaxed);
        self.map_fault = false;
        self.stop_running();
        for slot in &mut self.plugins {
            slot.plugin.reset();
            slot.want_running = slot.autostart;
        }
        self.set_state(LoopState::WaitingForHal);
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
                self.shared.map_error.store(e.code(), Ordering::Relaxed);
                self.map_fault = true;
                self.set_state(LoopState::Fault);
            }
        }
    }

    fn run_plugins(&mut self, n: usize) {
        // Joints no running plugin writes are damped (the same safe damping as the HAL's).
        let idle = safe_setpoint(self.cfg.safe_damping);
        for sp in &mut self.out[..n] {
            *sp = idle;
        }
        // test-only injections (armed only through `RtCommand::InjectFault`): a burst runs
        // down one per answered cycle, and hits the plugins' output when one runs
        let mut nan = [0.0];
        let inject_nan = chiron_control::fault_injection::corrupt_torque(&mut nan);
        let inject_error = chiron_control::fault_injection::take_controller_error();
        let inject_trip = chiron_control::fault_injection::take_safety_trip();
        if self.map_fault || !self.any_plugin_active() {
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
            // The model cannot be evaluated at this state: a controller error.
            self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
            self.fault(HoldCause::ControllerError, u32::MAX);
            return;
        }
        let mut changed = false;
        let mut trip = false;
        let mut failed = false;
        for slot in &mut self.plugins {
            if slot.want_running && slot.state != PluginState::Running && !self.joints_unhealthy {
                slot.want_running = false;
                slot.state = match slot.plugin.start(&input, &mut self.dynamics) {
                    Ok(()) => PluginState::Running,
                    Err(_) => {
                        failed = true;
                        PluginState::Failed
                    }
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
                        failed = true;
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
        let ran = self.plugins.iter().any(|s| s.state == PluginState::Running);
        if ran && inject_error {
            failed = true;
        }
        if ran && inject_trip {
            trip = true;
        }
        if ran && inject_nan && n > 0 {
            self.out[0].tau_ff = nan[0];
        }
        if trip {
            // Defined safe state: every plugin stopped, daemon hold.
            self.shared.safety_trips.fetch_add(1, Ordering::Relaxed);
            self.fault(HoldCause::AttitudeTrip, u32::MAX);
        } else if failed {
            self.fault(HoldCause::ControllerError, u32::MAX);
        }
        if changed {
            self.publish_plugin_states();
        }
    }

    /// Takes the control service's commands: applies those due now (start/stop/requests) and
    /// acknowledges them; keeps scheduled ones for [`RtLoop::apply_due`].
    fn apply_commands(&mut self) {
        let t = self.state.header.hal_time_s;
        let now_s = if t.is_finite() { t } else { 0.0 };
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
        let healthy = self.joints_healthy();
        let result = match cmd {
            RtCommand::Start(i) => match self.plugins.get_mut(i) {
                Some(slot) if slot.state == PluginState::Running => Ok(()),
                Some(_) if !healthy => Err(
                    "a joint reports FAULT or STALE feedback: no plugin starts until every joint is healthy",
                ),
                // The floating base (orientation, angular velocity) is the IMU's: a plugin that
                // needs dynamics does not start without a valid IMU reading this cycle.
                Some(slot)
                    if slot.plugin.needs_dynamics()
                        && self.state.header.flags & chiron_ipc_types::state_flags::IMU_VALID
                            == 0 =>
                {
                    Err(
                        "needs a valid IMU reading (base orientation), and the HAL's state has none (IMU_VALID clear)",
                    )
                }
                Some(slot) => {
                    // the operator's decision: leaves any hold (the plugin starts from the
                    // current posture, the rate limiter from the applied torque)
                    slot.want_running = true;
                    self.next_cause = HoldCause::Idle;
                    self.next_joint = u32::MAX;
                    self.hold.clear_fault();
                    self.set_state(if self.hal_present {
                        LoopState::Running
                    } else {
                        LoopState::WaitingForHal
                    });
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
                        // The others go on untouched (not restarted, not re-anchored); with
                        // none left the daemon holds.
                        if !self.any_plugin_active() {
                            self.fault(HoldCause::LastPluginStopped, u32::MAX);
                        }
                    }
                    Ok(())
                }
                None => Err("no such plugin"),
            },
            RtCommand::Reset => {
                self.next_cause = HoldCause::Idle;
                self.next_joint = u32::MAX;
                self.hold.clear_fault();
                for slot in &mut self.plugins {
                    if slot.autostart && slot.state != PluginState::Running {
                        slot.want_running = true;
                    }
                }
                self.set_state(if self.hal_present {
                    LoopState::Running
                } else {
                    LoopState::WaitingForHal
                });
                Ok(())
            }
            RtCommand::InjectFault { kind, cycles } => {
                if !self.cfg.fault_injection {
                    Err(
                        "fault injection is off (chirond must start with CHIRON_FAULT_INJECTION=1; tests only)",
                    )
                } else {
                    match kind {
                        fault_kind::NAN_TORQUE => {
                            chiron_control::fault_injection::inject_nan(cycles);
                            Ok(())
                        }
                        fault_kind::CONTROLLER_ERROR => {
                            chiron_control::fault_injection::inject_controller_error(cycles);
                            Ok(())
                        }
                        fault_kind::RT_PANIC => {
                            self.armed_rt_fault = 1;
                            Ok(())
                        }
                        fault_kind::RT_STALL => {
                            self.armed_rt_fault = 2;
                            Ok(())
                        }
                        fault_kind::SAFETY_TRIP => {
                            chiron_control::fault_injection::inject_safety_trip(cycles);
                            Ok(())
                        }
                        _ => Err("unknown fault kind"),
                    }
                }
            }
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
        let period_s = self.period_ns as f64 * 1e-9;
        self.limiter.begin_cycle(
            period_s,
            HalMode::from_u32(self.state.header.hal_mode) == HalMode::Normal,
        );
        for m in 0..map.count {
            let info = &self.robot.joints[m];
            let mut sp = self.out[m];
            if !sp.is_valid() {
                // only reachable through a hold output bug: never send it
                sp = safe;
            }
            let mode = JointMode::from_u32(sp.mode);
            if mode == Some(JointMode::Impedance)
                && info.position_min <= info.position_max
                && sp.q_ref.is_finite()
            {
                sp.q_ref = sp.q_ref.clamp(info.position_min, info.position_max);
            }
            if mode == Some(JointMode::Torque) {
                sp.tau_ff = clamp_effort(sp.tau_ff, info.effort_max);
            }
            self.limiter.limit(
                m,
                &mut sp,
                self.q[m],
                self.qd[m],
                self.applied[m],
                info.effort_max,
            );
            if !sp.is_valid() {
                sp = safe;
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
        self.recent_misses[1] = self.recent_misses[1].saturating_add(n);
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
        if self.recent_misses[0].saturating_add(self.recent_misses[1])
            > self.cfg.overrun_limit as u64
            && !self.faulted()
        {
            self.fault(HoldCause::OverrunEscalation, u32::MAX);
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
        self.stop_running();
        // No final command: a damping-only command would let the robot sink. The HAL holds
        // the last command for its hold budget, then holds the posture (HAL hold).
    }

    /// Stops every running plugin; none restarts by itself.
    fn stop_running(&mut self) {
        for slot in &mut self.plugins {
            if slot.state == PluginState::Running {
                slot.plugin.stop();
                slot.state = PluginState::Stopped;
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

    /// The cause of the current hold ([`HoldCause::None`] while plugins command; a pending
    /// fault when the hold has not been entered yet).
    pub fn hold_cause(&self) -> HoldCause {
        if self.hold.active() {
            self.hold.cause()
        } else if self.next_cause.is_fault() {
            self.next_cause
        } else {
            HoldCause::None
        }
    }

    /// The command published last (HAL order; for tests).
    pub fn last_command(&self) -> &JointCommand {
        &self.command
    }
}

/// True when every joint value, the IMU reading and the HAL time are finite.
fn state_is_finite(s: &RobotState, n: usize) -> bool {
    s.header.hal_time_s.is_finite()
        && s.joints[..n]
            .iter()
            .all(|j| j.position.is_finite() && j.velocity.is_finite() && j.effort.is_finite())
        && s.imu.orientation_xyzw.iter().all(|v| v.is_finite())
        && s.imu.angular_velocity.iter().all(|v| v.is_finite())
        && s.imu.linear_acceleration.iter().all(|v| v.is_finite())
}
