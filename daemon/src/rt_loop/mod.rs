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
//!
//! One concern per file: [`link`] (HAL epoch, sequences, the HAL-lost watchdog),
//! [`requests`] (control requests: schedule, execution, acknowledgements), [`plugins`] (the
//! plugin host), [`overrun`] (overrun escalation), [`command`] (command assembly and its
//! limits), `wait` (the read phase and the watchdog's verdict), `faults` (faults, the daemon
//! hold, the reported loop state); this file is the cycle, in named phases (see
//! [`RtLoop::step`]). The loop runs over
//! any [`LoopPorts`]: iceoryx2 ([`RtPorts`]) in the daemon, fakes in the unit tests.

/// The plugins' [`CycleInput`](crate::plugin::CycleInput) of the loop's current state, its first `n` joints: a macro
/// rather than a method so that the input borrows only the fields it reads (and
/// `self.dynamics` can be updated with it).
macro_rules! cycle_input {
    ($rt:expr, $n:expr) => {
        crate::plugin::CycleInput {
            time_s: $rt.state.header.hal_time_s,
            period_s: $rt.link.period_ns as f64 * 1e-9,
            q: &$rt.q[..$n],
            qd: &$rt.qd[..$n],
            tau: &$rt.tau[..$n],
            imu: &$rt.state.imu,
        }
    };
}

pub mod command;
mod faults;
pub mod link;
pub mod overrun;
pub mod plugins;
pub mod requests;
#[cfg(test)]
mod tests;
mod wait;

pub use plugins::{PluginHost, PluginSlot};
pub use requests::{ControlItem, MAX_SCHEDULED, RtAck, RtCommand};

use crate::config::WaitStrategy;
use crate::plugin::{Dynamics, PluginState};
use crate::ports::{LoopPorts, RtPorts};
use crate::robot::{JointMap, RobotDescription};
use crate::safety::{DaemonHold, RateLimiter, SafetySettings};
use crate::shared::Shared;
use crate::stats::CycleTiming;
use chiron_ipc_types::drive::safe_setpoint;
use chiron_ipc_types::{
    HalMode, HoldCause, JointCommand, JointList, JointSetpoint, LoopState, MAX_JOINTS, RobotState,
    SCHEMA_VERSION, Telemetry, Zeroed, joint_status, state_flags,
};
use link::{HalLink, SampleKind};
use overrun::Overrun;
use requests::Schedule;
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

