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

use nalgebra::{DMatrix, DVector, Matrix6x4, Vector4, Vector6};

use crate::ControlError;
use crate::eigen::{WarmEigen, pinv_solve};

const SVD_MAX_ITER: usize = 200;

/// Singular values below this fraction of the largest one are treated as zero in A†.
const PINV_RELATIVE_EPS: f64 = 1e-9;

/// Estimates the four vertical contact forces and adds their torque (eq. 3.25–3.28, 3.21).
#[derive(Debug, Clone, Default)]
pub struct ContactEstimator {
    a: Matrix6x4<f64>,
    fz: Vector4<f64>,
    /// Eigenvectors of AᵀA from the last cycle (the start of [`pinv_solve`]'s next solve).
    eig: WarmEigen<4>,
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
            None => {
                let svd = self
                    .a
                    .try_svd(true, true, f64::EPSILON, SVD_MAX_ITER)
                    .ok_or(ControlError::NonFinite("contact Jacobian"))?;
                let smax = svd.singular_values.max();
                let pinv = svd
                    .pseudo_inverse(smax * PINV_RELATIVE_EPS)
                    .map_err(|_| ControlError::NonFinite("contact Jacobian"))?;
                pinv * g_fb
            }
        };
        if !self.fz.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("contact forces"));
        }
        Ok(&self.fz)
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
