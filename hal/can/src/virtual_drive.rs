//! Virtual CiA 402 drives: the device side of the protocol (NMT, SDO server with the objects
//! the HAL configures, synchronous PDOs, heartbeat producer, EMCY) over a motor + load model,
//! with faults on demand. Used by `chiron-virtual-drives`, by the tests and by the benchmark.
//!
//! Load model per drive (joint side, SI): `J q̈ = τ_motor − b q̇`, integrated with
//! semi-implicit Euler in sub-steps of at most 0.25 ms over the real time between SYNCs.
//! `τ_motor` follows the mode: torque mode (10) applies the target torque; position mode (8)
//! runs the drive's own PD `kp (q_t − q) − kd q̇ + τ_offset`; velocity mode (9) `kv (q̇_t − q̇)`.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::cia402::{DeviceStateMachine, State};
use crate::codec::{self, Message, NmtCommand, NmtState, SdoRequest, SdoResponse};
use crate::frame::CanFrame;
use crate::mapping::ResolvedJoint;
use crate::sdo_config::{
    OD_ERROR_CODE, OD_HEARTBEAT, OD_MODE, OD_MODE_DISPLAY, OD_STATUSWORD, PDO_DISABLED, PDOS,
};
use crate::transport::{MAX_FRAMES_PER_DATAGRAM, Transport};

/// EMCY / 0x603F code: over-current (CiA 402: short circuit / earth leakage group 0x23xx).
pub const ERR_OVER_CURRENT: u16 = 0x2310;
/// EMCY / 0x603F code: SYNC lost (CiA 301 communication error group: 0x8700 "sync controller").
pub const ERR_SYNC_LOST: u16 = 0x8700;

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
    /// No SYNC for this long while operation is enabled → fault 0x8700.
    pub sync_watchdog: Duration,
    /// Position-mode gains of the drive's own loop: stiffness N·m/rad, damping N·m·s/rad.
    pub csp_gains: (f64, f64),
    /// Velocity-mode gain, N·m·s/rad.
    pub csv_gain: f64,
}

impl DriveParams {
    /// Default drive for `joint`: 0.2 kg·m², 0.5 N·m·s/rad, trips at 1.5 × the effort limit,
    /// starts at the middle of its range (or 0), no artificial delays, 50 ms SYNC watchdog.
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
            sync_watchdog: Duration::from_millis(50),
            csp_gains: (200.0, 10.0),
            csv_gain: 5.0,
        }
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
            Injection::Garbage(_) => {}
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
        let dt = self
            .last_sync
            .map_or(0.0, |t| now.duration_since(t).as_secs_f64().min(0.05));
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
        if self.pdo_enabled[2] {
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
        if self.pdo_enabled[3] {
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
            State::QuickStopActive => -self.p.csp_gains.1 * self.qd,
            _ => 0.0,
        }
    }

    fn integrate(&mut self, dt: f64) {
        let steps = ((dt / 0.000_25).ceil() as usize).max(1);
        let h = dt / steps as f64;
        for _ in 0..steps {
            let qdd = (self.tau - self.p.damping * self.qd) / self.p.inertia;
            self.qd += h * qdd;
            self.q += h * self.qd;
        }
        if self.sm.state() == State::QuickStopActive && self.qd.abs() < 0.01 {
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
            && let Some(t) = self.last_sync
            && now.duration_since(t) > self.p.sync_watchdog
        {
            self.trip(ERR_SYNC_LOST, out);
            self.sm.finish_fault_reaction();
        }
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
            _ => {
                for (k, (comm, map, base, entries)) in PDOS.iter().enumerate() {
                    if index == *comm && sub == 1 {
                        let enable = value & PDO_DISABLED == 0;
                        if enable {
                            if value & 0x7FF != (*base + self.node as u16) as u32 {
                                return Err(codec::SDO_ABORT_BAD_VALUE);
                            }
                            let count = self.od.get(&(*map, 0)).copied().unwrap_or(0) as usize;
                            let ok = count == entries.len()
                                && entries
                                    .iter()
                                    .enumerate()
                                    .all(|(i, e)| self.od.get(&(*map, i as u8 + 1)) == Some(e));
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
}

/// A running set of virtual drives on one transport, in its own thread.
pub struct VirtualBus {
    tx: mpsc::Sender<Injection>,
    stop: Arc<AtomicBool>,
    stats: Arc<VirtualBusStats>,
    thread: Option<JoinHandle<()>>,
}

impl VirtualBus {
    /// Starts the drives on `transport`.
    pub fn spawn(mut transport: Box<dyn Transport>, drives: Vec<DriveParams>) -> VirtualBus {
        let (tx, rx) = mpsc::channel::<Injection>();
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(VirtualBusStats::default());
        let (stop2, stats2) = (stop.clone(), stats.clone());
        let thread = std::thread::Builder::new()
            .name("virtual-drives".into())
            .spawn(move || {
                let now = Instant::now();
                let mut drives: Vec<VirtualDrive> = drives
                    .into_iter()
                    .map(|p| VirtualDrive::new(p, now))
                    .collect();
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
                            | Injection::ResumeHeartbeat(node) => {
                                for d in drives.iter_mut().filter(|d| d.node == node) {
                                    d.inject(inj, now, &mut out);
                                }
                            }
                        }
                    }
                    if !out.is_empty() {
                        let _ = transport.send(&out);
                        out.clear();
                    }
                    let r = match transport.recv(Duration::from_millis(1), &mut buf) {
                        Ok(r) => r,
                        Err(_) => {
                            std::thread::sleep(Duration::from_millis(10));
                            continue;
                        }
                    };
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
                            }
                            Err(_) => {
                                stats2.malformed.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    if !out.is_empty() {
                        let _ = transport.send(&out);
                    }
                }
            })
            .expect("spawn the virtual drive thread");
        VirtualBus {
            tx,
            stop,
            stats,
            thread: Some(thread),
        }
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
