//! Per-leg Cartesian impedance (eq. 3.6–3.20) on preallocated nalgebra buffers.
//!
//! One [`CartesianImpedance`] per leg task `base_link → contact_i`. Each cycle:
//! M⁻¹Jᵀ by the shared Cholesky factor of M ([`MassSolver`]), L = J M⁻¹ Jᵀ, Λ = L† by the
//! regularised SVD (eq. 3.22–3.24), D by the generalised eigenproblem (eq. 3.29–3.31), the task
//! errors (eq. 3.33–3.36) and finally `y_i = Jᵀ F` accumulated into the caller's torque vector.
//!
//! Signs. Eq. 3.6 defines x̃ = x_desired − x_real, and eq. 3.33–3.34 produce exactly that sign
//! for the orientation error; eq. 3.20 then writes `−(D dx̃/dt + K x̃)`, which with that x̃ would
//! push the leg *away* from its reference. We use the physically right restoring wrench
//! `F = Λ ẍ_d + D dx̃/dt + K x̃ + μ` (a spring that pulls towards x_d). Likewise eq. 3.13 writes
//! `C_op ẋ = Λ J M⁻¹ C q̇ + Λ J̇ q̇`, but eq. 3.12 (from ẍ = J q̈ + J̇ q̇) gives
//! `μ = Λ J M⁻¹ C q̇ − Λ J̇ q̇` (Khatib's operational-space bias); we use the latter.

use nalgebra::{
    Cholesky, DMatrix, DVector, Dyn, Matrix3, Matrix6, Matrix6x4, Matrix6xX, Vector3, Vector6,
};

use crate::ControlError;
use crate::damping::{modal_damping_factored, modal_damping_warm};
use crate::eigen::WarmEigen;
use crate::pose::{TaskError, task_error};
use crate::regularised::{
    Regularisation, range_basis, regularised_inverse_factored, regularised_inverse_reduced,
    regularised_inverse_warm,
};
use crate::stage::{NoProbe, Stage, StageProbe};

/// Substitute used for a non-positive pivot of M's Cholesky factor (M is positive definite by
/// physics; this only guards against rounding in a nearly singular model).
const CHOLESKY_SUBSTITUTE: f64 = 1e-9;

/// Holds the Cholesky factor of the joint-space inertia M (n_v × n_v, kg and kg·m²) in a
/// preallocated buffer, so `M⁻¹ X` costs two triangular solves and no allocation.
#[derive(Debug, Clone)]
pub struct MassSolver {
    factor: Option<Cholesky<f64, Dyn>>,
    n: usize,
}

impl MassSolver {
    /// Preallocates for an `n`-dimensional generalised velocity (6 base + actuated joints).
    pub fn new(n: usize) -> Self {
        let chol = Cholesky::new_unchecked(DMatrix::identity(n, n));
        Self {
            factor: Some(chol),
            n,
        }
    }

    /// Dimension n_v this solver was built for.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Factorises M (symmetric; only its lower triangle is read) into the preallocated buffer.
    pub fn factorize(&mut self, m: &DMatrix<f64>) -> Result<(), ControlError> {
        if m.nrows() != self.n || m.ncols() != self.n {
            return Err(ControlError::Dimension("mass matrix"));
        }
        if !m.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("mass matrix"));
        }
        let mut buf = match self.factor.take() {
            Some(c) => c.unpack_dirty(),
            None => DMatrix::zeros(self.n, self.n),
        };
        buf.copy_from(m);
        // With a positive substitute this never fails for finite input.
        self.factor = Cholesky::new_with_substitute(buf, CHOLESKY_SUBSTITUTE);
        if self.factor.is_none() {
            return Err(ControlError::NotPositiveDefinite("mass matrix"));
        }
        Ok(())
    }

    /// Overwrites `x` (n_v × k) with M⁻¹ x, using the last factorisation.
    pub fn solve_mut(&self, x: &mut DMatrix<f64>) -> Result<(), ControlError> {
        if x.nrows() != self.n {
            return Err(ControlError::Dimension("M⁻¹ right-hand side"));
        }
        match &self.factor {
            Some(c) => {
                c.solve_mut(x);
                Ok(())
            }
            None => Err(ControlError::NotPositiveDefinite("mass matrix")),
        }
    }
}

