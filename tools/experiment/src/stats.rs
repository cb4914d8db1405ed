//! Statistics across seeds: medians with a 95 % bootstrap confidence interval (seeded, so a
//! report is reproducible), fall rates with their Wilson interval, and the paired tests that
//! turn a comparative claim into "agrees", "disagrees" or "not distinguishable".

/// Bootstrap resamples per interval.
pub const BOOTSTRAP_REPS: usize = 4000;

/// Seed of the bootstrap's generator: the same runs always give the same intervals.
pub const BOOTSTRAP_SEED: u64 = 0x5eed_c41a_0015;

/// Two-sided significance level of every test, and 1 − the confidence of every interval.
pub const ALPHA: f64 = 0.05;

/// z of the two-sided 95 % normal interval (Wilson).
const Z95: f64 = 1.959963984540054;

/// SplitMix64: a small, portable, seeded generator (enough for resampling indices).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A uniform index in `0..n` (`n` > 0).
    pub fn index(&mut self, n: usize) -> usize {
        ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * n as f64) as usize % n
    }
}

/// Median of `v` (mean of the two middle values for an even count); `None` when empty or any
/// value is not finite.
pub fn median(v: &[f64]) -> Option<f64> {
    crate::metrics::quantile(v, 0.5)
}

/// Percentile bootstrap 95 % interval of the median of `v` ([`BOOTSTRAP_REPS`] resamples,
/// generator seeded with [`BOOTSTRAP_SEED`]). One value gives the degenerate interval
/// `[v, v]`; `None` when empty.
pub fn bootstrap_median_ci(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let mut rng = Rng::new(BOOTSTRAP_SEED);
    let mut meds = Vec::with_capacity(BOOTSTRAP_REPS);
    let mut sample = vec![0.0; v.len()];
    for _ in 0..BOOTSTRAP_REPS {
        for s in sample.iter_mut() {
            *s = v[rng.index(v.len())];
        }
        meds.push(median(&sample)?);
    }
    Some((
        crate::metrics::quantile(&meds, ALPHA / 2.0)?,
        crate::metrics::quantile(&meds, 1.0 - ALPHA / 2.0)?,
    ))
}

/// Wilson score 95 % interval of a proportion of `k` successes in `n` trials; `None` for
/// `n` = 0.
pub fn wilson(k: usize, n: usize) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    Some(((centre - half).max(0.0), (centre + half).min(1.0)))
}

/// Two-sided exact sign test: the probability, under "either sign equally likely", of a split
/// at least as uneven as `pos` against `neg` (ties are left out before calling).
pub fn sign_test_p(pos: usize, neg: usize) -> f64 {
    let n = pos + neg;
    if n == 0 {
        return 1.0;
    }
    let k = pos.min(neg);
    // P(X ≤ k) for X ~ Binomial(n, 1/2), doubled.
    let mut c = 1.0f64; // C(n, 0)
    let mut tail = 0.0;
    for i in 0..=k {
        if i > 0 {
            c = c * (n - i + 1) as f64 / i as f64;
        }
        tail += c;
    }
    (2.0 * tail / 2f64.powi(n as i32)).min(1.0)
}

/// The verdict of a claim.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The claim holds with confidence.
    Agrees,
    /// The opposite holds with confidence.
    Disagrees,
    /// Neither holds with confidence (or nothing was measured).
    NotDistinguishable,
}

impl Verdict {
    /// `agrees`, `disagrees` or `not distinguishable` (summary.json's `verdict`).
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Agrees => "agrees",
            Verdict::Disagrees => "disagrees",
            Verdict::NotDistinguishable => "not distinguishable",
        }
    }

    /// Conjunction of sub-claims: agrees when every part agrees, disagrees when any part
    /// disagrees, otherwise not distinguishable. An empty list is not distinguishable.
    pub fn all(parts: &[Verdict]) -> Verdict {
        if parts.is_empty() {
            Verdict::NotDistinguishable
        } else if parts.contains(&Verdict::Disagrees) {
            Verdict::Disagrees
        } else if parts.iter().all(|v| *v == Verdict::Agrees) {
            Verdict::Agrees
        } else {
            Verdict::NotDistinguishable
        }
    }
}

