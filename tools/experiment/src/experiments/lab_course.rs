//! §6.1–6.3, Fig. 6.1, 6.4–6.6: the laboratory's two-lane course (bricks, then two drops)
//! at 0.5 m/s with rigid, low and low + attitude; §6.3's high + attitude at 0.25 m/s.

use super::{ExperimentKind, Info, imp, run, scale, with_attitude};
use crate::analysis::{self, Ctx, Finding, Metrics, RunWindow, flag_of, num, put};
use crate::experiment::{
    Controller, DriveRamp, LAB_ATTITUDE_SPEED_M_S, LAB_GOAL_X_M, LAB_SPEED_M_S,
    OPERATOR_HEADING_GAIN, RunSpec, ScenarioDir, Stiffness,
};

/// The configurations on the course with their top speed (m/s): rigid, low and low +
/// attitude at §6.1's speed; §6.3's Table 4.3 with the attitude controller, slower.
const CONFIGS: [(&str, Controller, f64); 4] = [
    ("rigid", Controller::Rigid, LAB_SPEED_M_S),
    ("low", imp(Stiffness::Low), LAB_SPEED_M_S),
    ("low-att", with_attitude(Stiffness::Low, 0.7), LAB_SPEED_M_S),
    (
        "high-att",
        with_attitude(Stiffness::High, 0.7),
        LAB_ATTITUDE_SPEED_M_S,
    ),
];

/// The lab course.
pub struct LabCourse;

impl ExperimentKind for LabCourse {
    fn info(&self) -> &Info {
        &INFO
    }

    fn runs(&self, short: bool) -> Vec<RunSpec> {
        CONFIGS
            .into_iter()
            .map(|(c, ctrl, v)| {
                let mut r = run(c, ctrl, "lab_course", ScenarioDir::Sim);
                r.settle_s = scale(short, 3.0, 1.5);
                // Ramp to the top speed (§6.2, Fig. 6.3), then the course at that speed,
                // with time to spare for a slowed crossing.
                let ramp = scale(short, 3.0, 1.0);
                r.duration_s = scale(short, 0.5 + ramp + 1.5 * LAB_GOAL_X_M / v, 5.0);
                r.heading_hold_gain = OPERATOR_HEADING_GAIN;
                r.drive = Some(DriveRamp {
                    start_s: 0.5,
                    ramp_s: ramp,
                    speed_m_s: v,
                    goal_x_m: scale(short, LAB_GOAL_X_M, 2.0),
                });
                r
            })
            .collect()
    }

    /// The crossing, and the contact losses that begin while the base is outside the jumps'
    /// stretch ([`analysis::lab_jump_window`]).
    fn extra_metrics(&self, w: &RunWindow, m: &mut Metrics) {
        analysis::crossing_metrics(w, m);
        let win = &w.win;
        if w.rec.spec.scenario != "lab_course" || win.is_empty() {
            return;
        }
        let (j0, j1) = analysis::lab_jump_window();
        let outside_jumps: usize = (0..4)
            .map(|leg| {
                analysis::leg_contact_losses(win, leg)
                    .iter()
                    .filter(|e| {
                        let i = win.time_s.iter().position(|&t| t >= e.start_s).unwrap_or(0);
                        !(j0..=j1).contains(&win.base_x[i])
                    })
                    .count()
            })
            .sum();
        put(
            m,
            "contact_losses_outside_jumps",
            Some(outside_jumps as f64),
        );
    }

    fn findings(&self, cx: &Ctx) -> Vec<Finding> {
        let mut out = Vec::new();
        out.push(cx.outcome(
            "§6.2, Fig. 6.5: \"the four legs remain always in contact with the ground, except for one spike on the rear right leg during the in-air phase of the jump following the brick section\" (low: no contact-loss event while the base is outside the jumps' stretch)",
            &["low"],
            "no loss outside the jumps",
            &|m| num("contact_losses_outside_jumps")(m).map(|v| v == 0.0),
        ));
        for (name, what) in [
            ("roll_iqr_rad", "roll"),
            ("roll_rate_iqr_rad_s", "roll rate"),
        ] {
            out.push(cx.ordering(
                &format!("§6.2, Fig. 6.4: \"the compliant behaviour facilitated by the lower stiffness setting effectively reduces oscillations about the base, obtaining results consistent with the simulation\" ({what} IQR on the course: low < rigid)"),
                &[("low", "rigid")],
                name,
                &num(name),
            ));
        }
        for (name, what) in [("roll_iqr_rad", "roll"), ("pitch_iqr_rad", "pitch")] {
            out.push(cx.ordering(
                &format!("§6.3, Fig. 6.6: \"the rotations of the base during the experiment remain limited thanks to the control action\" ({what} IQR on the course at 0.5 m/s, low stiffness: with the attitude controller < without)"),
                &[("low-att", "low")],
                name,
                &num(name),
            ));
        }
        out.push(cx.outcome(
            "§6.3: with Table 4.3 and the attitude controller (K_p 0.8, ζ 0.7) at a lower speed the robot crosses the course (reaches its end with no fall and no safety trip)",
            &["high-att"],
            "crossed",
            &|m| Some(flag_of(m, "crossed")? && !flag_of(m, "fell")? && !flag_of(m, "tripped")?),
        ));
        out
    }
}

/// Name, thesis section, description (what the command line lists).
const INFO: Info = Info {
    name: "lab-course",
    thesis: "§6.1-6.3, Fig. 6.1, 6.4-6.6",
    description: "The laboratory's two-lane course (dimensions chosen from §6.1's description) at 0.5 m/s: rigid, low, low + attitude; §6.3's high + attitude at 0.25 m/s",
};
