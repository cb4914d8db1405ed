//! Command-line flags and `main` plumbing every HAL binary shares (`#[command(flatten)]`).

use crate::RobotBackend;
use crate::rt::RtRequest;
use crate::runtime::{self, HalOptions};
use crate::timeout::TimeoutConfig;
use chiron_ipc_types::{DEFAULT_PREFIX, PREFIX_ENV, ServiceNames};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// Flags common to every HAL.
#[derive(Debug, Clone, clap::Args)]
pub struct HalArgs {
    /// Control period, s.
    #[arg(long, default_value_t = 0.002)]
    pub period: f64,
    /// Step only when the daemon has answered (deterministic, faster than real time).
    #[arg(long)]
    pub lockstep: bool,
    /// Lockstep: seconds to wait for a command before the cycle counts as missed.
    #[arg(long, default_value_t = 0.05)]
    pub lockstep_timeout: f64,
    /// Cycles to hold the last command before safe mode.
    #[arg(long, default_value_t = 2)]
    pub hold_cycles: u32,
    /// Safe-mode joint damping, N·m·s/rad.
    #[arg(long, default_value_t = 20.0)]
    pub safe_damping: f64,
    /// SCHED_FIFO priority of the HAL thread (1..99); omitted: normal scheduling.
    #[arg(long)]
    pub prio: Option<i32>,
    /// CPU core to pin the HAL thread to.
    #[arg(long)]
    pub core: Option<usize>,
    /// Stop after this many cycles.
    #[arg(long)]
    pub max_cycles: Option<u64>,
    /// iceoryx2 service prefix (also from the environment variable CHIRON_SERVICE_PREFIX).
    #[arg(long, env = PREFIX_ENV, default_value = DEFAULT_PREFIX)]
    pub service_prefix: String,
}

impl HalArgs {
    /// The runtime options these flags describe; errors name the flag.
    pub fn options(&self) -> anyhow::Result<HalOptions> {
        if !(self.period.is_finite() && self.period > 0.0 && self.period <= 1.0) {
            anyhow::bail!("--period must be in (0, 1] s, got {}", self.period);
        }
        if !(self.safe_damping.is_finite() && self.safe_damping >= 0.0) {
            anyhow::bail!(
                "--safe-damping must be finite and >= 0, got {}",
                self.safe_damping
            );
        }
        if let Some(p) = self.prio
            && !(1..=99).contains(&p)
        {
            anyhow::bail!("--prio must be 1..99, got {p}");
        }
        Ok(HalOptions {
            names: ServiceNames::new(&self.service_prefix),
            period_s: self.period,
            lockstep: self.lockstep,
            lockstep_timeout_s: self.lockstep_timeout,
            timeout: TimeoutConfig {
                hold_cycles: self.hold_cycles,
                safe_damping: self.safe_damping,
            },
            rt: RtRequest {
                fifo_priority: self.prio,
                core_id: self.core,
                lock_memory: self.prio.is_some(),
                prefault_stack_bytes: 256 * 1024,
            },
            max_cycles: self.max_cycles,
            status_interval_s: 0.2,
        })
    }
}

/// Installs logging to stderr (`RUST_LOG`, default info).
pub fn init_logging() {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(filter)
        .try_init();
}

/// A flag set by SIGINT or SIGTERM.
pub fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// Runs `backend` under the shared runtime until a signal, then prints the JSON summary on
/// stdout. The process exit code is 0 on a clean stop.
pub fn run_backend<B: RobotBackend>(backend: &mut B, args: &HalArgs) -> anyhow::Result<()> {
    let opts = args.options()?;
    let stop = stop_flag()?;
    tracing::info!(
        kind = backend.kind(),
        joints = backend.joints().len(),
        period_s = opts.period_s,
        lockstep = opts.lockstep,
        prefix = %args.service_prefix,
        "HAL starting"
    );
    let summary = runtime::run(backend, &opts, stop)?;
    println!("{}", summary.to_json());
    tracing::info!("HAL stopped after {} cycles", summary.cycles);
    Ok(())
}
