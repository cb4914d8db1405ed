//! Fresh feedback, the IMU node, several buses, bus-off and position limits, in one process
//! (virtual drives and the CAN backend over the UDP frame bus).

mod common;

use std::sync::atomic::Ordering;
use std::time::Duration;

use chiron_can_hal::CanBackend;
use chiron_can_hal::backend::master_connector;
use chiron_can_hal::mapping::CanConfig;
use chiron_can_hal::master::{DriveIssue, DrivePhase};
use chiron_can_hal::transport::BusSpec;
use chiron_can_hal::virtual_drive::{DriveParams, Injection, VirtualBus};
use chiron_hal::RobotBackend;
use chiron_ipc_types::{joint_status, state_flags};
use common::*;

const N: usize = 4;

fn hold(_: usize) -> chiron_ipc_types::JointSetpoint {
    impedance(0.1, 60.0, 6.0)
}

const IMU: &str = "imu: { node_id: 100 }\n";

#[test]
fn a_drive_whose_txpdos_stop_is_stale_and_the_hal_safe_while_the_others_stay_fresh() {
    // K large: staleness (3 cycles) must act long before the drive counts as lost
    let Rig {
        vbus, mut b, mut l, ..
    } = enabled_rig(N, "missed_cycles_limit: 200\nstale_cycles: 3\n", &hold);
    for i in 0..N {
        assert!(!b.is_stale(i));
        assert_eq!(l.state.joints[i].status & joint_status::STALE, 0);
        assert_ne!(l.state.joints[i].status & joint_status::ENABLED, 0);
    }
    let seq_before = b.feedback().drives()[2].rx_seq;
    vbus.inject(Injection::StopTxPdo(3));
    let took = l.until(&mut b, &hold, Duration::from_secs(1), &mut |_, s| {
        s.joints[2].status & joint_status::STALE != 0
    });
    let took = took.expect("joint 3 never flagged stale");
    eprintln!("joint 3 stale after {took} HAL cycles");
    // stale after more than 3 cycles without feedback (+1 for the feedback's own latency,
    // +2 for a bus thread delayed on this loaded machine)
    assert!((3..=6).contains(&took), "stale after {took} cycles");
    let s = &l.state;
    assert_eq!(
        s.joints[2].status & joint_status::ENABLED,
        0,
        "a stale joint is not ENABLED"
    );
    assert!(b.requires_safe_mode(), "the HAL goes safe on a stale joint");
    for i in [0, 1, 3] {
        assert_eq!(
            s.joints[i].status & joint_status::STALE,
            0,
            "joint {i} fresh"
        );
        assert_ne!(
            s.joints[i].status & joint_status::ENABLED,
            0,
            "joint {i} enabled"
        );
    }
    // the drive is not lost (K = 200): its phase stays Enabled, only its feedback is old
    let fb = b.feedback().drives()[2];
    assert_eq!(fb.phase, DrivePhase::Enabled);
    assert!(fb.rx_seq <= seq_before + 1, "{fb:?}");
    vbus.inject(Injection::ResumeTxPdo(3));
    assert!(
        l.until(&mut b, &hold, Duration::from_secs(1), &mut |b, _| !b
            .requires_safe_mode())
            .is_some(),
        "fresh again"
    );
    assert_eq!(l.state.joints[2].status & joint_status::STALE, 0);
}

#[test]
fn the_imu_is_valid_only_while_its_readings_arrive() {
    let dev = device_transport("127.0.0.1:0");
    let (cfg, joints) = config(N, dev.local_addr(), IMU);
    let imu = cfg.resolve_imu("test").unwrap();
    let vbus = VirtualBus::spawn_rt(
        Box::new(dev),
        joints.iter().cloned().map(DriveParams::for_joint).collect(),
        imu,
        DRIVES_FIFO,
    );
    let mut b = backend(&cfg, joints);
    let mut l = Loop::new();
    assert!(
        l.until(
            &mut b,
            &hold,
            Duration::from_secs(5),
            &mut |b, s| all_enabled(b) && s.header.flags & state_flags::IMU_VALID != 0
        )
        .is_some(),
        "IMU never valid"
    );
    let s = &l.state;
    assert!(
        (s.imu.linear_acceleration[2] - 9.81).abs() < 0.05,
        "{:?}",
        s.imu
    );
    let qn: f64 = s.imu.orientation_xyzw.iter().map(|v| v * v).sum();
    assert!((qn - 1.0).abs() < 1e-6);
    assert!(vbus.stats().imu_sent.load(Ordering::Relaxed) > 0);

    vbus.inject(Injection::SilenceImu);
    let took = l
        .until(&mut b, &hold, Duration::from_secs(1), &mut |_, s| {
            s.header.flags & state_flags::IMU_VALID == 0
        })
        .expect("IMU still valid while silent");
    assert!(took <= 4, "invalid after {took} cycles");
    // it stays invalid: no reading arrives, and the block is neutral, not the last reading
    for _ in 0..50 {
        l.step(&mut b, &hold);
        b.read_state(&mut l.state);
        assert_eq!(l.state.header.flags & state_flags::IMU_VALID, 0);
        assert_eq!(l.state.imu.linear_acceleration, [0.0; 3]);
    }
    assert!(b.counters().imu_missed.load(Ordering::Relaxed) >= 50);
    // the drives are unaffected by the IMU
    assert!(all_enabled(&mut b));
    vbus.inject(Injection::ResumeImu);
    assert!(
        l.until(&mut b, &hold, Duration::from_secs(2), &mut |_, s| s
            .header
            .flags
            & state_flags::IMU_VALID
            != 0)
            .is_some(),
        "IMU not valid again"
    );
}

