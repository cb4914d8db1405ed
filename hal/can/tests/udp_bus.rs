//! The CAN backend against virtual drives over the UDP frame bus, in one process: homing,
//! drives vanishing and returning, an injected drive fault, garbage on the bus.

mod common;

use std::sync::atomic::Ordering;
use std::time::Duration;

use chiron_can_hal::master::{DriveIssue, DrivePhase};
use chiron_can_hal::virtual_drive::{ERR_OVER_CURRENT, Injection};
use chiron_hal::RobotBackend;
use chiron_ipc_types::{HalStatus, joint_status};
use common::*;

const N: usize = 4;
const Q_REF: [f64; N] = [0.4, -0.3, 0.8, -0.6];

fn home(i: usize) -> chiron_ipc_types::JointSetpoint {
    impedance(Q_REF[i], 60.0, 6.0)
}

fn status(b: &chiron_can_hal::CanBackend) -> HalStatus {
    // SAFETY: HalStatus is plain old data; all-zero is valid.
    let mut s: HalStatus = unsafe { std::mem::zeroed() };
    b.fill_status(&mut s);
    s
}

#[test]
fn drives_are_configured_enabled_and_homed() {
    let Rig {
        vbus: _drives,
        mut b,
        mut l,
        ..
    } = rig(N, "");
    assert!(b.requires_safe_mode(), "safe until every drive is enabled");
    let took = l.until_enabled(&mut b, &home, Duration::from_secs(5));
    assert!(
        took.is_some(),
        "drives not enabled in 5 s: {:?}",
        b.feedback().drives()
    );
    // homing: every joint reaches its target
    let reached = l.until(&mut b, &home, Duration::from_secs(5), &mut |_, s| {
        at_targets(s, &Q_REF) && (0..N).all(|i| s.joints[i].velocity.abs() < 0.05)
    });
    assert!(
        reached.is_some(),
        "targets not reached: {:?}",
        l.positions(N)
    );
    for i in 0..N {
        assert_eq!(
            l.state.joints[i].status & joint_status::ENABLED,
            joint_status::ENABLED
        );
    }
    let s = status(&b);
    assert_eq!((s.malformed_frames, s.drive_faults), (0, 0));
}

#[test]
fn vanished_drives_make_the_hal_safe_within_k_cycles_and_it_recovers() {
    let Rig {
        addr,
        cfg,
        joints,
        vbus,
        mut b,
        mut l,
    } = enabled_rig(N, "", &home);
    let k = cfg.missed_cycles_limit as u64;
    l.until(&mut b, &home, Duration::from_millis(200), &mut |_, _| false);

    vbus.stop(); // like killing the process: no goodbye
    // K counts bus cycles (on a loaded machine the bus thread may coalesce two periods)
    let c0 = b.feedback().cycle;
    let loops = l.until(&mut b, &home, Duration::from_secs(2), &mut |b, _| {
        b.requires_safe_mode()
    });
    assert!(loops.is_some(), "HAL never became safe");
    let cycles = b.feedback().cycle - c0;
    assert!(
        cycles <= k + 1,
        "safe only after {cycles} bus cycles (K = {k})"
    );
    // safe first because the feedback went stale (stale_cycles 3 < K 5); lost at K
    b.read_state(&mut l.state);
    for i in 0..N {
        assert_ne!(
            l.state.joints[i].status & joint_status::STALE,
            0,
            "joint {i} stale"
        );
    }
    assert!(
        l.until(&mut b, &home, Duration::from_secs(1), &mut |b, _| {
            b.feedback()
                .drives()
                .iter()
                .all(|d| d.phase == DrivePhase::Lost)
        })
        .is_some(),
        "drives not lost"
    );
    let cycles = b.feedback().cycle - c0;
    assert!(
        cycles <= k + 2,
        "lost only after {cycles} bus cycles (K = {k})"
    );
    l.step(&mut b, &home);
    b.read_state(&mut l.state);
    for i in 0..N {
        assert_eq!(
            l.state.joints[i].status & joint_status::FAULT,
            joint_status::FAULT,
            "joint {i}"
        );
        assert_eq!(l.state.joints[i].status & joint_status::ENABLED, 0);
    }
    assert!(
        b.feedback()
            .drives()
            .iter()
            .all(|d| d.phase == DrivePhase::Lost && d.issue == DriveIssue::MissedPdos)
    );
    assert_eq!(status(&b).drive_faults, N as u64);

    // they come back on the same port: boot-up → reconfiguration → enabled again
    let dev = device_transport(&addr.to_string());
    let _vbus = drives(dev, &joints);
    let back = l.until_enabled(&mut b, &home, Duration::from_secs(5));
    assert!(back.is_some(), "no recovery: {:?}", b.feedback().drives());
    assert_eq!(status(&b).drive_faults, 0);
}

