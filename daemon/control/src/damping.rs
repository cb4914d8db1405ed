//! Damping design by the generalised eigenproblem (eq. 3.29–3.31, after Albu-Schäffer et al.).
//!
//! Given the operational-space inertia Λ (symmetric positive definite) and the stiffness K
//! (symmetric), find a non-singular Q with Λ = Q Qᵀ and K = Q K_ω Qᵀ, K_ω diagonal; then
//! D = 2 Q D_ζ √K_ω Qᵀ gives every mode of `Λ ẍ + D ẋ + K x = 0` the damping ratio ζ.
//!
//! Solution used: Cholesky Λ = C Cᵀ, symmetric eigen-decomposition
//! C⁻¹ K C⁻ᵀ = V K_ω Vᵀ, Q = C V (then Q Qᵀ = C V Vᵀ Cᵀ = Λ and Q K_ω Qᵀ = K).

use nalgebra::{Matrix6, Vector6};

use crate::eigen::WarmEigen;

/// Result of the damping design: the factor Q, the modal stiffness K_ω and D.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModalDamping {
    /// Q of eq. 3.29–3.30 (Λ = Q Qᵀ, K = Q K_ω Qᵀ), 6×6.
    pub q: Matrix6<f64>,
    /// Diagonal of K_ω: generalised eigenvalues of (K, Λ), i.e. squared modal natural
    /// frequencies in (rad/s)². Negative values (indefinite K) are reported as they are.
    pub k_omega: Vector6<f64>,
    /// Damping matrix D = 2 Q D_ζ √K_ω Qᵀ (eq. 3.31), in N·s/m (linear) and N·m·s/rad (angular).
    pub damping: Matrix6<f64>,
}

const EIGEN_MAX_ITER: usize = 200;

/// Solves the generalised eigenproblem and builds D (eq. 3.29–3.31).
///
/// `zeta` holds one damping ratio per Cartesian direction (x, y, z, roll, pitch, yaw). Each mode
/// takes the ratio of the Cartesian direction that dominates its column of Q, which is exact when
/// Λ and K are decoupled and reduces to the thesis's D_ζ when all ratios are equal (its Tables
/// 4.1–4.3 use 0.7 everywhere). Modes with K_ω ≤ 0 get no damping (√ of a negative is taken as 0).
///
/// Returns `None` if Λ is not positive definite or the eigen-solver does not converge.
/// Stack only: no allocation.
pub fn modal_damping(
    lambda: &Matrix6<f64>,
    stiffness: &Matrix6<f64>,
    zeta: &Vector6<f64>,
) -> Option<ModalDamping> {
    // eq. 3.30, first column: Λ = Q Qᵀ — start from the Cholesky factor C of Λ.
    let chol = lambda.cholesky()?;
    let c = chol.l();
    let c_inv = c.solve_lower_triangular(&Matrix6::identity())?;
    modal_damping_factored(&c, &c_inv, stiffness, zeta)
}

/// [`modal_damping`] from any square-root factor `C` of Λ (Λ = C Cᵀ) and its inverse, e.g.
/// the one [`crate::regularised::regularised_inverse_factored`] returns with Λ.
pub fn modal_damping_factored(
    c: &Matrix6<f64>,
    c_inv: &Matrix6<f64>,
    stiffness: &Matrix6<f64>,
    zeta: &Vector6<f64>,
) -> Option<ModalDamping> {
    // eq. 3.29 in standard form: A Θ = Θ K_ω with A = C⁻¹ K C⁻ᵀ.
    let mut a = c_inv * stiffness * c_inv.transpose();
    a = 0.5 * (a + a.transpose());
    let eig = a.try_symmetric_eigen(f64::EPSILON, EIGEN_MAX_ITER)?;
    // eq. 3.31: D = 2 Q D_ζ √K_ω Qᵀ
    Some(modal_from(*c * eig.eigenvectors, eig.eigenvalues, zeta))
}

