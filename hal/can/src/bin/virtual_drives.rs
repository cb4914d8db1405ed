//! `chiron-virtual-drives`: N emulated CiA 402 drives (motor + load model each, the CiA 402
//! state machine, synchronous PDOs, SDO server, heartbeat, EMCY) on a bus, with faults on
//! demand — for tests, and to exercise `chiron-can-hal` before the robot arrives.
//!
//! The drives are the joints of the HAL mapping (`--config`, default the built-in
//! config/hal/can.yaml), so units and node ids match the HAL's.

use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use chiron_can_hal::mapping::{MappingArgs, model_joints};
use chiron_can_hal::transport::{BusSpec, Role};
use chiron_can_hal::virtual_drive::{DriveParams, Injection, VirtualBus};
use chiron_hal::cli::{main_with, stop_flag};
use clap::Parser;

/// Virtual CiA 402 drives on a SocketCAN interface or the UDP frame bus.
#[derive(Debug, Parser)]
#[command(name = "chiron-virtual-drives", version)]
struct Cli {
    // the mapping whose drives to emulate
    #[command(flatten)]
    mapping: MappingArgs,
    /// Emulate only the first N drives of the mapping.
    #[arg(long)]
    drives: Option<usize>,
    /// Load inertia of every drive, kg·m².
    #[arg(long, default_value_t = 0.2)]
    inertia: f64,
    /// Viscous friction of every drive, N·m·s/rad.
    #[arg(long, default_value_t = 0.5)]
    damping: f64,
    /// Time each power-state transition takes, ms (slow drives need seconds).
    #[arg(long, default_value_t = 0)]
    transition_delay_ms: u64,
    /// Time a new mode of operation takes to show in 0x6061, ms.
    #[arg(long, default_value_t = 0)]
    mode_switch_delay_ms: u64,
    /// Opt-in SYNC watchdog: no SYNC for this long while enabled → drive fault 0x8700, ms
    /// (0, the default: off, like a drive whose SYNC timeout is not configured).
    #[arg(long, default_value_t = 0)]
    sync_watchdog_ms: u64,
    /// Constant external load on every joint, N·m (holding still then takes torque).
    #[arg(long, default_value_t = 0.0)]
    load_torque: f64,
    /// A drive stops sending its TxPDOs: NODE@MS; repeatable.
    #[arg(long, value_parser = parse_at)]
    stop_txpdo: Vec<(u8, u64)>,
    /// The IMU node falls silent this many ms after start.
    #[arg(long)]
    silence_imu_ms: Option<u64>,
    /// SCHED_FIFO priority of the bus threads (1..=99; default: normal scheduling). Real drives
    /// have their own controllers; on a loaded host the emulator needs the CPU in time too.
    #[arg(long)]
    fifo: Option<i32>,
    /// Do not emulate the mapping's IMU node at all.
    #[arg(long)]
    no_imu: bool,
    /// Over-current fault: NODE@MS (node id, ms after start); repeatable.
    #[arg(long, value_parser = parse_at)]
    over_current: Vec<(u8, u64)>,
    /// Lost SYNC: NODE@MS+DURATION_MS, the drive ignores SYNC for that long; repeatable.
    #[arg(long, value_parser = parse_lose_sync)]
    lose_sync: Vec<(u8, u64, u64)>,
    /// Heartbeat stop: NODE@MS; repeatable.
    #[arg(long, value_parser = parse_at)]
    stop_heartbeat: Vec<(u8, u64)>,
    /// Garbage frames and datagrams sent per second (unknown COB-IDs, wrong DLCs, random bytes).
    #[arg(long, default_value_t = 0.0)]
    garbage_per_s: f64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
}

fn parse_at(s: &str) -> Result<(u8, u64), String> {
    let (n, t) = s
        .split_once('@')
        .ok_or_else(|| format!("`{s}`: expected NODE@MS"))?;
    Ok((
        n.parse().map_err(|e| format!("`{s}`: node: {e}"))?,
        t.parse().map_err(|e| format!("`{s}`: ms: {e}"))?,
    ))
}

fn parse_lose_sync(s: &str) -> Result<(u8, u64, u64), String> {
    let (head, d) = s
        .split_once('+')
        .ok_or_else(|| format!("`{s}`: expected NODE@MS+DURATION_MS"))?;
    let (n, t) = parse_at(head)?;
    Ok((
        n,
        t,
        d.parse().map_err(|e| format!("`{s}`: duration: {e}"))?,
    ))
}

