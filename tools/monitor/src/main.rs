//! `chiron-monitor`: a separate, non-real-time process that watches a running `chirond` and
//! its HAL over iceoryx2 (state, command, joint list, control telemetry, daemon and HAL status),
//! records everything to MCAP (`--record FILE.mcap`) and/or serves it live to Foxglove over
//! its WebSocket protocol (`--foxglove`).
//!
//! It only subscribes: every service it reads has safe overflow, so a monitor that lags, stops
//! (SIGSTOP) or dies loses its own oldest samples and never blocks the HAL or the daemon. One
//! thread drains the subscribers into a queue; the main thread encodes and writes.

mod channels;
mod convert;
mod foxglove;
mod params;
mod record;

use anyhow::Context;
use channels::{CHANNEL_COUNT, Ch, channel_defs};
use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{
    AppliedRequest, DEFAULT_PREFIX, DaemonStatus, HalMode, HalStatus, HoldCause, JointCommand,
    JointList, LoopState, PREFIX_ENV, RobotState, SCHEMA_VERSION, ServiceNames, Telemetry,
    decode_name, monotonic_ns,
};
use clap::Parser;
use convert::{Joints, level};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use record::{AttachedFile, Recorder};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

/// The daemon's built-in robot (the URDF `chirond` uses when its config names none).
pub const BUILT_IN_URDF: &str = include_str!("../../../config/robots/centauro/centauro.urdf");
/// The daemon's built-in robot configuration.
const BUILT_IN_ROBOT_YAML: &str = include_str!("../../../config/robots/centauro/centauro.yaml");

/// Record a running chirond to MCAP and/or serve a live Foxglove view of it.
#[derive(Debug, Parser)]
#[command(name = "chiron-monitor", version)]
struct Cli {
    /// iceoryx2 service prefix of the daemon (also CHIRON_SERVICE_PREFIX).
    #[arg(long, env = PREFIX_ENV, default_value = DEFAULT_PREFIX)]
    service_prefix: String,
    /// Record to this MCAP file (must not exist yet).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Serve the live Foxglove WebSocket view.
    #[arg(long)]
    foxglove: bool,
    /// Foxglove WebSocket port (0: any free port; the chosen one is printed).
    #[arg(long, default_value_t = 8765)]
    port: u16,
    /// Address to listen on (localhost by default: the view can start and stop plugins).
    #[arg(long, default_value = "127.0.0.1")]
    bind: String,
    /// Live view: send every N-th state, command and telemetry sample (the recording keeps all;
    /// also the live parameter /chiron/monitor/decimation).
    #[arg(long, default_value_t = 1)]
    decimation: u32,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    seconds: Option<f64>,
    /// chirond's configuration file, attached to the recording; its robot.urdf_path and
    /// robot.robot_config_path are attached too unless given below, and the controller files
    /// its plugins read. `chirond replay` needs it (the file chirond runs).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The robot URDF (attached, and served as /robot_description); default: the config's, else
    /// the daemon's built-in robot.
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// The robot configuration YAML (attached); default: the config's, else the built-in one.
    #[arg(long)]
    robot_yaml: Option<PathBuf>,
    /// A controller file to attach (repeatable), e.g. config/controllers/suspension.yaml.
    #[arg(long)]
    controller: Vec<PathBuf>,
    /// Seconds to wait for the daemon's answer to a live parameter change.
    #[arg(long, default_value_t = 2.0)]
    timeout: f64,
    /// Run the thread that drains the subscribers at this SCHED_FIFO priority (1..=50; keep it
    /// below the daemon's and the HAL's): the state service buffers only 4 samples (8 ms), which
    /// a normal thread on a loaded machine can miss. Default: normal scheduling. Only that
    /// thread (copy and queue, no I/O) gets it; encoding and writing stay normal.
    #[arg(long)]
    rt_prio: Option<i32>,
}

