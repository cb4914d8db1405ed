//! Control requests on the RT thread: the commands the control service sends (already
//! validated there), the schedule of those that wait for their HAL time, and carrying them
//! out ([`RtLoop::execute`], the one place a request changes the loop) with an
//! acknowledgement for each.
//!
//! Refusals are static reasons (`&'static str`): nothing is formatted on the RT thread; the
//! control service turns them into its answer.
//!
//! **Expiring drive commands** ([`RtCommand::DriveFor`]): the RT thread itself brings the drive
//! command back to 0 when its validity runs out ([`RtLoop::expire_drive`]), on HAL time, so a
//! remote client that dies or stops (SIGKILL, SIGSTOP, a lost network) cannot leave the robot
//! driving, and a replay expires it at the same cycle. The 0 goes to the plugins like any drive
//! request: their acceleration ramp brings the wheels to rest smoothly.

use super::RtLoop;
use crate::plugin::{PluginRequest, PluginState};
use crate::ports::LoopPorts;
use chiron_ipc_types::HoldCause;
use chiron_ipc_types::control::{MAX_DRIVE_VALIDITY_S, fault_kind};
use std::sync::atomic::Ordering;

/// A request from the non-RT control service to the RT thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtCommand {
    /// Start plugin (index in configuration order) on the next cycle.
    Start(usize),
    /// Stop plugin now.
    Stop(usize),
    /// A run-time request for the plugins. An accepted [`PluginRequest::SetDrive`] replaces
    /// any expiring drive command (it does not expire).
    Plugin(PluginRequest),
    /// The base velocity command `values` (vx, vy m/s, ωz rad/s, base frame) for
    /// `valid_for_s` s of HAL time, in (0, `MAX_DRIVE_VALIDITY_S`]: at the first state whose
    /// HAL time reaches the HAL time it applied at (its acknowledgement's `applied_at_s`) +
    /// `valid_for_s`, the drive command becomes 0 before that state's plugins run, unless a
    /// drive request (a refresh) came first.
    DriveFor {
        /// vx, vy (m/s), ωz (rad/s), base frame.
        values: [f64; 3],
        /// Validity, s of HAL time.
        valid_for_s: f64,
    },
    /// Leave a fault hold without starting a plugin: the daemon keeps holding (cause idle) and
    /// the autostart plugins start.
    Reset,
    /// Test-only fault injection (one of `chiron_ipc_types::control::fault_kind`, for
    /// `cycles` cycles); refused unless [`super::LoopConfig::fault_injection`].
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
    /// Sequence of the state of `applied_at_s` (0 when refused, or applied before any state).
    pub state_sequence: u64,
    /// HAL epoch of that state (0 as `state_sequence`).
    pub hal_epoch: u64,
    /// True: applied in the cycle of `state_sequence`, before its plugins ran (a scheduled
    /// request that came due); false: applied between cycles, after that state was answered
    /// (the first cycle it affects is the next state's).
    pub in_cycle: bool,
}

/// Whether an item for HAL time `at_s` applies to the state of HAL time `now_s`: within a
/// quarter period (`period_ns`), so a time the HAL reaches by summing periods is not missed by
/// rounding.
pub fn is_due(at_s: f64, now_s: f64, period_ns: u64) -> bool {
    at_s <= now_s + 0.25e-9 * period_ns as f64
}

/// Items waiting for their HAL time, in fixed storage.
pub struct Schedule {
    slots: [Option<ControlItem>; MAX_SCHEDULED],
}

impl Default for Schedule {
    fn default() -> Self {
        Schedule {
            slots: [None; MAX_SCHEDULED],
        }
    }
}

impl Schedule {
    /// Keeps `item` until it is due; gives it back when every slot is taken.
    pub fn insert(&mut self, item: ControlItem) -> Result<(), ControlItem> {
        match self.slots.iter_mut().find(|s| s.is_none()) {
            Some(slot) => {
                *slot = Some(item);
                Ok(())
            }
            None => Err(item),
        }
    }

