//! `chiron-sim-hal`: the MuJoCo-simulated robot as a Chiron HAL process.
//!
//! Publishes `RobotState` every control period (default 2 ms = 4 × 0.5 ms physics steps) and
//! applies the daemon's `JointCommand` through the joint drive law at every physics step; real
//! time or `--lockstep`. Prints the runtime's JSON summary on stdout at exit and a real-time
//! factor line on stderr.

use anyhow::Context;
use chiron_hal::cli::{HalArgs, main_with, run_backend};
use chiron_sim_hal::backend::SimRobot;
use chiron_sim_hal::config::SimConfig;
use chiron_sim_hal::find_repo_root;
use chiron_sim_hal::scenario::Scenario;
use chiron_sim_hal::sim::Simulation;
use chiron_sim_hal::telemetry::TelemetryWriter;
use clap::Parser;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// MuJoCo-simulated robot HAL.
#[derive(Debug, Parser)]
#[command(name = "chiron-sim-hal", version)]
struct Cli {
    /// Simulator config YAML (robot, wheels, IMU link, physics); default: built-in (CENTAURO).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Robot URDF (overrides the config's).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Robot YAML with motor_pd and q_init (overrides the config's).
    #[arg(long)]
    robot_yaml: Option<PathBuf>,
    /// Wheel joints in leg order 1..4 (overrides the config's).
    #[arg(long, value_delimiter = ',')]
    wheel_joints: Option<Vec<String>>,
    /// Scenario name: a file <name>.yaml in --scenarios-dir (flat, rough, moving_blocks,
    /// step_roll, step_pitch, ramp, push, ...).
    #[arg(long, default_value = "flat")]
    scenario: String,
    /// Folder of the scenario files (default: config/scenarios of the repository).
    #[arg(long)]
    scenarios_dir: Option<PathBuf>,
    /// Seed of the random terrain parts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write per-period CSV telemetry to this file.
    #[arg(long)]
    telemetry: Option<PathBuf>,
    /// Build the model, print its summary and exit (no ports opened).
    #[arg(long)]
    check: bool,
    #[command(flatten)]
    hal: HalArgs,
}

fn main() -> ExitCode {
    main_with(run)
}

/// The repository root: from the working directory, else from where this crate was built.
fn repo_root() -> Option<PathBuf> {
    std::env::current_dir()
        .ok()
        .and_then(|d| find_repo_root(&d))
        .or_else(|| find_repo_root(Path::new(env!("CARGO_MANIFEST_DIR"))))
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let root = repo_root();
    let mut cfg = match &cli.config {
        Some(p) => SimConfig::from_file(p)?,
        None => {
            let mut c = SimConfig::default();
            let root = root.as_deref().context(
                "cannot find the repository (config/scenarios) for the default robot; pass --urdf",
            )?;
            c.resolve_paths(root);
            c
        }
    };
    if let Some(u) = &cli.urdf {
        cfg.urdf = u.clone();
        if cli.robot_yaml.is_none() && cli.config.is_none() {
            cfg.robot_yaml = None;
        }
    }
    if let Some(y) = &cli.robot_yaml {
        cfg.robot_yaml = Some(y.clone());
    }
    if let Some(w) = &cli.wheel_joints {
        cfg.wheel_joints = w.clone();
    }
    let ratio = cli.hal.period / cfg.timestep_s;
    if !(ratio.is_finite() && ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-6) {
        anyhow::bail!(
            "--period {} s must be a whole multiple of the physics timestep {} s",
            cli.hal.period,
            cfg.timestep_s
        );
    }
    cfg.substeps = ratio.round() as u32;

    let scenarios_dir = match (&cli.scenarios_dir, &root) {
        (Some(d), _) => d.clone(),
        (None, Some(r)) => r.join("config").join("scenarios"),
        (None, None) => anyhow::bail!("cannot find config/scenarios; pass --scenarios-dir"),
    };
    let scenario = Scenario::load(&scenarios_dir, &cli.scenario)?;
    let sim = Simulation::new(&cfg, &scenario, cli.seed)?;
    eprintln!(
        "chiron-sim-hal: robot {} ({} joints, {:.1} kg), scenario '{}' seed {}, period {} s = {} x {} s, {}",
        cfg.urdf.display(),
        sim.joints().len(),
        sim.robot_mass(),
        cli.scenario,
        cli.seed,
        cli.hal.period,
        cfg.substeps,
        cfg.timestep_s,
        if cli.hal.lockstep {
            "lockstep"
        } else {
            "real time"
        }
    );
    if cli.check {
        return Ok(());
    }
    let telemetry = match &cli.telemetry {
        Some(p) => {
            let names: Vec<&str> = sim.joints().iter().map(|j| j.name()).collect();
            Some(TelemetryWriter::create(p, &names)?)
        }
        None => None,
    };
    let mut robot = SimRobot::new(sim, telemetry);
    robot.listen_for_disturbances(chiron_sim_hal::backend::DisturbanceInput::open(
        &chiron_ipc_types::ServiceNames::new(&cli.hal.service_prefix),
    )?);
    // HAL hold uses the gains of the simulated robot's own file unless --hold-gains says.
    let mut hal_args = cli.hal.clone();
    if hal_args.hold_gains.is_none() {
        hal_args.hold_gains = Some(match &cfg.robot_yaml {
            Some(p) => p.display().to_string(),
            None => "none".to_string(),
        });
    }
    let wall = Instant::now();
    let result = run_backend(&mut robot, &hal_args);
    let wall_s = wall.elapsed().as_secs_f64();
    robot.flush_telemetry()?;
    let sim_s = robot.sim().time();
    eprintln!(
        "chiron-sim-hal: simulated {sim_s:.3} s in {wall_s:.3} s wall: real-time factor {:.2}, {} physics steps",
        sim_s / wall_s.max(1e-9),
        robot.physics_steps()
    );
    result
}
