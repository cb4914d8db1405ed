//! The read phase: waiting for the next state sample (event, or sleep/spin then event),
//! bounded by the HAL-lost watchdog, and the watchdog's verdict when nothing came.

use super::{RtLoop, SPIN_LIMIT_NS, Wait};
use crate::config::WaitStrategy;
use crate::ports::LoopPorts;
use chiron_ipc_types::{HoldCause, LoopState, state_flags};
use std::sync::atomic::Ordering;
use std::time::Duration;

impl<P: LoopPorts> RtLoop<P> {
    /// Silence after which the current HAL counts as lost, ns.
    pub(super) fn lost_after_ns(&self) -> u64 {
        self.link.lost_after_ns(
            self.cfg.hal_lost_periods,
            self.cfg.lockstep_hal_lost_ns,
            self.state.header.flags,
        )
    }

    /// Waits for the next state sample (event or spin-then-wait), bounded by the watchdog.
    pub(super) fn wait_for_state(&mut self) -> Wait {
        let now = self.ports.now_ns();
        let lost_after = self.lost_after_ns();
        let wait_until = self.link.wait_until(now, lost_after);
        if let Some(t) = self.take_newest_state() {
            return Wait::Sample(t);
        }
        if self.cfg.wait == WaitStrategy::SpinThenWait && self.link.present {
            let expected = self.link.last_stamp_ns.saturating_add(self.link.period_ns);
            let wake = expected.saturating_sub(self.cfg.spin_margin_ns);
            if wake > now {
                self.ports.sleep_until(wake.min(wait_until));
            }
            loop {
                if let Some(t) = self.take_newest_state() {
                    self.ports.clear_state_event();
                    return Wait::Sample(t);
                }
                if self.ports.now_ns() >= wait_until || self.shared.stop.load(Ordering::Relaxed) {
                    return Wait::Nothing(wait_until);
                }
                std::hint::spin_loop();
            }
        }
        if self.cfg.wait == WaitStrategy::SleepThenSpin
            && self.link.present
            && self.state.header.flags & state_flags::LOCKSTEP == 0
        {
            // the HAL publishes right after its next cycle start, the last state's deadline
            let due = self.state.header.deadline_ns;
            let wake = due.saturating_sub(self.cfg.spin_margin_ns);
            if wake > now {
                self.ports.sleep_until(wake.min(wait_until));
            }
            let spin_end = due.saturating_add(SPIN_LIMIT_NS).min(wait_until);
            loop {
                if let Some(t) = self.take_newest_state() {
                    self.ports.clear_state_event();
                    return Wait::Sample(t);
                }
                if self.ports.now_ns() >= spin_end || self.shared.stop.load(Ordering::Relaxed) {
                    break;
                }
                std::hint::spin_loop();
            }
        }
        let now = self.ports.now_ns();
        let timeout = wait_until.saturating_sub(now).max(1_000);
        self.ports.wait_state_event(Duration::from_nanos(timeout));
        match self.take_newest_state() {
            Some(t) => Wait::Sample(t),
            None => Wait::Nothing(wait_until),
        }
    }

    /// Drains the state subscriber, keeping the newest sample; returns the time it was taken.
    fn take_newest_state(&mut self) -> Option<u64> {
        let got = self.ports.take_newest_state(&mut self.state);
        got.then(|| self.ports.now_ns())
    }

    /// No sample arrived in a wait that was to end at `wait_end_ns`: the watchdog. A HAL silent
    /// past its bound is lost; the plugins stop and the daemon holds when it is back.
    pub(super) fn check_hal_silence(&mut self, wait_end_ns: u64) {
        let now = self.ports.now_ns();
        let lost_after = self.lost_after_ns();
        if let Some(silence) = self.link.check_silence(now, lost_after, wait_end_ns) {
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
}
