//! Smoothness: first-order filter for gains and references.
//!
//! Stiffness, damping and reference changes reach the control law through a first-order
//! low-pass `y += α (target − y)` with `α = 1 − exp(−rate · dt)`, so a new gain never kicks
//! the robot. The torque rate limit is not here: `chirond` applies one limiter, in N·m/s per
//! joint, to its final command, starting from the torque the HAL reports as applied.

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
}
