//! Virtual CiA 402 drives: the device side of the protocol (NMT, SDO server with the objects
//! the HAL configures, synchronous PDOs, heartbeat producer, EMCY) over a motor + load model,
//! with faults on demand, and the CAN IMU node ([`crate::imu::VirtualImu`]). Used by
//! `chiron-virtual-drives`, by the tests and by the benchmark.
//!
//! Watchdogs behave as a drive out of its box: all off until configured over SDO.
//! - Heartbeat consumer 0x1016 (sub 1..=4: node id << 16 | time ms; 0 = off). An entry arms at
//!   the first non-boot-up heartbeat of its node (as CANopenNode does); when that node is then
//!   silent for the consumer time: EMCY 0x8130 (error register bit 4), NMT → pre-operational
//!   (0x1029 default: PDOs stop), and the abort connection reaction 0x6007: 0 none, 1 fault,
//!   2 disable voltage, 3 quick stop, which ends per 0x605A (0 at once, 1..=4 at standstill →
//!   switch on disabled, 5..=8 stay in quick stop active). A new heartbeat re-arms the entry.
//! - 0x1006 / 0x1007 are stored and read back; a SYNC timeout (EMCY 0x8100 after 1.5 × 0x1006)
//!   runs only when [`DriveParams::sync_watchdog`] enables it (`--sync-watchdog` of the binary).
//! - Without SYNC the drive runs on: in "operation enabled" it keeps applying its last target
//!   torque, as a real drive does, until a watchdog reacts.
//!
//! Load model per drive (joint side, SI): `J q̈ = τ_motor − b q̇`, integrated with
//! semi-implicit Euler in sub-steps of at most 0.25 ms over the real time between SYNCs.
//! `τ_motor` follows the mode: torque mode (10) applies the target torque; position mode (8)
//! runs the drive's own PD `kp (q_t − q) − kd q̇ + τ_offset`; velocity mode (9) `kv (q̇_t − q̇)`.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::cia402::{DeviceStateMachine, State};
use crate::codec::{self, Message, NmtCommand, NmtState, SdoRequest, SdoResponse};
use crate::frame::CanFrame;
use crate::imu::VirtualImu;
use crate::mapping::{ResolvedImu, ResolvedJoint};
use crate::sdo_config::{
    OD_ABORT_CONNECTION, OD_CYCLE_PERIOD, OD_ERROR_CODE, OD_HEARTBEAT, OD_HEARTBEAT_CONSUMER,
    OD_MODE, OD_MODE_DISPLAY, OD_QUICK_STOP_OPTION, OD_STATUSWORD, OD_SYNC_WINDOW, PDO_DISABLED,
    layout,
};
use crate::transport::{MAX_FRAMES_PER_DATAGRAM, Transport};

/// EMCY / 0x603F code: over-current (CiA 402: short circuit / earth leakage group 0x23xx).
pub const ERR_OVER_CURRENT: u16 = 0x2310;
/// EMCY / 0x603F code: SYNC lost (CiA 301 communication error group: 0x8700 "sync controller").
pub const ERR_SYNC_LOST: u16 = 0x8700;
/// EMCY code: life guard / heartbeat consumer error (CiA 301).
pub const ERR_HEARTBEAT: u16 = 0x8130;
/// SDO abort code: general parameter incompatibility (two consumer entries for one node).
pub const SDO_ABORT_INCOMPATIBLE: u32 = 0x0604_0043;
/// Braking gain of the quick-stop ramp, N·m·s/rad.
pub const QUICK_STOP_GAIN: f64 = 200.0;
/// Speed below which a quick stop counts as at standstill, rad/s.
pub const STANDSTILL: f64 = 0.05;
/// Consumer entries of 0x1016 the virtual drive has.
pub const CONSUMER_ENTRIES: usize = 4;

/// What a virtual drive did on its own (for tests and the binary's log).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriveEventKind {
    /// The heartbeat consumer for this node timed out; the 0x6007 reaction started.
    HeartbeatTimeout {
        /// Monitored node (the master).
        master: u8,
        /// Consumer time, ms.
        consumer_ms: u16,
        /// 0x6007 in force.
        abort_option: i16,
    },
    /// The reaction ended: the power stage no longer follows the (lost) master.
    ReactionDone,
    /// The (opt-in) SYNC watchdog tripped.
    SyncTimeout,
}

/// One event of a virtual drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveEvent {
    /// Node id.
    pub node: u8,
    /// When.
    pub at: Instant,
    /// Power state right after.
    pub state: State,
    /// What.
    pub kind: DriveEventKind,
}

/// Physical and behavioural parameters of one virtual drive.
#[derive(Debug, Clone)]
pub struct DriveParams {
    /// The joint (units, limits, node id) the drive emulates.
    pub joint: ResolvedJoint,
    /// Load inertia seen at the joint, kg·m².
    pub inertia: f64,
    /// Viscous friction, N·m·s/rad.
    pub damping: f64,
    /// Commanded torque above which the drive trips an over-current fault, N·m.
    pub over_current_nm: f64,
    /// Initial joint position, rad.
    pub q0: f64,
    /// Time the power state machine takes for one transition (some drives need seconds).
    pub transition_delay: Duration,
    /// Time the drive takes to display a newly written mode of operation.
    pub mode_switch_delay: Duration,
    /// Opt-in SYNC watchdog: no SYNC for this long while operation is enabled → fault
    /// 0x8700. `None` (default): off, like a drive whose SYNC-timeout reaction is not set.
    pub sync_watchdog: Option<Duration>,
    /// Constant external load on the joint (gravity-like), N·m: holding still takes torque.
    pub load_torque_nm: f64,
    /// Position-mode gains of the drive's own loop: stiffness N·m/rad, damping N·m·s/rad.
    pub csp_gains: (f64, f64),
    /// Velocity-mode gain, N·m·s/rad.
    pub csv_gain: f64,
}

