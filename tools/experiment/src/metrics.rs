//! Metric functions of the experiments: distribution statistics (quantiles, IQR, box-plot
//! figures), contact-loss events, step-response figures (rise, overshoot, settling, steady
//! error), falls and crossing time. Pure functions over sampled signals, so they are tested
//! with hand-checked numbers.

/// The `p`-quantile (0 ≤ p ≤ 1) of `values` by linear interpolation between order statistics
/// (the "type 7" definition of R and NumPy's default). `None` for an empty slice or when any
/// value is not finite.
pub fn quantile(values: &[f64], p: f64) -> Option<f64> {
    if values.is_empty() || !(0.0..=1.0).contains(&p) || values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    Some(quantile_sorted(&v, p))
}

fn quantile_sorted(v: &[f64], p: f64) -> f64 {
    let h = (v.len() - 1) as f64 * p;
    let lo = h.floor() as usize;
    let hi = h.ceil() as usize;
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

/// Interquartile range Q3 − Q1 of `values` (same unit as the values); `None` when empty or not
/// finite.
pub fn iqr(values: &[f64]) -> Option<f64> {
    Some(quantile(values, 0.75)? - quantile(values, 0.25)?)
}

/// The figures of one box in a box plot (same unit as the data).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxStats {
    /// Smallest value.
    pub min: f64,
    /// First quartile.
    pub q1: f64,
    /// Median.
    pub median: f64,
    /// Third quartile.
    pub q3: f64,
    /// Largest value.
    pub max: f64,
    /// Lower whisker: the smallest value ≥ Q1 − 1.5 IQR (Tukey).
    pub whisker_lo: f64,
    /// Upper whisker: the largest value ≤ Q3 + 1.5 IQR (Tukey).
    pub whisker_hi: f64,
}

impl BoxStats {
    /// Box-plot figures of `values`; `None` when empty or not finite.
    pub fn of(values: &[f64]) -> Option<BoxStats> {
        if values.is_empty() || values.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q1 = quantile_sorted(&v, 0.25);
        let q3 = quantile_sorted(&v, 0.75);
        let fence = 1.5 * (q3 - q1);
        let whisker_lo = v.iter().copied().find(|&x| x >= q1 - fence).unwrap_or(q1);
        let whisker_hi = v
            .iter()
            .rev()
            .copied()
            .find(|&x| x <= q3 + fence)
            .unwrap_or(q3);
        Some(BoxStats {
            min: v[0],
            q1,
            median: quantile_sorted(&v, 0.5),
            q3,
            max: v[v.len() - 1],
            whisker_lo,
            whisker_hi,
        })
    }
}

/// One contact-loss event: the vertical contact force stayed below the threshold from
/// `start_s` for `duration_s` (s, simulation time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactLoss {
    /// Time of the first sample below the threshold, s.
    pub start_s: f64,
    /// Time from the first sample below to the first sample back at or above the threshold
    /// (or to the last sample if the contact never returns), s.
    pub duration_s: f64,
}

