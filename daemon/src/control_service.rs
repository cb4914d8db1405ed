//! The control service (non-RT): answers `chironctl` and other clients over iceoryx2
//! request-response. Every request is validated here — finite, within bounds, positive where
//! it must be — and refused with a reason; accepted ones go to the RT thread through a
//! lock-free queue and are answered with the RT thread's acknowledgement. The server never
//! blocks on the RT thread: a request waits, with its iceoryx2 active request, in a list until
//! its acknowledgement comes (at once for immediate requests, at its HAL time for scheduled
//! ones), so queries and other clients are answered meanwhile.

use crate::plugin::{PluginRequest, PluginState};
use crate::rt_loop::{ControlItem, RtAck, RtCommand};
use crate::shared::Shared;
use crate::stats::TimingHistograms;
use chiron_ipc_types::control::{ControlRequest, ControlResponse, Request};
use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{HalMode, HoldCause, LoopState, ServiceNames};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::server::Server;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Bounds every request is checked against.
#[derive(Debug, Clone, Copy)]
pub struct RequestBounds {
    /// Largest translational stiffness, N/m.
    pub max_linear_stiffness: f64,
    /// Largest rotational stiffness, N·m/rad.
    pub max_angular_stiffness: f64,
    /// Largest damping ratio.
    pub max_damping_ratio: f64,
    /// Largest attitude K_p, 1/s².
    pub max_attitude_kp: f64,
    /// Largest |vx|, |vy|, m/s.
    pub max_speed: f64,
    /// Largest |ωz|, rad/s.
    pub max_yaw_rate: f64,
    /// Largest reference offset per axis, m.
    pub max_offset: f64,
}

impl Default for RequestBounds {
    fn default() -> Self {
        RequestBounds {
            max_linear_stiffness: 1.0e5,
            max_angular_stiffness: 1.0e4,
            max_damping_ratio: 5.0,
            max_attitude_kp: 100.0,
            max_speed: 2.0,
            max_yaw_rate: 2.0,
            max_offset: 0.3,
        }
    }
}

/// Checks a request and turns it into an RT command; the error is the refusal's reason. The
/// wire request is decoded by the typed protocol (`Request::try_from`, which checks kind,
/// finiteness, leg, flags and HAL time); this adds the configured bounds and plugin names.
pub fn validate(
    req: &ControlRequest,
    plugins: &[(String, String)],
    b: &RequestBounds,
) -> Result<RtCommand, String> {
    check(
        Request::try_from(req).map_err(|e| e.to_string())?,
        plugins,
        b,
    )
}

