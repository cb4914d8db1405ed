//! The link to the HAL: which HAL (epoch) is served, which of its samples are new (sequence
//! handling), and when its silence means it is lost (the daemon-side watchdog).
//!
//! Pure bookkeeping on the headers and the wake-up times the loop hands in: no ports, no
//! clock of its own, so every rule here is unit-tested to the nanosecond.

use chiron_ipc_types::{StateHeader, state_flags};

/// How a received state sample relates to the samples before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleKind {
    /// Another HAL epoch than the one served (a new HAL, or the first one).
    NewEpoch,
    /// Sequence not above the last answered one: an old or repeated sample, never answered
    /// twice.
    Old,
    /// The next sample; `gap` samples of this epoch were never seen between it and the last.
    Next {
        /// States skipped (0 for consecutive sequences, and for the epoch's first sample).
        gap: u64,
    },
}

/// The HAL link's state (daemon side).
#[derive(Debug, Clone, Copy)]
pub struct HalLink {
    /// Epoch of the HAL being served (0: none yet).
    pub epoch: u64,
    /// Sequence of the last sample accepted in this epoch (0: none yet).
    pub last_sequence: u64,
    /// When the RT thread had the last sample (any kind), monotonic ns: the watchdog's origin.
    pub last_state_wall_ns: u64,
    /// The HAL's stamp of the last sample, monotonic ns.
    pub last_stamp_ns: u64,
    /// The HAL's period (its announced one once known), ns.
    pub period_ns: u64,
    /// A HAL is present (a sample was accepted and it has not been declared lost since).
    pub present: bool,
    /// A command answered a sample of this epoch: from then on, states never answered are the
    /// daemon's deadline misses (before it, the HAL counts them as "before the first command").
    pub answered: bool,
    /// End of the one extra period granted in the current silence because the daemon itself
    /// woke late (0: none granted), monotonic ns. See [`HalLink::check_silence`].
    pub grace_until_ns: u64,
}

impl HalLink {
    /// No HAL yet; `period_ns` is the configured period until a HAL announces its own.
    pub fn new(period_ns: u64) -> Self {
        HalLink {
            epoch: 0,
            last_sequence: 0,
            last_state_wall_ns: 0,
            last_stamp_ns: 0,
            period_ns,
            present: false,
            answered: false,
            grace_until_ns: 0,
        }
    }

    /// Records that a sample with `header` was taken at `wake_ns` (it feeds the watchdog
    /// whatever its sequence) and classifies it. An epoch change is not applied here: the
    /// loop re-initialises and then calls [`HalLink::start_epoch`].
    pub fn receive(&mut self, header: &StateHeader, wake_ns: u64) -> SampleKind {
        self.last_state_wall_ns = wake_ns;
        self.grace_until_ns = 0;
        self.last_stamp_ns = header.stamp_ns;
        if header.period_ns > 0 {
            self.period_ns = header.period_ns;
        }
        if header.hal_epoch != self.epoch {
            SampleKind::NewEpoch
        } else if header.sequence <= self.last_sequence {
            SampleKind::Old
        } else if self.last_sequence > 0 {
            // never overflows: sequence > last_sequence here
            SampleKind::Next {
                gap: header.sequence - self.last_sequence - 1,
            }
        } else {
            SampleKind::Next { gap: 0 }
        }
    }

    /// Serves HAL `epoch` from its next sample on (no sample of it seen yet).
    pub fn start_epoch(&mut self, epoch: u64) {
        self.epoch = epoch;
        self.last_sequence = 0;
        self.answered = false;
    }

    /// The sample with `sequence` is the one being answered (the loop marks the HAL
    /// [`HalLink::present`] once the requests due at it are applied).
    pub fn accept(&mut self, sequence: u64) {
        self.last_sequence = sequence;
    }

    /// Silence after which the HAL counts as lost, ns: `hal_lost_periods` periods, and at
    /// least `lockstep_lost_ns` for a lockstep HAL (`flags` of its last sample), which may
    /// pause between steps.
    pub fn lost_after_ns(&self, hal_lost_periods: u32, lockstep_lost_ns: u64, flags: u32) -> u64 {
        let periods = self.period_ns.saturating_mul(hal_lost_periods as u64);
        if flags & state_flags::LOCKSTEP != 0 {
            periods.max(lockstep_lost_ns)
        } else {
            periods
        }
    }

