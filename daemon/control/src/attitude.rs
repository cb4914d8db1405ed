//! Attitude (roll/pitch) controller of chapter 5 (eq. 5.1–5.7).
//!
//! Roll and pitch come from the IMU quaternion; a PD law drives them to zero (eq. 5.1) with
//! K_v = 2ζ√K_p (eq. 5.2); the commanded angular acceleration is integrated into a command
//! angle α and rate α̇, which each leg turns into a vertical offset of its contact reference with
//! the lever arm to its paired leg (eq. 5.3–5.5), summed over roll and pitch (eq. 5.6).
//!
//! Where text and equation disagree: eq. 5.4–5.5 print the velocity as `d/2 cos(α) α`; the
//! time derivative of `d/2 sin(α)` is `d/2 cos(α) α̇`, which is what we use.
//!
//! Sign convention (base frame, x forward, y left, z up): a base rolled by θ > 0 has its left
//! side high; the integrated command α tends to −θ_terrain, and a leg on the +y side of its pair
//! gets Δz = −(d/2) sin α_roll (its contact moves up towards the base, the left side comes down).
//! For pitch θ > 0 (nose down) a leg on the +x side of its pair gets Δz = +(d/2) sin α_pitch.
//! The lever arm d is the distance between the two contacts perpendicular to the rotation axis
//! (|Δy| for roll, |Δx| for pitch), which is what eq. 5.3's geometry (Fig. 5.1) measures.
//!
//! Limits the thesis leaves out (issue 11, [`AttitudeLimits`]): |α| and |α̇| are clamped, and
//! each leg's total offset |Δz_tot| (eq. 5.6) is clamped to what the leg can reach. Anti-windup
//! by conditional integration: an axis whose next integration step would move some leg's
//! offset further in a direction that leg cannot go (its Δz at the clamp, or the leg reported
//! saturated by [`AttitudeController::set_leg_saturated`]: a joint in its limit zone, a
//! tracking error the leg cannot close) is not integrated that step (α̇ = α̈ = 0), so α does
//! not wind up while the legs are saturated. Switching the controller off does not step the
//! offsets to 0: [`AttitudeController::start_ramp_out`] takes α (and every offset with it) to
//! 0 along a quintic in `ramp_out_time`, starting with the current α̇.

use crate::ControlError;
use nalgebra::{UnitQuaternion, Vector3};

/// Roll and pitch (rad) of the base in the world frame from its orientation quaternion
/// (Z-Y-X Euler angles: R = Rz(yaw) Ry(pitch) Rx(roll)).
pub fn roll_pitch(q: &UnitQuaternion<f64>) -> (f64, f64) {
    let (roll, pitch, _yaw) = q.euler_angles();
    (roll, pitch)
}

/// PD gains of one axis (eq. 5.1–5.2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisGains {
    /// Proportional gain K_p, 1/s² (rad/s² per rad). ≥ 0.
    pub kp: f64,
    /// Damping ratio ζ (unitless), K_v = 2ζ√K_p. ≥ 0.
    pub zeta: f64,
}

impl AxisGains {
    /// K_v = 2ζ√K_p (eq. 5.2), 1/s.
    pub fn kv(&self) -> f64 {
        // eq. 5.2
        2.0 * self.zeta * self.kp.max(0.0).sqrt()
    }

    /// 1 % settling time t_s = 4.6 / (ζ√K_p) of eq. 5.7, s (infinite when K_p or ζ is 0).
    pub fn settling_time(&self) -> f64 {
        // eq. 5.7
        4.6 / (self.zeta * self.kp.max(0.0).sqrt())
    }

    /// Checks finite and non-negative gains.
    pub fn validate(&self) -> Result<(), ControlError> {
        for (what, value) in [("gain", self.kp), ("damping_factor", self.zeta)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ControlError::OutOfRange {
                    what,
                    must: "finite and >= 0",
                    value,
                });
            }
        }
        Ok(())
    }
}

/// Safety limits of appendix A.5's `Safety_limit`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyLimits {
    /// Largest |roll| or |pitch| measured before the controller trips, rad
    /// (the file gives degrees; the config layer converts).
    pub max_angle: f64,
    /// Largest |α̈_cmd| of eq. 5.1 before the controller trips, rad/s².
    pub max_control_action: f64,
}

