//! Contact-force estimate from the floating-base rows of the static equation (eq. 3.25–3.28)
//! and the contact term of the torque assembly (eq. 3.21).
//!
//! In static conditions eq. 2.3 reads g(q) = [0; τ] + Σ J_ciᵀ F_ci (eq. 3.25). Its six
//! floating-base rows do not contain τ: g_fb = Σ J_ci,fbᵀ F_ci (eq. 3.26). Assuming vertical
//! contact forces (ground normal ∥ world z), only the world-z row of each contact's linear
//! Jacobian matters, giving the 6×4 system g_fb = A F_z (eq. 3.27), solved with the pseudo-inverse
//! F_z = A† g_fb (eq. 3.28). The actuated rows then give the torque that carries the weight,
//! τ_c = −Σ J_ci,aᵀ F_ci, which eq. 3.21 adds to gravity: τ = g − J_cᵀ F_c + Σ y_i.
//!
//! Where text and equation disagree: the text says the forces "are plugged inside the control
//! law 3.20", but eq. 3.21 adds them beside it, outside the per-leg Jᵀ[·] (they act through
//! the world contact Jacobian J_c, not the relative task Jacobian). We follow eq. 3.21, which
//! is the one consistent with eq. 3.25. The result does not depend on how the model
//! parameterises the base velocity (world- or base-aligned), since the system is consistent and
//! the minimum-norm solution is invariant to an invertible change of the six base rows.
//!
//! Limits the thesis leaves out (issue 11): the ground can only push, so the forces are
//! non-negative — eq. 3.28 is solved over the legs in contact and a leg whose share comes out
//! negative is dropped and the system solved again (an active-set non-negative least squares
//! over at most four legs, allocation-free); and a leg that is not in contact (the
//! [`ContactDetector`]: estimated from its force and its tracking error) is left out, so it
//! carries no weight-support push. The force applied to each leg moves towards the new
//! estimate at a bounded rate (N/s), so a leg leaving or regaining contact does not step the
//! torques.

use nalgebra::{DMatrix, DVector, Matrix6x4, Vector4, Vector6};
use serde::Deserialize;

use crate::ControlError;
use crate::config::finite_positive;
use crate::eigen::{WarmEigen, pinv_solve};

const SVD_MAX_ITER: usize = 200;

/// Singular values below this fraction of the largest one are treated as zero in A†.
const PINV_RELATIVE_EPS: f64 = 1e-9;

/// Estimates the four vertical contact forces and adds their torque (eq. 3.25–3.28, 3.21).
#[derive(Debug, Clone)]
pub struct ContactEstimator {
    a: Matrix6x4<f64>,
    fz: Vector4<f64>,
    target: Vector4<f64>,
    rate: f64,
    primed: bool,
    /// Eigenvectors of AᵀA from the last cycle (the start of [`pinv_solve`]'s next solve).
    eig: WarmEigen<4>,
}

impl Default for ContactEstimator {
    fn default() -> Self {
        Self {
            a: Matrix6x4::zeros(),
            fz: Vector4::zeros(),
            target: Vector4::zeros(),
            rate: f64::INFINITY,
            primed: false,
            eig: WarmEigen::default(),
        }
    }
}

/// Thresholds of the contact detector (`contact:` block of the suspension file).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactParams {
    /// A leg in contact is declared lifted when its contact has dropped (base frame) below
    /// where it last was on its reference by more than `lift_ratio · F_z / K_z` (m): the
    /// stretch its own weight-support push F_z gives against the leg stiffness K_z when
    /// nothing holds the wheel (at 1.0, the drop where the ground's share of the push is 0 in
    /// statics). On the ground the ground holds it and the drop stays smaller. Unitless.
    pub lift_ratio: f64,
    /// … and by at least this much (m): terrain a wheel reaches into is not a lift.
    pub lift_error_min: f64,
    /// … and at most this much (m): a leg dropped this far is lifted whatever its force and
    /// stiffness. The suspension also caps it at 80 % of the leg's room to stretch at start
    /// (a leg at the end of its reach cannot drop further).
    pub lift_error_max: f64,
    /// A lifted leg is back in contact when the ground pushes its contact above its reference
    /// by this much (m): more than a hanging leg overshoots when it swings back to its
    /// reference (a few mm to 2 cm on CENTAURO), less than a landing compresses it.
    pub touch_error: f64,
    /// Largest rate of change of each applied contact force, N/s (a leg lifting or landing
    /// hands its load over without a torque step).
    pub force_rate: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            lift_ratio: 1.0,
            lift_error_min: 0.03,
            lift_error_max: 0.15,
            touch_error: 0.025,
            force_rate: 3000.0,
        }
    }
}

