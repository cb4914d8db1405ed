//! `chirond` — the Chiron control daemon. `chirond` (or `chirond run`) runs the loop;
//! `chirond check-config` validates a configuration file; `chirond replay FILE.mcap` replays a
//! recording through the RT loop (delegated to `chiron-replay`).

use chiron_daemon::config::DaemonConfig;
use chiron_ipc_types::{DEFAULT_PREFIX, PREFIX_ENV, ServiceNames};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// Chiron: real-time active-suspension control daemon for wheeled-legged robots.
#[derive(Debug, Parser)]
#[command(name = "chirond", version)]
struct Cli {
    /// Top-level configuration (YAML, shaped like XBot2's); omitted: built-in defaults.
    #[arg(long, short, global = true)]
    config: Option<PathBuf>,
    /// Override one field of the configuration: `--set watchdog.hal_lost_periods=50`
    /// (dotted key, YAML value; repeatable; applied over --config or the built-in defaults).
    /// A recorder given the file (`chiron-monitor --config`) does not see these: for a run
    /// to be replayed, write the values into the file.
    #[arg(long = "set", global = true, value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// iceoryx2 service prefix (also CHIRON_SERVICE_PREFIX).
    #[arg(long, global = true, env = PREFIX_ENV, default_value = DEFAULT_PREFIX)]
    service_prefix: String,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the daemon (the default).
    Run,
    /// Validate the configuration and the robot description, then exit.
    CheckConfig,
    /// Robot model tools.
    #[command(subcommand)]
    Model(ModelCmd),
    /// Benchmarks of the real-time computations.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Replay a chiron-monitor MCAP recording through this daemon's RT loop and compare
    /// every command with the recorded one byte for byte (runs chiron-replay, installed
    /// beside chirond; exit 0 identical, 1 divergence, 2 error or nothing comparable).
    Replay {
        /// The recording (`chiron-monitor --record FILE.mcap --config CHIROND.yaml`).
        file: PathBuf,
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Replay through this suspension file instead of the recorded controller, and write
        /// the new commands next to the recorded ones (CSV).
        #[arg(long = "override")]
        override_file: Option<PathBuf>,
        /// Where --override writes (default: FILE.override.csv).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
enum ModelCmd {
    /// Print M, h, g, the centre of mass and frame poses/Jacobians at a state, as JSON.
    Inspect {
        /// URDF file.
        #[arg(long)]
        urdf: PathBuf,
        /// State file (JSON: base_position, base_quaternion_xyzw, base_twist_local, joints).
        #[arg(long)]
        state: PathBuf,
        /// Frames to report (comma-separated).
        #[arg(long, value_delimiter = ',')]
        frames: Vec<String>,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCmd {
    /// One full model update (FK + 4 contact Jacobians + relative Jacobians + CRBA + RNEA + J̇q̇ + factorisation).
    Model(BenchArgs),
    /// One full control cycle (model update + 4 legs + contact estimate + attitude + command).
    Cycle(CycleArgs),
}

#[derive(Debug, clap::Args)]
struct CycleArgs {
    #[command(flatten)]
    common: BenchArgs,
    /// Time each stage of the cycle (model update, bias, attitude, leg kinematics, Λ,
    /// damping, leg wrench, contact estimate, command assembly) and print p50/p99 per stage.
    #[arg(long)]
    stages: bool,
    /// Sleep this long between two cycles (µs), as the daemon does between two states
    /// (2000 at 500 Hz), so the caches start as cold as in the real loop; 0: back to back.
    #[arg(long, default_value_t = 0)]
    pace_us: u64,
    /// Hold a CPU wake-up latency request of 0 µs (`/dev/cpu_dma_latency`) during the bench,
    /// as the daemon does with `watchdog.cpu_dma_latency_us: 0`: idle cores poll.
    #[arg(long)]
    latency_request: bool,
}

#[derive(Debug, clap::Args)]
struct BenchArgs {
    /// URDF file (default: the built-in robot).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Iterations.
    #[arg(long, default_value_t = 20_000)]
    iterations: usize,
    /// JSON output (keys n, p50_us, p99_us, max_us).
    #[arg(long)]
    json: bool,
}

fn bench_urdf(args: &BenchArgs) -> anyhow::Result<(PathBuf, Option<tempfile_path::TempUrdf>)> {
    match &args.urdf {
        Some(p) => Ok((p.clone(), None)),
        None => {
            let t = tempfile_path::TempUrdf::write(chiron_ipc_types::defaults::DEFAULT_URDF)?;
            Ok((t.path.clone(), Some(t)))
        }
    }
}

mod tempfile_path {
    //! The built-in URDF written to a temporary file for the benches that take a path.
    pub struct TempUrdf {
        pub path: std::path::PathBuf,
    }
    impl TempUrdf {
        pub fn write(text: &str) -> std::io::Result<Self> {
            let path =
                std::env::temp_dir().join(format!("chiron-bench-{}.urdf", std::process::id()));
            std::fs::write(&path, text)?;
            Ok(TempUrdf { path })
        }
    }
    impl Drop for TempUrdf {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// With `on`, a PM QoS request of 0 µs for the bench's duration; one that cannot be made is
/// said on stderr (the bench then measures cycles on cores that may sleep).
fn bench_latency_request(on: bool) -> Option<chiron_rt::cpu_latency::CpuLatencyRequest> {
    if !on {
        return None;
    }
    chiron_rt::cpu_latency::CpuLatencyRequest::hold(0)
        .map_err(|e| eprintln!("chirond bench: no CPU wake-up latency request ({e})"))
        .ok()
}

/// The robot's name for the bench output.
fn label(args: &BenchArgs, urdf: &std::path::Path) -> String {
    match args.urdf {
        Some(_) => urdf.display().to_string(),
        None => chiron_ipc_types::defaults::DEFAULT_URDF_ORIGIN.to_string(),
    }
}

fn print_bench(name: &str, urdf: &str, samples: &[f64], json: bool) {
    let s = chiron_model::summarize_us(samples);
    if json {
        println!(
            "{}",
            serde_json::json!({"n": s.n, "p50_us": s.p50_us, "p99_us": s.p99_us, "max_us": s.max_us})
        );
    } else {
        println!(
            "{name} on {}: n={} p50={:.2} µs p99={:.2} µs max={:.2} µs",
            urdf, s.n, s.p50_us, s.p99_us, s.max_us
        );
    }
}

/// The stage table of `chirond bench cycle --stages` (or one JSON object: stage name →
/// {p50_us, p99_us, max_us}).
fn print_stages(urdf: &str, s: &chiron_control::bench::StageSamples, json: bool) {
    use chiron_control::stage::Stage;
    let mut rows: Vec<(&str, &[f64])> = vec![("model update", &s.model)];
    for st in Stage::ALL {
        rows.push((st.name(), &s.stages[st.index()]));
    }
    rows.push(("whole cycle", &s.total));
    if json {
        let mut m = serde_json::Map::new();
        for (name, v) in &rows {
            let x = chiron_model::summarize_us(v);
            m.insert(
                name.to_string(),
                serde_json::json!({"p50_us": x.p50_us, "p99_us": x.p99_us, "max_us": x.max_us}),
            );
        }
        println!("{}", serde_json::Value::Object(m));
        return;
    }
    println!(
        "control cycle by stage on {urdf} (n={}, µs):",
        s.total.len()
    );
    println!("  {:<22} {:>8} {:>8} {:>8}", "stage", "p50", "p99", "max");
    for (name, v) in &rows {
        let x = chiron_model::summarize_us(v);
        println!(
            "  {:<22} {:>8.2} {:>8.2} {:>8.2}",
            name, x.p50_us, x.p99_us, x.max_us
        );
    }
}

fn main() -> ExitCode {
    chiron_rt::logging::init_logging();
    chiron_rt::exit::exit_code("chirond", run(Cli::parse()), 2)
}

fn load_config(path: &Option<PathBuf>, sets: &[String]) -> anyhow::Result<DaemonConfig> {
    Ok(DaemonConfig::load_with_overrides(path.as_deref(), sets)?)
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command.unwrap_or(Command::Run) {
        Command::Run => {
            let cfg = load_config(&cli.config, &cli.set)?;
            let names = ServiceNames::new(&cli.service_prefix);
            // Operators of other users (group chiron) reach the control service through this
            // socket; iceoryx2's own files are owner-only (see `operator`).
            let _socket = chiron_daemon::operator::OperatorSocket::from_env(&names)?;
            let summary = chiron_daemon::daemon::run(cfg, names)?;
            println!("{}", summary.to_json());
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay {
            file,
            json,
            override_file,
            out,
        } => {
            // The MCAP reader and the replay driver live in chiron-replay (tools/replay), so
            // the daemon binary carries no MCAP code; it runs the same RtLoop as this binary.
            use std::os::unix::process::CommandExt;
            let exe = std::env::current_exe()?.with_file_name("chiron-replay");
            let mut cmd = std::process::Command::new(&exe);
            cmd.arg(&file);
            if json {
                cmd.arg("--json");
            }
            if let Some(o) = override_file {
                cmd.arg("--override").arg(o);
            }
            if let Some(o) = out {
                cmd.arg("--out").arg(o);
            }
            let e = cmd.exec();
            anyhow::bail!("cannot run {}: {e}", exe.display());
        }
        Command::CheckConfig => {
            let cfg = load_config(&cli.config, &cli.set)?;
            let robot = chiron_daemon::robot::RobotDescription::load(&cfg)?;
            chiron_daemon::daemon::build_plugins(&cfg, &robot)?;
            println!(
                "{}: ok ({} joints, {} plugins)",
                cfg.source,
                robot.joints.len(),
                cfg.plugins.len()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Model(ModelCmd::Inspect {
            urdf,
            state,
            frames,
        }) => {
            let text = std::fs::read_to_string(&state)
                .map_err(|e| anyhow::anyhow!("{}: {e}", state.display()))?;
            let v = chiron_model::inspect_json(&urdf, &text, &frames)?;
            println!("{}", serde_json::to_string_pretty(&v)?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(BenchCmd::Model(args)) => {
            let (urdf, _tmp) = bench_urdf(&args)?;
            let model =
                chiron_model::Model::from_urdf_file(&urdf, &chiron_model::LoadOptions::default())?;
            let samples = chiron_model::bench_full_update(&model, args.iterations)?;
            print_bench(
                "full model update",
                &label(&args, &urdf),
                &samples,
                args.json,
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(BenchCmd::Cycle(CycleArgs {
            common: args,
            stages,
            pace_us,
            latency_request,
        })) => {
            let (urdf, _tmp) = bench_urdf(&args)?;
            let _latency = bench_latency_request(latency_request);
            let pace = std::time::Duration::from_micros(pace_us);
            if stages {
                let s =
                    chiron_control::bench::bench_cycle_stages_paced(&urdf, args.iterations, pace)?;
                print_stages(&label(&args, &urdf), &s, args.json);
            } else {
                let samples =
                    chiron_control::bench::bench_cycle_paced(&urdf, args.iterations, pace)?;
                print_bench(
                    "full control cycle",
                    &label(&args, &urdf),
                    &samples,
                    args.json,
                );
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