/// Why the attitude controller tripped; it stays tripped until [`AttitudeController::reset`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AttitudeTrip {
    /// |roll| exceeded `max_angle` (value in rad).
    RollAngle(f64),
    /// |pitch| exceeded `max_angle` (value in rad).
    PitchAngle(f64),
    /// |α̈_cmd| of the roll axis of leg `leg` exceeded `max_control_action` (rad/s²).
    RollAction {
        /// Leg index (0-based, stack order).
        leg: usize,
        /// The commanded acceleration (rad/s²).
        value: f64,
    },
    /// |α̈_cmd| of the pitch axis of leg `leg` exceeded `max_control_action` (rad/s²).
    PitchAction {
        /// Leg index (0-based, stack order).
        leg: usize,
        /// The commanded acceleration (rad/s²).
        value: f64,
    },
    /// The IMU gave a non-finite value.
    NonFinite,
}

/// Per-leg configuration: gains, the paired legs and the limits (one block of appendix A.5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegAttitudeConfig {
    /// Roll axis gains.
    pub roll: AxisGains,
    /// Index (0..4) of the leg paired with this one across the roll axis (`relative_leg`).
    pub roll_pair: usize,
    /// Pitch axis gains.
    pub pitch: AxisGains,
    /// Index (0..4) of the leg paired across the pitch axis.
    pub pitch_pair: usize,
    /// Safety limits.
    pub limits: SafetyLimits,
}

/// Limits on the command of eq. 5.1–5.6 (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeLimits {
    /// Largest |α| per axis, rad.
    pub max_alpha: f64,
    /// Largest |α̇| per axis, rad/s.
    pub max_alpha_rate: f64,
    /// Largest |Δz_tot| per leg (eq. 5.6), m.
    pub max_offset: f64,
    /// Duration of the ramp that takes the offsets out when the controller is switched off, s.
    pub ramp_out_time: f64,
}

impl Default for AttitudeLimits {
    /// Unlimited (the thesis's law as printed) with a 3 s ramp-out.
    fn default() -> Self {
        Self {
            max_alpha: f64::INFINITY,
            max_alpha_rate: f64::INFINITY,
            max_offset: f64::INFINITY,
            ramp_out_time: 3.0,
        }
    }
}

impl AttitudeLimits {
    /// Checks positive (possibly infinite) limits and a finite positive ramp time.
    pub fn validate(&self) -> Result<(), ControlError> {
        for (value, what) in [
            (self.max_alpha, "attitude_limits.max_alpha"),
            (self.max_alpha_rate, "attitude_limits.max_alpha_rate"),
            (self.max_offset, "attitude_limits.max_offset"),
        ] {
            if value.is_nan() || value <= 0.0 {
                return Err(ControlError::OutOfRange {
                    what,
                    must: "> 0",
                    value,
                });
            }
        }
        if !(self.ramp_out_time.is_finite() && self.ramp_out_time > 0.0) {
            return Err(ControlError::OutOfRange {
                what: "attitude_limits.ramp_out_time",
                must: "finite and > 0 s",
                value: self.ramp_out_time,
            });
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug)]
struct RampOut {
    t: f64,
    start: [[(f64, f64); 2]; 4],
}

/// Integrator state of one axis: α, α̇, α̈ (rad, rad/s, rad/s²).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AxisState {
    /// Command angle α (rad).
    pub alpha: f64,
    /// Command rate α̇ (rad/s).
    pub alpha_dot: f64,
    /// Commanded acceleration α̈ of eq. 5.1 (rad/s²).
    pub alpha_ddot: f64,
}

/// Vertical reference offset of one leg (eq. 5.6), base frame z.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LegOffset {
    /// Δz_tot (m).
    pub dz: f64,
    /// dΔz_tot/dt (m/s).
    pub dz_dot: f64,
    /// d²Δz_tot/dt² (m/s²).
    pub dz_ddot: f64,
}