#[test]
fn two_buses_each_with_its_sync_are_gathered_into_one_state() {
    let d0 = device_transport("127.0.0.1:0");
    let d1 = device_transport("127.0.0.1:0");
    let mut text = format!(
        "buses:\n  - {{ name: a, interface: \"udp://{}\" }}\n  - {{ name: b, interface: \"udp://{}\" }}\ngather_deadline_us: 1500\nimu: {{ bus: b, node_id: 100 }}\njoints:\n",
        d0.local_addr(),
        d1.local_addr()
    );
    for i in 1..=6 {
        text.push_str(&format!(
            "  - {{ name: j{i}, node_id: {i}, bus: {}, counts_per_rad: 100000, rated_torque_nm: 20, effort_max: 80, velocity_max: 10, position_min: -3, position_max: 3 }}\n",
            if i <= 3 { "a" } else { "b" }
        ));
    }
    let cfg = CanConfig::from_yaml(&text, "two.yaml").unwrap();
    let joints = cfg.resolve(None, "two.yaml").unwrap();
    let imu = cfg.resolve_imu("two.yaml").unwrap();
    let loads = chiron_can_hal::bandwidth::check(&cfg, &joints, imu.as_ref()).unwrap();
    assert_eq!(loads.len(), 2);
    let params = |b: usize| DriveParams::for_bus(&joints, b);
    let v0 = VirtualBus::spawn_rt(Box::new(d0), params(0), None, DRIVES_FIFO);
    let v1 = VirtualBus::spawn_rt(Box::new(d1), params(1), imu.clone(), DRIVES_FIFO);
    let connectors = cfg
        .bus_list()
        .iter()
        .map(|b| master_connector(BusSpec::parse(&b.interface).unwrap()))
        .collect();
    let mut b = CanBackend::start_buses(&cfg, joints, imu, connectors).unwrap();
    let mut l = Loop::new();
    let targets = [0.3, -0.2, 0.5, -0.4, 0.2, 0.6];
    let home = |i: usize| impedance(targets[i], 300.0, 30.0);
    assert!(
        l.until_enabled(&mut b, &home, Duration::from_secs(6))
            .is_some(),
        "not all enabled"
    );
    let reached = l.until(&mut b, &home, Duration::from_secs(5), &mut |_, s| {
        at_targets(s, &targets) && s.header.flags & state_flags::IMU_VALID != 0
    });
    assert!(reached.is_some(), "{:?}", l.positions(6));
    let (s0, s1) = (
        v0.stats().syncs.load(Ordering::Relaxed),
        v1.stats().syncs.load(Ordering::Relaxed),
    );
    assert!(s0 > 100 && s1 > 100, "each bus has its own SYNC: {s0} {s1}");
    // one SYNC per HAL cycle on each bus
    let cycles = l.cycles;
    assert!(s0 <= cycles + 5 && s1 <= cycles + 5, "{s0} {s1} {cycles}");
}

#[test]
fn bus_off_is_detected_and_the_bus_recovers() {
    let Rig {
        vbus, mut b, mut l, ..
    } = enabled_rig(N, "", &hold);
    vbus.inject(Injection::BusOff);
    assert!(
        l.until(&mut b, &hold, Duration::from_secs(1), &mut |b, _| b
            .counters()
            .bus_off
            .load(Ordering::Relaxed)
            == 1)
            .is_some(),
        "bus-off not detected"
    );
    assert!(
        b.requires_safe_mode()
            || b.feedback()
                .drives()
                .iter()
                .any(|d| d.issue == DriveIssue::BusLost)
    );
    assert!(b.counters().error_frames.load(Ordering::Relaxed) >= 1);
    assert!(
        l.until_enabled(&mut b, &hold, Duration::from_secs(5))
            .is_some(),
        "no recovery after bus-off: {:?}",
        b.feedback().drives()
    );
    assert!(b.counters().reconnects.load(Ordering::Relaxed) >= 1);
}

#[test]
fn position_mode_targets_are_clamped_to_the_joint_limits() {
    // beyond the ±3 rad limits of the test mapping
    let far = |i: usize| impedance(if i.is_multiple_of(2) { 5.0 } else { -7.0 }, 1.0, 0.0);
    let Rig {
        vbus: _d,
        mut b,
        mut l,
        ..
    } = enabled_rig(N, "mode: position\n", &far);
    l.until(&mut b, &far, Duration::from_secs(3), &mut |_, _| false);
    for i in 0..N {
        let q = l.state.joints[i].position;
        assert!(
            q.abs() <= 3.0 + 1e-3,
            "joint {i} at {q} beyond its 3 rad limit"
        );
        assert!(q.abs() > 2.9, "joint {i} at {q}: did not go to its limit");
    }
}
