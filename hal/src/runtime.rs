//! The HAL cycle shared by every HAL: publish state → wait for the command → timeout policy →
//! advance the robot, paced by absolute sleeps (real time) or by the daemon (lockstep).

use crate::RobotBackend;
use crate::commander::CommanderGate;
use crate::ports::{HalPorts, PortsError};
use crate::timeout::{CommandTimeout, HoldGains, TimeoutConfig, TimeoutCounters};
use chiron_ipc_types::{
    HalCause, HalDampReason, HalMode, HalStatus, JointCommand, JointList, JointSetpoint,
    MAX_JOINTS, RobotState, SCHEMA_VERSION, ServiceNames, Zeroed, random_id, state_flags,
};
use chiron_rt::clock::{monotonic_ns, sleep_until};
use chiron_rt::thread::{self as rt, RtRequest};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How a HAL runs.
#[derive(Debug, Clone)]
pub struct HalOptions {
    /// Service names (prefix) to publish under.
    pub names: ServiceNames,
    /// Control period, s (default 0.002).
    pub period_s: f64,
    /// Wait for the daemon's command each cycle instead of the wall clock.
    pub lockstep: bool,
    /// In lockstep, how long to wait for a command before the cycle counts as missed, s.
    pub lockstep_timeout_s: f64,
    /// Hold/safe policy.
    pub timeout: TimeoutConfig,
    /// Position-hold gains of HAL hold per joint (backend joint order); missing or `None`
    /// entries are damped only. Empty: no gains known, HAL damp is the only safe state.
    pub hold_gains: Vec<Option<HoldGains>>,
    /// Real-time set-up of the HAL thread.
    pub rt: RtRequest,
    /// Stop after this many cycles (None: until `stop` is set).
    pub max_cycles: Option<u64>,
    /// Seconds between published status samples.
    pub status_interval_s: f64,
}

impl Default for HalOptions {
    fn default() -> Self {
        HalOptions {
            names: ServiceNames::from_env(),
            period_s: 0.002,
            lockstep: false,
            lockstep_timeout_s: 0.05,
            timeout: TimeoutConfig::default(),
            hold_gains: Vec::new(),
            rt: RtRequest::default(),
            max_cycles: None,
            status_interval_s: 0.2,
        }
    }
}

/// What a HAL run did, printed as JSON by the HAL binaries at exit.
#[derive(Debug, Clone, Copy)]
pub struct HalSummary {
    /// The HAL epoch of this run.
    pub epoch: u64,
    /// State samples published.
    pub cycles: u64,
    /// Policy counters (applied, missed, safe entries, rejected).
    pub counters: TimeoutCounters,
    /// Cycles that started more than one period late (the HAL itself overran).
    pub overruns: u64,
    /// Commands refused by the [`CommanderGate`] (wrong schema, no or a second commander).
    pub foreign_commands: u64,
    /// Mode at exit.
    pub final_mode: HalMode,
    /// Why the HAL was not in normal operation at exit.
    pub final_cause: HalCause,
    /// Cause of the last departure from normal operation.
    pub last_cause: HalCause,
    /// Why the HAL damped instead of holding at exit.
    pub damp_reason: HalDampReason,
    /// Time in the safe episode at exit, s.
    pub safe_elapsed_s: f64,
    /// Joints with position-hold gains.
    pub hold_joints: u32,
    /// The policy's configuration.
    pub timeout: TimeoutConfig,
    /// Simulated (or HAL) time over wall time for the whole run.
    pub real_time_factor: f64,
}

