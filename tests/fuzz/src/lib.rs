//! The bodies of Chiron's fuzz targets: one plain function per target, called by the
//! cargo-fuzz binaries in `tests/fuzz/libfuzzer/fuzz_targets/` (libFuzzer, see `scripts/fuzz`) and by the
//! corpus replay test `tests/corpus_replay.rs`, which feeds every file of
//! `tests/fuzz/corpus/<target>/` through the same function in `cargo test` on stable Rust.
//!
//! Each function takes arbitrary bytes and panics only when a property is broken (a finding):
//! * no panic in the code under test: bad input is an `Err`, never a crash;
//! * no hang: every loop over the input is bounded by [`MAX_OPS`] steps;
//! * no set-point outside the joint limits / effort limits the daemon was given, and no
//!   non-finite set-point from the daemon or the HAL's command timeout.
//!
//! [`TARGETS`] lists every target by the name of its fuzz binary and corpus folder.

use chiron_can_hal::cia402::{DeviceStateMachine, HostStateMachine, State, Target};
use chiron_can_hal::codec::decode;
use chiron_can_hal::frame::CanFrame;
use chiron_can_hal::mapping::{CanConfig, ModelJoint};
use chiron_can_hal::transport::{MAX_FRAMES_PER_DATAGRAM, decode_datagram};
use chiron_daemon::config::DaemonConfig;
use chiron_daemon::daemon::build_plugins;
use chiron_daemon::ports::MemoryPorts;
use chiron_daemon::robot::RobotDescription;
use chiron_daemon::rt_loop::{ControlItem, LoopConfig, RtChannels, RtCommand, RtLoop};
use chiron_daemon::shared::Shared;
use chiron_hal::timeout::{CommandTimeout, HoldFeedforward, HoldGains, TimeoutConfig};
use chiron_ipc_types::{
    CommandHeader, HalSafePolicy, JointCommand, JointList, JointMode, JointSetpoint, JointState,
    MAX_JOINTS, RobotState, SCHEMA_VERSION, StateHeader, Zeroed, decode_name,
};
use std::cell::RefCell;
use std::path::Path;
use std::sync::Arc;

/// Upper bound on the operations one input drives (cycles, state-machine steps): no input can
/// make a target loop for long.
pub const MAX_OPS: usize = 256;

/// A fuzz target: its name (fuzz binary and corpus folder) and its body.
pub struct FuzzTarget {
    /// Name of the cargo-fuzz binary and of `tests/fuzz/corpus/<name>/`.
    pub name: &'static str,
    /// The body: arbitrary bytes in, a panic only for a broken property.
    pub run: fn(&[u8]),
}

/// Every target.
pub const TARGETS: &[FuzzTarget] = &[
    FuzzTarget {
        name: "daemon_cycle",
        run: daemon_cycle,
    },
    FuzzTarget {
        name: "hal_timeout",
        run: hal_timeout,
    },
    FuzzTarget {
        name: "can_frame",
        run: can_frame,
    },
    FuzzTarget {
        name: "cia402",
        run: cia402,
    },
    FuzzTarget {
        name: "urdf",
        run: urdf,
    },
    FuzzTarget {
        name: "yaml_daemon",
        run: yaml_daemon,
    },
    FuzzTarget {
        name: "yaml_controller",
        run: yaml_controller,
    },
    FuzzTarget {
        name: "yaml_can_mapping",
        run: yaml_can_mapping,
    },
    FuzzTarget {
        name: "yaml_scenario",
        run: yaml_scenario,
    },
    FuzzTarget {
        name: "yaml_robot",
        run: yaml_robot,
    },
];

