//! `chirond` — the Chiron control daemon. `chirond` (or `chirond run`) runs the loop;
//! `chirond check-config` validates a configuration file.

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
}

fn main() -> ExitCode {
    chiron_hal::cli::init_logging();
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("chirond: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn load_config(path: &Option<PathBuf>) -> anyhow::Result<DaemonConfig> {
    Ok(match path {
        Some(p) => DaemonConfig::load(p)?,
        None => DaemonConfig::default(),
    })
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command.unwrap_or(Command::Run) {
        Command::Run => {
            let cfg = load_config(&cli.config)?;
            let summary = chiron_daemon::daemon::run(cfg, ServiceNames::new(&cli.service_prefix))?;
            println!("{}", summary.to_json());
            Ok(ExitCode::SUCCESS)
        }
        Command::CheckConfig => {
            let cfg = load_config(&cli.config)?;
            let robot = chiron_daemon::robot::RobotDescription::load(&cfg)?;
            chiron_daemon::daemon::build_plugins(&cfg, &robot)?;
            println!("{}: ok ({} joints, {} plugins)", cfg.source, robot.joints.len(), cfg.plugins.len());
            Ok(ExitCode::SUCCESS)
        }
    }
}
