//! The compact (chain-only) leg quantities equal the full ones: the relative Jacobian's
//! columns, `J M⁻¹ Jᵀ`, and `J M⁻¹ b` from the half-solve `L⁻ᵀ b`.

mod common;

use chiron_model::{Data, LoadOptions, Model, random_state};
use nalgebra::{Matrix6, Matrix6xX};

#[test]
fn compact_jacobian_and_j_minv_jt_equal_the_full_ones() {
    for path in [common::chiron_urdf(), common::reference_urdf()] {
        let model = Model::from_urdf_file(&path, &LoadOptions::default()).unwrap();
        let base = model.base_frame();
        let mut data = Data::new(&model);
        let mut full = Matrix6xX::zeros(model.nv());
        for name in ["contact_1", "contact_2", "contact_3", "contact_4"] {
            let contact = model.frame_id(name).unwrap();
            let chain = model.chain(base, contact);
            assert_eq!(chain.from_frame(), base);
            assert_eq!(chain.to_frame(), contact);
            // a leg: a handful of the n_v DOFs, none of the floating base
            assert!(
                !chain.is_empty() && chain.len() <= 8,
                "{name}: {:?}",
                chain.dofs()
            );
            assert!(chain.dofs().iter().all(|&d| d >= 6));
            let mut jc = Matrix6xX::zeros(chain.len());
            assert!(!data.relative_jacobian_compact(&model, &chain, &mut Matrix6xX::zeros(1)));
            for seed in 0..12 {
                let (q, v) = random_state(&model, seed);
                data.update(&model, q.as_slice(), v.as_slice()).unwrap();
                data.relative_jacobian(&model, base, contact, &mut full);
                assert!(data.relative_jacobian_compact(&model, &chain, &mut jc));
                // the same from the poses of frame_motion, which equals the three queries
                let (ma, mb) = (
                    data.frame_motion(&model, base),
                    data.frame_motion(&model, contact),
                );
                assert_eq!(ma.pose, data.frame_pose(&model, base));
                assert_eq!(mb.velocity, data.frame_velocity(&model, contact));
                assert_eq!(mb.jdot_v, data.frame_jdot_v(&model, contact));
                let mut jc2 = Matrix6xX::zeros(chain.len());
                assert!(data.relative_jacobian_compact_at(&chain, &ma.pose, &mb.pose, &mut jc2));
                assert_eq!(jc, jc2);
                for c in 0..model.nv() {
                    match chain.dofs().iter().position(|&d| d == c) {
                        Some(k) => assert_eq!(jc.column(k), full.column(c), "{name} col {c}"),
                        None => assert!(full.column(c).iter().all(|x| *x == 0.0)),
                    }
                }
                // with a zeroed column too (the controller zeroes the steering joint's)
                for zero in [None, Some(chain.len() - 1)] {
                    if let Some(k) = zero {
                        jc.column_mut(k).fill(0.0);
                        full.column_mut(chain.dofs()[k]).fill(0.0);
                    }
                    let mut a = Matrix6::zeros();
                    let mut b = Matrix6::zeros();
                    assert!(data.j_minv_jt(&model, &full, &mut a));
                    assert!(data.j_minv_jt_compact(&model, &chain, &jc, &mut b));
                    assert!(
                        (a - b).norm() <= 1e-12 * a.norm(),
                        "{name} seed {seed}: {a} vs {b}"
                    );
                    // J M⁻¹ b from the half-solve z = L⁻ᵀ b equals J (M⁻¹ b) of the full solve,
                    // and J M⁻¹ Jᵀ comes out the same on that path
                    let rhs: Vec<f64> = (0..model.nv()).map(|i| (i as f64 * 0.7).sin()).collect();
                    let mut x = rhs.clone();
                    assert!(data.solve_minv_in_place(&model, &mut x));
                    let want = &full * nalgebra::DVector::from_column_slice(&x);
                    let mut z = rhs.clone();
                    assert!(data.solve_lt_in_place(&model, &mut z));
                    let mut c = Matrix6::zeros();
                    let mut got = nalgebra::Vector6::zeros();
                    assert!(data.j_minv_jt_compact_with(&model, &chain, &jc, &z, &mut c, &mut got));
                    assert!(
                        (want.fixed_rows::<6>(0) - got).norm() <= 1e-12 * want.norm(),
                        "{name} seed {seed}: {want} vs {got}"
                    );
                    assert_eq!(b, c);
                    assert!(!data.j_minv_jt_compact_with(
                        &model,
                        &chain,
                        &jc,
                        &z[1..],
                        &mut c,
                        &mut got
                    ));
                    assert!(!data.solve_lt_in_place(&model, &mut z[1..]));
                }
            }
        }
    }
}

#[test]
fn one_row_of_a_frame_jacobian_equals_that_row_of_the_full_one() {
    let model = Model::from_urdf_file(common::reference_urdf(), &LoadOptions::default()).unwrap();
    let mut data = Data::new(&model);
    let mut full = Matrix6xX::zeros(model.nv());
    let mut row = vec![f64::NAN; model.nv()];
    assert!(!data.frame_jacobian_row(&model, model.base_frame(), 6, &mut row));
    assert!(!data.frame_jacobian_row(&model, model.base_frame(), 2, &mut row[1..]));
    for seed in 0..6 {
        let (q, v) = random_state(&model, seed);
        data.update(&model, q.as_slice(), v.as_slice()).unwrap();
        for name in ["contact_1", "contact_4", "base_link"] {
            let f = model.frame_id(name).unwrap();
            data.frame_jacobian(&model, f, &mut full);
            for r in 0..6 {
                assert!(data.frame_jacobian_row(&model, f, r, &mut row));
                for c in 0..model.nv() {
                    assert_eq!(row[c], full[(r, c)], "{name} ({r}, {c})");
                }
            }
        }
    }
}