impl DriveParams {
    /// Default drive for `joint`: 0.2 kg·m², 0.5 N·m·s/rad, trips at 1.5 × the effort limit,
    /// starts at the middle of its range (or 0), no artificial delays, no SYNC watchdog, no load.
    pub fn for_joint(joint: ResolvedJoint) -> Self {
        let q0 = if joint.position_min.is_finite() && joint.position_max.is_finite() {
            0.0f64.clamp(joint.position_min, joint.position_max)
        } else {
            0.0
        };
        DriveParams {
            over_current_nm: 1.5 * joint.effort_max,
            joint,
            inertia: 0.2,
            damping: 0.5,
            q0,
            transition_delay: Duration::ZERO,
            mode_switch_delay: Duration::ZERO,
            sync_watchdog: None,
            load_torque_nm: 0.0,
            csp_gains: (200.0, 10.0),
            csv_gain: 5.0,
        }
    }

    /// The default drives ([`DriveParams::for_joint`]) of the joints of `joints` on bus `bus`,
    /// in mapping order: what one [`VirtualBus`] of a multi-bus mapping emulates.
    pub fn for_bus(joints: &[ResolvedJoint], bus: usize) -> Vec<Self> {
        joints
            .iter()
            .filter(|j| j.bus == bus)
            .cloned()
            .map(Self::for_joint)
            .collect()
    }
}

/// A fault or event injected into the virtual bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Injection {
    /// The drive at this node trips over-current (fault 0x2310, EMCY).
    OverCurrent(u8),
    /// The drive ignores SYNC for this long (its watchdog then faults it).
    LoseSync(u8, Duration),
    /// The drive stops producing heartbeats (PDOs go on).
    StopHeartbeat(u8),
    /// The drive produces heartbeats again.
    ResumeHeartbeat(u8),
    /// Send this many garbage frames / datagrams (unknown COB-IDs, wrong DLCs, random bytes).
    Garbage(u32),
    /// The drive stops sending its TxPDOs (heartbeat and everything else go on).
    StopTxPdo(u8),
    /// The drive sends its TxPDOs again.
    ResumeTxPdo(u8),
    /// The IMU node falls silent.
    SilenceImu,
    /// The IMU node speaks again.
    ResumeImu,
    /// An error frame reporting bus-off is put on the bus (as a controller would report it).
    BusOff,
}

/// One emulated drive.
pub struct VirtualDrive {
    p: DriveParams,
    node: u8,
    sm: DeviceStateMachine,
    nmt: NmtState,
    od: HashMap<(u16, u8), u32>,
    pdo_enabled: [bool; 4],
    heartbeat_ms: u16,
    heartbeat_stopped: bool,
    last_heartbeat: Instant,
    ignore_sync_until: Option<Instant>,
    last_sync: Option<Instant>,
    last_step: Instant,
    txpdo_stopped: bool,
    consumers: [(u8, u16); CONSUMER_ENTRIES],
    consumer_armed: [Option<Instant>; CONSUMER_ENTRIES],
    consumer_timed_out: [bool; CONSUMER_ENTRIES],
    cycle_period_us: u32,
    sync_window_us: u32,
    abort_option: i16,
    quick_stop_option: i16,
    reacting: bool,
    /// Events since the last [`VirtualDrive::take_events`].
    events: Vec<DriveEvent>,
    mode: i8,
    mode_display: i8,
    mode_switch_at: Option<Instant>,
    pending_cw: Option<(u16, Instant)>,
    applied_cw: u16,
    target_torque: i16,
    target_position: i32,
    target_velocity: i32,
    error_code: u16,
    q: f64,
    qd: f64,
    tau: f64,
}

impl VirtualDrive {
    /// A drive just powered up (it sends its boot-up heartbeat on the first [`VirtualDrive::tick`]).
    pub fn new(p: DriveParams, now: Instant) -> Self {
        VirtualDrive {
            node: p.joint.node_id,
            q: p.q0,
            p,
            sm: DeviceStateMachine::new(),
            nmt: NmtState::BootUp,
            od: HashMap::new(),
            pdo_enabled: [false; 4],
            heartbeat_ms: 0,
            heartbeat_stopped: false,
            last_heartbeat: now,
            ignore_sync_until: None,
            last_sync: None,
            last_step: now,
            txpdo_stopped: false,
            consumers: [(0, 0); CONSUMER_ENTRIES],
            consumer_armed: [None; CONSUMER_ENTRIES],
            consumer_timed_out: [false; CONSUMER_ENTRIES],
            cycle_period_us: 0,
            sync_window_us: 0,
            // factory defaults: fault on a lost connection, quick-stop ramp (watchdogs off)
            abort_option: 1,
            quick_stop_option: 2,
            reacting: false,
            events: Vec::new(),
            mode: 0,
            mode_display: 0,
            mode_switch_at: None,
            pending_cw: None,
            applied_cw: 0,
            target_torque: 0,
            target_position: 0,
            target_velocity: 0,
            error_code: 0,
            qd: 0.0,
            tau: 0.0,
        }
    }

    /// Node id.
    pub fn node(&self) -> u8 {
        self.node
    }

    /// Joint position, rad.
    pub fn position(&self) -> f64 {
        self.q
    }

    /// Power state.
    pub fn state(&self) -> State {
        self.sm.state()
    }

    /// Torque the motor applies now, N·m.
    pub fn torque(&self) -> f64 {
        self.tau
    }

    /// Takes the events recorded since the last call.
    pub fn take_events(&mut self) -> Vec<DriveEvent> {
        std::mem::take(&mut self.events)
    }

    fn record(&mut self, now: Instant, kind: DriveEventKind) {
        self.events.push(DriveEvent {
            node: self.node,
            at: now,
            state: self.sm.state(),
            kind,
        });
    }

