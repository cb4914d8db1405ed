//! Joint position and velocity limits in torque mode: the stack file's `JointLimits` and
//! `VelocityLimits` constraints (appendix A.4), which CartesI/O enforced in its QP and the
//! impedance law of eq. 3.21 alone does not.
//!
//! In torque mode nothing but the torque keeps a joint off its URDF end stop. Within a zone of
//! width `margin` (rad or m) before each position limit, the controller's torque that pushes
//! towards the limit fades out linearly (all of it at the zone's edge, none at the limit) and a
//! repulsive, damped torque grows: `τ_lim = −k d − b q̇` (q̇ only when it moves towards the
//! limit), `d` the depth in the zone, with `k = effort / margin` (the joint's full effort at the
//! limit) and `b = k · damping_time`. Beyond `velocity_ratio · v_max` a damping torque
//! `−(effort / (0.1 v_max)) (|q̇| − velocity_ratio · v_max) sign q̇` opposes the motion (the
//! joint's full effort 10 % of `v_max` above the soft speed) and the controller's torque along
//! the motion is faded out the same way. Joints without a finite limit, or with a zero effort
//! limit, are left alone. Allocation-free after construction.

use serde::Deserialize;

/// Parameters of the soft limits (`joint_limits:` block of the suspension file).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointLimitParams {
    /// Width of the zone before each position limit, rad (m for prismatic joints); at most a
    /// quarter of the joint's range is used.
    pub margin: f64,
    /// Damping time of the repulsive torque, s (`b = k · damping_time`).
    pub damping_time: f64,
    /// Fraction of the URDF velocity limit above which the velocity damping acts (0..1].
    pub velocity_ratio: f64,
}

impl Default for JointLimitParams {
    fn default() -> Self {
        Self {
            margin: 0.1,
            damping_time: 0.05,
            velocity_ratio: 0.9,
        }
    }
}

impl JointLimitParams {
    /// Checks finite and positive values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.margin.is_finite() && self.margin > 0.0) {
            return Err(format!(
                "joint_limits.margin: must be finite and > 0, got {}",
                self.margin
            ));
        }
        if !(self.damping_time.is_finite() && self.damping_time >= 0.0) {
            return Err(format!(
                "joint_limits.damping_time: must be finite and >= 0 s, got {}",
                self.damping_time
            ));
        }
        if !(self.velocity_ratio > 0.0 && self.velocity_ratio <= 1.0) {
            return Err(format!(
                "joint_limits.velocity_ratio: must be in (0, 1], got {}",
                self.velocity_ratio
            ));
        }
        Ok(())
    }
}

/// One joint's limits as the guard uses them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointBounds {
    /// Lower position limit (rad or m; `-inf`: none).
    pub lower: f64,
    /// Upper position limit (rad or m; `+inf`: none).
    pub upper: f64,
    /// Velocity limit (rad/s or m/s; `+inf` or ≤ 0: none).
    pub velocity: f64,
    /// Effort limit (N·m or N; ≤ 0 or non-finite: the joint is left alone).
    pub effort: f64,
}

#[derive(Clone, Copy, Debug)]
struct Guarded {
    lower: f64,
    upper: f64,
    margin: f64,
    k: f64,
    b: f64,
    v_soft: f64,
    v_band: f64,
    kv: f64,
    position: bool,
    velocity: bool,
}

/// The soft position and velocity limits of every actuated joint.
#[derive(Clone, Debug)]
pub struct JointLimitGuard {
    joints: Vec<Guarded>,
    active: Vec<bool>,
}