impl Default for LoopConfig {
    /// A loop as tests, the fuzzer and the replay run it over their own ports: 2 ms, event
    /// wait without spin, HAL lost after 10 periods (0.5 s lockstep), safe damping 20
    /// N·m·s/rad, no overrun escalation (window 500), commander 1, the default safety
    /// settings, stall after 8 states, no fault injection. `chirond` builds its own from the
    /// configuration (`daemon::loop_config`).
    fn default() -> Self {
        LoopConfig {
            period_ns: 2_000_000,
            hal_lost_periods: 10,
            lockstep_hal_lost_ns: 500_000_000,
            wait: WaitStrategy::Event,
            spin_margin_ns: 0,
            safe_damping: 20.0,
            overrun_limit: 0,
            overrun_window: 500,
            commander_id: 1,
            safety: SafetySettings::defaults(),
            stall_cycles: 8,
            fault_injection: false,
        }
    }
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

/// The non-RT ends of [`RtChannels`].
pub struct RtChannelEnds {
    /// Timing samples from the RT thread.
    pub timing: rtrb::Consumer<CycleTiming>,
    /// Telemetry samples from the RT thread.
    pub telemetry: rtrb::Consumer<Telemetry>,
    /// Control commands to the RT thread.
    pub commands: rtrb::Producer<ControlItem>,
    /// Acknowledgements from the RT thread.
    pub acks: rtrb::Consumer<RtAck>,
}

impl RtChannels {
    /// The four rings, allocated now (before the loop runs): `timing` and `telemetry`
    /// samples, and `requests` slots each for commands in and acknowledgements out.
    pub fn with_capacities(
        timing: usize,
        telemetry: usize,
        requests: usize,
    ) -> (RtChannels, RtChannelEnds) {
        let (timing_tx, timing_rx) = rtrb::RingBuffer::new(timing);
        let (telemetry_tx, telemetry_rx) = rtrb::RingBuffer::new(telemetry);
        let (command_tx, command_rx) = rtrb::RingBuffer::new(requests);
        let (ack_tx, ack_rx) = rtrb::RingBuffer::new(requests);
        (
            RtChannels {
                timing: timing_tx,
                telemetry: telemetry_tx,
                commands: command_rx,
                acks: ack_tx,
            },
            RtChannelEnds {
                timing: timing_rx,
                telemetry: telemetry_rx,
                commands: command_tx,
                acks: ack_rx,
            },
        )
    }
}

/// The RT loop and all its preallocated buffers.
pub struct RtLoop<P: LoopPorts = RtPorts> {
    ports: P,
    robot: RobotDescription,
    plugins: PluginHost,
    shared: Arc<Shared>,
    channels: RtChannels,
    cfg: LoopConfig,
    dynamics: Dynamics,
    telemetry: Telemetry,
    /// The HAL link: epoch, sequences, watchdog.
    link: HalLink,
    /// The daemon hold (active whenever no plugin commands the joints).
    hold: DaemonHold,
    /// The final torque-rate limiter.
    limiter: RateLimiter,
    /// Overrun escalation.
    overrun: Overrun,
    /// Items waiting for their HAL time.
    scheduled: Schedule,
    /// HAL time (s) at which the expiring drive command ([`RtCommand::DriveFor`]) ends, if one
    /// is in force.
    drive_expires_at_s: Option<f64>,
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
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    tau: [f64; MAX_JOINTS],
    /// Torque the HAL applied last cycle (its `applied_effort`, or the measured effort from a
    /// HAL that reports no applied efforts), model order, N·m.
    applied: [f64; MAX_JOINTS],
    out: [JointSetpoint; MAX_JOINTS],
}

/// `sleep_then_spin`: how long past the HAL's expected publish time the RT thread polls
/// before it falls back to the event (a HAL that is this late is late anyway; the event then
/// wakes the thread without burning the core).
pub const SPIN_LIMIT_NS: u64 = 200_000;

/// Result of waiting for a state sample.
enum Wait {
    /// A sample is in `self.state`; the time the thread had it, ns.
    Sample(u64),
    /// Nothing arrived before the wait, which was to end at this time (ns), ended.
    Nothing(u64),
}

/// What the check phase decided for a received sample.
enum Checked {
    /// Not answered (old or repeated, not mappable yet, nothing to hold yet).
    NoAnswer,
    /// Valid and mapped: the plugins (or the hold) compute the command.
    Compute(JointMap, bool),
    /// Not valid, with a posture to hold: hold at it (`final_stage` without a measurement).
    HoldLast(JointMap),
    /// The HAL's joints do not match the model: the safe command for `n_hal` joints.
    Safe(usize),
}

impl<P: LoopPorts> RtLoop<P> {
    /// Builds the loop (allocation happens here, never in [`RtLoop::run`]'s cycles).
    pub fn new(
        ports: P,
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
            plugins: PluginHost::new(plugins),
            shared,
            channels,
            cfg,
            dynamics,
            telemetry: Telemetry::zeroed(),
            link: HalLink::new(cfg.period_ns),
            hold,
            limiter,
            overrun: Overrun::new(cfg.overrun_limit, cfg.overrun_window),
            scheduled: Schedule::default(),
            drive_expires_at_s: None,
            next_cause: HoldCause::Idle,
            next_joint: u32::MAX,
            hal_normal_seen: false,
            have_posture: false,
            joints_unhealthy: false,
            armed_rt_fault: 0,
            map_fault: false,
            state: RobotState::zeroed(),
            command: JointCommand::zeroed(),
            list: JointList::zeroed(),
            map: None,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
            applied: [0.0; MAX_JOINTS],
            out: [JointSetpoint::OFF; MAX_JOINTS],
        }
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
    ///
    /// A sample's cycle runs in named phases: **read** ([`RtLoop::wait_for_state`]) →
    /// **check** (link, schedule, mapping, validity, safety checks) → **compute** (plugins or
    /// hold) → **assemble** (limits, HAL order) → **publish** (stamp, send, timing, overrun
    /// escalation).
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
            .store(self.ports.now_ns(), Ordering::Relaxed);
        self.apply_commands();
        match self.wait_for_state() {
            Wait::Sample(wake_ns) => self.cycle(wake_ns),
            Wait::Nothing(wait_end_ns) => self.check_hal_silence(wait_end_ns),
        }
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

    /// The loop's ports (replay feeds recorded states through them between iterations).
    pub fn ports_mut(&mut self) -> &mut P {
        &mut self.ports
    }

    // ---- the cycle ---------------------------------------------------------------------------

    /// One sample's cycle: check → compute → assemble → publish.
    fn cycle(&mut self, wake_ns: u64) {
        let (map, measured) = match self.check(wake_ns) {
            Checked::NoAnswer => return,
            Checked::Safe(n_hal) => {
                command::assemble_safe(&mut self.command, n_hal, self.cfg.safe_damping);
                self.publish(wake_ns);
                return;
            }
            Checked::Compute(map, stalled) => {
                self.compute(&map, stalled);
                (map, true)
            }
            Checked::HoldLast(map) => (map, false),
        };
        self.final_stage(&map, measured);
        self.assemble(&map);
        self.publish(wake_ns);
    }

