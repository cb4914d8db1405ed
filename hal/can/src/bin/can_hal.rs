//! `chiron-can-hal`: the hardware HAL for CANopen CiA 402 drives, on SocketCAN (`--bus can0`)
//! or the UDP frame bus (`--bus udp://127.0.0.1:PORT`, e.g. with `chiron-virtual-drives`).
//! SIGUSR1 asks for a fault reset of every faulted drive.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use chiron_can_hal::backend::{CanBackend, master_connector};
use chiron_can_hal::bandwidth;
use chiron_can_hal::mapping::{MappingArgs, model_joints};
use chiron_can_hal::transport::{BusSpec, Role};
use chiron_hal::RobotBackend;
use chiron_hal::cli::{HalArgs, main_with, run_backend};
use chiron_ipc_types::{HalStatus, JointInfo, JointSetpoint, RobotState};
use clap::Parser;

/// CAN HAL: CiA 402 drives, one SYNC per control period.
#[derive(Debug, Parser)]
#[command(name = "chiron-can-hal", version)]
struct Cli {
    /// Robot URDF whose joints the mapping must cover (default: the built-in robot).
    #[arg(long)]
    urdf: Option<PathBuf>,
    #[command(flatten)]
    mapping: MappingArgs,
    #[command(flatten)]
    hal: HalArgs,
}

fn main() -> ExitCode {
    main_with(run)
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let (mut config, origin) = cli.mapping.load()?;
    config.period_us = (cli.hal.period * 1e6).round() as u32;
    let model = model_joints(cli.urdf.as_deref())?;
    let joints = config.resolve(Some(&model), &origin)?;
    let imu = config.resolve_imu(&origin)?;
    if config.gather_deadline_us as f64 * 1e-6 >= cli.hal.period {
        anyhow::bail!(
            "{origin}: gather_deadline_us ({} µs) must be shorter than the period ({} s)",
            config.gather_deadline_us,
            cli.hal.period
        );
    }
    // Every bus must carry its cycle within the period: refuse the mapping otherwise.
    let loads = bandwidth::check(&config, &joints, imu.as_ref())
        .map_err(|e| anyhow::anyhow!("{origin}: mapping refused: {e}"))?;
    for l in &loads {
        tracing::info!("{}", l.describe(config.period_us));
    }
    let mut connectors = Vec::new();
    for bus in config.bus_list() {
        let spec = BusSpec::parse(&bus.interface)
            .map_err(|e| anyhow::anyhow!("bus `{}`: {e}", bus.name))?;
        // Say clearly, once, whether the bus opens; a bus that fails later is retried.
        match spec.open(Role::Master) {
            Ok(t) => tracing::info!("bus `{}` {} opens ({})", bus.name, spec, t.describe()),
            Err(e) => {
                if let BusSpec::SocketCan(_) = spec {
                    let text = e.to_string();
                    if text.contains("AF_CAN") {
                        anyhow::bail!("{text}");
                    }
                }
                tracing::error!(
                    "bus `{}` {spec} cannot be opened now: {e}; the HAL stays in safe mode and retries",
                    bus.name
                );
            }
        }
        connectors.push(master_connector(spec));
    }
    let reset = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&reset))?;
    let inner = CanBackend::start_buses(&config, joints, imu, connectors)?;
    run_backend(&mut WithResetSignal { inner, reset }, &cli.hal)
}

/// The CAN backend plus a fault-reset request raised by SIGUSR1 (an atomic flag, no lock).
struct WithResetSignal {
    inner: CanBackend,
    reset: Arc<AtomicBool>,
}

impl RobotBackend for WithResetSignal {
    fn kind(&self) -> &'static str {
        self.inner.kind()
    }
    fn joints(&self) -> &[JointInfo] {
        self.inner.joints()
    }
    fn read_state(&mut self, state: &mut RobotState) {
        self.inner.read_state(state)
    }
    fn advance(&mut self, setpoints: &[JointSetpoint], period_s: f64) {
        if self.reset.swap(false, Ordering::Relaxed) {
            self.inner.reset_faults();
        }
        self.inner.advance(setpoints, period_s)
    }
    fn fill_status(&self, status: &mut HalStatus) {
        self.inner.fill_status(status)
    }
    fn requires_safe_mode(&self) -> bool {
        self.inner.requires_safe_mode()
    }
}
