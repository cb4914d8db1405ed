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

mod common;

use chiron_daemon::plugin::PluginRequest;
use chiron_daemon::rt_loop::{ControlItem, LoopConfig, RtAck, RtCommand, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_ipc_types::{HoldCause, JointMode, state_flags};
use chiron_rt::alloc_count::{CountingAlloc, Scope};
use common::{Rig, joint_list, resting_state, state_header, test_names};
use std::cell::{Cell, RefCell};
use std::sync::Arc;
use std::sync::atomic::Ordering;

// every thread's allocations count (iceoryx2's and the loop's own alike)
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new(Scope::Process);

#[test]
fn a_thousand_full_control_cycles_allocate_nothing_beyond_iceoryx2s_own_loan() {
    let shared = Arc::new(Shared::default());
    let loop_cfg = LoopConfig {
        // 50 ms: the HAL-loss path below waits that long (every other cycle finds its sample
        // already published, so the bound never fires there)
        hal_lost_periods: 25,
        fault_injection: true,
        ..LoopConfig::default()
    };
    let names = test_names("rtalloc");
    let Rig {
        hal,
        mut rt,
        ends,
        joints,
        homing,
    } = Rig::new(
        &names,
        "plugins:\n  homing: {type: homing, autostart: true}\n  impedance_control: {type: impedance_control, autostart: true, params: {stiffness: low, stab_control_enable: 0}}\n",
        (8192, 2048, 64),
        loop_cfg,
        Arc::clone(&shared),
    );
    let (mut timing_rx, mut telemetry_rx, mut command_tx, mut ack_rx) =
        (ends.timing, ends.telemetry, ends.commands, ends.acks);

    // The HAL side: joint list (in reverse order, so the mapping is exercised) and states.
    let epoch = Cell::new(42u64);
    // a non-finite joint position in every state while set
    let nan_state = Cell::new(false);
    let n = joints.len();
    let mut list = joint_list(joints.iter().rev(), epoch.get());
    hal.publish_joints(&list);
    let mut state = resting_state();
    let answered = Cell::new(0usize);
    let acks: RefCell<Vec<RtAck>> = RefCell::new(Vec::new());
    let mut cycle = |rt: &mut RtLoop, seq: u64, count: bool| -> usize {
        let mut held_legs = 0usize;
        for (h, m) in (0..n).rev().enumerate() {
            state.joints[h].position = homing[m] + 1e-3 * ((seq as f64) * 0.01).sin();
            state.joints[h].velocity = 1e-2 * ((seq as f64) * 0.01).cos();
        }
        if nan_state.get() {
            state.joints[0].position = f64::NAN;
        }
        state.header = state_header(
            n,
            epoch.get(),
            seq,
            state_flags::IMU_VALID,
            seq as f64 * 0.002,
        );
        hal.publish_state(&state);
        ALLOC.set_counting(count);
        rt.step();
        ALLOC.stop();
        hal.drain_commands(|c| {
            if c.header.sequence == seq {
                answered.set(answered.get() + 1);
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
            acks.borrow_mut().push(a); // not counted: counting is off here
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
    ALLOC.reset();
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
    let allocations = ALLOC.count();
    assert_eq!(rt.hold_cause(), HoldCause::None, "the plugins command");

    // Entering and leaving the daemon hold, counted too.
    ALLOC.reset();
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
    let hold_allocations = ALLOC.count();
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
    assert_eq!(answered.get(), 2300, "every state answered");
    assert_eq!(shared.cycles.load(Ordering::Relaxed), 2300);
    let order: Vec<(u64, bool, f64)> = acks
        .borrow()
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

    // ---- Every other path, each counted on its own: (path, allocations, commands published).
    let mut paths: Vec<(&str, usize, u64)> = Vec::new();
    let next_id = Cell::new(1000u64);
    let mut push = |cmd: RtCommand, at: f64| {
        next_id.set(next_id.get() + 1);
        command_tx
            .push(ControlItem {
                id: next_id.get(),
                cmd,
                apply_at_s: at,
            })
            .unwrap();
    };
    let refusals = |from: u64| -> Vec<(u64, &'static str)> {
        acks.borrow()
            .iter()
            .filter(|a| a.id > from)
            .filter_map(|a| a.result.err().map(|e| (a.id, e)))
            .collect()
    };
    macro_rules! begin {
        () => {{
            ALLOC.reset();
            shared.cycles.load(Ordering::SeqCst)
        }};
    }
    macro_rules! end {
        ($name:expr, $c0:expr) => {
            paths.push((
                $name,
                ALLOC.count(),
                shared.cycles.load(Ordering::SeqCst) - $c0,
            ))
        };
    }

    // Plugin switches: homing alone, then impedance → homing and homing → impedance in one
    // cycle each (start first, so the joints are never without a plugin).
    let c0 = begin!();
    for seq in 2301..=2500 {
        match seq {
            2350 => {
                push(RtCommand::Stop(1), 0.0);
            }
            2400 => {
                push(RtCommand::Start(1), 0.0);
                push(RtCommand::Stop(0), 0.0);
            }
            2450 => {
                push(RtCommand::Start(0), 0.0);
                push(RtCommand::Stop(1), 0.0);
            }
            _ => {}
        }
        cycle(&mut rt, seq, true);
        if seq == 2420 {
            assert_eq!(
                rt.plugin_states().map(|(_, s)| s).collect::<Vec<_>>(),
                vec![
                    chiron_daemon::plugin::PluginState::Stopped,
                    chiron_daemon::plugin::PluginState::Running
                ]
            );
        }
    }
    end!("plugin start/stop/switch", c0);
    assert_eq!(
        rt.hold_cause(),
        HoldCause::None,
        "a switch never leaves the joints"
    );
    assert_eq!(
        rt.plugin_states().map(|(_, s)| s).collect::<Vec<_>>(),
        vec![
            chiron_daemon::plugin::PluginState::Running,
            chiron_daemon::plugin::PluginState::Stopped
        ]
    );
    push(RtCommand::Start(1), 0.0);

    // Refused requests: each answered with its static reason, nothing formatted.
    let from = next_id.get();
    let c0 = begin!();
    for seq in 2501..=2600 {
        if seq == 2520 {
            push(RtCommand::Start(99), 0.0);
            push(
                RtCommand::InjectFault {
                    kind: 77,
                    cycles: 1,
                },
                0.0,
            );
            push(
                RtCommand::Plugin(PluginRequest::SetStiffness {
                    leg: 0,
                    values: [1e9; 6],
                }),
                0.0,
            );
            push(
                RtCommand::Plugin(PluginRequest::SetDamping {
                    leg: 9,
                    values: [1.0; 6],
                }),
                0.0,
            );
        }
        cycle(&mut rt, seq, true);
    }
    end!("refused requests", c0);
    let refused = refusals(from);
    assert_eq!(refused.len(), 4, "{refused:?}");
    assert_eq!(refused[0].1, "no such plugin");
    assert_eq!(refused[1].1, "unknown fault kind");

    // A safety trip (the attitude limit, injected): every plugin stops, the daemon holds;
    // a reset restarts the autostart plugins.
    let c0 = begin!();
    for seq in 2601..=2800 {
        match seq {
            2620 => {
                push(
                    RtCommand::InjectFault {
                        kind: chiron_ipc_types::control::fault_kind::SAFETY_TRIP,
                        cycles: 1,
                    },
                    0.0,
                );
            }
            2700 => {
                push(RtCommand::Reset, 0.0);
            }
            _ => {}
        }
        cycle(&mut rt, seq, true);
        if seq == 2650 {
            assert_eq!(rt.hold_cause(), HoldCause::AttitudeTrip);
        }
    }
    end!("safety trip (hold) and reset", c0);
    assert_eq!(rt.hold_cause(), HoldCause::None);
    assert_eq!(shared.safety_trips.load(Ordering::Relaxed), 1);

    // NaN states: rejected, held at the last valid posture; a reset.
    let rejected = shared.rejected_states.load(Ordering::Relaxed);
    let c0 = begin!();
    for seq in 2801..=3000 {
        nan_state.set((2820..2830).contains(&seq));
        if seq == 2900 {
            push(RtCommand::Reset, 0.0);
        }
        cycle(&mut rt, seq, true);
        if seq == 2850 {
            assert_eq!(rt.hold_cause(), HoldCause::NonFiniteState);
        }
    }
    end!("NaN states", c0);
    assert_eq!(
        shared.rejected_states.load(Ordering::Relaxed) - rejected,
        10
    );
    assert_eq!(rt.hold_cause(), HoldCause::None);

    // A new HAL epoch (its joint list published by the HAL, not counted), with a request
    // scheduled on the old HAL's clock (refused at the new epoch).
    let from = next_id.get();
    push(RtCommand::Reset, 1e6);
    cycle(&mut rt, 3001, false);
    epoch.set(43);
    list.hal_epoch = 43;
    hal.publish_joints(&list);
    let c0 = begin!();
    for seq in 1..=200 {
        cycle(&mut rt, seq, true);
    }
    end!("new HAL epoch", c0);
    assert_eq!(shared.hal_epochs_seen.load(Ordering::Relaxed), 2);
    assert_eq!(
        refusals(from),
        vec![(from + 1, "a new HAL started before the request's time")]
    );
    assert_eq!(
        rt.hold_cause(),
        HoldCause::None,
        "the autostart plugins run"
    );

    // HAL loss: no state for more than hal_lost_periods; the HAL back, held until a reset.
    let c0 = begin!();
    for _ in 0..10 {
        if shared.hal_lost_events.load(Ordering::Relaxed) > 0 {
            break;
        }
        ALLOC.start();
        rt.step();
        ALLOC.stop();
    }
    assert_eq!(shared.hal_lost_events.load(Ordering::Relaxed), 1);
    for seq in 201..=300 {
        if seq == 250 {
            push(RtCommand::Reset, 0.0);
        }
        cycle(&mut rt, seq, true);
        if seq == 220 {
            assert_eq!(rt.hold_cause(), HoldCause::HalLost);
        }
    }
    end!("HAL loss and return", c0);
    assert_eq!(rt.hold_cause(), HoldCause::None);

    // Expiring drive commands: applied, refreshed, run out (the RT thread brings the drive to
    // 0 through the plugins), one refused for its validity.
    let from = next_id.get();
    let expiries = shared.drive_expiries.load(Ordering::Relaxed);
    let drive_for = |vx, valid_for_s| RtCommand::DriveFor {
        values: [vx, 0.0, 0.0],
        valid_for_s,
    };
    let c0 = begin!();
    for seq in 301..=500 {
        match seq {
            310 => push(drive_for(0.2, 0.1), 0.0), // ends at state 360 unless refreshed
            340 => push(drive_for(0.25, 0.1), 0.0), // refreshed: ends at state 390
            420 => push(drive_for(0.2, 0.04), 0.0), // ends at state 440
            430 => push(drive_for(0.2, 0.0), 0.0), // refused: no validity
            _ => {}
        }
        cycle(&mut rt, seq, true);
    }
    end!("expiring drive: refresh, expiry", c0);
    assert_eq!(
        shared.drive_expiries.load(Ordering::Relaxed) - expiries,
        2,
        "the refreshed drive and the last one ran out"
    );
    assert_eq!(
        refusals(from),
        vec![(
            from + 4,
            "drive validity must be a duration in (0, 10] s of HAL time"
        )]
    );
    assert_eq!(rt.hold_cause(), HoldCause::None);

    // Listeners connecting mid-run (a monitor or `chironctl`): created here (not counted),
    // in three groups, 100 cycles each. (1) Subscribers to the state, status and telemetry:
    // ports of the HAL and of the daemon's non-RT thread, nothing on the RT thread changes.
    // (2) A subscriber to the commands and (3) a listener on the command event: the RT
    // thread's publisher and notifier open the connection to the new port on their next send
    // (iceoryx2 updates a port's connections inside `send`/`notify`).
    let node = chiron_ipc_types::service::create_node("alloc-test-listener").unwrap();
    let mut connects: Vec<(&str, Vec<usize>)> = Vec::new();
    let mut seq = 500u64;
    let mut keep_subs = Vec::new();
    let mut keep_state = Vec::new();
    let mut keep_listener = Vec::new();
    for group in [
        "state/status/telemetry subscribers",
        "command subscriber",
        "command-event listener",
    ] {
        match group {
            "state/status/telemetry subscribers" => {
                keep_state.push(
                    chiron_ipc_types::service::state(&node, &names)
                        .unwrap()
                        .subscriber_builder()
                        .create()
                        .unwrap(),
                );
                let _status = chiron_ipc_types::service::daemon_status(&node, &names)
                    .unwrap()
                    .subscriber_builder()
                    .create()
                    .unwrap();
                let _telemetry = chiron_ipc_types::service::telemetry(&node, &names)
                    .unwrap()
                    .subscriber_builder()
                    .create()
                    .unwrap();
            }
            "command subscriber" => keep_subs.push(
                chiron_ipc_types::service::command(&node, &names)
                    .unwrap()
                    .subscriber_builder()
                    .create()
                    .unwrap(),
            ),
            _ => keep_listener.push(
                chiron_ipc_types::service::event(&node, &names.command_event)
                    .unwrap()
                    .listener_builder()
                    .create()
                    .unwrap(),
            ),
        }
        let mut per_cycle = vec![0usize; 100];
        let c0 = begin!();
        for a in per_cycle.iter_mut() {
            seq += 1;
            let before = ALLOC.count();
            cycle(&mut rt, seq, true);
            *a = ALLOC.count() - before;
        }
        let connect_name = match group {
            "state/status/telemetry subscribers" => "connect: state/status/telemetry subs",
            "command subscriber" => "connect: command subscriber",
            _ => "connect: command-event listener",
        };
        // the first cycle after the connect on its own; the other 99 are a path of their own
        let first = per_cycle[0];
        let rest: usize = per_cycle[1..].iter().sum();
        let published = shared.cycles.load(Ordering::SeqCst) - c0;
        assert_eq!(published, 100);
        paths.push((connect_name, rest, 99));
        connects.push((group, per_cycle));
        let _ = first;
    }

    // iceoryx2's own cost of publishing one sample (loan + send), measured on the HAL's state
    // publisher: the only allocation the RT loop is allowed.
    ALLOC.reset();
    ALLOC.start();
    for _ in 0..1000 {
        hal.publish_state(&state);
    }
    ALLOC.stop();
    let per_publish = ALLOC.count();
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
    // Per path: allocations per published command, beside iceoryx2's loan.
    let per_loan = per_publish as f64 / 1000.0;
    eprintln!("allocations per cycle, by path (iceoryx2's loan: {per_loan} per publish):");
    eprintln!(
        "  {:<34} {:>8} {:>8} {:>10}",
        "path", "commands", "allocs", "per cycle"
    );
    for &(name, a, published) in [
        ("steady state, requests applied", allocations, 1000u64),
        ("daemon hold entered and left", hold_allocations, 1000),
    ]
    .iter()
    .chain(paths.iter())
    {
        eprintln!(
            "  {name:<34} {published:>8} {a:>8} {:>10.3}",
            a as f64 / published.max(1) as f64
        );
    }
    for (group, per_cycle) in &connects {
        eprintln!(
            "  the first cycle after a {group} connected: {} allocations (then {} per cycle)",
            per_cycle[0], per_cycle[1]
        );
    }
    for &(name, a, published) in &paths {
        assert_eq!(
            a as f64,
            published as f64 * per_loan,
            "path '{name}': {a} allocations for {published} commands; iceoryx2's loan accounts for {}",
            published as f64 * per_loan
        );
    }
    // The state, status and telemetry listeners change nothing on the RT thread.
    assert_eq!(connects[0].1[0] as f64, per_loan, "{connects:?}");
    // A command subscriber or command-event listener costs the RT thread iceoryx2's
    // connection set-up in the first cycle after it connected, once (documented in
    // ports.rs: iceoryx2 0.10 updates a port's connections only inside its own send/notify).
    for (group, per_cycle) in &connects[1..] {
        assert!(
            per_cycle[0] as f64 > per_loan,
            "{group}: the connect is expected to cost the RT thread (if this fails, iceoryx2 \
             no longer connects on send: update ports.rs's note and make this path strict)"
        );
    }
    assert_eq!(
        answered.get(),
        2300 + 1 + 200 + 200 + 100 + 200 + 200 + 100 + 200 + 300
    );
}
