//! A claim cannot agree by construction: for every comparative finding of every experiment,
//! two (or more) identical distributions give "not distinguishable", on one run of a
//! deterministic scenario and on many seeds alike; clearly separated ones do not.

use chiron_experiment::analysis::{self, Group, Metric, Metrics};
use chiron_experiment::experiment;
use chiron_experiment::stats::{Rng, Verdict};

/// Every metric a finding reads, with seeded random values (flags random too).
fn metrics(rng: &mut Rng) -> Metrics {
    let mut m = Metrics::new();
    let mut u = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    for name in [
        "settling_time_s",
        "rise_time_s",
        "overshoot_pct",
        "steady_error_m",
        "roll_rate_iqr_rad_s",
        "roll_whisker_span_rad",
        "roll_p100_rad",
        "roll_p0_rad",
        "roll_abs_median_rad",
        "contact_losses_per_s",
        "peak_fz_n",
        "time_to_fall_s",
        "tilt_p95_rad",
        "z_track_rms_m",
        "roll_iqr_rad",
        "pitch_iqr_rad",
    ] {
        m.insert(name.into(), Metric::Num(0.01 + u()));
    }
    for name in ["settled", "fell", "tripped", "diverged"] {
        m.insert(name.into(), Metric::Bool(u() < 0.5));
    }
    m
}

/// Every configuration of `exp` gets the same metrics on each seed.
fn identical(exp: &experiment::Experiment, seeds: u64) -> Vec<Group> {
    let per_seed: Vec<(u64, Metrics)> = (1..=seeds)
        .map(|s| (s, metrics(&mut Rng::new(s * 31 + 7))))
        .collect();
    exp.runs
        .iter()
        .map(|r| Group {
            config: r.config.clone(),
            runs: per_seed.clone(),
        })
        .collect()
}

#[test]
fn identical_distributions_are_not_distinguishable() {
    let mut checked = 0;
    for name in experiment::names() {
        let exp = experiment::by_name(name, false).unwrap();
        for seeds in [1, 10] {
            let f = analysis::findings(name, &identical(&exp, seeds));
            let comparative: Vec<_> = f.iter().filter(|f| f.comparative).collect();
            assert!(!comparative.is_empty(), "{name}: no comparative finding");
            for c in comparative {
                assert_eq!(
                    c.verdict,
                    Verdict::NotDistinguishable,
                    "{name} ({seeds} seeds): {} — {}",
                    c.claim,
                    c.evidence
                );
                assert!(!c.agrees);
                checked += 1;
            }
        }
    }
    assert!(checked >= 40, "{checked}");
}

#[test]
fn separated_distributions_are_distinguished() {
    // Low's roll-rate spread below rigid's on each of 10 seeds: the sign test agrees
    // (p = 0.002); reversed, it disagrees. The same data on one seed: not distinguishable.
    let exp = experiment::by_name("demo", false).unwrap();
    let make = |low: f64, rigid: f64, seeds: u64| -> Vec<Group> {
        exp.runs
            .iter()
            .map(|r| Group {
                config: r.config.clone(),
                runs: (1..=seeds)
                    .map(|s| {
                        let mut m = metrics(&mut Rng::new(s));
                        let v = if r.config == "low" { low } else { rigid };
                        m.insert(
                            "roll_rate_iqr_rad_s".into(),
                            Metric::Num(v + s as f64 * 1e-3),
                        );
                        (s, m)
                    })
                    .collect(),
            })
            .collect()
    };
    let verdict = |g: &[Group]| {
        analysis::findings("demo", g)
            .into_iter()
            .find(|f| f.claim.contains("roll-rate spread"))
            .unwrap()
            .verdict
    };
    assert_eq!(verdict(&make(0.1, 0.2, 10)), Verdict::Agrees);
    assert_eq!(verdict(&make(0.2, 0.1, 10)), Verdict::Disagrees);
    assert_eq!(verdict(&make(0.1, 0.2, 1)), Verdict::NotDistinguishable);
}