    /// Takes the earliest item due at HAL time `now_s` (at equal times the one sent first:
    /// ids grow), if any.
    pub fn take_next_due(&mut self, now_s: f64, period_ns: u64) -> Option<ControlItem> {
        let mut next: Option<(usize, f64, u64)> = None;
        for (i, slot) in self.slots.iter().enumerate() {
            if let Some(item) = slot
                && is_due(item.apply_at_s, now_s, period_ns)
                && next.is_none_or(|(_, at, id)| (item.apply_at_s, item.id) < (at, id))
            {
                next = Some((i, item.apply_at_s, item.id));
            }
        }
        let (i, _, _) = next?;
        self.slots[i].take()
    }

    /// Takes any item (to refuse them all).
    pub fn take_any(&mut self) -> Option<ControlItem> {
        self.slots.iter_mut().find_map(Option::take)
    }

    /// Items waiting.
    pub fn len(&self) -> usize {
        self.slots.iter().filter(|s| s.is_some()).count()
    }

    /// True when none waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl<P: LoopPorts> RtLoop<P> {
    /// Takes the control service's commands: applies those due now (start/stop/requests) and
    /// acknowledges them; keeps scheduled ones for [`RtLoop::apply_due`].
    pub(super) fn apply_commands(&mut self) {
        let t = self.state.header.hal_time_s;
        let now_s = if t.is_finite() { t } else { 0.0 };
        while let Ok(item) = self.channels.commands.pop() {
            if item.apply_at_s > 0.0 && !is_due(item.apply_at_s, now_s, self.link.period_ns) {
                if let Err(item) = self.scheduled.insert(item) {
                    self.ack(item.id, Err("too many scheduled requests"), 0.0, false);
                }
                continue;
            }
            let result = self.execute(item.cmd);
            self.ack(item.id, result, now_s, false);
        }
    }

    /// Applies the scheduled items due at HAL time `now_s` (the state of this cycle),
    /// earliest first and, at equal times, in the order they were sent.
    pub(super) fn apply_due(&mut self, now_s: f64) {
        while let Some(item) = self.scheduled.take_next_due(now_s, self.link.period_ns) {
            let result = self.execute(item.cmd);
            self.ack(item.id, result, now_s, true);
        }
    }

    /// Refuses every scheduled item (a new HAL restarts its clock: their times mean nothing).
    pub(super) fn drop_scheduled(&mut self) {
        while let Some(item) = self.scheduled.take_any() {
            self.ack(
                item.id,
                Err("a new HAL started before the request's time"),
                0.0,
                false,
            );
        }
    }

    /// The HAL time of the current state (0 when not finite: no state yet, or a rejected one).
    fn hal_now_s(&self) -> f64 {
        let t = self.state.header.hal_time_s;
        if t.is_finite() { t } else { 0.0 }
    }

