//! Symmetric 6×6 eigensolver for the per-cycle decompositions of the leg tasks: Λ by the
//! regularised SVD of `J M⁻¹ Jᵀ` (eq. 3.22–3.24) and the damping design's standard-form
//! eigenproblem `C⁻¹ K C⁻ᵀ` (eq. 3.29–3.31).
//!
//! Cyclic Jacobi (Golub & Van Loan, *Matrix Computations*, 4th ed., §8.5.3), warm-started from
//! the previous solve's eigenvectors `V₀`: it diagonalises `V₀ᵀ A V₀`, which from one 2 ms
//! cycle to the next is already nearly diagonal, so two or three sweeps reach full double
//! precision (Jacobi converges quadratically). A cold start (identity, first cycle) takes a few
//! sweeps more. Jacobi is also the most accurate symmetric eigensolver (Demmel & Veselić
//! 1992), so its results agree with the general-purpose solver's within rounding.
//!
//! Stack only: no allocation.

use nalgebra::{Matrix6, Vector6};

/// Sweeps after which the solver gives up (a finite symmetric 6×6 matrix converges in well
/// under 15 even from a cold start; non-finite input never does).
const MAX_SWEEPS: usize = 30;

/// A warm-started symmetric eigensolver: keeps the eigenvectors of its last solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarmEigen {
    vectors: Matrix6<f64>,
    values: Vector6<f64>,
    /// Sweeps of the last solve (for benchmarks and tests).
    sweeps: usize,
}

impl Default for WarmEigen {
    fn default() -> Self {
        Self::new()
    }
}

impl WarmEigen {
    /// A solver whose first solve starts from the identity.
    pub fn new() -> Self {
        Self {
            vectors: Matrix6::identity(),
            values: Vector6::zeros(),
            sweeps: 0,
        }
    }

    /// Forgets the last eigenvectors (the next solve starts from the identity).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Orthonormal eigenvectors (columns) of the last successful solve.
    pub fn vectors(&self) -> &Matrix6<f64> {
        &self.vectors
    }

    /// Eigenvalues of the last successful solve, in the order of [`vectors`](Self::vectors)
    /// (not sorted: each follows its eigenvector from solve to solve).
    pub fn values(&self) -> &Vector6<f64> {
        &self.values
    }

    /// Jacobi sweeps the last solve took (0: the start was already diagonal to rounding).
    pub fn sweeps(&self) -> usize {
        self.sweeps
    }

    /// Decomposes the symmetric matrix `a` (its symmetric part `(a + aᵀ)/2` is used) as
    /// `V diag(λ) Vᵀ`, starting from the last solve's `V`. Returns `false` (and keeps the
    /// last result and start) for non-finite input or no convergence.
    pub fn solve(&mut self, a: &Matrix6<f64>) -> bool {
        if !a.iter().all(|v| v.is_finite()) {
            return false;
        }
        let v0 = self.vectors;
        // B = V₀ᵀ A V₀, symmetrised (A's rounding asymmetry and the products')
        let t = a * v0;
        let mut b = v0.transpose() * t;
        let mut v = v0;
        for i in 0..6 {
            for j in 0..i {
                let m = 0.5 * (b[(i, j)] + b[(j, i)]);
                b[(i, j)] = m;
                b[(j, i)] = m;
            }
        }
        // Off-diagonal entries below ε‖A‖_F are rounding noise: rotating them away changes
        // nothing the float format can hold (the norm is invariant under the rotations).
        let tol = f64::EPSILON * b.norm();
        let mut sweeps = 0;
        loop {
            let mut rotated = false;
            for p in 0..5 {
                for q in p + 1..6 {
                    let apq = b[(p, q)];
                    if apq.abs() <= tol {
                        continue;
                    }
                    rotated = true;
                    rotate(&mut b, &mut v, p, q);
                }
            }
            if !rotated {
                break;
            }
            sweeps += 1;
            if sweeps >= MAX_SWEEPS {
                return false;
            }
        }
        // re-orthonormalisation is not needed: products of exact rotations drift by
        // O(sweeps · ε) per solve, and the start of the next solve is the product again;
        // a Gram–Schmidt pass every solve keeps that drift from accumulating over cycles
        orthonormalise(&mut v);
        self.vectors = v;
        self.values = b.diagonal();
        self.sweeps = sweeps;
        true
    }
}