/// Puts the calling thread at SCHED_FIFO `prio`.
fn set_fifo(prio: i32) -> anyhow::Result<()> {
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain pthread call on the calling thread with a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    anyhow::ensure!(
        rc == 0,
        "cannot set SCHED_FIFO priority {prio}: {} (needs CAP_SYS_NICE or RLIMIT_RTPRIO)",
        std::io::Error::from_raw_os_error(rc)
    );
    Ok(())
}

/// A sample taken from shared memory, with the monitor's receive time (CLOCK_MONOTONIC ns).
enum Sample {
    State(Box<RobotState>, u64),
    Command(Box<JointCommand>, u64),
    Joints(Box<JointList>, u64),
    Telemetry(Box<Telemetry>, u64),
    Daemon(Box<DaemonStatus>, u64),
    Hal(Box<HalStatus>, u64),
    Applied(Box<AppliedRequest>, u64),
}

fn main() -> ExitCode {
    chiron_rt::exit::exit_code(
        "chiron-monitor",
        run(&Cli::parse()).map(|()| ExitCode::SUCCESS),
        2,
    )
}

fn read_file(path: &std::path::Path, media_type: &str) -> anyhow::Result<AttachedFile> {
    Ok(AttachedFile {
        name: path.display().to_string(),
        media_type: media_type.to_string(),
        data: std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?,
    })
}

/// The files that make the recording self-contained, and the URDF text.
fn gather_files(cli: &Cli) -> anyhow::Result<(Vec<AttachedFile>, String)> {
    let mut files = Vec::new();
    let mut urdf_path = cli.urdf.clone();
    let mut robot_yaml = cli.robot_yaml.clone();
    if let Some(cfg) = &cli.config {
        let f = read_file(cfg, "application/yaml")?;
        let v: serde_yaml::Value = serde_yaml::from_slice(&f.data)
            .with_context(|| format!("{} is not YAML", cfg.display()))?;
        let rel = |p: &str| {
            let p = PathBuf::from(p);
            if p.is_absolute() {
                p
            } else {
                cfg.parent().unwrap_or(std::path::Path::new(".")).join(p)
            }
        };
        if urdf_path.is_none() {
            urdf_path = v["robot"]["urdf_path"].as_str().map(rel);
        }
        if robot_yaml.is_none() {
            robot_yaml = v["robot"]["robot_config_path"].as_str().map(rel);
        }
        files.push(f);
        // the controller files the plugins read (and the stack/attitude files a suspension
        // file names), so a replay rebuilds the same plugins from the recording alone
        for path in controller_files(&v, &rel) {
            let f = read_file(&path, "application/yaml")?;
            if !files.iter().any(|g| g.name == f.name) {
                files.push(f);
            }
        }
    }
    let urdf = match &urdf_path {
        Some(p) => {
            let f = read_file(p, "application/xml")?;
            let text = String::from_utf8(f.data.clone())
                .with_context(|| format!("{} is not UTF-8", p.display()))?;
            files.push(f);
            text
        }
        None => {
            files.push(AttachedFile {
                name: "<built-in config/robots/centauro/centauro.urdf>".into(),
                media_type: "application/xml".into(),
                data: BUILT_IN_URDF.as_bytes().to_vec(),
            });
            BUILT_IN_URDF.to_string()
        }
    };
    match &robot_yaml {
        Some(p) => files.push(read_file(p, "application/yaml")?),
        None => files.push(AttachedFile {
            name: "<built-in config/robots/centauro/centauro.yaml>".into(),
            media_type: "application/yaml".into(),
            data: BUILT_IN_ROBOT_YAML.as_bytes().to_vec(),
        }),
    }
    for c in &cli.controller {
        let f = read_file(c, "application/yaml")?;
        if !files.iter().any(|g| g.name == f.name) {
            files.push(f);
        }
    }
    Ok((files, urdf))
}

