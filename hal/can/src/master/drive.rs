//! One drive as the master sees it, and its per-cycle phase logic: supervision before the
//! set-points go out (configuration retries, heartbeat loss, fault resets), its set-point
//! frames, and after the TxPDOs are gathered, the PDO bookkeeping and the walk of its
//! CiA 402 state machine (enabling, enabled, faulted).

use std::time::Instant;

use super::{BusCounters, DriveFeedback, DriveIssue, DrivePhase, EMPTY_FEEDBACK, JointTarget};
use super::{MasterSettings, Ordering};
use crate::cia402::{CW_DISABLE_VOLTAGE, HostStateMachine, State, Target};
use crate::codec::Message;
use crate::frame::CanFrame;
use crate::mapping::{FaultResetPolicy, ResolvedJoint};
use crate::sdo_config::{self, MAX_WRITES, SdoWrite};

/// One drive: its joint, its CiA 402 host state machine, its feedback and the bookkeeping of
/// its configuration (SDO writes) and of this cycle's PDOs.
pub(super) struct Drive {
    pub(super) joint: ResolvedJoint,
    pub(super) host: HostStateMachine,
    pub(super) fb: DriveFeedback,
    /// When the current phase began (or an automatic reset was last issued).
    pub(super) since: Instant,
    /// TxPDO 1 / 2 of this cycle received.
    pub(super) got1: bool,
    pub(super) got2: bool,
    /// TxPDOs are expected from it this cycle.
    pub(super) expected: bool,
    pub(super) mode_display: i8,
    pub(super) last_heartbeat: Option<Instant>,
    pub(super) heartbeat_since_loss: bool,
    pub(super) writes: [SdoWrite; MAX_WRITES],
    pub(super) n_writes: usize,
    pub(super) step: usize,
    pub(super) verifying: bool,
    pub(super) sdo_sent: Option<Instant>,
    pub(super) sdo_tries: u32,
    pub(super) reset_on_enable: bool,
    pub(super) reset_issued: bool,
}

/// What the per-drive phase logic of one cycle reads: the master's settings, its counters
/// and the time of this phase.
pub(super) struct Cx<'a> {
    pub(super) s: &'a MasterSettings,
    pub(super) counters: &'a BusCounters,
    pub(super) now: Instant,
}

/// What a drive's supervision asks of the master (which owns the frame batch).
pub(super) enum Supervision {
    /// Nothing to send.
    Nothing,
    /// (Re)configure it from the first SDO write.
    StartConfiguring,
    /// Send its next configuration frame (an SDO retry).
    NextConfigFrame,
}

impl Drive {
    /// An unconfigured drive for `joint`, its SDO configuration computed for the master's
    /// mode and watchdogs.
    pub(super) fn new(joint: &ResolvedJoint, s: &MasterSettings, now: Instant) -> Self {
        let mut writes = [SdoWrite {
            index: 0,
            sub: 0,
            value: 0,
            size: 1,
            read_back: false,
        }; MAX_WRITES];
        let n_writes = sdo_config::configuration(joint.node_id, s.mode, &s.watchdogs, &mut writes);
        Drive {
            joint: joint.clone(),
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
            verifying: false,
            sdo_sent: None,
            sdo_tries: 0,
            reset_on_enable: true,
            reset_issued: false,
        }
    }

