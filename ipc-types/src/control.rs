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
//!
//! **One typed protocol.** On the wire a request is the plain `#[repr(C)]` [`ControlRequest`]
//! (`kind` plus positional `values`). Nobody fills those fields by hand: clients build requests
//! with the typed constructors ([`ControlRequest::drive`], [`ControlRequest::stiffness`], …, or
//! [`Request::encode`]), and the daemon reads them with
//! `Request::try_from(&ControlRequest)`, which checks everything that does not depend on the
//! daemon's configuration (a known kind, finite values, a leg index in range, flags that are 0
//! or 1, a known fault kind, a HAL time ≥ 0) and names the problem in its [`RequestError`].
//! The daemon then checks its configured bounds and plugin names on the typed [`Request`].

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
    /// Set the base velocity command for a limited time: `values` = [vx m/s, vy m/s,
    /// ωz rad/s, validity s] (base frame). The daemon brings the command back to 0 through
    /// the drive's normal acceleration ramp at the first state sample whose HAL time reaches
    /// the HAL time the request applied at + the validity, unless another drive request
    /// (this one again: a refresh; or [`SET_DRIVE`]) came first. A remote operator's deadman
    /// that holds even when its client (e.g. `chiron-bridge`) is killed or stopped.
    pub const SET_DRIVE_FOR: u32 = 13;
}

/// What an [`request_kind::INJECT_FAULT`] request injects (`values[0]`); typed: [`FaultKind`].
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
    /// A request of `kind` with no arguments (the raw wire form: prefer the typed constructors
    /// below or [`Request::encode`]).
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

    /// [`Request::ListPlugins`].
    pub fn list_plugins() -> Self {
        Request::ListPlugins.wire()
    }

    /// [`Request::Status`].
    pub fn status() -> Self {
        Request::Status.wire()
    }

    /// [`Request::Reset`].
    pub fn reset() -> Self {
        Request::Reset.wire()
    }

    /// [`Request::StartPlugin`]; fails if `name` does not fit the message.
    pub fn start_plugin(name: &str) -> Result<Self, RequestError> {
        Request::StartPlugin { name: name.into() }.encode()
    }

    /// [`Request::StopPlugin`]; fails if `name` does not fit the message.
    pub fn stop_plugin(name: &str) -> Result<Self, RequestError> {
        Request::StopPlugin { name: name.into() }.encode()
    }

    /// [`Request::SetStiffness`]: leg index `leg` (0..3), `stiffness` = x, y, z (N/m), roll,
    /// pitch, yaw (N·m/rad), base frame.
    pub fn stiffness(leg: usize, stiffness: [f64; 6]) -> Self {
        Request::SetStiffness { leg, stiffness }.wire()
    }

    /// [`Request::SetDamping`]: leg index `leg` (0..3), damping ratios ζ for x, y, z, roll,
    /// pitch, yaw.
    pub fn damping(leg: usize, zeta: [f64; 6]) -> Self {
        Request::SetDamping { leg, zeta }.wire()
    }

    /// [`Request::SetAttitudeGains`]: roll and pitch gains.
    pub fn attitude_gains(roll: AxisGains, pitch: AxisGains) -> Self {
        Request::SetAttitudeGains { roll, pitch }.wire()
    }

    /// [`Request::SetDrive`]: vx, vy (m/s), ωz (rad/s), base frame.
    pub fn drive(vx: f64, vy: f64, wz: f64) -> Self {
        Request::SetDrive { vx, vy, wz }.wire()
    }

    /// [`Request::SetDriveFor`]: vx, vy (m/s), ωz (rad/s), base frame, valid for
    /// `valid_for_s` (s of HAL time, in (0, [`MAX_DRIVE_VALIDITY_S`]]) from when it applies.
    pub fn drive_for(vx: f64, vy: f64, wz: f64, valid_for_s: f64) -> Self {
        Request::SetDriveFor {
            vx,
            vy,
            wz,
            valid_for_s,
        }
        .wire()
    }

    /// [`Request::SetReferenceOffset`]: leg index `leg` (0..3), offset dx, dy, dz (m, base
    /// frame); `step` jumps instead of filtering.
    pub fn reference_offset(leg: usize, offset: [f64; 3], step: bool) -> Self {
        Request::SetReferenceOffset { leg, offset, step }.wire()
    }

    /// [`Request::SetAttitudeEnabled`].
    pub fn attitude_enabled(enabled: bool) -> Self {
        Request::SetAttitudeEnabled { enabled }.wire()
    }

    /// [`Request::InjectFault`] (test only).
    pub fn inject_fault(fault: FaultKind, cycles: u32) -> Self {
        Request::InjectFault { fault, cycles }.wire()
    }
}