/// A cursor over the input; reads past the end give `None`.
struct Input<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Input<'a> {
    fn new(data: &'a [u8]) -> Self {
        Input { data, pos: 0 }
    }

    fn u8(&mut self) -> Option<u8> {
        let b = *self.data.get(self.pos)?;
        self.pos += 1;
        Some(b)
    }

    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes([self.u8()?, self.u8()?]))
    }

    fn u64(&mut self) -> Option<u64> {
        let b = self.take(8);
        (b.len() == 8).then(|| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }

    fn f64(&mut self) -> Option<f64> {
        self.u64().map(f64::from_bits)
    }

    /// Up to `n` bytes (fewer at the end).
    fn take(&mut self, n: usize) -> &'a [u8] {
        let end = (self.pos + n).min(self.data.len());
        let s = &self.data[self.pos..end];
        self.pos = end;
        s
    }
}

/// Plain-old-data messages: every bit pattern of their bytes is a valid value (only integers,
/// floats and byte arrays, `repr(C)`).
///
/// # Safety
/// Implement only for types of which any byte content is a valid value.
unsafe trait Pod: Copy {}
// SAFETY: u32 / u64 / f64 fields and byte arrays only (ipc-types, repr(C)).
unsafe impl Pod for RobotState {}
// SAFETY: as above.
unsafe impl Pod for JointList {}
// SAFETY: as above.
unsafe impl Pod for JointCommand {}

/// Overwrites `bytes` of `value`'s memory from `offset` (modulo its size), clipped at its end.
fn patch<T: Pod>(value: &mut T, offset: usize, bytes: &[u8]) {
    let size = std::mem::size_of::<T>();
    let off = offset % size;
    let n = bytes.len().min(size - off);
    // SAFETY: `off + n <= size`, the source is `n` readable bytes not overlapping `value`, and
    // `T: Pod` makes any resulting bit pattern a valid `T`.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), (value as *mut T as *mut u8).add(off), n)
    }
}

// ---------------------------------------------------------------------------------------------
// daemon_cycle: raw RobotState / JointList bytes (and control requests) into the daemon's cycle
// ---------------------------------------------------------------------------------------------

/// What stays across inputs in one process: the robot and the configuration (the RT loop is
/// built fresh for every input, over in-memory ports, so an input's outcome does not depend on
/// the ones before it).
struct DaemonRig {
    cfg: DaemonConfig,
    robot: RobotDescription,
    homing: Vec<f64>,
}

thread_local! {
    static DAEMON: RefCell<Option<DaemonRig>> = const { RefCell::new(None) };
}

const DAEMON_YAML: &str = "plugins:\n  homing: {type: homing, autostart: true, params: {duration: 0.05}}\n  impedance_control: {type: impedance_control, params: {stiffness: low}}\n";

fn daemon_rig() -> DaemonRig {
    let cfg = DaemonConfig::parse(DAEMON_YAML, "fuzz.yaml").expect("fuzz daemon config");
    let robot = RobotDescription::load(&cfg).expect("built-in robot");
    let homing = robot.homing.iter().map(|h| h.unwrap_or(0.0)).collect();
    DaemonRig { cfg, robot, homing }
}

/// Checks every set-point of a command the daemon published: valid (finite, gains >= 0), an
/// impedance position reference inside the joint's limits, a torque-mode effort inside its
/// effort limit. `list` is the joint list the command answers (HAL order), `robot` the
/// daemon's joints (by name).
fn check_command(c: &JointCommand, list: &JointList, robot: &RobotDescription) {
    let n = (c.header.joint_count as usize).min(MAX_JOINTS);
    for (i, sp) in c.joints[..n].iter().enumerate() {
        let name = decode_name(&list.joints[i].name);
        assert!(
            sp.is_valid(),
            "command {}: joint {i} ({name}) has an invalid set-point {sp:?}",
            c.header.sequence
        );
        let Some(m) = robot.index_of(name) else {
            // a HAL joint the daemon does not know: it may only be the safe set-point
            assert!(
                sp.kp == 0.0 && sp.tau_ff == 0.0,
                "command {}: unknown joint {i} ({name}) is driven: {sp:?}",
                c.header.sequence
            );
            continue;
        };
        let info = &robot.joints[m];
        match JointMode::from_u32(sp.mode) {
            Some(JointMode::Impedance) if sp.kp > 0.0 && info.position_min <= info.position_max => {
                assert!(
                    sp.q_ref >= info.position_min && sp.q_ref <= info.position_max,
                    "command {}: joint {name} q_ref {} outside [{}, {}]",
                    c.header.sequence,
                    sp.q_ref,
                    info.position_min,
                    info.position_max
                );
            }
            Some(JointMode::Torque) => {
                assert!(
                    sp.tau_ff.abs() <= info.effort_max,
                    "command {}: joint {name} torque {} beyond its effort limit {}",
                    c.header.sequence,
                    sp.tau_ff,
                    info.effort_max
                );
            }
            _ => {}
        }
    }
}

