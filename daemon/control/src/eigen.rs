//! Small symmetric eigensolver for the per-cycle decompositions of the control law: Λ by the
//! regularised SVD of `J M⁻¹ Jᵀ` (eq. 3.22–3.24, 6×6), the damping design's standard-form
//! eigenproblem `C⁻¹ K C⁻ᵀ` (eq. 3.29–3.31, 6×6) and the pseudo-inverse of the contact
//! estimate (eq. 3.28, through the 4×4 `AᵀA`, [`pinv_solve`]).
//!
//! Cyclic Jacobi (Golub & Van Loan, *Matrix Computations*, 4th ed., §8.5.3), warm-started from
//! the previous solve's eigenvectors `V₀`: it diagonalises `V₀ᵀ A V₀`, which from one 2 ms
//! cycle to the next is already nearly diagonal, so two or three sweeps reach full double
//! precision (Jacobi converges quadratically). A cold start (identity, first cycle) takes a few
//! sweeps more. Jacobi is also the most accurate symmetric eigensolver (Demmel & Veselić
//! 1992), so its results agree with the general-purpose solver's within rounding.
//!
//! Stack only: no allocation.

use nalgebra::{Matrix6x4, SMatrix, SVector, Vector4, Vector6};

/// Sweeps after which the solver gives up (a finite symmetric 6×6 matrix converges in well
/// under 15 even from a cold start; non-finite input never does).
const MAX_SWEEPS: usize = 30;

/// A warm-started symmetric eigensolver for N×N matrices (6 by default): keeps the
/// eigenvectors of its last solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarmEigen<const N: usize = 6> {
    vectors: SMatrix<f64, N, N>,
    values: SVector<f64, N>,
    /// Sweeps of the last solve (for benchmarks and tests).
    sweeps: usize,
    /// Solves since the eigenvectors were last re-orthonormalised.
    unorthonormalised: u8,
}

impl<const N: usize> Default for WarmEigen<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> WarmEigen<N> {
    /// A solver whose first solve starts from the identity.
    pub fn new() -> Self {
        Self {
            vectors: SMatrix::identity(),
            values: SVector::zeros(),
            sweeps: 0,
            unorthonormalised: 0,
        }
    }

    /// Forgets the last eigenvectors (the next solve starts from the identity).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Orthonormal eigenvectors (columns) of the last successful solve.
    pub fn vectors(&self) -> &SMatrix<f64, N, N> {
        &self.vectors
    }

    /// Eigenvalues of the last successful solve, in the order of [`vectors`](Self::vectors)
    /// (not sorted: each follows its eigenvector from solve to solve).
    pub fn values(&self) -> &SVector<f64, N> {
        &self.values
    }

    /// Jacobi sweeps the last solve took (0: the start was already diagonal to rounding).
    pub fn sweeps(&self) -> usize {
        self.sweeps
    }