/// Δz, Δż, Δz̈ for one axis (eq. 5.3–5.5): `half_d = d/2` in m.
pub fn axis_offset(half_d: f64, s: &AxisState) -> LegOffset {
    let (sa, ca) = s.alpha.sin_cos();
    LegOffset {
        // eq. 5.4 / 5.5, first line
        dz: half_d * sa,
        // second line, with α̇ (see module doc)
        dz_dot: half_d * ca * s.alpha_dot,
        // third line
        dz_ddot: half_d * (-sa * s.alpha_dot * s.alpha_dot + ca * s.alpha_ddot),
    }
}

/// The attitude controller for four legs. Allocation-free after construction.
#[derive(Clone, Debug)]
pub struct AttitudeController {
    legs: [LegAttitudeConfig; 4],
    roll: [AxisState; 4],
    pitch: [AxisState; 4],
    out: [LegOffset; 4],
    trip: Option<AttitudeTrip>,
    limits: AttitudeLimits,
    /// Leg i cannot move its contact further up ([i][0]) / down ([i][1]) (external report).
    leg_saturated: [[bool; 2]; 4],
    /// Leg i's offset is at its clamp upwards / downwards (from the last step).
    offset_clamped: [[bool; 2]; 4],
    /// Axis (roll, pitch) held by the anti-windup in the last step.
    frozen: [bool; 2],
    ramp: Option<RampOut>,
    /// Last measured roll and pitch (rad).
    pub measured: (f64, f64),
}

impl AttitudeController {
    /// Builds the controller; `legs[i]` configures leg i (0-based; thesis Leg1 = index 0).
    pub fn new(legs: [LegAttitudeConfig; 4]) -> Self {
        Self {
            legs,
            roll: [AxisState::default(); 4],
            pitch: [AxisState::default(); 4],
            out: [LegOffset::default(); 4],
            trip: None,
            limits: AttitudeLimits::default(),
            leg_saturated: [[false; 2]; 4],
            offset_clamped: [[false; 2]; 4],
            frozen: [false; 2],
            ramp: None,
            measured: (0.0, 0.0),
        }
    }

    /// Sets the limits (validated).
    pub fn set_limits(&mut self, limits: AttitudeLimits) -> Result<(), ControlError> {
        limits.validate()?;
        self.limits = limits;
        Ok(())
    }

    /// The limits in use.
    pub fn limits(&self) -> &AttitudeLimits {
        &self.limits
    }

    /// Reports that leg `i` cannot move its contact further up (`up`) or down (`down`) in
    /// the base frame — a joint of it in its limit zone, or a tracking error it cannot close.
    /// The anti-windup then holds every axis that would push that leg further that way.
    pub fn set_leg_saturated(&mut self, i: usize, up: bool, down: bool) {
        if let Some(s) = self.leg_saturated.get_mut(i) {
            *s = [up, down];
        }
    }

    /// Axes (roll, pitch) the anti-windup held in the last step.
    pub fn frozen_axes(&self) -> [bool; 2] {
        self.frozen
    }

    /// Legs whose offset was at its clamp after the last step (up, down).
    pub fn clamped_offsets(&self) -> [[bool; 2]; 4] {
        self.offset_clamped
    }

    /// Whether a ramp-out is in progress.
    pub fn ramping_out(&self) -> bool {
        self.ramp.is_some()
    }

    /// Whether α and α̇ of every leg and axis are zero (nothing left to ramp out).
    pub fn is_at_rest(&self) -> bool {
        self.roll
            .iter()
            .chain(self.pitch.iter())
            .all(|s| s.alpha == 0.0 && s.alpha_dot == 0.0)
    }

    /// Starts taking every α (and with it every offset) to 0 over `ramp_out_time`, from the
    /// current α and α̇ (continuous offsets and offset rates). Clears a trip: the ramp is the
    /// way out of the frozen offsets too. Nothing to do when already at rest.
    pub fn start_ramp_out(&mut self) {
        self.trip = None;
        if self.is_at_rest() {
            self.ramp = None;
            return;
        }
        let mut start = [[(0.0, 0.0); 2]; 4];
        for (i, st) in start.iter_mut().enumerate() {
            st[0] = (self.roll[i].alpha, self.roll[i].alpha_dot);
            st[1] = (self.pitch[i].alpha, self.pitch[i].alpha_dot);
        }
        self.ramp = Some(RampOut { t: 0.0, start });
    }