    /// Enters `phase` for `issue` (a new fault or loss is counted).
    pub(super) fn set_phase(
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

    /// Supervision before the set-points go out: an unconfigured drive (or a lost one due for
    /// a retry) is configured, an SDO without answer is retried or the drive lost, a dead
    /// heartbeat loses it, and a faulted drive is reset on request (or automatically).
    pub(super) fn supervise(
        &mut self,
        cx: &Cx<'_>,
        connected: bool,
        new_reset: bool,
    ) -> Supervision {
        let (s, now, counters) = (cx.s, cx.now, cx.counters);
        self.expected = false;
        let age = now.duration_since(self.since);
        let heartbeat_ms = s.watchdogs.heartbeat_ms;
        let hb_dead = heartbeat_ms > 0
            && self
                .last_heartbeat
                .is_none_or(|t| now.duration_since(t) > s.heartbeat_timeout);
        match self.fb.phase {
            DrivePhase::Unconfigured if connected => return Supervision::StartConfiguring,
            // a lost drive is tried again when it sends a heartbeat (boot-up included) or,
            // unless its heartbeat was what stopped, every few retry intervals
            DrivePhase::Lost
                if connected
                    && age >= s.lost_retry
                    && (self.heartbeat_since_loss
                        || heartbeat_ms == 0
                        || (self.fb.issue != DriveIssue::HeartbeatLost
                            && age >= 4 * s.lost_retry)) =>
            {
                return Supervision::StartConfiguring;
            }
            DrivePhase::Configuring => {
                if let Some(t) = self.sdo_sent
                    && now.duration_since(t) > s.sdo_timeout
                {
                    self.sdo_tries += 1;
                    if self.sdo_tries > s.sdo_retries {
                        self.set_phase(DrivePhase::Lost, DriveIssue::SdoTimeout, now, counters);
                    } else {
                        return Supervision::NextConfigFrame;
                    }
                }
            }
            DrivePhase::Enabling | DrivePhase::Enabled | DrivePhase::Faulted if hb_dead => {
                self.set_phase(DrivePhase::Lost, DriveIssue::HeartbeatLost, now, counters);
            }
            DrivePhase::Faulted
                if new_reset
                    || (s.fault_reset == FaultResetPolicy::Auto && age >= s.auto_reset_delay) =>
            {
                if matches!(
                    self.fb.state,
                    Some(State::Fault | State::FaultReactionActive)
                ) {
                    if !self.host.fault_reset_pending() {
                        self.host.request_fault_reset();
                        self.reset_issued = true;
                        self.since = now; // an automatic reset is retried only after another delay
                    }
                } else {
                    self.set_phase(DrivePhase::Enabling, DriveIssue::None, now, counters);
                }
            }
            _ => {}
        }
        Supervision::Nothing
    }

    /// Queues this cycle's RxPDO(s) for a drive past configuration: the controlword of its
    /// phase, and the target torque/position/velocity while enabled (zero torque and its own
    /// position otherwise). Marks its TxPDOs expected unless it is lost.
    pub(super) fn queue_set_point(
        &mut self,
        t: &JointTarget,
        s: &MasterSettings,
        batch: &mut Vec<CanFrame>,
    ) {
        if !matches!(
            self.fb.phase,
            DrivePhase::Enabling | DrivePhase::Enabled | DrivePhase::Faulted | DrivePhase::Lost
        ) {
            return;
        }
        let (short_rpdo1, use_rpdo2) = (s.mode != 8, s.mode == 9);
        let (cw, tau) = match self.fb.phase {
            DrivePhase::Enabling => (self.host.controlword(self.fb.state, Target::Enabled), 0.0),
            DrivePhase::Enabled => (self.host.controlword(self.fb.state, Target::Enabled), t.tau),
            DrivePhase::Faulted => (self.host.controlword(self.fb.state, Target::Disabled), 0.0),
            _ => (CW_DISABLE_VOLTAGE, 0.0),
        };
        let j = &self.joint;
        let (q_ref, qd_ref) = if self.fb.phase == DrivePhase::Enabled {
            (t.q_ref, t.qd_ref)
        } else {
            (self.fb.q, 0.0)
        };
        let mut rx1 = Message::RxPdo1 {
            node: j.node_id,
            controlword: cw,
            target_torque: j.units_from_torque(tau),
            target_position: j.counts_from_position(q_ref),
        }
        .encode();
        if short_rpdo1 {
            // torque / velocity mode: controlword and torque only (4 bytes on the wire)
            rx1.len = 4;
            rx1.data[4..].fill(0);
        }
        batch.push(rx1);
        if use_rpdo2 {
            batch.push(
                Message::RxPdo2 {
                    node: j.node_id,
                    target_velocity: j.counts_from_velocity(qd_ref),
                }
                .encode(),
            );
        }
        self.expected = self.fb.phase != DrivePhase::Lost;
        self.got1 = false;
        self.got2 = false;
    }

    /// After the gather: counts a missed TxPDO (lost after `missed_cycles_limit` in a row)
    /// and walks the CiA 402 state machine on the feedback. True when its TxPDOs came in (or
    /// none were expected).
    pub(super) fn evaluate(&mut self, cx: &Cx<'_>, seq: u64) -> bool {
        let (s, now, counters) = (cx.s, cx.now, cx.counters);
        if !self.expected {
            return true;
        }
        let all_in = self.got1 && self.got2;
        if all_in {
            self.fb.missed_cycles = 0;
            self.fb.rx_seq = seq;
        } else {
            self.fb.missed_cycles += 1;
            counters.missed_pdos.fetch_add(1, Ordering::Relaxed);
            if self.fb.missed_cycles >= s.missed_cycles_limit {
                self.set_phase(DrivePhase::Lost, DriveIssue::MissedPdos, now, counters);
                return false;
            }
        }
        self.advance_cia402(cx);
        all_in
    }

    /// Faulted for the fault the drive reports (its error code).
    fn set_drive_fault(&mut self, cx: &Cx<'_>) {
        let code = self.fb.error_code;
        self.set_phase(
            DrivePhase::Faulted,
            DriveIssue::DriveFault(code),
            cx.now,
            cx.counters,
        );
    }

    /// The phase transitions the drive's reported CiA 402 state calls for.
    fn advance_cia402(&mut self, cx: &Cx<'_>) {
        let (s, now, counters) = (cx.s, cx.now, cx.counters);
        let age = now.duration_since(self.since);
        let mode_code = s.mode;
        match self.fb.phase {
            DrivePhase::Enabling => {
                if self.fb.state == Some(State::Fault) && self.reset_on_enable {
                    // a fault left over from before (re)configuration: reset it once
                    self.reset_on_enable = false;
                    self.host.request_fault_reset();
                } else if self.fb.state == Some(State::Fault) && !self.host.fault_reset_pending() {
                    self.set_drive_fault(cx);
                } else if self.fb.state == Some(State::OperationEnabled)
                    && self.mode_display == mode_code
                {
                    self.set_phase(DrivePhase::Enabled, DriveIssue::None, now, counters);
                    self.fb.error_code = 0;
                    self.reset_on_enable = false;
                } else if self.mode_display != mode_code && age > s.mode_switch_timeout {
                    self.set_phase(
                        DrivePhase::Faulted,
                        DriveIssue::ModeSwitchTimeout,
                        now,
                        counters,
                    );
                } else if self.fb.state != Some(State::OperationEnabled)
                    && age > s.state_transition_timeout
                {
                    self.set_phase(
                        DrivePhase::Faulted,
                        DriveIssue::EnableTimeout,
                        now,
                        counters,
                    );
                }
            }
            DrivePhase::Enabled => match self.fb.state {
                Some(State::Fault | State::FaultReactionActive) => self.set_drive_fault(cx),
                Some(State::OperationEnabled) => {}
                _ => self.set_phase(DrivePhase::Enabling, DriveIssue::None, now, counters),
            },
            DrivePhase::Faulted
                if self.reset_issued
                    && !self.host.fault_reset_pending()
                    && self.fb.state.is_some_and(|st| {
                        st != State::Fault && st != State::FaultReactionActive
                    }) =>
            {
                self.set_phase(DrivePhase::Enabling, DriveIssue::None, now, counters);
            }
            _ => {}
        }
    }
}
