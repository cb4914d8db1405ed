//! The HAL's command-timeout policy, its safe states, and its deadline-miss accounting.
//!
//! Policy, per cycle (DESIGN.md, "Safety model"):
//! * A fresh, valid command (the one answering this cycle's state) is applied:
//!   [`HalMode::Normal`]. A fresh command returns the HAL to normal from any state; the daemon
//!   is responsible for ramping in from the torque the HAL reports as applied.
//! * Without a fresh command the last applied command is held for `hold_cycles` cycles
//!   ([`HalMode::Hold`]).
//! * After that, or at once for a command with a non-finite value (unknown mode, negative gain),
//!   or when the backend reports a drive fault, the HAL enters **HAL hold** ([`HalMode::Safe`]):
//!   every joint holds the posture `q_hold` measured at entry with the robot's position-hold
//!   gains, the drive's own joint impedance `tau = tau_ff + kp (q_hold - q) - kd qd`. The gains
//!   are ramped in from the torque applied at entry `tau_0` over `hold_ramp_s`: with
//!   `s = min(1, k / N)` (k cycles since entry, N = ramp cycles) the set-point is
//!   `tau_ff = (1 - s) tau_0` ([`HoldFeedforward::None`], the default: pure drive impedance
//!   once ramped in) or `tau_0` ([`HoldFeedforward::Applied`]: the load the joint carried at
//!   entry stays as feed-forward), stiffness `s kp`, damping `s kd`. At `s = 0` this is exactly
//!   `tau_0`: the entry is bumpless, and each cycle moves the torque (at a frozen state) by at
//!   most `|tau_hold - tau_0| / N`. Joints whose stiffness is 0
//!   (velocity-driven wheels) and joints without hold gains always ramp their feed-forward out;
//!   a joint without hold gains gets damping `s · safe_damping`.
//! * After `safe_hold_s` of HAL hold, policy [`HalSafePolicy::Damp`] ramps (again over
//!   `hold_ramp_s`) down to **HAL damp** ([`HalMode::Damp`]): zero feed-forward, zero stiffness,
//!   damping `safe_damping` — a controlled descent. Policy [`HalSafePolicy::Hold`] keeps holding.
//!   A HAL whose joints have no hold gains at all is in HAL damp from the start.
//!
//! Accounting (the same rule as the daemon's, on data both sides share, so both count identical
//! misses however the machine stalls either process): cycle k is a **miss** when the command
//! answering it (echoing sequence k) carries a publish stamp later than the state's
//! `deadline_ns`, or when it is never answered — the HAL knows that once it sees an answer to a
//! later state (the daemon answers in sequence order and never goes back). A command stamped in
//! time that becomes visible only after cycle k's check is no miss of the daemon's but a
//! **late arrival** (the HAL held the previous command that cycle: the machine stalled between
//! the two processes). Cycles before the first answer are neither (no daemon was there), and the
//! cycles still unanswered when the HAL stops are left uncounted (the daemon never saw a later
//! state, so it cannot count them either).

use crate::drive::safe_setpoint;
use chiron_ipc_types::{
    HalCause, HalDampReason, HalMode, HalSafePolicy, JointCommand, JointMode, JointSetpoint,
    JointState, MAX_JOINTS, joint_status,
};

/// What HAL hold keeps as feed-forward torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldFeedforward {
    /// The torque applied at entry stays as feed-forward (the load the joint carried then: the
    /// HAL has no model, this is its estimate of gravity and contact load at the held posture).
    /// Joints with zero stiffness (wheels) still ramp it out.
    Applied,
    /// The feed-forward ramps out with the gains ramping in: pure drive impedance
    /// `tau = kp (q_hold - q) - kd qd` once the ramp is done (the robot sags by load / kp).
    None,
}

impl HoldFeedforward {
    /// Parses `applied` or `none`.
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "applied" => Some(HoldFeedforward::Applied),
            "none" => Some(HoldFeedforward::None),
            _ => None,
        }
    }

    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            HoldFeedforward::Applied => "applied",
            HoldFeedforward::None => "none",
        }
    }
}

/// Position-hold gains of one joint (the drive's joint impedance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldGains {
    /// Stiffness, N·m/rad (N/m for prismatic joints).
    pub kp: f64,
    /// Damping, N·m·s/rad (N·s/m).
    pub kd: f64,
}

/// Settings of the policy.
#[derive(Debug, Clone, Copy)]
pub struct TimeoutConfig {
    /// Cycles the last command is held before HAL hold (default 2).
    pub hold_cycles: u32,
    /// Damping of HAL damp and of joints without hold gains, N·m·s/rad (default 20).
    pub safe_damping: f64,
    /// Ramp from the applied torque into hold, and from hold down to damping, s (default 0.3).
    pub hold_ramp_s: f64,
    /// HAL hold without any daemon before `safe_policy` applies, s (default 10).
    pub safe_hold_s: f64,
    /// What happens after `safe_hold_s` (default: keep holding).
    pub safe_policy: HalSafePolicy,
    /// Feed-forward kept in hold (default: none, the drive impedance of the contract).
    pub hold_feedforward: HoldFeedforward,
}

impl Default for TimeoutConfig {
    fn default() -> Self {
        TimeoutConfig {
            hold_cycles: 2,
            safe_damping: 20.0,
            hold_ramp_s: 0.3,
            safe_hold_s: 10.0,
            safe_policy: HalSafePolicy::Hold,
            hold_feedforward: HoldFeedforward::None,
        }
    }
}

