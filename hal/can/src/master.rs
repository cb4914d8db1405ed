//! The CANopen master: the bus thread that configures the drives by SDO, runs one SYNC cycle
//! per HAL period (RxPDOs + SYNC out, TxPDOs gathered until a deadline inside the cycle),
//! walks every drive's CiA 402 state machine, supervises PDO and heartbeat timeouts, and
//! reconnects a lost bus with exponential back-off.
//!
//! Hand-over with the control side is lock-free: targets come in and feedback goes out through
//! wait-free triple buffers, counters are atomics, and the control side wakes the thread with
//! `Thread::unpark` (no mutex is shared with anything).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use chiron_ipc_types::MAX_JOINTS;

use crate::cia402::{CW_DISABLE_VOLTAGE, HostStateMachine, State, Target};
use crate::codec::{self, Message, NmtCommand, SdoResponse};
use crate::frame::CanFrame;
use crate::mapping::{CanConfig, FaultResetPolicy, ResolvedJoint};
use crate::sdo_config::{self, MAX_WRITES, SdoWrite};
use crate::transport::{MAX_FRAMES_PER_DATAGRAM, Transport, TransportError};

/// Opens (and re-opens after a loss) the bus transport.
pub type Connector = Box<dyn FnMut() -> Result<Box<dyn Transport>, TransportError> + Send>;

/// Where a drive is in the HAL's view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DrivePhase {
    /// Not yet contacted.
    Unconfigured,
    /// SDO configuration running.
    Configuring,
    /// NMT started; walking the power state machine to "operation enabled".
    Enabling,
    /// Operation enabled and tracking: the only phase in which its joint is driven.
    Enabled,
    /// In fault (drive-reported or a HAL timeout): disabled until a fault reset.
    Faulted,
    /// Silent (PDOs missed K cycles, heartbeat lost, SDO failed, bus lost): disabled until it returns.
    Lost,
}

/// Why a drive is faulted or lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveIssue {
    /// Nothing.
    None,
    /// The drive reported this error code (EMCY / 0x603F).
    DriveFault(u16),
    /// It did not reach "operation enabled" within the state-transition timeout.
    EnableTimeout,
    /// It did not display the configured mode within the mode-switch timeout.
    ModeSwitchTimeout,
    /// Its TxPDOs were missing for K consecutive cycles.
    MissedPdos,
    /// Its heartbeat stopped.
    HeartbeatLost,
    /// An SDO configuration write timed out.
    SdoTimeout,
    /// An SDO configuration write was aborted with this code.
    SdoAbort(u32),
    /// The bus socket was lost.
    BusLost,
}

/// The latest feedback of one drive, in joint units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveFeedback {
    /// Joint position, rad.
    pub q: f64,
    /// Joint velocity, rad/s.
    pub qd: f64,
    /// Measured joint torque, N·m.
    pub tau: f64,
    /// HAL-side phase.
    pub phase: DrivePhase,
    /// Why the drive is faulted or lost.
    pub issue: DriveIssue,
    /// Last power state the drive reported.
    pub state: Option<State>,
    /// Last statusword.
    pub statusword: u16,
    /// Last error code (0x603F or EMCY).
    pub error_code: u16,
    /// Consecutive cycles without its TxPDOs.
    pub missed_cycles: u32,
}

const EMPTY_FEEDBACK: DriveFeedback = DriveFeedback {
    q: 0.0,
    qd: 0.0,
    tau: 0.0,
    phase: DrivePhase::Unconfigured,
    issue: DriveIssue::None,
    state: None,
    statusword: 0,
    error_code: 0,
    missed_cycles: 0,
};

/// Everything the bus thread publishes after a cycle.
#[derive(Debug, Clone, Copy)]
pub struct BusFeedback {
    /// Cycles run so far.
    pub cycle: u64,
    /// Sequence of the targets this cycle sent.
    pub targets_seq: u64,
    /// Number of valid drives.
    pub count: usize,
    /// Per drive, in joint order.
    pub drives: [DriveFeedback; MAX_JOINTS],
    /// True while the bus socket is open.
    pub connected: bool,
    /// Time from sending SYNC to the last expected TxPDO this cycle, ns (0 if not all came).
    pub sync_to_last_txpdo_ns: u64,
    /// True when every expected TxPDO arrived before the gather deadline.
    pub all_in: bool,
}