    /// Decomposes the symmetric matrix `a` (its symmetric part `(a + aᵀ)/2` is used) as
    /// `V diag(λ) Vᵀ`, starting from the last solve's `V`. Returns `false` (and keeps the
    /// last result and start) for non-finite input or no convergence.
    ///
    /// Works on plain column-major arrays and only on the upper triangle of the symmetric
    /// iterate `B` (each rotation touches the 2(N − 2) entries of rows/columns p and q it
    /// changes, plus its 2×2 block in closed form), which is what makes the per-cycle cost
    /// small; the arithmetic of each rotation is the textbook one.
    pub fn solve(&mut self, a: &SMatrix<f64, N, N>) -> bool {
        let a = &a.data.0;
        let mut v = self.vectors.data.0;
        // A_s = (A + Aᵀ)/2 (A's rounding asymmetry), columns
        let mut asym = [[0.0f64; N]; N];
        for j in 0..N {
            asym[j][j] = a[j][j];
            for i in 0..j {
                let m = 0.5 * (a[j][i] + a[i][j]);
                asym[j][i] = m;
                asym[i][j] = m;
            }
        }
        // T = A_s V₀ (column j: Σ_k A_s[:, k] V₀[k, j])
        let mut t = [[0.0f64; N]; N];
        for j in 0..N {
            let mut col = [0.0f64; N];
            for k in 0..N {
                let vkj = v[j][k];
                for r in 0..N {
                    col[r] += asym[k][r] * vkj;
                }
            }
            t[j] = col;
        }
        // B = V₀ᵀ T, upper triangle: b[j][i] = B[i, j] for i ≤ j (symmetric by construction)
        let mut b = [[0.0f64; N]; N];
        let mut norm2 = 0.0;
        for j in 0..N {
            for i in 0..=j {
                let mut d = 0.0;
                for r in 0..N {
                    d += v[i][r] * t[j][r];
                }
                b[j][i] = d;
                norm2 += if i == j { d * d } else { 2.0 * d * d };
            }
        }
        // Off-diagonal entries below ε‖A‖_F are rounding noise: rotating them away changes
        // nothing the float format can hold (the norm is invariant under the rotations).
        // A non-finite entry of A makes B, and so its norm, non-finite (V₀ has no zero row,
        // and ∞·0 is NaN): this is the check for non-finite input (it also refuses a matrix
        // whose squared norm overflows, ≈ 1e154, far beyond any physical one).
        if !norm2.is_finite() {
            return false;
        }
        let tol = f64::EPSILON * norm2.sqrt();
        let mut sweeps = 0;
        loop {
            if !sweep(&mut b, &mut v, tol) {
                break;
            }
            sweeps += 1;
            if sweeps >= MAX_SWEEPS {
                return false;
            }
        }
        // each solve's rotations leave V orthonormal to O(sweeps · ε), and the next solve
        // starts from this V: a Gram–Schmidt pass keeps that drift from adding up over
        // millions of cycles. Every second warm solve is enough (the drift of two is still
        // O(ε), ~1e-15, far below anything the results depend on); a solve of more than
        // three sweeps (a cold start, a jump) always gets one.
        self.unorthonormalised = self.unorthonormalised.saturating_add(1);
        if self.unorthonormalised >= 2 || sweeps > 3 {
            orthonormalise(&mut v);
            self.unorthonormalised = 0;
        }
        self.vectors.data.0 = v;
        for (k, val) in self.values.iter_mut().enumerate() {
            *val = b[k][k];
        }
        self.sweeps = sweeps;
        true
    }
}

/// One cyclic-by-rows sweep: a rotation for each pair p < q whose `B[p, q]` is above
/// `tol`. Returns whether any rotation was made. For N ≤ 6 the pairs are compile-time
/// constants (each rotation's loops unrolled, no index checks); beyond, a runtime loop.
fn sweep<const N: usize>(b: &mut [[f64; N]; N], v: &mut [[f64; N]; N], tol: f64) -> bool {
    let mut rotated = false;
    if N <= 6 {
        macro_rules! pairs {
            ($(($p:literal, $q:literal))*) => {
                $(
                    if $q < N && b[$q][$p].abs() > tol {
                        rotated = true;
                        rotate_const::<N, $p, $q>(b, v);
                    }
                )*
            };
        }
        pairs!(
            (0, 1)(0, 2)(0, 3)(0, 4)(0, 5)(1, 2)(1, 3)(1, 4)(1, 5)(2, 3)(2, 4)(2, 5)(3, 4)(3, 5)(
                4, 5
            )
        );
    } else {
        for p in 0..N {
            for q in p + 1..N {
                if b[q][p].abs() > tol {
                    rotated = true;
                    rotate(b, v, p, q);
                }
            }
        }
    }
    rotated
}

/// [`rotate`] for compile-time `P < Q < N`.
#[inline(always)]
fn rotate_const<const N: usize, const P: usize, const Q: usize>(
    b: &mut [[f64; N]; N],
    v: &mut [[f64; N]; N],
) {
    rotate(b, v, P, Q)
}

