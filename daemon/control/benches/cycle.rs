//! One full control cycle (model update + 4 legs + contact estimate + attitude + joint
//! impedance + omnisteering + torque assembly) on the project's robot and on the real
//! CENTAURO URDF. Prints p50/p99/max in µs from `bench_cycle` and runs criterion on it.

use std::path::PathBuf;

use chiron_control::bench::{
    bench_cycle, bench_cycle_vs_reference, builtin_homing, homing_configuration, percentile,
};
use chiron_control::config::SuspensionConfig;
use chiron_control::suspension::{CycleInput, SuspensionController};
use chiron_model::{Data, LoadOptions, Model};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{DVector, UnitQuaternion, Vector3};

fn urdfs() -> Vec<(&'static str, PathBuf)> {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mut out = vec![(
        "project",
        manifest.join("../../config/robots/centauro/centauro.urdf"),
    )];
    let mut dir = manifest.clone();
    loop {
        let cand = dir.join("shared/reference/centauro/centauro.urdf");
        if cand.is_file() {
            out.push(("centauro-real", cand));
            break;
        }
        if !dir.pop() {
            break;
        }
    }
    out
}

fn cycle_bench(c: &mut Criterion) {
    for (name, urdf) in urdfs() {
        // today's cycle against the same cycle on the reference (pre-issue-17) eigensolvers,
        // interleaved in this process
        match bench_cycle_vs_reference(&urdf, 20_000) {
            Ok((fast, slow)) => {
                let (f50, f99) = (percentile(&fast, 50.0), percentile(&fast, 99.0));
                let (s50, s99) = (percentile(&slow, 50.0), percentile(&slow, 99.0));
                println!(
                    "cycle vs reference solvers [{name}]: n={} fast p50={f50:.2} p99={f99:.2} µs, reference p50={s50:.2} p99={s99:.2} µs, ratio p50 {:.2}× p99 {:.2}×",
                    fast.len(),
                    s50 / f50,
                    s99 / f99
                );
            }
            Err(e) => println!("cycle vs reference solvers [{name}]: {e}"),
        }
        match bench_cycle(&urdf, 20_000) {
            Ok(us) => {
                let max = us.iter().cloned().fold(0.0, f64::max);
                println!(
                    "full cycle [{name}]: n={} p50={:.2} µs p99={:.2} µs max={:.2} µs (budget p99 < 50 µs; thesis 800 µs)",
                    us.len(),
                    percentile(&us, 50.0),
                    percentile(&us, 99.0),
                    max
                );
            }
            Err(e) => println!("full cycle [{name}]: {e}"),
        }
        let Ok(model) = Model::from_urdf_file(&urdf, &LoadOptions::default()) else {
            continue;
        };
        let Ok(cfg) = SuspensionConfig::builtin() else {
            continue;
        };
        let Ok(mut ctrl) = SuspensionController::new(&model, &cfg) else {
            continue;
        };
        ctrl.set_attitude_enabled(true);
        let mut data = Data::new(&model);
        let q = homing_configuration(&model, &builtin_homing());
        let v = DVector::from_element(model.nv(), 0.01);
        if data.update(&model, q.as_slice(), v.as_slice()).is_err()
            || ctrl.start(&model, &data, q.as_slice()).is_err()
        {
            continue;
        }
        let mut tau = vec![0.0; ctrl.n_actuated()];
        let input = CycleInput {
            q: q.as_slice(),
            v: v.as_slice(),
            imu_orientation: UnitQuaternion::from_euler_angles(0.01, -0.01, 0.0),
            imu_angular_velocity: Vector3::new(0.01, 0.0, 0.0),
        };
        c.bench_function(&format!("full_cycle/{name}"), |b| {
            b.iter(|| {
                data.update(&model, q.as_slice(), v.as_slice()).ok();
                ctrl.cycle(&model, &mut data, &input, &mut tau).ok();
            })
        });
        // breakdown: the model update alone, and the control law alone on an updated Data
        c.bench_function(&format!("model_update_only/{name}"), |b| {
            b.iter(|| data.update(&model, q.as_slice(), v.as_slice()).ok())
        });
        data.update(&model, q.as_slice(), v.as_slice()).ok();
        c.bench_function(&format!("control_only/{name}"), |b| {
            b.iter(|| ctrl.cycle(&model, &mut data, &input, &mut tau).is_ok())
        });
    }
}

criterion_group!(benches, cycle_bench);
criterion_main!(benches);
