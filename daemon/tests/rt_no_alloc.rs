//! The RT path allocates nothing of its own: a counting global allocator around a thousand full
//! cycles of the real RT loop — iceoryx2 receive, state validation, model update, homing +
//! `impedance_control` (four legs, contact estimate, attitude), command assembly, publish,
//! timing and telemetry hand-off — and the control requests it applies; then a thousand more
//! through entering and leaving the daemon hold (an injected NaN in the torque path, a start,
//! the last plugin stopped, a reset).
//!
//! One allocation per cycle is not ours: iceoryx2 0.10's `Publisher::loan_uninit` allocates a
//! 48-byte `Rc` for the loaned sample's bookkeeping (freed when the sample is sent). The test
//! measures that cost on a bare publish in the same process and asserts that the RT loop
//! allocates exactly that much per cycle and not one allocation more.

use chiron_daemon::config::DaemonConfig;
use chiron_daemon::daemon::build_plugins;
use chiron_daemon::plugin::PluginRequest;
use chiron_daemon::ports::RtPorts;
use chiron_daemon::robot::RobotDescription;
use chiron_daemon::rt_loop::{ControlItem, LoopConfig, RtAck, RtChannels, RtCommand, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_ipc_types::hal_ports::HalPorts;
use chiron_ipc_types::{
    HoldCause, JointList, JointMode, RobotState, SCHEMA_VERSION, ServiceNames, Zeroed, encode_name,
    state_flags,
};
use chiron_rt::clock::monotonic_ns;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarding to the system allocator with the caller's layout.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarding.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarding.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_thousand_full_control_cycles_allocate_nothing_beyond_iceoryx2s_own_loan() {
    let prefix = format!("chiron_test_rtalloc_{}", std::process::id());
    let names = ServiceNames::new(&prefix);
    let cfg = DaemonConfig::parse(
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low, stab_control_enable: 0}}\n",
        "test.yaml",
    )
    .unwrap();
    let robot = RobotDescription::load(&cfg).unwrap();
    let plugins = build_plugins(&cfg, &robot).unwrap();
    let hal = HalPorts::open(&names, "alloc-test-hal").unwrap();
    let rt_ports = RtPorts::open(&names).unwrap();
    let (timing, mut timing_rx) = rtrb::RingBuffer::new(8192);
    let (telemetry, mut telemetry_rx) = rtrb::RingBuffer::new(2048);
    let (mut command_tx, commands) = rtrb::RingBuffer::new(64);
    let (acks, mut ack_rx) = rtrb::RingBuffer::new(64);
    let shared = Arc::new(Shared::default());
    let loop_cfg = LoopConfig {
        period_ns: 2_000_000,
        hal_lost_periods: 1000,
        lockstep_hal_lost_ns: 500_000_000,
        wait: chiron_daemon::config::WaitStrategy::Event,
        spin_margin_ns: 0,
        safe_damping: 20.0,
        overrun_limit: 0,
        overrun_window: 500,
        commander_id: 1,
        safety: chiron_daemon::safety::SafetySettings::defaults(),
        stall_cycles: 8,
        fault_injection: true,
    };
    let joints = robot.joints.clone();
    let homing: Vec<f64> = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
    let mut rt = RtLoop::new(
        rt_ports,
        robot,
        plugins,
        Arc::clone(&shared),
        RtChannels {
            timing,
            telemetry,
            commands,
            acks,
        },
        loop_cfg,
    );

    // The HAL side: joint list (in reverse order, so the mapping is exercised) and states.
    let epoch = 42;
    let n = joints.len();
    let mut list = JointList::zeroed();
    list.schema_version = SCHEMA_VERSION;
    list.joint_count = n as u32;
    list.hal_epoch = epoch;
    list.period_ns = 2_000_000;
    list.hal_kind = encode_name("test").unwrap();
    for (h, j) in joints.iter().rev().enumerate() {
        list.joints[h] = *j;
    }
    hal.publish_joints(&list);
    let mut state = RobotState::zeroed();
    state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    state.imu.linear_acceleration = [0.0, 0.0, 9.81];
    let mut answered = 0usize;
    let mut acks: Vec<RtAck> = Vec::new();
    let mut cycle = |rt: &mut RtLoop, seq: u64, count: bool| -> usize {
        let mut held_legs = 0usize;
        for (h, m) in (0..n).rev().enumerate() {
            state.joints[h].position = homing[m] + 1e-3 * ((seq as f64) * 0.01).sin();
            state.joints[h].velocity = 1e-2 * ((seq as f64) * 0.01).cos();
        }
        let now = monotonic_ns();
        state.header = chiron_ipc_types::StateHeader {
            schema_version: SCHEMA_VERSION,
            joint_count: n as u32,
            hal_epoch: epoch,
            sequence: seq,
            stamp_ns: now,
            period_ns: 2_000_000,
            deadline_ns: now + 2_000_000,
            flags: state_flags::IMU_VALID,
            hal_mode: 0,
            missed_commands: 0,
            hal_time_s: seq as f64 * 0.002,
        };
        hal.publish_state(&state);
        COUNTING.store(count, Ordering::SeqCst);
        rt.step();
        COUNTING.store(false, Ordering::SeqCst);
        hal.drain_commands(|c| {
            if c.header.sequence == seq {
                answered += 1;
                assert!(c.joints[..n].iter().all(|sp| sp.is_valid()));
                held_legs = c.joints[..n]
                    .iter()
                    .filter(|sp| sp.mode == JointMode::Impedance as u32 && sp.kp > 0.0)
                    .count();
            }
        });
        while timing_rx.pop().is_ok() {}
        while telemetry_rx.pop().is_ok() {}
        while let Ok(a) = ack_rx.pop() {
            acks.push(a); // not counted: COUNTING is off here
        }
        held_legs
    };
    for seq in 1..=300 {
        cycle(&mut rt, seq, false);
    }
    let plugin_states: Vec<_> = rt
        .plugin_states()
        .map(|(n, s)| (n.to_string(), s))
        .collect();
    assert!(
        plugin_states
            .iter()
            .all(|(_, s)| *s == chiron_daemon::plugin::PluginState::Running),
        "{plugin_states:?}"
    );
    ALLOCATIONS.store(0, Ordering::SeqCst);
    for seq in 301..=1300 {
        if seq == 700 {
            // Requests applied by the RT thread are part of the counted path too.
            command_tx
                .push(ControlItem::now(
                    1,
                    RtCommand::Plugin(PluginRequest::SetDrive {
                        values: [0.2, 0.0, 0.0],
                    }),
                ))
                .unwrap();
            command_tx
                .push(ControlItem::now(
                    2,
                    RtCommand::Plugin(PluginRequest::SetAttitudeEnabled(true)),
                ))
                .unwrap();
            command_tx
                .push(ControlItem::now(
                    3,
                    RtCommand::Plugin(PluginRequest::SetStiffness {
                        leg: 0,
                        values: [1e4, 1e4, 800.0, 2e3, 2e3, 0.0],
                    }),
                ))
                .unwrap();
            // Scheduled ones: held (in fixed storage) until their HAL time, earliest first,
            // equal times in the order sent.
            let drive = |vx| {
                RtCommand::Plugin(PluginRequest::SetDrive {
                    values: [vx, 0.0, 0.0],
                })
            };
            for (id, seq_at) in [(4, 730u64), (5, 720), (6, 720)] {
                command_tx
                    .push(ControlItem {
                        id,
                        cmd: drive(0.1),
                        apply_at_s: seq_at as f64 * 0.002,
                    })
                    .unwrap();
            }
        }
        cycle(&mut rt, seq, true);
    }
    let allocations = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(rt.hold_cause(), HoldCause::None, "the plugins command");

    // Entering and leaving the daemon hold, counted too.
    ALLOCATIONS.store(0, Ordering::SeqCst);
    let inject = RtCommand::InjectFault {
        kind: chiron_ipc_types::control::fault_kind::NAN_TORQUE,
        cycles: 10,
    };
    let mut causes = Vec::new();
    for seq in 1301..=2300 {
        let cmd = match seq {
            1400 => Some(inject),
            1600 => Some(RtCommand::Start(1)),
            1800 => Some(RtCommand::Stop(1)),
            1801 => Some(RtCommand::Stop(0)),
            2000 => Some(RtCommand::Reset),
            _ => None,
        };
        if let Some(cmd) = cmd {
            command_tx.push(ControlItem::now(100 + seq, cmd)).unwrap();
        }
        let held_legs = cycle(&mut rt, seq, true);
        if matches!(seq, 1399 | 1401 | 1599 | 1601 | 1799 | 1802 | 1999 | 2001) {
            causes.push((seq, rt.hold_cause(), held_legs));
        }
    }
    let hold_allocations = ALLOCATIONS.load(Ordering::SeqCst);
    let running = causes[0].2;
    assert_eq!(
        causes.iter().map(|&(s, c, _)| (s, c)).collect::<Vec<_>>(),
        vec![
            (1399, HoldCause::None),
            (1401, HoldCause::NonFiniteCommand),
            (1599, HoldCause::NonFiniteCommand),
            (1601, HoldCause::None),
            (1799, HoldCause::None),
            (1802, HoldCause::LastPluginStopped),
            (1999, HoldCause::LastPluginStopped),
            (2001, HoldCause::None),
        ],
        "hold entered on the NaN, left by the start, entered when the last plugin stopped, left by the reset (homing autostarts)"
    );
    assert!(
        causes[1].2 > running,
        "in hold every stiff joint is held by joint impedance: {causes:?}"
    );
    let plugin_states: Vec<_> = rt.plugin_states().map(|(_, s)| s).collect();
    assert_eq!(
        plugin_states,
        vec![chiron_daemon::plugin::PluginState::Running; 2],
        "after the reset the autostart plugins run"
    );
    assert_eq!(answered, 2300, "every state answered");
    let order: Vec<(u64, bool, f64)> = acks
        .iter()
        .map(|a| (a.id, a.result.is_ok(), a.applied_at_s))
        .collect();
    let order: Vec<(u64, bool, f64)> = order.into_iter().filter(|o| o.0 < 100).collect();
    assert_eq!(order.len(), 6, "{order:?}");
    assert!(order[..3].iter().all(|&(_, ok, _)| ok), "{order:?}");
    let scheduled: Vec<(u64, bool, f64)> = order[3..].to_vec();
    assert_eq!(
        scheduled
            .iter()
            .map(|&(id, ok, _)| (id, ok))
            .collect::<Vec<_>>(),
        vec![(5, true), (6, true), (4, true)],
        "{order:?}"
    );
    for (&(_, _, at), seq) in scheduled.iter().zip([720u64, 720, 730]) {
        assert!((at - seq as f64 * 0.002).abs() < 1e-12, "{order:?}");
    }

    // iceoryx2's own cost of publishing one sample (loan + send), measured on the HAL's state
    // publisher: the only allocation the RT loop is allowed.
    ALLOCATIONS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    for _ in 0..1000 {
        hal.publish_state(&state);
    }
    COUNTING.store(false, Ordering::SeqCst);
    let per_publish = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(
        per_publish <= 1000,
        "a bare iceoryx2 publish allocated {per_publish} times in 1000"
    );
    assert_eq!(
        allocations, per_publish,
        "1000 RT cycles allocated {allocations} times; iceoryx2's publish alone accounts for {per_publish}: Chiron's RT code must add none"
    );
    assert_eq!(
        hold_allocations, per_publish,
        "1000 RT cycles through daemon hold allocated {hold_allocations} times; iceoryx2's publish alone accounts for {per_publish}"
    );
    eprintln!(
        "1000 RT cycles: {allocations} allocations, all inside iceoryx2's loan (1000 bare publishes: {per_publish})"
    );
    assert_eq!(shared.cycles.load(Ordering::Relaxed), 2300);
}
