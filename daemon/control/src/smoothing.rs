//! Smoothness: first-order filter for gains and references, per-joint torque rate limiter.
//!
//! Stiffness, damping and reference changes reach the control law through a first-order
//! low-pass `y += α (target − y)` with `α = 1 − exp(−rate · dt)`, and every joint's commanded
//! torque changes by at most a fixed number of N·m per cycle, so a new gain or a plugin switch
//! never kicks the robot.

use nalgebra::DVector;

/// Discrete first-order low-pass filter coefficient for a rate (1/s) and a period (s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirstOrderFilter {
    alpha: f64,
}

impl FirstOrderFilter {
    /// Filter with time constant 1/`rate` (rate in 1/s, ≥ 0; `f64::INFINITY` passes through)
    /// sampled every `dt` s: α = 1 − exp(−rate·dt).
    pub fn new(rate: f64, dt: f64) -> Self {
        let alpha = if rate.is_infinite() {
            1.0
        } else {
            1.0 - (-(rate.max(0.0)) * dt.max(0.0)).exp()
        };
        Self { alpha }
    }

    /// The per-step blend factor α ∈ [0, 1].
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// One step on a scalar: returns y + α (target − y).
    pub fn step(&self, y: f64, target: f64) -> f64 {
        y + self.alpha * (target - y)
    }

    /// One step in place on a slice of equal length to `target` (extra entries are ignored).
    pub fn step_slice(&self, y: &mut [f64], target: &[f64]) {
        for (v, t) in y.iter_mut().zip(target) {
            *v += self.alpha * (*t - *v);
        }
    }
}

/// Limits the change of each joint's torque per cycle (N·m per cycle).
#[derive(Clone, Debug)]
pub struct TorqueRateLimiter {
    max_step: DVector<f64>,
    last: DVector<f64>,
    primed: bool,
}

impl TorqueRateLimiter {
    /// `n` joints, all limited to `max_step` N·m per cycle (must be > 0).
    pub fn new(n: usize, max_step: f64) -> Self {
        Self {
            max_step: DVector::from_element(n, max_step),
            last: DVector::zeros(n),
            primed: false,
        }
    }

    /// Sets the limit of joint `i` (N·m per cycle).
    pub fn set_limit(&mut self, i: usize, max_step: f64) {
        if i < self.max_step.len() {
            self.max_step[i] = max_step;
        }
    }

    /// Starts from `tau` (the torque currently applied) so the next command is limited
    /// relative to it (bumpless start). Slices shorter than n leave the rest unchanged.
    pub fn reset(&mut self, tau: &[f64]) {
        for (l, t) in self.last.iter_mut().zip(tau) {
            *l = *t;
        }
        self.primed = true;
    }

    /// Clamps `tau` in place to within ±limit of the last output, and remembers it.
    /// The first call without a [`reset`](Self::reset) starts from zero torque.
    pub fn limit(&mut self, tau: &mut [f64]) {
        self.primed = true;
        for ((t, l), m) in tau
            .iter_mut()
            .zip(self.last.iter_mut())
            .zip(self.max_step.iter())
        {
            let lo = *l - *m;
            let hi = *l + *m;
            *t = if t.is_nan() { *l } else { t.clamp(lo, hi) };
            *l = *t;
        }
    }

    /// Last limited torque (N·m).
    pub fn last(&self) -> &DVector<f64> {
        &self.last
    }

    /// Whether `reset` or `limit` has been called.
    pub fn is_primed(&self) -> bool {
        self.primed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filter_hand_values() {
        // rate 10/s, dt 0.002 s: α = 1 − e^−0.02 = 0.0198013…
        let f = FirstOrderFilter::new(10.0, 0.002);
        assert!((f.alpha() - 0.019_801_326_693_244_7).abs() < 1e-12);
        let y = f.step(0.0, 1.0);
        assert!((y - f.alpha()).abs() < 1e-15);
        // after 1/rate = 0.1 s = 50 steps the step response reaches 1 − 1/e
        let mut y = 0.0;
        for _ in 0..50 {
            y = f.step(y, 1.0);
        }
        assert!((y - (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        assert_eq!(
            FirstOrderFilter::new(f64::INFINITY, 0.002).step(0.0, 3.0),
            3.0
        );
        let mut v = [0.0, 10.0];
        f.step_slice(&mut v, &[1.0, 10.0]);
        assert!((v[0] - f.alpha()).abs() < 1e-15 && v[1] == 10.0);
    }

    #[test]
    fn rate_limiter_clamps_steps() {
        let mut r = TorqueRateLimiter::new(2, 0.5);
        r.reset(&[1.0, -1.0]);
        let mut t = [10.0, -1.2];
        r.limit(&mut t);
        assert_eq!(t, [1.5, -1.2]);
        let mut t = [10.0, f64::NAN];
        r.limit(&mut t);
        assert_eq!(t, [2.0, -1.2]);
        r.set_limit(0, 3.0);
        let mut t = [10.0, -1.2];
        r.limit(&mut t);
        assert_eq!(t[0], 5.0);
    }
}
