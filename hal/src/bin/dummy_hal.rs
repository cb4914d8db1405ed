//! `chiron-dummy-hal`: a robot without physics (joints as inertia + friction, level IMU), for
//! system tests and for trying `chirond` without a simulator or hardware.

use chiron_hal::cli::{HalArgs, run_backend};
use chiron_hal::defaults::{DEFAULT_URDF, DEFAULT_URDF_ORIGIN};
use chiron_hal::dummy::{DummyConfig, DummyRobot};
use chiron_hal::robot::{joints_from_urdf_file, joints_from_urdf_str};
use chiron_rt::logging::init_logging;
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

/// Dummy HAL: joints from a URDF, each an inertia with friction under the drive law.
#[derive(Debug, Parser)]
#[command(name = "chiron-dummy-hal", version)]
struct Cli {
    /// Robot URDF (default: the built-in CENTAURO-like robot).
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Inertia of every joint, kg·m².
    #[arg(long, default_value_t = 0.1)]
    inertia: f64,
    /// Viscous friction of every joint, N·m·s/rad.
    #[arg(long, default_value_t = 1.0)]
    friction: f64,
    /// Fault injection: cycle numbers whose state sample carries a NaN joint position.
    #[arg(long, value_delimiter = ',')]
    nan_state_at: Vec<u64>,
    /// Constant IMU roll (a robot on a side slope), degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    imu_roll_deg: f64,
    #[command(flatten)]
    hal: HalArgs,
}

fn main() -> ExitCode {
    init_logging();
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("chiron-dummy-hal: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    if !(cli.inertia.is_finite() && cli.inertia > 0.0) {
        anyhow::bail!("--inertia must be > 0 kg·m², got {}", cli.inertia);
    }
    if !(cli.imu_roll_deg.is_finite() && cli.imu_roll_deg.abs() <= 90.0) {
        anyhow::bail!(
            "--imu-roll-deg must be within ±90, got {}",
            cli.imu_roll_deg
        );
    }
    if !(cli.friction.is_finite() && cli.friction >= 0.0) {
        anyhow::bail!("--friction must be >= 0 N·m·s/rad, got {}", cli.friction);
    }
    let joints = match &cli.urdf {
        Some(p) => joints_from_urdf_file(p)?,
        None => joints_from_urdf_str(DEFAULT_URDF, DEFAULT_URDF_ORIGIN)?,
    };
    let config = DummyConfig {
        inertia: cli.inertia,
        friction: cli.friction,
        substeps: 4,
        nan_state_cycles: cli.nan_state_at.clone(),
        imu_roll: cli.imu_roll_deg.to_radians(),
    };
    let mut robot = DummyRobot::new(joints, config);
    run_backend(&mut robot, &cli.hal)
}
