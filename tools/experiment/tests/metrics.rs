//! Metric functions against hand-checked numbers.

use chiron_experiment::metrics::*;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn quantiles_and_iqr_by_linear_interpolation() {
    // [1,2,3,4]: Q1 at h = 0.75 → 1.75, Q3 at h = 2.25 → 3.25, IQR 1.5.
    assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.25), Some(1.75));
    assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.75), Some(3.25));
    assert_eq!(iqr(&[4.0, 1.0, 3.0, 2.0]), Some(1.5));
    assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), Some(2.0));
    assert_eq!(quantile(&[5.0], 0.9), Some(5.0));
    assert_eq!(quantile(&[], 0.5), None);
    assert_eq!(quantile(&[1.0, f64::NAN], 0.5), None);
    assert_eq!(quantile(&[1.0, 2.0], 1.5), None);
}

#[test]
fn box_stats_use_tukey_whiskers() {
    // Q1 2, Q3 4, IQR 2, fences -1 and 7: 100 is an outlier, the upper whisker is 4.
    let b = BoxStats::of(&[1.0, 2.0, 3.0, 4.0, 100.0]).unwrap();
    assert_eq!(
        (b.min, b.q1, b.median, b.q3, b.max),
        (1.0, 2.0, 3.0, 4.0, 100.0)
    );
    assert_eq!((b.whisker_lo, b.whisker_hi), (1.0, 4.0));
    assert!(BoxStats::of(&[]).is_none());
}

#[test]
fn contact_loss_events_and_durations() {
    let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.1).collect();
    let fz = [100.0, 10.0, 5.0, 100.0, 100.0, 0.0, 0.0, 0.0, 100.0, 3.0];
    let ev = contact_losses(&t, &fz, 20.0);
    assert_eq!(ev.len(), 3);
    assert!(close(ev[0].start_s, 0.1, 1e-12) && close(ev[0].duration_s, 0.2, 1e-12));
    assert!(close(ev[1].start_s, 0.5, 1e-12) && close(ev[1].duration_s, 0.3, 1e-12));
    // Still in the air at the end: counted, lasting to the last sample.
    assert!(close(ev[2].start_s, 0.9, 1e-12) && close(ev[2].duration_s, 0.0, 1e-12));
    // Exactly at the threshold is contact.
    assert!(contact_losses(&t, &[20.0; 10], 20.0).is_empty());
    // Starting in the air counts.
    assert_eq!(contact_losses(&t[..3], &[0.0, 50.0, 50.0], 20.0).len(), 1);
}

fn first_order(tau: f64, t_step: f64, y0: f64, dy: f64) -> (Vec<f64>, Vec<f64>) {
    let t: Vec<f64> = (0..=12_000).map(|i| i as f64 * 0.001).collect();
    let y = t
        .iter()
        .map(|&ti| {
            if ti < t_step {
                y0
            } else {
                y0 + dy * (1.0 - (-(ti - t_step) / tau).exp())
            }
        })
        .collect();
    (t, y)
}

/// The rise, settling and overshoot of a first-order response with τ = 1 s: 10–90 % rise
/// τ ln 9 = 2.1972 s, 2 % settling τ ln 50 = 3.912 s, no overshoot.
fn assert_first_order_unit_tau(m: &StepMetrics) {
    assert!(close(m.rise_time_s.unwrap(), 9f64.ln(), 2e-3), "{m:?}");
    assert!(close(m.settling_time_s.unwrap(), 50f64.ln(), 2e-3), "{m:?}");
    assert!(m.overshoot_pct < 0.01, "{m:?}");
}

#[test]
fn first_order_step_rise_and_settling() {
    // y = 1 − e^(−t/τ), τ = 1 s: 10–90 % rise τ ln 9 = 2.1972 s, 2 % settling τ ln 50 = 3.912 s.
    let (t, y) = first_order(1.0, 1.0, 0.5, 0.1);
    let m = step_response(&t, &y, 1.0, 0.5, 0.6, 0.02).unwrap();
    // The final value is the tail's mean, a hair under the tail's last samples: no overshoot.
    assert_first_order_unit_tau(&m);
    // Last 10 % of the window (t ≥ 9.9 s after... about 9.9–11 s): error ≈ 0.1 e^(−10) ≈ 5e-6 m.
    assert!(m.steady_error < 1e-4, "{m:?}");
}