impl BusFeedback {
    fn new(count: usize) -> Self {
        BusFeedback {
            cycle: 0,
            targets_seq: 0,
            count,
            drives: [EMPTY_FEEDBACK; MAX_JOINTS],
            connected: false,
            sync_to_last_txpdo_ns: 0,
            all_in: false,
        }
    }

    /// The valid drives.
    pub fn drives(&self) -> &[DriveFeedback] {
        &self.drives[..self.count]
    }
}

/// One joint's target for the next SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointTarget {
    /// Torque to apply (torque mode) or feed-forward (position mode), N·m.
    pub tau: f64,
    /// Position target (position mode), rad.
    pub q_ref: f64,
    /// Velocity target (velocity mode), rad/s.
    pub qd_ref: f64,
}

/// What the control side hands to the bus thread each period.
#[derive(Debug, Clone, Copy)]
pub struct BusTargets {
    /// Increments each period; a new value triggers a cycle.
    pub seq: u64,
    /// Per joint.
    pub joints: [JointTarget; MAX_JOINTS],
}

impl Default for BusTargets {
    fn default() -> Self {
        BusTargets {
            seq: 0,
            joints: [JointTarget::default(); MAX_JOINTS],
        }
    }
}

/// Bus counters, readable at any time from any thread.
#[derive(Debug, Default)]
pub struct BusCounters {
    /// Cycles run.
    pub cycles: AtomicU64,
    /// Malformed frames dropped (bad datagrams, wrong DLC, unknown COB-ID, unknown node).
    pub malformed_frames: AtomicU64,
    /// Bus errors (error frames, failed sends, socket losses).
    pub bus_errors: AtomicU64,
    /// Successful reconnections after a lost socket.
    pub reconnects: AtomicU64,
    /// Drive-cycles whose TxPDOs missed the gather deadline.
    pub missed_pdos: AtomicU64,
    /// Drives currently faulted or lost.
    pub drive_faults: AtomicU64,
    /// Times any drive entered the faulted or lost phase.
    pub drive_fault_events: AtomicU64,
    /// SDO aborts received.
    pub sdo_aborts: AtomicU64,
    /// Well-formed frames a master does not consume (another master's traffic).
    pub ignored_frames: AtomicU64,
    /// 1 while every drive is enabled.
    pub all_enabled: AtomicBool,
}

/// Timing and policy of the master, from [`CanConfig`].
#[derive(Debug, Clone)]
pub struct MasterSettings {
    /// Mode code for 0x6060.
    pub mode: i8,
    /// K: consecutive missed cycles → drive lost.
    pub missed_cycles_limit: u32,
    /// Gather deadline after SYNC.
    pub gather_deadline: Duration,
    /// State-transition timeout.
    pub state_transition_timeout: Duration,
    /// Mode-switch timeout.
    pub mode_switch_timeout: Duration,
    /// SDO response timeout.
    pub sdo_timeout: Duration,
    /// SDO retries.
    pub sdo_retries: u32,
    /// Heartbeat producer time written to the drives, ms (0: none).
    pub heartbeat_ms: u16,
    /// Heartbeat consumer timeout.
    pub heartbeat_timeout: Duration,
    /// Reconnect back-off, first and largest delay.
    pub backoff: (Duration, Duration),
    /// Fault reset policy.
    pub fault_reset: FaultResetPolicy,
    /// Delay before an automatic fault reset.
    pub auto_reset_delay: Duration,
    /// Least time between two attempts to bring back a lost drive.
    pub lost_retry: Duration,
}