/// What an [`request_kind::INJECT_FAULT`] request injects, typed ([`fault_kind`] on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FaultKind {
    /// NaN in the torque path (the running plugins' set-points) for the request's cycles.
    NanTorque = fault_kind::NAN_TORQUE,
    /// The running controller fails its cycle (a controller error) for the request's cycles.
    ControllerError = fault_kind::CONTROLLER_ERROR,
    /// The RT thread panics at its next iteration.
    RtPanic = fault_kind::RT_PANIC,
    /// The RT thread stops cycling (sleeps forever) at its next iteration.
    RtStall = fault_kind::RT_STALL,
    /// The running plugins raise a safety trip for the request's cycles.
    SafetyTrip = fault_kind::SAFETY_TRIP,
}

impl FaultKind {
    /// The fault kind with wire code `code` ([`fault_kind`]), if known.
    pub fn from_u32(code: u32) -> Option<Self> {
        Some(match code {
            fault_kind::NAN_TORQUE => FaultKind::NanTorque,
            fault_kind::CONTROLLER_ERROR => FaultKind::ControllerError,
            fault_kind::RT_PANIC => FaultKind::RtPanic,
            fault_kind::RT_STALL => FaultKind::RtStall,
            fault_kind::SAFETY_TRIP => FaultKind::SafetyTrip,
            _ => return None,
        })
    }
}

/// Gains of the attitude controller on one axis (thesis ch. 5, eq. 5.7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisGains {
    /// Proportional gain K_p, 1/s².
    pub kp: f64,
    /// Damping ratio ζ (dimensionless).
    pub zeta: f64,
}

/// Largest fault-injection cycle count a request may carry.
pub const MAX_FAULT_CYCLES: f64 = 100_000.0;

/// Longest validity (s of HAL time) a [`Request::SetDriveFor`] may carry: an expiring drive
/// command is a deadman, and one that holds for minutes is none (an operator who wants a drive
/// that never expires sends [`Request::SetDrive`]).
pub const MAX_DRIVE_VALIDITY_S: f64 = 10.0;

/// A control request with named fields: what a [`ControlRequest`] means. Build the wire form
/// with [`Request::encode`]; read it with `Request::try_from(&ControlRequest)`.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// List plugins and their states (answer: JSON).
    ListPlugins,
    /// Daemon status (answer: JSON with epoch, mode, counters, plugins, timing).
    Status,
    /// Start the plugin `name`.
    StartPlugin {
        /// Plugin name (at most [`crate::PLUGIN_NAME_LEN`] bytes).
        name: String,
    },
    /// Stop the plugin `name`.
    StopPlugin {
        /// Plugin name (at most [`crate::PLUGIN_NAME_LEN`] bytes).
        name: String,
    },
    /// Set one leg's Cartesian stiffness.
    SetStiffness {
        /// Leg index 0..3 (legs 1..4).
        leg: usize,
        /// x, y, z (N/m), roll, pitch, yaw (N·m/rad), base frame.
        stiffness: [f64; 6],
    },
    /// Set one leg's damping ratios.
    SetDamping {
        /// Leg index 0..3 (legs 1..4).
        leg: usize,
        /// ζ for x, y, z, roll, pitch, yaw (dimensionless).
        zeta: [f64; 6],
    },
    /// Set the attitude controller's gains.
    SetAttitudeGains {
        /// Roll axis.
        roll: AxisGains,
        /// Pitch axis.
        pitch: AxisGains,
    },
    /// Set the base velocity command (base frame).
    SetDrive {
        /// Forward velocity, m/s.
        vx: f64,
        /// Lateral velocity, m/s.
        vy: f64,
        /// Yaw rate, rad/s.
        wz: f64,
    },
    /// Set the base velocity command (base frame) for `valid_for_s` of HAL time: the daemon
    /// brings it back to 0 (through the drive's acceleration ramp) at the first state sample
    /// whose HAL time reaches the time it applied at + `valid_for_s`, unless a drive request
    /// came before ([`request_kind::SET_DRIVE_FOR`]).
    SetDriveFor {
        /// Forward velocity, m/s.
        vx: f64,
        /// Lateral velocity, m/s.
        vy: f64,
        /// Yaw rate, rad/s.
        wz: f64,
        /// How long the command holds, s of HAL time, in (0, [`MAX_DRIVE_VALIDITY_S`]].
        valid_for_s: f64,
    },
    /// Offset one leg's position reference from its start pose.
    SetReferenceOffset {
        /// Leg index 0..3 (legs 1..4).
        leg: usize,
        /// dx, dy, dz, m, base frame.
        offset: [f64; 3],
        /// Jump to it at once (a step-response test, §4.1) instead of through the reference
        /// filter.
        step: bool,
    },
    /// Enable or disable the attitude controller.
    SetAttitudeEnabled {
        /// On (true) or off.
        enabled: bool,
    },
    /// Leave daemon hold without starting a plugin ([`request_kind::RESET`]).
    Reset,
    /// Test-only fault injection ([`request_kind::INJECT_FAULT`]).
    InjectFault {
        /// What to inject.
        fault: FaultKind,
        /// For how many cycles (NaN burst, controller error, safety trip), 0..=100000.
        cycles: u32,
    },
}