/// The daemon's part of [`validate`]: configured bounds and plugin names of a decoded request.
fn check(
    request: Request,
    plugins: &[(String, String)],
    b: &RequestBounds,
) -> Result<RtCommand, String> {
    let plugin_index = |name: &str| {
        plugins.iter().position(|(n, _)| n == name).ok_or_else(|| {
            let known: Vec<&str> = plugins.iter().map(|(n, _)| n.as_str()).collect();
            format!("unknown plugin '{name}' (configured: {})", known.join(", "))
        })
    };
    match request {
        Request::StartPlugin { name } => Ok(RtCommand::Start(plugin_index(&name)?)),
        Request::StopPlugin { name } => Ok(RtCommand::Stop(plugin_index(&name)?)),
        Request::SetStiffness { leg, stiffness } => {
            for (i, &x) in stiffness.iter().enumerate() {
                let max = if i < 3 {
                    b.max_linear_stiffness
                } else {
                    b.max_angular_stiffness
                };
                if !(0.0..=max).contains(&x) {
                    let unit = if i < 3 { "N/m" } else { "N·m/rad" };
                    return Err(format!(
                        "stiffness[{i}] = {x} {unit} is outside [0, {max}] (K must be positive semi-definite and bounded)"
                    ));
                }
            }
            Ok(RtCommand::Plugin(PluginRequest::SetStiffness {
                leg,
                values: stiffness,
            }))
        }
        Request::SetDamping { leg, zeta } => {
            if let Some((i, x)) = zeta
                .iter()
                .enumerate()
                .find(|(_, x)| !(**x > 0.0 && **x <= b.max_damping_ratio))
            {
                return Err(format!(
                    "damping ratio[{i}] = {x} is outside (0, {}]",
                    b.max_damping_ratio
                ));
            }
            Ok(RtCommand::Plugin(PluginRequest::SetDamping {
                leg,
                values: zeta,
            }))
        }
        Request::SetAttitudeGains { roll, pitch } => {
            for (name, g) in [("roll", roll), ("pitch", pitch)] {
                if !(0.0..=b.max_attitude_kp).contains(&g.kp) {
                    return Err(format!(
                        "{name} K_p = {} is outside [0, {}]",
                        g.kp, b.max_attitude_kp
                    ));
                }
                if !(0.0..=b.max_damping_ratio).contains(&g.zeta) {
                    return Err(format!(
                        "{name} ζ = {} is outside [0, {}]",
                        g.zeta, b.max_damping_ratio
                    ));
                }
            }
            Ok(RtCommand::Plugin(PluginRequest::SetAttitudeGains {
                values: [roll.kp, roll.zeta, pitch.kp, pitch.zeta],
            }))
        }
        Request::SetDrive { vx, vy, wz } => {
            check_drive(vx, vy, wz, b)?;
            Ok(RtCommand::Plugin(PluginRequest::SetDrive {
                values: [vx, vy, wz],
            }))
        }
        Request::SetDriveFor {
            vx,
            vy,
            wz,
            valid_for_s,
        } => {
            check_drive(vx, vy, wz, b)?;
            Ok(RtCommand::DriveFor {
                values: [vx, vy, wz],
                valid_for_s,
            })
        }
        Request::SetReferenceOffset { leg, offset, step } => {
            if offset.iter().any(|x| x.abs() > b.max_offset) {
                return Err(format!(
                    "reference offsets must be within ±{} m",
                    b.max_offset
                ));
            }
            Ok(RtCommand::Plugin(PluginRequest::SetReferenceOffset {
                leg,
                values: offset,
                step,
            }))
        }
        Request::Reset => Ok(RtCommand::Reset),
        Request::InjectFault { fault, cycles } => Ok(RtCommand::InjectFault {
            kind: fault as u32,
            cycles,
        }),
        Request::SetAttitudeEnabled { enabled } => Ok(RtCommand::Plugin(
            PluginRequest::SetAttitudeEnabled(enabled),
        )),
        // Queries are answered by the server itself (`take`), never sent to the RT thread.
        Request::ListPlugins | Request::Status => {
            Err("a query is answered at once, not applied".to_string())
        }
    }
}

/// The configured speed bounds of a drive command (vx, vy m/s, ωz rad/s).
fn check_drive(vx: f64, vy: f64, wz: f64, b: &RequestBounds) -> Result<(), String> {
    if vx.abs() > b.max_speed || vy.abs() > b.max_speed {
        return Err(format!("|vx|, |vy| must be <= {} m/s", b.max_speed));
    }
    if wz.abs() > b.max_yaw_rate {
        return Err(format!("|wz| must be <= {} rad/s", b.max_yaw_rate));
    }
    Ok(())
}

/// How long an immediate request may wait for the RT thread's acknowledgement.
const ACK_TIMEOUT: Duration = Duration::from_millis(500);

type ControlActiveRequest = ActiveRequest<Ipc, ControlRequest, (), ControlResponse, ()>;

/// A request handed to the RT thread, waiting for its acknowledgement.
struct InFlight {
    id: u64,
    request: ControlActiveRequest,
    /// Refused as unanswered after this (immediate requests only: a scheduled one waits for its
    /// HAL time, however long the HAL takes to get there).
    deadline: Option<Instant>,
}