impl MasterSettings {
    /// Settings from a configuration file.
    pub fn from_config(c: &CanConfig) -> Self {
        MasterSettings {
            mode: c.mode.code(),
            missed_cycles_limit: c.missed_cycles_limit.max(1),
            gather_deadline: Duration::from_micros(c.gather_deadline_us),
            state_transition_timeout: Duration::from_millis(c.state_transition_timeout_ms),
            mode_switch_timeout: Duration::from_millis(c.mode_switch_timeout_ms),
            sdo_timeout: Duration::from_millis(c.sdo_timeout_ms),
            sdo_retries: c.sdo_retries,
            heartbeat_ms: c.heartbeat_producer_ms,
            heartbeat_timeout: Duration::from_millis(c.heartbeat_timeout_ms),
            backoff: (
                Duration::from_millis(c.reconnect_backoff_min_ms.max(1)),
                Duration::from_millis(c.reconnect_backoff_max_ms.max(1)),
            ),
            fault_reset: c.fault_reset,
            auto_reset_delay: Duration::from_millis(c.auto_fault_reset_delay_ms),
            lost_retry: Duration::from_millis(300),
        }
    }
}

struct Drive {
    joint: ResolvedJoint,
    host: HostStateMachine,
    fb: DriveFeedback,
    since: Instant,
    got1: bool,
    got2: bool,
    expected: bool,
    mode_display: i8,
    last_heartbeat: Option<Instant>,
    heartbeat_since_loss: bool,
    writes: [SdoWrite; MAX_WRITES],
    n_writes: usize,
    step: usize,
    sdo_sent: Option<Instant>,
    sdo_tries: u32,
    reset_on_enable: bool,
    reset_issued: bool,
}

impl Drive {
    fn set_phase(
        &mut self,
        phase: DrivePhase,
        issue: DriveIssue,
        now: Instant,
        counters: &BusCounters,
    ) {
        if matches!(phase, DrivePhase::Faulted | DrivePhase::Lost)
            && !matches!(self.fb.phase, DrivePhase::Faulted | DrivePhase::Lost)
        {
            counters.drive_fault_events.fetch_add(1, Ordering::Relaxed);
        }
        if phase == DrivePhase::Lost {
            self.heartbeat_since_loss = false;
        }
        self.fb.phase = phase;
        self.fb.issue = issue;
        self.since = now;
        self.reset_issued = false;
    }
}

/// The bus thread's state. Built by [`spawn`]; public for the benchmark and tests that drive
/// it cycle by cycle with [`Master::cycle`].
pub struct Master {
    s: MasterSettings,
    drives: Vec<Drive>,
    by_node: [u8; 128],
    connector: Connector,
    transport: Option<Box<dyn Transport>>,
    next_connect: Instant,
    backoff: Duration,
    counters: Arc<BusCounters>,
    batch: Vec<CanFrame>,
    rx: [CanFrame; MAX_FRAMES_PER_DATAGRAM],
    fb: BusFeedback,
    reset_seen: u64,
    ever_connected: bool,
}

const NO_DRIVE: u8 = u8::MAX;

impl Master {
    /// A master for `joints` (validated: ids unique and in range) that opens its bus with `connector`.
    pub fn new(
        s: MasterSettings,
        joints: &[ResolvedJoint],
        connector: Connector,
        counters: Arc<BusCounters>,
    ) -> Self {
        let now = Instant::now();
        let mut by_node = [NO_DRIVE; 128];
        let drives = joints
            .iter()
            .enumerate()
            .map(|(i, j)| {
                by_node[(j.node_id & 0x7F) as usize] = i as u8;
                let mut writes = [SdoWrite {
                    index: 0,
                    sub: 0,
                    value: 0,
                    size: 1,
                }; MAX_WRITES];
                let n_writes =
                    sdo_config::configuration(j.node_id, s.mode, s.heartbeat_ms, &mut writes);
                Drive {
                    joint: j.clone(),
                    host: HostStateMachine::new(),
                    fb: EMPTY_FEEDBACK,
                    since: now,
                    got1: false,
                    got2: false,
                    expected: false,
                    mode_display: 0,
                    last_heartbeat: None,
                    heartbeat_since_loss: false,
                    writes,
                    n_writes,
                    step: 0,
                    sdo_sent: None,
                    sdo_tries: 0,
                    reset_on_enable: true,
                    reset_issued: false,
                }
            })
            .collect::<Vec<_>>();
        let fb = BusFeedback::new(drives.len());
        Master {
            backoff: s.backoff.0,
            s,
            drives,
            by_node,
            connector,
            transport: None,
            next_connect: now,
            counters,
            batch: Vec::with_capacity(4 * MAX_JOINTS + 8),
            rx: [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM],
            fb,
            reset_seen: 0,
            ever_connected: false,
        }
    }