/// Why a [`ControlRequest`] does not decode into a [`Request`] (or a [`Request`] does not fit
/// the wire). The texts are the daemon's refusal reasons.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// `kind` is none of [`request_kind`].
    #[error("unknown request kind {0}")]
    UnknownKind(u32),
    /// `apply_at_s` is negative or not finite.
    #[error("apply_at_s must be a HAL time >= 0 s (0 = at once), got {0}")]
    ApplyAt(f64),
    /// The leg index is out of range.
    #[error("leg must be 0..{last} (legs 1..{count}), got {0}", last = crate::MAX_LEGS - 1, count = crate::MAX_LEGS)]
    Leg(u32),
    /// A value that must be finite is not.
    #[error("{what}: every value must be finite, got {value}")]
    NotFinite {
        /// What the values are.
        what: &'static str,
        /// The first offending value.
        value: f64,
    },
    /// The reference offset's mode flag (`values[3]`) is not 0 or 1.
    #[error("reference offset mode (values[3]) must be 0 (filtered) or 1 (step), got {0}")]
    StepFlag(f64),
    /// The attitude enable flag (`values[0]`) is not 0 or 1.
    #[error("attitude enable must be 0 or 1, got {0}")]
    EnableFlag(f64),
    /// The fault kind (`values[0]`) is not one of [`fault_kind`].
    #[error("fault kind (values[0]) must be 1..5, got {0}")]
    FaultKind(f64),
    /// The fault cycle count (`values[1]`) is out of range.
    #[error("fault cycles (values[1]) must be in [0, 100000], got {0}")]
    FaultCycles(f64),
    /// The validity of a [`Request::SetDriveFor`] (`values[3]`) is not a duration in
    /// (0, [`MAX_DRIVE_VALIDITY_S`]] s.
    #[error("drive validity (values[3]) must be a duration > 0 s and <= {max} s (HAL time), got {0}", max = MAX_DRIVE_VALIDITY_S)]
    DriveValidity(f64),
    /// A plugin name longer than [`crate::PLUGIN_NAME_LEN`] bytes or containing NUL.
    #[error("plugin name '{0}' is too long")]
    NameTooLong(String),
}

impl Request {
    /// The wire kind ([`request_kind`]) of this request.
    pub fn kind(&self) -> u32 {
        use request_kind as k;
        match self {
            Request::ListPlugins => k::LIST_PLUGINS,
            Request::Status => k::STATUS,
            Request::StartPlugin { .. } => k::START_PLUGIN,
            Request::StopPlugin { .. } => k::STOP_PLUGIN,
            Request::SetStiffness { .. } => k::SET_STIFFNESS,
            Request::SetDamping { .. } => k::SET_DAMPING,
            Request::SetAttitudeGains { .. } => k::SET_ATTITUDE_GAINS,
            Request::SetDrive { .. } => k::SET_DRIVE,
            Request::SetDriveFor { .. } => k::SET_DRIVE_FOR,
            Request::SetReferenceOffset { .. } => k::SET_REFERENCE_OFFSET,
            Request::SetAttitudeEnabled { .. } => k::SET_ATTITUDE_ENABLED,
            Request::Reset => k::RESET,
            Request::InjectFault { .. } => k::INJECT_FAULT,
        }
    }

