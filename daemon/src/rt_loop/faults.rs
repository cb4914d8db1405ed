//! Faults and the daemon hold: every fault stops every plugin and holds the robot at its
//! posture (nothing resumes by itself); the loop state and hold cause the non-RT side reports.

use super::RtLoop;
use crate::ports::LoopPorts;
use crate::robot::JointMap;
use chiron_ipc_types::{HoldCause, LoopState, state_flags};
use std::sync::atomic::Ordering;

impl<P: LoopPorts> RtLoop<P> {
    /// The final stage of every answered cycle: a non-finite set-point is a fault; when no
    /// plugin runs the daemon holds (at the current state, with the model feed-forward when
    /// `measured` is a fresh valid sample).
    pub(super) fn final_stage(&mut self, map: &JointMap, measured: bool) {
        let n = map.count;
        if !self.hold.active() && self.out[..n].iter().any(|sp| !sp.is_valid()) {
            // a NaN anywhere in the torque path: never masked, never replaced by an old value
            self.fault(HoldCause::NonFiniteCommand, u32::MAX);
        }
        let plugins_run = self.plugins.any_running();
        if plugins_run && self.hold.active() {
            self.hold.release();
        }
        if !plugins_run && !self.hold.active() {
            let imu_valid = self.state.header.flags & state_flags::IMU_VALID != 0;
            self.enter_hold(n, measured && imu_valid);
        }
        if self.hold.active() {
            self.hold.output(
                self.link.period_ns as f64 * 1e-9,
                &self.q[..n],
                &mut self.out[..n],
            );
        }
        self.set_state(LoopState::Running);
    }

    /// Whether a fault is pending or held (the daemon stays in hold until a request).
    pub(super) fn faulted(&self) -> bool {
        self.hold.cause().is_fault() || self.next_cause.is_fault()
    }

    /// The operator's decision (a start or a reset request) to leave any fault: the hold, if
    /// active, becomes an idle one (left once a plugin runs), and the loop reports itself
    /// running, or waiting for a HAL when there is none.
    pub(super) fn leave_fault_hold(&mut self) {
        self.next_cause = HoldCause::Idle;
        self.next_joint = u32::MAX;
        self.hold.clear_fault();
        self.set_state(if self.link.present {
            LoopState::Running
        } else {
            LoopState::WaitingForHal
        });
    }

    /// Publishes `state` unless a fault overrides it, and the hold's cause.
    pub(super) fn set_state(&self, state: LoopState) {
        let s = if self.map_fault {
            LoopState::Fault
        } else if self.faulted() && !matches!(state, LoopState::Stopping | LoopState::HalLost) {
            LoopState::Hold
        } else {
            state
        };
        self.shared.set_loop_state(s);
        let (cause, joint) = if self.hold.active() {
            (self.hold.cause(), self.hold.joint())
        } else if self.next_cause.is_fault() {
            (self.next_cause, self.next_joint)
        } else {
            (HoldCause::None, u32::MAX)
        };
        self.shared
            .hold_cause
            .store(cause as u32, Ordering::Relaxed);
        self.shared.hold_joint.store(joint, Ordering::Relaxed);
        self.shared
            .hold_since_s
            .store(self.hold.since_s().to_bits(), Ordering::Relaxed);
    }

    /// A fault: every plugin stops (nothing resumes by itself) and the daemon holds, entering
    /// the hold at the current state in this cycle's final stage (or relabelling an idle hold).
    pub(super) fn fault(&mut self, cause: HoldCause, joint: u32) {
        self.plugins.cancel_starts();
        self.stop_running();
        if self.hold.active() {
            if self.hold.escalate(cause, joint) {
                self.shared.hold_entries.fetch_add(1, Ordering::Relaxed);
            }
        } else if !self.next_cause.is_fault() {
            self.next_cause = cause;
            self.next_joint = joint;
        }
        self.set_state(LoopState::Hold);
    }

    /// Enters the hold at the current state (`q`, `qd`, `applied` of the first `n` joints),
    /// with `next_cause`; the model feed-forward is computed when `use_model`.
    pub(super) fn enter_hold(&mut self, n: usize, use_model: bool) {
        let input = cycle_input!(self, n);
        let model_ok = use_model && self.dynamics.update(&input);
        let cause = self.next_cause;
        self.hold.enter(
            cause,
            self.next_joint,
            &input,
            &self.applied[..n],
            model_ok.then_some(&self.dynamics),
        );
        if cause.is_fault() {
            self.shared.hold_entries.fetch_add(1, Ordering::Relaxed);
        }
        self.next_cause = HoldCause::Idle;
        self.next_joint = u32::MAX;
    }

    /// Stops every running plugin (none restarts by itself) and publishes their states.
    pub(super) fn stop_running(&mut self) {
        self.plugins.stop_running();
        self.plugins.publish_states(&self.shared);
    }
}