    /// The feedback of the last cycle.
    pub fn feedback(&self) -> &BusFeedback {
        &self.fb
    }

    fn lose_bus(&mut self, e: &TransportError, now: Instant) {
        self.counters.bus_errors.fetch_add(1, Ordering::Relaxed);
        tracing::warn!("CAN bus lost ({e}); reconnecting with back-off");
        self.transport = None;
        self.next_connect = now + self.backoff;
        for d in self.drives.iter_mut() {
            if d.fb.phase != DrivePhase::Lost {
                d.set_phase(DrivePhase::Lost, DriveIssue::BusLost, now, &self.counters);
            }
        }
    }

    fn ensure_connected(&mut self, now: Instant) {
        if self.transport.is_some() || now < self.next_connect {
            return;
        }
        match (self.connector)() {
            Ok(t) => {
                tracing::info!("CAN bus open: {}", t.describe());
                self.transport = Some(t);
                if self.ever_connected {
                    self.counters.reconnects.fetch_add(1, Ordering::Relaxed);
                }
                self.ever_connected = true;
                self.backoff = self.s.backoff.0;
            }
            Err(e) => {
                self.counters.bus_errors.fetch_add(1, Ordering::Relaxed);
                if !self.ever_connected && self.backoff == self.s.backoff.0 {
                    tracing::error!("cannot open the CAN bus: {e}; retrying with back-off");
                }
                self.next_connect = now + self.backoff;
                self.backoff = (self.backoff * 2).min(self.s.backoff.1);
                for d in self.drives.iter_mut() {
                    if d.fb.phase != DrivePhase::Lost {
                        d.set_phase(DrivePhase::Lost, DriveIssue::BusLost, now, &self.counters);
                    }
                }
            }
        }
    }

    fn send_now(&mut self, frames_from_batch_start: usize, now: Instant) {
        let Some(t) = self.transport.as_mut() else {
            return;
        };
        if let Err(e) = t.send(&self.batch[frames_from_batch_start..]) {
            match e {
                TransportError::Transient(_) => {
                    self.counters.bus_errors.fetch_add(1, Ordering::Relaxed);
                }
                TransportError::Lost(_) => self.lose_bus(&e, now),
            }
        }
    }

    /// Receives one datagram/frame (waiting up to `timeout`) and processes it; returns false
    /// when nothing came.
    fn receive(&mut self, timeout: Duration, sync_at: Option<Instant>) -> bool {
        let Some(t) = self.transport.as_mut() else {
            return false;
        };
        let r = match t.recv(timeout, &mut self.rx) {
            Ok(r) => r,
            Err(TransportError::Transient(_)) => {
                self.counters.bus_errors.fetch_add(1, Ordering::Relaxed);
                return true;
            }
            Err(e) => {
                self.lose_bus(&e, Instant::now());
                return false;
            }
        };
        self.counters
            .malformed_frames
            .fetch_add(r.malformed, Ordering::Relaxed);
        self.counters
            .bus_errors
            .fetch_add(r.bus_errors, Ordering::Relaxed);
        let now = Instant::now();
        for i in 0..r.frames {
            let f = self.rx[i];
            self.process(&f, now, sync_at);
        }
        r.frames > 0 || r.malformed > 0 || r.bus_errors > 0
    }

