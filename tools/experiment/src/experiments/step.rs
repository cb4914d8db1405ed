//! §4.1: the +10 cm Z reference step on the front-left leg with Tables 4.1–4.3, the robot
//! lifted (fixed base, Fig. 4.1) and on the ground (Fig. 4.2). One family: the ground
//! experiment runs the lifted responses again for its ground-vs-lifted claim.

use super::{ExperimentKind, Info, PlotResult, imp, run, scale};
use crate::analysis::{
    self, Ctx, Finding, Metric, Metrics, RunRecord, RunWindow, STEP_BAND, flag_of, num, put, settle,
};
use crate::experiment::{ReferenceStep, RunSpec, ScenarioDir, Stiffness};
use crate::{metrics, plot};
use std::path::Path;

/// The three stiffness sets, low to high, as configuration labels.
const LMH: [&str; 3] = ["low", "medium", "high"];

/// The step experiment, lifted or on the ground.
pub struct Step {
    /// The base fixed in the air (Fig. 4.1); else on the ground (Fig. 4.2).
    lifted: bool,
}

/// §4.1, Fig. 4.1: the step with the base fixed in the air.
pub static LIFTED: Step = Step { lifted: true };

/// §4.1, Fig. 4.2: the step on the ground (and the lifted runs again).
pub static GROUND: Step = Step { lifted: false };

/// `step-lifted`.
const LIFTED_INFO: Info = Info {
    name: "step-lifted",
    thesis: "§4.1, Fig. 4.1",
    description: "Fixed base, +10 cm Z reference step on the front-left leg, Tables 4.1-4.3",
};

/// `step-ground`.
const GROUND_INFO: Info = Info {
    name: "step-ground",
    thesis: "§4.1, Fig. 4.2",
    description: "On the ground, +10 cm Z reference step on the front-left leg, Tables 4.1-4.3 (and the lifted runs again, for the ground-vs-lifted comparison)",
};

/// One step run per stiffness set, lifted or on flat ground.
fn step_runs(lifted: bool, short: bool) -> Vec<RunSpec> {
    Stiffness::ALL
        .iter()
        .map(|&s| {
            let mut r = if lifted {
                run(s.as_str(), imp(s), "lifted", ScenarioDir::Experiments)
            } else {
                // flat ground is the simulator's own `config/scenarios/flat.yaml`
                run(s.as_str(), imp(s), "flat", ScenarioDir::Sim)
            };
            r.settle_s = scale(short, 3.0, 1.5);
            r.duration_s = scale(short, 6.0, 3.0);
            // In the air no ground carries the weight (§4.1, Fig. 4.1a).
            r.contact_estimate = !lifted;
            // §4.1: a Z reference change of about 10 cm on the front-left leg.
            r.step = Some(ReferenceStep {
                leg: 0,
                offset_m: [0.0, 0.0, 0.10],
                at_s: 0.5,
            });
            r
        })
        .collect()
}

/// Rise time, overshoot, 2 % settling, steady-state error of the stepped leg's z.
fn step_metrics(w: &RunWindow, m: &mut Metrics) {
    let rec = w.rec;
    let Some(step) = rec.spec.step.as_ref().filter(|_| !w.fell_early) else {
        return;
    };
    let leg = step.leg as usize;
    let d: Vec<_> = w
        .daemon
        .iter()
        .copied()
        .filter(|x| analysis::has_leg(x, leg))
        .collect();
    let t: Vec<f64> = d.iter().map(|x| x.time_s).collect();
    let z: Vec<f64> = d.iter().map(|x| x.z_actual[leg]).collect();
    let t_step = rec.t_ctrl_s + step.at_s;
    let before = d
        .iter()
        .rfind(|x| x.time_s < t_step)
        .map(|x| x.z_actual[leg]);
    let initial = before.or(z.first().copied());
    if let Some(initial) = initial
        && let Some(r) = metrics::step_response(
            &t,
            &z,
            t_step,
            initial,
            initial + step.offset_m[2],
            STEP_BAND,
        )
    {
        put(m, "rise_time_s", r.rise_time_s);
        put(m, "overshoot_pct", Some(r.overshoot_pct));
        put(m, "settling_time_s", r.settling_time_s);
        m.insert("settled".into(), Metric::Bool(r.settling_time_s.is_some()));
        put(m, "steady_error_m", Some(r.steady_error));
        put(m, "oscillation_decay_ratio", r.oscillation_decay_ratio);
    }
}