impl HalSummary {
    /// One-line JSON for logs and tests.
    pub fn to_json(&self) -> String {
        format!(
            "{{\"event\":\"hal_exit\",\"epoch\":{},\"cycles\":{},\"commands_applied\":{},\"missed_commands\":{},\"late_arrivals\":{},\"cycles_before_first_command\":{},\"safe_mode_entries\":{},\"damp_entries\":{},\"rejected_commands\":{},\"foreign_commands\":{},\"overruns\":{},\"final_mode\":\"{}\",\"final_cause\":\"{}\",\"last_cause\":\"{}\",\"damp_reason\":\"{}\",\"safe_elapsed_s\":{:.3},\"hold_joints\":{},\"safe_policy\":\"{}\",\"safe_hold_s\":{},\"hold_ramp_s\":{},\"hold_feedforward\":\"{}\",\"real_time_factor\":{:.3}}}",
            self.epoch,
            self.cycles,
            self.counters.applied,
            self.counters.missed,
            self.counters.late_arrivals,
            self.counters.before_first_command,
            self.counters.safe_entries,
            self.counters.damp_entries,
            self.counters.rejected,
            self.foreign_commands,
            self.overruns,
            self.final_mode.as_str(),
            self.final_cause.as_str(),
            self.last_cause.as_str(),
            self.damp_reason.as_str(),
            self.safe_elapsed_s,
            self.hold_joints,
            self.timeout.safe_policy.as_str(),
            self.timeout.safe_hold_s,
            self.timeout.hold_ramp_s,
            self.timeout.hold_feedforward.as_str(),
            self.real_time_factor
        )
    }
}

