//! The CANopen master: the bus thread that configures the drives by SDO, runs one SYNC cycle
//! per HAL period (RxPDOs + SYNC out, TxPDOs gathered until a deadline inside the cycle),
//! walks every drive's CiA 402 state machine, supervises PDO and heartbeat timeouts, and
//! reconnects a lost bus with exponential back-off.
//!
//! Hand-over with the control side is lock-free: targets come in and feedback goes out through
//! wait-free triple buffers, counters are atomics, and the control side wakes the thread with
//! `Thread::unpark` (no mutex is shared with anything).
//!
//! The cycle neither logs nor allocates: what would be a log line is a [`BusEvent`] pushed into
//! a lock-free ring that a helper thread drains and logs; the same helper thread opens (and
//! re-opens) the bus and hands the transport over through another ring, so a reconnect never
//! runs inside a cycle. The bus thread sets up its own real-time scheduling (SCHED_FIFO,
//! optional pinning) before its first cycle. Each cycle it also produces the master's heartbeat
//! (COB-ID 0x700 + `master_node_id`) that every drive's 0x1016 consumer watches.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use chiron_ipc_types::MAX_JOINTS;

use crate::cia402::{CW_DISABLE_VOLTAGE, HostStateMachine, State};
use crate::codec::{self, Message, NmtCommand, NmtState, SdoResponse};
use crate::frame::CanFrame;
use crate::imu::{self, ImuReading, PARTS_ALL};
use crate::mapping::{CanConfig, FaultResetPolicy, ResolvedImu, ResolvedJoint};
use crate::sdo_config::Watchdogs;
use crate::transport::{MAX_FRAMES_PER_DATAGRAM, Transport, TransportError};

mod drive;
use drive::{Cx, Drive, Supervision};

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
    /// The bus socket was lost (or the controller went bus-off).
    BusLost,
    /// A configured object read back a different value than was written.
    ReadBack {
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
}

/// Something the bus thread reports; it goes through a lock-free ring to a helper thread that
/// logs it (the cycle itself never logs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    /// The transport was lost (send/receive failure).
    BusLost,
    /// The controller reported bus-off (an error frame with CAN_ERR_BUSOFF).
    BusOff,
    /// A fresh transport was taken into use.
    Connected,
    /// An SDO configuration write was aborted.
    SdoAbort {
        /// Node.
        node: u8,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Abort code.
        code: u32,
    },
    /// A configured object read back a different value.
    ReadBackMismatch {
        /// Node.
        node: u8,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Value written.
        wrote: u32,
        /// Value read.
        read: u32,
    },
    /// A drive entered the faulted or lost phase.
    DriveDown {
        /// Node.
        node: u8,
        /// Why.
        issue: DriveIssue,
    },
    /// A drive reached "operation enabled" with its watchdogs configured and read back.
    DriveEnabled {
        /// Node.
        node: u8,
    },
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
    /// Target sequence ([`BusTargets::seq`]) of the bus cycle in which both TxPDOs last
    /// arrived (0: never): the feedback's age is the current sequence minus this.
    pub rx_seq: u64,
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
    rx_seq: 0,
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
    /// The IMU's last complete reading (`rx_seq` says in which cycle), if the bus has the IMU.
    pub imu: ImuReading,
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
            imu: ImuReading::default(),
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
    /// Error frames received (SocketCAN error frames, UDP records with the ERR flag).
    pub error_frames: AtomicU64,
    /// Bus-off reports (each followed by a reconnect).
    pub bus_off: AtomicU64,
    /// Events lost because the event ring was full.
    pub events_dropped: AtomicU64,
    /// Bus cycles in which the IMU's reading was incomplete or missing.
    pub imu_missed: AtomicU64,
}

/// Timing and policy of the master, from [`CanConfig`].
#[derive(Debug, Clone)]
pub struct MasterSettings {
    /// Drive-side watchdogs written (and read back) at configuration.
    pub watchdogs: Watchdogs,
    /// The master's heartbeat period (0: none).
    pub master_heartbeat: Duration,
    /// The IMU on this bus, if any.
    pub imu: Option<ResolvedImu>,
    /// SCHED_FIFO priority of the bus thread (None: normal scheduling).
    pub fifo_priority: Option<i32>,
    /// Core the bus thread is pinned to.
    pub core: Option<usize>,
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
    /// Settings from a configuration file, for bus `bus` (index in [`CanConfig::bus_list`]).
    pub fn from_config(c: &CanConfig) -> Self {
        Self::for_bus(c, 0, None)
    }

