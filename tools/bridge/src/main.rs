//! `chiron-bridge`: Chiron's robot on the network — an rmw_zenoh-compatible ROS 2 node that
//! publishes joint states, IMU, per-leg contact forces and diagnostics, and (when the config
//! enables it) takes `cmd_vel` and a few JSON queryables into the daemon's control service.
//! `chiron-bridge router` runs a plain zenoh router for machines without `rmw_zenohd`.

use chiron_bridge::{Bridge, BridgeConfig};
use chiron_ipc_types::{DEFAULT_PREFIX, PREFIX_ENV};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use zenoh::Wait;

/// Chiron ↔ Zenoh / ROS 2 (rmw_zenoh) bridge.
#[derive(Debug, Parser)]
#[command(name = "chiron-bridge", version)]
struct Cli {
    /// Bridge configuration (YAML, see config/bridge/bridge.yaml); defaults apply without one.
    #[arg(long)]
    config: Option<PathBuf>,
    /// iceoryx2 service prefix of the daemon (also CHIRON_SERVICE_PREFIX).
    #[arg(long, env = PREFIX_ENV, default_value = DEFAULT_PREFIX)]
    service_prefix: String,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a zenoh router (the meeting point of rmw_zenoh sessions; `rmw_zenohd` does the same).
    Router {
        /// Endpoint to listen on.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        listen: Vec<String>,
    },
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    Ok(stop)
}

fn router(listen: &[String]) -> anyhow::Result<()> {
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"router\"")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    zc.insert_json5("listen/endpoints", &serde_json::to_string(listen)?)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    zc.insert_json5("scouting/multicast/enabled", "false")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let stop = stop_flag()?;
    let session = zenoh::open(zc)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot start the zenoh router on {listen:?}: {e}"))?;
    println!(
        "{}",
        serde_json::json!({"event": "router_ready", "zid": session.zid().to_string(), "listen": listen})
    );
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let _ = session.close().wait();
    Ok(())
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    if let Some(Cmd::Router { listen }) = &cli.command {
        return router(listen);
    }
    let cfg = match &cli.config {
        Some(p) => BridgeConfig::load(p).map_err(|e| anyhow::anyhow!(e))?,
        None => BridgeConfig::default(),
    };
    let stop = stop_flag()?;
    let bridge = Bridge::open(cfg, &cli.service_prefix)?;
    let c = bridge.run(stop)?;
    println!(
        "{}",
        serde_json::json!({
            "event": "bridge_exit",
            "published": {"joint_states": c.published[0], "imu": c.published[1],
                          "contact_force": c.published[2], "diagnostics": c.published[3]},
            "twists_received": c.twists_received,
            "twists_invalid": c.twists_invalid,
            "requests_sent": c.requests_sent,
            "drive_requests": c.drive_requests,
            "drive_refused": c.drive_refused,
            "deadman_stops": c.deadman_stops,
            "drive_refreshes": c.drive_refreshes,
            "queries_answered": c.queries_answered,
            "request_timeouts": c.request_timeouts,
        })
    );
    Ok(())
}

fn main() -> ExitCode {
    chiron_rt::exit::exit_code(
        "chiron-bridge",
        run(&Cli::parse()).map(|()| ExitCode::SUCCESS),
        2,
    )
}