/// Contact-loss events of one leg: maximal runs of samples with `fz[i] < threshold_n` (N).
/// A run that starts at the first sample counts too (the wheel started in the air). `time_s`
/// and `fz` are the same length; extra samples of the longer one are ignored.
pub fn contact_losses(time_s: &[f64], fz: &[f64], threshold_n: f64) -> Vec<ContactLoss> {
    let n = time_s.len().min(fz.len());
    let mut out = Vec::new();
    let mut start: Option<f64> = None;
    for i in 0..n {
        let below = fz[i] < threshold_n || !fz[i].is_finite();
        match (below, start) {
            (true, None) => start = Some(time_s[i]),
            (false, Some(s)) => {
                out.push(ContactLoss {
                    start_s: s,
                    duration_s: time_s[i] - s,
                });
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(ContactLoss {
            start_s: s,
            duration_s: time_s[n - 1] - s,
        });
    }
    out
}

/// Figures of a step response of a signal `y` toward `target` from `initial` (same unit as
/// `y`), times in s measured from the step. Rise, overshoot and settling are measured against
/// the response's own final value, as in the usual definition (MATLAB's `stepinfo`): a
/// compliant leg that stops short of its reference (the steady error of eq. 3.6 on the
/// ground) still has a rise and a settling time; how far short it stops is `steady_error`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepMetrics {
    /// Time from 10 % to 90 % of the way to the final value (s); `None` if the response never
    /// moved (final value within 5 % of the step of the start) or never got to 90 %.
    pub rise_time_s: Option<f64>,
    /// Largest excursion beyond the final value, in % of the distance start → final value
    /// (0 when never beyond, or when the response never moved).
    pub overshoot_pct: f64,
    /// Time after the step from which `y` stays within the band around the final value for
    /// good (s); `None` if it is outside the band at the last sample or never moved.
    pub settling_time_s: Option<f64>,
    /// |target − final value| (unit of y); the final value is the mean of y over the last
    /// 10 % of the window.
    pub steady_error: f64,
    /// Whether the oscillation after the rise dies out: from the first time y is 90 % of the
    /// way to its final value, the peak-to-peak of the second half over that of the first half
    /// (< 1: decaying); `None` if it never rose or was flat after the rise.
    pub oscillation_decay_ratio: Option<f64>,
}

/// Step-response figures of `y(t)` after a step at `t_step` from `initial` to `target`;
/// the settling band is `band` × |final − initial| (the thesis's A.2 uses 2 %: 0.02).
/// `None` when there are fewer than two samples after the step or the step size is 0.
pub fn step_response(
    t: &[f64],
    y: &[f64],
    t_step: f64,
    initial: f64,
    target: f64,
    band: f64,
) -> Option<StepMetrics> {
    let n = t.len().min(y.len());
    let idx: Vec<usize> = (0..n)
        .filter(|&i| t[i] >= t_step && y[i].is_finite())
        .collect();
    let size = target - initial;
    if idx.len() < 2 || size == 0.0 || !size.is_finite() {
        return None;
    }
    let tail = (idx.len() / 10).max(1);
    let final_value = idx[idx.len() - tail..].iter().map(|&i| y[i]).sum::<f64>() / tail as f64;
    let steady_error = (target - final_value).abs();
    let moved = final_value - initial;
    // The response went the commanded way by a measurable part of the step.
    let moved_fraction = moved / size;
    if moved_fraction.is_nan() || moved_fraction < 0.05 {
        return Some(StepMetrics {
            rise_time_s: None,
            overshoot_pct: 0.0,
            settling_time_s: None,
            steady_error,
            oscillation_decay_ratio: None,
        });
    }
    // Normalised progress: 0 at the start, 1 at the final value.
    let prog = |i: usize| (y[i] - initial) / moved;
    let t10 = idx.iter().find(|&&i| prog(i) >= 0.1).map(|&i| t[i]);
    let k90 = idx.iter().position(|&i| prog(i) >= 0.9);
    let t90 = k90.map(|k| t[idx[k]]);
    let rise_time_s = match (t10, t90) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let max_prog = idx
        .iter()
        .map(|&i| prog(i))
        .fold(f64::NEG_INFINITY, f64::max);
    let overshoot_pct = ((max_prog - 1.0) * 100.0).max(0.0);
    let tol = band * moved.abs();
    let last_out = idx.iter().rposition(|&i| (y[i] - final_value).abs() > tol);
    let settling_time_s = match last_out {
        None => Some(0.0),
        Some(k) if k + 1 < idx.len() => Some(t[idx[k + 1]] - t_step),
        Some(_) => None,
    };
    let oscillation_decay_ratio = k90.and_then(|k| {
        let post: Vec<f64> = idx[k..].iter().map(|&i| y[i]).collect();
        let half = post.len() / 2;
        let p2p = |v: &[f64]| {
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - v.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let first = p2p(&post[..half]);
        (half >= 2 && first > 0.0).then(|| p2p(&post[half..]) / first)
    });
    Some(StepMetrics {
        rise_time_s,
        overshoot_pct,
        settling_time_s,
        steady_error,
        oscillation_decay_ratio,
    })
}

/// Regulation of an angle toward zero from its value at `t_start` (attitude step): settling
/// time into `band` × |e0| (s from `t_start`), overshoot (largest excursion past zero, % of
/// |e0|) and divergence (the error in the last third of the window is larger in peak than in
/// the first third, or exceeds 1.5 |e0|).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegulationMetrics {
    /// Initial error |e0| (unit of the signal, rad for angles).
    pub initial_error: f64,
    /// Settling time, s; `None` if not settled at the end of the window.
    pub settling_time_s: Option<f64>,
    /// Overshoot past zero, % of |e0|.
    pub overshoot_pct: f64,
    /// Largest |error| in the last third of the window.
    pub final_peak: f64,
    /// Diverging or growing oscillation.
    pub diverged: bool,
}

/// Regulation figures of `e(t)` (reference 0) from `t_start`; see [`RegulationMetrics`].
/// `None` with fewer than three samples after `t_start` or a zero initial error.
pub fn regulation(t: &[f64], e: &[f64], t_start: f64, band: f64) -> Option<RegulationMetrics> {
    let n = t.len().min(e.len());
    let idx: Vec<usize> = (0..n)
        .filter(|&i| t[i] >= t_start && e[i].is_finite())
        .collect();
    if idx.len() < 3 {
        return None;
    }
    let e0 = e[idx[0]];
    if e0 == 0.0 {
        return None;
    }
    let a0 = e0.abs();
    let tol = band * a0;
    let last_out = idx.iter().rposition(|&i| e[i].abs() > tol);
    let settling_time_s = match last_out {
        None => Some(0.0),
        Some(k) if k + 1 < idx.len() => Some(t[idx[k + 1]] - t_start),
        Some(_) => None,
    };
    let past_zero = idx
        .iter()
        .map(|&i| -e[i] * e0.signum())
        .fold(0.0f64, f64::max);
    let third = idx.len() / 3;
    let peak = |s: &[usize]| s.iter().map(|&i| e[i].abs()).fold(0.0f64, f64::max);
    let first_peak = peak(&idx[..third.max(1)]);
    let final_peak = peak(&idx[idx.len() - third.max(1)..]);
    let max_all = peak(&idx);
    let diverged = max_all > 1.5 * a0 || (final_peak > first_peak && final_peak > tol);
    Some(RegulationMetrics {
        initial_error: a0,
        settling_time_s,
        overshoot_pct: past_zero / a0 * 100.0,
        final_peak,
        diverged,
    })
}

/// Index of the first sample whose tilt exceeds `limit_rad` (|roll| or |pitch|, rad): the
/// robot has fallen. `None` if it never does.
pub fn fall_index(roll: &[f64], pitch: &[f64], limit_rad: f64) -> Option<usize> {
    roll.iter().zip(pitch).position(|(r, p)| {
        r.abs() > limit_rad || p.abs() > limit_rad || !r.is_finite() || !p.is_finite()
    })
}

/// Half extents of the pelvis collision box (URDF `pelvis`: box 0.62 × 0.36 × 0.22 m), m.
pub const PELVIS_HALF_EXTENTS_M: [f64; 3] = [0.31, 0.18, 0.11];

/// Centre of the pelvis collision box above the base origin (URDF: `xyz="0 0 0.06"`), m.
pub const PELVIS_BOX_Z_M: f64 = 0.06;

/// Height above the floor (world z = 0) at which the pelvis box's lowest corner counts as
/// touching it, m.
pub const BASE_CONTACT_CLEARANCE_M: f64 = 0.01;

/// World z of the lowest corner of the pelvis collision box for a base at height `base_z` (m)
/// with roll and pitch (rad, ZYX; yaw does not change heights).
pub fn pelvis_lowest_z(base_z: f64, roll: f64, pitch: f64) -> f64 {
    // z row of R = Rz(yaw) Ry(pitch) Rx(roll): [-sin p, cos p sin r, cos p cos r]
    let row = [
        -pitch.sin(),
        pitch.cos() * roll.sin(),
        pitch.cos() * roll.cos(),
    ];
    let [hx, hy, hz] = PELVIS_HALF_EXTENTS_M;
    let mut low = f64::INFINITY;
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let c = [sx * hx, sy * hy, PELVIS_BOX_Z_M + sz * hz];
                low = low.min(base_z + row[0] * c[0] + row[1] * c[1] + row[2] * c[2]);
            }
        }
    }
    low
}

/// Index of the first sample at which the base touches the floor: the pelvis box's lowest
/// corner within [`BASE_CONTACT_CLEARANCE_M`] of world z = 0. A terrain box or block under the
/// base is not seen (the recording has no terrain heights under the base).
pub fn base_contact_index(base_z: &[f64], roll: &[f64], pitch: &[f64]) -> Option<usize> {
    (0..base_z.len().min(roll.len()).min(pitch.len()))
        .position(|i| pelvis_lowest_z(base_z[i], roll[i], pitch[i]) < BASE_CONTACT_CLEARANCE_M)
}

/// Time (s) from `t_start` until `x` (m, world) first reaches `x_goal`; `None` if never.
pub fn cross_time(t: &[f64], x: &[f64], t_start: f64, x_goal: f64) -> Option<f64> {
    t.iter()
        .zip(x)
        .find(|(ti, xi)| **ti >= t_start && **xi >= x_goal)
        .map(|(ti, _)| ti - t_start)
}

/// Root-mean-square of `values`; `None` when empty.
pub fn rms(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    Some((values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt())
}