/// Counters of the policy since the HAL started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TimeoutCounters {
    /// Commands applied (fresh, on time or late).
    pub applied: u64,
    /// Cycles counted as deadline misses: answered with a stamp past the deadline, never
    /// answered (a later state was answered), or answered for another robot (wrong joint count).
    pub missed: u64,
    /// Cycles answered with a stamp in time whose command the HAL saw only after the cycle's
    /// check: not the daemon's miss, but a cycle the HAL held the previous command.
    pub late_arrivals: u64,
    /// Entries into a safe state (HAL hold, or HAL damp directly) from normal or hold-last.
    pub safe_entries: u64,
    /// Entries into HAL damp.
    pub damp_entries: u64,
    /// Joint set-points rejected (non-finite, unknown mode, negative gain) or whole commands
    /// rejected (wrong joint count).
    pub rejected: u64,
    /// Cycles that went unanswered before the first command of the right shape arrived: no
    /// daemon was there to miss them, so they are not misses (see `ever_answered`), but they
    /// are accounted for: `applied + missed + late_arrivals + before_first_command` covers every
    /// cycle but those still unanswered when the HAL stops.
    pub before_first_command: u64,
}

/// How many published cycles may wait for their answer: 1 s at 2 ms. A cycle older than that
/// is final as a miss (the daemon, if alive, counts it when it answers a later state).
const UNANSWERED_WINDOW: usize = 512;

/// The published cycles whose answer has not been seen yet: sequences `first..next`, with
/// their deadlines (ns, CLOCK_MONOTONIC) in a ring indexed by sequence.
#[derive(Debug, Clone)]
struct Unanswered {
    first: u64,
    next: u64,
    deadline_ns: [u64; UNANSWERED_WINDOW],
}

/// The command-timeout state machine of one HAL. Fixed-size: no allocation per cycle.
#[derive(Debug, Clone)]
pub struct CommandTimeout {
    config: TimeoutConfig,
    mode: HalMode,
    cause: HalCause,
    last_cause: HalCause,
    damp_reason: HalDampReason,
    cycles_without_command: u32,
    has_last: bool,
    last: [JointSetpoint; MAX_JOINTS],
    joint_flags: [u32; MAX_JOINTS],
    unanswered: Unanswered,
    /// A command has answered a cycle at least once: before that no daemon is there to miss a
    /// deadline, so nothing is counted (a HAL started before its daemon, or a daemon that
    /// answers only once it has mapped the joints).
    ever_answered: bool,
    counters: TimeoutCounters,
    /// Per joint: hold gains, if known.
    gains: [Option<HoldGains>; MAX_JOINTS],
    hold_joints: u32,
    /// Ramp length and hold time-out in cycles.
    ramp_cycles: u64,
    safe_hold_cycles: u64,
    period_s: f64,
    /// The current safe episode: started (hold posture captured) yet?
    episode_started: bool,
    /// Cycles since the episode started.
    episode_cycles: u64,
    /// Cycle of the episode at which the ramp down to damping began, if it has.
    damp_since: Option<u64>,
    q_hold: [f64; MAX_JOINTS],
    tau_entry: [f64; MAX_JOINTS],
}