    /// Stops a ramp-out and keeps α, α̇ where they are (the controller switched on again
    /// mid-ramp continues from there: no offset step).
    pub fn cancel_ramp_out(&mut self) {
        self.ramp = None;
    }

    /// One step of the ramp-out of period `dt` (s) with the current `contacts` (base frame,
    /// m): the offsets follow α(t) = (α₀ + α̇₀ t) s(t/T) with the quintic
    /// s(u) = 1 − (10u³ − 15u⁴ + 6u⁵), so α, α̇ start where they were and end at 0 with zero
    /// rate and acceleration. Returns `true` once the ramp is over (offsets exactly 0).
    pub fn step_ramp_out(&mut self, contacts: &[Vector3<f64>; 4], dt: f64) -> bool {
        let Some(mut r) = self.ramp else {
            if self.is_at_rest() {
                self.out = [LegOffset::default(); 4];
                return true;
            }
            self.start_ramp_out();
            return self.step_ramp_out(contacts, dt);
        };
        r.t += dt;
        let tt = self.limits.ramp_out_time;
        let done = r.t >= tt;
        let u = (r.t / tt).min(1.0);
        let s = 1.0 - u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
        let sd = -30.0 * u * u * (1.0 - u) * (1.0 - u) / tt;
        let sdd = -60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (tt * tt);
        for i in 0..4 {
            for (ax, st) in [&mut self.roll[i], &mut self.pitch[i]]
                .into_iter()
                .enumerate()
            {
                let (a0, ad0) = r.start[i][ax];
                if done {
                    *st = AxisState::default();
                } else {
                    let p = a0 + ad0 * r.t;
                    st.alpha = p * s;
                    st.alpha_dot = ad0 * s + p * sd;
                    st.alpha_ddot = 2.0 * ad0 * sd + p * sdd;
                }
            }
        }
        self.ramp = if done { None } else { Some(r) };
        self.frozen = [false; 2];
        self.compute_offsets(contacts);
        if done {
            self.out = [LegOffset::default(); 4];
            self.offset_clamped = [[false; 2]; 4];
        }
        done
    }

    /// Configuration of leg `i`.
    pub fn leg_config(&self, i: usize) -> &LegAttitudeConfig {
        &self.legs[i]
    }

    /// Replaces the gains of every leg and axis (e.g. from the control service).
    pub fn set_gains(&mut self, roll: AxisGains, pitch: AxisGains) {
        for l in &mut self.legs {
            l.roll = roll;
            l.pitch = pitch;
        }
    }

    /// Clears integrators, outputs, saturation flags, a ramp-out and any trip (call on plugin
    /// start).
    pub fn reset(&mut self) {
        self.roll = [AxisState::default(); 4];
        self.pitch = [AxisState::default(); 4];
        self.out = [LegOffset::default(); 4];
        self.trip = None;
        self.leg_saturated = [[false; 2]; 4];
        self.offset_clamped = [[false; 2]; 4];
        self.frozen = [false; 2];
        self.ramp = None;
    }

    /// The trip, if the safety limits were exceeded since the last reset.
    pub fn trip(&self) -> Option<AttitudeTrip> {
        self.trip
    }

    /// Per-leg offsets computed in the last step.
    pub fn offsets(&self) -> &[LegOffset; 4] {
        &self.out
    }

    /// Integrator states (roll, pitch) of leg `i`.
    pub fn axis_states(&self, i: usize) -> (AxisState, AxisState) {
        (self.roll[i], self.pitch[i])
    }

