//! The report folder of an experiment: `metrics.csv` (one row per run and seed), per-run CSVs
//! (written by the runner), plots (SVG + PNG), `summary.json` in the shape
//! `{"experiment", "seed", "runs": [{"config", "metrics"}], "findings": [{"claim", "agrees", "evidence"}]}`
//! (plus `complete`/`error`; `seeds`; per run group `stats` = `{metric: {"n", "median",
//! "ci95"}}` (flags: `{"n", "k", "rate", "ci95"}`, Wilson), `per_seed` and `trips`; per
//! finding `verdict` and `test`), and `summary.md` with the same content for people. With
//! several seeds a group's `metrics` are the medians across seeds.

use crate::analysis::{
    self, Comparison, Evidence, Finding, Group, Metric, Metrics, Outcome, RunRecord, Values,
};
use crate::experiment::Experiment;
use crate::plot;
use crate::runner::TripEvent;
use crate::stats;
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

/// A metric across the seeds of a run group.
#[derive(Debug, Clone, PartialEq)]
pub enum Stat {
    /// A number: median and 95 % bootstrap interval of the median over `n` seeds.
    Num {
        /// Seeds measured.
        n: usize,
        /// Median across seeds.
        median: f64,
        /// 95 % bootstrap interval of the median.
        ci95: (f64, f64),
    },
    /// A flag: `k` of `n` seeds, with the 95 % Wilson interval of the rate.
    Rate {
        /// Seeds measured.
        n: usize,
        /// Seeds where the flag is set.
        k: usize,
        /// 95 % Wilson interval of k / n.
        ci95: (f64, f64),
    },
}

impl Stat {
    /// `{"n", "median", "ci95"}` or `{"n", "k", "rate", "ci95"}`.
    pub fn to_json(&self) -> serde_json::Value {
        match *self {
            Stat::Num { n, median, ci95 } => {
                serde_json::json!({"n": n, "median": median, "ci95": [ci95.0, ci95.1]})
            }
            Stat::Rate { n, k, ci95 } => serde_json::json!({
                "n": n, "k": k, "rate": k as f64 / n.max(1) as f64, "ci95": [ci95.0, ci95.1]
            }),
        }
    }

    /// Text for tables: `median [lo, hi]` or `k/n [lo, hi]`.
    pub fn display(&self) -> String {
        match *self {
            Stat::Num { n: 1, median, .. } => Metric::Num(median).display(),
            Stat::Num { median, ci95, .. } => format!(
                "{} [{}, {}]",
                Metric::Num(median).display(),
                Metric::Num(ci95.0).display(),
                Metric::Num(ci95.1).display()
            ),
            Stat::Rate { n: 1, k, .. } => (k == 1).to_string(),
            Stat::Rate { n, k, ci95 } => format!("{k}/{n} [{:.2}, {:.2}]", ci95.0, ci95.1),
        }
    }
}

/// Per-metric statistics of a group's runs across seeds.
pub fn group_stats(runs: &[(u64, Metrics)]) -> std::collections::BTreeMap<String, Stat> {
    let names: BTreeSet<&String> = runs.iter().flat_map(|(_, m)| m.keys()).collect();
    let mut out = std::collections::BTreeMap::new();
    for name in names {
        let vals: Vec<&Metric> = runs.iter().filter_map(|(_, m)| m.get(name)).collect();
        if vals.iter().all(|v| matches!(v, Metric::Bool(_))) {
            let k = vals.iter().filter(|v| v.as_f64() != 0.0).count();
            if let Some(ci95) = stats::wilson(k, vals.len()) {
                out.insert(
                    name.clone(),
                    Stat::Rate {
                        n: vals.len(),
                        k,
                        ci95,
                    },
                );
            }
        } else {
            let v: Vec<f64> = vals.iter().map(|m| m.as_f64()).collect();
            if let (Some(median), Some(ci95)) = (stats::median(&v), stats::bootstrap_median_ci(&v))
            {
                out.insert(
                    name.clone(),
                    Stat::Num {
                        n: v.len(),
                        median,
                        ci95,
                    },
                );
            }
        }
    }
    out
}