    /// True for the queries answered without the RT thread (list, status): they ignore
    /// `apply_at_s`.
    pub fn is_query(&self) -> bool {
        matches!(self, Request::ListPlugins | Request::Status)
    }

    /// The wire form (to be sent at once; schedule it with [`ControlRequest::at`]). Fails only
    /// for a plugin name that does not fit.
    pub fn encode(&self) -> Result<ControlRequest, RequestError> {
        let mut r = ControlRequest::new(self.kind());
        let leg_u32 = |leg: usize| u32::try_from(leg).unwrap_or(u32::MAX);
        match self {
            Request::ListPlugins | Request::Status | Request::Reset => {}
            Request::StartPlugin { name } | Request::StopPlugin { name } => {
                r.name = crate::encode_name(name)
                    .ok_or_else(|| RequestError::NameTooLong(name.clone()))?;
            }
            Request::SetStiffness { leg, stiffness: v } | Request::SetDamping { leg, zeta: v } => {
                r.leg = leg_u32(*leg);
                r.values[..6].copy_from_slice(v);
            }
            Request::SetAttitudeGains { roll, pitch } => {
                r.values[..4].copy_from_slice(&[roll.kp, roll.zeta, pitch.kp, pitch.zeta]);
            }
            Request::SetDrive { vx, vy, wz } => r.values[..3].copy_from_slice(&[*vx, *vy, *wz]),
            Request::SetDriveFor {
                vx,
                vy,
                wz,
                valid_for_s,
            } => r.values[..4].copy_from_slice(&[*vx, *vy, *wz, *valid_for_s]),
            Request::SetReferenceOffset { leg, offset, step } => {
                r.leg = leg_u32(*leg);
                r.values[..3].copy_from_slice(offset);
                r.values[3] = if *step { 1.0 } else { 0.0 };
            }
            Request::SetAttitudeEnabled { enabled } => {
                r.values[0] = if *enabled { 1.0 } else { 0.0 };
            }
            Request::InjectFault { fault, cycles } => {
                r.values[0] = *fault as u32 as f64;
                r.values[1] = *cycles as f64;
            }
        }
        Ok(r)
    }

    /// [`Request::encode`] for requests without a name (cannot fail).
    fn wire(&self) -> ControlRequest {
        match self.encode() {
            Ok(r) => r,
            // Only StartPlugin/StopPlugin carry a name; no constructor calls this for them.
            Err(_) => ControlRequest::new(self.kind()),
        }
    }
}

fn finite<const N: usize>(v: &[f64], what: &'static str) -> Result<[f64; N], RequestError> {
    let mut out = [0.0; N];
    out.copy_from_slice(&v[..N]);
    match out.iter().find(|x| !x.is_finite()) {
        Some(&value) => Err(RequestError::NotFinite { what, value }),
        None => Ok(out),
    }
}

fn flag(v: f64, err: fn(f64) -> RequestError) -> Result<bool, RequestError> {
    match v {
        0.0 => Ok(false),
        1.0 => Ok(true),
        other => Err(err(other)),
    }
}

impl TryFrom<&ControlRequest> for Request {
    type Error = RequestError;