/// Runs the HAL until `stop` is set (SIGINT/SIGTERM) or `max_cycles` is reached.
///
/// Returns an error only if the ports cannot be opened (e.g. another HAL already runs).
pub fn run<B: RobotBackend>(
    backend: &mut B,
    opts: &HalOptions,
    stop: Arc<AtomicBool>,
) -> Result<HalSummary, PortsError> {
    let epoch = random_id();
    let ports = HalPorts::open(&opts.names, &format!("chiron-hal-{}", backend.kind()))?;
    for w in rt::apply(&opts.rt) {
        tracing::warn!("{w}");
    }
    let period_ns = (opts.period_s * 1e9).round().max(1.0) as u64;
    let joint_count = backend.joints().len().min(MAX_JOINTS);

    let list = JointList::new(backend.kind(), epoch, period_ns, backend.joints());
    ports.publish_joints(&list);

    let mut policy = CommandTimeout::new(opts.timeout, opts.period_s, &opts.hold_gains);
    let mut state = RobotState::zeroed();
    let mut setpoints = [JointSetpoint::OFF; MAX_JOINTS];
    let mut status = HalStatus::zeroed();
    status.hal_epoch = epoch;
    status.hal_kind = list.hal_kind;

    let start_ns = monotonic_ns();
    let mut cycle_start = start_ns;
    let mut sequence: u64 = 0;
    let mut overruns = 0u64;
    let mut gate = CommanderGate::new();
    let status_every = ((opts.status_interval_s / opts.period_s).round() as u64).max(1);
    let lockstep_timeout = Duration::from_secs_f64(opts.lockstep_timeout_s.max(0.0));
    let mut last_status_wall = start_ns;
    let mut last_status_hal_time = 0.0;

    while !stop.load(Ordering::Relaxed) && opts.max_cycles.is_none_or(|m| sequence < m) {
        sequence += 1;
        backend.read_state(&mut state);
        let flags = state.header.flags & (state_flags::IMU_VALID | state_flags::GROUND_TRUTH_VALID);
        let hal_time_s = state.header.hal_time_s;
        let now = monotonic_ns();
        let deadline_ns = if opts.lockstep {
            now + period_ns
        } else {
            cycle_start + period_ns
        };
        let joint_flags = policy.joint_flags();
        for (j, f) in state.joints[..joint_count]
            .iter_mut()
            .zip(joint_flags.iter())
        {
            j.status |= f;
        }
        state.header = chiron_ipc_types::StateHeader {
            schema_version: SCHEMA_VERSION,
            joint_count: joint_count as u32,
            hal_epoch: epoch,
            sequence,
            stamp_ns: now,
            period_ns,
            deadline_ns,
            flags: flags
                | if opts.lockstep {
                    state_flags::LOCKSTEP
                } else {
                    0
                },
            hal_mode: policy.mode() as u32,
            missed_commands: policy.counters().missed,
            hal_time_s,
        };
        ports.publish_state(&state);
        policy.published(sequence, deadline_ns);

        // Wait for the answer: the daemon (lockstep) or the clock (real time).
        let mut fresh: Option<JointCommand> = None;
        let mode_before = policy.mode();
        let take = |c: &JointCommand,
                    fresh: &mut Option<JointCommand>,
                    policy: &mut CommandTimeout,
                    gate: &mut CommanderGate| {
            if c.header.hal_epoch != epoch || !gate.admit(&c.header, mode_before) {
                return;
            }
            policy.observe_answer(c, joint_count);
            if c.header.sequence == sequence {
                *fresh = Some(*c);
            }
        };
        if opts.lockstep {
            let give_up = monotonic_ns() + lockstep_timeout.as_nanos() as u64;
            loop {
                ports.drain_commands(|c| take(c, &mut fresh, &mut policy, &mut gate));
                if fresh.is_some() || stop.load(Ordering::Relaxed) {
                    break;
                }
                let now = monotonic_ns();
                if now >= give_up {
                    break;
                }
                ports.wait_command_event(Duration::from_nanos((give_up - now).min(period_ns)));
            }
        } else {
            sleep_until(deadline_ns);
            ports.drain_commands(|c| take(c, &mut fresh, &mut policy, &mut gate));
        }

        policy.on_cycle(
            sequence,
            deadline_ns,
            fresh.as_ref(),
            &state.joints[..joint_count],
            backend.requires_safe_mode(),
            &mut setpoints,
        );
        backend.advance(&setpoints[..joint_count], opts.period_s);

        if opts.lockstep {
            cycle_start = monotonic_ns();
        } else {
            cycle_start += period_ns;
            let now = monotonic_ns();
            if now > cycle_start + period_ns {
                // The HAL itself fell a whole period behind: count it and re-anchor.
                overruns += 1;
                cycle_start = now;
            }
        }

        if sequence.is_multiple_of(status_every) {
            let wall = monotonic_ns();
            let hal_time = state.header.hal_time_s;
            fill_status(&mut status, &policy, sequence, overruns);
            status.foreign_commands = gate.refused();
            status.real_time_factor = (hal_time - last_status_hal_time)
                / ((wall - last_status_wall) as f64 * 1e-9).max(1e-9);
            backend.fill_status(&mut status);
            ports.publish_status(&status);
            ports.publish_joints(&list);
            last_status_wall = wall;
            last_status_hal_time = hal_time;
        }
    }

    // Resolve the last cycle: give a late command a moment to arrive, then account for it.
    sleep_until(monotonic_ns() + 20_000_000);
    let mut late = None;
    let mode_before = policy.mode();
    ports.drain_commands(|c| {
        if c.header.hal_epoch == epoch
            && c.header.sequence == sequence
            && gate.admit(&c.header, mode_before)
        {
            late = Some(*c);
        }
    });
    policy.finish(late.as_ref(), joint_count);
    fill_status(&mut status, &policy, sequence, overruns);
    status.foreign_commands = gate.refused();
    backend.fill_status(&mut status);
    ports.publish_status(&status);
    let wall_s = (monotonic_ns() - start_ns) as f64 * 1e-9;
    Ok(HalSummary {
        epoch,
        cycles: sequence,
        counters: policy.counters(),
        overruns,
        foreign_commands: gate.refused(),
        final_mode: policy.mode(),
        final_cause: policy.cause(),
        last_cause: policy.last_cause(),
        damp_reason: policy.damp_reason(),
        safe_elapsed_s: policy.safe_elapsed_s(),
        hold_joints: policy.hold_joints(),
        timeout: opts.timeout,
        real_time_factor: if wall_s > 0.0 {
            state.header.hal_time_s / wall_s
        } else {
            0.0
        },
    })
}

fn fill_status(status: &mut HalStatus, policy: &CommandTimeout, cycles: u64, overruns: u64) {
    let c = policy.counters();
    status.mode = policy.mode() as u32;
    status.cause = policy.cause() as u32;
    status.last_cause = policy.last_cause() as u32;
    status.damp_reason = policy.damp_reason() as u32;
    status.safe_policy = policy.config().safe_policy as u32;
    status.hold_joints = policy.hold_joints();
    status.safe_elapsed_s = policy.safe_elapsed_s();
    status.safe_hold_s = policy.config().safe_hold_s;
    status.hold_ramp_s = policy.config().hold_ramp_s;
    status.damp_entries = c.damp_entries;
    status.cycles = cycles;
    status.commands_applied = c.applied;
    status.missed_commands = c.missed;
    status.safe_mode_entries = c.safe_entries;
    status.rejected_commands = c.rejected;
    status.overruns = overruns;
}