/// The stepped leg's z and its reference, relative to z at the step, of every run.
fn step_plot(name: &str, dir: &Path, records: &[RunRecord]) -> Vec<PlotResult> {
    let mut series: Vec<plot::Series> = Vec::new();
    for r in records {
        let d: Vec<_> = r
            .daemon
            .iter()
            .filter(|x| x.time_s >= r.t_ctrl_s && analysis::has_leg(x, 0))
            .collect();
        let t: Vec<f64> = d.iter().map(|x| x.time_s - r.t_ctrl_s).collect();
        let at = r.spec.step.map(|s| s.at_s).unwrap_or(0.0);
        let z0 = d
            .iter()
            .rev()
            .find(|x| x.time_s - r.t_ctrl_s < at)
            .or(d.first())
            .map(|x| x.z_actual[0])
            .unwrap_or(0.0);
        let z: Vec<f64> = d.iter().map(|x| x.z_actual[0] - z0).collect();
        let zr: Vec<f64> = d.iter().map(|x| x.z_reference[0] - z0).collect();
        series.push((r.spec.config.clone(), plot::decimate(&t, &z, 2000)));
        series.push((
            format!("{} reference", r.spec.config),
            plot::decimate(&t, &zr, 2000),
        ));
    }
    vec![plot::line_plot(
        &dir.join("step_response"),
        &format!("{name}: front-left leg Z step"),
        "time since controller start (s)",
        "z - z(step) (m, base frame)",
        &series,
    )]
}

/// §4.1's claims on the lifted responses.
fn lifted_findings(cx: &Ctx) -> Vec<Finding> {
    vec![
        cx.ordering(
            "§4.1, Fig. 4.1b: \"a higher gain on the position error results in a quicker settling time\" (2 % band settling time: high < medium < low)",
            &[("high", "medium"), ("medium", "low")],
            "settling_time_s",
            &settle,
        ),
        cx.ordering(
            "§4.1, A.2: a higher Z stiffness gives a quicker rise (10-90 % rise time: high < medium < low)",
            &[("high", "medium"), ("medium", "low")],
            "rise_time_s",
            &num("rise_time_s"),
        ),
        cx.outcome(
            "§4.1, Fig. 4.1b: \"the non-critical damping cause some oscillation before reaching the steady state\" (overshoot > 0 in every setting)",
            &LMH,
            "overshoot>0",
            &|m| num("overshoot_pct")(m).map(|o| o > 0.0),
        ),
    ]
}

/// §4.1's claims on the ground responses, and ground against lifted.
fn ground_findings(cx: &Ctx) -> Vec<Finding> {
    let mut out = vec![
        cx.ordering(
            "§4.1, Fig. 4.2b: \"a steady state error which increases when the set stiffness values get lower, as expected from the Eq. 3.6\" (high < medium < low)",
            &[("high", "medium"), ("medium", "low")],
            "steady_error_m",
            &num("steady_error_m"),
        ),
        cx.outcome(
            "§4.1, Fig. 4.2b: \"these tests demonstrate the stability of the complete system\" (every response settles into the 2 % band within the run, no fall, no safety trip)",
            &LMH,
            "settled",
            &|m| {
                Some(
                    flag_of(m, "settled")?
                        && !flag_of(m, "fell")?
                        && !flag_of(m, "tripped").unwrap_or(false),
                )
            },
        ),
    ];
    let pairs: Vec<(String, String)> = LMH
        .iter()
        .filter(|c| cx.has(&format!("lifted-{c}")))
        .map(|c| (format!("lifted-{c}"), c.to_string()))
        .collect();
    let pr: Vec<(&str, &str)> = pairs
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect();
    out.push(cx.ordering(
        "§4.1, Fig. 4.1b vs 4.2b: on the ground the base's inertia, which the per-leg controller neglects, makes the responses differ in the settling phase: \"the controller takes additional time to counteract these dynamics\" (read: each stiffness settles later on the ground than lifted; never settling counts as latest)",
        &pr,
        "settling_time_s",
        &settle,
    ));
    out
}

impl ExperimentKind for Step {
    fn info(&self) -> &Info {
        if self.lifted {
            &LIFTED_INFO
        } else {
            &GROUND_INFO
        }
    }

    fn runs(&self, short: bool) -> Vec<RunSpec> {
        let mut runs = step_runs(self.lifted, short);
        if !self.lifted {
            // §4.1 compares the two cases: the lifted responses, the reference of the
            // ground-vs-lifted claim, run here again (configs `lifted-<stiffness>`).
            runs.extend(step_runs(true, short).into_iter().map(|mut r| {
                r.config = format!("lifted-{}", r.config);
                r
            }));
        }
        runs
    }

    fn extra_metrics(&self, w: &RunWindow, m: &mut Metrics) {
        step_metrics(w, m);
    }

    fn findings(&self, cx: &Ctx) -> Vec<Finding> {
        if self.lifted {
            lifted_findings(cx)
        } else {
            ground_findings(cx)
        }
    }

    fn plots(&self, dir: &Path, records: &[RunRecord]) -> Vec<PlotResult> {
        step_plot(self.name(), dir, records)
    }
}
