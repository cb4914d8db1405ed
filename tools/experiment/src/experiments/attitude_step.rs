//! §5.4.1, Fig. 5.3–5.5: the attitude controller levelling the base after one side (roll),
//! then the front (pitch) drove onto a 0.125 m platform; K_p 0.8, ζ 0.7 and 1.0, Tables
//! 4.1–4.3.

use super::{ExperimentKind, Info, PlotResult, after, rel_t, run, scale, with_attitude};
use crate::analysis::{
    ATTITUDE_BAND, Ctx, Evidence, Finding, Metric, Metrics, RunRecord, RunWindow, flag_of, num,
    put, settle,
};
use crate::experiment::{RunSpec, ScenarioDir, Stiffness};
use crate::{metrics, plot};
use std::path::Path;

/// §5.4.1's platform steps.
pub struct AttitudeStep;

/// The overshoot of a response that settled without diverging; +∞ for one that did not
/// (it is less stable than any that settled), %.
fn settled_overshoot(m: &Metrics) -> Option<f64> {
    let settled = flag_of(m, "settled")?;
    let diverged = flag_of(m, "diverged").unwrap_or(false);
    if settled && !diverged {
        m.get("overshoot_pct").map(Metric::as_f64)
    } else {
        Some(f64::INFINITY)
    }
}

impl ExperimentKind for AttitudeStep {
    fn info(&self) -> &Info {
        &INFO
    }

    fn runs(&self, short: bool) -> Vec<RunSpec> {
        let mut runs = Vec::new();
        for (scenario, axis) in [("step_roll", "roll"), ("step_pitch", "pitch")] {
            for zeta in [0.7, 1.0] {
                for s in Stiffness::ALL {
                    let mut r = run(
                        format!("{}-zeta{zeta:.1}-{axis}", s.as_str()),
                        with_attitude(s, zeta),
                        scenario,
                        ScenarioDir::Sim,
                    );
                    r.settle_s = scale(short, 3.0, 1.5);
                    r.duration_s = scale(short, 15.0, 3.0);
                    r.attitude_on_at_s = Some(0.5);
                    runs.push(r);
                }
            }
        }
        runs
    }

    /// The regulation of the stepped axis after the attitude controller is switched on: 5 %
    /// settling, overshoot, whether it diverged.
    fn extra_metrics(&self, w: &RunWindow, m: &mut Metrics) {
        let (rec, sim) = (w.rec, &w.sim);
        let s = &rec.spec;
        let Some(on) = s.attitude_on_at_s.filter(|_| !w.fell_early) else {
            return;
        };
        let sig = if s.scenario.contains("roll") {
            &sim.roll
        } else {
            &sim.pitch
        };
        if let Some(r) = metrics::regulation(&sim.time_s, sig, rec.t_ctrl_s + on, ATTITUDE_BAND) {
            put(m, "initial_error_rad", Some(r.initial_error));
            put(m, "settling_time_s", r.settling_time_s);
            m.insert("settled".into(), Metric::Bool(r.settling_time_s.is_some()));
            put(m, "overshoot_pct", Some(r.overshoot_pct));
            put(m, "final_peak_rad", Some(r.final_peak));
            // A trip of the attitude limit (20°) during the regulation is the divergence the
            // safety layer stopped.
            let att_trip = w.trip.as_ref().is_some_and(|t| t.cause == "attitude_trip");
            m.insert(
                "diverged".into(),
                Metric::Bool(r.diverged || w.fall.is_some() || att_trip),
            );
        }
    }

