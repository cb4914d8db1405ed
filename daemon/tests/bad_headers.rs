//! Hostile state headers never panic the RT loop: a NaN HAL time is a non-finite state (the
//! daemon holds), and counters and stamps near `u64::MAX` (sequence, stamp, deadline, period)
//! are handled with saturating arithmetic. And the faults a state reports — a joint FAULT or
//! STALE, the IMU lost under a plugin that needs it — put the daemon in hold until a start.
//! The real RT loop over real iceoryx2 ports, driven by a HAL written here.

mod common;

use chiron_daemon::rt_loop::{ControlItem, LoopConfig, RtCommand, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_ipc_types::joint_status;
use chiron_ipc_types::{HoldCause, JointMode, RobotState, StateHeader, state_flags};
use common::{Rig, joint_list, state_header, test_names};
use std::sync::Arc;

/// The loop of these tests: the HAL is never declared lost (1000 periods of silence).
fn patient_loop() -> LoopConfig {
    LoopConfig {
        hal_lost_periods: 1000,
        ..LoopConfig::default()
    }
}

#[test]
fn nan_hal_time_and_counters_near_u64_max_are_handled() {
    let shared = Arc::new(Shared::default());
    let mut rig = Rig::new(
        &test_names("badheaders"),
        "plugins:\n  homing: {type: homing, autostart: true}\n",
        (64, 64, 8),
        LoopConfig {
            overrun_limit: 5,
            ..patient_loop()
        },
        Arc::clone(&shared),
    );
    let n = rig.joints.len();
    rig.hal.publish_joints(&joint_list(rig.joints.iter(), 7));
    let mut state = rig.homing_state();
    let mut rt = rig.rt;
    let mut answers = Vec::new();
    let mut send = |rt: &mut RtLoop, header: StateHeader| {
        state.header = header;
        rig.hal.publish_state(&state);
        rt.step();
        let mut got = None;
        rig.hal.drain_commands(|c| got = Some(c.header.sequence));
        while rig.ends.timing.pop().is_ok() {}
        while rig.ends.telemetry.pop().is_ok() {}
        answers.push(got);
    };
    let header = |seq: u64, t: f64| state_header(n, 7, seq, state_flags::IMU_VALID, t);
    for seq in 1..=20 {
        send(&mut rt, header(seq, seq as f64 * 0.002));
    }
    assert_eq!(rt.hold_cause(), HoldCause::None, "homing runs");
    // a NaN HAL time: a non-finite state, the daemon holds (and answers with its hold)
    send(&mut rt, header(21, f64::NAN));
    assert_eq!(rt.hold_cause(), HoldCause::NonFiniteState);
    let c = rt.last_command();
    assert!(
        c.joints[..n]
            .iter()
            .all(|sp| sp.is_valid() && sp.mode == JointMode::Impedance as u32)
    );
    // counters and stamps near u64::MAX: no overflow anywhere
    let mut h = header(u64::MAX - 1, 0.05);
    h.stamp_ns = u64::MAX - 10;
    h.deadline_ns = u64::MAX;
    h.period_ns = u64::MAX / 2;
    h.missed_commands = u64::MAX;
    send(&mut rt, h);
    let mut h = header(u64::MAX, 0.052);
    h.stamp_ns = u64::MAX;
    h.period_ns = u64::MAX;
    send(&mut rt, h);
    // a repeated maximal sequence is not answered twice; the loop keeps stepping
    send(&mut rt, header(u64::MAX, 0.054));
    rt.step();
    assert_eq!(
        answers[20],
        Some(21),
        "the NaN-time state is answered (hold)"
    );
    assert_eq!(answers[21], Some(u64::MAX - 1));
    assert_eq!(answers[22], Some(u64::MAX));
    assert_eq!(answers[23], None, "a repeated sequence is not answered");
    // still holding for the first fault; the sequence jump also counted as misses
    assert_eq!(rt.hold_cause(), HoldCause::NonFiniteState);
}

#[test]
fn joint_fault_stale_and_imu_loss_put_the_daemon_in_hold_until_a_start() {
    let mut rig = Rig::new(
        &test_names("statefaults"),
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low, stab_control_enable: 0}}\n",
        (64, 64, 8),
        patient_loop(),
        Arc::new(Shared::default()),
    );
    let n = rig.joints.len();
    rig.hal.publish_joints(&joint_list(rig.joints.iter(), 9));
    let mut state = rig.homing_state();
    for j in &mut state.joints[..n] {
        j.status = joint_status::ENABLED;
    }
    let mut rt = rig.rt;
    let mut seq = 0u64;
    let mut run = |rt: &mut RtLoop, state: &mut RobotState, flags: u32, cycles: u32| {
        for _ in 0..cycles {
            seq += 1;
            state.header = state_header(n, 9, seq, flags, seq as f64 * 0.002);
            rig.hal.publish_state(state);
            rt.step();
            rig.hal.drain_commands(|_| {});
            while rig.ends.timing.pop().is_ok() {}
            while rig.ends.telemetry.pop().is_ok() {}
            while rig.ends.acks.pop().is_ok() {}
        }
    };
    let imu = state_flags::IMU_VALID;
    run(&mut rt, &mut state, imu, 20);
    assert_eq!(rt.hold_cause(), HoldCause::None);
    // a drive fault on joint 3
    state.joints[3].status |= joint_status::FAULT;
    run(&mut rt, &mut state, imu, 2);
    assert_eq!(rt.hold_cause(), HoldCause::JointFault);
    assert!(
        rt.plugin_states()
            .all(|(_, s)| s != chiron_daemon::plugin::PluginState::Running)
    );
    state.joints[3].status = joint_status::ENABLED;
    run(&mut rt, &mut state, imu, 50);
    assert_eq!(
        rt.hold_cause(),
        HoldCause::JointFault,
        "never leaves by itself"
    );
    rig.ends
        .commands
        .push(ControlItem::now(1, RtCommand::Start(1)))
        .unwrap();
    run(&mut rt, &mut state, imu, 5);
    assert_eq!(rt.hold_cause(), HoldCause::None, "left by the start");
    // stale feedback on joint 5
    state.joints[5].status |= joint_status::STALE;
    run(&mut rt, &mut state, imu, 2);
    assert_eq!(rt.hold_cause(), HoldCause::JointStale);
    state.joints[5].status = joint_status::ENABLED;
    // the daemon judges a start by the last sample it saw: one with the joint fresh again
    run(&mut rt, &mut state, imu, 1);
    rig.ends
        .commands
        .push(ControlItem::now(2, RtCommand::Start(1)))
        .unwrap();
    run(&mut rt, &mut state, imu, 5);
    assert_eq!(rt.hold_cause(), HoldCause::None);
    // the IMU lost under impedance_control (which needs it)
    run(&mut rt, &mut state, 0, 2);
    assert_eq!(rt.hold_cause(), HoldCause::ImuInvalid);
    // a reset leaves the fault: holding, idle cause, the autostart plugin (homing) starts
    rig.ends
        .commands
        .push(ControlItem::now(3, RtCommand::Reset))
        .unwrap();
    run(&mut rt, &mut state, 0, 5);
    assert_eq!(
        rt.hold_cause(),
        HoldCause::None,
        "homing runs (it needs no IMU)"
    );
    let running: Vec<&str> = rt
        .plugin_states()
        .filter(|(_, s)| *s == chiron_daemon::plugin::PluginState::Running)
        .map(|(n, _)| n)
        .collect();
    assert_eq!(running, vec!["homing"]);
}