    /// Brings the drive command to 0 when the expiring one ([`RtCommand::DriveFor`]) is due at
    /// HAL time `now_s` (the state of this cycle, after its due requests: a refresh due at the
    /// same state wins). The plugins ramp to it with their acceleration limits.
    pub(super) fn expire_drive(&mut self, now_s: f64) {
        if let Some(at_s) = self.drive_expires_at_s
            && is_due(at_s, now_s, self.link.period_ns)
        {
            self.drive_expires_at_s = None;
            let _ = self
                .plugins
                .handle(&PluginRequest::SetDrive { values: [0.0; 3] });
            self.shared.drive_expiries.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// A new HAL restarts its clock: an expiring drive's time means nothing there, so that
    /// drive ends now (0) instead of at a time the new clock may take long to reach.
    pub(super) fn end_expiring_drive(&mut self) {
        if self.drive_expires_at_s.take().is_some() {
            let _ = self
                .plugins
                .handle(&PluginRequest::SetDrive { values: [0.0; 3] });
        }
    }

    /// Acknowledges command `id`, applied (when `result` is Ok) at the current state.
    fn ack(
        &mut self,
        id: u64,
        result: Result<(), &'static str>,
        applied_at_s: f64,
        in_cycle: bool,
    ) {
        let h = &self.state.header;
        let ok = result.is_ok();
        let _ = self.channels.acks.push(RtAck {
            id,
            result,
            applied_at_s: if ok { applied_at_s } else { 0.0 },
            state_sequence: if ok { h.sequence } else { 0 },
            hal_epoch: if ok { h.hal_epoch } else { 0 },
            in_cycle: ok && in_cycle,
        });
    }

    /// Carries out one command: the only place a request changes the loop.
    pub(super) fn execute(&mut self, cmd: RtCommand) -> Result<(), &'static str> {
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
                    self.leave_fault_hold();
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
                        if !self.plugins.any_active() {
                            self.fault(HoldCause::LastPluginStopped, u32::MAX);
                        }
                    }
                    Ok(())
                }
                None => Err("no such plugin"),
            },
            RtCommand::Reset => {
                self.plugins.want_autostart();
                self.leave_fault_hold();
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
                let result = self.plugins.handle(&req);
                if result.is_ok() && matches!(req, PluginRequest::SetDrive { .. }) {
                    self.drive_expires_at_s = None;
                }
                result
            }
            RtCommand::DriveFor {
                values,
                valid_for_s,
            } => {
                if !(valid_for_s > 0.0 && valid_for_s <= MAX_DRIVE_VALIDITY_S) {
                    Err("drive validity must be a duration in (0, 10] s of HAL time")
                } else {
                    let result = self.plugins.handle(&PluginRequest::SetDrive { values });
                    if result.is_ok() {
                        self.drive_expires_at_s = Some(self.hal_now_s() + valid_for_s);
                    }
                    result
                }
            }
        };
        self.plugins.publish_states(&self.shared);
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(id: u64, at: f64) -> ControlItem {
        ControlItem {
            id,
            cmd: RtCommand::Reset,
            apply_at_s: at,
        }
    }

    #[test]
    fn due_within_a_quarter_period() {
        let p = 2_000_000;
        assert!(is_due(1.0, 1.0, p));
        assert!(
            is_due(1.0004, 1.0, p),
            "0.4 ms ahead: within a quarter of 2 ms"
        );
        assert!(!is_due(1.0006, 1.0, p), "0.6 ms ahead: the next cycle's");
        // a time reached by summing periods (rounding) still matches its cycle
        let summed: f64 = (0..1000).map(|_| 0.002).sum();
        assert!(is_due(2.0, summed, p));
        assert!(!is_due(2.002, summed, p));
    }

    #[test]
    fn the_earliest_due_first_and_equal_times_in_sending_order() {
        let mut s = Schedule::default();
        for (id, at) in [(4, 1.46), (5, 1.44), (6, 1.44), (7, 9.0)] {
            s.insert(item(id, at)).unwrap();
        }
        assert_eq!(s.take_next_due(1.43, 2_000_000), None);
        assert_eq!(s.take_next_due(1.44, 2_000_000).map(|i| i.id), Some(5));
        assert_eq!(s.take_next_due(1.44, 2_000_000).map(|i| i.id), Some(6));
        assert_eq!(s.take_next_due(1.44, 2_000_000), None);
        assert_eq!(s.take_next_due(1.46, 2_000_000).map(|i| i.id), Some(4));
        assert_eq!(s.len(), 1);
        assert_eq!(s.take_any().map(|i| i.id), Some(7));
        assert!(s.is_empty());
    }

    #[test]
    fn a_full_schedule_gives_the_item_back() {
        let mut s = Schedule::default();
        for id in 0..MAX_SCHEDULED as u64 {
            s.insert(item(id, 1.0)).unwrap();
        }
        assert_eq!(s.insert(item(999, 1.0)).map_err(|i| i.id), Err(999));
        assert_eq!(s.len(), MAX_SCHEDULED);
    }
}