/// The controller files a daemon configuration `v` makes its plugins read: each plugin's
/// `params.config` (a suspension file), `params.stack_path` and `params.stab_controller_path`
/// (`rel` resolves them against the configuration's folder), and the `stack_path` /
/// `attitude_path` a suspension file names (relative to that file) unless the plugin overrides
/// them. Files that cannot be read as YAML are left to the daemon's own error.
fn controller_files(v: &serde_yaml::Value, rel: &dyn Fn(&str) -> PathBuf) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = Vec::new();
    let Some(plugins) = v["plugins"].as_mapping() else {
        return out;
    };
    for pc in plugins.values() {
        let params = &pc["params"];
        let stack = params["stack_path"].as_str().map(rel);
        let att = params["stab_controller_path"].as_str().map(rel);
        if let Some(c) = params["config"].as_str().map(rel) {
            let dir = c
                .parent()
                .unwrap_or(std::path::Path::new("."))
                .to_path_buf();
            if let Some(sv) = std::fs::read(&c)
                .ok()
                .and_then(|d| serde_yaml::from_slice::<serde_yaml::Value>(&d).ok())
            {
                for (key, given) in [("stack_path", &stack), ("attitude_path", &att)] {
                    if given.is_none()
                        && let Some(p) = sv[key].as_str()
                    {
                        let p = PathBuf::from(p);
                        out.push(if p.is_absolute() { p } else { dir.join(p) });
                    }
                }
            }
            out.push(c);
        }
        out.extend(stack);
        out.extend(att);
    }
    out.dedup();
    out
}

/// What [`receive_all`] did.
struct Received {
    /// At least one sample was waiting.
    any: bool,
    /// The queue took every sample (false: the main thread is gone; receiving stopped there).
    queued: bool,
}

/// Queues every sample waiting on `sub` as `wrap(sample, receive time)` with `push`, which
/// returns false when the queue is gone.
fn receive_all<T: ZeroCopySend + Debug + Copy>(
    sub: &Subscriber<Ipc, T, ()>,
    wrap: fn(Box<T>, u64) -> Sample,
    push: &dyn Fn(Sample) -> bool,
) -> Received {
    let mut any = false;
    while let Ok(Some(s)) = sub.receive() {
        any = true;
        if !push(wrap(Box::new(*s.payload()), monotonic_ns())) {
            return Received { any, queued: false };
        }
    }
    Received { any, queued: true }
}