#[test]
fn underdamped_step_overshoot_matches_the_formula() {
    // ζ = 0.5, ω_n = 1: overshoot exp(−πζ/√(1−ζ²)) = 16.30 %.
    let (z, w) = (0.5f64, 1.0f64);
    let wd = w * (1.0 - z * z).sqrt();
    let t: Vec<f64> = (0..=30_000).map(|i| i as f64 * 0.001).collect();
    let y: Vec<f64> = t
        .iter()
        .map(|&t| {
            1.0 - (-z * w * t).exp() * ((wd * t).cos() + z / (1.0 - z * z).sqrt() * (wd * t).sin())
        })
        .collect();
    let m = step_response(&t, &y, 0.0, 0.0, 1.0, 0.02).unwrap();
    assert!(close(m.overshoot_pct, 16.30, 0.02), "{m:?}");
    assert!(
        m.settling_time_s.unwrap() > 5.0 && m.settling_time_s.unwrap() < 9.0,
        "{m:?}"
    );
}

#[test]
fn a_step_that_stops_short_is_measured_against_its_final_value() {
    // Reaches only half the commanded step (a compliant leg's steady error): rise and settling
    // are those of the first-order response toward where it ends, the error is the other half.
    let (t, y) = first_order(1.0, 0.0, 0.0, 0.5);
    let m = step_response(&t, &y, 0.0, 0.0, 1.0, 0.02).unwrap();
    assert_first_order_unit_tau(&m);
    assert!(close(m.steady_error, 0.5, 1e-3));
    assert!(
        step_response(&t, &y, 0.0, 1.0, 1.0, 0.02).is_none(),
        "zero step"
    );
}

#[test]
fn a_response_that_never_moves_has_no_rise_or_settling() {
    let t: Vec<f64> = (0..1000).map(|i| i as f64 * 0.002).collect();
    let y: Vec<f64> = t.iter().map(|&t| 0.01 * (5.0 * t).sin()).collect();
    let m = step_response(&t, &y, 0.0, 0.0, 1.0, 0.02).unwrap();
    assert_eq!(m.rise_time_s, None);
    assert_eq!(m.settling_time_s, None);
    assert_eq!(m.overshoot_pct, 0.0);
    assert!(m.steady_error > 0.98, "{m:?}");
    // Moving the wrong way is not a response either.
    let down: Vec<f64> = t.iter().map(|&t| -0.3 * t).collect();
    assert_eq!(
        step_response(&t, &down, 0.0, 0.0, 1.0, 0.02)
            .unwrap()
            .rise_time_s,
        None
    );
}

#[test]
fn regulation_settles_or_diverges() {
    let t: Vec<f64> = (0..=10_000).map(|i| i as f64 * 0.001).collect();
    // e = 0.1 e^(−t): into 5 % at ln 20 = 2.996 s, never past zero.
    let e: Vec<f64> = t.iter().map(|t| 0.1 * (-t).exp()).collect();
    let r = regulation(&t, &e, 0.0, 0.05).unwrap();
    assert!(close(r.settling_time_s.unwrap(), 20f64.ln(), 2e-3), "{r:?}");
    assert!(!r.diverged && r.overshoot_pct == 0.0);
    // Growing oscillation: 0.1 cos(2t) e^(0.3 t).
    let e: Vec<f64> = t
        .iter()
        .map(|t| 0.1 * (2.0 * t).cos() * (0.3 * t).exp())
        .collect();
    let r = regulation(&t, &e, 0.0, 0.05).unwrap();
    assert!(r.diverged && r.settling_time_s.is_none(), "{r:?}");
    assert!(r.overshoot_pct > 100.0);
}

#[test]
fn falls_and_crossing_time() {
    assert_eq!(fall_index(&[0.0, 0.1, 1.2], &[0.0, 0.0, 0.0], 1.0), Some(2));
    assert_eq!(fall_index(&[0.0, 0.1], &[0.0, -1.1], 1.0), Some(1));
    assert_eq!(fall_index(&[0.0, 0.1], &[0.0, 0.2], 1.0), None);
    let t = [0.0, 1.0, 2.0, 3.0];
    let x = [0.0, 0.5, 1.5, 2.5];
    assert_eq!(cross_time(&t, &x, 0.5, 1.0), Some(1.5));
    assert_eq!(cross_time(&t, &x, 0.5, 3.0), None);
    assert!(close(rms(&[3.0, -4.0]).unwrap(), (12.5f64).sqrt(), 1e-12));
}