/// Stiffness and damping ratio of one leg task (the columns of the thesis's Tables 4.1–4.3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImpedanceGains {
    /// Diagonal of K: [x, y, z] in N/m, [roll, pitch, yaw] in N·m/rad, base frame. Must be ≥ 0.
    pub stiffness: Vector6<f64>,
    /// Damping ratio ζ per direction (unitless), used for D_ζ of eq. 3.31. Must be ≥ 0.
    pub damping_ratio: Vector6<f64>,
}

impl ImpedanceGains {
    /// Checks that every value is finite and non-negative (K ⪰ 0 keeps the spring passive).
    pub fn validate(&self) -> Result<(), ControlError> {
        let refused = |what, index, value| ControlError::ComponentOutOfRange {
            what,
            index,
            must: "finite and >= 0",
            value,
        };
        for i in 0..6 {
            let k = self.stiffness[i];
            let z = self.damping_ratio[i];
            if !(k.is_finite() && k >= 0.0) {
                return Err(refused("stiffness", i, k));
            }
            if !(z.is_finite() && z >= 0.0) {
                return Err(refused("damping ratio", i, z));
            }
        }
        Ok(())
    }
}

impl Default for ImpedanceGains {
    /// Table 4.2 (medium): [10000, 10000, 3000, 2000, 2000, 2000], ζ = 0.7.
    fn default() -> Self {
        Self {
            stiffness: Vector6::new(10000.0, 10000.0, 3000.0, 2000.0, 2000.0, 2000.0),
            damping_ratio: Vector6::repeat(0.7),
        }
    }
}

/// Desired motion of a leg's contact frame in the base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegReference {
    /// Desired contact position p_d (m, base frame).
    pub position: Vector3<f64>,
    /// Desired contact orientation R_d (base frame).
    pub rotation: Matrix3<f64>,
    /// Desired twist [ṗ_d; ω_d] (m/s; rad/s, base frame).
    pub velocity: Vector6<f64>,
    /// Desired acceleration ẍ_d (m/s²; rad/s², base frame), the feed-forward of eq. 3.20.
    pub acceleration: Vector6<f64>,
}

impl Default for LegReference {
    fn default() -> Self {
        Self {
            position: Vector3::zeros(),
            rotation: Matrix3::identity(),
            velocity: Vector6::zeros(),
            acceleration: Vector6::zeros(),
        }
    }
}

/// Measured kinematic state of a leg task in the base frame.
#[derive(Clone, Copy, Debug)]
pub struct LegKinematics<'a> {
    /// Contact position p (m, base frame).
    pub position: &'a Vector3<f64>,
    /// Contact orientation R (base frame).
    pub rotation: &'a Matrix3<f64>,
    /// Relative Jacobian J_i (6 × n_v, rows [linear; angular] in the base frame, zero columns
    /// for joints outside the chain and for the floating base).
    pub jacobian: &'a Matrix6xX<f64>,
    /// J̇_i q̇ (m/s²; rad/s², base frame).
    pub jdot_qdot: &'a Vector6<f64>,
}

/// What one leg computed in its last cycle (for telemetry and tests); all zeros by default.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LegOutput {
    /// Task errors x̃, dx̃/dt (eq. 3.32–3.36).
    pub error: TaskError,
    /// Λ = (J M⁻¹ Jᵀ)† (eq. 3.11, 3.22–3.24), kg / kg·m².
    pub lambda: Matrix6<f64>,
    /// Diagonal of K_ω (eq. 3.30), (rad/s)².
    pub k_omega: Vector6<f64>,
    /// D (eq. 3.31).
    pub damping: Matrix6<f64>,
    /// Task wrench F = Λ ẍ_d + D dx̃/dt + K x̃ + μ (N; N·m, base frame) mapped by Jᵀ (eq. 3.20).
    pub wrench: Vector6<f64>,
    /// Twist of the contact frame ẋ = J q̇ (m/s; rad/s, base frame).
    pub twist: Vector6<f64>,
}

