//! The control service (iceoryx2 request-response): `chironctl`, the experiment runner and
//! monitors ask `chirond` to start/stop plugins, change gains, references and the drive
//! command. Requests are validated by the daemon's non-RT thread, handed to the RT thread
//! through a lock-free queue and answered once the RT thread has applied (or refused) them.
//!
//! A request may be **scheduled**: with [`ControlRequest::apply_at_s`] > 0 the RT thread holds
//! it until the first state sample whose HAL time reaches that value and applies it before
//! computing that cycle's command, so a script (the experiment runner) gets the same result on
//! every run however fast it sends. Requests due at the same time apply in the order they
//! were sent. The answer comes when the request has been applied, with the HAL time it took
//! effect at ([`ControlResponse::applied_at_s`]).

use iceoryx2::prelude::ZeroCopySend;

/// Maximum bytes of the text in a [`ControlResponse`].
pub const RESPONSE_TEXT_LEN: usize = 1024;

/// What a [`ControlRequest`] asks for (`kind`).
pub mod request_kind {
    /// List plugins and their states (response text: JSON).
    pub const LIST_PLUGINS: u32 = 1;
    /// Start the plugin `name`.
    pub const START_PLUGIN: u32 = 2;
    /// Stop the plugin `name`.
    pub const STOP_PLUGIN: u32 = 3;
    /// Set leg `leg` (0..3)'s Cartesian stiffness: `values[0..6]` = x, y, z (N/m), roll, pitch,
    /// yaw (N·m/rad), base frame.
    pub const SET_STIFFNESS: u32 = 4;
    /// Set leg `leg`'s damping ratios ζ: `values[0..6]` (dimensionless, > 0).
    pub const SET_DAMPING: u32 = 5;
    /// Set the attitude gains: `values` = [K_p roll, ζ roll, K_p pitch, ζ pitch].
    pub const SET_ATTITUDE_GAINS: u32 = 6;
    /// Set the base velocity command: `values` = [vx m/s, vy m/s, ωz rad/s] (base frame).
    pub const SET_DRIVE: u32 = 7;
    /// Offset leg `leg`'s position reference from its start pose: `values` = [dx, dy, dz] m
    /// (base frame), reached through the reference filter; `values[3]` = 1 applies it as a
    /// step instead (the reference jumps: a step-response test, §4.1).
    pub const SET_REFERENCE_OFFSET: u32 = 8;
    /// Enable (`values[0]` = 1) or disable (0) the attitude controller.
    pub const SET_ATTITUDE_ENABLED: u32 = 9;
    /// Daemon status (response text: JSON with epoch, mode, counters, plugins, timing).
    pub const STATUS: u32 = 10;
    /// Leave daemon hold without starting a plugin: the fault is cleared, the daemon keeps
    /// holding the posture (cause `idle`) and the autostart plugins start as on a new HAL
    /// epoch. Nothing that ran before resumes.
    pub const RESET: u32 = 11;
    /// Test-only fault injection, refused unless the daemon was started with the environment
    /// variable `CHIRON_FAULT_INJECTION=1`: `values[0]` = one of [`super::fault_kind`],
    /// `values[1]` = how many cycles (NaN burst, controller error).
    pub const INJECT_FAULT: u32 = 12;
}

/// What an [`request_kind::INJECT_FAULT`] request injects (`values[0]`).
pub mod fault_kind {
    /// NaN in the torque path (the running plugins' set-points) for `values[1]` cycles.
    pub const NAN_TORQUE: u32 = 1;
    /// The running controller fails its cycle (a controller error) for `values[1]` cycles.
    pub const CONTROLLER_ERROR: u32 = 2;
    /// The RT thread panics at its next iteration.
    pub const RT_PANIC: u32 = 3;
    /// The RT thread stops cycling (sleeps forever) at its next iteration.
    pub const RT_STALL: u32 = 4;
    /// The running plugins raise a safety trip (the attitude limit's path) for `values[1]`
    /// cycles.
    pub const SAFETY_TRIP: u32 = 5;
}

/// A request to `chirond`.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::ControlRequest_v2")]
pub struct ControlRequest {
    /// One of [`request_kind`].
    pub kind: u32,
    /// Leg index 0..3 (legs 1..4 of the robot) where the request concerns one leg.
    pub leg: u32,
    /// Plugin name, NUL-padded, where the request concerns a plugin.
    pub name: [u8; crate::PLUGIN_NAME_LEN],
    /// Numeric arguments (see [`request_kind`]); unused ones are 0.
    pub values: [f64; 8],
    /// HAL time (s, [`crate::StateHeader::hal_time_s`]: simulated time for simulators) at
    /// which the request takes effect; 0 (or a time already past) = at once. Ignored by
    /// `LIST_PLUGINS` and `STATUS`.
    pub apply_at_s: f64,
}

/// The answer to a [`ControlRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("chiron::ControlResponse_v2")]
pub struct ControlResponse {
    /// 1 = done, 0 = refused.
    pub ok: u32,
    /// Bytes used in `text`.
    pub text_len: u32,
    /// HAL time (s) of the state sample before whose cycle the request was applied; 0 when it
    /// was not applied by the RT thread (refused, or a query).
    pub applied_at_s: f64,
    /// The refusal's reason, or the requested data (JSON), UTF-8.
    pub text: [u8; RESPONSE_TEXT_LEN],
}

impl ControlRequest {
    /// A request of `kind` with no arguments.
    pub fn new(kind: u32) -> Self {
        ControlRequest {
            kind,
            leg: 0,
            name: [0; crate::PLUGIN_NAME_LEN],
            values: [0.0; 8],
            apply_at_s: 0.0,
        }
    }

    /// The same request, scheduled for HAL time `t_s` (s).
    pub fn at(mut self, t_s: f64) -> Self {
        self.apply_at_s = t_s;
        self
    }

    /// The plugin name.
    pub fn name(&self) -> &str {
        crate::decode_name(&self.name)
    }
}

impl ControlResponse {
    /// A response with `text` (cut at [`RESPONSE_TEXT_LEN`] bytes on a character boundary).
    pub fn new(ok: bool, text: &str) -> Self {
        let mut end = text.len().min(RESPONSE_TEXT_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut buf = [0u8; RESPONSE_TEXT_LEN];
        buf[..end].copy_from_slice(&text.as_bytes()[..end]);
        ControlResponse {
            ok: ok as u32,
            text_len: end as u32,
            applied_at_s: 0.0,
            text: buf,
        }
    }

    /// The text.
    pub fn text(&self) -> &str {
        std::str::from_utf8(&self.text[..(self.text_len as usize).min(RESPONSE_TEXT_LEN)])
            .unwrap_or("")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn response_text_is_cut_on_a_char_boundary() {
        let long = "é".repeat(RESPONSE_TEXT_LEN);
        let r = ControlResponse::new(false, &long);
        assert!(r.text().len() <= RESPONSE_TEXT_LEN);
        assert!(r.text().chars().all(|c| c == 'é'));
        assert_eq!(ControlResponse::new(true, "ok").text(), "ok");
    }

    #[test]
    fn layout_is_pinned() {
        assert_eq!(std::mem::size_of::<ControlRequest>(), 8 + 24 + 64 + 8);
        assert_eq!(
            std::mem::size_of::<ControlResponse>(),
            8 + 8 + RESPONSE_TEXT_LEN
        );
    }
}