    /// Settings for bus `bus` of `c`, with the IMU if it is on that bus.
    pub fn for_bus(c: &CanConfig, bus: usize, imu: Option<&ResolvedImu>) -> Self {
        MasterSettings {
            watchdogs: Watchdogs {
                heartbeat_ms: c.heartbeat_producer_ms,
                master_node: c.master_node_id,
                consumer_ms: c.drive_heartbeat_consumer_ms,
                cycle_period_us: c.period_us,
                sync_window_us: c.sync_window_us,
                abort_connection: c.abort_connection_option,
                quick_stop: c.quick_stop_option,
            },
            master_heartbeat: Duration::from_millis(c.master_heartbeat_ms as u64),
            imu: imu.filter(|i| i.bus == bus).cloned(),
            fifo_priority: (c.bus_fifo_priority > 0).then_some(c.bus_fifo_priority),
            core: c.bus_list().get(bus).and_then(|b| b.core),
            mode: c.mode.code(),
            missed_cycles_limit: c.missed_cycles_limit.max(1),
            gather_deadline: Duration::from_micros(c.gather_deadline_us),
            state_transition_timeout: Duration::from_millis(c.state_transition_timeout_ms),
            mode_switch_timeout: Duration::from_millis(c.mode_switch_timeout_ms),
            sdo_timeout: Duration::from_millis(c.sdo_timeout_ms),
            sdo_retries: c.sdo_retries,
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

/// The bus thread's state. Built by [`spawn`]; public for the benchmark and tests that drive
/// it cycle by cycle with [`Master::cycle`].
pub struct Master {
    s: MasterSettings,
    drives: Vec<Drive>,
    by_node: [u8; 128],
    link: Link,
    transport: Option<Box<dyn Transport>>,
    counters: Arc<BusCounters>,
    batch: Vec<CanFrame>,
    rx: [CanFrame; MAX_FRAMES_PER_DATAGRAM],
    fb: BusFeedback,
    reset_seen: u64,
    ever_connected: bool,
    events: rtrb::Producer<BusEvent>,
    events_rx: Option<rtrb::Consumer<BusEvent>>,
    prev_phase: [DrivePhase; MAX_JOINTS],
    last_master_heartbeat: Option<Instant>,
    imu_work: ImuReading,
    imu_parts: u8,
    imu_live: bool,
    imu_ever: bool,
    imu_silent_cycles: u64,
}

/// How the master gets its transport.
enum Link {
    /// Opened by the master itself (tests and benchmarks driving [`Master::cycle`] directly).
    Inline {
        connector: Connector,
        next_connect: Instant,
        backoff: Duration,
    },
    /// Opened by the helper thread of [`spawn`], off the cycle.
    Threaded {
        incoming: rtrb::Consumer<Box<dyn Transport>>,
        dead: rtrb::Producer<Box<dyn Transport>>,
        want: Arc<AtomicBool>,
    },
}

const NO_DRIVE: u8 = u8::MAX;
/// Capacity of the event ring.
pub const EVENT_RING: usize = 256;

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
                Drive::new(j, &s, now)
            })
            .collect::<Vec<_>>();
        let fb = BusFeedback::new(drives.len());
        let (events, events_rx) = rtrb::RingBuffer::new(EVENT_RING);
        Master {
            link: Link::Inline {
                connector,
                next_connect: now,
                backoff: s.backoff.0,
            },
            s,
            drives,
            by_node,
            transport: None,
            counters,
            batch: Vec::with_capacity(4 * MAX_JOINTS + 16),
            rx: [CanFrame::default(); MAX_FRAMES_PER_DATAGRAM],
            fb,
            reset_seen: 0,
            ever_connected: false,
            events,
            events_rx: Some(events_rx),
            prev_phase: [DrivePhase::Unconfigured; MAX_JOINTS],
            last_master_heartbeat: None,
            imu_work: ImuReading::default(),
            imu_parts: 0,
            imu_live: false,
            imu_ever: false,
            imu_silent_cycles: 0,
        }
    }

    /// Takes the consumer side of the event ring (once).
    pub fn take_events(&mut self) -> Option<rtrb::Consumer<BusEvent>> {
        self.events_rx.take()
    }

    fn event(&mut self, e: BusEvent) {
        if self.events.push(e).is_err() {
            self.counters.events_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The feedback of the last cycle.
    pub fn feedback(&self) -> &BusFeedback {
        &self.fb
    }

    fn lose_bus(&mut self, now: Instant) {
        self.counters.bus_errors.fetch_add(1, Ordering::Relaxed);
        self.event(BusEvent::BusLost);
        let dead = self.transport.take();
        match &mut self.link {
            Link::Inline {
                next_connect,
                backoff,
                ..
            } => *next_connect = now + *backoff,
            Link::Threaded {
                dead: ring, want, ..
            } => {
                if let Some(t) = dead {
                    // closed by the helper thread, off the cycle (dropped here only if full)
                    let _ = ring.push(t);
                }
                want.store(true, Ordering::Release);
            }
        }
        for d in self.drives.iter_mut() {
            if d.fb.phase != DrivePhase::Lost {
                d.set_phase(DrivePhase::Lost, DriveIssue::BusLost, now, &self.counters);
            }
        }
    }

    fn ensure_connected(&mut self, now: Instant) {
        if self.transport.is_some() {
            return;
        }
        let got = match &mut self.link {
            Link::Threaded { incoming, .. } => incoming.pop().ok(),
            Link::Inline {
                connector,
                next_connect,
                backoff,
            } => {
                if now < *next_connect {
                    None
                } else {
                    match connector() {
                        Ok(t) => {
                            *backoff = self.s.backoff.0;
                            Some(t)
                        }
                        Err(_) => {
                            self.counters.bus_errors.fetch_add(1, Ordering::Relaxed);
                            *next_connect = now + *backoff;
                            *backoff = (*backoff * 2).min(self.s.backoff.1);
                            None
                        }
                    }
                }
            }
        };
        match got {
            Some(t) => {
                self.transport = Some(t);
                if self.ever_connected {
                    self.counters.reconnects.fetch_add(1, Ordering::Relaxed);
                }
                self.ever_connected = true;
                self.imu_silent_cycles = 0;
                self.event(BusEvent::Connected);
            }
            None => {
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
                TransportError::Lost(_) => self.lose_bus(now),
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
            Err(_) => {
                self.lose_bus(Instant::now());
                return false;
            }
        };
        if r.bus_errors > 0 {
            self.counters
                .error_frames
                .fetch_add(r.bus_errors, Ordering::Relaxed);
        }
        if r.bus_off {
            // bus-off: the controller stopped; the socket is reopened (off the cycle) and every
            // drive is reconfigured when it answers again
            self.counters.bus_off.fetch_add(1, Ordering::Relaxed);
            self.event(BusEvent::BusOff);
            self.lose_bus(Instant::now());
            return false;
        }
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
        if let Some(cfg) = &self.s.imu {
            match imu::decode_into(f, cfg, &mut self.imu_work) {
                Some(0) => {
                    self.counters
                        .malformed_frames
                        .fetch_add(1, Ordering::Relaxed);
                    return;
                }
                Some(part) => {
                    self.imu_parts |= part;
                    if self.imu_parts == PARTS_ALL
                        && let Some(t0) = sync_at
                    {
                        self.fb.sync_to_last_txpdo_ns = self
                            .fb
                            .sync_to_last_txpdo_ns
                            .max(now.duration_since(t0).as_nanos() as u64);
                    }
                    return;
                }
                None if (f.id & 0x7F) as u8 == cfg.node_id => {
                    // the IMU's heartbeat or EMCY: not used
                    self.counters.ignored_frames.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                None => {}
            }
        }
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
                let mut ev = None;
                match response {
                    SdoResponse::Downloaded { index, sub }
                        if index == w.index && sub == w.sub && !d.verifying =>
                    {
                        if w.read_back {
                            d.verifying = true; // next: upload the same object
                        } else {
                            d.step += 1;
                        }
                        d.sdo_sent = None;
                        d.sdo_tries = 0;
                        advance_config = true;
                    }
                    SdoResponse::Uploaded {
                        index, sub, value, ..
                    } if index == w.index && sub == w.sub && d.verifying => {
                        let mask = if w.size >= 4 {
                            u32::MAX
                        } else {
                            (1u32 << (8 * w.size as u32)) - 1
                        };
                        if value & mask == w.value & mask {
                            d.verifying = false;
                            d.step += 1;
                            d.sdo_sent = None;
                            d.sdo_tries = 0;
                            advance_config = true;
                        } else {
                            ev = Some(BusEvent::ReadBackMismatch {
                                node: d.joint.node_id,
                                index,
                                sub,
                                wrote: w.value,
                                read: value,
                            });
                            d.set_phase(
                                DrivePhase::Lost,
                                DriveIssue::ReadBack { index, sub },
                                now,
                                &self.counters,
                            );
                        }
                    }
                    SdoResponse::Abort { code, .. } => {
                        self.counters.sdo_aborts.fetch_add(1, Ordering::Relaxed);
                        ev = Some(BusEvent::SdoAbort {
                            node: d.joint.node_id,
                            index: w.index,
                            sub: w.sub,
                            code,
                        });
                        d.set_phase(
                            DrivePhase::Lost,
                            DriveIssue::SdoAbort(code),
                            now,
                            &self.counters,
                        );
                    }
                    _ => {}
                }
                if let Some(e) = ev {
                    self.event(e);
                    return;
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
            let request = if d.verifying {
                codec::SdoRequest::Upload {
                    index: w.index,
                    sub: w.sub,
                }
            } else {
                codec::SdoRequest::Download {
                    index: w.index,
                    sub: w.sub,
                    value: w.value,
                    size: w.size,
                }
            };
            self.batch.push(
                Message::SdoRequest {
                    node: d.joint.node_id,
                    request,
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
        d.verifying = false;
        d.sdo_tries = 0;
        d.sdo_sent = None;
        d.reset_on_enable = true;
        d.host = HostStateMachine::new();
        self.next_config_frame(i, now);
    }

    /// Runs one bus cycle with `targets` (joint order), in its phases: read what arrived
    /// since the last cycle; supervise every drive (configuration, heartbeat and fault-reset
    /// watchdogs) and queue the master's frames and the set-points (RxPDOs); send them with
    /// SYNC; gather the TxPDOs until the deadline; walk every drive's CiA 402 state machine
    /// on them; take the IMU reading. Then the feedback is ready.
    pub fn cycle(&mut self, targets: &BusTargets, reset_requests: u64) {
        let now = Instant::now();
        self.fb.cycle += 1;
        self.fb.targets_seq = targets.seq;
        self.counters.cycles.fetch_add(1, Ordering::Relaxed);
        self.ensure_connected(now);
        self.read_pending();
        let new_reset = reset_requests != self.reset_seen;
        self.reset_seen = reset_requests;
        self.batch.clear();
        let connected = self.transport.is_some();
        self.queue_master_frames(now, connected);
        self.supervise_and_queue_set_points(targets, now, connected, new_reset);
        if self.transport.is_none() {
            self.publish_counters();
            return;
        }
        let sync_at = self.send_with_sync();
        self.gather_feedback(sync_at);
        let now = Instant::now();
        let drives_in = self.evaluate_drives(targets.seq, now);
        let imu_in = self.take_imu_reading(targets.seq);
        self.fb.all_in = drives_in && imu_in;
        if !self.fb.all_in {
            self.fb.sync_to_last_txpdo_ns = 0;
        }
        self.publish_counters();
    }

    /// Reads what arrived since the last cycle: heartbeats, EMCY, late PDOs, SDO answers.
    fn read_pending(&mut self) {
        for _ in 0..256 {
            if !self.receive(Duration::ZERO, None) {
                break;
            }
        }
    }

    /// Queues the master's own frames: its heartbeat (which every drive's 0x1016 consumer
    /// watches) and, while the IMU node is silent, its NMT start (at connect and every 125
    /// cycles).
    fn queue_master_frames(&mut self, now: Instant, connected: bool) {
        if connected
            && !self.s.master_heartbeat.is_zero()
            && self
                .last_master_heartbeat
                .is_none_or(|t| now.duration_since(t) >= self.s.master_heartbeat)
        {
            self.last_master_heartbeat = Some(now);
            self.batch.push(
                Message::Heartbeat {
                    node: self.s.watchdogs.master_node,
                    state: NmtState::Operational,
                }
                .encode(),
            );
        }
        if connected
            && let Some(cfg) = &self.s.imu
            && !self.imu_live
            && self.imu_silent_cycles.is_multiple_of(125)
        {
            self.batch.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: cfg.node_id,
                }
                .encode(),
            );
        }
    }

    /// Per drive, in joint order: its supervision ([`Drive::supervise`]: configuration
    /// frames, watchdogs, fault resets), then its set-point frames
    /// ([`Drive::queue_set_point`]).
    fn supervise_and_queue_set_points(
        &mut self,
        targets: &BusTargets,
        now: Instant,
        connected: bool,
        new_reset: bool,
    ) {
        for i in 0..self.drives.len() {
            let cx = Cx {
                s: &self.s,
                counters: &self.counters,
                now,
            };
            match self.drives[i].supervise(&cx, connected, new_reset) {
                Supervision::Nothing => {}
                Supervision::StartConfiguring => self.start_configuring(i, now),
                Supervision::NextConfigFrame => self.next_config_frame(i, now),
            }
            self.drives[i].queue_set_point(&targets.joints[i], &self.s, &mut self.batch);
        }
    }

    /// Appends SYNC to the queued frames and sends them; returns when SYNC went out.
    fn send_with_sync(&mut self) -> Instant {
        self.batch.push(Message::Sync.encode());
        let sync_at = Instant::now();
        self.imu_parts = 0;
        self.send_now(0, sync_at);
        self.batch.clear();
        sync_at
    }

    /// Receives until every expected TxPDO (and a live IMU's reading) is in, or the gather
    /// deadline after SYNC.
    fn gather_feedback(&mut self, sync_at: Instant) {
        self.fb.sync_to_last_txpdo_ns = 0;
        let deadline = sync_at + self.s.gather_deadline;
        // an IMU silent for 50 cycles is not waited for (its reading is taken if it comes
        // before the drives' TxPDOs are all in)
        let imu_expected = self.s.imu.is_some() && self.imu_ever && self.imu_silent_cycles < 50;
        loop {
            if self
                .drives
                .iter()
                .all(|d| !d.expected || (d.got1 && d.got2))
                && (!imu_expected || self.imu_parts == PARTS_ALL)
            {
                break;
            }
            let now = Instant::now();
            if now >= deadline || self.transport.is_none() {
                break;
            }
            self.receive(deadline - now, Some(sync_at));
        }
    }

    /// Every drive's PDO bookkeeping and CiA 402 phase ([`Drive::evaluate`]); true when every
    /// expected TxPDO came in.
    fn evaluate_drives(&mut self, seq: u64, now: Instant) -> bool {
        let cx = Cx {
            s: &self.s,
            counters: &self.counters,
            now,
        };
        let mut all_in = true;
        for d in self.drives.iter_mut() {
            all_in &= d.evaluate(&cx, seq);
        }
        all_in
    }

    /// Takes a complete IMU reading into the feedback, or counts a miss; true when there is
    /// no IMU or its reading is complete.
    fn take_imu_reading(&mut self, seq: u64) -> bool {
        if self.s.imu.is_none() {
            return true;
        }
        if self.imu_parts == PARTS_ALL {
            self.imu_work.parts = PARTS_ALL;
            self.imu_work.rx_seq = seq;
            self.fb.imu = self.imu_work;
            self.imu_live = true;
            self.imu_ever = true;
            self.imu_silent_cycles = 0;
            true
        } else {
            self.fb.imu.parts = self.imu_parts;
            self.imu_live = false;
            self.imu_silent_cycles += 1;
            self.counters.imu_missed.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    fn publish_counters(&mut self) {
        self.fb.connected = self.transport.is_some();
        let mut faults = 0;
        let mut all_enabled = true;
        for i in 0..self.drives.len() {
            let fb = self.drives[i].fb;
            self.fb.drives[i] = fb;
            let down = matches!(fb.phase, DrivePhase::Faulted | DrivePhase::Lost);
            if down {
                faults += 1;
            }
            if fb.phase != self.prev_phase[i] {
                let was_down = matches!(self.prev_phase[i], DrivePhase::Faulted | DrivePhase::Lost);
                self.prev_phase[i] = fb.phase;
                let node = self.drives[i].joint.node_id;
                if down && !was_down {
                    self.event(BusEvent::DriveDown {
                        node,
                        issue: fb.issue,
                    });
                } else if fb.phase == DrivePhase::Enabled {
                    self.event(BusEvent::DriveEnabled { node });
                }
            }
            all_enabled &= fb.phase == DrivePhase::Enabled;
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
    helper: Option<JoinHandle<()>>,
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
        if let Some(h) = self.helper.take() {
            let _ = h.join();
        }
    }
}

impl Drop for BusThread {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts the bus thread for `joints` and its helper thread (connects the bus off the cycle,
/// logs the bus events). The bus thread applies its real-time settings before its first cycle.
pub fn spawn(
    s: MasterSettings,
    joints: &[ResolvedJoint],
    mut connector: Connector,
) -> std::io::Result<BusThread> {
    let counters = Arc::new(BusCounters::default());
    let reset_requests = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let (t_in, mut t_out) = triple_buffer::triple_buffer(&BusTargets::default());
    let (mut f_in, f_out) = triple_buffer::triple_buffer(&BusFeedback::new(joints.len()));
    let (in_tx, in_rx) = rtrb::RingBuffer::<Box<dyn Transport>>::new(1);
    let (dead_tx, mut dead_rx) = rtrb::RingBuffer::<Box<dyn Transport>>::new(4);
    let want = Arc::new(AtomicBool::new(true));
    let rt = chiron_rt::thread::RtRequest {
        fifo_priority: s.fifo_priority,
        core_id: s.core,
        lock_memory: false,
        prefault_stack_bytes: 128 * 1024,
    };
    let backoff = s.backoff;
    let nodes: Vec<(u8, String)> = joints.iter().map(|j| (j.node_id, j.name.clone())).collect();
    let mut master = Master::new(s, joints, Box::new(unreachable_connector), counters.clone());
    master.link = Link::Threaded {
        incoming: in_rx,
        dead: dead_tx,
        want: want.clone(),
    };
    let mut events = master
        .take_events()
        .expect("fresh master has its event ring");
    let (stop2, resets2) = (stop.clone(), reset_requests.clone());
    let thread = std::thread::Builder::new()
        .name("can-bus".into())
        .spawn(move || {
            let warnings = chiron_rt::thread::apply(&rt);
            for w in warnings {
                tracing::warn!("CAN bus thread: {w}");
            }
            let (policy, prio) = chiron_rt::thread::current_policy();
            tracing::info!(
                fifo = policy == libc::SCHED_FIFO,
                prio,
                core = ?rt.core_id,
                "CAN bus thread running"
            );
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
    let (stop3, want3, counters3) = (stop.clone(), want.clone(), counters.clone());
    let mut in_tx = in_tx;
    let helper = std::thread::Builder::new()
        .name("can-bus-helper".into())
        .spawn(move || {
            let name = |node: u8| {
                nodes
                    .iter()
                    .find(|(n, _)| *n == node)
                    .map_or("?", |(_, s)| s.as_str())
                    .to_string()
            };
            let mut delay = backoff.0;
            let mut failures = 0u32;
            while !stop3.load(Ordering::Relaxed) {
                while let Ok(t) = dead_rx.pop() {
                    drop(t);
                }
                while let Ok(e) = events.pop() {
                    log_event(&e, &name);
                }
                if want3.load(Ordering::Acquire) && in_tx.slots() > 0 {
                    match connector() {
                        Ok(t) => {
                            tracing::info!("CAN bus open: {}", t.describe());
                            want3.store(false, Ordering::Release);
                            let _ = in_tx.push(t);
                            delay = backoff.0;
                            failures = 0;
                        }
                        Err(e) => {
                            counters3.bus_errors.fetch_add(1, Ordering::Relaxed);
                            if failures == 0 {
                                tracing::error!(
                                    "cannot open the CAN bus: {e}; retrying with back-off"
                                );
                            }
                            failures += 1;
                            std::thread::sleep(delay);
                            delay = (delay * 2).min(backoff.1);
                        }
                    }
                } else {
                    std::thread::sleep(Duration::from_millis(5));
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
        helper: Some(helper),
    })
}

fn unreachable_connector() -> Result<Box<dyn Transport>, TransportError> {
    Err(TransportError::Lost(std::io::Error::other(
        "the threaded link connects in the helper thread",
    )))
}

fn log_event(e: &BusEvent, name: &dyn Fn(u8) -> String) {
    match *e {
        BusEvent::BusLost => tracing::warn!("CAN bus lost; reconnecting with back-off"),
        BusEvent::BusOff => tracing::warn!("CAN controller bus-off; reopening the bus"),
        BusEvent::Connected => tracing::info!("CAN bus in use"),
        BusEvent::SdoAbort {
            node,
            index,
            sub,
            code,
        } => tracing::warn!(
            joint = name(node),
            "SDO write {index:04X}:{sub} to node {node} aborted ({code:08X})"
        ),
        BusEvent::ReadBackMismatch {
            node,
            index,
            sub,
            wrote,
            read,
        } => tracing::error!(
            joint = name(node),
            "node {node}: {index:04X}:{sub} reads back {read:#x}, {wrote:#x} was written"
        ),
        BusEvent::DriveDown { node, issue } => {
            tracing::warn!(joint = name(node), "drive {node} down: {issue:?}")
        }
        BusEvent::DriveEnabled { node } => tracing::info!(
            joint = name(node),
            "drive {node} enabled (watchdogs configured and read back)"
        ),
    }
}
