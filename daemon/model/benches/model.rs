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

/// A synthetic wheeled-legged robot with `legs` legs of six revolute joints each (the
/// CENTAURO leg pattern), to see how the full update scales with the number of joints.
fn synthetic_urdf(legs: usize) -> String {
    let inertial = r#"<inertial><origin xyz="0 0.02 -0.05"/><mass value="2.0"/><inertia ixx="0.01" ixy="0.001" ixz="0" iyy="0.012" iyz="0.0005" izz="0.009"/></inertial>"#;
    let mut s = format!("<robot name=\"synthetic\"><link name=\"pelvis\">{inertial}</link>");
    for l in 0..legs {
        let mut parent = "pelvis".to_owned();
        for j in 0..6 {
            let child = format!("leg{l}_link{j}");
            let axis = ["0 0 1", "0 1 0", "0 1 0", "0 1 0", "0 0 1", "0 1 0"][j];
            let xyz = if j == 0 {
                format!(
                    "{} {} -0.05",
                    0.25 * (l as f64).cos(),
                    0.25 * (l as f64).sin()
                )
            } else {
                "0 0.02 -0.2".to_owned()
            };
            s += &format!(
                r#"<link name="{child}">{inertial}</link><joint name="leg{l}_j{j}" type="revolute"><parent link="{parent}"/><child link="{child}"/><origin xyz="{xyz}" rpy="0.1 0 0"/><axis xyz="{axis}"/><limit lower="-2" upper="2" effort="100" velocity="5"/></joint>"#
            );
            parent = child;
        }
        s += &format!(
            r#"<link name="contact_{l}"/><joint name="contact_joint_{l}" type="fixed"><parent link="{parent}"/><child link="contact_{l}"/><origin xyz="0 0 -0.124"/></joint>"#
        );
    }
    s + "</robot>"
}

fn bench_scaling(c: &mut Criterion) {
    for legs in [1usize, 2, 4, 8] {
        let model =
            Model::from_urdf_str(&synthetic_urdf(legs), "synthetic", &LoadOptions::default())
                .expect("synthetic URDF");
        let states: Vec<_> = (0..16).map(|k| random_state(&model, k)).collect();
        let mut fu = FullUpdate::new(&model);
        let mut k = 0usize;
        c.bench_function(
            &format!(
                "synthetic/full_update legs={legs} (nv={}, {} contacts)",
                model.nv(),
                fu.contacts.len()
            ),
            |b| {
                b.iter(|| {
                    let (q, v) = &states[k % states.len()];
                    k += 1;
                    fu.run(&model, q.as_slice(), v.as_slice()).expect("update");
                })
            },
        );
    }
}

fn benches(c: &mut Criterion) {
    bench_scaling(c);
    if let Some(p) = find_up("config/robots/centauro/centauro.urdf") {
        bench_robot(c, "chiron_centauro", p);
    }
    if let Some(p) = find_up("shared/reference/centauro/centauro.urdf") {
        bench_robot(c, "reference_centauro", p);
    }
}

criterion_group!(model, benches);
criterion_main!(model);