    // ---- check -------------------------------------------------------------------------------

    /// The check phase: the HAL link (epoch, sequence, gaps), the requests due at this state,
    /// the joint map, the sample's validity; for a valid mapped sample its values in model
    /// order.
    fn check(&mut self, wake_ns: u64) -> Checked {
        let header = self.state.header;
        let kind = self.link.receive(&header, wake_ns);
        self.shared
            .hal_mode
            .store(header.hal_mode, Ordering::Relaxed);

        let mut stalled = false;
        match kind {
            SampleKind::NewEpoch => self.new_epoch(header.hal_epoch),
            SampleKind::Old => return Checked::NoAnswer,
            SampleKind::Next { gap } => {
                if gap > 0 {
                    self.shared.skipped_states.fetch_add(gap, Ordering::Relaxed);
                    // Before the first answer of this epoch the HAL counts unanswered cycles as
                    // "before the first command", not as misses: so does the daemon.
                    if self.link.answered {
                        self.add_misses(gap);
                        stalled = gap >= self.cfg.stall_cycles as u64;
                    }
                }
            }
        }
        self.link.accept(header.sequence);
        let now_s = if header.hal_time_s.is_finite() {
            header.hal_time_s
        } else {
            0.0
        };
        self.apply_due(now_s);
        self.expire_drive(now_s);
        self.link.present = true;
        if self.map.is_none() {
            self.try_map();
        }

        let n_hal = (header.joint_count as usize).min(MAX_JOINTS);
        let valid = header.schema_version == SCHEMA_VERSION && state_is_finite(&self.state, n_hal);
        let mapped = self.map.filter(|m| m.count <= n_hal);
        match (valid, mapped) {
            (true, Some(map)) => {
                self.set_state(LoopState::Running);
                self.read_joints(&map);
                Checked::Compute(map, stalled)
            }
            (false, Some(map)) if self.have_posture => {
                // A NaN/inf sample: a fault. Hold at the last valid posture (the HAL applies the
                // hold's joint impedance with its own measurement).
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                self.fault(HoldCause::NonFiniteState, u32::MAX);
                Checked::HoldLast(map)
            }
            (false, _) if self.map_fault => {
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                Checked::Safe(n_hal)
            }
            (true, None) if self.map_fault => Checked::Safe(n_hal),
            (false, _) => {
                // nothing to hold yet (no valid posture in this epoch): no answer, the HAL
                // keeps its own hold instead of a damping command that would drop the torque
                self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
                Checked::NoAnswer
            }
            (true, None) => {
                // the joint list is not mapped yet (a daemon taking over a HAL in its hold): no
                // answer until it is, rather than a damping command
                Checked::NoAnswer
            }
        }
    }

    /// Copies a valid sample's joints into model order (`q`, `qd`, `tau`, `applied`).
    fn read_joints(&mut self, map: &JointMap) {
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
    }

    fn new_epoch(&mut self, epoch: u64) {
        // The first HAL's clock is the one scheduled requests were written against.
        if self.link.epoch != 0 {
            self.drop_scheduled();
        }
        self.link.start_epoch(epoch);
        self.map = None;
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
        self.plugins.new_epoch();
        self.end_expiring_drive();
        self.set_state(LoopState::WaitingForHal);
    }