impl CommandTimeout {
    /// A policy for a HAL running at `period_s` (s) whose joints have the hold gains `gains`
    /// (joint order; missing or `None` entries: damping only). It starts in its safe state
    /// (no command has ever been seen): HAL hold of the posture measured at the first cycle.
    pub fn new(config: TimeoutConfig, period_s: f64, gains: &[Option<HoldGains>]) -> Self {
        let mut g = [None; MAX_JOINTS];
        for (dst, src) in g.iter_mut().zip(gains) {
            *dst =
                src.filter(|h| h.kp.is_finite() && h.kd.is_finite() && h.kp >= 0.0 && h.kd >= 0.0);
        }
        let hold_joints = g.iter().filter(|x| x.is_some()).count() as u32;
        let period_s = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            0.002
        };
        let cycles = |s: f64| {
            if s.is_finite() && s > 0.0 {
                (s / period_s).round().max(1.0) as u64
            } else {
                1
            }
        };
        let mut p = CommandTimeout {
            config,
            mode: HalMode::Safe,
            cause: HalCause::NoCommandYet,
            last_cause: HalCause::NoCommandYet,
            damp_reason: HalDampReason::None,
            cycles_without_command: u32::MAX,
            has_last: false,
            last: [JointSetpoint::OFF; MAX_JOINTS],
            joint_flags: [0; MAX_JOINTS],
            unanswered: Unanswered {
                first: 1,
                next: 1,
                deadline_ns: [0; UNANSWERED_WINDOW],
            },
            ever_answered: false,
            counters: TimeoutCounters::default(),
            gains: g,
            hold_joints,
            ramp_cycles: cycles(config.hold_ramp_s),
            safe_hold_cycles: if config.safe_hold_s.is_finite() {
                cycles(config.safe_hold_s)
            } else {
                u64::MAX
            },
            period_s,
            episode_started: false,
            episode_cycles: 0,
            damp_since: None,
            q_hold: [0.0; MAX_JOINTS],
            tau_entry: [0.0; MAX_JOINTS],
        };
        if hold_joints == 0 {
            p.mode = HalMode::Damp;
            p.damp_reason = HalDampReason::NoHoldGains;
        }
        p
    }

    /// Current mode.
    pub fn mode(&self) -> HalMode {
        self.mode
    }

    /// Why the HAL is not in normal operation ([`HalCause::None`] in normal).
    pub fn cause(&self) -> HalCause {
        self.cause
    }

    /// Cause of the most recent departure from normal operation (kept after recovery).
    pub fn last_cause(&self) -> HalCause {
        self.last_cause
    }

    /// Why the HAL damps instead of holding ([`HalDampReason::None`] unless in HAL damp).
    pub fn damp_reason(&self) -> HalDampReason {
        self.damp_reason
    }

    /// The configuration.
    pub fn config(&self) -> &TimeoutConfig {
        &self.config
    }

    /// Joints with hold gains.
    pub fn hold_joints(&self) -> u32 {
        self.hold_joints
    }

    /// Time in the current safe episode, s (0 outside one).
    pub fn safe_elapsed_s(&self) -> f64 {
        if matches!(self.mode, HalMode::Safe | HalMode::Damp) && self.episode_started {
            self.episode_cycles as f64 * self.period_s
        } else {
            0.0
        }
    }

    /// The posture held in the current safe episode, rad (joint order; meaningful in hold).
    pub fn hold_posture(&self) -> &[f64; MAX_JOINTS] {
        &self.q_hold
    }

    /// Counters so far.
    pub fn counters(&self) -> TimeoutCounters {
        self.counters
    }

    /// Per-joint status bits ([`joint_status::SAFE`], [`joint_status::COMMAND_REJECTED`]) of the
    /// last cycle.
    pub fn joint_flags(&self) -> &[u32; MAX_JOINTS] {
        &self.joint_flags
    }

    /// Registers cycle `sequence` (its state just published, deadline `deadline_ns`) as waiting
    /// for its answer. Idempotent; call it before looking for the answer (the runtime does so
    /// right after publishing, [`CommandTimeout::on_cycle`] again for callers that do not).
    pub fn published(&mut self, sequence: u64, deadline_ns: u64) {
        if sequence < self.unanswered.next {
            return;
        }
        if self.unanswered.first == self.unanswered.next {
            // nothing waits: the window starts here (a HAL starting at another sequence)
            self.unanswered.first = sequence;
            self.unanswered.next = sequence;
        }
        let skipped = sequence - self.unanswered.next;
        if skipped >= UNANSWERED_WINDOW as u64 {
            // the caller skipped more than the window: all waiting cycles are final
            let waiting = self.unanswered.next - self.unanswered.first;
            self.count_unanswered(waiting + skipped);
            self.unanswered.first = sequence;
            self.unanswered.next = sequence;
        }
        let u = &mut self.unanswered;
        while u.next < sequence {
            // cycles the caller skipped: waiting like any other, with no deadline recorded (an
            // answer to one counts as a miss)
            u.deadline_ns[(u.next as usize) % UNANSWERED_WINDOW] = 0;
            u.next += 1;
        }
        u.deadline_ns[(sequence as usize) % UNANSWERED_WINDOW] = deadline_ns;
        u.next = sequence + 1;
        let overflow = (u.next - u.first).saturating_sub(UNANSWERED_WINDOW as u64);
        u.first += overflow;
        self.count_unanswered(overflow);
    }

    /// Offers a command (this HAL's epoch, admitted by the commander gate) for the miss
    /// accounting: it settles its own cycle (in time, late arrival, or miss) and every earlier
    /// cycle still waiting (never answered: misses). A command for a cycle already settled, or
    /// not yet published, changes nothing. `joint_count` is this robot's.
    pub fn observe_answer(&mut self, cmd: &JointCommand, joint_count: usize) {
        let s = cmd.header.sequence;
        let (first, next) = (self.unanswered.first, self.unanswered.next);
        if s < first || s >= next {
            return;
        }
        self.count_unanswered(s - first);
        let deadline = self.unanswered.deadline_ns[(s as usize) % UNANSWERED_WINDOW];
        self.ever_answered = true;
        if cmd.header.joint_count as usize != joint_count || cmd.header.stamp_ns > deadline {
            self.counters.missed += 1;
        } else if s + 1 < next {
            // the HAL has published a later state since: this cycle's check did not see it
            self.counters.late_arrivals += 1;
        }
        self.unanswered.first = s + 1;
    }

    /// `n` cycles that will never be answered: misses once a daemon has answered, else cycles
    /// before the first command.
    fn count_unanswered(&mut self, n: u64) {
        if self.ever_answered {
            self.counters.missed += n;
        } else {
            self.counters.before_first_command += n;
        }
    }

    /// Runs the policy for cycle `sequence` (its state had deadline `deadline_ns`) with the
    /// command answering it, if one was seen, and writes the set-points to apply into `out`
    /// (one per entry of `measured`, the joint states published this cycle: positions,
    /// velocities and `applied_effort`, the torque applied last cycle). `force_safe` (a drive
    /// fault) puts the HAL in hold even under a fresh command. Returns the mode.
    pub fn on_cycle(
        &mut self,
        sequence: u64,
        deadline_ns: u64,
        fresh: Option<&JointCommand>,
        measured: &[JointState],
        force_safe: bool,
        out: &mut [JointSetpoint],
    ) -> HalMode {
        let joint_count = measured.len();
        let n = joint_count.min(MAX_JOINTS).min(out.len());
        self.published(sequence, deadline_ns);
        let fresh = fresh.filter(|c| c.header.sequence == sequence);
        if let Some(cmd) = fresh {
            self.observe_answer(cmd, joint_count);
        }
        // The cause of a safe state entered this cycle, if any.
        let mut safe_cause = None;
        match fresh {
            Some(cmd) if cmd.header.joint_count as usize != joint_count => {
                // A command for another robot: never applied (and a miss, see
                // `observe_answer`).
                self.counters.rejected += 1;
                safe_cause = self.no_command(n, out, HalCause::WrongJointCount);
            }
            Some(cmd) => {
                let mut valid = true;
                for i in 0..n {
                    if cmd.joints[i].is_valid() {
                        self.joint_flags[i] = 0;
                    } else {
                        self.counters.rejected += 1;
                        self.joint_flags[i] = joint_status::COMMAND_REJECTED;
                        valid = false;
                    }
                }
                if valid && force_safe {
                    // The daemon is alive, but the hardware asks for the safe state: the
                    // command is not applied (nor kept to be held).
                    self.cycles_without_command = 0;
                    self.has_last = false;
                } else if valid {
                    self.counters.applied += 1;
                    self.cycles_without_command = 0;
                    self.has_last = true;
                    self.mode = HalMode::Normal;
                    self.cause = HalCause::None;
                    self.damp_reason = HalDampReason::None;
                    self.episode_started = false;
                    out[..n].copy_from_slice(&cmd.joints[..n]);
                    self.last[..n].copy_from_slice(&cmd.joints[..n]);
                } else {
                    // Not applied: the last valid command is not held either (the daemon is
                    // producing garbage); hold the posture.
                    self.has_last = false;
                    safe_cause = Some(HalCause::NonFiniteCommand);
                }
            }
            None => {
                let cause = if self.counters.applied == 0 {
                    HalCause::NoCommandYet
                } else {
                    HalCause::DaemonSilent
                };
                safe_cause = self.no_command(n, out, cause);
            }
        }
        if force_safe {
            safe_cause = Some(HalCause::DriveFault);
        }
        if let Some(cause) = safe_cause {
            self.safe_cycle(cause, measured, n, out);
        }
        self.mode
    }

    /// Settles what it can at shutdown: `late` is a command seen after the last check. Cycles
    /// still unanswered then are left uncounted (the daemon never saw a later state, so it
    /// cannot count them either).
    pub fn finish(&mut self, late: Option<&JointCommand>, joint_count: usize) {
        if let Some(cmd) = late {
            self.observe_answer(cmd, joint_count);
        }
        self.unanswered.first = self.unanswered.next;
    }

    /// No usable command this cycle: hold the last one within the budget (returns `None`),
    /// else the cause of the safe state.
    fn no_command(
        &mut self,
        n: usize,
        out: &mut [JointSetpoint],
        cause: HalCause,
    ) -> Option<HalCause> {
        self.cycles_without_command = self.cycles_without_command.saturating_add(1);
        if self.has_last
            && self.cycles_without_command <= self.config.hold_cycles
            && self.mode != HalMode::Safe
            && self.mode != HalMode::Damp
        {
            self.mode = HalMode::Hold;
            out[..n].copy_from_slice(&self.last[..n]);
            for f in self.joint_flags[..n].iter_mut() {
                *f &= !joint_status::SAFE;
            }
            None
        } else {
            Some(cause)
        }
    }

    /// One cycle of the safe state (HAL hold, the ramp down, HAL damp) for `cause`.
    fn safe_cycle(
        &mut self,
        cause: HalCause,
        measured: &[JointState],
        n: usize,
        out: &mut [JointSetpoint],
    ) {
        let entering = !matches!(self.mode, HalMode::Safe | HalMode::Damp);
        if entering {
            self.counters.safe_entries += 1;
        }
        if entering || !self.episode_started {
            // Capture the posture and the applied torque: the start of the ramp.
            self.episode_started = true;
            self.episode_cycles = 0;
            self.damp_since = None;
            for (i, m) in measured.iter().enumerate().take(n) {
                self.q_hold[i] = m.position;
                self.tau_entry[i] = if m.applied_effort.is_finite() {
                    m.applied_effort
                } else {
                    0.0
                };
            }
            if self.hold_joints == 0 {
                self.damp_reason = HalDampReason::NoHoldGains;
                if entering {
                    self.counters.damp_entries += 1;
                }
                self.mode = HalMode::Damp;
            } else {
                self.damp_reason = HalDampReason::None;
                self.mode = HalMode::Safe;
            }
        }
        self.cause = cause;
        self.last_cause = cause;
        self.episode_cycles = self.episode_cycles.saturating_add(1);
        if self.mode == HalMode::Safe
            && self.config.safe_policy == HalSafePolicy::Damp
            && self.damp_since.is_none()
            && self.episode_cycles > self.safe_hold_cycles
        {
            self.damp_since = Some(self.episode_cycles);
            self.mode = HalMode::Damp;
            self.damp_reason = HalDampReason::HoldTimeout;
            self.counters.damp_entries += 1;
        }
        let ramp = self.ramp_cycles as f64;
        let s_in = (self.episode_cycles as f64 / ramp).min(1.0);
        // Ramp down to damping (policy damp after safe_hold_s); without any hold gains the
        // "hold" below is itself damping and its ramp-in is the descent's.
        let s_down = match self.damp_since {
            Some(k) => ((self.episode_cycles - k + 1) as f64 / ramp).min(1.0),
            None => 0.0,
        };
        let damp = self.config.safe_damping;
        for (i, o) in out.iter_mut().enumerate().take(n) {
            let tau0 = self.tau_entry[i];
            let q_hold = self.q_hold[i];
            let hold = match self.gains[i] {
                Some(g) if q_hold.is_finite() && self.hold_joints > 0 => {
                    let keep_ff =
                        self.config.hold_feedforward == HoldFeedforward::Applied && g.kp > 0.0;
                    JointSetpoint {
                        mode: JointMode::Impedance as u32,
                        reserved: 0,
                        tau_ff: if keep_ff { tau0 } else { (1.0 - s_in) * tau0 },
                        q_ref: q_hold,
                        qd_ref: 0.0,
                        kp: s_in * g.kp,
                        kd: s_in * g.kd,
                    }
                }
                _ => JointSetpoint {
                    tau_ff: (1.0 - s_in) * tau0,
                    q_ref: if q_hold.is_finite() { q_hold } else { 0.0 },
                    kd: s_in * self.config.safe_damping,
                    ..safe_setpoint(0.0)
                },
            };
            *o = JointSetpoint {
                tau_ff: (1.0 - s_down) * hold.tau_ff,
                kp: (1.0 - s_down) * hold.kp,
                kd: (1.0 - s_down) * hold.kd + s_down * damp,
                ..hold
            };
            self.joint_flags[i] |= joint_status::SAFE;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::joint_effort;
    use chiron_ipc_types::{JointMode, Zeroed};

    fn cmd(seq: u64, stamp: u64, n: u32, tau: f64) -> JointCommand {
        let mut c = JointCommand::zeroed();
        c.header.sequence = seq;
        c.header.stamp_ns = stamp;
        c.header.joint_count = n;
        for j in 0..n as usize {
            c.joints[j] = JointSetpoint {
                mode: JointMode::Torque as u32,
                tau_ff: tau,
                ..JointSetpoint::OFF
            };
        }
        c
    }

    fn js(n: usize, q: f64, applied: f64) -> Vec<JointState> {
        (0..n)
            .map(|_| JointState {
                position: q,
                velocity: 0.0,
                effort: applied,
                applied_effort: applied,
                status: 0,
                reserved: 0,
            })
            .collect()
    }

    const G: Option<HoldGains> = Some(HoldGains {
        kp: 3000.0,
        kd: 30.0,
    });

    fn cfg(hold_cycles: u32, safe_damping: f64) -> TimeoutConfig {
        TimeoutConfig {
            hold_cycles,
            safe_damping,
            ..TimeoutConfig::default()
        }
    }

    /// HAL hold keeping feed-forward `ff`.
    fn feedforward(ff: HoldFeedforward) -> TimeoutConfig {
        TimeoutConfig {
            hold_feedforward: ff,
            ..TimeoutConfig::default()
        }
    }

    /// HAL hold keeping feed-forward `ff`, then `policy` after 1 s of it (`safe_hold_s`).
    fn hold_1_s(ff: HoldFeedforward, policy: HalSafePolicy) -> TimeoutConfig {
        TimeoutConfig {
            safe_hold_s: 1.0,
            safe_policy: policy,
            ..feedforward(ff)
        }
    }

    /// The policy at 2 ms for one joint per entry of `gains`, and its set-point output.
    fn policy(
        config: TimeoutConfig,
        gains: &[Option<HoldGains>],
    ) -> (CommandTimeout, [JointSetpoint; MAX_JOINTS]) {
        (
            CommandTimeout::new(config, 0.002, gains),
            [JointSetpoint::OFF; MAX_JOINTS],
        )
    }

    /// The default policy for one joint at rest (the returned states), after a command of
    /// `tau` N·m that arrived in time for cycle 1 (stamp 50 ns, deadline 100 ns).
    fn commanded_once(tau: f64) -> (CommandTimeout, [JointSetpoint; MAX_JOINTS], Vec<JointState>) {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G]);
        let m = js(1, 0.0, 0.0);
        p.on_cycle(1, 100, Some(&cmd(1, 50, 1, tau)), &m, false, &mut out);
        (p, out, m)
    }

    /// The policy at 2 ms for one joint with the gains [`G`].
    fn one_joint(config: TimeoutConfig) -> CommandTimeout {
        CommandTimeout::new(config, 0.002, &[G])
    }

    #[test]
    fn hold_then_safe_then_resume() {
        let (mut p, mut out) = policy(cfg(2, 5.0), &[G; 3]);
        let m = js(3, 0.1, 7.0);
        assert_eq!(
            p.on_cycle(1, 100, Some(&cmd(1, 50, 3, 7.0)), &m, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(out[2].tau_ff, 7.0);
        assert_eq!(p.cause(), HalCause::None);
        assert_eq!(p.on_cycle(2, 200, None, &m, false, &mut out), HalMode::Hold);
        assert_eq!(out[2].tau_ff, 7.0);
        assert_eq!(p.on_cycle(3, 300, None, &m, false, &mut out), HalMode::Hold);
        assert_eq!(p.on_cycle(4, 400, None, &m, false, &mut out), HalMode::Safe);
        assert_eq!(p.cause(), HalCause::DaemonSilent);
        // Hold: impedance at the measured posture, starting from the applied torque.
        assert_eq!(out[0].mode, JointMode::Impedance as u32);
        assert_eq!(out[0].q_ref, 0.1);
        assert!((joint_effort(&out[0], 0.1, 0.0, 100.0) - 7.0).abs() <= 7.0 / 150.0 + 1e-12);
        assert_ne!(p.joint_flags()[0] & joint_status::SAFE, 0);
        assert_eq!(p.on_cycle(5, 500, None, &m, false, &mut out), HalMode::Safe);
        assert_eq!(
            p.on_cycle(6, 600, Some(&cmd(6, 550, 3, 1.0)), &m, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(out[1].tau_ff, 1.0);
        assert_eq!(p.cause(), HalCause::None);
        assert_eq!(p.last_cause(), HalCause::DaemonSilent);
        assert_eq!(p.joint_flags()[0] & joint_status::SAFE, 0);
        let c = p.counters();
        assert_eq!((c.applied, c.missed, c.safe_entries), (2, 4, 1));
    }

    #[test]
    fn starts_in_hold_without_any_command() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G; 2]);
        assert_eq!(
            p.on_cycle(1, 100, None, &js(2, 0.3, 0.0), false, &mut out),
            HalMode::Safe
        );
        assert_eq!(p.cause(), HalCause::NoCommandYet);
        assert_eq!(out[1].q_ref, 0.3);
        assert_eq!(p.counters().safe_entries, 0, "the start is not an entry");
    }

    #[test]
    fn cycles_before_the_first_command_are_accounted_for_but_not_missed() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G; 2]);
        let m = js(2, 0.3, 0.0);
        for k in 1..=3 {
            p.on_cycle(k, k * 100, None, &m, false, &mut out);
        }
        p.on_cycle(4, 400, Some(&cmd(4, 350, 2, 1.0)), &m, false, &mut out);
        p.on_cycle(5, 500, None, &m, false, &mut out);
        p.on_cycle(6, 600, Some(&cmd(6, 550, 2, 1.0)), &m, false, &mut out);
        let c = p.counters();
        // cycles 1-3: before the first command; 4, 6: applied; 5: the daemon missed it
        assert_eq!((c.before_first_command, c.applied, c.missed), (3, 2, 1));
    }

    #[test]
    fn no_hold_gains_means_damping_only() {
        let (mut p, mut out) = policy(cfg(2, 4.0), &[]);
        assert_eq!(p.mode(), HalMode::Damp);
        assert_eq!(p.damp_reason(), HalDampReason::NoHoldGains);
        let m = js(1, 0.5, 10.0);
        p.on_cycle(1, 100, Some(&cmd(1, 0, 1, 10.0)), &m, false, &mut out);
        for k in 2..400 {
            assert_eq!(
                p.on_cycle(k, 100 * k, None, &m, false, &mut out),
                if k <= 3 { HalMode::Hold } else { HalMode::Damp }
            );
        }
        // Ramp finished: pure damping.
        assert_eq!((out[0].tau_ff, out[0].kp, out[0].kd), (0.0, 0.0, 4.0));
        assert_eq!(p.counters().damp_entries, 1);
    }

    /// Simulates one joint (inertia + gravity-like constant load) under the policy, applying the
    /// drive law once per cycle, and returns the applied torques.
    fn run_joint(
        p: &mut CommandTimeout,
        commanded_until: u64,
        cycles: u64,
        load: f64,
        inertia: f64,
    ) -> (Vec<f64>, Vec<HalMode>, f64) {
        let (mut q, mut qd, mut applied) = (0.2, 0.0, load);
        let dt = 0.002;
        let mut torques = Vec::new();
        let mut modes = Vec::new();
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        for k in 1..=cycles {
            let m = [JointState {
                position: q,
                velocity: qd,
                effort: applied,
                applied_effort: applied,
                status: 0,
                reserved: 0,
            }];
            // The "daemon": joint impedance at 0.2 rad plus the load compensation.
            let mut c = cmd(k, 0, 1, load);
            c.joints[0] = JointSetpoint {
                mode: JointMode::Impedance as u32,
                reserved: 0,
                tau_ff: load,
                q_ref: 0.2,
                qd_ref: 0.0,
                kp: 500.0,
                kd: 20.0,
            };
            let fresh = (k <= commanded_until).then_some(&c);
            modes.push(p.on_cycle(k, 0, fresh, &m, false, &mut out));
            applied = joint_effort(&out[0], q, qd, 1000.0);
            torques.push(applied);
            let qdd = (applied - load) / inertia;
            qd += qdd * dt;
            q += qd * dt;
        }
        (torques, modes, q)
    }

    fn max_step(t: &[f64]) -> f64 {
        t.windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn hold_entry_is_continuous_and_holds_the_posture() {
        // Load 150 N·m (gravity on a knee): the daemon carried it; then it goes silent.
        let mut p = one_joint(feedforward(HoldFeedforward::Applied));
        let (t, modes, q) = run_joint(&mut p, 500, 3000, 150.0, 2.0);
        assert_eq!(modes[499], HalMode::Normal);
        assert_eq!(modes[2999], HalMode::Safe);
        let step = max_step(&t[490..]);
        assert!(step < 0.5, "largest per-cycle step {step} N·m");
        assert!((q - 0.2).abs() < 0.005, "posture drifted to {q}");
    }

    #[test]
    fn hold_without_feedforward_ramps_continuously_and_sags_by_load_over_kp() {
        let mut p = one_joint(feedforward(HoldFeedforward::None));
        let (_, _, q) = run_joint(&mut p, 500, 3000, 150.0, 2.0);
        // Steady state: kp (q_hold - q) = load → q = 0.2 - 150/3000. (The closed-loop torque
        // steps of this toy joint, lightly damped at kp 3000 / 2 kg·m², include its own
        // oscillation; the ramp's bound is checked at a frozen state below.)
        assert!((q - (0.2 - 0.05)).abs() < 0.005, "q {q}");
    }

    /// Applies the policy at a frozen joint state and returns the drive-law torque per cycle.
    fn frozen_torques(p: &mut CommandTimeout, q: f64, qd: f64, tau0: f64, cycles: u64) -> Vec<f64> {
        let m = [JointState {
            position: q,
            velocity: qd,
            effort: tau0,
            applied_effort: tau0,
            status: 0,
            reserved: 0,
        }];
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        let mut t = vec![tau0];
        p.on_cycle(1, 0, Some(&cmd(1, 0, 1, tau0)), &m, false, &mut out);
        for k in 2..=cycles {
            p.on_cycle(k, 0, None, &m, false, &mut out);
            t.push(joint_effort(&out[0], q, qd, 1000.0));
        }
        t
    }

    #[test]
    fn every_ramp_moves_the_torque_by_at_most_its_span_over_the_ramp_cycles() {
        // 0.3 s at 2 ms = 150 cycles; at a frozen state the hold target is
        // tau_ff - kd qd, the damp target -safe_damping qd.
        let (q, qd, tau0) = (0.2, 0.5, 150.0);
        for ff in [HoldFeedforward::Applied, HoldFeedforward::None] {
            let mut p = one_joint(hold_1_s(ff, HalSafePolicy::Damp));
            let t = frozen_torques(&mut p, q, qd, tau0, 2000);
            let hold_target = if ff == HoldFeedforward::Applied {
                tau0
            } else {
                0.0
            } - 30.0 * qd;
            let damp_target = -20.0 * qd;
            let bound = ((hold_target - tau0)
                .abs()
                .max((damp_target - hold_target).abs()))
                / 150.0;
            let step = max_step(&t);
            assert!(step <= bound + 1e-9, "{ff:?}: step {step} N·m > {bound}");
            assert!(
                (t[400] - hold_target).abs() < 1e-9,
                "{ff:?}: held {}",
                t[400]
            );
            assert!(
                (t[1999] - damp_target).abs() < 1e-9,
                "{ff:?}: damped {}",
                t[1999]
            );
        }
    }

    #[test]
    fn policy_damp_ramps_down_to_damping_after_safe_hold_s() {
        let mut p = one_joint(hold_1_s(HoldFeedforward::None, HalSafePolicy::Damp));
        // Commanded 1 s, silent 3 s (hold for 1 s, then the ramp down, then damping).
        let (t, modes, _) = run_joint(&mut p, 500, 2500, 0.0, 2.0);
        let hold_start = modes.iter().position(|m| *m == HalMode::Safe).unwrap();
        assert_eq!(hold_start, 502, "2 cycles of hold-last, then HAL hold");
        let damp_start = modes.iter().position(|m| *m == HalMode::Damp).unwrap();
        assert_eq!(damp_start - hold_start, 500, "1 s of hold at 2 ms");
        assert_eq!(modes[2499], HalMode::Damp);
        assert_eq!(p.damp_reason(), HalDampReason::HoldTimeout);
        assert_eq!(p.cause(), HalCause::DaemonSilent);
        assert!(max_step(&t[490..]) < 0.5);
        assert_eq!(p.counters().damp_entries, 1);
    }

    #[test]
    fn policy_damp_with_a_load_gives_way_after_the_hold() {
        let mut p = one_joint(hold_1_s(HoldFeedforward::Applied, HalSafePolicy::Damp));
        let (t, modes, q) = run_joint(&mut p, 500, 2500, 150.0, 20.0);
        // The hold itself (before the ramp down) stays continuous: the joint does not move.
        let damp_start = modes.iter().position(|m| *m == HalMode::Damp).unwrap();
        let step = max_step(&t[490..damp_start]);
        assert!(step < 0.5, "largest per-cycle step in hold {step} N·m");
        // Damping only under a 150 N·m load: the joint gives way (a controlled descent).
        assert!(q < 0.0, "q {q}");
    }

    #[test]
    fn policy_hold_keeps_holding_past_safe_hold_s() {
        let mut p = one_joint(hold_1_s(HoldFeedforward::Applied, HalSafePolicy::Hold));
        let (_, modes, q) = run_joint(&mut p, 500, 3000, 150.0, 2.0);
        assert!(modes[600..].iter().all(|m| *m == HalMode::Safe));
        assert!((q - 0.2).abs() < 0.005, "q {q}");
        assert!(p.safe_elapsed_s() > 4.9, "{}", p.safe_elapsed_s());
        assert_eq!(p.counters().damp_entries, 0);
    }

    #[test]
    fn stale_sequence_is_not_fresh() {
        let (mut p, mut out, m) = commanded_once(1.0);
        assert_eq!(
            p.on_cycle(2, 200, Some(&cmd(1, 50, 1, 1.0)), &m, false, &mut out),
            HalMode::Hold
        );
    }

    #[test]
    fn a_stall_of_both_processes_counts_what_the_daemon_counts() {
        // The daemon's rule (daemon/src/rt_loop): a miss per state it never answered (the gap
        // before its next answer) and per answer stamped past its state's deadline.
        let (mut p, mut out, m) = commanded_once(0.0);
        // the daemon stalls: states 2-5 go out unanswered, the HAL holds the last command
        for k in 2..=5 {
            p.published(k, k * 100);
            p.on_cycle(k, k * 100, None, &m, false, &mut out);
        }
        // the machine stalls the HAL too: it publishes 6, and only then sees the daemon's
        // answer to 5 (stamped late: daemon gap 2-4 = 3 misses, late stamp 1) and to 6
        // (stamped in time, no miss)
        p.published(6, 600);
        p.observe_answer(&cmd(5, 550, 1, 0.0), 1);
        p.on_cycle(6, 600, Some(&cmd(6, 590, 1, 0.0)), &m, false, &mut out);
        assert_eq!(p.counters().missed, 4);
        assert_eq!(p.counters().late_arrivals, 0);
        // an answer to an already settled cycle (duplicate, or older) changes nothing
        p.observe_answer(&cmd(4, 0, 1, 0.0), 1);
        p.observe_answer(&cmd(6, 10_000, 1, 0.0), 1);
        assert_eq!(p.counters().missed, 4);
        // unanswered at shutdown: uncounted, as the daemon never saw a later state
        p.published(7, 700);
        p.on_cycle(7, 700, None, &m, false, &mut out);
        p.finish(None, 1);
        assert_eq!(p.counters().missed, 4);
    }

    #[test]
    fn a_silent_daemon_is_counted_once_its_window_is_full() {
        let (mut p, mut out, m) = commanded_once(0.0);
        let w = UNANSWERED_WINDOW as u64;
        for k in 2..=w + 11 {
            p.on_cycle(k, k * 100, None, &m, false, &mut out);
        }
        // cycles 2..=w+11 wait, at most `w` of them: the 10 oldest are final
        assert_eq!(p.counters().missed, 10);
    }

    #[test]
    fn late_stamp_is_a_miss_but_applied() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G]);
        let (c, m) = (cmd(1, 150, 1, 2.0), js(1, 0.0, 0.0));
        assert_eq!(
            p.on_cycle(1, 100, Some(&c), &m, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(p.counters().missed, 1);
        assert_eq!(out[0].tau_ff, 2.0);
    }

    #[test]
    fn in_time_command_seen_one_check_late_is_not_a_miss() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G]);
        let m = js(1, 0.0, 0.0);
        p.on_cycle(1, 100, None, &m, false, &mut out);
        // the runtime's order: state 2 published, then the drain sees cycle 1's answer
        p.published(2, 200);
        p.observe_answer(&cmd(1, 99, 1, 0.0), 1);
        p.on_cycle(2, 200, Some(&cmd(2, 150, 1, 0.0)), &m, false, &mut out);
        assert_eq!(p.counters().missed, 0);
        assert_eq!(p.counters().late_arrivals, 1);
        // Never answered: final at the next check.
        p.on_cycle(3, 300, None, &m, false, &mut out);
        p.on_cycle(4, 400, Some(&cmd(4, 350, 1, 0.0)), &m, false, &mut out);
        assert_eq!(p.counters().missed, 1);
    }

    #[test]
    fn non_finite_command_enters_hold_at_once_and_a_fresh_one_returns_to_normal() {
        let (mut p, mut out) = policy(cfg(2, 3.0), &[G; 2]);
        let m = js(2, 0.4, 4.0);
        p.on_cycle(1, 100, Some(&cmd(1, 0, 2, 4.0)), &m, false, &mut out);
        let mut c = cmd(2, 0, 2, 4.0);
        c.joints[1].tau_ff = f64::NAN;
        assert_eq!(
            p.on_cycle(2, 200, Some(&c), &m, false, &mut out),
            HalMode::Safe
        );
        assert_eq!(p.cause(), HalCause::NonFiniteCommand);
        // Every joint holds (not only the bad one), starting from the applied torque.
        for o in &out[..2] {
            assert_eq!(o.q_ref, 0.4);
            assert!((joint_effort(o, 0.4, 0.0, 100.0) - 4.0).abs() <= 4.0 / 150.0 + 1e-12);
        }
        assert_ne!(p.joint_flags()[1] & joint_status::COMMAND_REJECTED, 0);
        assert_eq!(p.counters().rejected, 1);
        assert_eq!(p.counters().applied, 1);
        // A burst of bad commands stays in the same episode (the posture is not re-captured).
        let m2 = js(2, 0.45, 5.0);
        c.header.sequence = 3;
        p.on_cycle(3, 300, Some(&c), &m2, false, &mut out);
        assert_eq!(out[0].q_ref, 0.4);
        assert_eq!(
            p.on_cycle(4, 400, Some(&cmd(4, 0, 2, 1.0)), &m2, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(out[1].tau_ff, 1.0);
        assert_eq!(p.last_cause(), HalCause::NonFiniteCommand);
    }

    #[test]
    fn wrong_joint_count_is_rejected_whole() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G; 3]);
        let (five, m) = (cmd(1, 0, 5, 1.0), js(3, 0.0, 0.0));
        assert_eq!(
            p.on_cycle(1, 100, Some(&five), &m, false, &mut out),
            HalMode::Safe
        );
        assert_eq!(p.cause(), HalCause::WrongJointCount);
        assert_eq!(p.counters().rejected, 1);
    }

    #[test]
    fn force_safe_overrides_a_fresh_command() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G]);
        let m = js(1, 0.0, 0.0);
        p.on_cycle(1, 100, Some(&cmd(1, 0, 1, 9.0)), &m, false, &mut out);
        let (c, m9) = (cmd(2, 0, 1, 9.0), js(1, 0.0, 9.0));
        assert_eq!(
            p.on_cycle(2, 200, Some(&c), &m9, true, &mut out),
            HalMode::Safe
        );
        assert_eq!(p.cause(), HalCause::DriveFault);
        // Bumpless: the first hold cycle applies the torque applied before, less 1/150 of it.
        assert!((joint_effort(&out[0], 0.0, 0.0, 100.0) - 9.0).abs() <= 9.0 / 150.0 + 1e-12);
    }

    #[test]
    fn a_drive_fault_under_a_fresh_command_stream_is_one_hold_episode() {
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[G]);
        let m0 = js(1, 0.1, 9.0);
        p.on_cycle(1, 100, Some(&cmd(1, 0, 1, 9.0)), &m0, false, &mut out);
        for k in 2..50 {
            let m = js(1, 0.1 + 0.001 * k as f64, 9.0);
            assert_eq!(
                p.on_cycle(k, 0, Some(&cmd(k, 0, 1, 1.0)), &m, true, &mut out),
                HalMode::Safe
            );
            // Captured once, at entry (k = 2).
            assert_eq!(out[0].q_ref, 0.1 + 0.002, "posture captured once");
        }
        assert_eq!(p.counters().safe_entries, 1);
        assert_eq!(p.counters().applied, 1);
        // The drive recovers: the next fresh command is applied.
        assert_eq!(
            p.on_cycle(50, 0, Some(&cmd(50, 0, 1, 1.0)), &m0, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(out[0].tau_ff, 1.0);
    }

    #[test]
    fn wheels_without_stiffness_ramp_their_torque_out() {
        let wheel = Some(HoldGains { kp: 0.0, kd: 30.0 });
        let (mut p, mut out) = policy(TimeoutConfig::default(), &[wheel]);
        let m = js(1, 0.0, 12.0);
        p.on_cycle(1, 100, Some(&cmd(1, 0, 1, 12.0)), &m, false, &mut out);
        for k in 2..400 {
            p.on_cycle(k, 0, None, &m, false, &mut out);
        }
        assert_eq!((out[0].tau_ff, out[0].kp, out[0].kd), (0.0, 0.0, 30.0));
    }
}
