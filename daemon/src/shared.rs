//! State the RT thread shares with the non-RT threads: plain atomics (no locks). The RT thread
//! is the only writer of every field except `stop` and `hal_report` (the non-RT thread's).

use chiron_ipc_types::{LoopState, MAX_PLUGINS};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// Counters and flags of the RT loop.
#[derive(Debug, Default)]
pub struct Shared {
    /// Set by the signal handler thread: shut down.
    pub stop: AtomicBool,
    /// [`LoopState`] as u32.
    pub loop_state: AtomicU32,
    /// Epoch of the HAL being served.
    pub hal_epoch: AtomicU64,
    /// Last HAL mode seen in a state sample.
    pub hal_mode: AtomicU32,
    /// Commands published.
    pub cycles: AtomicU64,
    /// Commands published after their deadline, plus states never answered.
    pub deadline_misses: AtomicU64,
    /// Of which: states skipped (sequence gaps).
    pub skipped_states: AtomicU64,
    /// States with NaN/inf, answered with a safe command.
    pub rejected_states: AtomicU64,
    /// Times the HAL was declared lost.
    pub hal_lost_events: AtomicU64,
    /// Silence at the last HAL-lost declaration, ns.
    pub last_hal_silence_ns: AtomicU64,
    /// Distinct HAL epochs seen.
    pub hal_epochs_seen: AtomicU64,
    /// The joint-map error of the current epoch as [`crate::robot::MapError::code`] (0 none),
    /// for the non-RT thread to describe ([`crate::robot::MapError::from_code`]).
    pub map_error: AtomicU64,
    /// CLOCK_MONOTONIC of the RT loop's last iteration (a heartbeat), ns.
    pub heartbeat_ns: AtomicU64,
    /// Plugin states (0 stopped, 1 running, 2 failed), by plugin index.
    pub plugin_states: [AtomicU32; MAX_PLUGINS],
    /// Safety trips (e.g. attitude limits) that put the daemon in its fault state.
    pub safety_trips: AtomicU64,
    /// Expiring drive commands ([`crate::rt_loop::RtCommand::DriveFor`]) that ran out without
    /// a refresh: the RT thread brought the drive command to 0.
    pub drive_expiries: AtomicU64,
    /// Timing samples dropped because the non-RT reader fell behind.
    pub timing_dropped: AtomicU64,
    /// [`chiron_ipc_types::HoldCause`] of the daemon hold (0: not holding).
    pub hold_cause: AtomicU32,
    /// HAL joint index of a joint cause, `u32::MAX` otherwise.
    pub hold_joint: AtomicU32,
    /// Fault holds entered.
    pub hold_entries: AtomicU64,
    /// HAL time at which the current hold began, s, as `f64::to_bits`.
    pub hold_since_s: AtomicU64,
    /// Set by the main thread when the RT thread died or stopped cycling.
    pub rt_dead: AtomicBool,
    /// The HAL's own counters, from its last status message (written by the non-RT thread).
    pub hal_report: HalReport,
}

/// What the HAL's last [`chiron_ipc_types::HalStatus`] said (10 Hz), so that `chironctl
/// status` shows the HAL's side too: its hold/safe entries and missed commands are the
/// daemon's faults as the robot felt them.
#[derive(Debug, Default)]
pub struct HalReport {
    /// Status messages received (0: none yet, the fields below mean nothing).
    pub messages: AtomicU64,
    /// HAL epoch of the last message.
    pub hal_epoch: AtomicU64,
    /// [`chiron_ipc_types::HalMode`] as u32.
    pub mode: AtomicU32,
    /// [`chiron_ipc_types::HalCause`] as u32 (now).
    pub cause: AtomicU32,
    /// [`chiron_ipc_types::HalCause`] as u32 of the last departure from normal operation.
    pub last_cause: AtomicU32,
    /// State samples the HAL published.
    pub cycles: AtomicU64,
    /// Cycles without a fresh command (the HAL's count of the daemon's misses).
    pub missed_commands: AtomicU64,
    /// HAL hold/safe entries.
    pub safe_mode_entries: AtomicU64,
    /// Damping-only entries.
    pub damp_entries: AtomicU64,
    /// The HAL's own overruns (its cycle later than its period).
    pub overruns: AtomicU64,
}

impl HalReport {
    /// Stores one status message.
    pub fn store(&self, s: &chiron_ipc_types::HalStatus) {
        self.hal_epoch.store(s.hal_epoch, Ordering::Relaxed);
        self.mode.store(s.mode, Ordering::Relaxed);
        self.cause.store(s.cause, Ordering::Relaxed);
        self.last_cause.store(s.last_cause, Ordering::Relaxed);
        self.cycles.store(s.cycles, Ordering::Relaxed);
        self.missed_commands
            .store(s.missed_commands, Ordering::Relaxed);
        self.safe_mode_entries
            .store(s.safe_mode_entries, Ordering::Relaxed);
        self.damp_entries.store(s.damp_entries, Ordering::Relaxed);
        self.overruns.store(s.overruns, Ordering::Relaxed);
        self.messages.fetch_add(1, Ordering::Relaxed);
    }
}

impl Shared {
    /// Loop state.
    pub fn loop_state(&self) -> LoopState {
        LoopState::from_u32(self.loop_state.load(Ordering::Relaxed))
    }

    /// Sets the loop state.
    pub fn set_loop_state(&self, s: LoopState) {
        self.loop_state.store(s as u32, Ordering::Relaxed);
    }
}