fn main() -> ExitCode {
    main_with(run)
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let (config, origin) = cli.mapping.load()?;
    let model_ok = cli.inertia.is_finite()
        && cli.inertia > 0.0
        && cli.damping.is_finite()
        && cli.damping >= 0.0
        && cli.load_torque.is_finite();
    if !model_ok {
        anyhow::bail!("--inertia must be > 0, --damping >= 0 and --load-torque finite");
    }
    // limits missing from the mapping come from the built-in robot
    let model = model_joints(None)?;
    let mut joints = config
        .resolve(None, &origin)
        .or_else(|_| config.resolve(Some(&model), &origin))?;
    if let Some(n) = cli.drives {
        if n == 0 || n > joints.len() {
            anyhow::bail!("--drives must be 1..={}", joints.len());
        }
        joints.truncate(n);
    }
    if let Some(p) = cli.fifo
        && !(1..=99).contains(&p)
    {
        anyhow::bail!("--fifo must be 1..=99, got {p}");
    }
    let imu = if cli.no_imu {
        None
    } else {
        config.resolve_imu(&origin)?
    };
    let mut buses: Vec<(Vec<u8>, VirtualBus)> = Vec::new();
    for (b, bus) in config.bus_list().iter().enumerate() {
        let spec = BusSpec::parse(&bus.interface)
            .map_err(|e| anyhow::anyhow!("bus `{}`: {e}", bus.name))?;
        let transport = spec
            .open(Role::Device)
            .map_err(|e| anyhow::anyhow!("bus `{}` {spec}: {e}", bus.name))?;
        let mut params = DriveParams::for_bus(&joints, b);
        for p in &mut params {
            p.inertia = cli.inertia;
            p.damping = cli.damping;
            p.load_torque_nm = cli.load_torque;
            p.transition_delay = Duration::from_millis(cli.transition_delay_ms);
            p.mode_switch_delay = Duration::from_millis(cli.mode_switch_delay_ms);
            p.sync_watchdog =
                (cli.sync_watchdog_ms > 0).then(|| Duration::from_millis(cli.sync_watchdog_ms));
        }
        let bus_imu = imu.clone().filter(|i| i.bus == b);
        tracing::info!(
            "bus `{}`: {} virtual drives{} on {}",
            bus.name,
            params.len(),
            if bus_imu.is_some() { " + IMU" } else { "" },
            transport.describe()
        );
        let nodes = params.iter().map(|p| p.joint.node_id).collect();
        buses.push((
            nodes,
            VirtualBus::spawn_rt(transport, params, bus_imu, cli.fifo),
        ));
    }
    let imu_bus = imu.as_ref().map(|i| i.bus);

    let stop = stop_flag()?;
    let mut schedule: Vec<(u64, Injection)> = Vec::new();
    for &(n, t) in &cli.over_current {
        schedule.push((t, Injection::OverCurrent(n)));
    }
    for &(n, t, d) in &cli.lose_sync {
        schedule.push((t, Injection::LoseSync(n, Duration::from_millis(d))));
    }
    for &(n, t) in &cli.stop_heartbeat {
        schedule.push((t, Injection::StopHeartbeat(n)));
    }
    for &(n, t) in &cli.stop_txpdo {
        schedule.push((t, Injection::StopTxPdo(n)));
    }
    if let Some(t) = cli.silence_imu_ms {
        schedule.push((t, Injection::SilenceImu));
    }
    schedule.sort_by_key(|(t, _)| *t);
    let start = Instant::now();
    let mut next = 0;
    let mut garbage_due = 0.0f64;
    let mut last = Instant::now();
    let mut last_report = Instant::now();
    while !stop.load(Ordering::Relaxed)
        && cli
            .duration_s
            .is_none_or(|d| start.elapsed().as_secs_f64() < d)
    {
        std::thread::sleep(Duration::from_millis(10));
        let ms = start.elapsed().as_millis() as u64;
        while next < schedule.len() && schedule[next].0 <= ms {
            let inj = schedule[next].1;
            tracing::info!("injecting {inj:?}");
            let node = match inj {
                Injection::OverCurrent(n)
                | Injection::LoseSync(n, _)
                | Injection::StopHeartbeat(n)
                | Injection::ResumeHeartbeat(n)
                | Injection::StopTxPdo(n)
                | Injection::ResumeTxPdo(n) => Some(n),
                _ => None,
            };
            for (b, (nodes, bus)) in buses.iter().enumerate() {
                let wanted = match (inj, node) {
                    (_, Some(n)) => nodes.contains(&n),
                    (Injection::SilenceImu | Injection::ResumeImu, None) => imu_bus == Some(b),
                    _ => true,
                };
                if wanted {
                    bus.inject(inj);
                }
            }
            next += 1;
        }
        garbage_due += cli.garbage_per_s * last.elapsed().as_secs_f64();
        last = Instant::now();
        if garbage_due >= 1.0 {
            buses[0].1.inject(Injection::Garbage(garbage_due as u32));
            garbage_due -= garbage_due.floor();
        }
        if last_report.elapsed() >= Duration::from_secs(5) {
            last_report = Instant::now();
            for (_, bus) in &buses {
                let s = bus.stats();
                tracing::info!(
                    syncs = s.syncs.load(Ordering::Relaxed),
                    malformed = s.malformed.load(Ordering::Relaxed),
                    garbage_sent = s.garbage_sent.load(Ordering::Relaxed),
                    imu_sent = s.imu_sent.load(Ordering::Relaxed),
                    "virtual drives running"
                );
            }
        }
    }
    for (_, bus) in buses {
        bus.stop();
    }
    Ok(())
}
