//! Bench binary: the CAN backend run as the HAL runtime runs it (read → set-points → advance,
//! paced with absolute sleeps at 2 ms) against 37 virtual drives over the UDP frame bus, for
//! `CHIRON_BENCH_SECONDS` seconds (default 5). Prints histograms of the cycle start jitter
//! (actual − scheduled wake-up) and of SYNC → last TxPDO latency, µs.

use std::time::{Duration, Instant};

use chiron_can_hal::CanConfig;
use chiron_can_hal::backend::{CanBackend, master_connector};
use chiron_can_hal::transport::{BusSpec, UdpTransport};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use chiron_hal::RobotBackend;
use chiron_ipc_types::{JointMode, JointSetpoint, RobotState};
use hdrhistogram::Histogram;

fn main() {
    let secs: f64 = std::env::var("CHIRON_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0);
    let dev = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let addr = dev.local_addr();
    let mut cfg = CanConfig::builtin();
    cfg.bus = format!("udp://{addr}");
    let model: Vec<_> =
        chiron_hal::robot::joints_from_urdf_str(chiron_hal::defaults::DEFAULT_URDF, "built-in")
            .unwrap()
            .iter()
            .map(chiron_can_hal::mapping::ModelJoint::from)
            .collect();
    let joints = cfg.resolve(Some(&model), "built-in").unwrap();
    let n = joints.len();
    let _vbus = VirtualBus::spawn(
        Box::new(dev),
        joints.iter().cloned().map(DriveParams::for_joint).collect(),
    );
    let mut b = CanBackend::start(
        &cfg,
        joints,
        master_connector(BusSpec::parse(&cfg.bus).unwrap()),
    )
    .unwrap();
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
    let mut jitter = Histogram::<u64>::new_with_bounds(1, 100_000_000, 3).unwrap();
    let mut latency = Histogram::<u64>::new_with_bounds(1, 100_000_000, 3).unwrap();
    let mut incomplete = 0u64;
    let mut next = Instant::now() + period;
    let warmup_until = Instant::now() + Duration::from_secs(2);
    let end = warmup_until + Duration::from_secs_f64(secs);
    let mut last_cycle = 0u64;
    let mut measured = 0u64;
    while Instant::now() < end {
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(next).as_nanos() as u64;
        b.read_state(&mut state);
        let fb = *b.feedback();
        if woke > warmup_until && !b.requires_safe_mode() {
            jitter.record(late.max(1)).unwrap();
            if fb.cycle != last_cycle {
                if fb.all_in {
                    latency.record(fb.sync_to_last_txpdo_ns.max(1)).unwrap();
                } else {
                    incomplete += 1;
                }
                measured += 1;
            }
        }
        last_cycle = fb.cycle;
        b.advance(&sps, 0.002);
        next += period;
        if Instant::now() > next + period {
            next = Instant::now() + period; // overrun: re-anchor like the runtime
        }
    }
    let us = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    println!("CAN HAL over UDP, {n} virtual drives, period 2 ms, {measured} cycles measured");
    for (name, h) in [
        ("cycle start jitter", &jitter),
        ("SYNC -> last TxPDO", &latency),
    ] {
        println!(
            "{name:>20}: p50 {:8.1} us  p90 {:8.1} us  p99 {:8.1} us  p99.9 {:8.1} us  max {:8.1} us",
            us(h, 0.5),
            us(h, 0.9),
            us(h, 0.99),
            us(h, 0.999),
            h.max() as f64 / 1000.0
        );
    }
    println!("cycles whose TxPDOs missed the 1 ms gather deadline: {incomplete}");
    println!(
        "malformed frames: {}",
        b.counters()
            .malformed_frames
            .load(std::sync::atomic::Ordering::Relaxed)
    );
}