    fn process(&mut self, f: &CanFrame, now: Instant, sync_at: Option<Instant>) {
        let msg = match codec::decode(f) {
            Ok(m) => m,
            Err(_) => {
                self.counters
                    .malformed_frames
                    .fetch_add(1, Ordering::Relaxed);
                return;
            }
        };
        let node = match msg {
            Message::TxPdo1 { node, .. }
            | Message::TxPdo2 { node, .. }
            | Message::Emcy { node, .. }
            | Message::SdoResponse { node, .. }
            | Message::Heartbeat { node, .. } => node,
            _ => {
                self.counters.ignored_frames.fetch_add(1, Ordering::Relaxed);
                return;
            }
        };
        let idx = self.by_node[(node & 0x7F) as usize];
        if idx == NO_DRIVE {
            self.counters
                .malformed_frames
                .fetch_add(1, Ordering::Relaxed); // unknown node id
            return;
        }
        let mut advance_config = false;
        let d = &mut self.drives[idx as usize];
        match msg {
            Message::TxPdo1 {
                statusword,
                position,
                torque,
                ..
            } => {
                d.fb.statusword = statusword;
                d.fb.state = State::from_statusword(statusword);
                d.fb.q = d.joint.position_from_counts(position);
                d.fb.tau = d.joint.torque_from_units(torque);
                d.got1 = true;
            }
            Message::TxPdo2 {
                velocity,
                error_code,
                mode_display,
                ..
            } => {
                d.fb.qd = d.joint.velocity_from_counts(velocity);
                if error_code != 0 {
                    d.fb.error_code = error_code;
                }
                d.mode_display = mode_display;
                d.got2 = true;
            }
            Message::Emcy { code, .. } if code != 0 => {
                d.fb.error_code = code;
                if matches!(d.fb.phase, DrivePhase::Enabled | DrivePhase::Enabling) {
                    d.set_phase(
                        DrivePhase::Faulted,
                        DriveIssue::DriveFault(code),
                        now,
                        &self.counters,
                    );
                }
            }
            Message::Heartbeat { .. } => {
                d.last_heartbeat = Some(now);
                d.heartbeat_since_loss = true;
            }
            Message::SdoResponse { response, .. } => {
                if d.fb.phase != DrivePhase::Configuring || d.sdo_sent.is_none() {
                    return;
                }
                let w = d.writes[d.step];
                match response {
                    SdoResponse::Downloaded { index, sub } if index == w.index && sub == w.sub => {
                        d.step += 1;
                        d.sdo_sent = None;
                        d.sdo_tries = 0;
                        advance_config = true;
                    }
                    SdoResponse::Abort { code, .. } => {
                        self.counters.sdo_aborts.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!(
                            joint = d.joint.name.as_str(),
                            "SDO write {:04X}:{} aborted ({code:08X})",
                            w.index,
                            w.sub
                        );
                        d.set_phase(
                            DrivePhase::Lost,
                            DriveIssue::SdoAbort(code),
                            now,
                            &self.counters,
                        );
                    }
                    _ => {}
                }
            }
            _ => {}
        }
        if let (Some(t0), true) = (sync_at, d.got1 && d.got2 && d.expected) {
            self.fb.sync_to_last_txpdo_ns = self
                .fb
                .sync_to_last_txpdo_ns
                .max(now.duration_since(t0).as_nanos() as u64);
        }
        if advance_config {
            // answer at once: configuration runs at the bus round-trip rate, not once per cycle
            let start = self.batch.len();
            self.next_config_frame(idx as usize, now);
            if self.batch.len() > start {
                self.send_now(start, now);
                self.batch.truncate(start);
            }
        }
    }

