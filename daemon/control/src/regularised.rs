//! Regularised SVD inverse of the operational-space inertia (eq. 3.22–3.24).
//!
//! A CENTAURO leg has five joints between `base_link` and `contact_i` but the task is
//! six-dimensional, so `L = J M⁻¹ Jᵀ` is singular. The thesis inverts it through its SVD with
//! every singular value `x` replaced by `f(x) = (x + c) / (ρ + x²)`.
//!
//! Text and equation disagree here: the text says `f` "approaches zero as x tends to zero",
//! but eq. 3.24 gives `f(0) = c / ρ = 10` for the thesis's `c = 0.01`, `ρ = 0.001`. We follow the
//! equation: a finite positive value in the singular direction keeps Λ positive definite, which
//! the same paragraph requires and which the Cholesky factor `Λ = Q Qᵀ` of eq. 3.29 needs. A
//! function that went to zero would make Λ singular there and the damping design impossible.

use nalgebra::{Matrix4, Matrix6, Matrix6x4, Vector6};
use serde::Deserialize;

use crate::eigen::WarmEigen;

/// Parameters of the regularising function of eq. 3.24, `f(x) = (x + offset) / (rho + x²)`.
///
/// `offset` is the thesis's constant 0.01 and `rho` its ρ = 0.001 (both in the units of the
/// singular values of `J M⁻¹ Jᵀ`, i.e. 1/kg for the linear and 1/(kg·m²) for the angular part).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regularisation {
    /// Additive constant in the numerator of eq. 3.24 (thesis: 0.01).
    pub offset: f64,
    /// ρ in the denominator of eq. 3.24 (thesis: 0.001); must be > 0.
    pub rho: f64,
}

impl Default for Regularisation {
    /// The thesis's values: offset 0.01, ρ = 0.001.
    fn default() -> Self {
        Self {
            offset: 0.01,
            rho: 0.001,
        }
    }
}

impl Regularisation {
    /// `f(x) = (x + offset) / (ρ + x²)` (eq. 3.24): ≈ 1/x for large x, bounded near x = 0.
    pub fn f(&self, x: f64) -> f64 {
        // eq. 3.24
        (x + self.offset) / (self.rho + x * x)
    }

    /// Checks the parameters: finite, ρ > 0 and offset ≥ 0 (so f(x) > 0 for every x ≥ 0).
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rho.is_finite() && self.rho > 0.0) {
            return Err(format!("rho must be finite and > 0, got {}", self.rho));
        }
        if !(self.offset.is_finite() && self.offset >= 0.0) {
            return Err(format!(
                "offset must be finite and >= 0, got {}",
                self.offset
            ));
        }
        Ok(())
    }
}

/// Maximum eigen-solver iterations before giving up (a non-finite input would never converge).
const EIG_MAX_ITER: usize = 200;

/// Regularised inverse `L† = V S† Uᵀ` of a symmetric positive semi-definite 6×6 matrix
/// (eq. 3.22–3.23), each singular value mapped through [`Regularisation::f`]. Used for
/// Λ = (J M⁻¹ Jᵀ)⁻¹ (eq. 3.11).
///
/// For a symmetric PSD `L` the SVD is its eigendecomposition, `U = V` and the singular values
/// are the eigenvalues (as the thesis notes under eq. 3.22). We compute it with the symmetric
/// eigensolver so that `U = V` holds in the null space too: a general SVD may choose different
/// bases for `U` and `V` there, and since `f(0) ≠ 0` that would make Λ unsymmetric or
/// indefinite. Eigenvalues below zero (rounding) are taken as zero. Only the lower triangle
/// is read.
///
/// Returns `None` when the eigen-solver does not converge (non-finite input). Stack only:
/// no allocation.
pub fn regularised_inverse(l: &Matrix6<f64>, reg: &Regularisation) -> Option<Matrix6<f64>> {
    if !l.iter().all(|v| v.is_finite()) {
        return None;
    }
    // eq. 3.22: L = U S Vᵀ with U = V for symmetric L
    let eig = l.try_symmetric_eigen(f64::EPSILON, EIG_MAX_ITER)?;
    let u = eig.eigenvectors;
    // eq. 3.23: L† = V S† Uᵀ with S†_kk = f(S_kk) (eq. 3.24)
    let mut out = Matrix6::zeros();
    for k in 0..6 {
        let s = reg.f(eig.eigenvalues[k].max(0.0));
        let c = u.column(k);
        out += s * c * c.transpose();
    }
    Some(out)
}