/// Outcome of one paired comparison "a < b".
#[derive(Debug, Clone, PartialEq)]
pub struct Paired {
    /// The verdict on "a < b".
    pub verdict: Verdict,
    /// Pairs compared (seeds where both were measured).
    pub n: usize,
    /// Median of the paired differences a − b.
    pub median_diff: Option<f64>,
    /// 95 % bootstrap interval of the median paired difference.
    pub diff_ci95: Option<(f64, f64)>,
    /// Sign-test p-value (two-sided); `None` for the single deterministic run.
    pub p: Option<f64>,
    /// The test used, in words.
    pub test: String,
}

/// The finite paired differences a − b, their median and its 95 % bootstrap interval: what
/// every paired test reports besides its verdict.
struct Diffs {
    values: Vec<f64>,
    median: Option<f64>,
    ci95: Option<(f64, f64)>,
}

impl Diffs {
    fn of(pairs: &[(f64, f64)]) -> Diffs {
        let values: Vec<f64> = pairs
            .iter()
            .map(|(a, b)| a - b)
            .filter(|d| d.is_finite())
            .collect();
        Diffs {
            median: median(&values),
            ci95: bootstrap_median_ci(&values),
            values,
        }
    }

    /// The test's outcome: `verdict` over `n` pairs, with these differences.
    fn outcome(self, verdict: Verdict, n: usize, p: Option<f64>, test: String) -> Paired {
        Paired {
            verdict,
            n,
            median_diff: self.median,
            diff_ci95: self.ci95,
            p,
            test,
        }
    }
}

/// Name of the test of a single run of a seed-independent (deterministic) scenario.
pub const DIRECT_TEST: &str = "direct comparison of one run (the scenario has no random part and the lockstep simulation is deterministic: more seeds repeat the same run)";

/// Tests the claim "a < b" on paired values (the same terrain seed in both). `deterministic`:
/// the scenario does not depend on the seed, so one pair is the whole population and the two
/// numbers are compared directly (equal numbers are not distinguishable). Otherwise a
/// two-sided exact sign test at 95 % over the pairs (ties left out): agrees when
/// significantly more pairs have a < b, disagrees when significantly more have a > b.
pub fn paired_less(pairs: &[(f64, f64)], deterministic: bool) -> Paired {
    let pairs: Vec<(f64, f64)> = pairs
        .iter()
        .copied()
        // ±∞ stands for "never" (a response that never settles) and compares as such; two
        // equal infinities are a tie.
        .filter(|(a, b)| !(a.is_nan() || b.is_nan()))
        .collect();
    let n = pairs.len();
    let d = Diffs::of(&pairs);
    let neg = pairs.iter().filter(|(a, b)| a < b).count();
    let pos = pairs.iter().filter(|(a, b)| a > b).count();
    if deterministic && n == 1 {
        let verdict = if neg == 1 {
            Verdict::Agrees
        } else if pos == 1 {
            Verdict::Disagrees
        } else {
            Verdict::NotDistinguishable
        };
        return d.outcome(verdict, n, None, DIRECT_TEST.into());
    }
    let p = sign_test_p(pos, neg);
    let verdict = if n == 0 || p >= ALPHA {
        Verdict::NotDistinguishable
    } else if neg > pos {
        Verdict::Agrees
    } else {
        Verdict::Disagrees
    };
    let test = format!("two-sided exact sign test on {n} paired seeds (ties left out), 95 %");
    d.outcome(verdict, n, Some(p), test)
}

/// Tests "|a − b| ≤ margin" (a claim that two settings stay close) on paired values: agrees
/// when the 95 % bootstrap interval of the median paired difference lies inside ±margin,
/// disagrees when it lies entirely outside, otherwise not distinguishable. For one run of a
/// deterministic scenario the difference itself is compared with the margin.
pub fn paired_within(pairs: &[(f64, f64)], margin: f64, deterministic: bool) -> Paired {
    let d = Diffs::of(pairs);
    let n = d.values.len();
    if deterministic && n == 1 {
        let verdict = if d.values[0].abs() <= margin {
            Verdict::Agrees
        } else {
            Verdict::Disagrees
        };
        return d.outcome(verdict, n, None, DIRECT_TEST.into());
    }
    let verdict = match d.ci95 {
        Some((lo, hi)) if n >= 2 && lo >= -margin && hi <= margin => Verdict::Agrees,
        Some((lo, hi)) if n >= 2 && (lo > margin || hi < -margin) => Verdict::Disagrees,
        _ => Verdict::NotDistinguishable,
    };
    let test = format!(
        "equivalence: 95 % bootstrap interval of the median paired difference over {n} seeds inside ±{margin}"
    );
    d.outcome(verdict, n, None, test)
}

