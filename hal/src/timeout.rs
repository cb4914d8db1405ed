//! The HAL's command-timeout policy and its deadline-miss accounting.
//!
//! Policy, per cycle: a fresh command (the one answering this cycle's state) is applied joint by
//! joint — a joint whose set-point is not finite (or has an unknown mode, or negative gains) is
//! replaced by damping and counted as rejected. Without a fresh command the last applied command
//! is held for `hold_cycles` cycles ([`HalMode::Hold`]); after that every joint goes to
//! [`HalMode::Safe`]: zero feed-forward, damping only, until a fresh command arrives.
//!
//! Accounting: cycle k's command is *on time* when a command echoing sequence k, with a publish
//! stamp no later than the state's `deadline_ns`, is seen by the HAL — at cycle k's check or, for
//! a command that was stamped in time but became visible just after the check, at cycle k+1's.
//! Everything else is a miss. This is the same rule the daemon applies to its own publish stamps
//! (plus the states it never answered), so both sides count identical misses.

use crate::drive::safe_setpoint;
use chiron_ipc_types::{HalMode, JointCommand, JointSetpoint, MAX_JOINTS, joint_status};

/// Settings of the policy.
#[derive(Debug, Clone, Copy)]
pub struct TimeoutConfig {
    /// Cycles the last command is held before safe mode (default 2).
    pub hold_cycles: u32,
    /// Damping applied to every joint in safe mode, N·m·s/rad.
    pub safe_damping: f64,
}

impl Default for TimeoutConfig {
    fn default() -> Self {
        TimeoutConfig {
            hold_cycles: 2,
            safe_damping: 20.0,
        }
    }
}

/// Counters of the policy since the HAL started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TimeoutCounters {
    /// Commands applied (fresh, on time or late).
    pub applied: u64,
    /// Cycles counted as deadline misses (missing or late command).
    pub missed: u64,
    /// Entries into safe mode.
    pub safe_entries: u64,
    /// Joint set-points rejected (non-finite, unknown mode, negative gain) or whole commands
    /// rejected (wrong joint count).
    pub rejected: u64,
}

/// Cycle k whose command was not seen at its check; resolved at the next check.
#[derive(Debug, Clone, Copy)]
struct Pending {
    sequence: u64,
    deadline_ns: u64,
}

/// The command-timeout state machine of one HAL. Fixed-size: no allocation per cycle.
#[derive(Debug, Clone)]
pub struct CommandTimeout {
    config: TimeoutConfig,
    mode: HalMode,
    cycles_without_command: u32,
    has_last: bool,
    last: [JointSetpoint; MAX_JOINTS],
    joint_flags: [u32; MAX_JOINTS],
    pending: Option<Pending>,
    counters: TimeoutCounters,
}

impl CommandTimeout {
    /// A policy that starts in safe mode (no command has ever been seen).
    pub fn new(config: TimeoutConfig) -> Self {
        CommandTimeout {
            config,
            mode: HalMode::Safe,
            cycles_without_command: u32::MAX,
            has_last: false,
            last: [JointSetpoint::OFF; MAX_JOINTS],
            joint_flags: [0; MAX_JOINTS],
            pending: None,
            counters: TimeoutCounters::default(),
        }
    }

