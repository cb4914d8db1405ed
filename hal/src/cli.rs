//! Command-line flags and `main` plumbing every HAL binary shares (`#[command(flatten)]`).

use crate::RobotBackend;
use crate::defaults::DEFAULT_ROBOT_YAML;
use crate::robot::hold_gains_from_yaml;
use crate::runtime::{self, HalOptions};
use crate::timeout::{HoldFeedforward, HoldGains, TimeoutConfig};
use chiron_ipc_types::{DEFAULT_PREFIX, HalSafePolicy, JointInfo, PREFIX_ENV, ServiceNames};
use chiron_rt::logging::init_logging;
use chiron_rt::thread::RtRequest;
use std::process::ExitCode;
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
    /// Cycles to hold the last command before HAL hold.
    #[arg(long, default_value_t = 2)]
    pub hold_cycles: u32,
    /// Joint damping of HAL damp (and of joints without hold gains), N·m·s/rad.
    #[arg(long, default_value_t = 20.0)]
    pub safe_damping: f64,
    /// Ramp from the applied torque into HAL hold (and from hold down to damping), s.
    #[arg(long, default_value_t = 0.3)]
    pub hold_ramp_s: f64,
    /// HAL hold without any daemon before --safe-policy applies, s.
    #[arg(long, default_value_t = 10.0)]
    pub safe_hold_s: f64,
    /// After --safe-hold-s of HAL hold: keep holding (`hold`) or ramp down to damping only,
    /// a controlled descent (`damp`).
    #[arg(long, default_value = "hold", value_parser = ["hold", "damp"])]
    pub safe_policy: String,
    /// Feed-forward kept in HAL hold: none (`none`: pure drive impedance once ramped in, the
    /// robot sags by load / kp) or the torque applied at entry (`applied`, the load the joint
    /// carried then; wheels and other joints without stiffness still ramp it out).
    #[arg(long, default_value = "none", value_parser = ["none", "applied"])]
    pub hold_feedforward: String,
    /// Robot gains file whose `motor_pd` gives the position-hold gains of HAL hold (`builtin`:
    /// the built-in config/robots/centauro/centauro.yaml; `none`: damping only). Default: the
    /// HAL's own robot file (built-in for the dummy and CAN HALs, the simulator's robot YAML).
    #[arg(long)]
    pub hold_gains: Option<String>,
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
        if !(self.hold_ramp_s.is_finite() && self.hold_ramp_s > 0.0 && self.hold_ramp_s <= 10.0) {
            anyhow::bail!(
                "--hold-ramp-s must be in (0, 10] s, got {}",
                self.hold_ramp_s
            );
        }
        if !(self.safe_hold_s.is_finite() && self.safe_hold_s >= 0.0) {
            anyhow::bail!(
                "--safe-hold-s must be finite and >= 0 s, got {}",
                self.safe_hold_s
            );
        }
        let safe_policy = match self.safe_policy.as_str() {
            "hold" => HalSafePolicy::Hold,
            "damp" => HalSafePolicy::Damp,
            other => anyhow::bail!("--safe-policy must be hold or damp, got '{other}'"),
        };
        let hold_feedforward = HoldFeedforward::parse(&self.hold_feedforward).ok_or_else(|| {
            anyhow::anyhow!(
                "--hold-feedforward must be applied or none, got '{}'",
                self.hold_feedforward
            )
        })?;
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
                hold_ramp_s: self.hold_ramp_s,
                safe_hold_s: self.safe_hold_s,
                safe_policy,
                hold_feedforward,
            },
            hold_gains: Vec::new(),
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

/// The position-hold gains of `joints` named by `--hold-gains` (`builtin`, `none` or a file;
/// `None`: the built-in robot file). Errors name the file and the field.
pub fn load_hold_gains(
    spec: Option<&str>,
    joints: &[JointInfo],
) -> anyhow::Result<Vec<Option<HoldGains>>> {
    match spec.unwrap_or("builtin") {
        "none" => Ok(vec![None; joints.len()]),
        "builtin" => Ok(hold_gains_from_yaml(
            DEFAULT_ROBOT_YAML,
            "<built-in config/robots/centauro/centauro.yaml>",
            joints,
        )?),
        path => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("--hold-gains {path}: {e}"))?;
            Ok(hold_gains_from_yaml(&text, path, joints)?)
        }
    }
}

/// The `main` of a HAL binary (and of the virtual drives): logging to stderr, the command line
/// parsed into `C`, then `run`; an error is printed as `NAME: error: …` (`NAME` the command's
/// name) and the process exits with 1.
pub fn main_with<C: clap::Parser>(run: impl FnOnce(&C) -> anyhow::Result<()>) -> ExitCode {
    init_logging();
    let cli = C::parse();
    let name = C::command().get_name().to_string();
    chiron_rt::exit::exit_code(&name, run(&cli).map(|()| ExitCode::SUCCESS), 1)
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
    let mut opts = args.options()?;
    opts.hold_gains = load_hold_gains(args.hold_gains.as_deref(), backend.joints())?;
    let without: Vec<&str> = backend
        .joints()
        .iter()
        .zip(&opts.hold_gains)
        .filter(|(_, g)| g.is_none())
        .map(|(j, _)| j.name())
        .collect();
    if !without.is_empty() {
        tracing::warn!(
            "joints without position-hold gains (damping only in HAL hold): {}",
            without.join(", ")
        );
    }
    let stop = stop_flag()?;
    tracing::info!(
        kind = backend.kind(),
        joints = backend.joints().len(),
        period_s = opts.period_s,
        lockstep = opts.lockstep,
        hold_ramp_s = opts.timeout.hold_ramp_s,
        safe_hold_s = opts.timeout.safe_hold_s,
        safe_policy = opts.timeout.safe_policy.as_str(),
        hold_feedforward = opts.timeout.hold_feedforward.as_str(),
        prefix = %args.service_prefix,
        "HAL starting"
    );
    let summary = runtime::run(backend, &opts, stop)?;
    println!("{}", summary.to_json());
    tracing::info!("HAL stopped after {} cycles", summary.cycles);
    Ok(())
}