    /// The latest time a wait starting at `now_ns` may end: 1 ns past the moment the HAL
    /// would count as lost (at most 100 ms away), or 50 ms when no HAL is there.
    pub fn wait_until(&self, now_ns: u64, lost_after_ns: u64) -> u64 {
        if self.present {
            self.last_state_wall_ns
                .saturating_add(lost_after_ns)
                .max(self.grace_until_ns)
                .saturating_add(1)
                .min(now_ns + 100_000_000)
        } else {
            now_ns + 50_000_000
        }
    }

    /// The watchdog, after a wait that was to end at `wait_end_ns` found no sample: when the
    /// HAL has been silent for more than `lost_after_ns` at `now_ns`, it is no longer present
    /// and the silence (ns) is returned; `None` otherwise (or when no HAL is present).
    ///
    /// A daemon that woke more than a period after `wait_end_ns` was not running itself (a
    /// machine stall: every thread froze, the HAL's too), so the silence it measured is not
    /// the HAL's alone. The HAL then gets one more period from `now_ns`, once per silence: a
    /// HAL that is alive publishes within it, a dead one is declared lost one period later.
    pub fn check_silence(
        &mut self,
        now_ns: u64,
        lost_after_ns: u64,
        wait_end_ns: u64,
    ) -> Option<u64> {
        if !self.present {
            return None;
        }
        let silence = now_ns.saturating_sub(self.last_state_wall_ns);
        if silence <= lost_after_ns || now_ns <= self.grace_until_ns {
            return None;
        }
        if self.grace_until_ns == 0 && now_ns > wait_end_ns.saturating_add(self.period_ns) {
            self.grace_until_ns = now_ns.saturating_add(self.period_ns);
            return None;
        }
        self.present = false;
        self.grace_until_ns = 0;
        Some(silence)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::Zeroed;

    fn header(epoch: u64, sequence: u64) -> StateHeader {
        let mut h = chiron_ipc_types::RobotState::zeroed().header;
        h.hal_epoch = epoch;
        h.sequence = sequence;
        h.period_ns = 2_000_000;
        h
    }

    /// Receives and, unless old or a new epoch, accepts (what the loop does).
    fn feed(link: &mut HalLink, epoch: u64, seq: u64, t: u64) -> SampleKind {
        let kind = link.receive(&header(epoch, seq), t);
        match kind {
            SampleKind::NewEpoch => {
                link.start_epoch(epoch);
                link.accept(seq);
            }
            SampleKind::Next { .. } => link.accept(seq),
            SampleKind::Old => return kind,
        }
        link.present = true;
        kind
    }

    /// A 2 ms link that got state 1 at 1 µs, lost after 5 periods: the link, its loss bound
    /// (ns of silence) and the end of its next wait (ns).
    fn waiting_after_one_state() -> (HalLink, u64, u64) {
        let mut link = HalLink::new(2_000_000);
        feed(&mut link, 1, 1, 1_000);
        let lost_after = link.lost_after_ns(5, 500_000_000, 0);
        let end = link.wait_until(1_000, lost_after);
        (link, lost_after, end)
    }

    #[test]
    fn sequences_are_classified_new_epoch_next_gapped_and_old() {
        let mut link = HalLink::new(1_000_000);
        assert_eq!(feed(&mut link, 7, 5, 10), SampleKind::NewEpoch);
        assert!(link.present);
        assert_eq!(link.period_ns, 2_000_000, "the HAL's announced period wins");
        assert_eq!(feed(&mut link, 7, 6, 20), SampleKind::Next { gap: 0 });
        assert_eq!(feed(&mut link, 7, 6, 30), SampleKind::Old, "duplicate");
        assert_eq!(feed(&mut link, 7, 3, 40), SampleKind::Old, "older");
        assert_eq!(feed(&mut link, 7, 10, 50), SampleKind::Next { gap: 3 });
        assert_eq!(link.last_sequence, 10);
        // an old sample still feeds the watchdog
        assert_eq!(link.last_state_wall_ns, 50);
        assert_eq!(feed(&mut link, 7, 10, 60), SampleKind::Old);
        assert_eq!(link.last_state_wall_ns, 60);
    }

    #[test]
    fn a_new_epoch_restarts_the_sequence_even_at_a_lower_number() {
        let mut link = HalLink::new(2_000_000);
        feed(&mut link, 7, 1000, 0);
        assert_eq!(feed(&mut link, 8, 1, 1), SampleKind::NewEpoch);
        assert_eq!(link.epoch, 8);
        assert_eq!(feed(&mut link, 8, 2, 2), SampleKind::Next { gap: 0 });
        // back to the old epoch: a new HAL again, not an old sample
        assert_eq!(feed(&mut link, 7, 1001, 3), SampleKind::NewEpoch);
    }

    #[test]
    fn sequences_near_u64_max_do_not_overflow() {
        let mut link = HalLink::new(2_000_000);
        feed(&mut link, 1, 1, 0);
        assert_eq!(
            feed(&mut link, 1, u64::MAX, 1),
            SampleKind::Next { gap: u64::MAX - 2 }
        );
        assert_eq!(feed(&mut link, 1, u64::MAX, 2), SampleKind::Old);
    }

    #[test]
    fn hal_lost_exactly_one_ns_past_the_configured_periods() {
        let (mut link, lost_after, end) = waiting_after_one_state();
        assert_eq!(lost_after, 10_000_000, "5 periods of 2 ms");
        assert_eq!(end, 1_000 + 10_000_001);
        assert_eq!(
            link.check_silence(1_000 + 10_000_000, lost_after, end),
            None
        );
        assert!(link.present);
        assert_eq!(
            link.check_silence(1_000 + 10_000_001, lost_after, end),
            Some(10_000_001)
        );
        assert!(!link.present);
        assert_eq!(
            link.check_silence(u64::MAX, lost_after, end),
            None,
            "declared once"
        );
        // the wait of a present HAL ends exactly there
        feed(&mut link, 1, 2, 5_000);
        assert_eq!(link.wait_until(5_000, lost_after), 5_000 + 10_000_001);
        assert_eq!(
            link.wait_until(5_000, u64::MAX),
            5_000 + 100_000_000,
            "at most 100 ms"
        );
    }

    #[test]
    fn a_lockstep_hal_gets_at_least_the_lockstep_silence() {
        let link = HalLink::new(2_000_000);
        assert_eq!(
            link.lost_after_ns(5, 500_000_000, state_flags::LOCKSTEP),
            500_000_000
        );
        assert_eq!(
            link.lost_after_ns(500, 500_000_000, state_flags::LOCKSTEP),
            1_000_000_000
        );
        assert_eq!(
            link.lost_after_ns(u32::MAX, 0, 0),
            2_000_000 * u32::MAX as u64
        );
        let mut link = HalLink::new(u64::MAX);
        link.period_ns = u64::MAX;
        assert_eq!(link.lost_after_ns(2, 0, 0), u64::MAX, "saturates");
    }

    #[test]
    fn without_a_hal_the_wait_is_50_ms_and_nothing_is_lost() {
        let mut link = HalLink::new(2_000_000);
        assert_eq!(link.wait_until(1_000, 10), 50_001_000);
        assert_eq!(link.check_silence(u64::MAX, 0, 0), None);
    }

    #[test]
    fn a_daemon_that_woke_late_gives_the_hal_one_more_period_once() {
        let (mut link, lost_after, end) = waiting_after_one_state();
        // the whole machine froze: the wait ended 25 ms late
        let woke = end + 25_000_000;
        assert_eq!(link.check_silence(woke, lost_after, end), None);
        assert!(link.present);
        assert_eq!(link.grace_until_ns, woke + 2_000_000);
        // the next wait ends 1 ns past the grace period
        assert_eq!(link.wait_until(woke, lost_after), woke + 2_000_001);
        assert_eq!(link.check_silence(woke + 2_000_000, lost_after, woke), None);
        // a HAL still silent then is lost (its whole silence is reported), even if this wait
        // ended late too: the grace is given once per silence
        let late_again = woke + 2_000_001 + 10_000_000;
        assert_eq!(
            link.check_silence(late_again, lost_after, woke + 2_000_001),
            Some(late_again - 1_000)
        );
        assert!(!link.present);
    }

    #[test]
    fn a_sample_within_the_grace_period_keeps_the_hal_and_ends_the_grace() {
        let (mut link, lost_after, end) = waiting_after_one_state();
        assert_eq!(link.check_silence(end + 5_000_000, lost_after, end), None);
        assert_eq!(
            feed(&mut link, 1, 2, end + 5_100_000),
            SampleKind::Next { gap: 0 }
        );
        assert_eq!(link.grace_until_ns, 0);
        assert!(link.present);
        // a later silence gets its own grace only if the daemon wakes late again: on time, the
        // HAL is lost exactly 1 ns past the periods
        let t = end + 5_100_000;
        let end2 = link.wait_until(t, lost_after);
        assert_eq!(end2, t + 10_000_001);
        assert_eq!(link.check_silence(end2, lost_after, end2), Some(10_000_001));
    }

    #[test]
    fn answered_is_per_epoch() {
        let mut link = HalLink::new(2_000_000);
        feed(&mut link, 1, 1, 0);
        link.answered = true;
        link.start_epoch(2);
        assert!(!link.answered, "a new HAL has not been answered yet");
    }
}