/// One Jacobi rotation zeroing `B[p, q]` (p < q; Golub & Van Loan, Alg. 8.5.1 `symSchur2`
/// and the update `B ← Jᵀ B J`, `V ← V J`) on the upper triangle of `b` (`b[j][i]` =
/// `B[i, j]`, i ≤ j) and the columns `v[p]`, `v[q]` of V.
// index loops: each walks rows or columns of two arrays in step, the kernel's plainest form
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn rotate<const N: usize>(b: &mut [[f64; N]; N], v: &mut [[f64; N]; N], p: usize, q: usize) {
    let apq = b[q][p];
    let app = b[p][p];
    let aqq = b[q][q];
    let tau = (aqq - app) / (2.0 * apq);
    // the smaller root of t² + 2τt − 1 = 0 (rotation angle ≤ π/4)
    let t = if tau >= 0.0 {
        1.0 / (tau + (1.0 + tau * tau).sqrt())
    } else {
        -1.0 / (-tau + (1.0 + tau * tau).sqrt())
    };
    let c = 1.0 / (1.0 + t * t).sqrt();
    let s = t * c;
    // columns p and q of B: new_p = c·B[:, p] − s·B[:, q], new_q = s·B[:, p] + c·B[:, q],
    // for the rows k ∉ {p, q}, stored where the upper triangle keeps them
    for k in 0..p {
        let (bkp, bkq) = (b[p][k], b[q][k]);
        b[p][k] = c * bkp - s * bkq;
        b[q][k] = s * bkp + c * bkq;
    }
    for k in p + 1..q {
        let (bpk, bkq) = (b[k][p], b[q][k]);
        b[k][p] = c * bpk - s * bkq;
        b[q][k] = s * bpk + c * bkq;
    }
    for k in q + 1..N {
        let (bpk, bqk) = (b[k][p], b[k][q]);
        b[k][p] = c * bpk - s * bqk;
        b[k][q] = s * bpk + c * bqk;
    }
    // the 2×2 block in closed form (zero off-diagonal)
    b[p][p] = app - t * apq;
    b[q][q] = aqq + t * apq;
    b[q][p] = 0.0;
    let (vp, vq) = (v[p], v[q]);
    for r in 0..N {
        v[p][r] = c * vp[r] - s * vq[r];
        v[q][r] = s * vp[r] + c * vq[r];
    }
}

/// Modified Gram–Schmidt on the columns of `v` (already orthonormal to O(ε)).
#[allow(clippy::needless_range_loop)]
fn orthonormalise<const N: usize>(v: &mut [[f64; N]; N]) {
    for j in 0..N {
        for i in 0..j {
            let mut d = 0.0;
            for r in 0..N {
                d += v[i][r] * v[j][r];
            }
            let ci = v[i];
            for r in 0..N {
                v[j][r] -= d * ci[r];
            }
        }
        let mut n2 = 0.0;
        for r in 0..N {
            n2 += v[j][r] * v[j][r];
        }
        let inv = 1.0 / n2.sqrt();
        for r in 0..N {
            v[j][r] *= inv;
        }
    }
}

/// Grey zone of [`pinv_solve`]: singular values between these fractions of the largest one
/// are resolved by the caller's SVD instead (there, which ones the SVD's own threshold keeps
/// depends on digits the 4×4 route cannot promise).
const PINV_GREY: (f64, f64) = (1e-11, 1e-4);

