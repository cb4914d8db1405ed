//! §4.3, eq. 4.1, Fig. 4.6: sinusoidal blocks under the wheels (A 0.125 m) at the thesis's
//! 10 Hz, then 1 and 0.25 Hz, with every configuration.

use super::{ExperimentKind, Info, blocks_run, rigid_and, scale};
use crate::analysis::{Ctx, Finding, Metric, Metrics, flag_of};
use crate::experiment::{RunSpec, Stiffness};

/// §4.3's moving blocks.
pub struct MovingBlocks;

/// Instability on the moving blocks: a run that fell ranks below every run that stood (the
/// earlier the fall, the worse: 1000 − time to fall); one that stood ranks by its 95th
/// percentile tilt (rad, < π).
fn instability(m: &Metrics) -> Option<f64> {
    if flag_of(m, "fell")? {
        Some(1000.0 - m.get("time_to_fall_s").map(Metric::as_f64).unwrap_or(0.0))
    } else {
        m.get("tilt_p95_rad").map(Metric::as_f64)
    }
}

impl ExperimentKind for MovingBlocks {
    fn info(&self) -> &Info {
        &INFO
    }

    fn runs(&self, short: bool) -> Vec<RunSpec> {
        let mut runs = Vec::new();
        // §4.3 eq. 4.1: A = 0.125 m, 0..0.25 m; the thesis's 10 Hz, then lower frequencies.
        for (scenario, tag) in [
            ("blocks_10hz", "10hz"),
            ("blocks_1hz", "1hz"),
            ("blocks_0_25hz", "0.25hz"),
        ] {
            for (c, ctrl) in rigid_and(&Stiffness::ALL) {
                runs.push(blocks_run(
                    format!("{c}-{tag}"),
                    ctrl,
                    scenario,
                    scale(short, 20.0, 3.0),
                ));
            }
        }
        runs
    }

    fn findings(&self, cx: &Ctx) -> Vec<Finding> {
        let mut out = Vec::new();
        let lmh = ["low", "medium", "high"];
        out.push(cx.outcome(
            "§4.3: \"without any controller … the robot … fell and tumbled over\" (rigid falls on the 10 Hz blocks: tilt beyond 20° or base on the floor)",
            &["rigid-10hz"],
            "fell",
            &|m| flag_of(m, "fell"),
        ));
        let slow: Vec<String> = ["1hz", "0.25hz"]
            .iter()
            .flat_map(|tag| lmh.iter().map(move |c| format!("{c}-{tag}")))
            .filter(|c| cx.has(c))
            .collect();
        if !slow.is_empty() {
            let sr: Vec<&str> = slow.iter().map(String::as_str).collect();
            out.push(cx.outcome(
                "§4.3: \"testing the controller with different settings of Eq. 4.1 demonstrated that despite initial adaptability, the robot eventually diverged and fell as the disturbances persisted\" (read: every impedance setting falls or trips at 1 and 0.25 Hz)",
                &sr,
                "fell_or_tripped",
                &|m| Some(flag_of(m, "fell")? || flag_of(m, "tripped").unwrap_or(false)),
            ));
        }
        for tag in ["10hz", "1hz", "0.25hz"] {
            let low = format!("low-{tag}");
            let others: Vec<String> = ["rigid", "high"]
                .iter()
                .map(|c| format!("{c}-{tag}"))
                .collect();
            let pr: Vec<(&str, &str)> = others.iter().map(|o| (low.as_str(), o.as_str())).collect();
            let f = cx.ordering(
                &format!("§4.3 ({tag}): \"with the controller set to lower stiffness … the robot demonstrated better adaptability to the changing terrain compared to the other cases\"; high \"still exhibited a rigid response … lose stability\" (read: low is more stable than high and rigid: a fall ranks below standing, an earlier fall lower; standing runs by 95th-percentile tilt)"),
                &pr,
                "instability",
                &instability,
            );
            out.push(if tag == "10hz" { f } else { f.extra() });
        }
        out
    }
}

/// Name, thesis section, description (what the command line lists).
const INFO: Info = Info {
    name: "moving-blocks",
    thesis: "§4.3, eq. 4.1, Fig. 4.6",
    description: "Sinusoidal blocks under the wheels (A 0.125 m) at 10, 1 and 0.25 Hz, every configuration",
};