/// The control service of one daemon.
pub struct ControlServer {
    server: Server<Ipc, ControlRequest, (), ControlResponse, ()>,
    plugins: Vec<(String, String)>,
    bounds: RequestBounds,
    commands: rtrb::Producer<ControlItem>,
    acks: rtrb::Consumer<RtAck>,
    in_flight: Vec<InFlight>,
    next_id: u64,
    /// Every applied request, with the state it applied at (for replay).
    applied: iceoryx2::port::publisher::Publisher<Ipc, chiron_ipc_types::AppliedRequest, ()>,
    _node: iceoryx2::node::Node<Ipc>,
}

impl ControlServer {
    /// Opens the service. `plugins` are (name, type) in configuration order.
    pub fn open(
        names: &ServiceNames,
        plugins: Vec<(String, String)>,
        commands: rtrb::Producer<ControlItem>,
        acks: rtrb::Consumer<RtAck>,
    ) -> anyhow::Result<Self> {
        let node = service::create_node("chirond-control")?;
        let server = service::control(&node, names)?
            .server_builder()
            .create()
            .map_err(|e| {
                anyhow::anyhow!(
                    "cannot serve '{}': {e:?} (is another chirond serving it?)",
                    names.control
                )
            })?;
        let applied = service::applied_requests(&node, names)?
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(iceoryx2::prelude::BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| anyhow::anyhow!("cannot publish '{}': {e:?}", names.applied_requests))?;
        Ok(ControlServer {
            server,
            plugins,
            bounds: RequestBounds::default(),
            commands,
            acks,
            in_flight: Vec::new(),
            next_id: 1,
            applied,
            _node: node,
        })
    }

    /// Takes new requests (queries are answered at once, the others go to the RT thread) and
    /// answers those the RT thread has acknowledged. Called from the non-RT loop.
    pub fn poll(&mut self, shared: &Shared, hist: &TimingHistograms) {
        while let Ok(Some(active)) = self.server.receive() {
            let req = *active.payload();
            match self.take(&req, shared, hist) {
                Taken::Answer(resp) => {
                    let _ = active.send_copy(*resp);
                }
                Taken::Sent(id) => self.in_flight.push(InFlight {
                    id,
                    request: active,
                    deadline: (req.apply_at_s <= 0.0).then(|| Instant::now() + ACK_TIMEOUT),
                }),
            }
        }
        while let Ok(ack) = self.acks.pop() {
            if let Some(i) = self.in_flight.iter().position(|f| f.id == ack.id) {
                let f = self.in_flight.swap_remove(i);
                let mut resp = match ack.result {
                    Ok(()) => ControlResponse::new(true, "ok"),
                    Err(reason) => ControlResponse::new(false, reason),
                };
                resp.applied_at_s = ack.applied_at_s;
                if ack.result.is_ok() {
                    let _ = self.applied.send_copy(chiron_ipc_types::AppliedRequest {
                        state_sequence: ack.state_sequence,
                        hal_epoch: ack.hal_epoch,
                        applied_at_s: ack.applied_at_s,
                        in_cycle: ack.in_cycle as u32,
                        reserved: 0,
                        request: *f.request.payload(),
                    });
                }
                let _ = f.request.send_copy(resp);
            }
        }
        let now = Instant::now();
        let mut i = 0;
        while i < self.in_flight.len() {
            if self.in_flight[i].deadline.is_some_and(|d| now > d) {
                let f = self.in_flight.swap_remove(i);
                let _ = f.request.send_copy(ControlResponse::new(
                    false,
                    "the RT thread did not acknowledge within 500 ms",
                ));
            } else {
                i += 1;
            }
        }
    }