impl JointLimitGuard {
    /// Builds the guard; `position` / `velocity` switch the two kinds on (the stack file's
    /// `JointLimits` / `VelocityLimits` constraints). Errors name the joint index whose limits
    /// are inverted (`lower > upper`) or NaN.
    pub fn new(
        bounds: &[JointBounds],
        params: JointLimitParams,
        position: bool,
        velocity: bool,
    ) -> Result<Self, String> {
        params.validate()?;
        let mut joints = Vec::with_capacity(bounds.len());
        for (i, b) in bounds.iter().enumerate() {
            if b.lower.is_nan() || b.upper.is_nan() || b.lower > b.upper {
                return Err(format!(
                    "joint {i}: invalid position limits [{}, {}]",
                    b.lower, b.upper
                ));
            }
            let effort_ok = b.effort.is_finite() && b.effort > 0.0;
            let range = b.upper - b.lower;
            let pos = position && effort_ok && range.is_finite() && range > 0.0;
            let margin = if pos {
                params.margin.min(0.25 * range)
            } else {
                params.margin
            };
            let k = if effort_ok { b.effort / margin } else { 0.0 };
            let vel = velocity && effort_ok && b.velocity.is_finite() && b.velocity > 0.0;
            let v_soft = if vel {
                params.velocity_ratio * b.velocity
            } else {
                f64::INFINITY
            };
            joints.push(Guarded {
                lower: b.lower,
                upper: b.upper,
                margin,
                k,
                b: k * params.damping_time,
                v_soft,
                v_band: 0.1 * b.velocity,
                kv: if vel {
                    b.effort / (0.1 * b.velocity)
                } else {
                    0.0
                },
                position: pos,
                velocity: vel,
            });
        }
        let n = joints.len();
        Ok(Self {
            joints,
            active: vec![false; n],
        })
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// Whether the guard has no joint.
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Whether joint `i` was inside a limit zone (position or velocity) in the last
    /// [`apply`](Self::apply).
    pub fn active(&self, i: usize) -> bool {
        self.active.get(i).copied().unwrap_or(false)
    }

    /// Applies the soft limits to the controller's torque `tau` (N·m or N, one per joint) at
    /// the joint positions `q` and velocities `qd`. Entries beyond the shortest slice are left
    /// as they are; non-finite `q`/`qd` leave the joint's torque unchanged.
    pub fn apply(&mut self, q: &[f64], qd: &[f64], tau: &mut [f64]) {
        for (i, ((g, t), (&qi, &vi))) in self
            .joints
            .iter()
            .zip(tau.iter_mut())
            .zip(q.iter().zip(qd))
            .enumerate()
        {
            self.active[i] = false;
            if !(qi.is_finite() && vi.is_finite()) {
                continue;
            }
            if g.position {
                // depth into the zone (> 0 inside), and the direction towards that limit
                let d_hi = qi - (g.upper - g.margin);
                let d_lo = (g.lower + g.margin) - qi;
                let (d, towards) = if d_hi > 0.0 {
                    (d_hi, 1.0)
                } else if d_lo > 0.0 {
                    (d_lo, -1.0)
                } else {
                    (0.0, 0.0)
                };
                if d > 0.0 {
                    self.active[i] = true;
                    let fade = (1.0 - d / g.margin).max(0.0);
                    if *t * towards > 0.0 {
                        *t *= fade;
                    }
                    // repulsive spring and damping of the motion towards the limit
                    let v_in = (vi * towards).max(0.0);
                    *t -= towards * (g.k * d + g.b * v_in);
                }
            }
            if g.velocity && vi.abs() > g.v_soft {
                self.active[i] = true;
                let s = vi.signum();
                let over = vi.abs() - g.v_soft;
                if *t * s > 0.0 {
                    *t *= (1.0 - over / g.v_band).max(0.0);
                }
                *t -= s * g.kv * over;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn knee() -> JointBounds {
        JointBounds {
            lower: -2.4,
            upper: 2.4,
            velocity: 8.8,
            effort: 304.0,
        }
    }

    /// The guard of one [`knee`] with the default parameters, its position limits on or off
    /// (velocity limits on).
    fn knee_guard(position_limits: bool) -> JointLimitGuard {
        JointLimitGuard::new(
            &[knee()],
            JointLimitParams::default(),
            position_limits,
            true,
        )
        .unwrap()
    }

    /// The torque (N·m) `g` makes of `tau` for its one joint at `q` (rad) moving at `qd`
    /// (rad/s).
    fn applied(g: &mut JointLimitGuard, q: f64, qd: f64, tau: f64) -> f64 {
        let mut t = [tau];
        g.apply(&[q], &[qd], &mut t);
        t[0]
    }

    #[test]
    fn no_effect_away_from_the_limits() {
        let mut g = knee_guard(true);
        let tau = applied(&mut g, 1.0, 2.0, 123.0);
        assert_eq!(tau, 123.0);
        assert!(!g.active(0));
    }

    #[test]
    fn inside_the_zone_the_push_fades_and_a_spring_repels() {
        let mut g = knee_guard(true);
        // halfway into the 0.1 rad zone below 2.4 rad, pushed up with 200 N·m, at rest:
        // 200·0.5 − (304/0.1)·0.05 = 100 − 152 = −52 N·m
        let tau = applied(&mut g, 2.35, 0.0, 200.0);
        assert!((tau + 52.0).abs() < 1e-9, "{}", tau);
        assert!(g.active(0));
        // a torque pulling away from the limit is kept, and moving in is damped
        let tau = applied(&mut g, 2.35, 1.0, -50.0);
        let k = 3040.0;
        assert!(
            (tau - (-50.0 - k * 0.05 - k * 0.05)).abs() < 1e-9,
            "{}",
            tau
        );
        // lower limit mirrors
        let tau = applied(&mut g, -2.35, 0.0, -200.0);
        assert!((tau - 52.0).abs() < 1e-9);
    }

    #[test]
    fn a_joint_driven_at_full_effort_towards_its_limit_stops_short_of_it() {
        // one joint, inertia 0.5 kg·m², the controller pushing up with its full effort
        let b = knee();
        let mut g = JointLimitGuard::new(&[b], JointLimitParams::default(), true, true).unwrap();
        let inertia = 0.5;
        let (mut q, mut v) = (1.5, 0.0);
        let dt = 0.0005;
        let mut qmax: f64 = q;
        let mut vmax: f64 = 0.0;
        for _ in 0..20_000 {
            let tau = applied(&mut g, q, v, b.effort);
            let t = tau.clamp(-b.effort, b.effort);
            v += t / inertia * dt;
            q += v * dt;
            qmax = qmax.max(q);
            vmax = vmax.max(v.abs());
        }
        eprintln!(
            "peak q {qmax:.4} rad vs limit {} rad; peak |qd| {vmax:.3} rad/s vs limit {} rad/s",
            b.upper, b.velocity
        );
        assert!(qmax < b.upper, "overshot the limit: {qmax}");
        assert!(q < b.upper && q > b.upper - 0.1, "rests in the zone: {q}");
        assert!(v.abs() < 1e-3, "at rest: {v}");
        assert!(vmax < b.velocity, "velocity limit: {vmax}");
    }

    #[test]
    fn switches_and_bad_limits() {
        // JointLimits off: nothing near the position limit
        let mut g = knee_guard(false);
        let tau = applied(&mut g, 2.39, 0.0, 200.0);
        assert_eq!(tau, 200.0);
        // VelocityLimits on: above 0.9·8.8 rad/s the motion is damped
        let tau = applied(&mut g, 0.0, 8.8, 0.0);
        assert!(tau < 0.0);
        let inv = JointBounds {
            lower: 1.0,
            upper: -1.0,
            ..knee()
        };
        let e = JointLimitGuard::new(&[knee(), inv], JointLimitParams::default(), true, true)
            .unwrap_err();
        assert!(e.contains("joint 1"), "{e}");
        // continuous joint (infinite limits) and a zero effort: untouched
        let wheel = JointBounds {
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            velocity: 20.0,
            effort: 0.0,
        };
        let mut g =
            JointLimitGuard::new(&[wheel], JointLimitParams::default(), true, true).unwrap();
        let tau = applied(&mut g, 1e6, 100.0, 5.0);
        assert_eq!(tau, 5.0);
    }
}