/// [`modal_damping_factored`] with the warm-started Jacobi eigensolver of [`crate::eigen`]
/// for eq. 3.29 (`eig` carries the eigenvectors Θ from one cycle to the next; one per leg).
/// The same D and K_ω (as a set; K_ω comes in `eig`'s mode order) within rounding: D and the
/// per-mode ratio choice do not depend on the order or sign of the modes. `None` when the
/// eigen-solver does not converge (non-finite input). Stack only: no allocation.
///
/// `stiffness` is the diagonal of K (the form of the thesis's Tables 4.1–4.3).
pub fn modal_damping_warm(
    c: &Matrix6<f64>,
    c_inv: &Matrix6<f64>,
    stiffness: &Vector6<f64>,
    zeta: &Vector6<f64>,
    eig: &mut WarmEigen,
) -> Option<ModalDamping> {
    // eq. 3.29 in standard form: A Θ = Θ K_ω with A = C⁻¹ K C⁻ᵀ (symmetrised by the solver);
    // K diagonal: C⁻¹ K is C⁻¹ with its columns scaled
    let mut ck = *c_inv;
    for j in 0..6 {
        ck.column_mut(j).scale_mut(stiffness[j]);
    }
    let a = ck * c_inv.transpose();
    if !eig.solve(&a) {
        return None;
    }
    Some(modal_from(c * eig.vectors(), *eig.values(), zeta))
}