/// One run group (a configuration, over its seeds) in the summary.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Configuration label.
    pub config: String,
    /// Controller description.
    pub controller: String,
    /// Scenario name.
    pub scenario: String,
    /// Metrics by name: the run's own with one seed, the medians across seeds (flags: set in
    /// most seeds) with several.
    pub metrics: Metrics,
    /// Every seed's metrics, in seed order.
    pub per_seed: Vec<(u64, Metrics)>,
    /// Statistics across seeds per metric.
    pub stats: std::collections::BTreeMap<String, Stat>,
    /// Fault holds of every seed's run: (seed, hold).
    pub trips: Vec<(u64, TripEvent)>,
    /// Simulation time at which the controller starts (the end of homing), s.
    pub settle_s: f64,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct Report {
    /// Experiment name.
    pub experiment: String,
    /// First seed.
    pub seed: u64,
    /// Every seed run (one for an experiment whose scenarios have no random part).
    pub seeds: Vec<u64>,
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
                let st: serde_json::Map<String, serde_json::Value> = r.stats.iter().map(|(k, v)| (k.clone(), v.to_json())).collect();
                let per_seed: Vec<serde_json::Value> = r.per_seed.iter().map(|(seed, m)| {
                    let m: serde_json::Map<String, serde_json::Value> = m.iter().map(|(k, v)| (k.clone(), v.to_json())).collect();
                    serde_json::json!({"seed": seed, "metrics": m})
                }).collect();
                let trips: Vec<serde_json::Value> = r.trips.iter().map(|(seed, t)| serde_json::json!({
                    "seed": seed, "time_s": t.time_s, "cause": t.cause, "hold_entries": t.hold_entries
                })).collect();
                serde_json::json!({"config": r.config, "controller": r.controller, "scenario": r.scenario, "metrics": m,
                    "n": r.per_seed.len(), "stats": st, "per_seed": per_seed, "trips": trips})
            })
            .collect();
        let findings: Vec<serde_json::Value> = self
            .findings
            .iter()
            .map(|f| serde_json::json!({"claim": f.claim, "agrees": f.agrees, "verdict": f.verdict.as_str(),
                "test": f.test, "comparative": f.comparative, "extra": f.extra, "evidence": f.evidence.to_string()}))
            .collect();
        serde_json::json!({
            "experiment": self.experiment,
            "seed": self.seed,
            "seeds": self.seeds,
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

/// Computes metrics and findings from `records` (every seed's runs) and writes the report
/// into `dir`. `error` is the reason the experiment stopped early (the report is then marked
/// incomplete).
pub fn write_report(
    dir: &Path,
    exp: &Experiment,
    seeds: &[u64],
    records: &[RunRecord],
    error: Option<&str>,
) -> anyhow::Result<Report> {
    // Groups in the experiment's run order, each with its seeds in order.
    let mut runs: Vec<RunSummary> = Vec::new();
    for spec in &exp.runs {
        let recs: Vec<&RunRecord> = records
            .iter()
            .filter(|r| r.spec.config == spec.config)
            .collect();
        if recs.is_empty() {
            continue;
        }
        let per_seed: Vec<(u64, Metrics)> = recs
            .iter()
            .map(|r| (r.seed, analysis::run_metrics(exp.name, r)))
            .collect();
        let stats = group_stats(&per_seed);
        let metrics: Metrics = if per_seed.len() == 1 {
            per_seed[0].1.clone()
        } else {
            stats
                .iter()
                .map(|(k, v)| {
                    let m = match *v {
                        Stat::Num { median, .. } => Metric::Num(median),
                        Stat::Rate { n, k, .. } => Metric::Bool(2 * k > n),
                    };
                    (k.clone(), m)
                })
                .collect()
        };
        runs.push(RunSummary {
            config: spec.config.clone(),
            controller: analysis::controller_label(&spec.controller),
            scenario: spec.scenario.clone(),
            metrics,
            trips: recs
                .iter()
                .flat_map(|r| r.trips.iter().map(|t| (r.seed, t.clone())))
                .collect(),
            per_seed,
            stats,
            settle_s: spec.settle_s,
        });
    }
    let groups: Vec<Group> = runs
        .iter()
        .map(|r| Group {
            config: r.config.clone(),
            runs: r.per_seed.clone(),
        })
        .collect();
    let expected = exp.runs.len() * seeds.len().max(1);
    let complete =
        error.is_none() && records.len() == expected && records.iter().all(|r| r.complete);
    let mut report = Report {
        experiment: exp.name.to_string(),
        seed: seeds.first().copied().unwrap_or(0),
        seeds: seeds.to_vec(),
        runs,
        findings: analysis::findings(exp.name, &groups),
        complete,
        error: error
            .map(str::to_string)
            .or_else(|| (!complete).then(|| "not every run finished".to_string())),
        plots: Vec::new(),
        plot_errors: Vec::new(),
        dir: dir.to_path_buf(),
    };
    // Time series and distributions of the first seed; spread across seeds when several.
    let first: Vec<RunRecord> = records
        .iter()
        .filter(|r| r.seed == report.seed)
        .cloned()
        .collect();
    draw_plots(dir, exp, &first, &mut report);
    if seeds.len() > 1 {
        draw_seed_plots(dir, exp, &mut report);
    }

    // metrics.csv: one row per run and seed, one column per metric name.
    let names: BTreeSet<String> = report
        .runs
        .iter()
        .flat_map(|r| r.per_seed.iter().flat_map(|(_, m)| m.keys().cloned()))
        .collect();
    let mut csv = String::from("config,seed");
    for n in &names {
        let _ = write!(csv, ",{n}");
    }
    csv.push('\n');
    for r in &report.runs {
        for (seed, m) in &r.per_seed {
            let _ = write!(csv, "{},{seed}", r.config);
            for n in &names {
                csv.push(',');
                if let Some(v) = m.get(n) {
                    csv.push_str(&v.to_json().to_string());
                }
            }
            csv.push('\n');
        }
    }
    let p = dir.join("metrics.csv");
    std::fs::write(&p, csv).map_err(|e| io(&p, e))?;

    let p = dir.join("summary.json");
    let json = serde_json::to_string_pretty(&report.to_json())
        .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    std::fs::write(&p, json + "\n").map_err(|e| io(&p, e))?;
    let p = dir.join("summary.md");
    let names: BTreeSet<&String> = names.iter().collect();
    std::fs::write(&p, markdown(exp, &report, &names)).map_err(|e| io(&p, e))?;
    Ok(report)
}

/// Metrics drawn across seeds (box per configuration, one point per seed).
const SEED_PLOT_METRICS: [(&str, &str); 5] = [
    ("roll_iqr_rad", "roll IQR (rad)"),
    ("roll_rate_iqr_rad_s", "roll-rate IQR (rad/s)"),
    ("contact_losses_per_s", "contact losses per s"),
    ("peak_fz_n", "peak vertical contact force (N)"),
    ("roll_abs_median_rad", "|median roll| (rad)"),
];

fn draw_seed_plots(dir: &Path, exp: &Experiment, report: &mut Report) {
    for (name, label) in SEED_PLOT_METRICS {
        let groups: Vec<(String, Vec<f64>)> = report
            .runs
            .iter()
            .map(|r| {
                (
                    r.config.clone(),
                    r.per_seed
                        .iter()
                        .filter_map(|(_, m)| m.get(name).map(Metric::as_f64))
                        .collect(),
                )
            })
            .collect();
        if groups.iter().all(|g| g.1.is_empty()) {
            continue;
        }
        match plot::seed_box_plot(
            &dir.join(format!("seeds_{name}")),
            &format!("{}: {label}, {} seeds", exp.name, report.seeds.len()),
            label,
            &groups,
        ) {
            Ok(p) => report.plots.extend(p),
            Err(e) => report.plot_errors.push(e),
        }
    }
}

fn markdown(exp: &Experiment, r: &Report, names: &BTreeSet<&String>) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Experiment `{}` ({})\n", exp.name, exp.thesis);
    let _ = writeln!(s, "{}\n", exp.description);
    let _ = writeln!(
        s,
        "{}. Status: **{}**",
        seeds_text(&r.experiment, &r.seeds),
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
                run.stats
                    .get(*n)
                    .map(|m| m.display())
                    .unwrap_or_else(|| "–".into())
            );
        }
        s.push('\n');
    }
    if r.seeds.len() > 1 {
        let _ = writeln!(
            s,
            "\nCells: median across seeds [95 % bootstrap interval of the median]; flags: seeds set / seeds [95 % Wilson interval]."
        );
    }
    let _ = writeln!(
        s,
        "\n## Thesis findings\n\n| claim | verdict | test | evidence |\n| --- | --- | --- | --- |"
    );
    for f in &r.findings {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            f.claim,
            verdict_md(f),
            f.test,
            f.evidence
        );
    }
    s.push_str(&trips_md(r));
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