    /// The heartbeat consumer: a timed-out entry raises EMCY 0x8130, goes pre-operational and
    /// runs the 0x6007 reaction.
    fn supervise_consumers(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        if !matches!(self.nmt, NmtState::PreOperational | NmtState::Operational) {
            return;
        }
        for k in 0..CONSUMER_ENTRIES {
            let (node, ms) = self.consumers[k];
            if node == 0 || node > 127 || ms == 0 || self.consumer_timed_out[k] {
                continue;
            }
            let Some(t) = self.consumer_armed[k] else {
                continue;
            };
            if now.duration_since(t) < Duration::from_millis(ms as u64) {
                continue;
            }
            self.consumer_timed_out[k] = true;
            self.error_code = ERR_HEARTBEAT;
            out.push(
                Message::Emcy {
                    node: self.node,
                    code: ERR_HEARTBEAT,
                    register: 0x11,
                    vendor: [0x1B, k as u8 + 1, 0, 0, 0],
                }
                .encode(),
            );
            self.nmt = NmtState::PreOperational; // 0x1029 default: PDOs stop
            match self.abort_option {
                1 => {
                    self.sm.fault();
                    self.sm.finish_fault_reaction();
                }
                2 => self.sm.disable_voltage(),
                3 => {
                    self.sm.quick_stop();
                    if self.quick_stop_option == 0 {
                        self.sm.finish_quick_stop(); // "disable drive function" at once
                    }
                }
                _ => {}
            }
            self.reacting = self.abort_option != 0;
            self.record(
                now,
                DriveEventKind::HeartbeatTimeout {
                    master: node,
                    consumer_ms: ms,
                    abort_option: self.abort_option,
                },
            );
        }
        if self.reacting && !self.sm.state().torque_enabled()
            || self.reacting
                && self.sm.state() == State::QuickStopActive
                && (5..=8).contains(&self.quick_stop_option)
                && self.qd.abs() < STANDSTILL
        {
            self.reacting = false;
            self.record(now, DriveEventKind::ReactionDone);
        }
    }

    fn trip(&mut self, code: u16, out: &mut Vec<CanFrame>) {
        if self.sm.state() == State::Fault || self.sm.state() == State::FaultReactionActive {
            return;
        }
        self.error_code = code;
        self.sm.fault();
        let register = if code & 0xF000 == 0x2000 { 0x03 } else { 0x11 };
        out.push(
            Message::Emcy {
                node: self.node,
                code,
                register,
                vendor: [0; 5],
            }
            .encode(),
        );
    }

    /// Applies an injection addressed to this drive.
    pub fn inject(&mut self, what: Injection, now: Instant, out: &mut Vec<CanFrame>) {
        match what {
            Injection::OverCurrent(_) => self.trip(ERR_OVER_CURRENT, out),
            Injection::LoseSync(_, d) => self.ignore_sync_until = Some(now + d),
            Injection::StopHeartbeat(_) => self.heartbeat_stopped = true,
            Injection::ResumeHeartbeat(_) => self.heartbeat_stopped = false,
            Injection::StopTxPdo(_) => self.txpdo_stopped = true,
            Injection::ResumeTxPdo(_) => self.txpdo_stopped = false,
            _ => {}
        }
    }

    fn reset(&mut self, now: Instant) {
        let p = self.p.clone();
        let q = self.q;
        let qd = self.qd;
        *self = VirtualDrive::new(p, now);
        self.q = q;
        self.qd = qd;
    }

    /// Handles one frame addressed to the bus; answers go to `out`.
    pub fn handle(&mut self, msg: &Message, now: Instant, out: &mut Vec<CanFrame>) {
        match *msg {
            Message::Nmt { command, node } if node == 0 || node == self.node => match command {
                NmtCommand::Start => self.nmt = NmtState::Operational,
                NmtCommand::Stop => self.nmt = NmtState::Stopped,
                NmtCommand::PreOperational => self.nmt = NmtState::PreOperational,
                NmtCommand::ResetNode | NmtCommand::ResetCommunication => self.reset(now),
            },
            Message::SdoRequest { node, request } if node == self.node => {
                if matches!(self.nmt, NmtState::PreOperational | NmtState::Operational) {
                    let response = self.sdo(request, now);
                    out.push(
                        Message::SdoResponse {
                            node: self.node,
                            response,
                        }
                        .encode(),
                    );
                }
            }
            Message::RxPdo1 {
                node,
                controlword,
                target_torque,
                target_position,
            } if node == self.node && self.nmt == NmtState::Operational && self.pdo_enabled[0] => {
                match self.pending_cw {
                    Some((cw, _)) if cw == controlword => {}
                    _ if controlword == self.applied_cw => self.pending_cw = None,
                    _ => self.pending_cw = Some((controlword, now)),
                }
                self.target_torque = target_torque;
                self.target_position = target_position;
            }
            Message::RxPdo2 {
                node,
                target_velocity,
            } if node == self.node && self.nmt == NmtState::Operational && self.pdo_enabled[1] => {
                self.target_velocity = target_velocity;
            }
            Message::Sync => self.on_sync(now, out),
            Message::Heartbeat { node, state } if state != NmtState::BootUp => {
                for k in 0..CONSUMER_ENTRIES {
                    if self.consumers[k].0 == node && self.consumers[k].1 > 0 {
                        self.consumer_armed[k] = Some(now);
                        self.consumer_timed_out[k] = false;
                    }
                }
            }
            _ => {}
        }
    }

