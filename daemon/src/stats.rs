//! Cycle timing: the RT thread pushes one [`CycleTiming`] per cycle into a lock-free ring; the
//! non-RT thread records them into HDR histograms (µs) and reports percentiles.

use hdrhistogram::Histogram;

/// Timing of one answered cycle, ns (CLOCK_MONOTONIC differences).
#[derive(Debug, Clone, Copy, Default)]
pub struct CycleTiming {
    /// State stamp → RT thread awake and holding the sample.
    pub wake_ns: u64,
    /// Awake → command published.
    pub compute_ns: u64,
    /// State stamp → command published.
    pub state_to_command_ns: u64,
}

/// Histograms of the three timings, in µs (1 µs … 10 s, 3 significant digits).
pub struct TimingHistograms {
    /// Wake-up latency after the state stamp.
    pub wake: Histogram<u64>,
    /// Compute time.
    pub compute: Histogram<u64>,
    /// State stamp → command publish.
    pub state_to_command: Histogram<u64>,
}

/// Percentile summary of one histogram, µs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// Percentiles of `h` (values in ns-resolution units scaled by `unit_per_us`).
    pub fn of(h: &Histogram<u64>, unit_per_us: f64) -> Self {
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            p50: h.value_at_quantile(0.5) as f64 / unit_per_us,
            p90: h.value_at_quantile(0.9) as f64 / unit_per_us,
            p99: h.value_at_quantile(0.99) as f64 / unit_per_us,
            p999: h.value_at_quantile(0.999) as f64 / unit_per_us,
            max: h.max() as f64 / unit_per_us,
        }
    }

    /// JSON object text.
    pub fn to_json(&self) -> String {
        format!(
            "{{\"count\":{},\"p50_us\":{:.2},\"p90_us\":{:.2},\"p99_us\":{:.2},\"p99_9_us\":{:.2},\"max_us\":{:.2}}}",
            self.count, self.p50, self.p90, self.p99, self.p999, self.max
        )
    }
}

impl Default for TimingHistograms {
    fn default() -> Self {
        Self::new()
    }
}

impl TimingHistograms {
    /// Empty histograms; values recorded in units of 0.1 µs.
    pub fn new() -> Self {
        let h = || {
            Histogram::new_with_bounds(1, 100_000_000, 3)
                .expect("static histogram bounds are valid")
        };
        TimingHistograms {
            wake: h(),
            compute: h(),
            state_to_command: h(),
        }
    }

    /// Records one cycle.
    pub fn record(&mut self, t: &CycleTiming) {
        self.wake.saturating_record((t.wake_ns / 100).max(1));
        self.compute.saturating_record((t.compute_ns / 100).max(1));
        self.state_to_command
            .saturating_record((t.state_to_command_ns / 100).max(1));
    }

    /// (wake, compute, state→command) percentiles, µs.
    pub fn summary(&self) -> [Percentiles; 3] {
        [
            Percentiles::of(&self.wake, 10.0),
            Percentiles::of(&self.compute, 10.0),
            Percentiles::of(&self.state_to_command, 10.0),
        ]
    }

    /// Multi-line text for the log (SIGUSR1).
    pub fn dump(&self) -> String {
        let [w, c, s] = self.summary();
        let line = |name: &str, p: &Percentiles| {
            format!(
                "{name:<18} n={:<8} p50={:>8.1}µs p90={:>8.1}µs p99={:>8.1}µs p99.9={:>8.1}µs max={:>8.1}µs",
                p.count, p.p50, p.p90, p.p99, p.p999, p.max
            )
        };
        format!(
            "{}\n{}\n{}",
            line("wake-up", &w),
            line("compute", &c),
            line("state->command", &s)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_in_microseconds() {
        let mut h = TimingHistograms::new();
        for i in 1..=100u64 {
            h.record(&CycleTiming {
                wake_ns: i * 1000,
                compute_ns: 5000,
                state_to_command_ns: 50_000,
            });
        }
        let [w, c, s] = h.summary();
        assert_eq!(w.count, 100);
        assert!((w.p50 - 50.0).abs() < 0.1, "{w:?}");
        assert!((w.max - 100.0).abs() < 0.1);
        assert!((c.p99 - 5.0).abs() < 0.01);
        assert!((s.p50 - 50.0).abs() < 0.1);
        assert!(h.dump().contains("wake-up"));
    }
}
