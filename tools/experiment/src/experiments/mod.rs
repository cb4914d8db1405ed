//! One module per experiment behind [`ExperimentKind`]: its runs, its own metrics, its
//! findings (the thesis's claims) and its plots together; [`REGISTRY`] is the one table of
//! them, from which the names, the command line's list and [`crate::experiment::by_name`]
//! come. What several experiments share (run builders, the terrain plots) is here.

mod attitude_slopes;
mod attitude_step;
mod demo;
mod lab_course;
mod moving_blocks;
mod rough_terrain;
mod step;

use crate::analysis::{self, Ctx, Finding, Metrics, RunRecord, RunWindow};
use crate::experiment::{
    AttitudeGains, Controller, FALL_LIMIT_RAD, RunSpec, ScenarioDir, Stiffness,
};
use crate::metrics::BoxStats;
use crate::plot;
use std::path::{Path, PathBuf};

/// A plot written (its files) or the reason it was not.
pub type PlotResult = Result<Vec<PathBuf>, String>;

/// What the command line and the report say of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Info {
    /// Name on the command line.
    pub name: &'static str,
    /// Thesis section and figures.
    pub thesis: &'static str,
    /// One-line description.
    pub description: &'static str,
}

/// What differs from one experiment to the next.
pub trait ExperimentKind: Sync {
    /// Its name, thesis section and description.
    fn info(&self) -> &Info;
    /// Name on the command line.
    fn name(&self) -> &'static str {
        self.info().name
    }
    /// The runs, in order, full length or shortened for tests (`short`).
    fn runs(&self, short: bool) -> Vec<RunSpec>;
    /// Whether the scenarios depend on the seed (a random terrain): only then do several
    /// seeds run.
    fn seeded(&self) -> bool {
        false
    }
    /// Metrics of this experiment's own beyond the common ones of
    /// [`analysis::run_metrics`]; metrics of the controller's response leave out a run that
    /// fell before its controller started ([`RunWindow::fell_early`]).
    fn extra_metrics(&self, _w: &RunWindow, _m: &mut Metrics) {}
    /// The thesis's claims, tested on the runs.
    fn findings(&self, cx: &Ctx) -> Vec<Finding>;
    /// The plots of one seed's runs (`records`, in run order) into `dir`; by default those
    /// of an experiment on a terrain ([`terrain_plots`]).
    fn plots(&self, dir: &Path, records: &[RunRecord]) -> Vec<PlotResult> {
        terrain_plots(self.name(), dir, records)
    }
}

/// Every experiment, in the thesis's order, then `demo`.
pub static REGISTRY: [&dyn ExperimentKind; 8] = [
    &step::LIFTED,
    &step::GROUND,
    &rough_terrain::ROUGH_TERRAIN,
    &moving_blocks::MovingBlocks,
    &attitude_step::AttitudeStep,
    &attitude_slopes::AttitudeSlopes,
    &lab_course::LabCourse,
    &demo::DEMO,
];

/// The experiment called `name`, `None` for an unknown name.
pub fn kind(name: &str) -> Option<&'static dyn ExperimentKind> {
    REGISTRY.iter().copied().find(|k| k.name() == name)
}

/// `full` for a full-length run, `short` for tests.
fn scale(short: bool, full: f64, s: f64) -> f64 {
    if short { s } else { full }
}

/// A run with the defaults: 3 s homing, 10 s controller, no drive, step or attitude switch.
fn run(
    config: impl Into<String>,
    controller: Controller,
    scenario: &str,
    dir: ScenarioDir,
) -> RunSpec {
    RunSpec {
        config: config.into(),
        controller,
        scenario: scenario.to_string(),
        scenario_dir: dir,
        settle_s: 3.0,
        duration_s: 10.0,
        drive: None,
        step: None,
        attitude_on_at_s: None,
        fall_limit_rad: FALL_LIMIT_RAD,
        contact_estimate: true,
        heading_hold_gain: 0.0,
    }
}

/// A run on the moving blocks or slopes (`config/experiments/scenarios`): homing for
/// [`crate::experiment::BLOCKS_SETTLE_S`], then the blocks start to move as the controller
/// starts, which runs for `duration_s` (s).
fn blocks_run(
    config: impl Into<String>,
    controller: Controller,
    scenario: &str,
    duration_s: f64,
) -> RunSpec {
    let mut r = run(config, controller, scenario, ScenarioDir::Experiments);
    r.settle_s = crate::experiment::BLOCKS_SETTLE_S;
    r.duration_s = duration_s;
    r
}

