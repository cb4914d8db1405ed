//! The report folder of an experiment: `metrics.csv`, per-run CSVs (written by the runner),
//! plots (SVG + PNG), `summary.json` in the shape
//! `{"experiment", "seed", "runs": [{"config", "metrics"}], "findings": [{"claim", "agrees", "evidence"}]}`
//! (plus `complete`/`error`), and `summary.md` with the same content for people.

use crate::analysis::{self, Finding, Metrics, RunRecord};
use crate::experiment::Experiment;
use crate::metrics::BoxStats;
use crate::plot;
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Creates `dir` (and parents) and proves it writable by creating and removing a probe file;
/// the error names the folder and the reason.
pub fn prepare_out_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|e| anyhow::anyhow!("output folder {}: cannot create: {e}", dir.display()))?;
    let probe = dir.join(".chiron-write-probe");
    std::fs::write(&probe, b"probe")
        .map_err(|e| anyhow::anyhow!("output folder {}: not writable: {e}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// One run's line in the summary.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Configuration label.
    pub config: String,
    /// Controller description.
    pub controller: String,
    /// Scenario name.
    pub scenario: String,
    /// Metrics by name.
    pub metrics: Metrics,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct Report {
    /// Experiment name.
    pub experiment: String,
    /// Seed.
    pub seed: u64,
    /// Runs in order (only those that started).
    pub runs: Vec<RunSummary>,
    /// The thesis's findings with verdicts.
    pub findings: Vec<Finding>,
    /// Every run of the experiment finished.
    pub complete: bool,
    /// The error that cut the experiment short.
    pub error: Option<String>,
    /// Plot files written.
    pub plots: Vec<PathBuf>,
    /// Plots that could not be drawn, with the reason.
    pub plot_errors: Vec<String>,
    /// The report folder.
    pub dir: PathBuf,
}

impl Report {
    /// `summary.json`'s value.
    pub fn to_json(&self) -> serde_json::Value {
        let runs: Vec<serde_json::Value> = self
            .runs
            .iter()
            .map(|r| {
                let m: serde_json::Map<String, serde_json::Value> = r.metrics.iter().map(|(k, v)| (k.clone(), v.to_json())).collect();
                serde_json::json!({"config": r.config, "controller": r.controller, "scenario": r.scenario, "metrics": m})
            })
            .collect();
        let findings: Vec<serde_json::Value> =
            self.findings.iter().map(|f| serde_json::json!({"claim": f.claim, "agrees": f.agrees, "evidence": f.evidence})).collect();
        serde_json::json!({
            "experiment": self.experiment,
            "seed": self.seed,
            "complete": self.complete,
            "error": self.error,
            "runs": runs,
            "findings": findings,
        })
    }

    /// A run's metric as a number.
    pub fn metric(&self, config: &str, name: &str) -> Option<f64> {
        self.runs
            .iter()
            .find(|r| r.config == config)
            .and_then(|r| r.metrics.get(name))
            .map(|m| m.as_f64())
    }
}

fn io(path: &Path, e: std::io::Error) -> anyhow::Error {
    anyhow::anyhow!("{}: cannot write: {e}", path.display())
}

/// Computes metrics and findings from `records` and writes the report into `dir`. `error` is
/// the reason the experiment stopped early (the report is then marked incomplete).
pub fn write_report(
    dir: &Path,
    exp: &Experiment,
    seed: u64,
    records: &[RunRecord],
    error: Option<&str>,
) -> anyhow::Result<Report> {
    let runs: Vec<RunSummary> = records
        .iter()
        .map(|r| RunSummary {
            config: r.spec.config.clone(),
            controller: analysis::controller_label(&r.spec.controller),
            scenario: r.spec.scenario.clone(),
            metrics: analysis::run_metrics(exp.name, r),
        })
        .collect();
    let pairs: Vec<(String, Metrics)> = runs
        .iter()
        .map(|r| (r.config.clone(), r.metrics.clone()))
        .collect();
    let complete =
        error.is_none() && records.len() == exp.runs.len() && records.iter().all(|r| r.complete);
    let mut report = Report {
        experiment: exp.name.to_string(),
        seed,
        runs,
        findings: analysis::findings(exp.name, &pairs),
        complete,
        error: error
            .map(str::to_string)
            .or_else(|| (!complete).then(|| "not every run finished".to_string())),
        plots: Vec::new(),
        plot_errors: Vec::new(),
        dir: dir.to_path_buf(),
    };
    draw_plots(dir, exp, records, &mut report);

    // metrics.csv: one row per run, one column per metric name.
    let names: BTreeSet<&String> = report.runs.iter().flat_map(|r| r.metrics.keys()).collect();
    let mut csv = String::from("config");
    for n in &names {
        let _ = write!(csv, ",{n}");
    }
    csv.push('\n');
    for r in &report.runs {
        csv.push_str(&r.config);
        for n in &names {
            csv.push(',');
            if let Some(v) = r.metrics.get(*n) {
                csv.push_str(&v.to_json().to_string());
            }
        }
        csv.push('\n');
    }
    let p = dir.join("metrics.csv");
    std::fs::write(&p, csv).map_err(|e| io(&p, e))?;

    let p = dir.join("summary.json");
    let json = serde_json::to_string_pretty(&report.to_json())
        .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    std::fs::write(&p, json + "\n").map_err(|e| io(&p, e))?;
    let p = dir.join("summary.md");
    std::fs::write(&p, markdown(exp, &report, &names)).map_err(|e| io(&p, e))?;
    Ok(report)
}

fn markdown(exp: &Experiment, r: &Report, names: &BTreeSet<&String>) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Experiment `{}` ({})\n", exp.name, exp.thesis);
    let _ = writeln!(s, "{}\n", exp.description);
    let _ = writeln!(
        s,
        "Seed {}. Status: **{}**",
        r.seed,
        if r.complete { "complete" } else { "INCOMPLETE" }
    );
    if let Some(e) = &r.error {
        let _ = writeln!(
            s,
            "\n> The experiment stopped early: {}\n",
            e.lines().next().unwrap_or("")
        );
        let _ = writeln!(s, "```\n{e}\n```");
    }
    let _ = writeln!(
        s,
        "\n## Runs\n\n| config | controller | scenario |\n| --- | --- | --- |"
    );
    for run in &r.runs {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            run.config, run.controller, run.scenario
        );
    }
    let _ = writeln!(s, "\n## Metrics\n");
    let _ = write!(s, "| metric |");
    for run in &r.runs {
        let _ = write!(s, " {} |", run.config);
    }
    let _ = write!(s, "\n| --- |");
    for _ in &r.runs {
        let _ = write!(s, " --- |");
    }
    s.push('\n');
    for n in names {
        let _ = write!(s, "| {n} |");
        for run in &r.runs {
            let _ = write!(
                s,
                " {} |",
                run.metrics
                    .get(*n)
                    .map(|m| m.display())
                    .unwrap_or_else(|| "–".into())
            );
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "\n## Thesis findings\n\n| claim | agrees | evidence |\n| --- | --- | --- |"
    );
    for f in &r.findings {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            f.claim,
            if f.agrees { "yes" } else { "**no**" },
            f.evidence
        );
    }
    let _ = writeln!(s, "\n## Plots\n");
    for p in r
        .plots
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
    {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let _ = writeln!(s, "![{name}]({name})");
    }
    for e in &r.plot_errors {
        let _ = writeln!(s, "* plot not drawn: {e}");
    }
    s
}