impl ContactParams {
    /// Checks finite, positive and ordered values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |v: f64, n: &str| finite_positive(v).map_err(|e| format!("contact.{n}: {e}"));
        pos(self.lift_ratio, "lift_ratio")?;
        pos(self.lift_error_min, "lift_error_min")?;
        pos(self.lift_error_max, "lift_error_max")?;
        pos(self.touch_error, "touch_error")?;
        if self.force_rate.is_nan() || self.force_rate <= 0.0 {
            return Err(format!(
                "contact.force_rate: must be > 0 N/s, got {}",
                self.force_rate
            ));
        }
        if self.lift_error_max < self.lift_error_min {
            return Err(format!(
                "contact.lift_error_max ({}) is below contact.lift_error_min ({})",
                self.lift_error_max, self.lift_error_min
            ));
        }
        Ok(())
    }
}

/// Per-leg contact state from the leg's force and tracking error, with hysteresis.
///
/// The leg's *anchor* is its contact height (base frame) the last time it was on or above
/// its reference (tracking error x̃_z = z_ref − z below `lift_error_min / 2`). A leg in
/// contact whose contact the weight-support push has taken below its anchor by more than
/// `clamp(lift_ratio · F_z / K_z, lift_error_min, lift_error_max)`, while it is below its
/// reference, is lifted: nothing holds the wheel (the robot was lifted, or the ground fell
/// away deeper than the leg's push reaches). A reference moved up (a step) does not lift a
/// leg: its contact does not drop. A lifted leg gets no push, goes back to its reference, and
/// is in contact again once the ground pushes it `touch_error` above its reference.
#[derive(Clone, Copy, Debug)]
pub struct ContactDetector {
    /// Thresholds.
    pub params: ContactParams,
    in_contact: [bool; 4],
    anchor: [f64; 4],
    anchored: [bool; 4],
    max_drop: [f64; 4],
}

impl ContactDetector {
    /// Every leg starts in contact.
    pub fn new(params: ContactParams) -> Self {
        Self {
            params,
            in_contact: [true; 4],
            anchor: [0.0; 4],
            anchored: [false; 4],
            max_drop: [f64::INFINITY; 4],
        }
    }

    /// Caps leg `i`'s lift threshold at `drop` m (e.g. from its reach); non-positive or NaN:
    /// no cap beyond `lift_error_max`.
    pub fn set_max_drop(&mut self, i: usize, drop: f64) {
        if let Some(m) = self.max_drop.get_mut(i) {
            *m = if drop > 0.0 { drop } else { f64::INFINITY };
        }
    }

    /// Every leg in contact again, anchors forgotten (plugin start).
    pub fn reset(&mut self) {
        self.in_contact = [true; 4];
        self.anchored = [false; 4];
    }

    /// Current state per leg (`true`: in contact, carries its share of the weight).
    pub fn in_contact(&self) -> [bool; 4] {
        self.in_contact
    }