    /// Decodes and checks a wire request: a known kind, a HAL time ≥ 0 (queries ignore it), a
    /// leg index in range, finite values, flags 0 or 1, a known fault kind and cycle count, a
    /// drive validity in (0, [`MAX_DRIVE_VALIDITY_S`]] s.
    /// Configured bounds and plugin names are the daemon's to check.
    fn try_from(req: &ControlRequest) -> Result<Self, Self::Error> {
        use request_kind as k;
        match req.kind {
            k::LIST_PLUGINS => return Ok(Request::ListPlugins),
            k::STATUS => return Ok(Request::Status),
            _ => {}
        }
        if !req.apply_at_s.is_finite() || req.apply_at_s < 0.0 {
            return Err(RequestError::ApplyAt(req.apply_at_s));
        }
        let leg = || {
            if (req.leg as usize) < crate::MAX_LEGS {
                Ok(req.leg as usize)
            } else {
                Err(RequestError::Leg(req.leg))
            }
        };
        let v = &req.values;
        Ok(match req.kind {
            k::START_PLUGIN => Request::StartPlugin {
                name: req.name().to_string(),
            },
            k::STOP_PLUGIN => Request::StopPlugin {
                name: req.name().to_string(),
            },
            k::SET_STIFFNESS => Request::SetStiffness {
                leg: leg()?,
                stiffness: finite(v, "stiffness")?,
            },
            k::SET_DAMPING => Request::SetDamping {
                leg: leg()?,
                zeta: finite(v, "damping")?,
            },
            k::SET_ATTITUDE_GAINS => {
                let g: [f64; 4] = finite(v, "attitude gains")?;
                Request::SetAttitudeGains {
                    roll: AxisGains {
                        kp: g[0],
                        zeta: g[1],
                    },
                    pitch: AxisGains {
                        kp: g[2],
                        zeta: g[3],
                    },
                }
            }
            k::SET_DRIVE => {
                let [vx, vy, wz] = finite(v, "velocity")?;
                Request::SetDrive { vx, vy, wz }
            }
            k::SET_DRIVE_FOR => {
                let [vx, vy, wz] = finite(v, "velocity")?;
                let valid_for_s = v[3];
                if !(valid_for_s > 0.0 && valid_for_s <= MAX_DRIVE_VALIDITY_S) {
                    return Err(RequestError::DriveValidity(valid_for_s));
                }
                Request::SetDriveFor {
                    vx,
                    vy,
                    wz,
                    valid_for_s,
                }
            }
            k::SET_REFERENCE_OFFSET => Request::SetReferenceOffset {
                leg: leg()?,
                offset: finite(v, "reference offset")?,
                step: flag(v[3], RequestError::StepFlag)?,
            },
            k::SET_ATTITUDE_ENABLED => Request::SetAttitudeEnabled {
                enabled: flag(v[0], RequestError::EnableFlag)?,
            },
            k::RESET => Request::Reset,
            k::INJECT_FAULT => {
                let (kind, cycles) = (v[0], v[1]);
                let fault = (kind.is_finite()
                    && kind.fract() == 0.0
                    && (0.0..=u32::MAX as f64).contains(&kind))
                .then(|| FaultKind::from_u32(kind as u32))
                .flatten()
                .ok_or(RequestError::FaultKind(kind))?;
                if !(cycles.is_finite() && (0.0..=MAX_FAULT_CYCLES).contains(&cycles)) {
                    return Err(RequestError::FaultCycles(cycles));
                }
                Request::InjectFault {
                    fault,
                    cycles: cycles as u32,
                }
            }
            other => return Err(RequestError::UnknownKind(other)),
        })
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

    fn every_request() -> Vec<Request> {
        let g = |kp, zeta| AxisGains { kp, zeta };
        vec![
            Request::ListPlugins,
            Request::Status,
            Request::StartPlugin {
                name: "impedance_control".into(),
            },
            Request::StopPlugin {
                name: "homing".into(),
            },
            Request::SetStiffness {
                leg: 3,
                stiffness: [1e4, 2e4, 500.0, 2e3, 3e3, 0.0],
            },
            Request::SetDamping {
                leg: 1,
                zeta: [0.7, 0.8, 0.9, 1.0, 1.1, 1.2],
            },
            Request::SetAttitudeGains {
                roll: g(10.0, 0.7),
                pitch: g(20.0, 0.9),
            },
            Request::SetDrive {
                vx: 0.5,
                vy: -0.1,
                wz: 0.2,
            },
            Request::SetDriveFor {
                vx: 0.3,
                vy: 0.0,
                wz: -0.2,
                valid_for_s: 0.5,
            },
            Request::SetReferenceOffset {
                leg: 0,
                offset: [0.0, -0.01, 0.1],
                step: true,
            },
            Request::SetReferenceOffset {
                leg: 2,
                offset: [0.01, 0.0, 0.0],
                step: false,
            },
            Request::SetAttitudeEnabled { enabled: true },
            Request::SetAttitudeEnabled { enabled: false },
            Request::Reset,
            Request::InjectFault {
                fault: FaultKind::SafetyTrip,
                cycles: 7,
            },
        ]
    }

    #[test]
    fn every_request_survives_the_wire() {
        for r in every_request() {
            let wire = r.encode().unwrap();
            assert_eq!(wire.kind, r.kind());
            assert_eq!(Request::try_from(&wire), Ok(r.clone()), "{r:?}");
            // scheduling keeps the meaning
            assert_eq!(Request::try_from(&wire.at(12.5)), Ok(r));
        }
    }

    #[test]
    fn positional_layout_is_what_the_kinds_document() {
        let r = ControlRequest::reference_offset(2, [0.1, 0.2, 0.3], true);
        assert_eq!(
            (r.kind, r.leg, &r.values[..4]),
            (
                request_kind::SET_REFERENCE_OFFSET,
                2,
                &[0.1, 0.2, 0.3, 1.0][..]
            )
        );
        let r = ControlRequest::inject_fault(FaultKind::RtStall, 3);
        assert_eq!(&r.values[..2], &[fault_kind::RT_STALL as f64, 3.0]);
        let r = ControlRequest::attitude_gains(
            AxisGains { kp: 1.0, zeta: 2.0 },
            AxisGains { kp: 3.0, zeta: 4.0 },
        );
        assert_eq!(&r.values[..4], &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(
            ControlRequest::start_plugin("homing").unwrap().name(),
            "homing"
        );
        let long = "x".repeat(crate::PLUGIN_NAME_LEN + 1);
        assert!(matches!(
            ControlRequest::stop_plugin(&long),
            Err(RequestError::NameTooLong(n)) if n == long
        ));
    }

    #[test]
    fn malformed_requests_are_named() {
        let mut r = ControlRequest::stiffness(0, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let e = Request::try_from(&r).unwrap_err();
        assert_eq!(
            e.to_string(),
            "stiffness: every value must be finite, got NaN"
        );
        r.leg = 4;
        assert_eq!(Request::try_from(&r), Err(RequestError::Leg(4)));
        assert_eq!(
            RequestError::Leg(4).to_string(),
            "leg must be 0..3 (legs 1..4), got 4"
        );
        let mut r = ControlRequest::reference_offset(0, [0.0; 3], false);
        r.values[3] = 0.5;
        assert_eq!(Request::try_from(&r), Err(RequestError::StepFlag(0.5)));
        let mut r = ControlRequest::attitude_enabled(true);
        r.values[0] = 2.0;
        assert_eq!(Request::try_from(&r), Err(RequestError::EnableFlag(2.0)));
        for bad in [0.0, 6.0, 1.5, -1.0, f64::NAN, 1e300] {
            let mut r = ControlRequest::inject_fault(FaultKind::NanTorque, 1);
            r.values[0] = bad;
            assert!(
                matches!(Request::try_from(&r), Err(RequestError::FaultKind(_))),
                "{bad}"
            );
        }
        for bad in [-1.0, 100_001.0, f64::NAN, f64::INFINITY] {
            let mut r = ControlRequest::inject_fault(FaultKind::NanTorque, 1);
            r.values[1] = bad;
            assert!(
                matches!(Request::try_from(&r), Err(RequestError::FaultCycles(_))),
                "{bad}"
            );
        }
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let e = Request::try_from(&ControlRequest::drive(0.1, 0.0, 0.0).at(bad)).unwrap_err();
            assert!(e.to_string().contains("apply_at_s"), "{bad}: {e}");
            // queries ignore the time
            assert_eq!(
                Request::try_from(&ControlRequest::status().at(bad)),
                Ok(Request::Status)
            );
        }
        assert_eq!(
            Request::try_from(&ControlRequest::new(99)),
            Err(RequestError::UnknownKind(99))
        );
    }

    #[test]
    fn a_drive_for_needs_a_positive_finite_bounded_validity() {
        let r = ControlRequest::drive_for(0.3, 0.0, 0.1, 0.5);
        assert_eq!(
            (r.kind, &r.values[..4]),
            (request_kind::SET_DRIVE_FOR, &[0.3, 0.0, 0.1, 0.5][..])
        );
        assert!(Request::try_from(&ControlRequest::drive_for(0.0, 0.0, 0.0, 10.0)).is_ok());
        for bad in [
            0.0,
            -0.0,
            -0.5,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            10.000001,
        ] {
            let e = Request::try_from(&ControlRequest::drive_for(0.3, 0.0, 0.0, bad)).unwrap_err();
            assert!(
                matches!(e, RequestError::DriveValidity(v) if v.to_bits() == bad.to_bits()),
                "{bad}: {e:?}"
            );
            assert!(
                e.to_string()
                    .starts_with("drive validity (values[3]) must be a duration > 0 s and <= 10 s"),
                "{e}"
            );
        }
        // the velocities are checked first, as for SET_DRIVE
        let e = Request::try_from(&ControlRequest::drive_for(f64::NAN, 0.0, 0.0, 0.5)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "velocity: every value must be finite, got NaN"
        );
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
