//! Criterion benchmark of the full model update (FK + CRBA + RNEA + LTDL + 4 contact
//! Jacobians + relative Jacobians + J̇q̇) on the project's robot and on the real CENTAURO
//! URDF, plus the pieces, and `J M⁻¹ Jᵀ` for one leg.

use std::path::PathBuf;

use chiron_model::{Data, FullUpdate, LoadOptions, Model, random_state};
use criterion::{Criterion, criterion_group, criterion_main};

fn find_up(rel: &str) -> Option<PathBuf> {
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let p = dir.join(rel);
        if p.exists() {
            return Some(p);
        }
        if !dir.pop() {
            return None;
        }
    }
}

fn bench_robot(c: &mut Criterion, label: &str, path: PathBuf) {
    let model =
        Model::from_urdf_file(&path, &LoadOptions::default()).expect("benchmark URDF loads");
    let states: Vec<_> = (0..16).map(|k| random_state(&model, k)).collect();
    let mut fu = FullUpdate::new(&model);
    let mut k = 0usize;
    c.bench_function(&format!("{label}/full_update (nv={})", model.nv()), |b| {
        b.iter(|| {
            let (q, v) = &states[k % states.len()];
            k += 1;
            fu.run(&model, q.as_slice(), v.as_slice()).expect("update");
        })
    });
    let mut data = Data::new(&model);
    c.bench_function(&format!("{label}/kinematics"), |b| {
        b.iter(|| {
            let (q, v) = &states[k % states.len()];
            k += 1;
            data.update_kinematics(&model, q.as_slice(), v.as_slice())
                .expect("fk");
        })
    });
    c.bench_function(&format!("{label}/dynamics (CRBA+RNEA+com)"), |b| {
        b.iter(|| data.update_dynamics(&model))
    });
    c.bench_function(&format!("{label}/ltdl"), |b| {
        b.iter(|| data.factorize(&model).expect("ltdl"))
    });
    if let Some(&contact) = fu.contacts.first() {
        let (q, v) = &states[0];
        data.update(&model, q.as_slice(), v.as_slice())
            .expect("update");
        let mut jac = Data::new_jacobian(&model);
        data.relative_jacobian(&model, model.base_frame(), contact, &mut jac);
        let mut out = nalgebra::Matrix6::zeros();
        c.bench_function(&format!("{label}/j_minv_jt (one leg)"), |b| {
            b.iter(|| data.j_minv_jt(&model, &jac, &mut out))
        });
    }
}

fn benches(c: &mut Criterion) {
    if let Some(p) = find_up("config/robots/centauro/centauro.urdf") {
        bench_robot(c, "chiron_centauro", p);
    }
    if let Some(p) = find_up("shared/reference/centauro/centauro.urdf") {
        bench_robot(c, "reference_centauro", p);
    }
}

criterion_group!(model, benches);
criterion_main!(model);
