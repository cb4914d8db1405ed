//! `chiron-dummy-hal`: a robot without physics (joints as inertia + friction, level IMU), for
//! system tests and for trying `chirond` without a simulator or hardware.

use chiron_hal::cli::{HalArgs, main_with, run_backend};
use chiron_hal::dummy::{DummyConfig, DummyRobot};
use chiron_hal::robot::joints_from_urdf;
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
    main_with(run)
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
    let joints = joints_from_urdf(cli.urdf.as_deref())?;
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
