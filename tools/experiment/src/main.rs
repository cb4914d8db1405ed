//! `chiron-experiment NAME [--seed N] [--seeds K] [--out DIR] [--list] [--short] [--real-time]
//! [--rt-fifo]`: runs one of the thesis's experiments (or `demo`) against `chiron-sim-hal` +
//! `chirond` and writes the report folder. `--seeds K` runs experiments with a random terrain
//! on seeds N, N+1, …, N+K-1 and reports medians, intervals and paired tests. `all` runs the
//! six experiments one after the other into `DIR/<name>` and writes `DIR/summary.md` with
//! every run group's key metrics, every finding and the safety trips.

use chiron_experiment::experiment;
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
    /// Seed of the random terrain parts (the first seed with --seeds).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of terrains (seeds --seed, --seed+1, …) for experiments with a random terrain;
    /// the others run once (their scenarios have no random part).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
    seeds: u64,
    /// Run chirond's RT thread SCHED_FIFO (priority 60, as deployed). Off by default: in
    /// lockstep the RT thread is busy for the whole run, and a busy FIFO thread triggers the
    /// kernel's RT throttling, which stalls every RT process on the machine.
    #[arg(long)]
    rt_fifo: bool,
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
        for n in experiment::names() {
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
            experiment::names().join(", ")
        )
    })?;
    if name == "all" {
        return run_all(&cli);
    }
    let exp = experiment::by_name(&name, cli.short).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown experiment '{name}'; known: {}, all",
            experiment::names().join(", ")
        )
    })?;
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments").join(dir_name(exp.name, &cli)));
    let (_, failed) = run_one(&cli, &exp, &out)?;
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `<name>-seed<N>` or `<name>-seeds<N>-<M>`.
fn dir_name(name: &str, cli: &Cli) -> String {
    if cli.seeds > 1 {
        format!("{name}-seeds{}-{}", cli.seed, cli.seed + cli.seeds - 1)
    } else {
        format!("{name}-seed{}", cli.seed)
    }
}

/// The six experiments in the thesis's order, each into `OUT/<name>`, then `OUT/summary.md`.
fn run_all(cli: &Cli) -> anyhow::Result<ExitCode> {
    let out = cli
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("experiments").join(dir_name("all", cli)));
    report::prepare_out_dir(&out)?;
    let mut reports = Vec::new();
    let mut failed = Vec::new();
    for name in experiment::names().into_iter().filter(|n| *n != "demo") {
        let exp = experiment::by_name(name, cli.short)
            .ok_or_else(|| anyhow::anyhow!("internal: {name} has no definition"))?;
        let (report, f) = run_one(cli, &exp, &out.join(name))?;
        if f {
            failed.push(name);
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
        rt_fifo: cli.rt_fifo,
        kill_daemon_at_s: match std::env::var("CHIRON_EXPERIMENT_KILL_DAEMON_AT") {
            Ok(v) => Some(
                v.parse::<f64>()
                    .map_err(|e| anyhow::anyhow!("CHIRON_EXPERIMENT_KILL_DAEMON_AT='{v}': {e}"))?,
            ),
            Err(_) => None,
        },
    };
    let seeds: Vec<u64> = (cli.seed..cli.seed + cli.seeds).collect();
    let run_seeds = chiron_experiment::seeds_for(exp.name, &seeds);
    // Every run of every seed, in the order they run.
    let all: Vec<&experiment::RunSpec> = run_seeds.iter().flat_map(|_| exp.runs.iter()).collect();
    let total: f64 = all.iter().map(|r| r.settle_s + r.duration_s).sum();
    let starts: Vec<f64> = all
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
            "{spinner} {msg:36} [{bar:40}] {pos}/{len} x0.1 s sim ({elapsed})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut last_run = usize::MAX;
    let (report, failure) =
        chiron_experiment::run_experiment(&setup, exp, out, &seeds, &mut |i, t| {
            let Some(r) = all.get(i) else { return };
            if i != last_run {
                bar.set_message(format!(
                    "{} seed {} ({}/{})",
                    r.config,
                    run_seeds[i / exp.runs.len()],
                    i + 1,
                    all.len()
                ));
                last_run = i;
            }
            bar.set_position(((starts[i] + t.min(r.settle_s + r.duration_s)) * 10.0) as u64);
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
    let show = |run: &report::RunSummary, k: &str| {
        run.stats
            .get(k)
            .map(|v| v.display())
            .unwrap_or_else(|| "n/a".into())
    };
    println!(
        "experiment {name} (seeds {:?}): {}",
        r.seeds,
        if r.complete { "complete" } else { "INCOMPLETE" }
    );
    for run in &r.runs {
        println!(
            "  {:22} n {}  roll IQR {}  roll-rate IQR {}  contact losses {}  cross time {}  fell {}  tripped {}  cycle p99 {} µs",
            run.config,
            run.per_seed.len(),
            show(run, "roll_iqr_rad"),
            show(run, "roll_rate_iqr_rad_s"),
            show(run, "contact_losses"),
            show(run, "cross_time_s"),
            show(run, "fell"),
            show(run, "tripped"),
            show(run, "cycle_p99_us"),
        );
        for (seed, t) in &run.trips {
            println!(
                "      trip: seed {seed} at HAL {:.3} s: {}",
                t.time_s, t.cause
            );
        }
    }
    for f in &r.findings {
        println!("  [{}] {} — {}", f.verdict.as_str(), f.claim, f.evidence);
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