    /// Requests waiting for the RT thread (scheduled or not yet acknowledged).
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    fn take(&mut self, req: &ControlRequest, shared: &Shared, hist: &TimingHistograms) -> Taken {
        let request = match Request::try_from(req) {
            Ok(Request::ListPlugins) => return Taken::answer(true, &self.plugins_json(shared)),
            Ok(Request::Status) => {
                return Taken::answer(
                    true,
                    &status_json(
                        shared,
                        hist,
                        &self.plugins_json(shared),
                        self.in_flight.len(),
                    ),
                );
            }
            Ok(r) => r,
            Err(e) => return Taken::answer(false, &e.to_string()),
        };
        match check(request, &self.plugins, &self.bounds) {
            Err(reason) => Taken::answer(false, &reason),
            Ok(cmd) => {
                let id = self.next_id;
                self.next_id += 1;
                let item = ControlItem {
                    id,
                    cmd,
                    apply_at_s: req.apply_at_s,
                };
                match self.commands.push(item) {
                    Ok(()) => Taken::Sent(id),
                    Err(_) => Taken::answer(false, "the RT thread's request queue is full"),
                }
            }
        }
    }

    fn plugins_json(&self, shared: &Shared) -> String {
        let list: Vec<serde_json::Value> = self
            .plugins
            .iter()
            .enumerate()
            .map(|(i, (name, kind))| {
                let st = PluginState::from_u32(shared.plugin_states[i].load(Ordering::Relaxed));
                serde_json::json!({"name": name, "type": kind, "state": st.as_str()})
            })
            .collect();
        serde_json::Value::Array(list).to_string()
    }
}

/// What [`ControlServer::poll`] did with a request.
enum Taken {
    /// Answered here (a query, or refused).
    Answer(Box<ControlResponse>),
    /// Handed to the RT thread under this id.
    Sent(u64),
}

impl Taken {
    fn answer(ok: bool, text: &str) -> Taken {
        Taken::Answer(Box::new(ControlResponse::new(ok, text)))
    }
}

/// The daemon's status as JSON (what `chironctl status --json` prints); `pending` requests
/// wait for their HAL time or acknowledgement.
pub fn status_json(
    shared: &Shared,
    hist: &TimingHistograms,
    plugins_json: &str,
    pending: usize,
) -> String {
    let [w, c, s] = hist.summary();
    let plugins: serde_json::Value = serde_json::from_str(plugins_json).unwrap_or_default();
    let cause = HoldCause::from_u32(shared.hold_cause.load(Ordering::Relaxed));
    let joint = shared.hold_joint.load(Ordering::Relaxed);
    let loop_state = shared.loop_state();
    // what commands the joints: the plugins, or the daemon hold (with its cause)
    let state = match (loop_state, cause) {
        (LoopState::Running, HoldCause::None) => "running",
        (LoopState::Running, HoldCause::Idle) => "idle",
        (LoopState::Hold, _) => "hold",
        (other, _) => other.as_str(),
    };
    serde_json::json!({
        "state": state,
        "cause": cause.as_str(),
        "cause_joint": (joint != u32::MAX).then_some(joint),
        "hold_since_s": f64::from_bits(shared.hold_since_s.load(Ordering::Relaxed)),
        "hold_entries": shared.hold_entries.load(Ordering::Relaxed),
        "pending_requests": pending,
        "hal_epoch": format!("{:016x}", shared.hal_epoch.load(Ordering::Relaxed)),
        "hal_mode": HalMode::from_u32(shared.hal_mode.load(Ordering::Relaxed)).as_str(),
        "loop_state": loop_state.as_str(),
        "cycles": shared.cycles.load(Ordering::Relaxed),
        "deadline_misses": shared.deadline_misses.load(Ordering::Relaxed),
        "skipped_states": shared.skipped_states.load(Ordering::Relaxed),
        "rejected_states": shared.rejected_states.load(Ordering::Relaxed),
        "hal_lost_events": shared.hal_lost_events.load(Ordering::Relaxed),
        "safety_trips": shared.safety_trips.load(Ordering::Relaxed),
        "drive_expiries": shared.drive_expiries.load(Ordering::Relaxed),
        "plugins": plugins,
        "hal": hal_report_json(&shared.hal_report),
        "timing_us": {
            "wake": {"p50": w.p50, "p99": w.p99, "max": w.max},
            "compute": {"p50": c.p50, "p99": c.p99, "max": c.max},
            "state_to_command": {"p50": s.p50, "p99": s.p99, "max": s.max},
        },
    })
    .to_string()
}

