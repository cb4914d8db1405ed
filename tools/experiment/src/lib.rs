//! `chiron-experiment`: the thesis's simulated experiments (chapters 4 and 5) run end to end
//! against `chiron-sim-hal` and `chirond` as real processes, with metrics, plots and a report
//! that says which of the thesis's findings this run reproduces.
//!
//! * [`experiment`]: the experiments and their runs, with the thesis's parameters.
//! * [`runner`]: starts the processes, drives the control service, records telemetry.
//! * [`metrics`]: quantiles, IQR, contact losses, step and regulation figures.
//! * [`analysis`]: a run's named metrics and the thesis's findings.
//! * [`report`], [`plot`]: the report folder.

#![deny(missing_docs)]

pub mod analysis;
pub mod experiment;
pub mod metrics;
pub mod plot;
pub mod record;
pub mod report;
pub mod runner;

use std::path::Path;

/// Runs every run of `exp` into sub-folders of `out` and writes the report there. When a run
/// fails (a process died, a request was refused) the report of what ran so far is written,
/// marked incomplete, and the error comes back alongside it. `progress(run_index, sim_time_s)`
/// is called while a run goes on.
pub fn run_experiment(
    setup: &runner::Setup,
    exp: &experiment::Experiment,
    out: &Path,
    progress: &mut dyn FnMut(usize, f64),
) -> (anyhow::Result<report::Report>, Option<anyhow::Error>) {
    let mut records = Vec::new();
    let mut failure: Option<anyhow::Error> = None;
    // Fail before starting anything when the simulator rejects a scenario.
    for spec in &exp.runs {
        if let Err(e) = runner::check_scenario(setup, spec) {
            failure = Some(e);
            break;
        }
    }
    if failure.is_none() {
        for (i, spec) in exp.runs.iter().enumerate() {
            let dir = out.join(&spec.config);
            if let Err(e) = std::fs::create_dir_all(&dir) {
                failure = Some(anyhow::anyhow!("{}: cannot create: {e}", dir.display()));
                break;
            }
            let (rec, err) = runner::run_one(setup, spec, &dir, &mut |t| progress(i, t));
            records.push(rec);
            if let Some(e) = err {
                failure = Some(anyhow::anyhow!(
                    "run '{}' ({}): {e}",
                    spec.config,
                    spec.scenario
                ));
                break;
            }
        }
    }
    let msg = failure.as_ref().map(|e| format!("{e:#}"));
    (
        report::write_report(out, exp, setup.seed, &records, msg.as_deref()),
        failure,
    )
}
