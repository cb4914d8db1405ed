//! `chironctl`: the command line over `chirond`'s control service — plugins, gains, leg
//! references, drive commands, status, timing, and telemetry recording to CSV.

use chiron_ipc_types::control::{AxisGains, ControlRequest, FaultKind as Fault, Request};
use chiron_ipc_types::service;
use chiron_ipc_types::{DEFAULT_PREFIX, MAX_LEGS, PREFIX_ENV, ServiceNames};
use clap::{Args, Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Control a running chirond.
#[derive(Debug, Parser)]
#[command(name = "chironctl", version, allow_negative_numbers = true)]
struct Cli {
    /// iceoryx2 service prefix of the daemon (also CHIRON_SERVICE_PREFIX).
    #[arg(long, global = true, env = PREFIX_ENV, default_value = DEFAULT_PREFIX)]
    service_prefix: String,
    /// chirond's control socket (also CHIRON_CONTROL_SOCKET; `/run/chiron/control.sock` under
    /// systemd): talk to the daemon through it, as a member of group chiron, instead of over
    /// iceoryx2 (which only the daemon's own user can use). Status and requests only.
    #[arg(long, global = true, env = chiron_daemon::operator::SOCKET_ENV)]
    socket: Option<PathBuf>,
    /// Print machine-readable JSON.
    #[arg(long, global = true)]
    json: bool,
    /// Seconds to wait for the daemon's answer.
    #[arg(long, global = true, default_value_t = 2.0)]
    timeout: f64,
    /// Apply the request at this HAL time, s (simulated time under a simulator); the answer
    /// comes when it has been applied, so give `--timeout` room for the wait. 0: at once.
    #[arg(long, global = true, default_value_t = 0.0)]
    at: f64,
    #[command(subcommand)]
    command: Cmd,
}

/// The arguments of `stiffness` and `damping`: a leg (1..4) and one value per task axis.
#[derive(Debug, Args)]
struct LegAxes {
    leg: u32,
    x: f64,
    y: f64,
    z: f64,
    roll: f64,
    pitch: f64,
    yaw: f64,
}

impl LegAxes {
    /// The six values in the task's axis order: x y z roll pitch yaw.
    fn values(&self) -> [f64; 6] {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]
    }
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// HAL epoch and mode, loop state, counters, plugins, timing.
    Status,
    /// Plugins and their states.
    Plugins,
    /// Start a plugin.
    Start { name: String },
    /// Stop a plugin.
    Stop { name: String },
    /// Leave daemon hold without starting a plugin: the fault is cleared, the robot stays
    /// held at its posture and the autostart plugins (homing) start.
    Reset,
    /// Test-only: inject a fault (refused unless chirond runs with CHIRON_FAULT_INJECTION=1).
    #[command(hide = true)]
    InjectFault {
        kind: FaultKind,
        /// Cycles (NaN burst, controller error).
        #[arg(long, default_value_t = 10)]
        cycles: u32,
    },
    /// Set a leg's Cartesian stiffness (legs 1..4): x y z (N/m) roll pitch yaw (N·m/rad).
    #[command(allow_negative_numbers = true)]
    Stiffness(LegAxes),
    /// Set a leg's damping ratios ζ for x y z roll pitch yaw.
    #[command(allow_negative_numbers = true)]
    Damping(LegAxes),
    /// Offset a leg's position reference from its start pose: dx dy dz (m, base frame).
    #[command(allow_negative_numbers = true)]
    Reference {
        leg: u32,
        dx: f64,
        dy: f64,
        dz: f64,
        /// Jump to the new reference at once (a step-response test) instead of through the
        /// reference filter.
        #[arg(long)]
        step: bool,
    },
    /// Base velocity command: vx vy (m/s) wz (rad/s).
    #[command(allow_negative_numbers = true)]
    Drive {
        vx: f64,
        vy: f64,
        wz: f64,
        /// Valid for this long (s of HAL time, at most 10): the daemon brings the drive back
        /// to 0 (through its acceleration ramp) when no drive request follows within it.
        #[arg(long = "for", value_name = "SECONDS")]
        valid_for: Option<f64>,
    },
    /// Attitude controller on or off.
    Attitude { state: OnOff },
    /// Attitude gains: K_p and ζ for roll, then for pitch.
    #[command(allow_negative_numbers = true)]
    AttitudeGains {
        kp_roll: f64,
        zeta_roll: f64,
        kp_pitch: f64,
        zeta_pitch: f64,
    },
    /// Record the control telemetry to a CSV file (until Ctrl-C or --seconds); a `.mcap` file
    /// records every stream through chiron-monitor.
    Record {
        file: PathBuf,
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Latency histograms of the RT loop (p50 / p99 / max, µs).
    Stats,
    /// Push the simulated robot: a force (N) and torque (N·m) on the base, world frame, for a
    /// duration (chiron-sim-hal only).
    #[command(allow_negative_numbers = true)]
    Push {
        fx: f64,
        fy: f64,
        fz: f64,
        /// Torque on the base, N·m: tx ty tz.
        #[arg(long, num_args = 3, default_values_t = [0.0, 0.0, 0.0], allow_negative_numbers = true)]
        torque: Vec<f64>,
        /// Seconds of simulated time.
        #[arg(long, default_value_t = 0.2)]
        duration: f64,
    },
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum FaultKind {
    /// NaN in the torque path.
    Nan,
    /// A failing controller cycle.
    ControllerError,
    /// The RT thread panics.
    RtPanic,
    /// The RT thread stops cycling.
    RtStall,
    /// The running plugins raise a safety trip (the attitude limit's path).
    SafetyTrip,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum OnOff {
    On,
    Off,
}

fn main() -> ExitCode {
    chiron_rt::exit::exit_code("chironctl", run(&Cli::parse()), 2)
}

fn leg_index(leg: u32) -> anyhow::Result<usize> {
    anyhow::ensure!(
        (1..=MAX_LEGS as u32).contains(&leg),
        "leg must be 1..{MAX_LEGS}, got {leg}"
    );
    Ok(leg as usize - 1)
}

fn run(cli: &Cli) -> anyhow::Result<ExitCode> {
    let names = ServiceNames::new(&cli.service_prefix);
    let typed = match &cli.command {
        Cmd::Record { file, seconds } if file.extension().is_some_and(|e| e == "mcap") => {
            // MCAP: chiron-monitor (installed beside chironctl) records every stream.
            use std::os::unix::process::CommandExt;
            let exe = std::env::current_exe()?.with_file_name("chiron-monitor");
            let mut cmd = std::process::Command::new(&exe);
            cmd.arg("--service-prefix").arg(&cli.service_prefix);
            cmd.arg("--record").arg(file);
            if let Some(s) = seconds {
                cmd.arg("--seconds").arg(s.to_string());
            }
            let e = cmd.exec();
            anyhow::bail!("cannot run {}: {e}", exe.display());
        }
        Cmd::Record { file, seconds } => return record(&names, file, *seconds),
        Cmd::Push {
            fx,
            fy,
            fz,
            torque,
            duration,
        } => {
            // The disturbance goes straight to the simulator, not through the daemon's
            // schedule: refuse what would otherwise be silently ignored.
            anyhow::ensure!(
                cli.at == 0.0,
                "--at is not supported by push: the push starts when the simulator receives it"
            );
            return push(&names, [*fx, *fy, *fz], torque, *duration);
        }
        Cmd::Status | Cmd::Stats => Request::Status,
        Cmd::Plugins => Request::ListPlugins,
        Cmd::Reset => Request::Reset,
        Cmd::InjectFault { kind, cycles } => Request::InjectFault {
            fault: match kind {
                FaultKind::Nan => Fault::NanTorque,
                FaultKind::ControllerError => Fault::ControllerError,
                FaultKind::RtPanic => Fault::RtPanic,
                FaultKind::RtStall => Fault::RtStall,
                FaultKind::SafetyTrip => Fault::SafetyTrip,
            },
            cycles: *cycles,
        },
        Cmd::Start { name } => Request::StartPlugin { name: name.clone() },
        Cmd::Stop { name } => Request::StopPlugin { name: name.clone() },
        Cmd::Stiffness(a) => Request::SetStiffness {
            leg: leg_index(a.leg)?,
            stiffness: a.values(),
        },
        Cmd::Damping(a) => Request::SetDamping {
            leg: leg_index(a.leg)?,
            zeta: a.values(),
        },
        Cmd::Reference {
            leg,
            dx,
            dy,
            dz,
            step,
        } => Request::SetReferenceOffset {
            leg: leg_index(*leg)?,
            offset: [*dx, *dy, *dz],
            step: *step,
        },
        Cmd::Drive {
            vx,
            vy,
            wz,
            valid_for: None,
        } => Request::SetDrive {
            vx: *vx,
            vy: *vy,
            wz: *wz,
        },
        Cmd::Drive {
            vx,
            vy,
            wz,
            valid_for: Some(valid_for_s),
        } => Request::SetDriveFor {
            vx: *vx,
            vy: *vy,
            wz: *wz,
            valid_for_s: *valid_for_s,
        },
        Cmd::Attitude { state } => Request::SetAttitudeEnabled {
            enabled: matches!(state, OnOff::On),
        },
        Cmd::AttitudeGains {
            kp_roll,
            zeta_roll,
            kp_pitch,
            zeta_pitch,
        } => Request::SetAttitudeGains {
            roll: AxisGains {
                kp: *kp_roll,
                zeta: *zeta_roll,
            },
            pitch: AxisGains {
                kp: *kp_pitch,
                zeta: *zeta_pitch,
            },
        },
    };
    let mut req = typed.encode()?;
    anyhow::ensure!(
        cli.at.is_finite() && cli.at >= 0.0,
        "--at must be a HAL time >= 0 s, got {}",
        cli.at
    );
    req.apply_at_s = cli.at;
    let timeout = Duration::from_secs_f64(cli.timeout.max(0.1));
    let (ok, text, applied_at_s) = match cli.socket.as_deref().filter(|p| !p.as_os_str().is_empty())
    {
        Some(path) => {
            let a = chiron_daemon::operator::request(path, &req, timeout)?;
            (a.ok, a.text, a.applied_at_s)
        }
        None => request(&names, &req, timeout)?,
    };
    if !ok {
        if cli.json {
            println!("{}", serde_json::json!({"ok": false, "reason": text}));
        } else {
            eprintln!("chironctl: refused: {text}");
        }
        return Ok(ExitCode::from(1));
    }
    print_answer(cli, &text, applied_at_s);
    Ok(ExitCode::SUCCESS)
}

fn print_answer(cli: &Cli, text: &str, applied_at_s: f64) {
    let v: serde_json::Value =
        serde_json::from_str(text).unwrap_or(serde_json::Value::String(text.to_string()));
    if cli.json {
        println!(
            "{}",
            if v.is_string() {
                serde_json::json!({"ok": true, "applied_at_s": applied_at_s})
            } else {
                v
            }
        );
        return;
    }
    if v.is_string() && cli.at > 0.0 {
        println!("ok: applied at HAL time {applied_at_s:.3} s");
        return;
    }
    match &cli.command {
        Cmd::Status => {
            println!(
                "state {}  cause {}  loop {}  HAL epoch {} mode {}",
                v["state"], v["cause"], v["loop_state"], v["hal_epoch"], v["hal_mode"]
            );
            println!(
                "cycles {}  deadline misses {}  skipped {}  rejected states {}  HAL lost {}  safety trips {}  drive expiries {}",
                v["cycles"],
                v["deadline_misses"],
                v["skipped_states"],
                v["rejected_states"],
                v["hal_lost_events"],
                v["safety_trips"],
                v["drive_expiries"]
            );
            let hal = &v["hal"];
            if !hal.is_null() {
                println!(
                    "HAL (its own status): mode {}  cause {} (last {})  safe entries {}  missed commands {}  overruns {}",
                    hal["mode"],
                    hal["cause"],
                    hal["last_cause"],
                    hal["safe_mode_entries"],
                    hal["missed_commands"],
                    hal["overruns"]
                );
            }
            for p in v["plugins"].as_array().into_iter().flatten() {
                println!("  plugin {}", plugin_line(p));
            }
        }
        Cmd::Plugins => {
            for p in v.as_array().into_iter().flatten() {
                println!("{}", plugin_line(p));
            }
        }
        Cmd::Stats => {
            for name in ["wake", "compute", "state_to_command"] {
                let t = &v["timing_us"][name];
                println!(
                    "{name:<18} p50 {:>8.1} µs  p99 {:>8.1} µs  max {:>8.1} µs",
                    t["p50"].as_f64().unwrap_or(0.0),
                    t["p99"].as_f64().unwrap_or(0.0),
                    t["max"].as_f64().unwrap_or(0.0)
                );
            }
        }
        _ => println!("ok"),
    }
}

/// One plugin of the daemon's JSON as a line: name, type and state in columns.
fn plugin_line(p: &serde_json::Value) -> String {
    format!(
        "{:<20} {:<18} {}",
        p["name"].as_str().unwrap_or(""),
        p["type"].as_str().unwrap_or(""),
        p["state"].as_str().unwrap_or("")
    )
}

fn request(
    names: &ServiceNames,
    req: &ControlRequest,
    timeout: Duration,
) -> anyhow::Result<(bool, String, f64)> {
    let node = service::create_node("chironctl")?;
    let client = service::control(&node, names)?
        .client_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot create a client: {e:?}"))?;
    match chiron_daemon::operator::ask_daemon(&client, req, timeout) {
        Ok(Some(a)) => Ok((a.ok, a.text, a.applied_at_s)),
        Ok(None) => anyhow::bail!(
            "no answer from chirond on '{}' within {:?} (is it running with this service prefix?)",
            names.control,
            timeout
        ),
        Err(e) => anyhow::bail!("cannot send the request: {e}"),
    }
}

fn push(
    names: &ServiceNames,
    force: [f64; 3],
    torque: &[f64],
    duration: f64,
) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        force.iter().chain(torque).all(|v| v.is_finite()),
        "force and torque must be finite"
    );
    anyhow::ensure!(
        duration.is_finite() && duration > 0.0 && duration <= 10.0,
        "--duration must be in (0, 10] s"
    );
    let node = service::create_node("chironctl-push")?;
    let publisher = service::sim_disturbance(&node, names)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot publish on '{}': {e:?}", names.sim_disturbance))?;
    let d = chiron_ipc_types::SimDisturbance {
        force,
        torque: [torque[0], torque[1], torque[2]],
        duration_s: duration,
    };
    // The subscriber's connection is made lazily: send until one simulator has it.
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        if publisher
            .send_copy(d)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            > 0
        {
            // The sample lives in this process's shared memory: stay until the simulator has
            // surely taken it (it reads every control period).
            std::thread::sleep(Duration::from_millis(300));
            println!("ok");
            return Ok(ExitCode::SUCCESS);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    anyhow::bail!(
        "no simulator listens on '{}' (is chiron-sim-hal running with this prefix?)",
        names.sim_disturbance
    )
}

fn record(names: &ServiceNames, file: &PathBuf, seconds: Option<f64>) -> anyhow::Result<ExitCode> {
    let node = service::create_node("chironctl-record")?;
    let sub = service::telemetry(&node, names)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let out = std::fs::File::create(file)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", file.display()))?;
    let mut w = std::io::BufWriter::new(out);
    let mut header = vec![
        "sequence".to_string(),
        "hal_time_s".into(),
        "roll".into(),
        "pitch".into(),
        "attitude_roll_cmd".into(),
        "attitude_pitch_cmd".into(),
        "wake_us".into(),
        "compute_us".into(),
    ];
    for leg in 1..=MAX_LEGS {
        for (prefix, comps) in [
            ("err", ["x", "y", "z", "rx", "ry", "rz"]),
            ("wrench", ["fx", "fy", "fz", "mx", "my", "mz"]),
            ("k_omega", ["0", "1", "2", "3", "4", "5"]),
        ] {
            for c in comps {
                header.push(format!("leg{leg}_{prefix}_{c}"));
            }
        }
        for c in ["contact_fz", "attitude_dz", "z_ref", "z_act"] {
            header.push(format!("leg{leg}_{c}"));
        }
    }
    writeln!(w, "{}", header.join(","))?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let start = Instant::now();
    let mut rows = 0u64;
    while !stop.load(Ordering::Relaxed) && seconds.is_none_or(|s| start.elapsed().as_secs_f64() < s)
    {
        let mut got = false;
        while let Ok(Some(sample)) = sub.receive() {
            got = true;
            let t = sample.payload();
            let mut row: Vec<String> = vec![
                t.sequence.to_string(),
                format!("{:.6}", t.hal_time_s),
                format!("{:.6}", t.base_roll_pitch[0]),
                format!("{:.6}", t.base_roll_pitch[1]),
                format!("{:.6}", t.attitude_command[0]),
                format!("{:.6}", t.attitude_command[1]),
                format!("{:.2}", t.wake_us),
                format!("{:.2}", t.compute_us),
            ];
            for l in &t.legs {
                row.extend(
                    l.pose_error
                        .iter()
                        .chain(&l.impedance_wrench)
                        .chain(&l.stiffness_eigen)
                        .map(|v| format!("{v:.6}")),
                );
                row.extend(
                    [l.contact_fz, l.attitude_dz, l.z_reference, l.z_actual]
                        .iter()
                        .map(|v| format!("{v:.6}")),
                );
            }
            writeln!(w, "{}", row.join(","))?;
            rows += 1;
        }
        if !got {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    w.flush()?;
    eprintln!(
        "chironctl: {rows} telemetry rows written to {}",
        file.display()
    );
    Ok(ExitCode::SUCCESS)
}