/// Cartesian impedance controller of one leg (eq. 3.20) with its preallocated workspace.
#[derive(Debug, Clone)]
pub struct CartesianImpedance {
    /// Current gains (set through a smoothing filter by the caller, see `smoothing`).
    pub gains: ImpedanceGains,
    /// Parameters of eq. 3.24.
    pub regularisation: Regularisation,
    /// Include the bias term μ = C_op ẋ of eq. 3.13/3.20 (the thesis does).
    pub use_bias: bool,
    minv_jt: DMatrix<f64>,
    out: LegOutput,
    /// Eigenvectors of `J M⁻¹ Jᵀ` from the last cycle (the start of the next Λ).
    lambda_eig: WarmEigen,
    /// Eigenvectors of `Q₁ᵀ J M⁻¹ Jᵀ Q₁` from the last cycle, for a Jacobian with four
    /// non-zero columns ([`regularised_inverse_reduced`]).
    lambda_eig4: WarmEigen<4>,
    /// Eigenvectors Θ of eq. 3.29 from the last cycle (the start of the next damping design).
    damping_eig: WarmEigen,
    reference_solvers: bool,
}

impl CartesianImpedance {
    /// Preallocates the workspace for an `nv`-dimensional generalised velocity.
    pub fn new(nv: usize, gains: ImpedanceGains, regularisation: Regularisation) -> Self {
        Self {
            gains,
            regularisation,
            use_bias: true,
            minv_jt: DMatrix::zeros(nv, 6),
            out: LegOutput::default(),
            lambda_eig: WarmEigen::new(),
            lambda_eig4: WarmEigen::new(),
            damping_eig: WarmEigen::new(),
            reference_solvers: false,
        }
    }

    /// Last cycle's intermediate results.
    pub fn output(&self) -> &LegOutput {
        &self.out
    }

    /// One control cycle of eq. 3.20 with a generic mass-matrix solver: computes
    /// L = J M⁻¹ Jᵀ and J M⁻¹ (C q̇) with `mass`, then calls [`compute_with`](Self::compute_with).
    ///
    /// * `mass`: factorised M of this cycle;
    /// * `qdot`: generalised velocity q̇ (n_v);
    /// * `coriolis`: C(q, q̇) q̇ without gravity (n_v, N and N·m).
    #[allow(clippy::too_many_arguments)]
    pub fn compute(
        &mut self,
        leg: &LegKinematics<'_>,
        reference: &LegReference,
        mass: &MassSolver,
        qdot: &DVector<f64>,
        coriolis: &DVector<f64>,
        tau: &mut DVector<f64>,
    ) -> Result<(), ControlError> {
        let nv = self.minv_jt.nrows();
        let j = leg.jacobian;
        if j.ncols() != nv || qdot.len() != nv || coriolis.len() != nv {
            return Err(ControlError::Dimension("leg task"));
        }
        let terms = TaskTerms::new(j, mass, qdot, coriolis, &mut self.minv_jt)?;
        self.compute_with(leg, reference, &terms, tau.as_mut_slice())
    }

    /// The law itself (eq. 3.11–3.20), given this cycle's [`TaskTerms`] (e.g. from the model's
    /// sparse factorisation): adds `y_i = J_iᵀ F` to `tau` (length n_v). Allocation-free.
    pub fn compute_with(
        &mut self,
        leg: &LegKinematics<'_>,
        reference: &LegReference,
        terms: &TaskTerms,
        tau: &mut [f64],
    ) -> Result<(), ControlError> {
        self.compute_with_probe(leg, reference, terms, tau, &mut NoProbe)
    }