/// "Seed 3" / "Seeds 1-10 (N = 10)" / the note that the scenario has no random part.
fn seeds_text(exp: &str, seeds: &[u64]) -> String {
    match seeds {
        [] => "No seed".into(),
        [s] if analysis::seeded_experiment(exp) => {
            format!("Seed {s} (one terrain: no comparative claim can reach 95 % confidence)")
        }
        [s] => format!("Seed {s} (the scenarios have no random part: one run per configuration)"),
        [a, .., b] => format!("Seeds {a}-{b} (N = {})", seeds.len()),
    }
}

fn verdict_md(f: &Finding) -> String {
    match f.verdict {
        stats::Verdict::Agrees => "agrees".into(),
        stats::Verdict::Disagrees => "**disagrees**".into(),
        stats::Verdict::NotDistinguishable => "not distinguishable".into(),
    }
}

/// The safety trips and falls of every group: findings of their own.
fn trips_md(r: &Report) -> String {
    let mut s = String::from(
        "\n## Safety trips and falls\n\nA trip is a fault hold of the daemon (from its status: cause, HAL time); the analysis of a run ends at its first trip. A fall is a tilt beyond the attitude limit (20°) or the base on the floor.\n\n| config | seeds | tripped | trips (seed: time after controller start, cause) | fell | stood after the trip |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for run in &r.runs {
        let rate = |k: &str| {
            run.stats
                .get(k)
                .map(|x| x.display())
                .unwrap_or_else(|| "–".into())
        };
        let list: Vec<String> = run
            .trips
            .iter()
            .map(|(seed, t)| format!("{seed}: {:.2} s {}", t.time_s - run.settle_s, t.cause))
            .collect();
        let stood = {
            let v: Vec<bool> = run
                .per_seed
                .iter()
                .filter_map(|(_, m)| m.get("fell_after_trip").map(|x| x.as_f64() == 0.0))
                .collect();
            if v.is_empty() {
                "–".to_string()
            } else {
                format!("{}/{}", v.iter().filter(|x| **x).count(), v.len())
            }
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            run.config,
            run.per_seed.len(),
            rate("tripped"),
            if list.is_empty() {
                "none".into()
            } else {
                list.join("; ")
            },
            rate("fell"),
            stood
        );
    }
    s
}