    fn try_map(&mut self) {
        // A lockstep HAL waits for our answer, so waiting a little for its joint list (published
        // just before its first state) makes the first cycles, and so the whole run,
        // deterministic. Only at a new epoch; never in steady state.
        let lockstep = self.state.header.flags & state_flags::LOCKSTEP != 0;
        let give_up = self.ports.now_ns() + if lockstep { 200_000_000 } else { 0 };
        loop {
            self.ports.take_joint_list(&mut self.list);
            if self.list.hal_epoch == self.link.epoch || self.ports.now_ns() >= give_up {
                break;
            }
            let t = self.ports.now_ns() + 100_000;
            self.ports.sleep_until(t);
        }
        if self.list.hal_epoch != self.link.epoch {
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

    /// No mapped joint of the current state sample reports FAULT or STALE (true before the
    /// joints are mapped: nothing to judge yet).
    fn joints_healthy(&self) -> bool {
        let Some(map) = self.map else { return true };
        (0..map.count).all(|m| {
            let h = map.model_to_hal[m] as usize;
            self.state.joints[h].status & (joint_status::FAULT | joint_status::STALE) == 0
        })
    }

    /// Faults the state itself reports: a joint FAULT/STALE, the IMU lost under a plugin that
    /// needs it, the HAL having held the robot while the daemon stalled (a sequence gap of
    /// `stall_cycles`), or the HAL in damping while the daemon commands.
    ///
    /// A joint FAULT/STALE is a fault only while a plugin commands the joints. Before that (a
    /// CAN HAL's drives come up one by one and report stale until their first TxPDO) there is
    /// nothing to latch: the daemon holds as it does when idle, and the plugins that want to
    /// start wait (`joints_unhealthy`) until every joint reports fresh feedback without a fault.
    fn safety_checks(&mut self, map: &JointMap, stalled: bool, mode: HalMode) {
        let running = self.plugins.any_running();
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
        if !imu_valid && self.plugins.running_needs_imu() {
            self.fault(HoldCause::ImuInvalid, u32::MAX);
        } else if stalled || (self.hal_normal_seen && mode == HalMode::Damp) {
            self.fault(HoldCause::HalTookOver, u32::MAX);
        }
    }

    // ---- compute -----------------------------------------------------------------------------

    /// The compute phase of a valid mapped sample: safety checks, then the plugins.
    fn compute(&mut self, map: &JointMap, stalled: bool) {
        let mode = HalMode::from_u32(self.state.header.hal_mode);
        if mode == HalMode::Normal {
            self.hal_normal_seen = true;
        }
        self.safety_checks(map, stalled, mode);
        self.run_plugins(map.count);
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
        if self.map_fault || !self.plugins.any_active() {
            return;
        }
        let input = cycle_input!(self, n);
        if self.plugins.wants_dynamics() && !self.dynamics.update(&input) {
            // The model cannot be evaluated at this state: a controller error.
            self.shared.rejected_states.fetch_add(1, Ordering::Relaxed);
            self.fault(HoldCause::ControllerError, u32::MAX);
            return;
        }
        let outcome = self.plugins.run_cycle(
            &input,
            &mut self.dynamics,
            &mut self.out[..n],
            &mut self.telemetry,
            self.joints_unhealthy,
        );
        let mut failed = outcome.failed;
        let mut trip = outcome.tripped;
        let ran = self.plugins.any_running();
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
        if outcome.changed {
            self.plugins.publish_states(&self.shared);
        }
    }

    // ---- assemble ----------------------------------------------------------------------------

    /// Model-order set-points → HAL-order command, with effort, position and rate limits.
    fn assemble(&mut self, map: &JointMap) {
        let n = map.count;
        command::assemble(
            &mut self.command,
            &self.state.header,
            map,
            &self.robot,
            &mut self.limiter,
            command::Settings {
                safe_damping: self.cfg.safe_damping,
                period_ns: self.link.period_ns,
            },
            command::CycleSetpoints {
                out: &self.out[..n],
                q: &self.q[..n],
                qd: &self.qd[..n],
                applied: &self.applied[..n],
            },
        );
    }

    // ---- publish -----------------------------------------------------------------------------

    /// Stamps and publishes the command, counts a late one, hands the timing and telemetry to
    /// the non-RT side and runs the overrun escalation.
    fn publish(&mut self, wake_ns: u64) {
        let h = self.state.header;
        let stamp = self.ports.now_ns();
        command::stamp(&mut self.command, &h, self.cfg.commander_id, stamp);
        self.ports.publish_command(&self.command);
        self.link.answered = true;
        let cycles = self.shared.cycles.fetch_add(1, Ordering::Relaxed) + 1;
        // A miss by the rule the HAL applies too (hal/src/timeout.rs): stamped after the
        // state's deadline. (States never answered are counted at the next answer, in check.)
        // A command stamped in time that reaches the HAL after its check is the HAL's late
        // arrival, not a miss: neither side can see the other's stall, both see the stamp.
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
        if self.overrun.exceeded(cycles) && !self.faulted() {
            self.fault(HoldCause::OverrunEscalation, u32::MAX);
        }
    }

    fn push_telemetry(&mut self, wake_ns: u64, publish_ns: u64) {
        let h = &self.state.header;
        self.telemetry.sequence = h.sequence;
        self.telemetry.hal_time_s = h.hal_time_s;
        self.telemetry.wake_us = wake_ns.saturating_sub(h.stamp_ns) as f64 * 1e-3;
        self.telemetry.compute_us = publish_ns.saturating_sub(wake_ns) as f64 * 1e-3;
        let _ = self.channels.telemetry.push(self.telemetry);
    }

    fn add_misses(&mut self, n: u64) {
        self.shared.deadline_misses.fetch_add(n, Ordering::Relaxed);
        self.overrun.add(n);
    }

    fn shutdown(&mut self) {
        self.shared.set_loop_state(LoopState::Stopping);
        self.stop_running();
        // No final command: a damping-only command would let the robot sink. The HAL holds
        // the last command for its hold budget, then holds the posture (HAL hold).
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