    /// Current mode.
    pub fn mode(&self) -> HalMode {
        self.mode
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

    /// Offers a command seen at cycle `sequence`'s check, for the miss accounting of the previous
    /// cycle: if it answers the pending cycle in time, that cycle is not a miss.
    pub fn observe_late_arrival(&mut self, cmd: &JointCommand) {
        if let Some(p) = self.pending
            && cmd.header.sequence == p.sequence
        {
            if cmd.header.stamp_ns > p.deadline_ns {
                self.counters.missed += 1;
            }
            self.pending = None;
        }
    }

    /// Runs the policy for cycle `sequence` (its state had deadline `deadline_ns`) with the
    /// command answering it, if one was seen, and writes the set-points to apply into `out`
    /// (first `joint_count` entries). `force_safe` puts every joint in safe mode (e.g. a drive
    /// fault). Returns the mode.
    pub fn on_cycle(
        &mut self,
        sequence: u64,
        deadline_ns: u64,
        fresh: Option<&JointCommand>,
        joint_count: usize,
        force_safe: bool,
        out: &mut [JointSetpoint],
    ) -> HalMode {
        let n = joint_count.min(MAX_JOINTS).min(out.len());
        // A previous cycle still unresolved now is final: its command never came in time.
        if self.pending.take().is_some() {
            self.counters.missed += 1;
        }
        let fresh = fresh.filter(|c| c.header.sequence == sequence);
        match fresh {
            Some(cmd) if cmd.header.joint_count as usize != joint_count => {
                // A command for another robot: never applied.
                self.counters.rejected += 1;
                self.counters.missed += 1;
                self.no_command(n, out);
            }
            Some(cmd) => {
                if cmd.header.stamp_ns > deadline_ns {
                    self.counters.missed += 1;
                }
                self.counters.applied += 1;
                self.cycles_without_command = 0;
                self.has_last = true;
                self.mode = HalMode::Normal;
                for (i, o) in out.iter_mut().enumerate().take(n) {
                    let sp = cmd.joints[i];
                    if sp.is_valid() {
                        self.last[i] = sp;
                        self.joint_flags[i] = 0;
                    } else {
                        self.counters.rejected += 1;
                        self.last[i] = safe_setpoint(self.config.safe_damping);
                        self.joint_flags[i] = joint_status::COMMAND_REJECTED | joint_status::SAFE;
                    }
                    *o = self.last[i];
                }
            }
            None => {
                self.pending = Some(Pending {
                    sequence,
                    deadline_ns,
                });
                self.no_command(n, out);
            }
        }
        if force_safe {
            self.enter_safe(n, out);
        }
        self.mode
    }

    /// Resolves a pending cycle at shutdown: `late` is the command seen after the last check.
    /// A cycle whose command never arrived at all is left uncounted (the daemon cannot count it
    /// either: it never published it).
    pub fn finish(&mut self, late: Option<&JointCommand>) {
        if let Some(cmd) = late {
            self.observe_late_arrival(cmd);
        }
        self.pending = None;
    }

    fn no_command(&mut self, n: usize, out: &mut [JointSetpoint]) {
        self.cycles_without_command = self.cycles_without_command.saturating_add(1);
        if self.has_last && self.cycles_without_command <= self.config.hold_cycles {
            self.mode = HalMode::Hold;
            out[..n].copy_from_slice(&self.last[..n]);
        } else {
            self.enter_safe(n, out);
        }
    }

    fn enter_safe(&mut self, n: usize, out: &mut [JointSetpoint]) {
        if self.mode != HalMode::Safe {
            self.counters.safe_entries += 1;
        }
        self.mode = HalMode::Safe;
        let safe = safe_setpoint(self.config.safe_damping);
        for (o, f) in out.iter_mut().zip(self.joint_flags.iter_mut()).take(n) {
            *o = safe;
            *f |= joint_status::SAFE;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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

    #[test]
    fn hold_then_safe_then_resume() {
        let mut p = CommandTimeout::new(TimeoutConfig {
            hold_cycles: 2,
            safe_damping: 5.0,
        });
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        assert_eq!(
            p.on_cycle(1, 100, Some(&cmd(1, 50, 3, 7.0)), 3, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(out[2].tau_ff, 7.0);
        assert_eq!(p.on_cycle(2, 200, None, 3, false, &mut out), HalMode::Hold);
        assert_eq!(out[2].tau_ff, 7.0);
        assert_eq!(p.on_cycle(3, 300, None, 3, false, &mut out), HalMode::Hold);
        assert_eq!(p.on_cycle(4, 400, None, 3, false, &mut out), HalMode::Safe);
        assert_eq!((out[0].tau_ff, out[0].kp, out[0].kd), (0.0, 0.0, 5.0));
        assert_eq!(p.on_cycle(5, 500, None, 3, false, &mut out), HalMode::Safe);
        assert_eq!(
            p.on_cycle(6, 600, Some(&cmd(6, 550, 3, 1.0)), 3, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(out[1].tau_ff, 1.0);
        let c = p.counters();
        assert_eq!((c.applied, c.missed, c.safe_entries), (2, 4, 1));
    }

    #[test]
    fn starts_safe_without_any_command() {
        let mut p = CommandTimeout::new(TimeoutConfig::default());
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        assert_eq!(p.on_cycle(1, 100, None, 2, false, &mut out), HalMode::Safe);
    }

    #[test]
    fn stale_sequence_is_not_fresh() {
        let mut p = CommandTimeout::new(TimeoutConfig::default());
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        p.on_cycle(1, 100, Some(&cmd(1, 50, 1, 1.0)), 1, false, &mut out);
        assert_eq!(
            p.on_cycle(2, 200, Some(&cmd(1, 50, 1, 1.0)), 1, false, &mut out),
            HalMode::Hold
        );
    }

    #[test]
    fn late_stamp_is_a_miss_but_applied() {
        let mut p = CommandTimeout::new(TimeoutConfig::default());
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        assert_eq!(
            p.on_cycle(1, 100, Some(&cmd(1, 150, 1, 2.0)), 1, false, &mut out),
            HalMode::Normal
        );
        assert_eq!(p.counters().missed, 1);
        assert_eq!(out[0].tau_ff, 2.0);
    }

    #[test]
    fn in_time_command_seen_one_check_late_is_not_a_miss() {
        let mut p = CommandTimeout::new(TimeoutConfig::default());
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        p.on_cycle(1, 100, None, 1, false, &mut out);
        p.observe_late_arrival(&cmd(1, 99, 1, 0.0));
        p.on_cycle(2, 200, Some(&cmd(2, 150, 1, 0.0)), 1, false, &mut out);
        assert_eq!(p.counters().missed, 0);
        // Never answered: final at the next check.
        p.on_cycle(3, 300, None, 1, false, &mut out);
        p.on_cycle(4, 400, Some(&cmd(4, 350, 1, 0.0)), 1, false, &mut out);
        assert_eq!(p.counters().missed, 1);
    }

    #[test]
    fn nan_joint_is_replaced_by_damping_others_apply() {
        let mut p = CommandTimeout::new(TimeoutConfig {
            hold_cycles: 2,
            safe_damping: 3.0,
        });
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        let mut c = cmd(1, 0, 2, 4.0);
        c.joints[1].tau_ff = f64::NAN;
        p.on_cycle(1, 100, Some(&c), 2, false, &mut out);
        assert_eq!(out[0].tau_ff, 4.0);
        assert_eq!((out[1].tau_ff, out[1].kd), (0.0, 3.0));
        assert_ne!(p.joint_flags()[1] & joint_status::COMMAND_REJECTED, 0);
        assert_eq!(p.counters().rejected, 1);
    }

    #[test]
    fn wrong_joint_count_is_rejected_whole() {
        let mut p = CommandTimeout::new(TimeoutConfig::default());
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        assert_eq!(
            p.on_cycle(1, 100, Some(&cmd(1, 0, 5, 1.0)), 3, false, &mut out),
            HalMode::Safe
        );
        assert_eq!(p.counters().rejected, 1);
    }

    #[test]
    fn force_safe_overrides_a_fresh_command() {
        let mut p = CommandTimeout::new(TimeoutConfig::default());
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        assert_eq!(
            p.on_cycle(1, 100, Some(&cmd(1, 0, 1, 9.0)), 1, true, &mut out),
            HalMode::Safe
        );
        assert_eq!(out[0].tau_ff, 0.0);
    }
}