    /// Updates the state from each leg's applied force `fz` (N), tracking error `err_z` (m,
    /// z_ref − z), contact height `z` (m, base frame) and z stiffness `kz` (N/m). Non-finite
    /// inputs leave a leg's state as it is.
    pub fn update(
        &mut self,
        fz: &Vector4<f64>,
        err_z: &[f64; 4],
        z: &[f64; 4],
        kz: &[f64; 4],
    ) -> [bool; 4] {
        let p = self.params;
        for i in 0..4 {
            let (f, e, zi, k) = (fz[i], err_z[i], z[i], kz[i]);
            if !(f.is_finite() && e.is_finite() && zi.is_finite() && k.is_finite()) {
                continue;
            }
            if !self.anchored[i] || e < 0.5 * p.lift_error_min {
                self.anchor[i] = zi;
                self.anchored[i] = true;
            }
            let drop = self.anchor[i] - zi;
            if self.in_contact[i] {
                let stretch = if k > 0.0 {
                    p.lift_ratio * f.max(0.0) / k
                } else {
                    p.lift_error_max
                };
                let threshold = stretch
                    .max(p.lift_error_min)
                    .min(p.lift_error_max)
                    .min(self.max_drop[i].max(p.lift_error_min));
                if e > 0.5 * p.lift_error_min && drop > threshold {
                    self.in_contact[i] = false;
                }
            } else if e < -p.touch_error {
                self.in_contact[i] = true;
            }
        }
        self.in_contact
    }
}

impl ContactEstimator {
    /// New estimator (all buffers are fixed-size: nothing to preallocate).
    pub fn new() -> Self {
        Self::default()
    }

    /// Last estimate F_z per leg, in N, world z up (positive = ground pushes the robot up).
    pub fn forces(&self) -> &Vector4<f64> {
        &self.fz
    }

    /// Sets the estimate to zero (no contact assumed): [`add_contact_torque`] then adds nothing.
    ///
    /// [`add_contact_torque`]: Self::add_contact_torque
    pub fn clear(&mut self) {
        self.fz = Vector4::zeros();
        self.target = Vector4::zeros();
        self.primed = false;
    }

    /// Sets the largest rate of change of each applied force (N/s; `inf`: none) for
    /// [`estimate_in_contact`](Self::estimate_in_contact) with a period.
    pub fn set_force_rate(&mut self, rate: f64) {
        self.rate = if rate > 0.0 { rate } else { f64::INFINITY };
    }

    /// The unconstrained target of the last [`estimate_in_contact`](Self::estimate_in_contact)
    /// (N; before the rate limit).
    pub fn target(&self) -> &Vector4<f64> {
        &self.target
    }

    /// Eq. 3.27–3.28 over the legs with `in_contact[i]`, with non-negative forces: a leg
    /// whose force comes out negative is dropped and the rest solved again (at most four
    /// passes); legs not in contact get 0. The applied forces ([`forces`](Self::forces)) then
    /// move towards that target by at most `force_rate · dt` (N) per call (the first call
    /// after [`clear`](Self::clear) takes the target as it is). Arguments as
    /// [`estimate`](Self::estimate). Allocation-free.
    pub fn estimate_in_contact(
        &mut self,
        g_fb: &Vector6<f64>,
        z_rows: &DMatrix<f64>,
        in_contact: [bool; 4],
        dt: f64,
    ) -> Result<&Vector4<f64>, ControlError> {
        if z_rows.nrows() != 4 || z_rows.ncols() < 6 {
            return Err(ControlError::Dimension("contact z rows"));
        }
        let mut active = in_contact;
        let mut f = Vector4::zeros();
        for _pass in 0..4 {
            if !active.iter().any(|a| *a) {
                f = Vector4::zeros();
                break;
            }
            // eq. 3.27 with the columns of the legs out of the set zeroed
            for i in 0..4 {
                for r in 0..6 {
                    self.a[(r, i)] = if active[i] { z_rows[(i, r)] } else { 0.0 };
                }
            }
            // eq. 3.28 (a zero column gets a zero force from the pseudo-inverse): through the
            // 4×4 AᵀA (warm-started), or by the SVD when A is nearly rank-deficient
            f = match pinv_solve(&self.a, g_fb, PINV_RELATIVE_EPS, &mut self.eig) {
                Some(f) => f,
                None => {
                    let (f_svd, smax) = self.svd_solve(g_fb)?;
                    if smax.is_nan() || smax <= 0.0 {
                        f = Vector4::zeros();
                        break;
                    }
                    f_svd
                }
            };
            if !f.iter().all(|v| v.is_finite()) {
                return Err(ControlError::NonFinite("contact forces"));
            }
            // drop the most negative leg and solve again; done when none is negative
            let mut worst = None;
            for i in 0..4 {
                if active[i] && f[i] < 0.0 && worst.is_none_or(|w: usize| f[i] < f[w]) {
                    worst = Some(i);
                }
            }
            match worst {
                Some(w) => active[w] = false,
                None => break,
            }
        }
        for i in 0..4 {
            // the ground only pushes; legs out of the set carry nothing
            f[i] = if active[i] { f[i].max(0.0) } else { 0.0 };
        }
        self.target = f;
        if !self.primed || dt.is_nan() || dt <= 0.0 || !self.rate.is_finite() {
            self.fz = f;
            self.primed = true;
        } else {
            let step = self.rate * dt;
            for i in 0..4 {
                self.fz[i] += (f[i] - self.fz[i]).clamp(-step, step);
            }
        }
        Ok(&self.fz)
    }

