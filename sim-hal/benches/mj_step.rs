//! Bare physics cost: one control period (4 × 0.5 ms `mj_step` with the drive law at each) of
//! the CENTAURO-like robot standing under joint PD at homing, on flat and on rough terrain.
//! Real-time factor of the bare simulation = 2 ms / (time per period).

use chiron_sim_hal::config::SimConfig;
use chiron_sim_hal::find_repo_root;
use chiron_sim_hal::scenario::Scenario;
use chiron_sim_hal::sim::Simulation;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let root = find_repo_root(Path::new(env!("CARGO_MANIFEST_DIR"))).expect("repository root");
    let mut cfg = SimConfig::default();
    cfg.resolve_paths(&root);
    let dir = root.join("config").join("scenarios");
    for name in ["flat", "rough"] {
        let scenario = Scenario::load(&dir, name).expect("scenario");
        let mut sim = Simulation::new(&cfg, &scenario, 1).expect("model");
        let sp = if name == "rough" {
            // Roll forward into the boxes.
            sim.rolling_setpoints(4.0)
        } else {
            sim.homing_setpoints().to_vec()
        };
        // Settle first so the measurement sees steady contacts.
        for _ in 0..250 {
            sim.step_period(&sp);
        }
        c.bench_function(&format!("sim_period_4x_mj_step_{name}"), |b| {
            b.iter(|| {
                sim.step_period(black_box(&sp));
            })
        });
        c.bench_function(&format!("sim_measure_{name}"), |b| {
            b.iter(|| black_box(sim.measure()))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