/// Drains every subscriber into `tx` until `stop`; `ready` is set once all are open.
fn drain(
    names: ServiceNames,
    tx: SyncSender<Sample>,
    stop: Arc<AtomicBool>,
    ready: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    rt_prio: Option<i32>,
) -> anyhow::Result<()> {
    if let Some(p) = rt_prio {
        set_fifo(p)?;
    }
    let node = service::create_node("chiron-monitor")?;
    let state = service::subscribe(&service::state(&node, &names)?, "state")?;
    let command = service::subscribe(&service::command(&node, &names)?, "command")?;
    let joints = service::subscribe(&service::joints(&node, &names)?, "joints")?;
    let telemetry = service::subscribe(&service::telemetry(&node, &names)?, "telemetry")?;
    let daemon = service::subscribe(&service::daemon_status(&node, &names)?, "daemon status")?;
    let hal = service::subscribe(&service::hal_status(&node, &names)?, "hal status")?;
    let applied = service::subscribe(
        &service::applied_requests(&node, &names)?,
        "applied requests",
    )?;
    ready.store(true, Ordering::Release);
    let push = |s: Sample| match tx.try_send(s) {
        Ok(()) => true,
        Err(TrySendError::Full(_)) => {
            dropped.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(TrySendError::Disconnected(_)) => false,
    };
    while !stop.load(Ordering::Relaxed) {
        // Samples of the per-cycle services keep the loop polling; the joint list and the
        // statuses are slow.
        let mut got = false;
        got |= receive_all(&state, Sample::State, &push).any;
        got |= receive_all(&command, Sample::Command, &push).any;
        got |= receive_all(&telemetry, Sample::Telemetry, &push).any;
        got |= receive_all(&applied, Sample::Applied, &push).any;
        receive_all(&joints, Sample::Joints, &push);
        receive_all(&daemon, Sample::Daemon, &push);
        if !receive_all(&hal, Sample::Hal, &push).queued {
            return Ok(());
        }
        if !got {
            // The state service buffers 4 samples (8 ms at 2 ms): poll well inside that.
            std::thread::sleep(Duration::from_micros(300));
        }
    }
    Ok(())
}

/// Where messages go: the recording and/or the live view.
struct Outputs {
    rec: Option<Recorder>,
    hub: Option<Arc<foxglove::Hub>>,
    errors: u64,
}

impl Outputs {
    fn wants(&self, ch: Ch, live: bool) -> bool {
        self.rec.is_some() || (live && self.hub.as_ref().is_some_and(|h| h.wants(ch)))
    }

    fn emit(&mut self, ch: Ch, log_ns: u64, pub_ns: u64, data: &[u8], live: bool) {
        if let Some(r) = &mut self.rec
            && let Err(e) = r.write(ch, log_ns, pub_ns, data)
        {
            self.errors += 1;
            if self.errors == 1 {
                eprintln!("chiron-monitor: cannot write the recording: {e:#}");
            }
        }
        if live && let Some(h) = &self.hub {
            h.publish(ch, log_ns, data);
        }
    }

    fn json(
        &mut self,
        ch: Ch,
        log_ns: u64,
        pub_ns: u64,
        live: bool,
        f: impl FnOnce() -> serde_json::Value,
    ) {
        if self.wants(ch, live) {
            let bytes = serde_json::to_vec(&f()).unwrap_or_default();
            self.emit(ch, log_ns, pub_ns, &bytes, live);
        }
    }

    fn log(&mut self, ns: u64, lvl: u8, name: &str, message: &str) {
        let now = monotonic_ns();
        self.json(Ch::Log, ns, now, true, || {
            convert::log(ns, lvl, name, message)
        });
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    anyhow::ensure!(
        cli.record.is_some() || cli.foxglove,
        "nothing to do: give --record FILE.mcap and/or --foxglove"
    );
    anyhow::ensure!(cli.decimation >= 1, "--decimation must be at least 1");
    anyhow::ensure!(
        cli.rt_prio.is_none_or(|p| (1..=50).contains(&p)),
        "--rt-prio must be 1..=50"
    );
    let rt_prio = cli.rt_prio;
    let names = ServiceNames::new(&cli.service_prefix);
    let (files, urdf) = gather_files(cli)?;
    let base_frame = convert::base_frame(&urdf);
    let (ev_tx, ev_rx) = std::sync::mpsc::channel();
    let params = Arc::new(params::Params::new(
        &cli.service_prefix,
        urdf,
        cli.decimation,
        ev_tx,
        Duration::from_secs_f64(cli.timeout.max(0.1)),
    ));
    let mut out = Outputs {
        rec: None,
        hub: None,
        errors: 0,
    };
    if let Some(path) = &cli.record {
        let mut r = Recorder::create(path)?;
        let now = monotonic_ns();
        for f in &files {
            r.attach(f, now)?;
        }
        out.rec = Some(r);
    }
    let mut port = None;
    if cli.foxglove {
        let (hub, p) = foxglove::start(&cli.bind, cli.port, channel_defs(), Arc::clone(&params))?;
        out.hub = Some(hub);
        port = Some(p);
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let (tx, rx): (SyncSender<Sample>, Receiver<Sample>) = sync_channel(1 << 16);
    let ready = Arc::new(AtomicBool::new(false));
    let drain_dropped = Arc::new(AtomicU64::new(0));
    let drain_thread = {
        let (stop, ready, dropped) = (
            Arc::clone(&stop),
            Arc::clone(&ready),
            Arc::clone(&drain_dropped),
        );
        std::thread::Builder::new()
            .name("monitor-drain".into())
            .spawn(move || drain(names, tx, stop, ready, dropped, rt_prio))?
    };
    while !ready.load(Ordering::Acquire) {
        if drain_thread.is_finished() {
            return match drain_thread.join() {
                Ok(Err(e)) => Err(e),
                _ => Err(anyhow::anyhow!("the subscriber thread ended")),
            };
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    println!(
        "{}",
        serde_json::json!({
            "event": "monitor_ready",
            "service_prefix": cli.service_prefix,
            "record": cli.record.as_ref().map(|p| p.display().to_string()),
            "foxglove_port": port,
        })
    );
    out.log(
        monotonic_ns(),
        level::INFO,
        "chiron-monitor",
        "monitor started",
    );

    let start = Instant::now();
    let mut joints = Joints::default();
    let mut joint_list: Option<JointList> = None;
    let mut last_seq: Option<(u64, u64)> = None; // (epoch, sequence)
    let mut first_seq = None;
    let mut gaps = 0u64;
    let mut last_stamp = 0u64;
    let mut stamps = vec![(u64::MAX, 0u64); 4096]; // sequence → stamp ring
    let mut state_n = 0u64;
    let mut cmd_n = 0u64;
    let mut tel_n = 0u64;
    let mut applied_n = 0u64;
    let mut prev_daemon: Option<(u32, u32, u32)> = None;
    let mut prev_hal: Option<(u32, u64)> = None;
    let stamp_of = |stamps: &[(u64, u64)], seq: u64, fallback: u64| {
        let e = stamps[(seq % 4096) as usize];
        if e.0 == seq { e.1 } else { fallback }
    };
    loop {
        if stop.load(Ordering::Relaxed)
            || cli
                .seconds
                .is_some_and(|s| start.elapsed().as_secs_f64() >= s)
        {
            break;
        }
        while let Ok(ev) = ev_rx.try_recv() {
            let ns = if last_stamp > 0 {
                last_stamp
            } else {
                monotonic_ns()
            };
            let msg = format!(
                "request via Foxglove: {} -> {}{}",
                ev.what,
                if ev.ok { "applied" } else { "refused: " },
                if ev.ok {
                    String::new()
                } else {
                    ev.answer.clone()
                }
            );
            out.log(
                ns,
                if ev.ok { level::INFO } else { level::WARNING },
                "request",
                &msg,
            );
        }
        let s = match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(s) => s,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let decim = params.decimation.load(Ordering::Relaxed).max(1) as u64;
        match s {
            Sample::State(st, recv) => {
                let h = st.header;
                let ns = h.stamp_ns;
                last_stamp = ns;
                stamps[(h.sequence % 4096) as usize] = (h.sequence, ns);
                if let Some((epoch, seq)) = last_seq
                    && epoch == h.hal_epoch
                    && h.sequence > seq + 1
                {
                    gaps += h.sequence - seq - 1;
                }
                last_seq = Some((h.hal_epoch, h.sequence));
                first_seq.get_or_insert(h.sequence);
                let live = state_n.is_multiple_of(decim);
                state_n += 1;
                out.emit(Ch::RawState, ns, recv, convert::raw_bytes(&*st), live);
                out.json(Ch::JointStates, ns, recv, live, || {
                    convert::joint_states(&st, &joints)
                });
                out.json(Ch::Imu, ns, recv, live, || convert::imu(&st));
                out.json(Ch::Tf, ns, recv, live, || {
                    convert::transforms(&st, &base_frame)
                });
                out.json(Ch::Torque, ns, recv, live, || {
                    convert::torques(&st, &joints)
                });
            }
            Sample::Command(c, recv) => {
                let ns = c.header.state_stamp_ns;
                let live = cmd_n.is_multiple_of(decim);
                cmd_n += 1;
                out.emit(Ch::RawCommand, ns, recv, convert::raw_bytes(&*c), live);
                out.json(Ch::JointCommands, ns, recv, live, || {
                    convert::joint_commands(&c, &joints)
                });
            }
            Sample::Telemetry(t, recv) => {
                let ns = stamp_of(&stamps, t.sequence, last_stamp);
                let live = tel_n.is_multiple_of(decim);
                tel_n += 1;
                out.json(Ch::Telemetry, ns, recv, live, || convert::telemetry(&t));
                for (leg, ch) in [Ch::Wrench1, Ch::Wrench2, Ch::Wrench3, Ch::Wrench4]
                    .into_iter()
                    .enumerate()
                {
                    out.json(ch, ns, recv, live, || {
                        convert::wrench(&t, leg, ns, &base_frame)
                    });
                }
            }
            Sample::Joints(j, recv) => {
                // The service keeps re-publishing the list; record it once per HAL epoch.
                if joint_list.is_some_and(|l| {
                    l.hal_epoch == j.hal_epoch && convert::raw_bytes(&l) == convert::raw_bytes(&*j)
                }) {
                    continue;
                }
                joints = Joints::from_list(&j);
                joint_list = Some(*j);
                let ns = if last_stamp > 0 { last_stamp } else { recv };
                out.emit(Ch::RawJoints, ns, recv, convert::raw_bytes(&*j), true);
                out.log(
                    ns,
                    level::INFO,
                    "hal",
                    &format!(
                        "joint list of HAL {} (epoch {:016x}): {} joints, period {} ns",
                        j.hal_kind(),
                        j.hal_epoch,
                        j.joint_count,
                        j.period_ns
                    ),
                );
            }
            Sample::Daemon(d, recv) => {
                let ns = d.stamp_ns;
                out.json(Ch::DaemonStatus, ns, recv, true, || {
                    convert::daemon_status(&d)
                });
                let now = (d.loop_state, d.hold_cause, d.hal_mode);
                if prev_daemon != Some(now) {
                    let cause = HoldCause::from_u32(d.hold_cause);
                    let lvl = if cause.is_fault() {
                        level::ERROR
                    } else {
                        level::INFO
                    };
                    out.log(
                        ns,
                        lvl,
                        "chirond",
                        &format!(
                            "loop {} hold cause {} HAL mode {}",
                            LoopState::from_u32(d.loop_state).as_str(),
                            cause.as_str(),
                            HalMode::from_u32(d.hal_mode).as_str()
                        ),
                    );
                    prev_daemon = Some(now);
                }
                let plugins = d.plugins[..(d.plugin_count as usize).min(d.plugins.len())]
                    .iter()
                    .map(|p| (decode_name(&p.name).to_string(), p.state == 1))
                    .collect();
                let changed = params.update_plugins(plugins);
                if let Some(h) = &out.hub {
                    h.publish_parameters(&changed);
                }
            }
            Sample::Applied(a, recv) => {
                // log time: the stamp of the state it applied at (the replay's key is the
                // state sequence inside the sample)
                let ns = stamp_of(&stamps, a.state_sequence, last_stamp.max(recv));
                applied_n += 1;
                out.emit(
                    Ch::RawAppliedRequests,
                    ns,
                    recv,
                    convert::raw_bytes(&*a),
                    true,
                );
                out.log(
                    ns,
                    level::INFO,
                    "request",
                    &format!(
                        "request kind {} applied at state {} ({})",
                        a.request.kind,
                        a.state_sequence,
                        if a.in_cycle != 0 {
                            "in its cycle"
                        } else {
                            "after its cycle"
                        }
                    ),
                );
            }
            Sample::Hal(h, recv) => {
                let ns = if last_stamp > 0 { last_stamp } else { recv };
                out.json(Ch::HalStatus, ns, recv, true, || convert::hal_status(&h));
                let now = (h.mode, h.safe_mode_entries);
                if prev_hal.is_some_and(|p| p != now) {
                    let mode = HalMode::from_u32(h.mode);
                    let lvl = if matches!(mode, HalMode::Normal) {
                        level::INFO
                    } else {
                        level::WARNING
                    };
                    out.log(
                        ns,
                        lvl,
                        "hal",
                        &format!(
                            "HAL mode {} (cause {}, safe-mode entries {})",
                            mode.as_str(),
                            chiron_ipc_types::HalCause::from_u32(h.cause).as_str(),
                            h.safe_mode_entries
                        ),
                    );
                }
                prev_hal = Some(now);
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = drain_thread.join();

    let defs = channel_defs();
    let counts: BTreeMap<String, u64> = match &out.rec {
        Some(r) => (0..CHANNEL_COUNT)
            .map(|i| (defs[i].topic.clone(), r.counts[i]))
            .collect(),
        None => BTreeMap::new(),
    };
    if let Some(mut r) = out.rec.take() {
        let mut meta = BTreeMap::new();
        meta.insert("schema_version".to_string(), SCHEMA_VERSION.to_string());
        meta.insert("service_prefix".to_string(), cli.service_prefix.clone());
        meta.insert(
            "recorder".to_string(),
            format!("chiron-monitor {}", env!("CARGO_PKG_VERSION")),
        );
        meta.insert(
            "log_time".to_string(),
            "the HAL's state stamp (CLOCK_MONOTONIC ns) of the cycle; commands: the stamp of the state they answer".to_string(),
        );
        meta.insert("state_sequence_gaps".to_string(), gaps.to_string());
        meta.insert("applied_requests".to_string(), applied_n.to_string());
        // what `chiron-replay` needs to rebuild the daemon: which attachment is chirond's
        // configuration, and the folder relative attachment names are taken from
        meta.insert(
            "daemon_config".to_string(),
            cli.config
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
        );
        meta.insert(
            "cwd".to_string(),
            std::env::current_dir()
                .map(|d| d.display().to_string())
                .unwrap_or_default(),
        );
        meta.insert(
            "first_state_sequence".to_string(),
            first_seq.map(|s| s.to_string()).unwrap_or_default(),
        );
        meta.insert(
            "last_state_sequence".to_string(),
            last_seq.map(|s| s.1.to_string()).unwrap_or_default(),
        );
        if let Some(j) = &joint_list {
            meta.insert("hal_kind".to_string(), j.hal_kind().to_string());
            meta.insert("hal_epoch".to_string(), format!("{:016x}", j.hal_epoch));
            meta.insert("period_ns".to_string(), j.period_ns.to_string());
            meta.insert("joint_names".to_string(), joints.names.join(","));
        }
        r.metadata("chiron", meta)?;
        r.finish()?;
    }
    let (ws_sent, ws_dropped) = out
        .hub
        .as_ref()
        .map(|h| {
            (
                h.sent.load(Ordering::Relaxed),
                h.dropped.load(Ordering::Relaxed),
            )
        })
        .unwrap_or((0, 0));
    println!(
        "{}",
        serde_json::json!({
            "event": "monitor_exit",
            "states": state_n, "commands": cmd_n, "telemetry": tel_n,
            "applied_requests": applied_n,
            "state_sequence_gaps": gaps,
            "first_state_sequence": first_seq, "last_state_sequence": last_seq.map(|s| s.1),
            "queue_dropped": drain_dropped.load(Ordering::Relaxed),
            "write_errors": out.errors,
            "ws_sent": ws_sent, "ws_dropped": ws_dropped,
            "counts": counts,
        })
    );
    anyhow::ensure!(
        out.errors == 0,
        "{} messages could not be written",
        out.errors
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controller_files_a_configuration_names_are_found() {
        let dir = std::env::temp_dir().join(format!("chiron-monitor-ctl-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("ctl")).unwrap();
        std::fs::write(
            dir.join("ctl/susp.yaml"),
            "stack_path: stack.yaml\nattitude_path: att.yaml\n",
        )
        .unwrap();
        let v: serde_yaml::Value = serde_yaml::from_str(
            "plugins:\n  a: {type: impedance_control, params: {config: ctl/susp.yaml}}\n  b: {type: impedance_control, params: {config: ctl/susp.yaml, stab_controller_path: /abs/att2.yaml}}\n  c: {type: homing}\n",
        )
        .unwrap();
        let rel = |p: &str| dir.join(p);
        let files = controller_files(&v, &rel);
        let has = |p: PathBuf| files.contains(&p);
        assert!(has(dir.join("ctl/susp.yaml")), "{files:?}");
        assert!(has(dir.join("ctl/stack.yaml")), "{files:?}");
        assert!(has(dir.join("ctl/att.yaml")), "{files:?}");
        assert!(has(PathBuf::from("/abs/att2.yaml")), "{files:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
