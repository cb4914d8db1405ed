//! §4.2, Fig. 4.4–4.5: crossing the rough field (100 random boxes) on a velocity ramp to
//! 1 m/s, the rigid baseline against the impedance settings. The demo runs the same crossing
//! with low stiffness only.

use super::{ExperimentKind, Info, rigid_and, run, scale};
use crate::analysis::{self, Ctx, Evidence, Finding, Metrics, RunWindow, num};
use crate::experiment::{DriveRamp, OPERATOR_HEADING_GAIN, RunSpec, ScenarioDir, Stiffness};
use crate::stats::Verdict;

/// A crossing of the rough field with the rigid baseline and some stiffness sets.
pub struct Field {
    /// Name, thesis section, description.
    pub info: Info,
    /// The impedance settings run besides the rigid baseline.
    pub sets: &'static [Stiffness],
}

/// §4.2 with the rigid baseline and Tables 4.1–4.3.
pub static ROUGH_TERRAIN: Field = Field {
    info: Info {
        name: "rough-terrain",
        thesis: "§4.2, Fig. 4.4-4.5",
        description: "Rough-terrain crossing, velocity ramp to 1 m/s: rigid baseline, low/medium/high stiffness",
    },
    sets: &Stiffness::ALL,
};

/// The crossing of the rough field, the rigid baseline then one run per stiffness of `sets`.
fn field_runs(sets: &[Stiffness], short: bool) -> Vec<RunSpec> {
    rigid_and(sets)
        .into_iter()
        .map(|(c, ctrl)| {
            let mut r = run(c, ctrl, "rough", ScenarioDir::Sim);
            r.settle_s = scale(short, 3.0, 1.5);
            // §4.2: 10 m field starting 1 m ahead; ramp to the 1 m/s maximum; 35 s leaves time
            // for a crossing slowed by the terrain.
            r.duration_s = scale(short, 35.0, 5.0);
            r.heading_hold_gain = OPERATOR_HEADING_GAIN;
            r.drive = Some(DriveRamp {
                start_s: 0.5,
                ramp_s: scale(short, 3.0, 1.0),
                speed_m_s: 1.0,
                goal_x_m: scale(short, 11.5, 2.0),
            });
            r
        })
        .collect()
}

/// §4.2's claims on whichever of rigid, low, medium and high ran.
fn field_findings(cx: &Ctx) -> Vec<Finding> {
    let mut out = Vec::new();
    let all = cx.configs();
    out.push(cx.smallest(
        "§4.2, Fig. 4.5b: the roll-rate spread (box plot) \"reaches its minimum in the most compliant configuration\" (IQR of roll rate on the field: low smallest)",
        "low",
        &all,
        "roll_rate_iqr_rad_s",
        &num("roll_rate_iqr_rad_s"),
    ));
    let mut pairs = vec![("low", "rigid")];
    if cx.has("medium") && cx.has("high") {
        pairs = vec![("low", "medium"), ("medium", "high"), ("low", "rigid")];
    }
    out.push(cx.ordering(
        "§4.2, Fig. 4.5a: \"a trend towards reducing both the maximum and minimum roll angle values, as depicted by the decreased variability of the data points, excluding outliers\" (whisker span of roll: low < medium < high, and low < rigid)",
        &pairs,
        "roll_whisker_span_rad",
        &num("roll_whisker_span_rad"),
    ));
    if cx.has("high") {
        // The thesis's own numbers: 100th and 0th percentiles differ by 0.02 and 0.03 rad.
        let margin = 0.03;
        let a = cx.close(
            "high",
            "rigid",
            "roll_p100_rad",
            &num("roll_p100_rad"),
            margin,
        );
        let b = cx.close("high", "rigid", "roll_p0_rad", &num("roll_p0_rad"), margin);
        out.push(
            Finding::new(
                "§4.2, Fig. 4.5a: \"with high stiffness, the response in terms of roll angle remains similar to the scenario without the controller … the 100th and 0th percentiles … differ by only 0.02 radians and 0.03 radians\" (read: both percentiles of high within ±0.03 rad of rigid's)",
                Verdict::all(&[a.paired.verdict, b.paired.verdict]),
                a.paired.test.clone(),
                Evidence::Close(vec![a, b]),
            )
            .non_comparative(),
        );
    }
    let ctrl: Vec<&str> = all.iter().copied().filter(|c| *c != "rigid").collect();
    let pr: Vec<(&str, &str)> = ctrl.iter().map(|c| (*c, "rigid")).collect();
    out.push(cx.ordering(
        "§4.2, Fig. 4.5a: \"a centred distribution of roll angle deviations around zero in the scenario where the controller is active\" (|median roll| of every impedance setting smaller than rigid's)",
        &pr,
        "roll_abs_median_rad",
        &num("roll_abs_median_rad"),
    ));
    let mr: Vec<(&str, &str)> = ["medium", "high"]
        .iter()
        .copied()
        .filter(|c| cx.has(c))
        .map(|c| (c, "rigid"))
        .collect();
    if !mr.is_empty() {
        out.push(cx.ordering(
            "§4.2, Fig. 4.4: \"both the high and medium stiffness configurations show reduced instances of contact loss during terrain traversal compared to the non-compliant scenario\" (contact-loss events per second on the field)",
            &mr,
            "contact_losses_per_s",
            &num("contact_losses_per_s"),
        ));
    }
    out.push(cx.smallest(
        "§4.2, Fig. 4.4: the 500 N/m setting \"showcases the most substantial enhancement … maintaining continuous contact\" (low has the fewest contact-loss events per second of all settings)",
        "low",
        &all,
        "contact_losses_per_s",
        &num("contact_losses_per_s"),
    ));
    out.push(cx.ordering(
        "§4.2, Fig. 4.4: \"the rigid structure of the robot, coupled with its elevated weight, amplifies impact forces\" — the elevated magnitude of the vertical contact forces of rigid (blue) against low (orange) (peak vertical contact force on the field: low < rigid)",
        &[("low", "rigid")],
        "peak_fz_n",
        &num("peak_fz_n"),
    ));
    out
}

impl ExperimentKind for Field {
    fn info(&self) -> &Info {
        &self.info
    }

    fn runs(&self, short: bool) -> Vec<RunSpec> {
        field_runs(self.sets, short)
    }

    fn seeded(&self) -> bool {
        true
    }

    fn extra_metrics(&self, w: &RunWindow, m: &mut Metrics) {
        analysis::crossing_metrics(w, m);
    }

    fn findings(&self, cx: &Ctx) -> Vec<Finding> {
        field_findings(cx)
    }
}