/// Λ = L† (eq. 3.22–3.24) together with a square-root factor of it: `Λ = C Cᵀ` with
/// `C = U √S†`, and `C⁻¹ = √S†⁻¹ Uᵀ`. The damping design (eq. 3.29–3.31) needs exactly such a
/// factor, so one eigendecomposition serves both (instead of an extra Cholesky). Returns
/// `(Λ, C, C⁻¹)`; `None` for non-finite input. Stack only: no allocation.
pub fn regularised_inverse_factored(
    l: &Matrix6<f64>,
    reg: &Regularisation,
) -> Option<(Matrix6<f64>, Matrix6<f64>, Matrix6<f64>)> {
    if !l.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = l.try_symmetric_eigen(f64::EPSILON, EIG_MAX_ITER)?;
    factor_from_eigenbasis(&eig.eigenvectors, &eig.eigenvalues, reg)
}

/// [`regularised_inverse_factored`] with the warm-started Jacobi eigensolver of
/// [`crate::eigen`]: the same `(Λ, C, C⁻¹)` (within rounding; the factor `C = U √S†` is built
/// from `eig`'s eigenvectors, so its columns may come in another order or sign than the
/// general-purpose solver's, while Λ = C Cᵀ does not depend on that choice). `eig` carries the
/// eigenvectors from one cycle to the next; one per leg. `None` for non-finite input.
/// Stack only: no allocation.
pub fn regularised_inverse_warm(
    l: &Matrix6<f64>,
    reg: &Regularisation,
    eig: &mut WarmEigen,
) -> Option<(Matrix6<f64>, Matrix6<f64>, Matrix6<f64>)> {
    // eq. 3.22: L = U S Vᵀ with U = V for symmetric L
    if !eig.solve(l) {
        return None;
    }
    factor_from_eigenbasis(eig.vectors(), eig.values(), reg)
}

/// `(Λ, C, C⁻¹)` from the eigenbasis `u` of a symmetric `L` and its eigenvalues `sigma`
/// (eq. 3.22 with `U = V`): `S†_kk = f(σ_k)` (eq. 3.24), `C = U √S†`, `Λ = C Cᵀ = V S† Uᵀ`
/// (eq. 3.23), `C⁻¹ = √S†⁻¹ Uᵀ`. `None` when some `f(σ_k)` is not positive and finite.
/// Stack only.
fn factor_from_eigenbasis(
    u: &Matrix6<f64>,
    sigma: &Vector6<f64>,
    reg: &Regularisation,
) -> Option<(Matrix6<f64>, Matrix6<f64>, Matrix6<f64>)> {
    let mut c = *u;
    let mut c_inv_t = *u;
    for k in 0..6 {
        // eq. 3.24; f > 0 for x ≥ 0 with offset ≥ 0 and ρ > 0
        let s = reg.f(sigma[k].max(0.0));
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        let r = s.sqrt();
        c.column_mut(k).scale_mut(r);
        c_inv_t.column_mut(k).scale_mut(1.0 / r);
    }
    // eq. 3.23: Λ = V S† Uᵀ = C Cᵀ
    let lambda = c * c.transpose();
    Some((lambda, c, c_inv_t.transpose()))
}