fn draw_plots(dir: &Path, exp: &Experiment, records: &[RunRecord], report: &mut Report) {
    let mut out: Vec<Result<Vec<PathBuf>, String>> = Vec::new();
    let after = |r: &RunRecord| r.sim.after(r.t_ctrl_s);
    // Box plots cover what the metrics cover: up to a fall, the terrain crossing when driving.
    let window = |r: &RunRecord| {
        let mut a = r.sim.after(r.t_ctrl_s);
        // Up to a fall, like the metrics.
        if let Some(i) = crate::metrics::fall_index(&a.roll, &a.pitch, r.spec.fall_limit_rad) {
            a.truncate(i);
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
    let rel_t = |r: &RunRecord, t: &[f64]| t.iter().map(|x| x - r.t_ctrl_s).collect::<Vec<f64>>();
    match exp.name {
        "step-lifted" | "step-ground" => {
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
            out.push(plot::line_plot(
                &dir.join("step_response"),
                &format!("{}: front-left leg Z step", exp.name),
                "time since controller start (s)",
                "z - z(step) (m, base frame)",
                &series,
            ));
        }
        "rough-terrain" | "demo" | "moving-blocks" | "attitude-slopes" => {
            out.push(plot::box_plot(
                &dir.join("roll_box"),
                &format!("{}: roll angle", exp.name),
                "roll (rad)",
                &boxes(&|s| s.roll.clone()),
            ));
            out.push(plot::box_plot(
                &dir.join("roll_rate_box"),
                &format!("{}: roll rate", exp.name),
                "roll rate (rad/s)",
                &boxes(&|s| s.roll_rate.clone()),
            ));
            out.push(plot::box_plot(
                &dir.join("pitch_box"),
                &format!("{}: pitch angle", exp.name),
                "pitch (rad)",
                &boxes(&|s| s.pitch.clone()),
            ));
            // Fig. 4.4: vertical contact forces, first and second configuration (rigid vs low).
            for r in records.iter().take(2) {
                let a = after(r);
                let t = rel_t(r, &a.time_s);
                let series: Vec<plot::Series> = (0..4)
                    .map(|l| (format!("leg {}", l + 1), plot::decimate(&t, &a.fz[l], 3000)))
                    .collect();
                out.push(plot::line_plot(
                    &dir.join(format!("fz_{}", r.spec.config)),
                    &format!("{}: contact Fz ({})", exp.name, r.spec.config),
                    "time (s)",
                    "Fz (N)",
                    &series,
                ));
            }
        }
        "attitude-step" => {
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
                        series.push((
                            format!("leg {} ref", l + 1),
                            plot::decimate(
                                &t,
                                &d.iter().map(|x| x.z_reference[l]).collect::<Vec<_>>(),
                                1500,
                            ),
                        ));
                        series.push((
                            format!("leg {} actual", l + 1),
                            plot::decimate(
                                &t,
                                &d.iter().map(|x| x.z_actual[l]).collect::<Vec<_>>(),
                                1500,
                            ),
                        ));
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
        }
        _ => {}
    }
    for r in out {
        match r {
            Ok(p) => report.plots.extend(p),
            Err(e) => report.plot_errors.push(e),
        }
    }
}

/// Columns of the combined table of [`combined_markdown`]: (metric, header).
const COMBINED_COLUMNS: [(&str, &str); 14] = [
    ("fell", "fell"),
    ("time_to_fall_s", "fall at s"),
    ("roll_iqr_rad", "roll IQR rad"),
    ("roll_rate_iqr_rad_s", "roll-rate IQR rad/s"),
    ("pitch_iqr_rad", "pitch IQR rad"),
    ("contact_losses", "contact losses"),
    ("cross_time_s", "cross s"),
    ("rise_time_s", "rise s"),
    ("overshoot_pct", "overshoot %"),
    ("settling_time_s", "settling s"),
    ("steady_error_m", "steady error m"),
    ("z_track_rms_m", "z track RMS m"),
    ("peak_fz_n", "peak Fz N"),
    ("cycle_p99_us", "cycle p99 µs"),
];

/// One markdown document with the key metrics of every run of several experiments (one table
/// per experiment, only the columns it measured) and every finding with its verdict.
pub fn combined_markdown(reports: &[Report]) -> String {
    use std::fmt::Write;
    let mut md = String::from("# Chiron: the thesis's experiments, one run\n\n");
    let agreed: usize = reports
        .iter()
        .map(|r| r.findings.iter().filter(|f| f.agrees).count())
        .sum();
    let total: usize = reports.iter().map(|r| r.findings.len()).sum();
    let _ = writeln!(
        md,
        "{agreed} of {total} thesis findings reproduced; seed {}.\n",
        reports.first().map(|r| r.seed).unwrap_or(0)
    );
    for r in reports {
        let _ = writeln!(
            md,
            "## {}{}\n",
            r.experiment,
            if r.complete { "" } else { " (INCOMPLETE)" }
        );
        if let Some(e) = &r.error {
            let _ = writeln!(md, "Error: {}\n", e.lines().next().unwrap_or(""));
        }
        let cols: Vec<(&str, &str)> = COMBINED_COLUMNS
            .iter()
            .copied()
            .filter(|(k, _)| r.runs.iter().any(|run| run.metrics.contains_key(*k)))
            .collect();
        let _ = writeln!(
            md,
            "| config | {} |",
            cols.iter().map(|c| c.1).collect::<Vec<_>>().join(" | ")
        );
        let _ = writeln!(md, "|---|{}", "---|".repeat(cols.len()));
        for run in &r.runs {
            let cells: Vec<String> = cols
                .iter()
                .map(|(k, _)| match run.metrics.get(*k) {
                    Some(crate::analysis::Metric::Bool(b)) => {
                        (if *b { "yes" } else { "no" }).into()
                    }
                    Some(crate::analysis::Metric::Num(v)) => format!("{v:.4}"),
                    None => "–".into(),
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", run.config, cells.join(" | "));
        }
        md.push('\n');
        for f in &r.findings {
            let _ = writeln!(
                md,
                "- **{}** {} — {}",
                if f.agrees { "agrees" } else { "DISAGREES" },
                f.claim,
                f.evidence
            );
        }
        md.push('\n');
    }
    md
}
