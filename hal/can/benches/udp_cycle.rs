//! Criterion: one bus cycle of the master over the UDP frame bus with virtual drives in the
//! same process — RxPDOs + SYNC out, every drive's two TxPDOs back. The time per iteration is
//! the SYNC → last TxPDO latency plus the master's own work.

use std::sync::Arc;
use std::time::{Duration, Instant};

use chiron_can_hal::mapping::CanConfig;
use chiron_can_hal::master::{BusCounters, BusTargets, DrivePhase, Master, MasterSettings};
use chiron_can_hal::transport::{BusSpec, Role, UdpTransport};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use criterion::{Criterion, criterion_group, criterion_main};

fn setup(n: usize) -> (VirtualBus, Master) {
    let dev = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let addr = dev.local_addr();
    let mut text = format!(
        "bus: udp://{addr}\ngather_deadline_us: 5000\nmissed_cycles_limit: 1000000\nheartbeat_timeout_ms: 3600000\ndrive_heartbeat_consumer_ms: 0\njoints:\n"
    );
    for i in 1..=n {
        text.push_str(&format!(
            "  - {{ name: j{i}, node_id: {i}, counts_per_rad: 100000, rated_torque_nm: 20, effort_max: 80, velocity_max: 10, position_min: -3, position_max: 3 }}\n"
        ));
    }
    let cfg = CanConfig::from_yaml(&text, "bench").unwrap();
    let joints = cfg.resolve(None, "bench").unwrap();
    let vbus = VirtualBus::spawn(
        Box::new(dev),
        joints
            .iter()
            .cloned()
            .map(|j| {
                // criterion pauses between phases: no drive-side watchdog here (no SYNC
                // watchdog by default, heartbeat consumer off in the mapping above)
                DriveParams::for_joint(j)
            })
            .collect(),
    );
    let spec = BusSpec::parse(&cfg.bus).unwrap();
    let mut m = Master::new(
        MasterSettings::from_config(&cfg),
        &joints,
        Box::new(move || spec.open(Role::Master)),
        Arc::new(BusCounters::default()),
    );
    let t = BusTargets::default();
    let start = Instant::now();
    while !m
        .feedback()
        .drives()
        .iter()
        .all(|d| d.phase == DrivePhase::Enabled)
    {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "drives not enabled"
        );
        m.cycle(&t, 0);
        std::thread::sleep(Duration::from_millis(2));
    }
    (vbus, m)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("udp_sync_to_last_txpdo");
    for n in [4usize, 37] {
        let (_vbus, mut m) = setup(n);
        let mut t = BusTargets::default();
        let (mut cycles, mut incomplete) = (0u64, 0u64);
        g.bench_function(format!("{n}_drives"), |b| {
            b.iter(|| {
                t.seq += 1;
                m.cycle(&t, 0);
                cycles += 1;
                incomplete += u64::from(!m.feedback().all_in);
            })
        });
        eprintln!("{n} drives: {incomplete} of {cycles} cycles missed some TxPDO within 5 ms");
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