/// Raw bytes into the daemon's RT cycle, over in-memory ports on a virtual clock
/// ([`MemoryPorts`]: the same `RtLoop`, plugins and safety code as the daemon; its iceoryx2
/// ports are covered by `bad_headers.rs` and the system tests): the input is a list of
/// operations, each a tag byte and its bytes:
/// * `0`: a state sample: a valid sample (next sequence, fresh stamps, homing posture) with
///   `len` bytes of the input written over it at `offset` (u16 offset, u8 len, bytes);
/// * `1`: a state sample whose first bytes are the input's raw bytes (header included);
/// * `2`: a new joint list (next epoch) patched like `0`;
/// * `3`: a control request (start/stop a plugin, a reset), then a valid sample.
///
/// After each sample the loop steps once; every command it publishes is checked with the
/// limits (see `check_command`).
pub fn daemon_cycle(data: &[u8]) {
    DAEMON.with(|cell| {
        let mut slot = cell.borrow_mut();
        let rig = slot.get_or_insert_with(daemon_rig);
        run_daemon(rig, data);
    });
}

fn run_daemon(rig: &mut DaemonRig, data: &[u8]) {
    let plugins = build_plugins(&rig.cfg, &rig.robot).expect("plugins");
    // the virtual clock starts at 1 s; each state arrives 2 ms after the previous one and is
    // answered 50 µs after its arrival
    let mut now = 1_000_000_000u64;
    let rt_ports = MemoryPorts::new(now);
    let (channels, ends) = RtChannels::with_capacities(64, 64, 8);
    let (mut timing_rx, mut telemetry_rx, mut command_tx, mut ack_rx) =
        (ends.timing, ends.telemetry, ends.commands, ends.acks);
    let loop_cfg = LoopConfig {
        hal_lost_periods: 1000,
        overrun_limit: 5,
        ..LoopConfig::default()
    };
    let mut rt = RtLoop::new(
        rt_ports,
        rig.robot.clone(),
        plugins,
        Arc::new(Shared::default()),
        channels,
        loop_cfg,
    );
    // the epoch is fresh per input so that the RT loop meets "a new HAL" first
    static EPOCH: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    let mut epoch = EPOCH.fetch_add(1 << 20, std::sync::atomic::Ordering::Relaxed);
    let joints = &rig.robot.joints;
    let n = joints.len();
    let mut list = JointList::new("fuzz", epoch, 2_000_000, joints);
    rt.ports_mut().set_joint_list(Some(list));
    let mut template = RobotState::zeroed();
    template.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
    template.imu.linear_acceleration = [0.0, 0.0, 9.81];
    for (j, q) in template.joints[..n].iter_mut().zip(&rig.homing) {
        j.position = *q;
    }
    let mut seq = 0u64;
    let mut input = Input::new(data);
    let mut request_id = 0u64;
    for _ in 0..MAX_OPS {
        let Some(tag) = input.u8() else { break };
        seq += 1;
        now += 2_000_000;
        let mut state = template;
        state.header = StateHeader::healthy(list.joint_count as usize, epoch, seq, now, 2_000_000);
        match tag % 4 {
            0 => {
                let offset = input.u16().unwrap_or(0) as usize;
                let len = input.u8().unwrap_or(0) as usize;
                patch(&mut state, offset, input.take(len));
            }
            1 => {
                let len = input.u8().unwrap_or(0) as usize;
                patch(&mut state, 0, input.take(len));
            }
            2 => {
                epoch += 1;
                list.hal_epoch = epoch;
                let offset = input.u16().unwrap_or(0) as usize;
                let len = input.u8().unwrap_or(0) as usize;
                patch(&mut list, offset, input.take(len));
                rt.ports_mut().set_joint_list(Some(list));
                state.header.hal_epoch = list.hal_epoch;
                state.header.joint_count = list.joint_count;
            }
            _ => {
                let which = input.u8().unwrap_or(0);
                let plugin = (which as usize >> 2) % 3; // 2: a plugin that does not exist
                let cmd = match which % 3 {
                    0 => RtCommand::Start(plugin),
                    1 => RtCommand::Stop(plugin),
                    _ => RtCommand::Reset,
                };
                request_id += 1;
                let _ = command_tx.push(ControlItem::now(request_id, cmd));
            }
        }
        rt.ports_mut().offer_state(state, now, now + 50_000);
        // one step takes it (the wait ends at its arrival); bounded all the same
        for _ in 0..16 {
            if !rt.ports_mut().state_pending() {
                break;
            }
            rt.step();
        }
        assert!(
            !rt.ports_mut().state_pending(),
            "the loop did not take state {seq}"
        );
        if let Some(c) = rt.ports_mut().take_command() {
            check_command(&c, &list, &rig.robot);
        }
        while timing_rx.pop().is_ok() {}
        while telemetry_rx.pop().is_ok() {}
        while ack_rx.pop().is_ok() {}
    }
}