#[test]
fn an_injected_drive_fault_disables_that_joint_and_is_reported() {
    let Rig {
        vbus, mut b, mut l, ..
    } = enabled_rig(N, "", &home);

    vbus.inject(Injection::OverCurrent(2)); // joint index 1
    let took = l.until(&mut b, &home, Duration::from_secs(1), &mut |b, _| {
        b.requires_safe_mode()
    });
    assert!(took.is_some_and(|c| c <= 5), "fault not seen: {took:?}");
    l.until(&mut b, &home, Duration::from_millis(20), &mut |_, _| false);
    b.read_state(&mut l.state);
    assert_eq!(l.state.joints[1].status, joint_status::FAULT);
    for i in [0, 2, 3] {
        assert_eq!(
            l.state.joints[i].status,
            joint_status::ENABLED,
            "joint {i} must stay enabled"
        );
    }
    let d = b.feedback().drives()[1];
    assert_eq!(
        (d.phase, d.issue, d.error_code),
        (
            DrivePhase::Faulted,
            DriveIssue::DriveFault(ERR_OVER_CURRENT),
            ERR_OVER_CURRENT
        )
    );
    assert_eq!(status(&b).drive_faults, 1);
    // manual policy: the fault stays until a reset is asked for
    l.until(&mut b, &home, Duration::from_millis(300), &mut |_, _| false);
    assert!(b.requires_safe_mode());
    b.reset_faults();
    let back = l.until_enabled(&mut b, &home, Duration::from_secs(3));
    assert!(
        back.is_some(),
        "fault reset did not recover: {:?}",
        b.feedback().drives()[1]
    );
}

#[test]
fn garbage_frames_are_counted_and_dropped() {
    // a generous K: this test is about garbage, not about CPU starvation on a loaded machine
    let Rig {
        vbus, mut b, mut l, ..
    } = enabled_rig(N, "missed_cycles_limit: 50\n", &home);
    for _ in 0..4 {
        vbus.inject(Injection::Garbage(50));
        l.until(&mut b, &home, Duration::from_millis(40), &mut |_, _| false);
    }
    let counted = l.until(&mut b, &home, Duration::from_secs(2), &mut |b, _| {
        status(b).malformed_frames >= 200
    });
    assert!(
        counted.is_some(),
        "malformed counted: {}",
        status(&b).malformed_frames
    );
    assert_eq!(vbus.stats().garbage_sent.load(Ordering::Relaxed), 200);
    assert_eq!(
        status(&b).malformed_frames,
        200,
        "exactly the garbage, nothing else"
    );
    assert!(all_enabled(&mut b), "garbage must not disturb the drives");
}

#[test]
fn lost_heartbeat_and_lost_sync_are_detected() {
    let Rig {
        vbus, mut b, mut l, ..
    } = enabled_rig(N, "", &home);
    vbus.inject(Injection::StopHeartbeat(3));
    let t = l.until(&mut b, &home, Duration::from_secs(2), &mut |b, _| {
        b.feedback().drives()[2].phase == DrivePhase::Lost
    });
    assert!(t.is_some());
    assert_eq!(b.feedback().drives()[2].issue, DriveIssue::HeartbeatLost);
    vbus.inject(Injection::ResumeHeartbeat(3));
    assert!(
        l.until_enabled(&mut b, &home, Duration::from_secs(3))
            .is_some(),
        "no recovery after heartbeat"
    );

    vbus.inject(Injection::LoseSync(4, Duration::from_millis(200)));
    let t = l.until(&mut b, &home, Duration::from_secs(1), &mut |b, _| {
        b.feedback().drives()[3].phase == DrivePhase::Lost
    });
    assert!(t.is_some_and(|c| c <= 6), "{t:?}");
    // the HAL reconfigures and re-enables the drive once its TxPDOs are back
    assert!(
        l.until_enabled(&mut b, &home, Duration::from_secs(4))
            .is_some(),
        "{:?}",
        b.feedback().drives()[3]
    );
}

#[test]
fn position_mode_drives_track_q_ref_with_their_own_loop() {
    // kp/kd of the command are not sent in position mode (the drive's own gains act); a
    // positive kp only says "track q_ref"
    let target = |i: usize| impedance(Q_REF[i], 1.0, 0.0);
    let Rig {
        vbus: _drives,
        mut b,
        mut l,
        ..
    } = enabled_rig(N, "mode: position\n", &target);
    let reached = l.until(&mut b, &target, Duration::from_secs(5), &mut |_, s| {
        at_targets(s, &Q_REF)
    });
    assert!(reached.is_some(), "{:?}", l.positions(N));
}
