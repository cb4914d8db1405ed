//! Bench binary: the CAN backend run as the HAL runtime runs it (read → set-points → advance,
//! paced with absolute sleeps at 2 ms, SCHED_FIFO 70 on this thread, the bus threads at the
//! mapping's SCHED_FIFO 80) against 37 virtual drives + the IMU node on 4 buses over the UDP
//! frame bus, for `CHIRON_BENCH_SECONDS` seconds (default 30) after 2 s of warm-up. Prints
//! histograms (p50/p90/p99/p99.9/max) of the cycle start jitter (actual − scheduled wake-up)
//! and of SYNC → last TxPDO per bus cycle (every bus's samples, and per HAL cycle the slowest
//! bus), µs; and the bandwidth figures this 4-bus mapping would need on real CAN buses.
//!
//! `cargo bench -p chiron-can-hal --bench cycle_jitter` (as root for SCHED_FIFO);
//! `CHIRON_BENCH_DRIVES_FIFO=60` runs the emulated drives at SCHED_FIFO 60.

use std::time::{Duration, Instant};

use chiron_can_hal::CanConfig;
use chiron_can_hal::backend::{CanBackend, master_connector};
use chiron_can_hal::mapping::BusConfig;
use chiron_can_hal::transport::{BusSpec, UdpTransport};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use chiron_hal::RobotBackend;
use chiron_ipc_types::{JointMode, JointSetpoint, RobotState, state_flags};
use hdrhistogram::Histogram;

const BUSES: usize = 4;