/// Tests a yes/no claim ("the robot falls") observed in `k` of `n` runs. Deterministic single
/// run: the outcome itself. Otherwise: agrees when the 95 % Wilson interval of the rate lies
/// above 1/2 (it holds on most terrains, with confidence), disagrees when it lies below 1/2.
pub fn proportion(k: usize, n: usize, deterministic: bool) -> (Verdict, String) {
    if n == 0 {
        return (Verdict::NotDistinguishable, "not measured".into());
    }
    if deterministic && n == 1 {
        let v = if k == 1 {
            Verdict::Agrees
        } else {
            Verdict::Disagrees
        };
        return (v, DIRECT_TEST.into());
    }
    let (lo, hi) = wilson(k, n).unwrap_or((0.0, 1.0));
    let v = if lo > 0.5 {
        Verdict::Agrees
    } else if hi < 0.5 {
        Verdict::Disagrees
    } else {
        Verdict::NotDistinguishable
    };
    (
        v,
        format!(
            "95 % Wilson interval of the rate over {n} seeds above 1/2 (agrees) or below (disagrees)"
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_hand_values() {
        // k = 0, n = 10: [0, 0.2775] (standard tables).
        let (lo, hi) = wilson(0, 10).unwrap();
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson(5, 10).unwrap();
        assert!((lo - 0.2366).abs() < 1e-3 && (hi - 0.7634).abs() < 1e-3);
    }

    #[test]
    fn sign_test_matches_the_binomial() {
        assert!((sign_test_p(10, 0) - 2.0 / 1024.0).abs() < 1e-12);
        assert!((sign_test_p(1, 9) - 22.0 / 1024.0).abs() < 1e-12);
        assert!((sign_test_p(8, 2) - 112.0 / 1024.0).abs() < 1e-12);
        assert_eq!(sign_test_p(0, 0), 1.0);
        assert_eq!(sign_test_p(3, 3), 1.0);
    }

    #[test]
    fn bootstrap_is_reproducible_and_brackets_the_median() {
        let v: Vec<f64> = (0..20).map(|i| (i as f64 * 0.37).sin()).collect();
        let a = bootstrap_median_ci(&v).unwrap();
        assert_eq!(a, bootstrap_median_ci(&v).unwrap());
        let m = median(&v).unwrap();
        assert!(a.0 <= m && m <= a.1, "{a:?} {m}");
        assert_eq!(bootstrap_median_ci(&[2.0]), Some((2.0, 2.0)));
    }

    #[test]
    fn paired_tests_need_confidence() {
        let clear: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, i as f64 + 1.0)).collect();
        assert_eq!(paired_less(&clear, false).verdict, Verdict::Agrees);
        let rev: Vec<(f64, f64)> = clear.iter().map(|(a, b)| (*b, *a)).collect();
        assert_eq!(paired_less(&rev, false).verdict, Verdict::Disagrees);
        // 7 of 10: p = 0.34, not enough.
        let mixed: Vec<(f64, f64)> = (0..10)
            .map(|i| if i < 7 { (0.0, 1.0) } else { (1.0, 0.0) })
            .collect();
        assert_eq!(
            paired_less(&mixed, false).verdict,
            Verdict::NotDistinguishable
        );
        // One seed of a random terrain is never enough.
        assert_eq!(
            paired_less(&[(0.0, 1.0)], false).verdict,
            Verdict::NotDistinguishable
        );
        assert_eq!(paired_less(&[(0.0, 1.0)], true).verdict, Verdict::Agrees);
        assert_eq!(
            paired_less(&[(1.0, 1.0)], true).verdict,
            Verdict::NotDistinguishable
        );
    }
}
