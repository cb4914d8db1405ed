//! §5.4.2, Fig. 5.6: groups 1–4 (with and without the attitude controller) on §4.3's
//! 10 Hz blocks, groups 3–4 at 20 Hz; extra runs: groups 1–4 on 0.05 Hz slopes.

use super::{ExperimentKind, Info, blocks_run, imp, scale, with_attitude};
use crate::analysis::{Ctx, Finding, Metrics, flag_of, num};
use crate::experiment::{Controller, RunSpec, Stiffness};

/// Fig. 5.6's groups: low and medium stiffness without the attitude controller, medium and
/// high with it (K_p 0.8, ζ 0.7).
const GROUPS: [(&str, Controller); 4] = [
    ("group1-low", imp(Stiffness::Low)),
    ("group2-medium", imp(Stiffness::Medium)),
    ("group3-medium-att", with_attitude(Stiffness::Medium, 0.7)),
    ("group4-high-att", with_attitude(Stiffness::High, 0.7)),
];

/// §5.4.2's groups on the blocks and slopes.
pub struct AttitudeSlopes;

impl ExperimentKind for AttitudeSlopes {
    fn info(&self) -> &Info {
        &INFO
    }

    fn runs(&self, short: bool) -> Vec<RunSpec> {
        // §5.4.2: "the scenario described in Section 4.3 is replicated": the 10 Hz blocks of
        // eq. 4.1. Then groups 3 and 4 at a higher frequency (20 Hz, "additional
        // simulations with higher frequencies"), and, as extra runs the thesis does not
        // describe, all four groups on slow (0.05 Hz) slopes.
        let mut runs: Vec<RunSpec> = GROUPS
            .iter()
            .map(|(c, ctrl)| blocks_run(*c, *ctrl, "blocks_10hz", scale(short, 20.0, 3.0)))
            .collect();
        runs.extend(GROUPS[2..].iter().map(|(c, ctrl)| {
            blocks_run(
                format!("{c}-fast"),
                *ctrl,
                "blocks_20hz",
                scale(short, 10.0, 3.0),
            )
        }));
        runs.extend(GROUPS.iter().map(|(c, ctrl)| {
            blocks_run(
                format!("{c}-slow"),
                *ctrl,
                "slopes",
                scale(short, 40.0, 3.0),
            )
        }));
        runs
    }

    fn findings(&self, cx: &Ctx) -> Vec<Finding> {
        let mut out = Vec::new();
        let with = ["group3-medium-att", "group4-high-att"];
        let without = ["group1-low", "group2-medium"];
        for (suffix, extra) in [("", false), ("-slow", true)] {
            if !with.iter().all(|c| cx.has(&format!("{c}{suffix}"))) {
                continue;
            }
            for name in ["roll_iqr_rad", "pitch_iqr_rad"] {
                let w: Vec<String> = with.iter().map(|c| format!("{c}{suffix}")).collect();
                let o: Vec<String> = without.iter().map(|c| format!("{c}{suffix}")).collect();
                let pr: Vec<(&str, &str)> = w
                    .iter()
                    .flat_map(|a| o.iter().map(move |b| (a.as_str(), b.as_str())))
                    .collect();
                let f = cx.ordering(
                    &format!(
                        "§5.4.2, Fig. 5.6: \"a smaller variability of the Roll and Pitch angles compared to the cases without the Attitude Controller\" ({}; IQR, groups 3 and 4 each below groups 1 and 2){}",
                        if name.starts_with("roll") { "roll" } else { "pitch" },
                        if extra { ", on 0.05 Hz slopes" } else { ", on §4.3's 10 Hz blocks" }
                    ),
                    &pr,
                    if name.starts_with("roll") { "roll_iqr_rad" } else { "pitch_iqr_rad" },
                    &num(if name.starts_with("roll") { "roll_iqr_rad" } else { "pitch_iqr_rad" }),
                );
                out.push(if extra { f.extra() } else { f });
            }
        }
        // A trip is the safety layer stopping the controller, not the controller keeping
        // the robot up: standing means no fall and no trip.
        let stood = |m: &Metrics| Some(!flag_of(m, "fell")? && !flag_of(m, "tripped")?);
        out.push(cx.outcome(
            "§5.4.2: with the attitude controller the robot does not tumble on §4.3's scenario (groups 3 and 4: no fall and no safety trip)",
            &with,
            "stood",
            &stood,
        ));
        let fast: Vec<String> = with.iter().map(|c| format!("{c}-fast")).collect();
        if fast.iter().all(|c| cx.has(c)) {
            let fr: Vec<&str> = fast.iter().map(String::as_str).collect();
            out.push(cx.outcome(
                "§5.4.2: \"additional simulations with higher frequencies on Eq. 4.1 … the Attitude controller remains effective in preventing the robot from tumbling\" (20 Hz, groups 3 and 4: no fall and no safety trip)",
                &fr,
                "stood",
                &stood,
            ));
        }
        out
    }
}

/// Name, thesis section, description (what the command line lists).
const INFO: Info = Info {
    name: "attitude-slopes",
    thesis: "§5.4.2, Fig. 5.6",
    description: "Groups 1-4 of Fig. 5.6 on §4.3's 10 Hz blocks, groups 3-4 at 20 Hz; extra: groups 1-4 on 0.05 Hz slopes (K_p 0.8, zeta 0.7)",
};
