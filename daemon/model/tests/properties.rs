//! Property tests (proptest) on the project's robot and on the real CENTAURO URDF:
//! M symmetric positive definite; RNEA(q, v, q̈) = M q̈ + h; Jacobians equal finite
//! differences of forward kinematics; J̇q̇ equals the finite-difference derivative of J·v;
//! ½ vᵀ M v equals the kinetic energy summed body by body; M[0,0] equals the total mass;
//! relative Jacobians and the COM Jacobian equal finite differences; the LTDL solves agree
//! with a dense inverse.

mod common;

use std::sync::OnceLock;

use chiron_model::nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Matrix6xX, Vector3};
use chiron_model::{Data, FrameId, LoadOptions, Model};
use proptest::prelude::*;

fn chiron() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| {
        Model::from_urdf_file(common::chiron_urdf(), &LoadOptions::default()).expect("loads")
    })
}

fn reference() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| {
        Model::from_urdf_file(common::reference_urdf(), &LoadOptions::default()).expect("loads")
    })
}

fn models() -> [&'static Model; 2] {
    [chiron(), reference()]
}

/// A state from uniform numbers in [-1, 1]: joints spread over their limits (±π when
/// unbounded), base pose anywhere within ±1 m with any orientation, velocities within ±2.
fn state_from(model: &Model, u: &[f64]) -> (DVector<f64>, DVector<f64>) {
    let mut q = model.neutral_configuration();
    let mut v = DVector::zeros(model.nv());
    let mut k = 0;
    let mut next = || {
        let x = u[k % u.len()];
        k += 1;
        x
    };
    if model.is_floating_base() {
        for i in 0..3 {
            q[i] = next();
        }
        let mut quat = [next(), next(), next(), next()];
        let n = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n < 1e-3 {
            quat = [0.0, 0.0, 0.0, 1.0];
        }
        let n = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
        for i in 0..4 {
            q[3 + i] = quat[i] / n;
        }
    }
    for j in model.joints() {
        let (lo, hi) = j.sampling_range();
        q[j.idx_q] = lo + (hi - lo) * 0.5 * (next() + 1.0);
    }
    for i in 0..model.nv() {
        v[i] = 2.0 * next();
    }
    (q, v)
}

fn uniforms() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-1.0f64..1.0, 97)
}

fn updated(model: &Model, q: &DVector<f64>, v: &DVector<f64>) -> Data {
    let mut d = Data::new(model);
    d.update(model, q.as_slice(), v.as_slice()).expect("update");
    d
}

fn moved(model: &Model, q: &DVector<f64>, dir: &DVector<f64>, eps: f64) -> DVector<f64> {
    let mut out = q.clone();
    assert!(model.integrate(q.as_slice(), dir.as_slice(), eps, out.as_mut_slice()));
    out
}

/// The data at `q` and at q ⊕ `eps`·`dir`, q ⊕ −`eps`·`dir` (for central differences along
/// `dir`), all three at velocity `v`.
fn updated_around(
    model: &Model,
    q: &DVector<f64>,
    dir: &DVector<f64>,
    v: &DVector<f64>,
    eps: f64,
) -> (Data, Data, Data) {
    (
        updated(model, q, v),
        updated(model, &moved(model, q, dir, eps), v),
        updated(model, &moved(model, q, dir, -eps), v),
    )
}

/// Rotation vector of a small rotation: the skew part `(R − Rᵀ)/2 = sin θ [u]×`, exact to
/// O(θ³) (an acos-based logarithm loses half the digits at θ ~ 1e-6).
fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5
}

fn frames_of(model: &Model) -> Vec<FrameId> {
    [
        "base_link",
        "imu_link",
        "contact_1",
        "contact_2",
        "contact_3",
        "contact_4",
        "ball1_tip",
        "wheel_3",
        "torso_2",
    ]
    .iter()
    .map(|n| model.frame_id(n).unwrap_or_else(|| panic!("{n}")))
    .collect()
}