    /// Pushes the next configuration frame of drive `i` (SDO write, or NMT start when done).
    fn next_config_frame(&mut self, i: usize, now: Instant) {
        let d = &mut self.drives[i];
        if d.step < d.n_writes {
            let w = d.writes[d.step];
            self.batch.push(
                Message::SdoRequest {
                    node: d.joint.node_id,
                    request: codec::SdoRequest::Download {
                        index: w.index,
                        sub: w.sub,
                        value: w.value,
                        size: w.size,
                    },
                }
                .encode(),
            );
            d.sdo_sent = Some(now);
        } else {
            self.batch.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: d.joint.node_id,
                }
                .encode(),
            );
            d.set_phase(DrivePhase::Enabling, DriveIssue::None, now, &self.counters);
            d.last_heartbeat = Some(now);
            d.fb.missed_cycles = 0;
        }
    }

    fn start_configuring(&mut self, i: usize, now: Instant) {
        let d = &mut self.drives[i];
        d.set_phase(
            DrivePhase::Configuring,
            DriveIssue::None,
            now,
            &self.counters,
        );
        d.step = 0;
        d.sdo_tries = 0;
        d.sdo_sent = None;
        d.reset_on_enable = true;
        d.host = HostStateMachine::new();
        self.next_config_frame(i, now);
    }

    /// Runs one bus cycle with `targets` (joint order): supervision, RxPDOs + SYNC, gathering
    /// of TxPDOs until the deadline, phase updates; then the feedback is ready.
    pub fn cycle(&mut self, targets: &BusTargets, reset_requests: u64) {
        let now = Instant::now();
        self.fb.cycle += 1;
        self.fb.targets_seq = targets.seq;
        self.counters.cycles.fetch_add(1, Ordering::Relaxed);
        self.ensure_connected(now);
        // drain what arrived since the last cycle (heartbeats, EMCY, late PDOs, SDO answers)
        for _ in 0..256 {
            if !self.receive(Duration::ZERO, None) {
                break;
            }
        }
        let new_reset = reset_requests != self.reset_seen;
        self.reset_seen = reset_requests;
        self.batch.clear();
        let s = self.s.clone();
        let connected = self.transport.is_some();
        for i in 0..self.drives.len() {
            let d = &mut self.drives[i];
            d.expected = false;
            let age = now.duration_since(d.since);
            let hb_dead = s.heartbeat_ms > 0
                && d.last_heartbeat
                    .is_none_or(|t| now.duration_since(t) > s.heartbeat_timeout);
            match d.fb.phase {
                DrivePhase::Unconfigured if connected => self.start_configuring(i, now),
                // a lost drive is tried again when it sends a heartbeat (boot-up included) or,
                // unless its heartbeat was what stopped, every few retry intervals
                DrivePhase::Lost
                    if connected
                        && age >= s.lost_retry
                        && (d.heartbeat_since_loss
                            || s.heartbeat_ms == 0
                            || (d.fb.issue != DriveIssue::HeartbeatLost
                                && age >= 4 * s.lost_retry)) =>
                {
                    self.start_configuring(i, now)
                }
                DrivePhase::Configuring => {
                    if let Some(t) = d.sdo_sent
                        && now.duration_since(t) > s.sdo_timeout
                    {
                        d.sdo_tries += 1;
                        if d.sdo_tries > s.sdo_retries {
                            d.set_phase(
                                DrivePhase::Lost,
                                DriveIssue::SdoTimeout,
                                now,
                                &self.counters,
                            );
                        } else {
                            self.next_config_frame(i, now);
                        }
                    }
                }
                DrivePhase::Enabling | DrivePhase::Enabled | DrivePhase::Faulted if hb_dead => {
                    d.set_phase(
                        DrivePhase::Lost,
                        DriveIssue::HeartbeatLost,
                        now,
                        &self.counters,
                    );
                }
                DrivePhase::Faulted
                    if new_reset
                        || (s.fault_reset == FaultResetPolicy::Auto
                            && age >= s.auto_reset_delay) =>
                {
                    if matches!(d.fb.state, Some(State::Fault | State::FaultReactionActive)) {
                        if !d.host.fault_reset_pending() {
                            d.host.request_fault_reset();
                            d.reset_issued = true;
                            d.since = now; // an automatic reset is retried only after another delay
                        }
                    } else {
                        d.set_phase(DrivePhase::Enabling, DriveIssue::None, now, &self.counters);
                    }
                }
                _ => {}
            }
            let d = &mut self.drives[i];
            if matches!(
                d.fb.phase,
                DrivePhase::Enabling | DrivePhase::Enabled | DrivePhase::Faulted | DrivePhase::Lost
            ) {
                let (cw, tau) = match d.fb.phase {
                    DrivePhase::Enabling => (d.host.controlword(d.fb.state, Target::Enabled), 0.0),
                    DrivePhase::Enabled => (
                        d.host.controlword(d.fb.state, Target::Enabled),
                        targets.joints[i].tau,
                    ),
                    DrivePhase::Faulted => (d.host.controlword(d.fb.state, Target::Disabled), 0.0),
                    _ => (CW_DISABLE_VOLTAGE, 0.0),
                };
                let t = &targets.joints[i];
                let j = &d.joint;
                let (q_ref, qd_ref) = if d.fb.phase == DrivePhase::Enabled {
                    (t.q_ref, t.qd_ref)
                } else {
                    (d.fb.q, 0.0)
                };
                self.batch.push(
                    Message::RxPdo1 {
                        node: j.node_id,
                        controlword: cw,
                        target_torque: j.units_from_torque(tau),
                        target_position: j.counts_from_position(q_ref),
                    }
                    .encode(),
                );
                self.batch.push(
                    Message::RxPdo2 {
                        node: j.node_id,
                        target_velocity: j.counts_from_velocity(qd_ref),
                    }
                    .encode(),
                );
                d.expected = d.fb.phase != DrivePhase::Lost;
                d.got1 = false;
                d.got2 = false;
            }
        }
        if self.transport.is_none() {
            self.publish_counters();
            return;
        }
        self.batch.push(Message::Sync.encode());
        let sync_at = Instant::now();
        self.send_now(0, sync_at);
        self.batch.clear();
        self.fb.sync_to_last_txpdo_ns = 0;
        let deadline = sync_at + s.gather_deadline;
        loop {
            if self
                .drives
                .iter()
                .all(|d| !d.expected || (d.got1 && d.got2))
            {
                break;
            }
            let now = Instant::now();
            if now >= deadline || self.transport.is_none() {
                break;
            }
            self.receive(deadline - now, Some(sync_at));
        }
        let now = Instant::now();
        let mut all_in = true;
        for d in self.drives.iter_mut() {
            if !d.expected {
                continue;
            }
            if d.got1 && d.got2 {
                d.fb.missed_cycles = 0;
            } else {
                all_in = false;
                d.fb.missed_cycles += 1;
                self.counters.missed_pdos.fetch_add(1, Ordering::Relaxed);
                if d.fb.missed_cycles >= s.missed_cycles_limit {
                    d.set_phase(
                        DrivePhase::Lost,
                        DriveIssue::MissedPdos,
                        now,
                        &self.counters,
                    );
                    continue;
                }
            }
            let age = now.duration_since(d.since);
            match d.fb.phase {
                DrivePhase::Enabling => {
                    if d.fb.state == Some(State::Fault) && d.reset_on_enable {
                        // a fault left over from before (re)configuration: reset it once
                        d.reset_on_enable = false;
                        d.host.request_fault_reset();
                    } else if d.fb.state == Some(State::Fault) && !d.host.fault_reset_pending() {
                        let code = d.fb.error_code;
                        d.set_phase(
                            DrivePhase::Faulted,
                            DriveIssue::DriveFault(code),
                            now,
                            &self.counters,
                        );
                    } else if d.fb.state == Some(State::OperationEnabled)
                        && d.mode_display == s.mode
                    {
                        d.set_phase(DrivePhase::Enabled, DriveIssue::None, now, &self.counters);
                        d.fb.error_code = 0;
                        d.reset_on_enable = false;
                    } else if d.mode_display != s.mode && age > s.mode_switch_timeout {
                        d.set_phase(
                            DrivePhase::Faulted,
                            DriveIssue::ModeSwitchTimeout,
                            now,
                            &self.counters,
                        );
                    } else if d.fb.state != Some(State::OperationEnabled)
                        && age > s.state_transition_timeout
                    {
                        d.set_phase(
                            DrivePhase::Faulted,
                            DriveIssue::EnableTimeout,
                            now,
                            &self.counters,
                        );
                    }
                }
                DrivePhase::Enabled => match d.fb.state {
                    Some(State::Fault | State::FaultReactionActive) => {
                        let code = d.fb.error_code;
                        d.set_phase(
                            DrivePhase::Faulted,
                            DriveIssue::DriveFault(code),
                            now,
                            &self.counters,
                        );
                    }
                    Some(State::OperationEnabled) => {}
                    _ => d.set_phase(DrivePhase::Enabling, DriveIssue::None, now, &self.counters),
                },
                DrivePhase::Faulted
                    if d.reset_issued
                        && !d.host.fault_reset_pending()
                        && d.fb.state.is_some_and(|st| {
                            st != State::Fault && st != State::FaultReactionActive
                        }) =>
                {
                    d.set_phase(DrivePhase::Enabling, DriveIssue::None, now, &self.counters);
                }
                _ => {}
            }
        }
        self.fb.all_in = all_in;
        if !all_in {
            self.fb.sync_to_last_txpdo_ns = 0;
        }
        self.publish_counters();
    }

    fn publish_counters(&mut self) {
        self.fb.connected = self.transport.is_some();
        let mut faults = 0;
        let mut all_enabled = true;
        for (i, d) in self.drives.iter().enumerate() {
            self.fb.drives[i] = d.fb;
            if matches!(d.fb.phase, DrivePhase::Faulted | DrivePhase::Lost) {
                faults += 1;
            }
            all_enabled &= d.fb.phase == DrivePhase::Enabled;
        }
        self.counters.drive_faults.store(faults, Ordering::Relaxed);
        self.counters
            .all_enabled
            .store(all_enabled, Ordering::Relaxed);
    }

    /// Best-effort goodbye: every drive to "disable voltage", then NMT pre-operational.
    pub fn shutdown(&mut self) {
        let now = Instant::now();
        self.batch.clear();
        for d in &self.drives {
            self.batch.push(
                Message::RxPdo1 {
                    node: d.joint.node_id,
                    controlword: CW_DISABLE_VOLTAGE,
                    target_torque: 0,
                    target_position: 0,
                }
                .encode(),
            );
        }
        self.batch.push(Message::Sync.encode());
        self.batch.push(
            Message::Nmt {
                command: NmtCommand::PreOperational,
                node: 0,
            }
            .encode(),
        );
        self.send_now(0, now);
    }
}