/// The Cartesian impedance with `stiffness`, attitude controller off.
const fn imp(stiffness: Stiffness) -> Controller {
    Controller::Impedance {
        stiffness,
        attitude: None,
    }
}

/// The Cartesian impedance with `stiffness` and the attitude controller with §5.4's gains
/// (K_p 0.8) and damping `zeta`.
const fn with_attitude(stiffness: Stiffness, zeta: f64) -> Controller {
    Controller::Impedance {
        stiffness,
        attitude: Some(AttitudeGains {
            kp: crate::experiment::ATTITUDE_KP,
            zeta,
        }),
    }
}

/// The rigid baseline, then the impedance controller with each of `sets`: (config, controller).
fn rigid_and(sets: &[Stiffness]) -> Vec<(String, Controller)> {
    let mut configs = vec![("rigid".to_string(), Controller::Rigid)];
    configs.extend(sets.iter().map(|&s| (s.as_str().to_string(), imp(s))));
    configs
}

/// Ground truth from the controller's start.
fn after(r: &RunRecord) -> crate::record::SimTrace {
    r.sim.after(r.t_ctrl_s)
}

/// Times relative to the controller's start, s.
fn rel_t(r: &RunRecord, t: &[f64]) -> Vec<f64> {
    t.iter().map(|x| x - r.t_ctrl_s).collect()
}

/// The box plots of roll, roll rate and pitch (Fig. 4.5) over what the metrics cover, and
/// the vertical contact forces of the first two configurations (Fig. 4.4: rigid vs low): the
/// plots of every experiment on a terrain.
pub fn terrain_plots(name: &str, dir: &Path, records: &[RunRecord]) -> Vec<PlotResult> {
    // Box plots cover what the metrics cover: up to a fall, the terrain crossing when driving.
    let window = |r: &RunRecord| {
        let mut a = r.sim.after(r.t_ctrl_s);
        // Up to a fall, like the metrics.
        if let Some(i) = crate::metrics::fall_index(&a.roll, &a.pitch, r.spec.fall_limit_rad) {
            a.truncate(i);
        }
        // … and up to the first safety trip.
        if let Some(t) = r.trips.iter().find(|t| t.time_s >= r.t_ctrl_s - 1e-9) {
            a.keep_until(t.time_s);
        }
        match &r.spec.drive {
            Some(dr) => a.select(|x| (analysis::TERRAIN_X_START_M..=dr.goal_x_m).contains(&x)),
            None => a,
        }
    };
    let boxes = |f: &dyn Fn(&crate::record::SimTrace) -> Vec<f64>| -> Vec<(String, BoxStats)> {
        records
            .iter()
            .filter_map(|r| BoxStats::of(&f(&window(r))).map(|b| (r.spec.config.clone(), b)))
            .collect()
    };
    let mut out = vec![
        plot::box_plot(
            &dir.join("roll_box"),
            &format!("{name}: roll angle"),
            "roll (rad)",
            &boxes(&|s| s.roll.clone()),
        ),
        plot::box_plot(
            &dir.join("roll_rate_box"),
            &format!("{name}: roll rate"),
            "roll rate (rad/s)",
            &boxes(&|s| s.roll_rate.clone()),
        ),
        plot::box_plot(
            &dir.join("pitch_box"),
            &format!("{name}: pitch angle"),
            "pitch (rad)",
            &boxes(&|s| s.pitch.clone()),
        ),
    ];
    // Fig. 4.4: vertical contact forces, first and second configuration (rigid vs low).
    for r in records.iter().take(2) {
        let a = after(r);
        let t = rel_t(r, &a.time_s);
        let series: Vec<plot::Series> = (0..4)
            .map(|l| (format!("leg {}", l + 1), plot::decimate(&t, &a.fz[l], 3000)))
            .collect();
        out.push(plot::line_plot(
            &dir.join(format!("fz_{}", r.spec.config)),
            &format!("{name}: contact Fz ({})", r.spec.config),
            "time (s)",
            "Fz (N)",
            &series,
        ));
    }
    out
}