    /// One control step of period `dt` (s).
    ///
    /// * `orientation`: base orientation in the world frame (from the IMU);
    /// * `omega`: base angular velocity (rad/s) whose x and y components are used as the roll
    ///   and pitch rates (as the thesis does);
    /// * `contacts`: current contact positions of the four legs in the base frame (m).
    ///
    /// Returns the trip if the safety limits are exceeded; then the offsets keep their last
    /// value with zero rates and the integrators stop until [`reset`](Self::reset) (or a
    /// ramp-out, [`start_ramp_out`](Self::start_ramp_out)). The limits of
    /// [`AttitudeLimits`] and the anti-windup apply (module doc).
    // the per-leg loops index several per-leg arrays (sign, acc, states) together
    #[allow(clippy::needless_range_loop)]
    pub fn step(
        &mut self,
        orientation: &UnitQuaternion<f64>,
        omega: &Vector3<f64>,
        contacts: &[Vector3<f64>; 4],
        dt: f64,
    ) -> Result<&[LegOffset; 4], AttitudeTrip> {
        if let Some(t) = self.trip {
            return Err(t);
        }
        let (roll, pitch) = roll_pitch(orientation);
        self.measured = (roll, pitch);
        if !(roll.is_finite() && pitch.is_finite() && omega.x.is_finite() && omega.y.is_finite()) {
            return Err(self.trip_with(AttitudeTrip::NonFinite));
        }
        self.ramp = None;
        // the direction each axis moves each leg's offset: Δz = s_r (d/2) sin α_r + s_p …
        let mut sign = [[0.0; 2]; 4];
        for (i, sg) in sign.iter_mut().enumerate() {
            let cfg = self.legs[i];
            let p = contacts[i];
            sg[0] = if p.y >= contacts[cfg.roll_pair].y {
                -1.0
            } else {
                1.0
            };
            sg[1] = if p.x >= contacts[cfg.pitch_pair].x {
                1.0
            } else {
                -1.0
            };
        }
        let mut acc = [[0.0; 2]; 4];
        for i in 0..4 {
            let cfg = self.legs[i];
            if roll.abs() > cfg.limits.max_angle {
                return Err(self.trip_with(AttitudeTrip::RollAngle(roll)));
            }
            if pitch.abs() > cfg.limits.max_angle {
                return Err(self.trip_with(AttitudeTrip::PitchAngle(pitch)));
            }
            // eq. 5.1 with references 0 for angle and rate, K_v from eq. 5.2
            let a_roll = cfg.roll.kv() * (0.0 - omega.x) + cfg.roll.kp * (0.0 - roll);
            let a_pitch = cfg.pitch.kv() * (0.0 - omega.y) + cfg.pitch.kp * (0.0 - pitch);
            if a_roll.abs() > cfg.limits.max_control_action {
                return Err(self.trip_with(AttitudeTrip::RollAction {
                    leg: i,
                    value: a_roll,
                }));
            }
            if a_pitch.abs() > cfg.limits.max_control_action {
                return Err(self.trip_with(AttitudeTrip::PitchAction {
                    leg: i,
                    value: a_pitch,
                }));
            }
            acc[i] = [a_roll, a_pitch];
        }
        // anti-windup (conditional integration): hold an axis whose step would move some leg
        // further in a direction it cannot go
        let lim = self.limits;
        let mut frozen = [false; 2];
        for (ax, fr) in frozen.iter_mut().enumerate() {
            for i in 0..4 {
                let st = if ax == 0 {
                    &self.roll[i]
                } else {
                    &self.pitch[i]
                };
                let rate =
                    (st.alpha_dot + acc[i][ax] * dt).clamp(-lim.max_alpha_rate, lim.max_alpha_rate);
                let dir = sign[i][ax] * rate;
                let blocked_up = self.leg_saturated[i][0] || self.offset_clamped[i][0];
                let blocked_down = self.leg_saturated[i][1] || self.offset_clamped[i][1];
                if (dir > 0.0 && blocked_up) || (dir < 0.0 && blocked_down) {
                    *fr = true;
                }
            }
        }
        self.frozen = frozen;
        for i in 0..4 {
            for (ax, st) in [&mut self.roll[i], &mut self.pitch[i]]
                .into_iter()
                .enumerate()
            {
                if frozen[ax] {
                    st.alpha_dot = 0.0;
                    st.alpha_ddot = 0.0;
                } else {
                    integrate(st, acc[i][ax], dt, &lim);
                }
            }
        }
        self.compute_offsets(contacts);
        Ok(&self.out)
    }