    fn on_sync(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        if let Some(until) = self.ignore_sync_until {
            if now < until {
                return;
            }
            self.ignore_sync_until = None;
        }
        let dt = now.duration_since(self.last_step).as_secs_f64().min(0.05);
        self.last_step = now;
        self.last_sync = Some(now);
        self.integrate(dt);
        if self.nmt != NmtState::Operational {
            return;
        }
        // apply the controlword latched from the last RxPDO (after the transition delay)
        if let Some((cw, since)) = self.pending_cw
            && now.duration_since(since) >= self.p.transition_delay
        {
            self.pending_cw = None;
            self.applied_cw = cw;
            if self.sm.apply_controlword(cw, true) {
                self.error_code = 0;
                out.push(
                    Message::Emcy {
                        node: self.node,
                        code: 0,
                        register: 0,
                        vendor: [0; 5],
                    }
                    .encode(),
                );
            }
        }
        self.sm.finish_fault_reaction();
        let mut cmd = self.motor_torque();
        if self.mode_display == 10 {
            // torque mode: a commanded torque beyond the current limit trips the drive
            if self.sm.state() == State::OperationEnabled && cmd.abs() > self.p.over_current_nm {
                self.trip(ERR_OVER_CURRENT, out);
            }
        } else {
            // position / velocity mode: the drive's own loop saturates at the joint's effort limit
            cmd = cmd.clamp(-self.p.joint.effort_max, self.p.joint.effort_max);
        }
        self.tau = if self.sm.state().torque_enabled() {
            cmd.clamp(-self.p.over_current_nm, self.p.over_current_nm)
        } else {
            0.0
        };
        if self.pdo_enabled[2] && !self.txpdo_stopped {
            out.push(
                Message::TxPdo1 {
                    node: self.node,
                    statusword: self.sm.statusword(),
                    position: self.p.joint.counts_from_position(self.q),
                    torque: self.p.joint.units_from_torque(self.tau),
                }
                .encode(),
            );
        }
        if self.pdo_enabled[3] && !self.txpdo_stopped {
            out.push(
                Message::TxPdo2 {
                    node: self.node,
                    velocity: self.p.joint.counts_from_velocity(self.qd),
                    error_code: self.error_code,
                    mode_display: self.mode_display,
                }
                .encode(),
            );
        }
    }

    fn motor_torque(&self) -> f64 {
        let j = &self.p.joint;
        match self.sm.state() {
            State::OperationEnabled => match self.mode_display {
                10 => j.torque_from_units(self.target_torque),
                8 => {
                    let (kp, kd) = self.p.csp_gains;
                    kp * (j.position_from_counts(self.target_position) - self.q) - kd * self.qd
                        + j.torque_from_units(self.target_torque)
                }
                9 => self.p.csv_gain * (j.velocity_from_counts(self.target_velocity) - self.qd),
                _ => 0.0,
            },
            State::QuickStopActive => -QUICK_STOP_GAIN * self.qd,
            _ => 0.0,
        }
    }

    fn integrate(&mut self, dt: f64) {
        let steps = ((dt / 0.000_25).ceil() as usize).max(1);
        let h = dt / steps as f64;
        for _ in 0..steps {
            if self.sm.state() == State::QuickStopActive {
                // the quick-stop ramp is the drive's own fast loop: evaluated every sub-step
                self.tau = (-QUICK_STOP_GAIN * self.qd)
                    .clamp(-self.p.over_current_nm, self.p.over_current_nm);
            }
            let qdd =
                (self.tau + self.p.load_torque_nm - self.p.damping * self.qd) / self.p.inertia;
            self.qd += h * qdd;
            self.q += h * self.qd;
        }
        if self.sm.state() == State::QuickStopActive
            && self.qd.abs() < STANDSTILL
            && !(5..=8).contains(&self.quick_stop_option)
        {
            self.sm.finish_quick_stop();
        }
    }

    /// Time-driven behaviour: boot-up, heartbeats, SYNC watchdog, mode display.
    pub fn tick(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        if self.nmt == NmtState::BootUp {
            out.push(
                Message::Heartbeat {
                    node: self.node,
                    state: NmtState::BootUp,
                }
                .encode(),
            );
            self.nmt = NmtState::PreOperational;
            self.last_heartbeat = now;
        }
        if self.heartbeat_ms > 0
            && !self.heartbeat_stopped
            && now.duration_since(self.last_heartbeat)
                >= Duration::from_millis(self.heartbeat_ms as u64)
        {
            self.last_heartbeat = now;
            out.push(
                Message::Heartbeat {
                    node: self.node,
                    state: self.nmt,
                }
                .encode(),
            );
        }
        if let Some(at) = self.mode_switch_at
            && now >= at
        {
            self.mode_display = self.mode;
            self.mode_switch_at = None;
        }
        if self.sm.state() == State::OperationEnabled
            && let Some(wd) = self.p.sync_watchdog
            && let Some(t) = self.last_sync
            && now.duration_since(t) > wd
        {
            self.trip(ERR_SYNC_LOST, out);
            self.sm.finish_fault_reaction();
            self.record(now, DriveEventKind::SyncTimeout);
        }
        // no SYNC for a while: the drive runs on its own clock (still applying its last
        // torque while operation is enabled, braking while a quick stop runs)
        if now.duration_since(self.last_step) > Duration::from_millis(5) {
            let dt = now.duration_since(self.last_step).as_secs_f64().min(0.05);
            self.last_step = now;
            let cmd = self.motor_torque();
            self.tau = if self.sm.state().torque_enabled() {
                cmd.clamp(-self.p.over_current_nm, self.p.over_current_nm)
            } else {
                0.0
            };
            self.integrate(dt);
        }
        self.supervise_consumers(now, out);
    }

