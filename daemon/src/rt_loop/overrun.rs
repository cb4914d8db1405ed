//! Overrun escalation: too many deadline misses within a sliding pair of windows stop the
//! plugins (the loop then holds, cause `overrun_escalation`).
//!
//! A miss is a command published after its state's deadline, or a state never answered (a
//! sequence gap). The count covers the current window and the one before it, so a burst
//! across a window boundary still counts whole.

/// The escalation's counters.
#[derive(Debug, Clone, Copy)]
pub struct Overrun {
    /// Misses that escalate when exceeded (0: never escalate).
    limit: u32,
    /// Window length, published cycles.
    window: u32,
    /// Misses in the previous and the current window.
    recent: [u64; 2],
    /// Published-cycle count at which the current window began.
    window_start: u64,
}

impl Overrun {
    /// More than `limit` misses within `window`..2·`window` cycles escalate; `limit` 0 never.
    pub fn new(limit: u32, window: u32) -> Self {
        Overrun {
            limit,
            window,
            recent: [0; 2],
            window_start: 0,
        }
    }

    /// Counts `n` misses in the current window.
    pub fn add(&mut self, n: u64) {
        self.recent[1] = self.recent[1].saturating_add(n);
    }

    /// After the `cycles`-th published command: moves the window on when it is full and says
    /// whether the misses of this window and the last exceed the limit.
    pub fn exceeded(&mut self, cycles: u64) -> bool {
        if self.limit == 0 {
            return false;
        }
        if cycles.saturating_sub(self.window_start) >= self.window as u64 {
            self.window_start = cycles;
            self.recent = [self.recent[1], 0];
        }
        self.recent[0].saturating_add(self.recent[1]) > self.limit as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escalates_on_the_first_miss_past_the_limit() {
        let mut o = Overrun::new(3, 100);
        for cycle in 1..=3 {
            o.add(1);
            assert!(!o.exceeded(cycle), "{cycle} misses are within the limit");
        }
        o.add(1);
        assert!(o.exceeded(4));
    }

    #[test]
    fn misses_of_the_previous_window_still_count_and_older_ones_do_not() {
        let mut o = Overrun::new(3, 10);
        o.add(3);
        assert!(!o.exceeded(9));
        // cycle 10: a new window; the 3 misses move to the previous one
        assert!(!o.exceeded(10));
        o.add(1);
        assert!(o.exceeded(11), "3 + 1 across the boundary");
        let mut o = Overrun::new(3, 10);
        o.add(3);
        assert!(!o.exceeded(10));
        assert!(!o.exceeded(20), "two windows later they are forgotten");
        o.add(1);
        assert!(!o.exceeded(21));
    }

    #[test]
    fn a_sequence_gap_counts_as_its_length_in_one_go() {
        let mut o = Overrun::new(5, 500);
        o.add(6);
        assert!(o.exceeded(1));
    }

    #[test]
    fn limit_zero_never_escalates() {
        let mut o = Overrun::new(0, 1);
        o.add(u64::MAX);
        o.add(u64::MAX);
        assert!(!o.exceeded(u64::MAX));
    }
}