    /// Eq. 5.3–5.6 from the axis states, with the |Δz_tot| clamp (rates 0 at the clamp).
    fn compute_offsets(&mut self, contacts: &[Vector3<f64>; 4]) {
        let max = self.limits.max_offset;
        for i in 0..4 {
            let cfg = self.legs[i];
            let p = contacts[i];
            let pr = contacts[cfg.roll_pair];
            let pp = contacts[cfg.pitch_pair];
            // eq. 5.3: lever arm d/2, sign by the side of the pair the leg is on
            let half_dr = 0.5 * (p.y - pr.y).abs();
            let half_dp = 0.5 * (p.x - pp.x).abs();
            let sr = if p.y >= pr.y { -1.0 } else { 1.0 };
            let sp = if p.x >= pp.x { 1.0 } else { -1.0 };
            let r = axis_offset(half_dr, &self.roll[i]);
            let q = axis_offset(half_dp, &self.pitch[i]);
            // eq. 5.6
            let mut o = LegOffset {
                dz: sr * r.dz + sp * q.dz,
                dz_dot: sr * r.dz_dot + sp * q.dz_dot,
                dz_ddot: sr * r.dz_ddot + sp * q.dz_ddot,
            };
            self.offset_clamped[i] = [false; 2];
            if o.dz >= max {
                o = LegOffset {
                    dz: max,
                    dz_dot: 0.0,
                    dz_ddot: 0.0,
                };
                self.offset_clamped[i][0] = true;
            } else if o.dz <= -max {
                o = LegOffset {
                    dz: -max,
                    dz_dot: 0.0,
                    dz_ddot: 0.0,
                };
                self.offset_clamped[i][1] = true;
            }
            self.out[i] = o;
        }
    }

    fn trip_with(&mut self, t: AttitudeTrip) -> AttitudeTrip {
        self.trip = Some(t);
        for o in &mut self.out {
            o.dz_dot = 0.0;
            o.dz_ddot = 0.0;
        }
        t
    }
}