// ---------------------------------------------------------------------------------------------
// hal_timeout: the HAL's command timeout under arbitrary commands and measurements
// ---------------------------------------------------------------------------------------------

/// Raw `JointCommand` bytes and joint states into the HAL's [`CommandTimeout`]: the first bytes
/// choose the settings (hold cycles, ramp, safe-hold time and policy, feed-forward, joint count;
/// within the ranges the HAL's command line accepts) and the hold gains (any f64), then each cycle reads a tag byte (fresh command or none, a drive fault) and
/// patches of a valid command (sequence of the cycle) and of the measured joint states.
/// Property: every set-point the HAL would apply is valid (finite, gains >= 0), in every mode.
pub fn hal_timeout(data: &[u8]) {
    let mut input = Input::new(data);
    let n = (input.u8().unwrap_or(4) as usize % 8) + 1;
    // settings inside the ranges the HAL's command line accepts (hal/src/cli.rs refuses the
    // rest): damping >= 0, ramp in (0, 10] s, hold time >= 0, period in (0, 1] s
    let config = TimeoutConfig {
        hold_cycles: input.u8().unwrap_or(2) as u32 % 8,
        safe_damping: input.u8().unwrap_or(40) as f64 * 0.5,
        hold_ramp_s: (input.u8().unwrap_or(30) as f64 + 1.0) * 0.01,
        safe_hold_s: input.u8().unwrap_or(100) as f64 * 0.1,
        safe_policy: if input.u8().unwrap_or(0) & 1 == 0 {
            HalSafePolicy::Hold
        } else {
            HalSafePolicy::Damp
        },
        hold_feedforward: if input.u8().unwrap_or(0) & 1 == 0 {
            HoldFeedforward::None
        } else {
            HoldFeedforward::Applied
        },
    };
    let period_s = (input.u8().unwrap_or(1) as f64 + 1.0) * 0.001;
    let gains: Vec<Option<HoldGains>> = (0..n)
        .map(|_| {
            let present = input.u8().unwrap_or(1) & 1 == 1;
            let kp = input.f64().unwrap_or(100.0);
            let kd = input.f64().unwrap_or(5.0);
            present.then_some(HoldGains { kp, kd })
        })
        .collect();
    let mut timeout = CommandTimeout::new(config, period_s, &gains);
    let mut measured = vec![
        JointState {
            position: 0.1,
            velocity: 0.0,
            effort: 0.0,
            applied_effort: 0.0,
            status: 0,
            reserved: 0,
        };
        n
    ];
    let mut out = [JointSetpoint::OFF; MAX_JOINTS];
    for cycle in 1..=MAX_OPS as u64 {
        let Some(tag) = input.u8() else { break };
        let deadline_ns = cycle * 2_000_000;
        let mut cmd = JointCommand::zeroed();
        cmd.header = CommandHeader {
            schema_version: SCHEMA_VERSION,
            joint_count: n as u32,
            hal_epoch: 1,
            sequence: cycle,
            state_stamp_ns: deadline_ns - 2_000_000,
            stamp_ns: deadline_ns - 1_000_000,
            commander_id: 1,
            flags: 0,
            reserved: 0,
        };
        for sp in &mut cmd.joints[..n] {
            *sp = JointSetpoint {
                mode: JointMode::Impedance as u32,
                reserved: 0,
                tau_ff: 1.0,
                q_ref: 0.2,
                qd_ref: 0.0,
                kp: 50.0,
                kd: 2.0,
            };
        }
        if tag & 2 != 0 {
            let offset = input.u16().unwrap_or(0) as usize;
            let len = input.u8().unwrap_or(0) as usize;
            patch(&mut cmd, offset, input.take(len));
        }
        if tag & 4 != 0 {
            let j = input.u8().unwrap_or(0) as usize % n;
            measured[j].position = input.f64().unwrap_or(0.0);
            measured[j].velocity = input.f64().unwrap_or(0.0);
            measured[j].applied_effort = input.f64().unwrap_or(0.0);
        }
        let fresh = (tag & 1 != 0).then_some(&cmd);
        let force_safe = tag & 8 != 0;
        let mode = timeout.on_cycle(cycle, deadline_ns, fresh, &measured, force_safe, &mut out);
        assert_eq!(mode, timeout.mode());
        for (j, sp) in out[..n].iter().enumerate() {
            assert!(
                sp.is_valid(),
                "cycle {cycle}, mode {mode:?}: joint {j} would get the invalid set-point {sp:?} \
                 (measured {:?})",
                measured[j]
            );
        }
        // the applied torque the drive reports next cycle (what the joint law gives)
        for (j, m) in measured.iter_mut().enumerate() {
            m.applied_effort =
                chiron_hal::drive::joint_effort(&out[j], m.position, m.velocity, 1000.0);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// can_frame: the CANopen codec and the UDP bus datagram decoder
// ---------------------------------------------------------------------------------------------

/// Arbitrary bytes into the CAN decoders: the whole input as one UDP-bus datagram (frames
/// carried are valid standard frames, each decodes or is an error), and every 11 bytes as one
/// frame (id u16, length, 8 data bytes) into the CANopen codec: a decoded message encodes to a
/// valid frame that decodes to the same message.
pub fn can_frame(data: &[u8]) {
    let mut out = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
    let s = decode_datagram(data, &mut out);
    assert!(s.frames <= MAX_FRAMES_PER_DATAGRAM);
    for f in &out[..s.frames] {
        assert!(f.len <= 8 && f.id <= 0x7FF, "datagram carried {f:?}");
        check_codec(f);
    }
    for chunk in data.chunks(11).take(MAX_OPS) {
        let mut c = [0u8; 11];
        c[..chunk.len()].copy_from_slice(chunk);
        let frame = CanFrame {
            id: u16::from_le_bytes([c[0], c[1]]),
            len: c[2],
            data: c[3..11].try_into().expect("8 bytes"),
        };
        check_codec(&frame);
    }
}

fn check_codec(frame: &CanFrame) {
    if let Ok(m) = decode(frame) {
        let f = m.encode();
        assert!(f.id <= 0x7FF && f.len <= 8, "{m:?} encodes to {f:?}");
        assert_eq!(decode(&f), Ok(m), "{frame:?} → {m:?} → {f:?}");
    }
}

// ---------------------------------------------------------------------------------------------
// cia402: the drive-side and host-side state machines
// ---------------------------------------------------------------------------------------------

/// Whether CiA 402 (IEC 61800-7-201) allows the drive to go from `a` to `b` in one step
/// (transitions 1–16; "enable operation" in ready to switch on takes 3 and 4 at once, as many
/// drives do and `DeviceStateMachine` documents).
fn legal_transition(a: State, b: State) -> bool {
    use State as S;
    a == b
        || matches!(
            (a, b),
            (S::NotReadyToSwitchOn, S::SwitchOnDisabled)
                | (S::SwitchOnDisabled, S::ReadyToSwitchOn)
                | (
                    S::ReadyToSwitchOn,
                    S::SwitchedOn | S::SwitchOnDisabled | S::OperationEnabled
                )
                | (
                    S::SwitchedOn,
                    S::OperationEnabled | S::ReadyToSwitchOn | S::SwitchOnDisabled
                )
                | (
                    S::OperationEnabled,
                    S::SwitchedOn | S::ReadyToSwitchOn | S::SwitchOnDisabled | S::QuickStopActive
                )
                | (
                    S::QuickStopActive,
                    S::SwitchOnDisabled | S::OperationEnabled
                )
                | (_, S::FaultReactionActive)
                | (S::FaultReactionActive, S::Fault)
                | (S::Fault, S::SwitchOnDisabled)
        )
}

/// Arbitrary operations on a drive's state machine (controlwords of a previous HAL session,
/// after which the host restarts; faults, quick stops, their ends) and on the host's (any reported statusword, any target): every step is a transition
/// CiA 402 allows, the statusword decodes to the state, and torque is on in "operation
/// enabled" and otherwise only while the drive brakes (quick stop, fault reaction). At the end the host walks the drive back to "operation enabled" (fault reset
/// requested, the fault cleared) within 12 cycles, from wherever the input left it.
pub fn cia402(data: &[u8]) {
    let mut drive = DeviceStateMachine::new();
    let mut host = HostStateMachine::new();
    let mut input = Input::new(data);
    let targets = [Target::Enabled, Target::Disabled, Target::QuickStop];
    for _ in 0..MAX_OPS {
        let Some(op) = input.u8() else { break };
        let before = drive.state();
        match op % 8 {
            0 => {
                // a controlword from a previous HAL session: the host restarts (the only other
                // sender a drive has; within a session the host is its sole sender)
                let cw = input.u16().unwrap_or(0);
                drive.apply_controlword(cw, op & 0x80 != 0);
                host = HostStateMachine::new();
            }
            1 => drive.fault(),
            2 => drive.finish_fault_reaction(),
            3 => drive.quick_stop(),
            4 => drive.disable_voltage(),
            5 => drive.finish_quick_stop(),
            6 => {
                // the host, given any statusword, sends a controlword the drive then applies
                let sw = input.u16().unwrap_or(0);
                let target = targets[(op as usize >> 3) % 3];
                if op & 0x80 != 0 {
                    host.request_fault_reset();
                }
                let cw = host.controlword(State::from_statusword(sw), target);
                drive.apply_controlword(cw, op & 0x40 != 0);
            }
            _ => {
                let target = targets[(op as usize >> 3) % 3];
                let cw = host.controlword(Some(drive.state()), target);
                drive.apply_controlword(cw, op & 0x40 != 0);
            }
        }
        let after = drive.state();
        assert!(
            legal_transition(before, after),
            "op {op:#04x}: {before:?} → {after:?} is no CiA 402 transition"
        );
        check_statusword(&drive);
    }
    host.request_fault_reset();
    let mut trace = Vec::new();
    for _ in 0..12 {
        match drive.state() {
            State::FaultReactionActive => drive.finish_fault_reaction(),
            State::QuickStopActive => drive.finish_quick_stop(),
            _ => {}
        }
        if drive.state() == State::OperationEnabled {
            break;
        }
        let sw = drive.statusword();
        let cw = host.controlword(State::from_statusword(sw), Target::Enabled);
        trace.push((drive.state(), cw));
        let before = drive.state();
        drive.apply_controlword(cw, true);
        assert!(legal_transition(before, drive.state()));
        check_statusword(&drive);
    }
    assert_eq!(
        drive.state(),
        State::OperationEnabled,
        "the host did not enable the drive: {trace:?}"
    );
}

fn check_statusword(drive: &DeviceStateMachine) {
    let sw = drive.statusword();
    assert_eq!(
        State::from_statusword(sw),
        Some(drive.state()),
        "statusword {sw:#06x}"
    );
    // torque in "operation enabled" always; besides only while braking (quick stop, fault
    // reaction: the drive function stays enabled until standstill)
    let s = drive.state();
    if s == State::OperationEnabled {
        assert!(s.torque_enabled());
    }
    if s.torque_enabled() {
        assert!(
            matches!(
                s,
                State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive
            ),
            "torque enabled in {s:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// urdf: the daemon's model loader and the HAL's joint reader
// ---------------------------------------------------------------------------------------------

/// URDF text (any bytes, read as UTF-8 lossily) into the daemon's model loader
/// (`chiron_model::Model::from_urdf_str`) and the HAL's joint reader
/// (`chiron_hal::robot::joints_from_urdf_str`): errors, never panics; a model that loads has a
/// finite neutral configuration; the joints either reader accepts have limits every consumer
/// can clamp with (lower <= upper, effort not NaN and >= 0).
pub fn urdf(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Ok(model) = chiron_model::Model::from_urdf_str(
        &text,
        "fuzz.urdf",
        &chiron_model::LoadOptions::default(),
    ) {
        let q = model.neutral_configuration();
        assert_eq!(q.len(), model.nq());
        assert!(q.iter().all(|v| v.is_finite()), "neutral q {q:?}");
        if let Ok(joints) = chiron_daemon::robot::model_joints(&model) {
            for j in &joints {
                check_limits(j);
            }
        }
    }
    if let Ok(joints) = chiron_hal::robot::joints_from_urdf_str(&text, "fuzz.urdf") {
        assert!(joints.len() <= MAX_JOINTS);
        for j in &joints {
            check_limits(j);
        }
    }
}

fn check_limits(j: &chiron_ipc_types::JointInfo) {
    let name = decode_name(&j.name);
    assert!(
        j.position_min <= j.position_max,
        "joint {name}: limits [{}, {}] inverted",
        j.position_min,
        j.position_max
    );
    assert!(
        j.effort_max >= 0.0,
        "joint {name}: effort limit {}",
        j.effort_max
    );
    // the clamps every consumer applies (dummy HAL, CAN backend, daemon) must not panic
    let _ = 0.0f64.clamp(j.position_min, j.position_max);
    let _ = 0.0f64.clamp(-j.velocity_max, j.velocity_max);
    let _ = chiron_hal::drive::clamp_effort(1.0, j.effort_max);
}

// ---------------------------------------------------------------------------------------------
// YAML: every file kind
// ---------------------------------------------------------------------------------------------

fn text(data: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(data)
}

/// A daemon configuration (`config/chirond/chirond.yaml` kind): parse and validate give a
/// value or an error.
pub fn yaml_daemon(data: &[u8]) {
    if let Ok(cfg) = DaemonConfig::parse(&text(data), "fuzz.yaml") {
        let _ = cfg.validate();
    }
}

/// The controller files (`config/controllers/`): the same text as a suspension file, a stack of
/// tasks and an attitude file.
pub fn yaml_controller(data: &[u8]) {
    let t = text(data);
    let p = Path::new("fuzz.yaml");
    let _ = chiron_control::config::SuspensionFile::parse(&t, p);
    let _ = chiron_control::config::StackProblem::parse(&t, p);
    let _ = chiron_control::config::AttitudeFile::parse(&t, p);
}

thread_local! {
    /// The built-in robot's joints as the HAL reads them (parsed once per thread).
    static BUILTIN_JOINTS: Vec<chiron_ipc_types::JointInfo> = chiron_hal::robot::joints_from_urdf_str(
        chiron_hal::defaults::DEFAULT_URDF,
        "<built-in urdf>",
    )
    .expect("built-in URDF");
    /// The same joints as the CAN HAL's mapping resolves against them.
    static MODEL_JOINTS: Vec<ModelJoint> = BUILTIN_JOINTS.with(|joints| {
        joints
            .iter()
            .map(|j| ModelJoint {
                name: decode_name(&j.name).to_string(),
                position_min: j.position_min,
                position_max: j.position_max,
                velocity_max: j.velocity_max,
                effort_max: j.effort_max,
            })
            .collect()
    });
}

/// The CAN HAL's mapping (`config/hal/can.yaml` kind): parse, resolve against the built-in
/// robot, and for every joint that resolves, the unit conversions stay finite for any raw
/// value (counts, torque units) and within range for any finite value.
pub fn yaml_can_mapping(data: &[u8]) {
    let Ok(cfg) = CanConfig::from_yaml(&text(data), "fuzz.yaml") else {
        return;
    };
    let _ = cfg.resolve(None, "fuzz.yaml");
    let _ = cfg.resolve_imu("fuzz.yaml");
    let _ = cfg.bus_list();
    MODEL_JOINTS.with(|model| {
        let Ok(joints) = cfg.resolve(Some(model), "fuzz.yaml") else {
            return;
        };
        for j in &joints {
            for counts in [i32::MIN, -1, 0, 1, i32::MAX] {
                let q = j.position_from_counts(counts);
                assert!(q.is_finite(), "{}: {counts} counts → {q} rad", j.name);
                let qd = j.velocity_from_counts(counts);
                assert!(qd.is_finite(), "{}: {counts} counts/s → {qd} rad/s", j.name);
            }
            for units in [i16::MIN, -1, 0, 1, i16::MAX] {
                let tau = j.torque_from_units(units);
                assert!(tau.is_finite(), "{}: {units} units → {tau} N·m", j.name);
            }
            for v in [f64::NAN, f64::INFINITY, -1e300, 0.5, 1e300] {
                let _ = j.counts_from_position(v);
                let _ = j.counts_from_velocity(v);
                let _ = j.units_from_torque(v);
            }
            assert!(
                j.position_min <= j.position_max,
                "{}: limits [{}, {}] inverted",
                j.name,
                j.position_min,
                j.position_max
            );
        }
    });
}

/// A scenario file (`config/scenarios/` kind) through the simulator's loader
/// (`Scenario::from_yaml`), and the terrain it describes (rough boxes for a few seeds,
/// disturbances' activity): an error, or a terrain whose boxes are finite.
pub fn yaml_scenario(data: &[u8]) {
    let Ok(s) = chiron_sim_hal::scenario::Scenario::from_yaml(&text(data), Path::new("fuzz.yaml"))
    else {
        return;
    };
    for d in &s.disturbances {
        let _ = d.active(0.5);
    }
    for seed in [0, 7] {
        for b in chiron_sim_hal::scenario::rough_boxes(&s.terrain, seed) {
            assert!(
                b.half_size.iter().chain(&b.quat).all(|v| v.is_finite()),
                "box {b:?}"
            );
        }
    }
}

/// The robot YAML (`config/robots/centauro/centauro.yaml` kind: `motor_pd`, `q_init`, operator
/// bounds) into every reader of it: the daemon's gains and homing posture, the HAL's hold
/// gains, the controller's operator bounds: a value (one entry per joint) or an error.
pub fn yaml_robot(data: &[u8]) {
    let t = text(data);
    BUILTIN_JOINTS.with(|joints| {
        if let Ok((gains, homing)) = chiron_daemon::robot::parse_robot_yaml(&t, "fuzz.yaml", joints)
        {
            assert_eq!(gains.len(), joints.len());
            assert_eq!(homing.len(), joints.len());
        }
        if let Ok(g) = chiron_hal::robot::hold_gains_from_yaml(&t, "fuzz.yaml", joints) {
            assert_eq!(g.len(), joints.len());
        }
    });
    let _ = chiron_control::config::OperatorBounds::from_robot_yaml(&t, Path::new("fuzz.yaml"));
}