    fn findings(&self, cx: &Ctx) -> Vec<Finding> {
        let mut out = Vec::new();
        for axis in ["roll", "pitch"] {
            let low = [format!("low-zeta0.7-{axis}"), format!("low-zeta1.0-{axis}")];
            let lr: Vec<&str> = low.iter().map(String::as_str).collect();
            out.push(cx.outcome(
                &format!("§5.4.1, Fig. 5.4: \"when the Cartesian Impedance Controller is set with low stiffness … the Attitude Controller tend to diverge, exhibiting increasing oscillations\" ({axis} step; diverged = growing oscillation, a fall or the 20° attitude trip; both dampings)"),
                &lr,
                "diverged",
                &|m| flag_of(m, "diverged"),
            ));
            let best = format!("high-zeta0.7-{axis}");
            let suffix = format!("-{axis}");
            let csr: Vec<&str> = cx
                .configs()
                .into_iter()
                .filter(|c| c.ends_with(&suffix))
                .collect();
            let mut f = cx.smallest(
                &format!("§5.4.1: \"the best results in terms of stability of the response are achieved through a higher stiffness setting … coupled with non-critical damping\" ({axis}; read: high ζ 0.7 settles into the 5 % band and has the least overshoot of all settings; a setting that does not settle or diverges ranks last)"),
                &best,
                &csr,
                "overshoot_pct (settled)",
                &settled_overshoot,
            );
            let settling = csr
                .iter()
                .map(|c| cx.measured(c, "settling_time_s", &settle))
                .collect();
            f.evidence = Evidence::WithValues(Box::new(f.evidence), settling);
            out.push(f);
            out.push(cx.ordering(
                &format!("§5.4.1, Fig. 5.5: with low stiffness the leg lags its z reference (higher errors between real and desired values); high stiffness tracks \"with minimal errors\" ({axis}, ζ 0.7: RMS z tracking error high < low)"),
                &[(best.as_str(), low[0].as_str())],
                "z_track_rms_m",
                &num("z_track_rms_m"),
            ));
        }
        out
    }

    fn plots(&self, dir: &Path, records: &[RunRecord]) -> Vec<PlotResult> {
        let mut out = Vec::new();
        for axis in ["roll", "pitch"] {
            let series: Vec<plot::Series> = records
                .iter()
                .filter(|r| r.spec.config.ends_with(axis))
                .map(|r| {
                    let a = after(r);
                    let y = if axis == "roll" { &a.roll } else { &a.pitch };
                    (
                        r.spec.config.clone(),
                        plot::decimate(&rel_t(r, &a.time_s), y, 2000),
                    )
                })
                .collect();
            out.push(plot::line_plot(
                &dir.join(format!("attitude_{axis}")),
                &format!("attitude step: {axis}"),
                "time (s)",
                &format!("{axis} (rad)"),
                &series,
            ));
        }
        // Fig. 5.5: leg z reference vs actual, low and high stiffness (ζ 0.7, roll).
        for cfg in ["low-zeta0.7-roll", "high-zeta0.7-roll"] {
            if let Some(r) = records.iter().find(|r| r.spec.config == cfg) {
                let d: Vec<_> = r.daemon.iter().filter(|x| x.time_s >= r.t_ctrl_s).collect();
                let t: Vec<f64> = d.iter().map(|x| x.time_s - r.t_ctrl_s).collect();
                let mut series = Vec::new();
                for l in 0..4 {
                    for (k, what) in ["ref", "actual"].into_iter().enumerate() {
                        let z: Vec<f64> = d
                            .iter()
                            .map(|x| [x.z_reference[l], x.z_actual[l]][k])
                            .collect();
                        series.push((
                            format!("leg {} {what}", l + 1),
                            plot::decimate(&t, &z, 1500),
                        ));
                    }
                }
                out.push(plot::line_plot(
                    &dir.join(format!("z_tracking_{cfg}")),
                    &format!("leg z reference vs actual ({cfg})"),
                    "time (s)",
                    "z (m, base frame)",
                    &series,
                ));
            }
        }
        out
    }
}

/// Name, thesis section, description (what the command line lists).
const INFO: Info = Info {
    name: "attitude-step",
    thesis: "§5.4.1, Fig. 5.3-5.5",
    description: "One side (roll), then the front (pitch) on a 0.125 m platform; K_p 0.8, zeta 0.7 and 1.0, Tables 4.1-4.3",
};
