//! Hostile state headers never panic the RT loop: a NaN HAL time is a non-finite state (the
//! daemon holds), and counters and stamps near `u64::MAX` (sequence, stamp, deadline, period)
//! are handled with saturating arithmetic. And the faults a state reports — a joint FAULT or
//! STALE, the IMU lost under a plugin that needs it — put the daemon in hold until a start.
//! The real RT loop over real iceoryx2 ports, driven by a HAL written here.

use chiron_daemon::config::DaemonConfig;
use chiron_daemon::daemon::build_plugins;
use chiron_daemon::ports::RtPorts;
use chiron_daemon::robot::RobotDescription;
use chiron_daemon::rt_loop::{ControlItem, LoopConfig, RtChannels, RtCommand, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_ipc_types::hal_ports::HalPorts;
use chiron_ipc_types::joint_status;
use chiron_ipc_types::{
    HoldCause, JointList, JointMode, RobotState, SCHEMA_VERSION, ServiceNames, StateHeader, Zeroed,
    encode_name, state_flags,
};
use chiron_rt::clock::monotonic_ns;
use std::sync::Arc;

#[test]
fn nan_hal_time_and_counters_near_u64_max_are_handled() {
    let prefix = format!("chiron_test_badheaders_{}", std::process::id());
    let names = ServiceNames::new(&prefix);
    let cfg = DaemonConfig::parse(
        "plugins:\n  homing: {type: homing, autostart: true}\n",
        "test.yaml",
    )
    .unwrap();
    let robot = RobotDescription::load(&cfg).unwrap();
    let plugins = build_plugins(&cfg, &robot).unwrap();
    let hal = HalPorts::open(&names, "bad-headers-hal").unwrap();
    let rt_ports = RtPorts::open(&names).unwrap();
    let (channels, ends) = RtChannels::with_capacities(64, 64, 8);
    let (mut timing_rx, mut telemetry_rx, _command_tx, _ack_rx) =
        (ends.timing, ends.telemetry, ends.commands, ends.acks);
    let shared = Arc::new(Shared::default());
    let loop_cfg = LoopConfig {
        hal_lost_periods: 1000,
        overrun_limit: 5,
        ..LoopConfig::default()
    };
    let joints = robot.joints.clone();
    let homing: Vec<f64> = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
    let mut rt = RtLoop::new(
        rt_ports,
        robot,
        plugins,
        Arc::clone(&shared),
        channels,
        loop_cfg,
    );
    let n = joints.len();
    let mut list = JointList::zeroed();
    list.schema_version = SCHEMA_VERSION;
    list.joint_count = n as u32;
    list.hal_epoch = 7;
    list.period_ns = 2_000_000;
    list.hal_kind = encode_name("test").unwrap();
    list.joints[..n].copy_from_slice(&joints);
    hal.publish_joints(&list);
    let mut state = RobotState::zeroed();
    state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    state.imu.linear_acceleration = [0.0, 0.0, 9.81];
    for (j, q) in state.joints[..n].iter_mut().zip(&homing) {
        j.position = *q;
    }
    let mut answers = Vec::new();
    let mut send = |rt: &mut RtLoop, header: StateHeader| {
        state.header = header;
        hal.publish_state(&state);
        rt.step();
        let mut got = None;
        hal.drain_commands(|c| got = Some(c.header.sequence));
        while timing_rx.pop().is_ok() {}
        while telemetry_rx.pop().is_ok() {}
        answers.push(got);
    };
    let header = |seq: u64, t: f64| {
        let now = monotonic_ns();
        StateHeader {
            schema_version: SCHEMA_VERSION,
            joint_count: n as u32,
            hal_epoch: 7,
            sequence: seq,
            stamp_ns: now,
            period_ns: 2_000_000,
            deadline_ns: now + 2_000_000,
            flags: state_flags::IMU_VALID,
            hal_mode: 0,
            missed_commands: 0,
            hal_time_s: t,
        }
    };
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
    let prefix = format!("chiron_test_statefaults_{}", std::process::id());
    let names = ServiceNames::new(&prefix);
    let cfg = DaemonConfig::parse(
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, params: {stiffness: low, stab_control_enable: 0}}\n",
        "test.yaml",
    )
    .unwrap();
    let robot = RobotDescription::load(&cfg).unwrap();
    let plugins = build_plugins(&cfg, &robot).unwrap();
    let hal = HalPorts::open(&names, "state-faults-hal").unwrap();
    let rt_ports = RtPorts::open(&names).unwrap();
    let (channels, ends) = RtChannels::with_capacities(64, 64, 8);
    let (mut timing_rx, mut telemetry_rx, mut command_tx, mut ack_rx) =
        (ends.timing, ends.telemetry, ends.commands, ends.acks);
    let loop_cfg = LoopConfig {
        hal_lost_periods: 1000,
        ..LoopConfig::default()
    };
    let joints = robot.joints.clone();
    let homing: Vec<f64> = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
    let mut rt = RtLoop::new(
        rt_ports,
        robot,
        plugins,
        Arc::new(Shared::default()),
        channels,
        loop_cfg,
    );
    let n = joints.len();
    let mut list = JointList::zeroed();
    list.schema_version = SCHEMA_VERSION;
    list.joint_count = n as u32;
    list.hal_epoch = 9;
    list.period_ns = 2_000_000;
    list.hal_kind = encode_name("test").unwrap();
    list.joints[..n].copy_from_slice(&joints);
    hal.publish_joints(&list);
    let mut state = RobotState::zeroed();
    state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    state.imu.linear_acceleration = [0.0, 0.0, 9.81];
    for (j, q) in state.joints[..n].iter_mut().zip(&homing) {
        j.position = *q;
        j.status = joint_status::ENABLED;
    }
    let mut seq = 0u64;
    let mut run = |rt: &mut RtLoop, state: &mut RobotState, flags: u32, cycles: u32| {
        for _ in 0..cycles {
            seq += 1;
            let now = monotonic_ns();
            state.header = StateHeader {
                schema_version: SCHEMA_VERSION,
                joint_count: n as u32,
                hal_epoch: 9,
                sequence: seq,
                stamp_ns: now,
                period_ns: 2_000_000,
                deadline_ns: now + 2_000_000,
                flags,
                hal_mode: 0,
                missed_commands: 0,
                hal_time_s: seq as f64 * 0.002,
            };
            hal.publish_state(state);
            rt.step();
            hal.drain_commands(|_| {});
            while timing_rx.pop().is_ok() {}
            while telemetry_rx.pop().is_ok() {}
            while ack_rx.pop().is_ok() {}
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
    command_tx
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
    command_tx
        .push(ControlItem::now(2, RtCommand::Start(1)))
        .unwrap();
    run(&mut rt, &mut state, imu, 5);
    assert_eq!(rt.hold_cause(), HoldCause::None);
    // the IMU lost under impedance_control (which needs it)
    run(&mut rt, &mut state, 0, 2);
    assert_eq!(rt.hold_cause(), HoldCause::ImuInvalid);
    // a reset leaves the fault: holding, idle cause, the autostart plugin (homing) starts
    command_tx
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