/// One Jacobi rotation zeroing `b[(p, q)]` (Golub & Van Loan, Alg. 8.5.1 `symSchur2` and the
/// update `B ← Jᵀ B J`, `V ← V J`).
#[inline]
fn rotate(b: &mut Matrix6<f64>, v: &mut Matrix6<f64>, p: usize, q: usize) {
    let apq = b[(p, q)];
    let app = b[(p, p)];
    let aqq = b[(q, q)];
    let tau = (aqq - app) / (2.0 * apq);
    // the smaller root of t² + 2τt − 1 = 0 (rotation angle ≤ π/4)
    let t = if tau >= 0.0 {
        1.0 / (tau + (1.0 + tau * tau).sqrt())
    } else {
        -1.0 / (-tau + (1.0 + tau * tau).sqrt())
    };
    let c = 1.0 / (1.0 + t * t).sqrt();
    let s = t * c;
    for k in 0..6 {
        if k == p || k == q {
            continue;
        }
        let bkp = b[(k, p)];
        let bkq = b[(k, q)];
        let np = c * bkp - s * bkq;
        let nq = s * bkp + c * bkq;
        b[(k, p)] = np;
        b[(p, k)] = np;
        b[(k, q)] = nq;
        b[(q, k)] = nq;
    }
    b[(p, p)] = app - t * apq;
    b[(q, q)] = aqq + t * apq;
    b[(p, q)] = 0.0;
    b[(q, p)] = 0.0;
    for k in 0..6 {
        let vkp = v[(k, p)];
        let vkq = v[(k, q)];
        v[(k, p)] = c * vkp - s * vkq;
        v[(k, q)] = s * vkp + c * vkq;
    }
}

/// Modified Gram–Schmidt on the columns of `v` (already orthonormal to O(ε)).
fn orthonormalise(v: &mut Matrix6<f64>) {
    for j in 0..6 {
        for i in 0..j {
            let d = v.column(i).dot(&v.column(j));
            let ci = v.column(i).into_owned();
            v.column_mut(j).axpy(-d, &ci, 1.0);
        }
        let n = v.column(j).norm();
        v.column_mut(j).scale_mut(1.0 / n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(seed: usize) -> Matrix6<f64> {
        let a = Matrix6::from_fn(|i, j| (((i * 7 + j * 3 + seed * 5) % 11) as f64) * 0.3 - 1.4);
        a * a.transpose() + Matrix6::identity() * 0.1
    }

    fn check(a: &Matrix6<f64>, e: &WarmEigen) {
        let v = e.vectors();
        let d = Matrix6::from_diagonal(e.values());
        let scale = a.norm();
        assert!((v * d * v.transpose() - a).norm() <= 1e-13 * scale);
        assert!((v.transpose() * v - Matrix6::identity()).norm() <= 1e-14);
        // same spectrum as nalgebra's solver
        let mut want: Vec<f64> = a.symmetric_eigenvalues().iter().copied().collect();
        let mut got: Vec<f64> = e.values().iter().copied().collect();
        want.sort_by(f64::total_cmp);
        got.sort_by(f64::total_cmp);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() <= 1e-13 * scale, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn cold_start_decomposes() {
        for seed in 0..20 {
            let a = spd(seed);
            let mut e = WarmEigen::new();
            assert!(e.solve(&a));
            check(&a, &e);
        }
    }

    #[test]
    fn warm_start_takes_fewer_sweeps_and_is_as_accurate() {
        let a = spd(3);
        let mut e = WarmEigen::new();
        assert!(e.solve(&a));
        let cold = e.sweeps();
        // a small change, as from one cycle to the next
        let b = a + Matrix6::from_fn(|i, j| 1e-4 * ((i + j) as f64).sin());
        let b = 0.5 * (b + b.transpose());
        assert!(e.solve(&b));
        check(&b, &e);
        assert!(e.sweeps() < cold, "warm {} vs cold {cold}", e.sweeps());
        // the same matrix again: already diagonal
        assert!(e.solve(&b));
        check(&b, &e);
        assert!(e.sweeps() <= 1);
    }

    #[test]
    fn singular_and_degenerate_matrices() {
        // rank 4 with a repeated eigenvalue, as J M⁻¹ Jᵀ of a 4-DOF leg
        let a = spd(1);
        let mut e0 = WarmEigen::new();
        assert!(e0.solve(&a));
        let u = *e0.vectors();
        let l =
            u * Matrix6::from_diagonal(&Vector6::new(2.0, 2.0, 0.5, 0.0, 0.3, 0.0)) * u.transpose();
        let mut e = WarmEigen::new();
        assert!(e.solve(&l));
        check(&l, &e);
        assert!(e.solve(&Matrix6::zeros()));
        assert_eq!(e.values(), &Vector6::zeros());
    }

    #[test]
    fn non_finite_input_is_refused_and_keeps_the_last_result() {
        let a = spd(2);
        let mut e = WarmEigen::new();
        assert!(e.solve(&a));
        let before = e;
        let mut bad = a;
        bad[(1, 2)] = f64::NAN;
        assert!(!e.solve(&bad));
        assert_eq!(e, before);
        bad[(1, 2)] = f64::INFINITY;
        assert!(!e.solve(&bad));
    }
}