/// eq. 3.31 from Q and K_ω: D = 2 Q D_ζ √K_ω Qᵀ, each mode taking the ratio of the Cartesian
/// direction that dominates its column of Q.
fn modal_from(q: Matrix6<f64>, k_omega: Vector6<f64>, zeta: &Vector6<f64>) -> ModalDamping {
    let mut modal = Vector6::zeros();
    for j in 0..6 {
        let col = q.column(j);
        let mut dom = 0;
        for i in 1..6 {
            if col[i].abs() > col[dom].abs() {
                dom = i;
            }
        }
        modal[j] = 2.0 * zeta[dom] * k_omega[j].max(0.0).sqrt();
    }
    // Q diag(modal) is Q with its columns scaled
    let mut qm = q;
    for j in 0..6 {
        qm.column_mut(j).scale_mut(modal[j]);
    }
    let damping = qm * q.transpose();
    ModalDamping {
        q,
        k_omega,
        damping,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd() -> Matrix6<f64> {
        // a coupled, symmetric positive definite "inertia"
        let a = Matrix6::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 0.3 - 0.4);
        a * a.transpose() + Matrix6::identity() * 2.0
    }

    #[test]
    fn q_factors_lambda_and_stiffness() {
        let lambda = spd();
        let k = Matrix6::from_diagonal(&Vector6::new(
            10000.0, 10000.0, 500.0, 2000.0, 2000.0, 2000.0,
        ));
        let m = modal_damping(&lambda, &k, &Vector6::repeat(0.7)).unwrap();
        // Q Qᵀ = Λ
        assert!((m.q * m.q.transpose() - lambda).norm() < 1e-8 * lambda.norm());
        // Q K_ω Qᵀ = K
        let kk = m.q * Matrix6::from_diagonal(&m.k_omega) * m.q.transpose();
        assert!((kk - k).norm() < 1e-8 * k.norm(), "{kk}");
        // every mode has ratio 0.7: Q⁻¹ D Q⁻ᵀ = 2·0.7·√K_ω
        let qi = m.q.try_inverse().unwrap();
        let dm = qi * m.damping * qi.transpose();
        for j in 0..6 {
            let expect = 2.0 * 0.7 * m.k_omega[j].sqrt();
            assert!((dm[(j, j)] - expect).abs() < 1e-6 * expect.max(1.0));
        }
        // D symmetric positive definite
        assert!((m.damping - m.damping.transpose()).norm() < 1e-6 * m.damping.norm());
        assert!(m.damping.symmetric_eigenvalues().min() > 0.0);
    }

    #[test]
    fn one_dof_damping_ratio_equals_zeta() {
        // Decoupled axes: each is a 1-DOF mass-spring-damper. Axis z: m = 4 kg, k = 100 N/m,
        // ζ = 0.7 → d = 2ζ√(km) = 2·0.7·20 = 28 N·s/m (eq. A.5).
        let lambda = Matrix6::from_diagonal(&Vector6::new(1.0, 2.0, 4.0, 0.5, 0.5, 0.25));
        let k = Matrix6::from_diagonal(&Vector6::new(9.0, 50.0, 100.0, 8.0, 2.0, 1.0));
        let zeta = Vector6::new(0.5, 1.0, 0.7, 0.3, 0.9, 0.2);
        let m = modal_damping(&lambda, &k, &zeta).unwrap();
        assert!((m.damping[(2, 2)] - 28.0).abs() < 1e-9, "{}", m.damping);
        for i in 0..6 {
            let d = m.damping[(i, i)];
            let ratio = d / (2.0 * (k[(i, i)] * lambda[(i, i)]).sqrt()); // eq. A.5
            assert!((ratio - zeta[i]).abs() < 1e-9, "axis {i}: {ratio}");
            for j in 0..6 {
                if i != j {
                    assert!(m.damping[(i, j)].abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn zero_stiffness_gives_zero_damping_in_that_mode() {
        // the thesis's stack file sets yaw stiffness 0.0
        let lambda = Matrix6::identity();
        let k = Matrix6::from_diagonal(&Vector6::new(1.0, 1.0, 1.0, 1.0, 1.0, 0.0));
        let m = modal_damping(&lambda, &k, &Vector6::repeat(0.7)).unwrap();
        assert!(m.damping[(5, 5)].abs() < 1e-12);
        assert!((m.damping[(0, 0)] - 1.4).abs() < 1e-12);
    }

    #[test]
    fn factored_entry_point_agrees() {
        let lambda = spd();
        let k = Matrix6::from_diagonal(&Vector6::new(9.0, 50.0, 100.0, 8.0, 2.0, 1.0));
        let z = Vector6::repeat(0.7);
        let a = modal_damping(&lambda, &k, &z).unwrap();
        // a non-triangular factor: C = U √S from the eigen-decomposition
        let e = lambda.symmetric_eigen();
        let mut c = e.eigenvectors;
        for j in 0..6 {
            c.column_mut(j).scale_mut(e.eigenvalues[j].sqrt());
        }
        let ci = c.try_inverse().unwrap();
        let b = modal_damping_factored(&c, &ci, &k, &z).unwrap();
        assert!((a.damping - b.damping).norm() < 1e-8 * a.damping.norm());
        assert!((b.q * b.q.transpose() - lambda).norm() < 1e-8 * lambda.norm());
    }

    #[test]
    fn warm_path_equals_the_general_solver() {
        let mut eig = WarmEigen::new();
        for step in 0..50 {
            let t = step as f64 * 0.02;
            let lambda = spd() + Matrix6::from_fn(|i, j| 0.05 * (t + (i * j) as f64).cos());
            let lambda = 0.5 * (lambda + lambda.transpose());
            let kd = Vector6::new(10000.0, 8000.0, 3000.0, 2000.0, 1500.0, 300.0);
            let k = Matrix6::from_diagonal(&kd);
            let chol = lambda.cholesky().unwrap();
            let c = chol.l();
            let ci = c.solve_lower_triangular(&Matrix6::identity()).unwrap();
            let z = Vector6::repeat(0.7);
            let a = modal_damping_factored(&c, &ci, &k, &z).unwrap();
            let b = modal_damping_warm(&c, &ci, &kd, &z, &mut eig).unwrap();
            assert!((a.damping - b.damping).norm() <= 1e-12 * a.damping.norm());
            let mut ka: Vec<f64> = a.k_omega.iter().copied().collect();
            let mut kb: Vec<f64> = b.k_omega.iter().copied().collect();
            ka.sort_by(f64::total_cmp);
            kb.sort_by(f64::total_cmp);
            for (x, y) in ka.iter().zip(&kb) {
                assert!((x - y).abs() <= 1e-12 * ka[5], "{ka:?} vs {kb:?}");
            }
            assert!((b.q * b.q.transpose() - lambda).norm() <= 1e-12 * lambda.norm());
        }
    }

    #[test]
    fn indefinite_lambda_is_refused() {
        let mut lambda = Matrix6::identity();
        lambda[(3, 3)] = -1.0;
        assert!(modal_damping(&lambda, &Matrix6::identity(), &Vector6::repeat(0.7)).is_none());
    }
}
