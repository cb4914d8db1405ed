//! `chiron-experiment`: the thesis's simulated experiments (chapters 4 to 6) run end to end
//! against `chiron-sim-hal` and `chirond` as real processes, with metrics, plots and a report
//! that says which of the thesis's findings this run reproduces.
//!
//! * [`experiment`]: what a run is (controller, scenario, drive, step), the thesis's parameters.
//! * [`experiments`]: one module per experiment (runs, own metrics, findings, plots) behind
//!   one trait, and the registry of them.
//! * [`runner`]: starts the processes, drives the control service, records telemetry.
//! * [`metrics`]: quantiles, IQR, contact losses, step and regulation figures.
//! * [`analysis`]: a run's named metrics (windows end at the first safety trip or fall) and
//!   the thesis's claims with their verdicts.
//! * [`stats`]: medians with bootstrap intervals, Wilson intervals, the paired sign test.
//! * [`report`], [`plot`]: the report folder.

#![deny(missing_docs)]

pub mod analysis;
pub mod experiment;
pub mod experiments;
pub mod metrics;
pub mod plot;
pub mod record;
pub mod report;
pub mod runner;
pub mod stats;

use std::path::Path;

/// The seeds experiment `exp` runs on for `seeds` requested: all of them when its scenario has
/// a random part (the rough field), else only the first (the lockstep simulation is
/// deterministic, so further seeds would repeat the same run).
pub fn seeds_for(exp: &str, seeds: &[u64]) -> Vec<u64> {
    if analysis::seeded_experiment(exp) {
        seeds.to_vec()
    } else {
        seeds.iter().take(1).copied().collect()
    }
}

/// The folder of one run: `out/<config>` with one seed, `out/seed<N>/<config>` with several.
pub fn run_dir(out: &Path, seeds: &[u64], seed: u64, config: &str) -> std::path::PathBuf {
    if seeds.len() > 1 {
        out.join(format!("seed{seed}")).join(config)
    } else {
        out.join(config)
    }
}

/// Runs every run of `exp` on every seed of [`seeds_for`] into sub-folders of `out` (see
/// [`run_dir`]) and writes the report there. When a run fails (a process died, a request was
/// refused) the report of what ran so far is written, marked incomplete, and the error comes
/// back alongside it. `progress(run_index, sim_time_s)` is called while a run goes on; runs
/// are numbered seed by seed (`seed_index * exp.runs.len() + run`).
pub fn run_experiment(
    setup: &runner::Setup,
    exp: &experiment::Experiment,
    out: &Path,
    seeds: &[u64],
    progress: &mut dyn FnMut(usize, f64),
) -> (anyhow::Result<report::Report>, Option<anyhow::Error>) {
    let seeds = seeds_for(exp.name, seeds);
    let mut records = Vec::new();
    let mut failure: Option<anyhow::Error> = None;
    // Fail before starting anything when the simulator rejects a scenario.
    for spec in &exp.runs {
        if let Err(e) = runner::check_scenario(setup, spec) {
            failure = Some(e);
            break;
        }
    }
    'seeds: for (k, &seed) in seeds.iter().enumerate() {
        if failure.is_some() {
            break;
        }
        let setup = runner::Setup {
            seed,
            ..setup.clone()
        };
        for (i, spec) in exp.runs.iter().enumerate() {
            let dir = run_dir(out, &seeds, seed, &spec.config);
            if let Err(e) = std::fs::create_dir_all(&dir) {
                failure = Some(anyhow::anyhow!("{}: cannot create: {e}", dir.display()));
                break 'seeds;
            }
            let idx = k * exp.runs.len() + i;
            let (rec, err) = runner::run_one(&setup, spec, &dir, &mut |t| progress(idx, t));
            records.push(rec);
            if let Some(e) = err {
                failure = Some(anyhow::anyhow!(
                    "run '{}' ({}, seed {seed}): {e}",
                    spec.config,
                    spec.scenario
                ));
                break 'seeds;
            }
        }
    }
    let msg = failure.as_ref().map(|e| format!("{e:#}"));
    (
        report::write_report(out, exp, &seeds, &records, msg.as_deref()),
        failure,
    )
}