    fn sdo(&mut self, request: SdoRequest, now: Instant) -> SdoResponse {
        match request {
            SdoRequest::Upload { index, sub } => {
                let value = match (index, sub) {
                    (OD_STATUSWORD, 0) => Some((self.sm.statusword() as u32, 2)),
                    (OD_MODE, 0) => Some((self.mode as u8 as u32, 1)),
                    (OD_MODE_DISPLAY, 0) => Some((self.mode_display as u8 as u32, 1)),
                    (OD_ERROR_CODE, 0) => Some((self.error_code as u32, 2)),
                    (OD_HEARTBEAT, 0) => Some((self.heartbeat_ms as u32, 2)),
                    (OD_HEARTBEAT_CONSUMER, 0) => Some((CONSUMER_ENTRIES as u32, 1)),
                    (OD_HEARTBEAT_CONSUMER, s) if (1..=CONSUMER_ENTRIES as u8).contains(&s) => {
                        let (node, ms) = self.consumers[s as usize - 1];
                        Some(((node as u32) << 16 | ms as u32, 4))
                    }
                    (OD_CYCLE_PERIOD, 0) => Some((self.cycle_period_us, 4)),
                    (OD_SYNC_WINDOW, 0) => Some((self.sync_window_us, 4)),
                    (OD_ABORT_CONNECTION, 0) => Some((self.abort_option as u16 as u32, 2)),
                    (OD_QUICK_STOP_OPTION, 0) => Some((self.quick_stop_option as u16 as u32, 2)),
                    _ => self.od.get(&(index, sub)).map(|v| (*v, 4)),
                };
                match value {
                    Some((value, size)) => SdoResponse::Uploaded {
                        index,
                        sub,
                        value,
                        size,
                    },
                    None => SdoResponse::Abort {
                        index,
                        sub,
                        code: codec::SDO_ABORT_NO_OBJECT,
                    },
                }
            }
            SdoRequest::Download {
                index, sub, value, ..
            } => match self.download(index, sub, value, now) {
                Ok(()) => SdoResponse::Downloaded { index, sub },
                Err(code) => SdoResponse::Abort { index, sub, code },
            },
            SdoRequest::Abort { index, sub, code } => SdoResponse::Abort { index, sub, code },
        }
    }

    fn download(&mut self, index: u16, sub: u8, value: u32, now: Instant) -> Result<(), u32> {
        match (index, sub) {
            (OD_MODE, 0) => {
                let mode = value as u8 as i8;
                if !matches!(mode, 8..=10) {
                    return Err(codec::SDO_ABORT_BAD_VALUE);
                }
                self.mode = mode;
                self.mode_switch_at = Some(now + self.p.mode_switch_delay);
                Ok(())
            }
            (OD_HEARTBEAT, 0) => {
                self.heartbeat_ms = value as u16;
                Ok(())
            }
            (OD_HEARTBEAT_CONSUMER, s) if (1..=CONSUMER_ENTRIES as u8).contains(&s) => {
                if value >> 24 != 0 {
                    return Err(codec::SDO_ABORT_BAD_VALUE);
                }
                let node = (value >> 16) as u8;
                let ms = value as u16;
                let enabled = (1..=127).contains(&node) && ms > 0;
                let k = s as usize - 1;
                if enabled
                    && self
                        .consumers
                        .iter()
                        .enumerate()
                        .any(|(i, &(n, t))| i != k && n == node && t > 0)
                {
                    return Err(SDO_ABORT_INCOMPATIBLE);
                }
                self.consumers[k] = (node, ms);
                self.consumer_armed[k] = None;
                self.consumer_timed_out[k] = false;
                Ok(())
            }
            (OD_CYCLE_PERIOD, 0) => {
                self.cycle_period_us = value;
                Ok(())
            }
            (OD_SYNC_WINDOW, 0) => {
                self.sync_window_us = value;
                Ok(())
            }
            (OD_ABORT_CONNECTION, 0) => {
                self.abort_option = i16_within(value, 0..=3)?;
                Ok(())
            }
            (OD_QUICK_STOP_OPTION, 0) => {
                self.quick_stop_option = i16_within(value, 0..=8)?;
                Ok(())
            }
            _ => {
                let all = [layout(8), layout(9), layout(10)];
                for k in 0..4 {
                    let (comm, map, base) = (&all[0][k].comm, &all[0][k].map, &all[0][k].base);
                    if index == *comm && sub == 1 {
                        let enable = value & PDO_DISABLED == 0;
                        if enable {
                            if value & 0x7FF != (*base + self.node as u16) as u32 {
                                return Err(codec::SDO_ABORT_BAD_VALUE);
                            }
                            let count = self.od.get(&(*map, 0)).copied().unwrap_or(0) as usize;
                            // any of the mode layouts this drive supports
                            let ok = all.iter().any(|l| {
                                let entries = l[k].entries;
                                !entries.is_empty()
                                    && count == entries.len()
                                    && entries
                                        .iter()
                                        .enumerate()
                                        .all(|(i, e)| self.od.get(&(*map, i as u8 + 1)) == Some(e))
                            });
                            if !ok {
                                return Err(codec::SDO_ABORT_BAD_MAPPING);
                            }
                        }
                        self.pdo_enabled[k] = enable;
                        self.od.insert((index, sub), value);
                        return Ok(());
                    }
                    if index == *comm && sub == 2 {
                        if value != 1 {
                            return Err(codec::SDO_ABORT_BAD_VALUE); // only synchronous, every SYNC
                        }
                        self.od.insert((index, sub), value);
                        return Ok(());
                    }
                    if index == *map && sub <= 8 {
                        if self.pdo_enabled[k] {
                            return Err(codec::SDO_ABORT_BAD_MAPPING); // mapping changes need the PDO disabled
                        }
                        self.od.insert((index, sub), value);
                        return Ok(());
                    }
                }
                Err(codec::SDO_ABORT_NO_OBJECT)
            }
        }
    }
}

/// Counters of a running virtual bus.
#[derive(Debug, Default)]
pub struct VirtualBusStats {
    /// SYNC frames received.
    pub syncs: AtomicU64,
    /// Frames received that did not decode.
    pub malformed: AtomicU64,
    /// Garbage frames / datagrams sent on request.
    pub garbage_sent: AtomicU64,
    /// IMU PDO sets sent.
    pub imu_sent: AtomicU64,
}