/// An orthonormal basis `Q` (6×6) whose first four columns span the range of `j` (6×4):
/// the Householder QR `j = Q R` (Golub & Van Loan, *Matrix Computations*, 4th ed.,
/// Alg. 5.1.1 `house` and §5.2.1). `house` maps each column to `+‖x‖ e₁` (no sign choice, the
/// cancellation-free form of `x₁ − ‖x‖`), so `Q` is a continuous function of `j`: from one
/// cycle to the next the basis moves as little as the leg, which keeps the warm-started
/// eigensolvers warm. A rank-deficient `j` still gives an orthonormal `Q` whose first four
/// columns contain its range.
pub fn range_basis(j: &Matrix6x4<f64>) -> Matrix6<f64> {
    // column-major arrays: a[c][i] = A[i, c], q[c][r] = Q[r, c]
    let mut a = j.data.0;
    let mut q = Matrix6::<f64>::identity().data.0;
    house_step::<0>(&mut a, &mut q);
    house_step::<1>(&mut a, &mut q);
    house_step::<2>(&mut a, &mut q);
    house_step::<3>(&mut a, &mut q);
    Matrix6::from_data(nalgebra::ArrayStorage(q))
}

/// Step `K` of [`range_basis`]: the reflector `I − β v vᵀ` of `house(A[K.., K])` applied to
/// the columns `K..4` of `A` and, from the right, to `Q` (compile-time `K`: fixed loops).
#[inline(always)]
fn house_step<const K: usize>(a: &mut [[f64; 6]; 4], q: &mut [[f64; 6]; 6]) {
    let x = a[K];
    let x0 = x[K];
    let mut sigma = 0.0;
    for xi in &x[K + 1..] {
        sigma += xi * xi;
    }
    let mut v = [0.0f64; 6];
    v[K] = 1.0;
    let beta = if sigma == 0.0 {
        if x0 >= 0.0 {
            return;
        }
        2.0
    } else {
        let mu = (x0 * x0 + sigma).sqrt();
        let v0 = if x0 <= 0.0 {
            x0 - mu
        } else {
            -sigma / (x0 + mu)
        };
        let inv = 1.0 / v0;
        for i in K + 1..6 {
            v[i] = x[i] * inv;
        }
        2.0 * v0 * v0 / (sigma + v0 * v0)
    };
    // A ← (I − β v vᵀ) A, columns K..4
    for col in a.iter_mut().skip(K) {
        let mut d = 0.0;
        for i in K..6 {
            d += v[i] * col[i];
        }
        let bd = beta * d;
        for i in K..6 {
            col[i] -= bd * v[i];
        }
    }
    // Q ← Q (I − β v vᵀ): w = Q v (over rows), then Q[:, i] −= β v_i w
    let mut w = [0.0f64; 6];
    for i in K..6 {
        for r in 0..6 {
            w[r] += q[i][r] * v[i];
        }
    }
    for i in K..6 {
        let bv = beta * v[i];
        for r in 0..6 {
            q[i][r] -= bv * w[r];
        }
    }
}