/// `A† g` for a 6×4 `A`, the minimum-norm least-squares solution of eq. 3.28 with singular
/// values below `rel_eps · σ_max` taken as zero — the result of an SVD pseudo-inverse with
/// that threshold, computed through the 4×4 eigenproblem `AᵀA = W Σ² Wᵀ` (warm-started by
/// `eig`): `A† g = Σ_k w_k (A w_k)ᵀ g / σ_k²`, with `σ_k = ‖A w_k‖` measured on `A` itself
/// (as accurate as the SVD's), not taken from `AᵀA`'s eigenvalues.
///
/// Returns `None` for non-finite input, no convergence, `A = 0`, or a singular value in the
/// grey zone between 1e-11 and 1e-4 of the largest (a nearly rank-deficient `A` whose
/// rank decision the caller's SVD should make); `rel_eps` must lie inside that zone. The
/// contact Jacobian of a standing robot has one structural zero singular value (a vertical
/// force on each contact gives only three independent base rows) and three well above 1e-4.
pub fn pinv_solve(
    a: &Matrix6x4<f64>,
    g: &Vector6<f64>,
    rel_eps: f64,
    eig: &mut WarmEigen<4>,
) -> Option<Vector4<f64>> {
    debug_assert!(rel_eps > PINV_GREY.0 && rel_eps < PINV_GREY.1);
    let gram = a.transpose() * a;
    if !eig.solve(&gram) {
        return None;
    }
    let w = eig.vectors();
    let aw = a * w;
    let sigma2: [f64; 4] = std::array::from_fn(|k| aw.column(k).norm_squared());
    let smax2 = sigma2.iter().fold(0.0f64, |m, x| m.max(*x));
    if !(smax2 > 0.0 && smax2.is_finite()) {
        return None;
    }
    let mut f = Vector4::zeros();
    for (k, &s2) in sigma2.iter().enumerate() {
        let ratio = (s2 / smax2).sqrt();
        if ratio > PINV_GREY.0 && ratio < PINV_GREY.1 {
            return None;
        }
        if ratio < rel_eps {
            continue;
        }
        f += w.column(k) * (aw.column(k).dot(g) / s2);
    }
    Some(f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix6;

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

    /// A 6×4 contact matrix of the eq. 3.27 shape: column i = [R₂₀, R₂₁, R₂₂, ·, ·, 0]-like,
    /// rank 3 (one structural zero singular value).
    fn contact_matrix(tilt: f64) -> Matrix6x4<f64> {
        let p = [(0.35, 0.3), (0.35, -0.32), (-0.33, 0.3), (-0.36, -0.31)];
        let mut a = Matrix6x4::zeros();
        for (i, (x, y)) in p.iter().enumerate() {
            a[(0, i)] = tilt.sin();
            a[(1, i)] = -0.5 * tilt.sin();
            a[(2, i)] = tilt.cos();
            a[(3, i)] = *y;
            a[(4, i)] = -*x;
        }
        a
    }

    fn svd_solve(a: &Matrix6x4<f64>, g: &Vector6<f64>, rel: f64) -> Vector4<f64> {
        let svd = a.svd(true, true);
        let smax = svd.singular_values.max();
        svd.pseudo_inverse(smax * rel).unwrap() * g
    }

    #[test]
    fn pinv_solve_equals_the_svd_pseudo_inverse() {
        let mut eig = WarmEigen::<4>::new();
        for step in 0..40 {
            let a = contact_matrix(0.01 * step as f64);
            let g = Vector6::new(1.0, -2.0, 1100.0, 30.0, -20.0, 0.5);
            let want = svd_solve(&a, &g, 1e-9);
            let got = pinv_solve(&a, &g, 1e-9, &mut eig).expect("clear rank");
            assert!(
                (got - want).norm() <= 1e-12 * want.norm(),
                "{got} vs {want}"
            );
        }
        // full rank (a generic 6×4) too
        let a = Matrix6x4::from_fn(|i, j| ((i * 3 + j * 7) % 5) as f64 - 1.7);
        let g = Vector6::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0);
        let want = svd_solve(&a, &g, 1e-9);
        let got = pinv_solve(&a, &g, 1e-9, &mut eig).unwrap();
        assert!(
            (got - want).norm() <= 1e-12 * want.norm(),
            "{got} vs {want}"
        );
    }

    #[test]
    fn pinv_solve_leaves_grey_cases_and_bad_input_to_the_caller() {
        let mut eig = WarmEigen::<4>::new();
        // a fourth singular value of about 1e-7 σ_max: the rank is the caller's call
        let mut a = contact_matrix(0.0);
        a[(5, 0)] = 1e-7;
        assert!(pinv_solve(&a, &Vector6::repeat(1.0), 1e-9, &mut eig).is_none());
        assert!(pinv_solve(&Matrix6x4::zeros(), &Vector6::repeat(1.0), 1e-9, &mut eig).is_none());
        let mut bad = contact_matrix(0.0);
        bad[(2, 1)] = f64::NAN;
        assert!(pinv_solve(&bad, &Vector6::repeat(1.0), 1e-9, &mut eig).is_none());
    }
}