/// A running set of virtual drives on one transport, in its own thread.
pub struct VirtualBus {
    tx: mpsc::Sender<Injection>,
    stop: Arc<AtomicBool>,
    stats: Arc<VirtualBusStats>,
    events: Arc<Mutex<Vec<DriveEvent>>>,
    states: Arc<Mutex<Vec<(u8, State, f64)>>>,
    thread: Option<JoinHandle<()>>,
}

impl VirtualBus {
    /// Starts the drives on `transport`.
    pub fn spawn(transport: Box<dyn Transport>, drives: Vec<DriveParams>) -> VirtualBus {
        Self::spawn_with_imu(transport, drives, None)
    }

    /// Starts the drives and, when given, the IMU node on `transport`. The drives' own events
    /// (watchdog reactions) are logged and kept for [`VirtualBus::events`].
    pub fn spawn_with_imu(
        transport: Box<dyn Transport>,
        drives: Vec<DriveParams>,
        imu: Option<ResolvedImu>,
    ) -> VirtualBus {
        Self::spawn_rt(transport, drives, imu, None)
    }

    /// [`VirtualBus::spawn_with_imu`] with the bus thread at SCHED_FIFO `fifo` (if given): real
    /// drives run on their own controllers, so an emulator starved of CPU by a loaded host
    /// would otherwise see a silent master that is not (its heartbeat consumer would fire).
    pub fn spawn_rt(
        mut transport: Box<dyn Transport>,
        drives: Vec<DriveParams>,
        imu: Option<ResolvedImu>,
        fifo: Option<i32>,
    ) -> VirtualBus {
        let (tx, rx) = mpsc::channel::<Injection>();
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(VirtualBusStats::default());
        let events = Arc::new(Mutex::new(Vec::new()));
        let states = Arc::new(Mutex::new(Vec::new()));
        let (stop2, stats2, events2, states2) =
            (stop.clone(), stats.clone(), events.clone(), states.clone());
        let thread = std::thread::Builder::new()
            .name("virtual-drives".into())
            .spawn(move || {
                if fifo.is_some() {
                    for w in chiron_rt::thread::apply(&chiron_rt::thread::RtRequest {
                        fifo_priority: fifo,
                        core_id: None,
                        lock_memory: false,
                        prefault_stack_bytes: 0,
                    }) {
                        tracing::warn!("virtual drives: {w}");
                    }
                }
                let now = Instant::now();
                let mut drives: Vec<VirtualDrive> = drives
                    .into_iter()
                    .map(|p| VirtualDrive::new(p, now))
                    .collect();
                let mut imu = imu.map(|c| VirtualImu::new(c, now));
                let mut last_snapshot = now;
                let mut buf = [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM];
                let mut out: Vec<CanFrame> = Vec::with_capacity(4 * MAX_FRAMES_PER_DATAGRAM);
                let mut rng = 0x9E37_79B9_7F4A_7C15u64;
                // On UDP the bus exists once the master has spoken: the drives "power up" (and
                // send their boot-up heartbeat) at the first frame received.
                let mut powered = false;
                while !stop2.load(Ordering::Relaxed) {
                    out.clear();
                    let now = Instant::now();
                    if powered {
                        for d in drives.iter_mut() {
                            d.tick(now, &mut out);
                        }
                    }
                    while let Ok(inj) = rx.try_recv() {
                        match inj {
                            Injection::Garbage(n) => {
                                for _ in 0..n {
                                    send_garbage(&mut *transport, &mut rng);
                                }
                                stats2.garbage_sent.fetch_add(n as u64, Ordering::Relaxed);
                            }
                            Injection::OverCurrent(node)
                            | Injection::LoseSync(node, _)
                            | Injection::StopHeartbeat(node)
                            | Injection::ResumeHeartbeat(node)
                            | Injection::StopTxPdo(node)
                            | Injection::ResumeTxPdo(node) => {
                                for d in drives.iter_mut().filter(|d| d.node == node) {
                                    d.inject(inj, now, &mut out);
                                }
                            }
                            Injection::SilenceImu | Injection::ResumeImu => {
                                if let Some(i) = imu.as_mut() {
                                    i.silent = inj == Injection::SilenceImu;
                                }
                            }
                            Injection::BusOff => {
                                let mut buf = [0u8; crate::transport::MAX_DATAGRAM];
                                let n = crate::transport::encode_error_datagram(
                                    crate::transport::CAN_ERR_BUSOFF,
                                    &mut buf,
                                );
                                let _ = transport.send_raw(&buf[..n]);
                            }
                        }
                    }
                    let mut fresh = Vec::new();
                    for d in drives.iter_mut() {
                        fresh.extend(d.take_events());
                    }
                    if !fresh.is_empty() {
                        for e in &fresh {
                            tracing::info!(
                                node = e.node,
                                state = ?e.state,
                                "virtual drive: {:?}",
                                e.kind
                            );
                        }
                        events2
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .extend(fresh);
                    }
                    if now.duration_since(last_snapshot) >= Duration::from_millis(1) {
                        last_snapshot = now;
                        let mut st = states2.lock().unwrap_or_else(|p| p.into_inner());
                        st.clear();
                        st.extend(drives.iter().map(|d| (d.node, d.state(), d.torque())));
                    }
                    if !out.is_empty() {
                        let _ = transport.send(&out);
                        out.clear();
                    }
                    // Everything queued is handled before the next tick: a drive thread that
                    // got no CPU for a while must not take its own delay for a silent master.
                    let mut wait = Duration::from_millis(1);
                    for _ in 0..256 {
                        let r = match transport.recv(wait, &mut buf) {
                            Ok(r) => r,
                            Err(_) => {
                                std::thread::sleep(Duration::from_millis(10));
                                break;
                            }
                        };
                        wait = Duration::ZERO;
                        if r.frames == 0 && r.malformed == 0 && r.bus_errors == 0 {
                            break;
                        }
                        stats2.malformed.fetch_add(r.malformed, Ordering::Relaxed);
                        let now = Instant::now();
                        if !powered && r.frames > 0 {
                            powered = true;
                            for d in drives.iter_mut() {
                                d.last_heartbeat = now;
                                d.tick(now, &mut out);
                            }
                        }
                        for f in &buf[..r.frames] {
                            match codec::decode(f) {
                                Ok(m) => {
                                    if m == Message::Sync {
                                        stats2.syncs.fetch_add(1, Ordering::Relaxed);
                                    }
                                    for d in drives.iter_mut() {
                                        d.handle(&m, now, &mut out);
                                    }
                                    if let Some(i) = imu.as_mut() {
                                        let before = i.sent;
                                        i.handle(&m, now, &mut out);
                                        stats2
                                            .imu_sent
                                            .fetch_add(i.sent - before, Ordering::Relaxed);
                                    }
                                }
                                Err(_) => {
                                    stats2.malformed.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                        }
                        if !out.is_empty() {
                            let _ = transport.send(&out);
                            out.clear();
                        }
                    }
                }
            })
            .expect("spawn the virtual drive thread");
        VirtualBus {
            tx,
            stop,
            stats,
            events,
            states,
            thread: Some(thread),
        }
    }

    /// Every drive event so far (watchdog reactions), oldest first.
    pub fn events(&self) -> Vec<DriveEvent> {
        self.events
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Each drive's node, power state and applied torque (N·m), at most 1 ms old.
    pub fn states(&self) -> Vec<(u8, State, f64)> {
        self.states
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Injects a fault or event.
    pub fn inject(&self, what: Injection) {
        let _ = self.tx.send(what);
    }

    /// The bus counters.
    pub fn stats(&self) -> &VirtualBusStats {
        &self.stats
    }

    /// Stops the drives (like killing the process: no goodbye on the bus).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for VirtualBus {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The signed 16-bit object value an SDO download carries in `value`, if within `range`; else
/// the abort "invalid value for parameter".
fn i16_within(value: u32, range: std::ops::RangeInclusive<i16>) -> Result<i16, u32> {
    let v = value as u16 as i16;
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(codec::SDO_ABORT_BAD_VALUE)
    }
}

fn next(rng: &mut u64) -> u64 {
    // xorshift64*: a fixed-seed generator is enough for garbage
    *rng ^= *rng >> 12;
    *rng ^= *rng << 25;
    *rng ^= *rng >> 27;
    rng.wrapping_mul(0x2545_F491_4F6C_DD1D)
}

fn send_garbage(transport: &mut dyn Transport, rng: &mut u64) {
    let r = next(rng);
    match r % 3 {
        0 => {
            // unknown COB-ID (0x400 range: RxPDO3 of some node, unused here)
            let f = CanFrame::new(0x400 | (r >> 8) as u16 & 0x7F, &[0xAA; 8]).expect("valid frame");
            let _ = transport.send(&[f]);
        }
        1 => {
            // a TxPDO1 of node 1 with the wrong length
            let f = CanFrame::new(0x181, &[1, 2, 3]).expect("valid frame");
            let _ = transport.send(&[f]);
        }
        _ => {
            let mut bytes = [0u8; 24];
            for b in bytes.iter_mut() {
                *b = next(rng) as u8;
            }
            let _ = transport.send_raw(&bytes[..(r >> 16) as usize % 24 + 1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::{CW_ENABLE_OPERATION, CW_SHUTDOWN, CW_SWITCH_ON};

    fn joint() -> ResolvedJoint {
        crate::mapping::CanConfig::from_yaml(
            "bus: udp://127.0.0.1:1\njoints:\n  - { name: a, node_id: 5, counts_per_rad: 1000, rated_torque_nm: 10, effort_max: 20, velocity_max: 1, position_min: -1, position_max: 1 }\n",
            "t",
        )
        .unwrap()
        .resolve(None, "t")
        .unwrap()
        .remove(0)
    }

    fn sdo(d: &mut VirtualDrive, request: SdoRequest, now: Instant) -> SdoResponse {
        let mut out = Vec::new();
        d.handle(&Message::SdoRequest { node: 5, request }, now, &mut out);
        match codec::decode(&out[0]).unwrap() {
            Message::SdoResponse { response, .. } => response,
            m => panic!("{m:?}"),
        }
    }

    fn upload(d: &mut VirtualDrive, index: u16, sub: u8, now: Instant) -> u32 {
        match sdo(d, SdoRequest::Upload { index, sub }, now) {
            SdoResponse::Uploaded { value, .. } => value,
            r => panic!("{r:?}"),
        }
    }

    fn download(
        d: &mut VirtualDrive,
        index: u16,
        sub: u8,
        value: u32,
        now: Instant,
    ) -> SdoResponse {
        sdo(
            d,
            SdoRequest::Download {
                index,
                sub,
                value,
                size: 4,
            },
            now,
        )
    }

    /// Enables the drive in torque mode (mode switch and PDO mapping by hand) with a target
    /// torque of 200 ‰ (2 N·m).
    fn enable(d: &mut VirtualDrive, now: Instant) {
        let mut out = Vec::new();
        d.tick(now, &mut out); // boot-up → pre-operational
        assert_eq!(
            download(d, OD_MODE, 0, 10, now),
            SdoResponse::Downloaded {
                index: OD_MODE,
                sub: 0
            }
        );
        for (k, p) in layout(10).iter().enumerate() {
            if p.entries.is_empty() {
                continue;
            }
            download(d, p.comm, 1, (p.base + 5) as u32 | PDO_DISABLED, now);
            download(d, p.map, 0, 0, now);
            for (i, e) in p.entries.iter().enumerate() {
                download(d, p.map, i as u8 + 1, *e, now);
            }
            download(d, p.map, 0, p.entries.len() as u32, now);
            assert_eq!(
                download(d, p.comm, 1, (p.base + 5) as u32, now),
                SdoResponse::Downloaded {
                    index: p.comm,
                    sub: 1
                },
                "PDO {k}"
            );
        }
        d.tick(now, &mut out);
        d.handle(
            &Message::Nmt {
                command: NmtCommand::Start,
                node: 5,
            },
            now,
            &mut out,
        );
        for cw in [CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION] {
            d.handle(
                &Message::RxPdo1 {
                    node: 5,
                    controlword: cw,
                    target_torque: 200,
                    target_position: 0,
                },
                now,
                &mut out,
            );
            d.handle(&Message::Sync, now, &mut out);
        }
        assert_eq!(d.state(), State::OperationEnabled);
    }

    #[test]
    fn out_of_the_box_every_watchdog_is_off_and_the_drive_keeps_its_torque() {
        let t0 = Instant::now();
        let mut d = VirtualDrive::new(DriveParams::for_joint(joint()), t0);
        d.tick(t0, &mut Vec::new()); // boot-up → pre-operational: the SDO server answers
        assert_eq!(
            upload(&mut d, OD_HEARTBEAT_CONSUMER, 0, t0),
            CONSUMER_ENTRIES as u32
        );
        for s in 1..=CONSUMER_ENTRIES as u8 {
            assert_eq!(upload(&mut d, OD_HEARTBEAT_CONSUMER, s, t0), 0);
        }
        assert_eq!(upload(&mut d, OD_CYCLE_PERIOD, 0, t0), 0);
        assert_eq!(upload(&mut d, OD_SYNC_WINDOW, 0, t0), 0);
        assert_eq!(upload(&mut d, OD_HEARTBEAT, 0, t0), 0);
        enable(&mut d, t0);
        // a master heartbeat, then nothing at all for a second: no watchdog acts
        let mut out = Vec::new();
        d.handle(
            &Message::Heartbeat {
                node: 127,
                state: NmtState::Operational,
            },
            t0,
            &mut out,
        );
        for k in 1..=200 {
            d.tick(t0 + Duration::from_millis(5 * k), &mut out);
        }
        assert_eq!(d.state(), State::OperationEnabled);
        assert!((d.torque() - 2.0).abs() < 1e-9, "{}", d.torque());
        assert!(d.take_events().is_empty());
    }

    #[test]
    fn a_configured_heartbeat_consumer_runs_the_abort_connection_reaction() {
        let t0 = Instant::now();
        let mut d = VirtualDrive::new(DriveParams::for_joint(joint()), t0);
        enable(&mut d, t0);
        // node 127, 60 ms; reserved bits set → refused; a second entry for node 127 → refused
        assert_eq!(
            download(
                &mut d,
                OD_HEARTBEAT_CONSUMER,
                1,
                0x0100_0000 | 127 << 16 | 60,
                t0
            ),
            SdoResponse::Abort {
                index: OD_HEARTBEAT_CONSUMER,
                sub: 1,
                code: codec::SDO_ABORT_BAD_VALUE
            }
        );
        download(&mut d, OD_HEARTBEAT_CONSUMER, 1, 127 << 16 | 60, t0);
        assert_eq!(
            download(&mut d, OD_HEARTBEAT_CONSUMER, 2, 127 << 16 | 80, t0),
            SdoResponse::Abort {
                index: OD_HEARTBEAT_CONSUMER,
                sub: 2,
                code: SDO_ABORT_INCOMPATIBLE
            }
        );
        assert_eq!(upload(&mut d, OD_HEARTBEAT_CONSUMER, 1, t0), 127 << 16 | 60);
        assert_eq!(
            download(&mut d, OD_ABORT_CONNECTION, 0, 7, t0),
            SdoResponse::Abort {
                index: OD_ABORT_CONNECTION,
                sub: 0,
                code: codec::SDO_ABORT_BAD_VALUE
            }
        );
        download(&mut d, OD_ABORT_CONNECTION, 0, 3, t0);
        download(&mut d, OD_QUICK_STOP_OPTION, 0, 2, t0);
        assert_eq!(upload(&mut d, OD_ABORT_CONNECTION, 0, t0), 3);
        let mut out = Vec::new();
        // not armed before the master's first heartbeat
        d.tick(t0 + Duration::from_millis(500), &mut out);
        assert_eq!(d.state(), State::OperationEnabled);
        let hb = t0 + Duration::from_millis(500);
        d.handle(
            &Message::Heartbeat {
                node: 127,
                state: NmtState::Operational,
            },
            hb,
            &mut out,
        );
        d.tick(hb + Duration::from_millis(59), &mut out);
        assert_eq!(
            d.state(),
            State::OperationEnabled,
            "within the consumer time"
        );
        out.clear();
        d.tick(hb + Duration::from_millis(61), &mut out);
        assert_eq!(d.state(), State::QuickStopActive);
        let emcy = out
            .iter()
            .filter_map(|f| codec::decode(f).ok())
            .find(|m| matches!(m, Message::Emcy { .. }));
        assert!(
            matches!(
                emcy,
                Some(Message::Emcy {
                    code: ERR_HEARTBEAT,
                    register: 0x11,
                    ..
                })
            ),
            "{emcy:?}"
        );
        // the quick-stop ramp brakes to standstill, then switch on disabled (0x605A = 2)
        for k in 1..=100 {
            d.tick(hb + Duration::from_millis(61 + 6 * k), &mut out);
        }
        assert_eq!(d.state(), State::SwitchOnDisabled);
        assert_eq!(d.torque(), 0.0);
        let ev = d.take_events();
        assert_eq!(ev.len(), 2, "{ev:?}");
        assert!(matches!(
            ev[0].kind,
            DriveEventKind::HeartbeatTimeout {
                master: 127,
                consumer_ms: 60,
                abort_option: 3
            }
        ));
        assert_eq!(ev[1].kind, DriveEventKind::ReactionDone);
    }
}
