//! `chiron-experiment NAME [--seed N] [--out DIR] [--list] [--short] [--real-time]`: runs one of
//! the thesis's experiments (or `demo`) against `chiron-sim-hal` + `chirond` and writes the
//! report folder. `all` runs the six experiments one after the other into `DIR/<name>` and
//! writes `DIR/summary.md` with every run's key metrics and every finding.

use chiron_experiment::experiment::{self, NAMES};
use chiron_experiment::{report, runner};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

/// Reproduce the thesis's simulated experiments with Chiron.
#[derive(Debug, Parser)]
#[command(name = "chiron-experiment", version)]
struct Cli {
    /// Experiment: step-lifted, step-ground, rough-terrain, moving-blocks, attitude-step,
    /// attitude-slopes, demo, or all (the six, one after the other).
    name: Option<String>,
    /// Seed of the random terrain parts.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Report folder (default: experiments/<name>-seed<N> under the working directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// List the experiments and exit.
    #[arg(long)]
    list: bool,
    /// Shortened runs (for tests and quick looks).
    #[arg(long)]
    short: bool,
    /// Run the simulator in real time instead of lockstep.
    #[arg(long)]
    real_time: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("chiron-experiment: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    if cli.list {
        for n in NAMES {
            let e = experiment::by_name(n, false)
                .ok_or_else(|| anyhow::anyhow!("internal: {n} has no definition"))?;
            println!(
                "{:16} {:24} {} run(s): {}",
                e.name,
                e.thesis,
                e.runs.len(),
                e.description
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let name = cli.name.clone().ok_or_else(|| {
        anyhow::anyhow!(
            "no experiment named; one of: {} (or --list)",
            NAMES.join(", ")
        )
    })?;
    if name == "all" {
        return run_all(&cli);
    }
    let exp = experiment::by_name(&name, cli.short).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown experiment '{name}'; known: {}, all",
            NAMES.join(", ")
        )
    })?;
    let out = cli.out.clone().unwrap_or_else(|| {
        PathBuf::from("experiments").join(format!("{}-seed{}", exp.name, cli.seed))
    });
    let (_, failed) = run_one(&cli, &exp, &out)?;
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// The six experiments in the thesis's order, each into `OUT/<name>`, then `OUT/summary.md`.
fn run_all(cli: &Cli) -> anyhow::Result<ExitCode> {
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments").join(format!("all-seed{}", cli.seed)));
    report::prepare_out_dir(&out)?;
    let mut reports = Vec::new();
    let mut failed = Vec::new();
    for name in NAMES.iter().filter(|n| **n != "demo") {
        let exp = experiment::by_name(name, cli.short)
            .ok_or_else(|| anyhow::anyhow!("internal: {name} has no definition"))?;
        let (report, f) = run_one(cli, &exp, &out.join(name))?;
        if f {
            failed.push(*name);
        }
        reports.push(report);
    }
    let path = out.join("summary.md");
    std::fs::write(&path, report::combined_markdown(&reports))
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))?;
    println!("all experiments: {}", path.display());
    if failed.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!(
            "chiron-experiment: incomplete: {} (their reports are marked so)",
            failed.join(", ")
        );
        Ok(ExitCode::from(1))
    }
}

/// Runs one experiment into `out`, prints its summary; `true` when it was cut short.
fn run_one(
    cli: &Cli,
    exp: &experiment::Experiment,
    out: &std::path::Path,
) -> anyhow::Result<(report::Report, bool)> {
    report::prepare_out_dir(out)?;
    let cwd = std::env::current_dir()?;
    let repo = runner::find_repo_root(&cwd)
        .or_else(|| runner::find_repo_root(std::path::Path::new(env!("CARGO_MANIFEST_DIR"))))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "cannot find the Chiron repository (a folder with config/scenarios) above {}",
                cwd.display()
            )
        })?;
    let setup = runner::Setup {
        chirond: runner::find_binary("chirond", "CHIROND", &repo)?,
        sim_hal: runner::find_binary("chiron-sim-hal", "CHIRON_SIM_HAL", &repo)?,
        repo,
        lockstep: !cli.real_time,
        seed: cli.seed,
        kill_daemon_at_s: match std::env::var("CHIRON_EXPERIMENT_KILL_DAEMON_AT") {
            Ok(v) => Some(
                v.parse::<f64>()
                    .map_err(|e| anyhow::anyhow!("CHIRON_EXPERIMENT_KILL_DAEMON_AT='{v}': {e}"))?,
            ),
            Err(_) => None,
        },
    };
    let total: f64 = exp.runs.iter().map(|r| r.settle_s + r.duration_s).sum();
    let starts: Vec<f64> = exp
        .runs
        .iter()
        .scan(0.0, |acc, r| {
            let s = *acc;
            *acc += r.settle_s + r.duration_s;
            Some(s)
        })
        .collect();
    let bar = ProgressBar::new((total * 10.0) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg:28} [{bar:40}] {pos}/{len} x0.1 s sim ({elapsed})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut last_run = usize::MAX;
    let (report, failure) = chiron_experiment::run_experiment(&setup, exp, out, &mut |i, t| {
        if i != last_run {
            bar.set_message(format!(
                "{} ({}/{})",
                exp.runs[i].config,
                i + 1,
                exp.runs.len()
            ));
            last_run = i;
        }
        bar.set_position(
            ((starts[i] + t.min(exp.runs[i].settle_s + exp.runs[i].duration_s)) * 10.0) as u64,
        );
    });
    bar.finish_and_clear();
    let report = report?;
    print_summary(&report, exp.name);
    if let Some(e) = &failure {
        eprintln!("chiron-experiment: error: {e:#}");
        eprintln!(
            "chiron-experiment: the partial report in {} is marked incomplete",
            out.display()
        );
    }
    Ok((report, failure.is_some()))
}

fn print_summary(r: &report::Report, name: &str) {
    let show = |v: Option<f64>, unit: &str| {
        v.map(|v| format!("{v:.4} {unit}"))
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "experiment {name} (seed {}): {}",
        r.seed,
        if r.complete { "complete" } else { "INCOMPLETE" }
    );
    for run in &r.runs {
        let m = |k: &str| r.metric(&run.config, k);
        println!(
            "  {:22} roll IQR {}  roll-rate IQR {}  contact losses {}  cross time {}  fell {}  cycle p99 {}",
            run.config,
            show(m("roll_iqr_rad"), "rad"),
            show(m("roll_rate_iqr_rad_s"), "rad/s"),
            m("contact_losses")
                .map(|v| format!("{v:.0}"))
                .unwrap_or_else(|| "n/a".into()),
            show(m("cross_time_s"), "s"),
            m("fell")
                .map(|v| (v != 0.0).to_string())
                .unwrap_or_else(|| "n/a".into()),
            show(m("cycle_p99_us"), "µs"),
        );
    }
    for f in &r.findings {
        println!(
            "  [{}] {} — {}",
            if f.agrees { "agrees" } else { "DISAGREES" },
            f.claim,
            f.evidence
        );
    }
    println!(
        "report: {}/summary.md, summary.json, metrics.csv",
        r.dir.display()
    );
    let svgs: Vec<String> = r
        .plots
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "svg"))
        .map(|p| p.display().to_string())
        .collect();
    println!("plots ({} SVG + PNG): {}", svgs.len(), svgs.join(", "));
    for e in &r.plot_errors {
        println!("plot not drawn: {e}");
    }
}