    /// Solves eq. 3.27–3.28 for F_z.
    ///
    /// * `g_fb`: the six floating-base rows of the generalised gravity g(q) (N; N·m);
    /// * `z_rows`: 4 × n_v, row i = world-z row of contact i's linear Jacobian (first six
    ///   columns are the floating base).
    pub fn estimate(
        &mut self,
        g_fb: &Vector6<f64>,
        z_rows: &DMatrix<f64>,
    ) -> Result<&Vector4<f64>, ControlError> {
        if z_rows.nrows() != 4 || z_rows.ncols() < 6 {
            return Err(ControlError::Dimension("contact z rows"));
        }
        // eq. 3.27: A = [J_c1,fb(z) … J_c4,fb(z)] (6 × 4)
        for i in 0..4 {
            for r in 0..6 {
                self.a[(r, i)] = z_rows[(i, r)];
            }
        }
        // eq. 3.28: F_z = A† g_fb — through the 4×4 AᵀA (warm-started), or by the SVD when
        // A is nearly rank-deficient (see `pinv_solve`)
        self.fz = match pinv_solve(&self.a, g_fb, PINV_RELATIVE_EPS, &mut self.eig) {
            Some(f) => f,
            None => self.svd_solve(g_fb)?.0,
        };
        if !self.fz.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("contact forces"));
        }
        Ok(&self.fz)
    }

    /// F = A† g_fb by the SVD of A (the fallback of eq. 3.28 when A is nearly rank-deficient),
    /// and A's largest singular value (NaN or 0 when A has no usable direction).
    fn svd_solve(&self, g_fb: &Vector6<f64>) -> Result<(Vector4<f64>, f64), ControlError> {
        let svd = self
            .a
            .try_svd(true, true, f64::EPSILON, SVD_MAX_ITER)
            .ok_or(ControlError::NonFinite("contact Jacobian"))?;
        let smax = svd.singular_values.max();
        let pinv = svd
            .pseudo_inverse(smax * PINV_RELATIVE_EPS)
            .map_err(|_| ControlError::NonFinite("contact Jacobian"))?;
        Ok((pinv * g_fb, smax))
    }

    /// Adds the contact term of eq. 3.21, τ −= Σ_i J_ci,zᵀ F_z,i, to `tau` (n_v; only the
    /// actuated entries matter; the base rows are left as they come out).
    pub fn add_contact_torque(
        &self,
        z_rows: &DMatrix<f64>,
        tau: &mut DVector<f64>,
    ) -> Result<(), ControlError> {
        if z_rows.nrows() != 4 || z_rows.ncols() != tau.len() {
            return Err(ControlError::Dimension("contact torque"));
        }
        // eq. 3.21: − J_cᵀ F_c
        tau.gemv_tr(-1.0, z_rows, &self.fz, 1.0);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A massless-leg quadruped: base of mass m with COM at c, contacts at p_i (world-aligned
    /// base velocity [v; ω] at the base origin), so the point velocity is v + ω × p_i, the z row
    /// is [0, 0, 1, p_y, −p_x, 0] and g_fb = [0, 0, m g, m g c_y, −m g c_x, 0].
    fn quad(c: (f64, f64), m: f64) -> (Vector6<f64>, DMatrix<f64>) {
        let g = 9.81;
        let p = [(0.35, 0.35), (0.35, -0.35), (-0.35, 0.35), (-0.35, -0.35)];
        let mut z = DMatrix::zeros(4, 6);
        for (i, (x, y)) in p.iter().enumerate() {
            z[(i, 2)] = 1.0;
            z[(i, 3)] = *y;
            z[(i, 4)] = -*x;
        }
        let gfb = Vector6::new(0.0, 0.0, m * g, m * g * c.1, -m * g * c.0, 0.0);
        (gfb, z)
    }

    #[test]
    fn centred_com_shares_weight_equally() {
        let (gfb, z) = quad((0.0, 0.0), 100.0);
        let mut e = ContactEstimator::new();
        let f = *e.estimate(&gfb, &z).unwrap();
        for i in 0..4 {
            assert!((f[i] - 245.25).abs() < 1e-9, "{f}"); // 100·9.81/4
        }
    }

    #[test]
    fn forward_com_loads_front_legs() {
        // COM 0.07 m forward: minimum-norm split is F_front = m g (1/4 + c_x/(4·0.35)) each
        let (gfb, z) = quad((0.07, 0.0), 100.0);
        let mut e = ContactEstimator::new();
        let f = *e.estimate(&gfb, &z).unwrap();
        let mg = 981.0;
        assert!((f.sum() - mg).abs() < 1e-9);
        let front = mg * (0.25 + 0.07 / (4.0 * 0.35));
        let back = mg * (0.25 - 0.07 / (4.0 * 0.35));
        assert!(
            (f[0] - front).abs() < 1e-9 && (f[1] - front).abs() < 1e-9,
            "{f}"
        );
        assert!((f[2] - back).abs() < 1e-9 && (f[3] - back).abs() < 1e-9);
        assert!(f[0] > f[2]);
    }

    #[test]
    fn contact_torque_is_minus_jt_f() {
        let mut z = DMatrix::zeros(4, 7);
        for i in 0..4 {
            z[(i, 2)] = 1.0;
        }
        z[(0, 6)] = 0.5; // joint 6 moves contact 0 up by 0.5 m/rad
        let gfb = Vector6::new(0.0, 0.0, 40.0, 0.0, 0.0, 0.0);
        let mut e = ContactEstimator::new();
        e.estimate(&gfb, &z).unwrap();
        let mut tau = DVector::zeros(7);
        e.add_contact_torque(&z, &mut tau).unwrap();
        // F_z = 10 N each; joint 6 needs −0.5·10 = −5 N·m
        assert!((tau[6] + 5.0).abs() < 1e-9, "{tau}");
    }

    #[test]
    fn forces_are_never_negative() {
        // COM far outside the front edge (x = 0.6 m > 0.35 m): the unconstrained split asks
        // the rear legs to pull; constrained, they carry 0 and the front legs everything
        // they can (the moment about the front edge cannot be balanced by pushing alone)
        let (gfb, z) = quad((0.6, 0.0), 100.0);
        let mut e = ContactEstimator::new();
        let free = *e.estimate(&gfb, &z).unwrap();
        assert!(free[2] < 0.0 && free[3] < 0.0, "{free}");
        let f = *e.estimate_in_contact(&gfb, &z, [true; 4], 0.002).unwrap();
        assert!(f.iter().all(|v| *v >= 0.0), "{f}");
        assert_eq!((f[2], f[3]), (0.0, 0.0));
        assert!(f[0] > 0.0 && (f[0] - f[1]).abs() < 1e-9, "{f}");
        // inside the support polygon the constrained solution is the thesis's
        let (gfb, z) = quad((0.07, 0.0), 100.0);
        let mut e2 = ContactEstimator::new();
        let a = *e2.estimate(&gfb, &z).unwrap();
        let b = *e2.estimate_in_contact(&gfb, &z, [true; 4], 0.002).unwrap();
        assert!((a - b).norm() < 1e-9, "{a} vs {b}");
    }

    #[test]
    fn a_leg_out_of_contact_carries_nothing_and_the_rest_carry_the_weight() {
        let (gfb, z) = quad((0.0, 0.0), 100.0);
        let mut e = ContactEstimator::new();
        e.set_force_rate(f64::INFINITY);
        let f = *e
            .estimate_in_contact(&gfb, &z, [true, false, true, true], 0.002)
            .unwrap();
        assert_eq!(f[1], 0.0);
        // legs 0, 2, 3 with the COM centred, i.e. on the 0–3 diagonal: force and both
        // moments balance only with legs 0 and 3 at m g / 2 each and leg 2 at 0
        assert!(
            (f[0] - 490.5).abs() < 1e-6 && (f[3] - 490.5).abs() < 1e-6,
            "{f}"
        );
        assert!(f[2].abs() < 1e-6, "{f}");
        // nobody in contact: no force at all
        let f = *e.estimate_in_contact(&gfb, &z, [false; 4], 0.002).unwrap();
        assert_eq!(f, Vector4::zeros());
    }

    #[test]
    fn applied_forces_move_at_the_configured_rate() {
        let (gfb, z) = quad((0.0, 0.0), 100.0);
        let mut e = ContactEstimator::new();
        e.set_force_rate(1000.0); // N/s: 2 N per 2 ms
        let f0 = *e.estimate_in_contact(&gfb, &z, [true; 4], 0.002).unwrap();
        assert!((f0[0] - 245.25).abs() < 1e-9); // first call: the target as it is
        let f1 = *e
            .estimate_in_contact(&gfb, &z, [false, true, true, true], 0.002)
            .unwrap();
        assert!((f1[0] - 243.25).abs() < 1e-9, "{f1}");
        for _ in 0..200 {
            e.estimate_in_contact(&gfb, &z, [false, true, true, true], 0.002)
                .unwrap();
        }
        assert_eq!(e.forces()[0], 0.0);
    }

    #[test]
    fn detector_lifts_on_a_drop_and_lands_on_compression() {
        let mut d = ContactDetector::new(ContactParams::default());
        let f = Vector4::new(287.0, 287.0, 287.0, 287.0);
        let kz = [500.0; 4];
        let z0 = -0.8;
        // on the reference: anchors at z0
        assert_eq!(d.update(&f, &[0.0; 4], &[z0; 4], &kz), [true; 4]);
        // low stiffness: 287/500 = 0.574 m, capped at lift_error_max = 0.15 m of drop
        assert_eq!(
            d.update(&f, &[0.14; 4], &[z0 - 0.14, z0, z0, z0], &kz),
            [true; 4]
        );
        assert_eq!(
            d.update(&f, &[0.16, 0.2, 0.2, 0.2], &[z0 - 0.16, z0, z0, z0], &kz),
            [false, true, true, true]
        );
        // a reference stepped 0.10 m up (error 0.10, the contact where it was): in contact
        let kz_hi = [7000.0; 4];
        assert!(d.update(&f, &[0.0, 0.10, 0.10, 0.10], &[z0; 4], &kz_hi)[1]);
        // stiff leg dropping: 287/7000 = 0.041 m
        assert_eq!(
            d.update(
                &f,
                &[0.0, 0.05, 0.05, 0.03],
                &[z0, z0 - 0.042, z0 - 0.039, z0],
                &kz_hi
            ),
            [false, false, true, true]
        );
        // back at the reference: still lifted (no ground felt) …
        assert!(!d.update(&f, &[0.0; 4], &[z0; 4], &kz)[0]);
        // … until the ground pushes the contact above its reference
        assert!(!d.update(&f, &[-0.02, 0.0, 0.0, 0.0], &[z0; 4], &kz)[0]);
        assert!(d.update(&f, &[-0.026, 0.0, 0.0, 0.0], &[z0; 4], &kz)[0]);
        d.reset();
        assert_eq!(d.in_contact(), [true; 4]);
        assert!(ContactParams::default().validate().is_ok());
        let bad = ContactParams {
            lift_error_max: 0.01,
            ..ContactParams::default()
        };
        assert!(bad.validate().unwrap_err().contains("lift_error_max"));
    }

    #[test]
    fn bad_shapes_are_errors() {
        let mut e = ContactEstimator::new();
        assert!(
            e.estimate(&Vector6::zeros(), &DMatrix::zeros(3, 6))
                .is_err()
        );
        let mut tau = DVector::zeros(5);
        assert!(
            e.add_contact_torque(&DMatrix::zeros(4, 6), &mut tau)
                .is_err()
        );
    }
}