/// [`regularised_inverse_warm`] for an `L = J M⁻¹ Jᵀ` whose Jacobian has four non-zero
/// columns (a CENTAURO leg with its steering column zeroed), given `basis` =
/// [`range_basis`] of them: `range(L) = range(J)` lies in the span of the first four columns
/// `Q₁` of the basis, so `L = Q₁ (Q₁ᵀ L Q₁) Q₁ᵀ` and the SVD of eq. 3.22 reduces to the 4×4
/// eigenproblem `Q₁ᵀ L Q₁ = Z Σ Zᵀ` (warm-started by `eig`): `U = [Q₁ Z, Q₂]` with singular
/// values `[Σ, 0, 0]`, the last two (the directions the leg cannot move) mapped to `f(0)` by
/// eq. 3.24 exactly as the 6×6 route maps its rounding-level ones. Returns `(Λ, C, C⁻¹)` as
/// [`regularised_inverse_warm`] does; `None` for non-finite input. Stack only.
pub fn regularised_inverse_reduced(
    l: &Matrix6<f64>,
    basis: &Matrix6<f64>,
    reg: &Regularisation,
    eig: &mut WarmEigen<4>,
) -> Option<(Matrix6<f64>, Matrix6<f64>, Matrix6<f64>)> {
    let q1: Matrix6x4<f64> = basis.fixed_columns::<4>(0).into_owned();
    let lq: Matrix6x4<f64> = l * q1;
    let s: Matrix4<f64> = q1.transpose() * lq;
    // eq. 3.22 on the range of J: Q₁ᵀ L Q₁ = Z Σ Zᵀ
    if !eig.solve(&s) {
        return None;
    }
    let u1: Matrix6x4<f64> = q1 * eig.vectors();
    let mut u = *basis;
    u.fixed_columns_mut::<4>(0).copy_from(&u1);
    // singular values [Σ, 0, 0]: the two directions the leg cannot move get f(0)
    let v = eig.values();
    let sigma = Vector6::new(v[0], v[1], v[2], v[3], 0.0, 0.0);
    factor_from_eigenbasis(&u, &sigma, reg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3, Vector6};

    #[test]
    fn f_hand_values() {
        let r = Regularisation::default();
        // f(0) = 0.01 / 0.001 = 10
        assert!((r.f(0.0) - 10.0).abs() < 1e-12);
        // f(0.1) = 0.11 / 0.011 = 10
        assert!((r.f(0.1) - 10.0).abs() < 1e-12);
        // f(1) = 1.01 / 1.001
        assert!((r.f(1.0) - 1.01 / 1.001).abs() < 1e-12);
        // f(10) = 10.01 / 100.001 ≈ 0.1000990 (≈ 1/x)
        assert!((r.f(10.0) - 0.100_099_0).abs() < 1e-7);
        // configurable
        let r2 = Regularisation {
            offset: 0.0,
            rho: 1.0,
        };
        assert!((r2.f(1.0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn validate_rejects_bad_rho() {
        assert!(
            Regularisation {
                offset: 0.01,
                rho: 0.0
            }
            .validate()
            .is_err()
        );
        assert!(Regularisation::default().validate().is_ok());
    }

    #[test]
    fn svd_inverse_of_rotated_singular_matrix() {
        // L = R diag(2, 0.5, 0, 4, 1, 0) Rᵀ with R a block rotation: L† = R diag(f(σ)) Rᵀ.
        let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.4).into_inner();
        let mut r6 = Matrix6::zeros();
        r6.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        r6.fixed_view_mut::<3, 3>(3, 3).copy_from(&rot.transpose());
        let s = Vector6::new(2.0, 0.5, 0.0, 4.0, 1.0, 0.0);
        let l = r6 * Matrix6::from_diagonal(&s) * r6.transpose();
        let reg = Regularisation::default();
        let inv = regularised_inverse(&l, &reg).unwrap();
        // hand values: f(2) = 2.01/4.001, f(0.5) = 0.51/0.251, f(0) = 10, f(4) = 4.01/16.001
        let fs = Vector6::new(
            2.01 / 4.001,
            0.51 / 0.251,
            10.0,
            4.01 / 16.001,
            1.01 / 1.001,
            10.0,
        );
        let expect = r6 * Matrix6::from_diagonal(&fs) * r6.transpose();
        assert!((inv - expect).norm() < 1e-9, "{inv} vs {expect}");
        // symmetric and positive definite although L is singular
        assert!((inv - inv.transpose()).norm() < 1e-9);
        assert!(inv.symmetric_eigenvalues().min() > 0.0);
    }

    #[test]
    fn factored_form_agrees() {
        let a = Matrix6::from_fn(|i, j| ((i * 5 + j * 2) % 7) as f64 * 0.1 - 0.2);
        let mut l = a * a.transpose();
        l[(5, 5)] = 0.0;
        for k in 0..6 {
            l[(5, k)] = 0.0;
            l[(k, 5)] = 0.0;
        }
        let reg = Regularisation::default();
        let (lam, c, ci) = regularised_inverse_factored(&l, &reg).unwrap();
        let direct = regularised_inverse(&l, &reg).unwrap();
        assert!((lam - direct).norm() < 1e-9 * direct.norm());
        assert!((c * c.transpose() - lam).norm() < 1e-9 * lam.norm());
        assert!((ci * c - Matrix6::identity()).norm() < 1e-9);
        // the zero row/column gives the eigenvalue f(0) = 10 on axis 5
        assert!((lam[(5, 5)] - 10.0).abs() < 1e-9);
    }

    #[test]
    fn warm_path_equals_the_general_solver() {
        // a rank-4 L like a 4-DOF leg's, changing slowly as from cycle to cycle
        let reg = Regularisation::default();
        let mut eig = WarmEigen::new();
        for step in 0..50 {
            let t = step as f64 * 0.01;
            let b = nalgebra::Matrix6x4::from_fn(|i, j| {
                (((i * 3 + j * 5) % 7) as f64 * 0.2 - 0.5) * (1.0 + 0.3 * (t + i as f64).sin())
            });
            let l = b * b.transpose();
            let (lam0, _, _) = regularised_inverse_factored(&l, &reg).unwrap();
            let (lam, c, ci) = regularised_inverse_warm(&l, &reg, &mut eig).unwrap();
            assert!((lam - lam0).norm() <= 1e-12 * lam0.norm(), "step {step}");
            assert!((c * c.transpose() - lam).norm() <= 1e-12 * lam.norm());
            assert!((ci * c - Matrix6::identity()).norm() <= 1e-12);
        }
        let mut bad = Matrix6::identity();
        bad[(0, 1)] = f64::NAN;
        assert!(regularised_inverse_warm(&bad, &reg, &mut eig).is_none());
    }

    #[test]
    fn reduced_path_equals_the_general_solver() {
        // L = J W Jᵀ of a 4-column J (rank 4, and rank 3 at a "straight knee"), moving slowly
        let reg = Regularisation::default();
        let mut eig = WarmEigen::<4>::new();
        for step in 0..60 {
            let t = step as f64 * 0.01;
            let mut j = nalgebra::Matrix6x4::from_fn(|i, k| {
                (((i * 3 + k * 5) % 7) as f64 * 0.2 - 0.5) * (1.0 + 0.3 * (t + i as f64).sin())
            });
            if step >= 40 {
                // two equal columns: rank 3
                let c = j.column(1).into_owned();
                j.set_column(2, &c);
            }
            let w = nalgebra::Matrix4::from_fn(|i, k| if i == k { 2.0 + i as f64 } else { 0.3 });
            let l = j * w * j.transpose();
            let basis = range_basis(&j);
            assert!((basis.transpose() * basis - Matrix6::identity()).norm() <= 1e-14);
            // the last two columns are orthogonal to the range of J
            assert!((basis.fixed_columns::<2>(4).transpose() * j).norm() <= 1e-14 * j.norm());
            let (lam0, _, _) = regularised_inverse_factored(&l, &reg).unwrap();
            let (lam, c, ci) = regularised_inverse_reduced(&l, &basis, &reg, &mut eig).unwrap();
            assert!((lam - lam0).norm() <= 1e-12 * lam0.norm(), "step {step}");
            assert!((c * c.transpose() - lam).norm() <= 1e-12 * lam.norm());
            assert!((ci * c - Matrix6::identity()).norm() <= 1e-12);
        }
        // a zero column and a column along −e₁ (the sign-free Householder's edge cases)
        let mut j = nalgebra::Matrix6x4::zeros();
        j[(0, 0)] = -2.0;
        j[(1, 1)] = 1.0;
        j[(2, 3)] = 0.5;
        let basis = range_basis(&j);
        assert!((basis.transpose() * basis - Matrix6::identity()).norm() <= 1e-14);
        assert!((basis.fixed_columns::<2>(4).transpose() * j).norm() <= 1e-14);
        let mut bad = Matrix6::identity();
        bad[(0, 1)] = f64::NAN;
        assert!(regularised_inverse_reduced(&bad, &basis, &reg, &mut eig).is_none());
    }

    #[test]
    fn non_finite_input_gives_none() {
        let mut l = Matrix6::identity();
        l[(2, 3)] = f64::NAN;
        assert!(regularised_inverse(&l, &Regularisation::default()).is_none());
    }
}