    /// [`compute_with`](Self::compute_with) with a mark after Λ ([`Stage::Lambda`]), after
    /// the damping design ([`Stage::Damping`]) and at the end ([`Stage::LegWrench`]).
    pub fn compute_with_probe<P: StageProbe>(
        &mut self,
        leg: &LegKinematics<'_>,
        reference: &LegReference,
        terms: &TaskTerms,
        tau: &mut [f64],
        probe: &mut P,
    ) -> Result<(), ControlError> {
        if leg.jacobian.ncols() != tau.len() {
            return Err(ControlError::Dimension("leg task torque"));
        }
        self.law(leg, None, reference, terms, tau, probe)
    }

    /// [`compute_with_probe`](Self::compute_with_probe) for a *compact* leg Jacobian: only
    /// the chain's columns (`leg.jacobian` is 6 × `dofs.len()`, column `k` being the column of
    /// generalised velocity `dofs[k]`, e.g. from `Data::relative_jacobian_compact`); `tau`
    /// has length n_v and receives `y_i = J_iᵀ F` in the chain's entries. The same numbers as
    /// with the full 6×n_v Jacobian, without its zero columns.
    pub fn compute_compact_probe<P: StageProbe>(
        &mut self,
        leg: &LegKinematics<'_>,
        dofs: &[usize],
        reference: &LegReference,
        terms: &TaskTerms,
        tau: &mut [f64],
        probe: &mut P,
    ) -> Result<(), ControlError> {
        if leg.jacobian.ncols() != dofs.len() || dofs.iter().any(|&d| d >= tau.len()) {
            return Err(ControlError::Dimension("leg task torque"));
        }
        self.law(leg, Some(dofs), reference, terms, tau, probe)
    }

    /// Uses the general-purpose nalgebra eigensolvers for Λ and the damping design instead
    /// of the warm-started Jacobi of [`crate::eigen`] (`true`): the implementation before
    /// issue 17, kept as the reference the fast path is checked against.
    pub fn set_reference_solvers(&mut self, on: bool) {
        self.reference_solvers = on;
    }

    fn law<P: StageProbe>(
        &mut self,
        leg: &LegKinematics<'_>,
        dofs: Option<&[usize]>,
        reference: &LegReference,
        terms: &TaskTerms,
        tau: &mut [f64],
        probe: &mut P,
    ) -> Result<(), ControlError> {
        let j = leg.jacobian;
        let TaskTerms { l, jminv_c, twist } = terms;
        let l = 0.5 * (l + l.transpose());
        let k = Matrix6::from_diagonal(&self.gains.stiffness);
        let (lambda, modal) = if self.reference_solvers {
            // eq. 3.22–3.24: Λ = L† = C Cᵀ (one eigendecomposition gives Λ and its factor)
            let (lambda, c, c_inv) = regularised_inverse_factored(&l, &self.regularisation)
                .ok_or(ControlError::NonFinite("J M⁻¹ Jᵀ"))?;
            probe.mark(Stage::Lambda);
            // eq. 3.29–3.31
            let modal = modal_damping_factored(&c, &c_inv, &k, &self.gains.damping_ratio)
                .ok_or(ControlError::NotPositiveDefinite("Λ"))?;
            (lambda, modal)
        } else {
            // the same, each eigenproblem warm-started from the last cycle's eigenvectors; a
            // Jacobian with four non-zero columns (a CENTAURO leg) reduces eq. 3.22 to a 4×4
            // eigenproblem on the range of J
            let mut jr = Matrix6x4::zeros();
            let mut n_cols = 0;
            for k in 0..j.ncols() {
                let col = j.column(k);
                if col.iter().any(|v| *v != 0.0) {
                    if n_cols < 4 {
                        jr.set_column(n_cols, &col);
                    }
                    n_cols += 1;
                }
            }
            let (lambda, c, c_inv) = if n_cols == 4 {
                regularised_inverse_reduced(
                    &l,
                    &range_basis(&jr),
                    &self.regularisation,
                    &mut self.lambda_eig4,
                )
            } else {
                regularised_inverse_warm(&l, &self.regularisation, &mut self.lambda_eig)
            }
            .ok_or(ControlError::NonFinite("J M⁻¹ Jᵀ"))?;
            probe.mark(Stage::Lambda);
            let modal = modal_damping_warm(
                &c,
                &c_inv,
                &self.gains.stiffness,
                &self.gains.damping_ratio,
                &mut self.damping_eig,
            )
            .ok_or(ControlError::NotPositiveDefinite("Λ"))?;
            (lambda, modal)
        };
        probe.mark(Stage::Damping);
        // eq. 3.32–3.36
        let err = task_error(
            &reference.position,
            &reference.rotation,
            &reference.velocity,
            leg.position,
            leg.rotation,
            twist,
        );
        // μ = Λ (J M⁻¹ C q̇ − J̇ q̇)  (eq. 3.12–3.13, sign as derived from eq. 3.12)
        let bias = if self.use_bias {
            lambda * (jminv_c - leg.jdot_qdot)
        } else {
            Vector6::zeros()
        };
        // eq. 3.20 (restoring sign, see module doc): F = Λ ẍ_d + D dx̃ + K x̃ + μ
        let wrench =
            lambda * reference.acceleration + modal.damping * err.velocity + k * err.pose + bias;
        if !wrench.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("leg wrench"));
        }
        // y_i = J_iᵀ F (eq. 3.18/3.20), summed over legs (eq. 3.21); only non-zero columns
        // column k of J drives entry d of tau: tau[d] += J_kᵀ F
        let mut add_column = |k: usize, d: usize| {
            let col = j.column(k);
            if col.iter().any(|v| *v != 0.0) {
                tau[d] += col.dot(&wrench);
            }
        };
        match dofs {
            Some(dofs) => dofs.iter().enumerate().for_each(|(k, &d)| add_column(k, d)),
            None => (0..j.ncols()).for_each(|c| add_column(c, c)),
        }
        self.out = LegOutput {
            error: err,
            lambda,
            k_omega: modal.k_omega,
            damping: modal.damping,
            wrench,
            twist: *twist,
        };
        probe.mark(Stage::LegWrench);
        Ok(())
    }
}