fn main() {
    let secs: f64 = std::env::var("CHIRON_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30.0);
    let mut cfg = CanConfig::builtin();
    let mut devs = Vec::new();
    cfg.buses.clear();
    for b in 0..BUSES {
        let dev = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        cfg.buses.push(BusConfig {
            name: format!("b{b}"),
            interface: format!("udp://{}", dev.local_addr()),
            bitrate: 1_000_000,
            core: None,
        });
        devs.push(dev);
    }
    for (i, j) in cfg.joints.iter_mut().enumerate() {
        j.bus = Some(format!("b{}", i % BUSES));
    }
    cfg.imu
        .as_mut()
        .expect("the shipped mapping has an IMU")
        .bus = Some(format!("b{}", BUSES - 1));
    let model: Vec<_> =
        chiron_hal::robot::joints_from_urdf_str(chiron_hal::defaults::DEFAULT_URDF, "built-in")
            .unwrap()
            .iter()
            .map(chiron_can_hal::mapping::ModelJoint::from)
            .collect();
    let joints = cfg.resolve(Some(&model), "bench").unwrap();
    let imu = cfg.resolve_imu("bench").unwrap();
    let n = joints.len();
    println!("CAN HAL bench: {n} virtual drives + IMU on {BUSES} UDP buses, period 2 ms, {secs} s");
    println!("bandwidth this mapping would need on classic CAN (not checked over UDP):");
    for l in chiron_can_hal::bandwidth::bus_loads(&cfg, &joints, imu.as_ref()) {
        println!("  {}", l.describe(cfg.period_us));
    }
    // CHIRON_BENCH_DRIVES_FIFO=PRIO runs the emulated drives at SCHED_FIFO (they stand for
    // drives with their own controllers); default: normal scheduling
    let drives_fifo: Option<i32> = std::env::var("CHIRON_BENCH_DRIVES_FIFO")
        .ok()
        .and_then(|s| s.parse().ok());
    println!("emulated drives: {drives_fifo:?} (SCHED_FIFO priority, None = normal scheduling)");
    let mut vbuses = Vec::new();
    let mut connectors = Vec::new();
    for (b, dev) in devs.into_iter().enumerate() {
        let params = joints
            .iter()
            .filter(|j| j.bus == b)
            .cloned()
            .map(DriveParams::for_joint)
            .collect();
        vbuses.push(VirtualBus::spawn_rt(
            Box::new(dev),
            params,
            imu.clone().filter(|i| i.bus == b),
            drives_fifo,
        ));
        connectors.push(master_connector(
            BusSpec::parse(&cfg.buses[b].interface).unwrap(),
        ));
    }
    let mut b = CanBackend::start_buses(&cfg, joints, imu, connectors).unwrap();
    for w in chiron_rt::thread::apply(&chiron_rt::thread::RtRequest {
        fifo_priority: Some(70),
        core_id: None,
        lock_memory: true,
        prefault_stack_bytes: 256 * 1024,
    }) {
        println!("warning: {w}");
    }
    let (policy, prio) = chiron_rt::thread::current_policy();
    println!(
        "control thread: {} priority {prio}; bus threads: SCHED_FIFO {} (mapping)",
        if policy == libc::SCHED_FIFO {
            "SCHED_FIFO"
        } else {
            "SCHED_OTHER"
        },
        cfg.bus_fifo_priority
    );
    // SAFETY: RobotState is plain old data; all-zero is valid.
    let mut state: RobotState = unsafe { std::mem::zeroed() };
    let sp = JointSetpoint {
        mode: JointMode::Impedance as u32,
        reserved: 0,
        tau_ff: 0.0,
        q_ref: 0.0,
        qd_ref: 0.0,
        kp: 50.0,
        kd: 5.0,
    };
    let sps = vec![sp; n];
    let period = Duration::from_millis(2);
    let hist = || Histogram::<u64>::new_with_bounds(1, 100_000_000, 3).unwrap();
    let (mut jitter, mut latency, mut slowest) = (hist(), hist(), hist());
    let mut incomplete = 0u64;
    let mut imu_invalid = 0u64;
    let mut next = Instant::now() + period;
    let ready_by = Instant::now() + Duration::from_secs(20);
    while b.requires_safe_mode() && Instant::now() < ready_by {
        b.read_state(&mut state);
        b.advance(&sps, 0.002);
        std::thread::sleep(period);
    }
    assert!(!b.requires_safe_mode(), "drives not enabled in 20 s");
    let warmup_until = Instant::now() + Duration::from_secs(2);
    let end = warmup_until + Duration::from_secs_f64(secs);
    let mut last_cycle = [0u64; BUSES];
    let mut measured = 0u64;
    let mut safe_cycles = 0u64;
    while Instant::now() < end {
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(next).as_nanos() as u64;
        b.read_state(&mut state);
        if woke > warmup_until {
            jitter.record(late.max(1)).unwrap();
            measured += 1;
            if b.requires_safe_mode() {
                safe_cycles += 1;
            }
            if state.header.flags & state_flags::IMU_VALID == 0 {
                imu_invalid += 1;
            }
            let mut worst = 0u64;
            let mut all = true;
            for (k, lc) in last_cycle.iter_mut().enumerate() {
                let fb = *b.bus_feedback(k);
                if fb.cycle != *lc {
                    if fb.all_in {
                        latency.record(fb.sync_to_last_txpdo_ns.max(1)).unwrap();
                        worst = worst.max(fb.sync_to_last_txpdo_ns);
                    } else {
                        incomplete += 1;
                        all = false;
                    }
                }
                *lc = fb.cycle;
            }
            if all && worst > 0 {
                slowest.record(worst).unwrap();
            }
        }
        b.advance(&sps, 0.002);
        next += period;
        if Instant::now() > next + period {
            next = Instant::now() + period; // overrun: re-anchor like the runtime
        }
    }
    let us = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    println!("{measured} HAL cycles measured");
    for (name, h) in [
        ("cycle start jitter", &jitter),
        ("SYNC -> last TxPDO (each bus)", &latency),
        ("SYNC -> last TxPDO (slowest bus)", &slowest),
    ] {
        println!(
            "{name:>34}: p50 {:8.1} us  p90 {:8.1} us  p99 {:8.1} us  p99.9 {:8.1} us  max {:8.1} us  (n {})",
            us(h, 0.5),
            us(h, 0.9),
            us(h, 0.99),
            us(h, 0.999),
            h.max() as f64 / 1000.0,
            h.len()
        );
    }
    println!(
        "bus cycles whose TxPDOs (or IMU PDOs) missed the {} us gather deadline: {incomplete}",
        cfg.gather_deadline_us
    );
    println!("HAL cycles in safe mode (a stale joint or a lost drive): {safe_cycles}");
    println!("HAL cycles without a valid IMU reading: {imu_invalid}");
    let malformed: u64 = (0..BUSES)
        .map(|k| {
            b.bus_counters(k)
                .malformed_frames
                .load(std::sync::atomic::Ordering::Relaxed)
        })
        .sum();
    println!("malformed frames: {malformed}");
    drop(vbuses);
}