fn assert_close(what: &str, a: f64, b: f64, tol: f64) {
    assert!(
        (a - b).abs() <= tol * b.abs().max(1.0),
        "{what}: {a:.12e} vs {b:.12e}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn mass_matrix_is_symmetric_positive_definite(u in uniforms()) {
        for model in models() {
            let (q, v) = state_from(model, &u);
            let d = updated(model, &q, &v);
            let m = d.mass_matrix();
            prop_assert!((&m - m.transpose()).amax() == 0.0);
            let chol = m.clone().cholesky();
            prop_assert!(chol.is_some(), "M not positive definite");
            let l = chol.unwrap().l();
            let min_diag = (0..model.nv()).map(|i| l[(i, i)]).fold(f64::INFINITY, f64::min);
            prop_assert!(min_diag > 1e-6);
        }
    }

    #[test]
    fn first_mass_entry_is_total_mass(u in uniforms()) {
        for model in models() {
            let (q, v) = state_from(model, &u);
            let d = updated(model, &q, &v);
            assert_close("M[0,0]", d.mass_matrix()[(0, 0)], model.total_mass(), 1e-12);
            assert_close("M[2,2]", d.mass_matrix()[(2, 2)], model.total_mass(), 1e-12);
        }
    }

    #[test]
    fn rnea_equals_m_qdd_plus_h(u in uniforms(), a in prop::collection::vec(-3.0f64..3.0, 45)) {
        for model in models() {
            let (q, v) = state_from(model, &u);
            let mut d = updated(model, &q, &v);
            let qdd = DVector::from_iterator(model.nv(), a.iter().copied().cycle().take(model.nv()));
            let mut tau = vec![0.0; model.nv()];
            d.inverse_dynamics(model, qdd.as_slice(), &mut tau).unwrap();
            let expected = d.mass_matrix() * &qdd + d.bias_forces();
            for i in 0..model.nv() {
                assert_close(&format!("tau[{}]", model.v_names()[i]), tau[i], expected[i], 1e-10);
            }
            // With v = 0, h is the gravity vector.
            let zero = DVector::zeros(model.nv());
            let d0 = updated(model, &q, &zero);
            for i in 0..model.nv() {
                assert_close("h(v=0) = g", d0.bias_forces()[i], d0.gravity_forces()[i], 1e-10);
            }
        }
    }

    #[test]
    fn kinetic_energy_matches_mass_matrix(u in uniforms()) {
        for model in models() {
            let (q, v) = state_from(model, &u);
            let d = updated(model, &q, &v);
            let quad = 0.5 * v.dot(&(d.mass_matrix() * &v));
            assert_close("kinetic energy", d.kinetic_energy(), quad, 1e-11);
        }
    }

    #[test]
    fn jacobians_match_finite_differences(u in uniforms()) {
        let eps = 1e-6;
        for model in models() {
            let (q, dir) = state_from(model, &u);
            let zero = DVector::zeros(model.nv());
            let (d, dp, dm) = updated_around(model, &q, &dir, &zero, eps);
            let mut jac = Data::new_jacobian(model);
            for f in frames_of(model) {
                d.frame_jacobian(model, f, &mut jac);
                let jv = &jac * &dir;
                let (pp, pm) = (dp.frame_pose(model, f), dm.frame_pose(model, f));
                let lin = (pp.translation - pm.translation) / (2.0 * eps);
                let ang = log_so3(&(pp.rotation * pm.rotation.transpose())) / (2.0 * eps);
                for k in 0..3 {
                    assert_close(&format!("{} J lin", model.frame_name(f)), jv[k], lin[k], 1e-6);
                    assert_close(&format!("{} J ang", model.frame_name(f)), jv[3 + k], ang[k], 1e-6);
                }
            }
            // Centre of mass.
            let cv = d.com_jacobian() * &dir;
            let fd = (dp.com() - dm.com()) / (2.0 * eps);
            for k in 0..3 {
                assert_close("J_com", cv[k], fd[k], 1e-6);
            }
        }
    }

    #[test]
    fn jdot_v_matches_derivative_of_j_v(u in uniforms()) {
        let eps = 1e-6;
        for model in models() {
            let (q, v) = state_from(model, &u);
            // With q̈ = 0 the state moves along q(t) = q ⊕ t v.
            let (d, dp, dm) = updated_around(model, &q, &v, &v, eps);
            let (mut jp, mut jm) = (Data::new_jacobian(model), Data::new_jacobian(model));
            for f in frames_of(model) {
                dp.frame_jacobian(model, f, &mut jp);
                dm.frame_jacobian(model, f, &mut jm);
                let fd = (&jp * &v - &jm * &v) / (2.0 * eps);
                let jdv = d.frame_jdot_v(model, f);
                for k in 0..6 {
                    assert_close(&format!("{} jdot_v[{k}]", model.frame_name(f)), jdv[k], fd[k], 1e-6);
                }
                // And the frame twist is J v.
                let mut j = Data::new_jacobian(model);
                d.frame_jacobian(model, f, &mut j);
                let tw = d.frame_velocity(model, f);
                let jv = &j * &v;
                for k in 0..6 {
                    assert_close("twist = J v", tw[k], jv[k], 1e-12);
                }
            }
        }
    }

    #[test]
    fn relative_jacobian_matches_finite_differences(u in uniforms()) {
        let eps = 1e-6;
        for model in models() {
            let (q, v) = state_from(model, &u);
            let (d, dp, dm) = updated_around(model, &q, &v, &v, eps);
            let base = model.frame_id("base_link").unwrap();
            let mut jr = Data::new_jacobian(model);
            for c in ["contact_1", "contact_2", "contact_3", "contact_4", "ball2_tip"] {
                let f = model.frame_id(c).unwrap();
                d.relative_jacobian(model, base, f, &mut jr);
                // The floating base does not move a frame relative to the base link.
                for r in 0..6 {
                    for k in 0..6 {
                        prop_assert!(jr[(r, k)] == 0.0);
                    }
                }
                let jv = &jr * &v;
                let tw = d.relative_twist(model, base, f);
                let (pp, pm) = (dp.relative_pose(model, base, f), dm.relative_pose(model, base, f));
                let lin = (pp.translation - pm.translation) / (2.0 * eps);
                // Relative angular velocity in a: log(R_ab(+) R_ab(-)ᵀ) is in a's axes.
                let ang = log_so3(&(pp.rotation * pm.rotation.transpose())) / (2.0 * eps);
                for k in 0..3 {
                    assert_close(&format!("{c} rel lin"), jv[k], lin[k], 1e-6);
                    assert_close(&format!("{c} rel ang"), jv[3 + k], ang[k], 1e-6);
                }
                for k in 0..6 {
                    assert_close("relative twist = J_rel v", tw[k], jv[k], 1e-12);
                }
            }
        }
    }

    #[test]
    fn ltdl_solves_match_dense_inverse(u in uniforms(), b in prop::collection::vec(-1.0f64..1.0, 45)) {
        for model in models() {
            let (q, v) = state_from(model, &u);
            let mut d = updated(model, &q, &v);
            let m = d.mass_matrix().clone();
            let minv: DMatrix<f64> = m.clone().try_inverse().expect("invertible");
            let rhs = DVector::from_iterator(model.nv(), b.iter().copied().cycle().take(model.nv()));
            let mut x = rhs.clone();
            prop_assert!(d.solve_minv_in_place(model, x.as_mut_slice()));
            let resid = &m * &x - &rhs;
            prop_assert!(resid.amax() < 1e-9, "residual {}", resid.amax());
            let base = model.frame_id("base_link").unwrap();
            let mut j = Data::new_jacobian(model);
            for c in ["contact_1", "contact_4"] {
                let f = model.frame_id(c).unwrap();
                d.relative_jacobian(model, base, f, &mut j);
                let mut out = Matrix6::zeros();
                prop_assert!(d.j_minv_jt(model, &j, &mut out));
                let dense: Matrix6<f64> = {
                    let jd: DMatrix<f64> = DMatrix::from_iterator(6, model.nv(), j.iter().copied());
                    let p = &jd * &minv * jd.transpose();
                    Matrix6::from_iterator(p.iter().copied())
                };
                for r in 0..6 {
                    for k in 0..6 {
                        assert_close("J M^-1 J^T", out[(r, k)], dense[(r, k)], 1e-8);
                    }
                }
                let _: &Matrix6xX<f64> = &j;
            }
        }
    }
}