/// This cycle's terms of eq. 3.11–3.13 for one leg, the input of
/// [`CartesianImpedance::compute_with`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskTerms {
    /// L = J M⁻¹ Jᵀ (6×6; 1/kg, 1/(kg·m²)), eq. 3.11 before inversion.
    pub l: Matrix6<f64>,
    /// J M⁻¹ C(q, q̇) q̇ (6; m/s², rad/s²).
    pub jminv_c: Vector6<f64>,
    /// The twist ẋ = J q̇ (m/s; rad/s, base frame), eq. 3.5.
    pub twist: Vector6<f64>,
}

impl TaskTerms {
    /// The terms for a leg of Jacobian `j` (6 × n_v), with `mass` the factorised M, `qdot` = q̇
    /// and `coriolis` = C(q, q̇) q̇ without gravity (n_v each); `minv_jt` is the n_v × 6
    /// workspace receiving M⁻¹ Jᵀ.
    pub fn new(
        j: &Matrix6xX<f64>,
        mass: &MassSolver,
        qdot: &DVector<f64>,
        coriolis: &DVector<f64>,
        minv_jt: &mut DMatrix<f64>,
    ) -> Result<Self, ControlError> {
        // M⁻¹ Jᵀ (n_v × 6)
        j.transpose_to(minv_jt);
        mass.solve_mut(minv_jt)?;
        let mut l = Matrix6::zeros();
        l.gemm(1.0, j, minv_jt, 0.0);
        // J M⁻¹ C q̇ = (M⁻¹ Jᵀ)ᵀ C q̇ (M symmetric)
        let mut jminv_c = Vector6::zeros();
        jminv_c.gemv_tr(1.0, minv_jt, coriolis, 0.0);
        let mut twist = Vector6::zeros();
        twist.gemv(1.0, j, qdot, 0.0);
        Ok(Self { l, jminv_c, twist })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One cycle of a 3-joint "leg" whose Jacobian rows are unit vectors (joint k moves the
    /// contact along axis k; M = diag(2, 2, 4)), with k = (1000, 1000, 500, 0, 0, 0) N/m and
    /// ζ = 0.7, its contact at `position` (m) moving at `qdot` (m/s), no Coriolis term: the
    /// torque and the controller.
    fn toy_cycle(
        position: Vector3<f64>,
        reference: Vector3<f64>,
        qdot: [f64; 3],
        use_bias: bool,
    ) -> (DVector<f64>, CartesianImpedance) {
        let mut j = Matrix6xX::zeros(3);
        j[(0, 0)] = 1.0;
        j[(1, 1)] = 1.0;
        j[(2, 2)] = 1.0;
        let m = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 2.0, 4.0]));
        let mut s = MassSolver::new(3);
        s.factorize(&m).unwrap();
        let gains = ImpedanceGains {
            stiffness: Vector6::new(1000.0, 1000.0, 500.0, 0.0, 0.0, 0.0),
            damping_ratio: Vector6::repeat(0.7),
        };
        let mut leg = CartesianImpedance::new(3, gains, Regularisation::default());
        leg.use_bias = use_bias;
        let r = Matrix3::identity();
        let jd = Vector6::zeros();
        let kin = LegKinematics {
            position: &position,
            rotation: &r,
            jacobian: &j,
            jdot_qdot: &jd,
        };
        let reference = LegReference {
            position: reference,
            ..Default::default()
        };
        let mut tau = DVector::zeros(3);
        let qd = DVector::from_row_slice(&qdot);
        leg.compute(&kin, &reference, &s, &qd, &DVector::zeros(3), &mut tau)
            .unwrap();
        (tau, leg)
    }

    #[test]
    fn mass_solver_solves_and_refuses_bad_input() {
        let m = DMatrix::from_row_slice(2, 2, &[4.0, 2.0, 2.0, 3.0]);
        let mut s = MassSolver::new(2);
        s.factorize(&m).unwrap();
        let mut x = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
        s.solve_mut(&mut x).unwrap();
        // inverse of [[4,2],[2,3]] = 1/8 [[3,-2],[-2,4]]
        assert!((x[0] - 0.375).abs() < 1e-12 && (x[1] + 0.25).abs() < 1e-12);
        let bad = DMatrix::from_element(2, 2, f64::NAN);
        assert!(s.factorize(&bad).is_err());
        assert!(s.factorize(&DMatrix::zeros(3, 3)).is_err());
    }

    #[test]
    fn spring_pulls_towards_reference() {
        // static, decoupled: z error 0.1 m with k_z = 500 N/m → F_z = +50 N, τ_2 = 50 N·m
        let (tau, leg) = toy_cycle(
            Vector3::new(0.0, 0.0, -0.6),
            Vector3::new(0.0, 0.0, -0.5),
            [0.0; 3],
            true,
        );
        assert!((tau[2] - 50.0).abs() < 1e-9, "{tau}");
        assert!(tau[0].abs() < 1e-12 && tau[1].abs() < 1e-12);
        // Λ on the moving axes: L = J M⁻¹ Jᵀ has σ = 1/2, 1/2, 1/4 there → f(0.5), f(0.25)
        let reg = Regularisation::default();
        let out = leg.output();
        assert!((out.lambda[(0, 0)] - reg.f(0.5)).abs() < 1e-9);
        assert!((out.lambda[(2, 2)] - reg.f(0.25)).abs() < 1e-9);
        assert!((out.lambda[(4, 4)] - 10.0).abs() < 1e-9); // singular direction: f(0) = 10
    }

    #[test]
    fn damping_opposes_velocity_with_ratio_zeta() {
        // moving at +0.2 m/s in z, reference at rest and at the current position:
        // F_z = −d·0.2 with d = 2ζ√(k Λ_zz)
        let p = Vector3::new(0.0, 0.0, -0.5);
        let (tau, _) = toy_cycle(p, p, [0.0, 0.0, 0.2], false);
        let lam = Regularisation::default().f(0.25);
        let d = 2.0 * 0.7 * (500.0 * lam).sqrt();
        assert!(
            (tau[2] + d * 0.2).abs() < 1e-9,
            "{} vs {}",
            tau[2],
            -d * 0.2
        );
    }

    #[test]
    fn fast_solvers_equal_the_reference_solvers_and_compact_equals_full() {
        // a coupled 4-joint leg in a 7-DOF system, moving and off its reference
        let nv = 7;
        let mut j = Matrix6xX::zeros(nv);
        let dofs = [2usize, 3, 5, 6];
        for (k, &d) in dofs.iter().enumerate() {
            for r in 0..6 {
                j[(r, d)] =
                    (((r * 5 + k * 3) % 7) as f64 - 3.0) * 0.1 + if r == k { 0.5 } else { 0.0 };
            }
        }
        let a = DMatrix::from_fn(nv, nv, |r, c| ((r * 3 + c * 5) % 4) as f64 * 0.1);
        let m = &a * a.transpose() + DMatrix::identity(nv, nv) * 2.0;
        let mut s = MassSolver::new(nv);
        s.factorize(&m).unwrap();
        let gains = ImpedanceGains {
            stiffness: Vector6::new(9000.0, 7000.0, 3000.0, 900.0, 700.0, 300.0),
            damping_ratio: Vector6::repeat(0.7),
        };
        let p = Vector3::new(0.1, -0.05, -0.55);
        let r = Matrix3::identity();
        let jd = Vector6::new(0.1, 0.0, -0.2, 0.0, 0.05, 0.0);
        let reference = LegReference {
            position: Vector3::new(0.12, -0.04, -0.5),
            ..Default::default()
        };
        let qd = DVector::from_fn(nv, |i, _| 0.1 * i as f64 - 0.2);
        let cq = DVector::from_fn(nv, |i, _| 0.5 - 0.1 * i as f64);
        let kin = LegKinematics {
            position: &p,
            rotation: &r,
            jacobian: &j,
            jdot_qdot: &jd,
        };
        let mut slow = CartesianImpedance::new(nv, gains, Regularisation::default());
        slow.set_reference_solvers(true);
        let mut fast = CartesianImpedance::new(nv, gains, Regularisation::default());
        for _ in 0..3 {
            let mut t0 = DVector::zeros(nv);
            let mut t1 = DVector::zeros(nv);
            slow.compute(&kin, &reference, &s, &qd, &cq, &mut t0)
                .unwrap();
            fast.compute(&kin, &reference, &s, &qd, &cq, &mut t1)
                .unwrap();
            assert!((&t0 - &t1).norm() <= 1e-12 * t0.norm(), "{t0} vs {t1}");
            assert!(
                (slow.output().damping - fast.output().damping).norm()
                    <= 1e-12 * slow.output().damping.norm()
            );
        }
        // the compact form (chain columns only) gives the same torque
        let mut jc = Matrix6xX::zeros(dofs.len());
        for (k, &d) in dofs.iter().enumerate() {
            jc.set_column(k, &j.column(d));
        }
        let mut minv_jt = DMatrix::zeros(nv, 6);
        let terms = TaskTerms::new(&j, &s, &qd, &cq, &mut minv_jt).unwrap();
        let kc = LegKinematics {
            jacobian: &jc,
            ..kin
        };
        let mut t_full = vec![0.0; nv];
        let mut t_compact = vec![0.0; nv];
        fast.compute_with(&kin, &reference, &terms, &mut t_full)
            .unwrap();
        fast.compute_compact_probe(&kc, &dofs, &reference, &terms, &mut t_compact, &mut NoProbe)
            .unwrap();
        for (a, b) in t_full.iter().zip(&t_compact) {
            assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0));
        }
        // a compact Jacobian whose width does not match its DOF list is refused
        assert!(
            fast.compute_compact_probe(
                &kc,
                &dofs[..3],
                &reference,
                &terms,
                &mut t_compact,
                &mut NoProbe
            )
            .is_err()
        );
    }
}