/// The HAL's side of the status (its last status message), `null` before the first one.
fn hal_report_json(r: &crate::shared::HalReport) -> serde_json::Value {
    use chiron_ipc_types::HalCause;
    if r.messages.load(Ordering::Relaxed) == 0 {
        return serde_json::Value::Null;
    }
    let cause =
        |a: &std::sync::atomic::AtomicU32| HalCause::from_u32(a.load(Ordering::Relaxed)).as_str();
    serde_json::json!({
        "hal_epoch": format!("{:016x}", r.hal_epoch.load(Ordering::Relaxed)),
        "mode": HalMode::from_u32(r.mode.load(Ordering::Relaxed)).as_str(),
        "cause": cause(&r.cause),
        "last_cause": cause(&r.last_cause),
        "cycles": r.cycles.load(Ordering::Relaxed),
        "missed_commands": r.missed_commands.load(Ordering::Relaxed),
        "safe_mode_entries": r.safe_mode_entries.load(Ordering::Relaxed),
        "damp_entries": r.damp_entries.load(Ordering::Relaxed),
        "overruns": r.overruns.load(Ordering::Relaxed),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::control::request_kind as k;

    fn plugins() -> Vec<(String, String)> {
        vec![
            ("homing".into(), "homing".into()),
            ("impedance_control".into(), "impedance_control".into()),
        ]
    }

    fn req(kind: u32, leg: u32, values: &[f64]) -> ControlRequest {
        let mut r = ControlRequest::new(kind);
        r.leg = leg;
        r.values[..values.len()].copy_from_slice(values);
        r
    }

    #[test]
    fn the_status_carries_the_hals_own_counters_once_it_has_reported() {
        let shared = Shared::default();
        let hist = crate::stats::TimingHistograms::new();
        let v: serde_json::Value =
            serde_json::from_str(&status_json(&shared, &hist, "[]", 0)).unwrap();
        assert!(v["hal"].is_null(), "no HAL status yet: {v}");
        use chiron_ipc_types::Zeroed;
        let mut hal = chiron_ipc_types::HalStatus::zeroed();
        hal.mode = HalMode::Safe as u32;
        hal.cause = chiron_ipc_types::HalCause::DaemonSilent as u32;
        hal.last_cause = chiron_ipc_types::HalCause::DaemonSilent as u32;
        hal.safe_mode_entries = 3;
        hal.missed_commands = 17;
        hal.overruns = 2;
        shared.hal_report.store(&hal);
        let v: serde_json::Value =
            serde_json::from_str(&status_json(&shared, &hist, "[]", 0)).unwrap();
        assert_eq!(v["hal"]["mode"], HalMode::Safe.as_str());
        assert_eq!(
            v["hal"]["last_cause"],
            chiron_ipc_types::HalCause::DaemonSilent.as_str()
        );
        assert_eq!(v["hal"]["safe_mode_entries"], 3);
        assert_eq!(v["hal"]["missed_commands"], 17);
        assert_eq!(v["hal"]["overruns"], 2);
    }

    #[test]
    fn valid_requests_become_rt_commands() {
        let b = RequestBounds::default();
        let r = ControlRequest::start_plugin("impedance_control").unwrap();
        assert_eq!(validate(&r, &plugins(), &b), Ok(RtCommand::Start(1)));
        let s = validate(
            &ControlRequest::stiffness(0, [1e4, 1e4, 500.0, 2e3, 2e3, 0.0]),
            &plugins(),
            &b,
        )
        .unwrap();
        assert!(matches!(
            s,
            RtCommand::Plugin(PluginRequest::SetStiffness { leg: 0, .. })
        ));
        assert!(validate(&ControlRequest::drive(0.5, 0.0, 0.1), &plugins(), &b).is_ok());
    }

    #[test]
    fn invalid_requests_are_refused_with_a_reason() {
        let b = RequestBounds::default();
        let e = validate(
            &req(k::SET_STIFFNESS, 0, &[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert!(e.contains("finite"), "{e}");
        let e = validate(
            &req(k::SET_STIFFNESS, 0, &[-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert!(e.contains("stiffness[0]"), "{e}");
        let e = validate(&req(k::SET_STIFFNESS, 7, &[0.0; 6]), &plugins(), &b).unwrap_err();
        assert!(e.contains("leg"), "{e}");
        let e = validate(
            &req(k::SET_DAMPING, 1, &[0.7, 0.7, 0.0, 0.7, 0.7, 0.7]),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert!(e.contains("damping ratio[2]"), "{e}");
        let e = validate(&req(k::SET_DRIVE, 0, &[5.0, 0.0, 0.0]), &plugins(), &b).unwrap_err();
        assert!(e.contains("m/s"), "{e}");
        let e = validate(
            &req(k::SET_REFERENCE_OFFSET, 0, &[0.0, 0.0, 1.0]),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert!(e.contains("±0.3"), "{e}");
        assert_eq!(
            validate(
                &req(k::SET_REFERENCE_OFFSET, 0, &[0.0, 0.0, 0.1, 1.0]),
                &plugins(),
                &b
            ),
            Ok(RtCommand::Plugin(PluginRequest::SetReferenceOffset {
                leg: 0,
                values: [0.0, 0.0, 0.1],
                step: true
            }))
        );
        let e = validate(
            &req(k::SET_REFERENCE_OFFSET, 0, &[0.0, 0.0, 0.1, 0.5]),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert!(e.contains("values[3]"), "{e}");
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let e = validate(
                &req(k::SET_DRIVE, 0, &[0.1, 0.0, 0.0]).at(bad),
                &plugins(),
                &b,
            )
            .unwrap_err();
            assert!(e.contains("apply_at_s"), "{bad}: {e}");
        }
        let r = ControlRequest::stop_plugin("warp").unwrap();
        let e = validate(&r, &plugins(), &b).unwrap_err();
        assert!(
            e.contains("unknown plugin 'warp'") && e.contains("homing"),
            "{e}"
        );
        assert!(
            validate(&ControlRequest::new(99), &plugins(), &b)
                .unwrap_err()
                .contains("unknown request")
        );
        assert_eq!(
            validate(&ControlRequest::reset(), &plugins(), &b),
            Ok(RtCommand::Reset)
        );
        assert_eq!(
            validate(&req(k::INJECT_FAULT, 0, &[1.0, 10.0]), &plugins(), &b),
            Ok(RtCommand::InjectFault {
                kind: 1,
                cycles: 10
            })
        );
        for bad in [
            [0.0, 1.0],
            [6.0, 1.0],
            [1.5, 1.0],
            [1.0, -1.0],
            [1.0, f64::NAN],
        ] {
            assert!(
                validate(&req(k::INJECT_FAULT, 0, &bad), &plugins(), &b).is_err(),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn an_expiring_drive_is_checked_like_a_drive_and_needs_a_validity() {
        let b = RequestBounds::default();
        assert_eq!(
            validate(
                &ControlRequest::drive_for(0.5, 0.0, 0.1, 0.5),
                &plugins(),
                &b
            ),
            Ok(RtCommand::DriveFor {
                values: [0.5, 0.0, 0.1],
                valid_for_s: 0.5
            })
        );
        let e = validate(
            &ControlRequest::drive_for(5.0, 0.0, 0.0, 0.5),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert_eq!(e, "|vx|, |vy| must be <= 2 m/s");
        let e = validate(
            &ControlRequest::drive_for(0.0, 0.0, 3.0, 0.5),
            &plugins(),
            &b,
        )
        .unwrap_err();
        assert_eq!(e, "|wz| must be <= 2 rad/s");
        for bad in [0.0, -0.1, f64::NAN, f64::INFINITY, 11.0] {
            let e = validate(
                &ControlRequest::drive_for(0.1, 0.0, 0.0, bad),
                &plugins(),
                &b,
            )
            .unwrap_err();
            assert!(e.starts_with("drive validity (values[3])"), "{bad}: {e}");
        }
    }
}
