//! The bus cycle allocates nothing: a counting allocator (counting only on the thread that runs
//! [`Master::cycle`]) over 500 steady-state cycles against virtual drives and the IMU node.

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use chiron_can_hal::master::{BusCounters, BusTargets, DrivePhase, Master, MasterSettings};
use chiron_can_hal::transport::{BusSpec, Role};
use chiron_can_hal::virtual_drive::{DriveParams, VirtualBus};
use chiron_rt::alloc_count::{CountingAlloc, Scope};
use common::*;

// only the allocations and frees of the thread that switched counting on count
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new(Scope::Thread).counting_frees();

#[test]
fn a_steady_state_bus_cycle_allocates_nothing() {
    let dev = device_transport("127.0.0.1:0");
    let (cfg, joints) = config(6, dev.local_addr(), "imu: { node_id: 100 }\n");
    let imu = cfg.resolve_imu("t").unwrap();
    let _vbus = VirtualBus::spawn_with_imu(
        Box::new(dev),
        joints.iter().cloned().map(DriveParams::for_joint).collect(),
        imu.clone(),
    );
    let spec = BusSpec::parse(&cfg.bus).unwrap();
    let mut m = Master::new(
        MasterSettings::for_bus(&cfg, 0, imu.as_ref()),
        &joints,
        Box::new(move || spec.open(Role::Master)),
        Arc::new(BusCounters::default()),
    );
    let mut t = BusTargets::default();
    let start = Instant::now();
    while !(m
        .feedback()
        .drives()
        .iter()
        .all(|d| d.phase == DrivePhase::Enabled)
        && m.feedback().imu.rx_seq == t.seq)
    {
        assert!(start.elapsed() < Duration::from_secs(10), "not enabled");
        t.seq += 1;
        m.cycle(&t, 0);
        std::thread::sleep(Duration::from_millis(2));
    }
    // the counter counts: one allocation and one free on this thread
    ALLOC.start();
    drop(std::hint::black_box(Vec::<u8>::with_capacity(8)));
    ALLOC.stop();
    assert_eq!(ALLOC.take(), 2);
    // the event ring is never drained here: pushing into it must not allocate either
    ALLOC.start();
    for _ in 0..500 {
        t.seq += 1;
        for j in t.joints.iter_mut() {
            j.tau = 0.5;
        }
        m.cycle(&t, 0);
        std::thread::sleep(Duration::from_millis(1));
    }
    ALLOC.stop();
    let fb = m.feedback();
    assert!(
        fb.drives()
            .iter()
            .all(|d| d.phase == DrivePhase::Enabled && d.rx_seq + 3 >= t.seq)
    );
    assert_eq!(ALLOC.count(), 0, "allocations in 500 bus cycles");
}
