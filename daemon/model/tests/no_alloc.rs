//! The per-cycle path allocates nothing: a counting global allocator watches this thread
//! while the full update, the solves, inverse dynamics and the relative quantities run.

mod common;

use chiron_model::nalgebra::Matrix6;
use chiron_model::{FullUpdate, LoadOptions, Model, random_state};
use chiron_rt::alloc_count::{CountingAlloc, Scope};

// only the allocations of the thread that switched counting on count
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new(Scope::Thread);

#[test]
fn full_update_and_queries_do_not_allocate() {
    for path in [common::chiron_urdf(), common::reference_urdf()] {
        let model = Model::from_urdf_file(&path, &LoadOptions::default()).unwrap();
        let states: Vec<_> = (0..8).map(|k| random_state(&model, k)).collect();
        let mut fu = FullUpdate::new(&model);
        assert_eq!(fu.contacts.len(), 4);
        let mut tau = vec![0.0; model.nv()];
        let qdd = vec![0.5; model.nv()];
        let mut x = vec![1.0; model.nv()];
        let mut lambda_inv = Matrix6::zeros();
        let base = model.base_frame();
        let chain = model.chain(base, fu.contacts[2]);
        let mut jc = nalgebra::Matrix6xX::zeros(chain.len());
        ALLOC.start();
        let before = ALLOC.count();
        for (q, v) in &states {
            fu.run(&model, q.as_slice(), v.as_slice()).unwrap();
            fu.data.inverse_dynamics(&model, &qdd, &mut tau).unwrap();
            assert!(fu.data.solve_minv_in_place(&model, &mut x));
            let j = &fu.relative_jacobians[0];
            assert!(fu.data.j_minv_jt(&model, j, &mut lambda_inv));
            assert!(fu.data.relative_jacobian_compact(&model, &chain, &mut jc));
            assert!(
                fu.data
                    .j_minv_jt_compact(&model, &chain, &jc, &mut lambda_inv)
            );
            let c = fu.contacts[1];
            std::hint::black_box(fu.data.relative_twist(&model, base, c));
            std::hint::black_box(fu.data.relative_pose(&model, base, c));
            std::hint::black_box(fu.data.kinetic_energy());
            std::hint::black_box(fu.data.com());
        }
        let after = ALLOC.count();
        ALLOC.stop();
        assert_eq!(
            after - before,
            0,
            "{}: the per-cycle path allocated",
            path.display()
        );
    }
}