/// Semi-implicit Euler, α̇ += α̈ dt, α += α̇ dt, with |α̇| ≤ `max_alpha_rate` and
/// |α| ≤ `max_alpha` (at the α clamp the outward rate and acceleration are zeroed).
fn integrate(s: &mut AxisState, a: f64, dt: f64, lim: &AttitudeLimits) {
    s.alpha_ddot = a;
    let rate = s.alpha_dot + a * dt;
    let clamped = rate.clamp(-lim.max_alpha_rate, lim.max_alpha_rate);
    if clamped != rate {
        s.alpha_ddot = 0.0;
    }
    s.alpha_dot = clamped;
    s.alpha += s.alpha_dot * dt;
    if s.alpha.abs() >= lim.max_alpha {
        s.alpha = s.alpha.clamp(-lim.max_alpha, lim.max_alpha);
        if s.alpha_dot * s.alpha > 0.0 {
            s.alpha_dot = 0.0;
        }
        if s.alpha_ddot * s.alpha > 0.0 {
            s.alpha_ddot = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> [LegAttitudeConfig; 4] {
        // thesis pairing (0-based): Leg1 ↔ 2 across roll, ↔ 3 across pitch, …
        let g = AxisGains { kp: 0.8, zeta: 0.7 };
        let lim = SafetyLimits {
            max_angle: 20f64.to_radians(),
            max_control_action: 4.0,
        };
        let pairs = [(1, 2), (0, 3), (3, 0), (2, 1)];
        pairs.map(|(r, p)| LegAttitudeConfig {
            roll: g,
            roll_pair: r,
            pitch: g,
            pitch_pair: p,
            limits: lim,
        })
    }

    // CENTAURO-like footprint: 1 front-left, 2 front-right, 3 rear-left, 4 rear-right
    fn contacts() -> [Vector3<f64>; 4] {
        [
            Vector3::new(0.35, 0.35, -0.7),
            Vector3::new(0.35, -0.35, -0.7),
            Vector3::new(-0.35, 0.35, -0.7),
            Vector3::new(-0.35, -0.35, -0.7),
        ]
    }

    #[test]
    fn gains_and_settling_time() {
        let g = AxisGains { kp: 0.8, zeta: 0.7 };
        // K_v = 2·0.7·√0.8 = 1.252198…
        assert!((g.kv() - 1.252_198_067_399_035_7).abs() < 1e-12);
        // t_s = 4.6 / (0.7 √0.8) = 7.3470…
        assert!((g.settling_time() - 4.6 / (0.7 * 0.8f64.sqrt())).abs() < 1e-12);
    }

    #[test]
    fn roll_pitch_from_quaternion() {
        let q = UnitQuaternion::from_euler_angles(0.1, -0.05, 0.3);
        let (r, p) = roll_pitch(&q);
        assert!((r - 0.1).abs() < 1e-12 && (p + 0.05).abs() < 1e-12);
    }

    #[test]
    fn axis_offset_for_known_roll() {
        // d = 0.7 m, α = 0.1 rad, α̇ = 0.2 rad/s, α̈ = −0.5 rad/s²
        let s = AxisState {
            alpha: 0.1,
            alpha_dot: 0.2,
            alpha_ddot: -0.5,
        };
        let o = axis_offset(0.35, &s);
        assert!((o.dz - 0.35 * 0.1f64.sin()).abs() < 1e-15); // 0.0349416958…
        assert!((o.dz - 0.034_941_695_826_389_85).abs() < 1e-12);
        assert!((o.dz_dot - 0.35 * 0.1f64.cos() * 0.2).abs() < 1e-15);
        let zdd = 0.35 * (-(0.1f64.sin()) * 0.04 + 0.1f64.cos() * -0.5);
        assert!((o.dz_ddot - zdd).abs() < 1e-15);
    }

    #[test]
    fn first_step_for_known_roll() {
        // roll 0.1 rad, at rest: α̈ = −0.8·0.1 = −0.08; after dt = 0.002:
        // α̇ = −1.6e-4, α = −3.2e-7; left legs Δz = −(0.35) sin(α) > 0, right legs < 0
        let mut c = AttitudeController::new(cfg());
        let q = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        let o = *c.step(&q, &Vector3::zeros(), &contacts(), 0.002).unwrap();
        let alpha = -0.08 * 0.002 * 0.002;
        let dz = -0.35 * f64::sin(alpha);
        assert!((o[0].dz - dz).abs() < 1e-15 && o[0].dz > 0.0);
        assert!((o[2].dz - dz).abs() < 1e-15);
        assert!((o[1].dz + dz).abs() < 1e-15 && (o[3].dz + dz).abs() < 1e-15);
        let (r, _) = c.axis_states(0);
        assert!((r.alpha_ddot + 0.08).abs() < 1e-15);
    }

    #[test]
    fn closed_loop_converges_to_minus_terrain_angle() {
        // base roll = terrain (0.1 rad) + α: the loop must level the base (α → −0.1)
        let mut c = AttitudeController::new(cfg());
        let mut alpha_prev = 0.0;
        for _ in 0..20_000 {
            let (r, _) = c.axis_states(0);
            let roll = 0.1 + r.alpha;
            let rate = (r.alpha - alpha_prev) / 0.002;
            alpha_prev = r.alpha;
            let q = UnitQuaternion::from_euler_angles(roll, 0.0, 0.0);
            c.step(&q, &Vector3::new(rate, 0.0, 0.0), &contacts(), 0.002)
                .unwrap();
        }
        let (r, _) = c.axis_states(0);
        assert!((r.alpha + 0.1).abs() < 1e-3, "{}", r.alpha);
        assert!(c.measured.0.abs() < 1e-3);
    }

    #[test]
    fn safety_limits_trip_and_latch() {
        let mut c = AttitudeController::new(cfg());
        let q = UnitQuaternion::from_euler_angles(0.0, 25f64.to_radians(), 0.0);
        let e = c
            .step(&q, &Vector3::zeros(), &contacts(), 0.002)
            .unwrap_err();
        assert!(matches!(e, AttitudeTrip::PitchAngle(_)));
        // latched even when level again
        let level = UnitQuaternion::identity();
        assert!(
            c.step(&level, &Vector3::zeros(), &contacts(), 0.002)
                .is_err()
        );
        c.reset();
        assert!(
            c.step(&level, &Vector3::zeros(), &contacts(), 0.002)
                .is_ok()
        );
        // control action: K_v ω = 1.2522·4 > 4 rad/s²
        let e = c
            .step(&level, &Vector3::new(4.0, 0.0, 0.0), &contacts(), 0.002)
            .unwrap_err();
        assert!(matches!(e, AttitudeTrip::RollAction { leg: 0, .. }));
        assert_eq!(c.trip(), Some(e));
    }
}