fn draw_plots(dir: &Path, exp: &Experiment, records: &[RunRecord], report: &mut Report) {
    let out = crate::experiments::kind(exp.name)
        .map(|k| k.plots(dir, records))
        .unwrap_or_default();
    for r in out {
        match r {
            Ok(p) => report.plots.extend(p),
            Err(e) => report.plot_errors.push(e),
        }
    }
}

/// Columns of the combined table of [`combined_markdown`]: (metric, header).
const COMBINED_COLUMNS: [(&str, &str); 15] = [
    ("fell", "fell"),
    ("tripped", "tripped"),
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

/// One markdown document with the key metrics of every run group of several experiments (one
/// table per experiment, only the columns it measured; medians and intervals across seeds),
/// every finding with its verdict and test, and the safety trips.
pub fn combined_markdown(reports: &[Report]) -> String {
    use std::fmt::Write;
    let mut md = String::from("# Chiron: the thesis's experiments\n\n");
    let count = |v: stats::Verdict| -> usize {
        reports
            .iter()
            .map(|r| {
                r.findings
                    .iter()
                    .filter(|f| f.verdict == v && !f.extra)
                    .count()
            })
            .sum()
    };
    let total: usize = reports
        .iter()
        .map(|r| r.findings.iter().filter(|f| !f.extra).count())
        .sum();
    let seeds = reports
        .iter()
        .find(|r| analysis::seeded_experiment(&r.experiment))
        .or(reports.first())
        .map(|r| seeds_text(&r.experiment, &r.seeds))
        .unwrap_or_default();
    let _ = writeln!(
        md,
        "Of {total} thesis findings: {} agree, {} disagree, {} not distinguishable (findings on extra runs not counted). {seeds} for the random rough field; the other scenarios have no random part and run once.\n",
        count(stats::Verdict::Agrees),
        count(stats::Verdict::Disagrees),
        count(stats::Verdict::NotDistinguishable)
    );
    for r in reports {
        let _ = writeln!(
            md,
            "## {}{}\n\n{}.\n",
            r.experiment,
            if r.complete { "" } else { " (INCOMPLETE)" },
            seeds_text(&r.experiment, &r.seeds)
        );
        if let Some(e) = &r.error {
            let _ = writeln!(md, "Error: {}\n", e.lines().next().unwrap_or(""));
        }
        let cols: Vec<(&str, &str)> = COMBINED_COLUMNS
            .iter()
            .copied()
            .filter(|(k, _)| r.runs.iter().any(|run| run.stats.contains_key(*k)))
            .collect();
        let _ = writeln!(
            md,
            "| config | n | {} |",
            cols.iter().map(|c| c.1).collect::<Vec<_>>().join(" | ")
        );
        let _ = writeln!(md, "|---|---|{}", "---|".repeat(cols.len()));
        for run in &r.runs {
            let cells: Vec<String> = cols
                .iter()
                .map(|(k, _)| {
                    run.stats
                        .get(*k)
                        .map(|s| s.display())
                        .unwrap_or_else(|| "–".into())
                })
                .collect();
            let _ = writeln!(
                md,
                "| {} | {} | {} |",
                run.config,
                run.per_seed.len(),
                cells.join(" | ")
            );
        }
        md.push('\n');
        for f in &r.findings {
            let _ = writeln!(
                md,
                "- **{}** {} — test: {} — {}",
                f.verdict.as_str(),
                f.claim,
                f.test,
                f.evidence
            );
        }
        md.push_str(&trips_md(r));
        md.push('\n');
    }
    md
}

/// A number as findings show it: "never" for +∞, else like [`Metric::display`].
fn fmt(v: f64) -> String {
    if v.is_infinite() {
        "never".into()
    } else {
        Metric::Num(v).display()
    }
}

/// "cfg name=v" for one seed, "cfg name median m [lo, hi] (n N[, k never])" for several.
impl std::fmt::Display for Values {
    fn fmt(&self, out: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (config, name) = (&self.config, &self.metric);
        let v: Vec<f64> = self.per_seed.iter().map(|x| x.1).collect();
        if v.is_empty() {
            return write!(out, "{config} {name}=n/a");
        }
        if v.len() == 1 {
            return write!(out, "{config} {name}={}", fmt(v[0]));
        }
        let never = v.iter().filter(|x| !x.is_finite()).count();
        let med =
            crate::metrics::quantile(&v.iter().map(|x| x.min(f64::MAX)).collect::<Vec<_>>(), 0.5);
        let ci = stats::bootstrap_median_ci(&v.iter().map(|x| x.min(1e300)).collect::<Vec<_>>());
        write!(
            out,
            "{config} {name} median {} [{}, {}] (n {}{})",
            med.map(fmt).unwrap_or_else(|| "n/a".into()),
            ci.map(|c| fmt(c.0)).unwrap_or_default(),
            ci.map(|c| fmt(c.1)).unwrap_or_default(),
            v.len(),
            if never > 0 {
                format!(", {never} never")
            } else {
                String::new()
            }
        )
    }
}

/// "median d [lo, hi]" of a paired difference.
fn diff_text(p: &stats::Paired) -> String {
    format!(
        "median {} [{}, {}]",
        p.median_diff.map(fmt).unwrap_or_else(|| "n/a".into()),
        p.diff_ci95.map(|c| fmt(c.0)).unwrap_or_default(),
        p.diff_ci95.map(|c| fmt(c.1)).unwrap_or_default(),
    )
}

/// "a < b: not measured", "a < b: verdict" (one run each) or the paired test's numbers.
impl std::fmt::Display for Comparison {
    fn fmt(&self, out: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (a, b, p) = (&self.a, &self.b, &self.paired);
        if p.n == 0 {
            write!(out, "{a} < {b}: not measured")
        } else if p.p.is_none() {
            write!(out, "{a} < {b}: {}", p.verdict.as_str())
        } else {
            write!(
                out,
                "{a} − {b} {}, sign-test p {:.3}: {}",
                diff_text(p),
                p.p.unwrap_or(1.0),
                p.verdict.as_str()
            )
        }
    }
}

/// "cfg event k/n (95 % Wilson [lo, hi])", "cfg event=true" for one run, or not measured.
impl std::fmt::Display for Outcome {
    fn fmt(&self, out: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (c, name, n) = (&self.config, &self.event, self.per_seed.len());
        let k = self.per_seed.iter().filter(|x| x.1).count();
        match stats::wilson(k, n) {
            Some((lo, hi)) if n > 1 => {
                write!(out, "{c} {name} {k}/{n} (95 % Wilson [{lo:.2}, {hi:.2}])")
            }
            Some(_) => write!(out, "{c} {name}={}", k == 1),
            None => write!(out, "{c} {name}=n/a (NOT MEASURED)"),
        }
    }
}

/// Joins the rendered items with `sep`.
fn joined<T: std::fmt::Display>(items: &[T], sep: &str) -> String {
    items
        .iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(sep)
}

/// The text of a finding's evidence in `summary.md`, `summary.json` and on the console.
impl std::fmt::Display for Evidence {
    fn fmt(&self, out: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Evidence::Ordering {
                values,
                comparisons,
            } => write!(
                out,
                "{}{}; {}",
                if comparisons.iter().all(|c| c.paired.n > 0) {
                    ""
                } else {
                    "NOT MEASURED (no data for part of this claim): "
                },
                joined(values, ", "),
                joined(comparisons, "; ")
            ),
            Evidence::Outcomes(o) => write!(out, "{}", joined(o, ", ")),
            Evidence::Close(c) => {
                let parts: Vec<String> = c
                    .iter()
                    .map(|c| {
                        format!(
                            "{}, {}; {} − {} {}",
                            c.a,
                            c.b,
                            c.a.config,
                            c.b.config,
                            diff_text(&c.paired)
                        )
                    })
                    .collect();
                write!(out, "{}", parts.join("; "))
            }
            Evidence::WithValues(base, more) => write!(out, "{base}; {}", joined(more, ", ")),
        }
    }
}