/// Handles to a running bus thread.
pub struct BusThread {
    /// Wakes the thread and tells it a new target set is ready.
    pub targets: triple_buffer::Input<BusTargets>,
    /// The latest feedback.
    pub feedback: triple_buffer::Output<BusFeedback>,
    /// Counters.
    pub counters: Arc<BusCounters>,
    /// Fault-reset requests (incremented by the control side).
    pub reset_requests: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl BusThread {
    /// Hands `t` to the bus thread and wakes it for one cycle (wait-free; no lock).
    pub fn trigger(&mut self, t: &BusTargets) {
        *self.targets.input_buffer_mut() = *t;
        self.targets.publish();
        if let Some(th) = &self.thread {
            th.thread().unpark();
        }
    }

    /// Stops the thread (after its goodbye frames) and waits for it.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(th) = self.thread.take() {
            th.thread().unpark();
            let _ = th.join();
        }
    }
}

impl Drop for BusThread {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts the bus thread for `joints`.
pub fn spawn(
    s: MasterSettings,
    joints: &[ResolvedJoint],
    connector: Connector,
) -> std::io::Result<BusThread> {
    let counters = Arc::new(BusCounters::default());
    let reset_requests = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let (t_in, mut t_out) = triple_buffer::triple_buffer(&BusTargets::default());
    let (mut f_in, f_out) = triple_buffer::triple_buffer(&BusFeedback::new(joints.len()));
    let mut master = Master::new(s, joints, connector, counters.clone());
    let (stop2, resets2) = (stop.clone(), reset_requests.clone());
    let thread = std::thread::Builder::new()
        .name("can-bus".into())
        .spawn(move || {
            let mut last_seq = 0u64;
            loop {
                if stop2.load(Ordering::Relaxed) {
                    master.shutdown();
                    break;
                }
                std::thread::park_timeout(Duration::from_millis(20));
                let t = *t_out.read();
                if t.seq != last_seq {
                    last_seq = t.seq;
                    master.cycle(&t, resets2.load(Ordering::Relaxed));
                    *f_in.input_buffer_mut() = master.fb;
                    f_in.publish();
                }
            }
        })?;
    Ok(BusThread {
        targets: t_in,
        feedback: f_out,
        counters,
        reset_requests,
        stop,
        thread: Some(thread),
    })
}
