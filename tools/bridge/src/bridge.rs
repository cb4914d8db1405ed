//! The bridge loop: reads Chiron's iceoryx2 services, publishes decimated ROS 2 messages on
//! zenoh, and turns remote commands (Twist on `cmd_vel`, JSON queryables) into the daemon's
//! control requests, gated, bounded in magnitude and rate, with a deadman.
//!
//! The deadman holds even when the bridge cannot act: a non-zero drive goes to the daemon as an
//! **expiring** drive request (`SET_DRIVE_FOR`), valid for what is left of the deadman time
//! after the Twist it comes from and refreshed by every newer Twist, so the daemon itself
//! brings the robot to rest (through its acceleration ramp) when the Twists stop — also when
//! this bridge is killed (SIGKILL), stopped (SIGSTOP) or cut off from the daemon. The validity
//! runs on the daemon's HAL time: on a simulator slower than real time it lasts longer in wall
//! time (while the bridge runs, its own deadman sends the 0 on wall time).
//!
//! Everything iceoryx2 happens on the one thread that runs [`Bridge::run`]; zenoh callbacks only
//! store the newest Twist or queue a query. The bridge is a separate non-RT process: a slow,
//! stalled or killed bridge costs the daemon nothing but missing requests.

use crate::config::BridgeConfig;
use crate::msgs::{self, DiagnosticStatus, level};
use crate::ros::{self, EntityKind, Graph};
use chiron_ipc_types::control::{ControlRequest, ControlResponse};
use chiron_ipc_types::service::{self, Ipc};
use chiron_ipc_types::{
    DaemonStatus, HalCause, HalMode, HalStatus, HoldCause, JointList, LoopState, MAX_LEGS,
    RobotState, ServiceNames, Telemetry, decode_name,
};
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

type Pending = PendingResponse<Ipc, ControlRequest, (), ControlResponse, ()>;

/// Counters the bridge prints as one JSON line (`"event":"bridge_exit"`) when it stops.
#[derive(Debug, Default, Clone, Copy)]
pub struct Counters {
    /// Messages published per topic kind: joint states, IMU, contact wrenches, diagnostics.
    pub published: [u64; 4],
    /// Twist samples received on `cmd_vel` (valid ones).
    pub twists_received: u64,
    /// Twist samples dropped: not decodable or not finite.
    pub twists_invalid: u64,
    /// Control requests sent to the daemon (drive and queryables).
    pub requests_sent: u64,
    /// Of those, drive requests.
    pub drive_requests: u64,
    /// Drive requests the daemon refused.
    pub drive_refused: u64,
    /// Times the deadman brought the drive command to 0.
    pub deadman_stops: u64,
    /// Of the drive requests, expiring ones that repeated the drive last sent for a newer
    /// Twist (refreshes of the daemon-side deadman).
    pub drive_refreshes: u64,
    /// Queries answered.
    pub queries_answered: u64,
    /// Requests that got no answer within the timeout.
    pub request_timeouts: u64,
}

/// The newest Twist, shared with the zenoh callback.
#[derive(Debug, Default)]
struct Inbox {
    latest: Option<(msgs::Twist, Instant)>,
    received: u64,
    invalid: u64,
}

/// A drive command the daemon understands: vx, vy (m/s), ωz (rad/s), base frame.
type Drive = [f64; 3];

/// Shortest validity of an expiring drive request (s): a Twist whose deadman has (almost) run
/// out when its request goes still gets a validity the daemon accepts (> 0).
const MIN_DRIVE_VALIDITY_S: f64 = 1e-3;

/// The drive request for `wanted`: 0 as a plain drive request (nothing to expire), any other
/// drive as an expiring one valid for `deadman_left` (the deadman's remainder after the Twist
/// it comes from; at least [`MIN_DRIVE_VALIDITY_S`]).
fn drive_request(wanted: Drive, deadman_left: Duration) -> ControlRequest {
    if wanted == [0.0; 3] {
        ControlRequest::drive(0.0, 0.0, 0.0)
    } else {
        let valid_for_s = deadman_left.as_secs_f64().max(MIN_DRIVE_VALIDITY_S);
        ControlRequest::drive_for(wanted[0], wanted[1], wanted[2], valid_for_s)
    }
}

/// What a queryable asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum QueryKind {
    StartPlugin,
    StopPlugin,
    SetStiffness,
    SetAttitude,
}

/// The queryables: key suffix (under the node's namespace) and kind.
const QUERYABLES: [(&str, QueryKind); 4] = [
    ("chiron/start_plugin", QueryKind::StartPlugin),
    ("chiron/stop_plugin", QueryKind::StopPlugin),
    ("chiron/set_stiffness", QueryKind::SetStiffness),
    ("chiron/set_attitude", QueryKind::SetAttitude),
];

/// The JSON a query answers with.
fn answer(ok: bool, text: &str) -> String {
    if ok {
        serde_json::json!({"ok": true, "text": text}).to_string()
    } else {
        serde_json::json!({"ok": false, "reason": text}).to_string()
    }
}

/// Builds the control request of a query, validated as `chironctl` validates its arguments
/// (leg 1..4, plugin name length); the values themselves are validated by the daemon, whose
/// reason the query gets back.
fn query_request(kind: QueryKind, body: &[u8]) -> Result<ControlRequest, String> {
    let v: serde_json::Value = serde_json::from_slice(body)
        .map_err(|e| format!("bad request: the payload is not JSON ({e})"))?;
    let req = match kind {
        QueryKind::StartPlugin | QueryKind::StopPlugin => {
            let name = v["name"]
                .as_str()
                .ok_or("bad request: expected {\"name\": \"<plugin>\"}")?;
            if kind == QueryKind::StartPlugin {
                ControlRequest::start_plugin(name)
            } else {
                ControlRequest::stop_plugin(name)
            }
            .map_err(|e| format!("plugin '{name}': {e}"))?
        }
        QueryKind::SetStiffness => {
            let leg = v["leg"].as_u64().ok_or(
                "bad request: expected {\"leg\": 1..4, \"stiffness\": [x, y, z, roll, pitch, yaw]}",
            )?;
            if !(1..=MAX_LEGS as u64).contains(&leg) {
                return Err(format!("leg must be 1..{MAX_LEGS}, got {leg}"));
            }
            let s = v["stiffness"].as_array().filter(|a| a.len() == 6).ok_or(
                "bad request: stiffness must be 6 numbers: x y z (N/m) roll pitch yaw (N·m/rad)",
            )?;
            let mut stiffness = [0.0; 6];
            for (i, x) in s.iter().enumerate() {
                // JSON has no NaN; a non-number is refused here, a bad number by the daemon.
                stiffness[i] = x
                    .as_f64()
                    .ok_or_else(|| format!("bad request: stiffness[{i}] is not a number"))?;
            }
            ControlRequest::stiffness(leg as usize - 1, stiffness)
        }
        QueryKind::SetAttitude => {
            let on = v["enabled"]
                .as_bool()
                .ok_or("bad request: expected {\"enabled\": true|false}")?;
            ControlRequest::attitude_enabled(on)
        }
    };
    Ok(req)
}

/// Clamps a Twist to the configured bounds and maps it to the daemon's drive command (the
/// planar part: linear x, y and angular z). `None` if any used component is not finite.
fn drive_of(t: &msgs::Twist, max_lin: f64, max_ang: f64) -> Option<Drive> {
    let d = [t.linear[0], t.linear[1], t.angular[2]];
    if !d.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some([
        d[0].clamp(-max_lin, max_lin),
        d[1].clamp(-max_lin, max_lin),
        d[2].clamp(-max_ang, max_ang),
    ])
}

/// One zenoh publisher with its rmw_zenoh sequence number and GID.
struct RosPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    gid: [u8; 16],
    seq: i64,
}

impl RosPublisher {
    fn put(&mut self, payload: Vec<u8>) {
        self.seq += 1;
        let att = ros::attachment(self.seq, ros::unix_now_ns() as i64, &self.gid);
        if let Err(e) = self.publisher.put(payload).attachment(att.to_vec()).wait() {
            eprintln!(
                "chiron-bridge: publish on {}: {e}",
                self.publisher.key_expr()
            );
        }
    }
}

/// A decimator: lets one sample through every `1/rate` seconds.
struct Every {
    period: Option<Duration>,
    next: Instant,
}

impl Every {
    fn new(rate_hz: f64) -> Self {
        Every {
            period: (rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / rate_hz)),
            next: Instant::now(),
        }
    }

    fn due(&mut self, now: Instant) -> bool {
        let Some(p) = self.period else { return false };
        if now < self.next {
            return false;
        }
        // Keep the phase (no drift) unless we fell more than a period behind.
        self.next += p;
        if self.next < now {
            self.next = now + p;
        }
        true
    }
}

/// The running bridge.
pub struct Bridge {
    cfg: BridgeConfig,
    names: ServiceNames,
    /// The zenoh session (kept open while the bridge runs).
    session: zenoh::Session,
    graph: Graph,
}

impl Bridge {
    /// Opens the zenoh session for `cfg`; the daemon's services are opened by [`Bridge::run`].
    pub fn open(cfg: BridgeConfig, service_prefix: &str) -> anyhow::Result<Self> {
        let mut zc = zenoh::Config::default();
        let set = |zc: &mut zenoh::Config, key: &str, val: String| {
            zc.insert_json5(key, &val)
                .map_err(|e| anyhow::anyhow!("zenoh config {key}={val}: {e}"))
        };
        set(&mut zc, "mode", format!("\"{}\"", cfg.zenoh.mode))?;
        set(
            &mut zc,
            "connect/endpoints",
            serde_json::to_string(&cfg.zenoh.connect)?,
        )?;
        set(
            &mut zc,
            "listen/endpoints",
            serde_json::to_string(&cfg.zenoh.listen)?,
        )?;
        // rmw_zenoh's session defaults: no multicast scouting (a router is the meeting point).
        set(&mut zc, "scouting/multicast/enabled", "false".into())?;
        let session = zenoh::open(zc)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))?;
        let graph = Graph {
            domain_id: cfg.ros.domain_id,
            namespace: ros::clean_name(&cfg.ros.namespace).unwrap_or_default(),
            node_name: cfg.ros.node_name.clone(),
            zid: session.zid().to_string(),
            node_id: 0,
        };
        Ok(Bridge {
            cfg,
            names: ServiceNames::new(service_prefix),
            session,
            graph,
        })
    }

    fn publisher(
        &self,
        entity_id: u32,
        topic: &str,
        ty: &msgs::RosType,
    ) -> anyhow::Result<RosPublisher> {
        let key = self.graph.data_key(topic, ty);
        let token_key = self.graph.endpoint_token(
            EntityKind::Publisher,
            entity_id,
            topic,
            ty,
            &ros::qos_reliable_volatile(10),
        );
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare publisher {key}: {e}"))?;
        let token = self
            .session
            .liveliness()
            .declare_token(token_key.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare token {token_key}: {e}"))?;
        Ok(RosPublisher {
            publisher,
            _token: token,
            gid: ros::gid(&token_key),
            seq: 0,
        })
    }

    /// Runs until `stop` is set; returns the counters.
    pub fn run(self, stop: Arc<AtomicBool>) -> anyhow::Result<Counters> {
        let cfg = self.cfg.clone();
        let node = service::create_node("chiron-bridge")?;
        let names = &self.names;
        let state_sub = service::subscribe(&service::state(&node, names)?, "state")?;
        let joints_sub = service::subscribe(&service::joints(&node, names)?, "joints")?;
        let telem_sub = service::subscribe(&service::telemetry(&node, names)?, "telemetry")?;
        let dstat_sub =
            service::subscribe(&service::daemon_status(&node, names)?, "daemon status")?;
        let hstat_sub = service::subscribe(&service::hal_status(&node, names)?, "HAL status")?;
        let client: Client<Ipc, ControlRequest, (), ControlResponse, ()> =
            service::control(&node, &self.names)?
                .client_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("control client: {e:?}"))?;

        // The node token and the publishers (entity ids 1.. in declaration order).
        let _node_token = self
            .session
            .liveliness()
            .declare_token(self.graph.node_token())
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare the node token: {e}"))?;
        let t = &cfg.topics;
        let mut entity = 0u32;
        let mut next_id = || {
            entity += 1;
            entity
        };
        let mut pub_js = (t.joint_states.rate_hz > 0.0)
            .then(|| self.publisher(next_id(), &t.joint_states.name, &msgs::JOINT_STATE))
            .transpose()?;
        let mut pub_imu = (t.imu.rate_hz > 0.0)
            .then(|| self.publisher(next_id(), &t.imu.name, &msgs::IMU))
            .transpose()?;
        let mut pub_contact = Vec::new();
        if t.contact_force.rate_hz > 0.0 {
            for leg in 1..=MAX_LEGS {
                let topic = format!("{}/leg{leg}", t.contact_force.name);
                pub_contact.push(self.publisher(next_id(), &topic, &msgs::WRENCH_STAMPED)?);
            }
        }
        let mut pub_diag = (t.diagnostics.rate_hz > 0.0)
            .then(|| self.publisher(next_id(), &t.diagnostics.name, &msgs::DIAGNOSTIC_ARRAY))
            .transpose()?;

        // Remote commands.
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        let (query_tx, query_rx) = mpsc::sync_channel::<(QueryKind, zenoh::query::Query)>(64);
        let mut _cmd_sub = None;
        let mut _cmd_token = None;
        if cfg.commands.enabled {
            let key = self
                .graph
                .data_key(&cfg.commands.cmd_vel_topic, &msgs::TWIST);
            let ib = Arc::clone(&inbox);
            _cmd_sub = Some(
                self.session
                    .declare_subscriber(key.clone())
                    .callback(move |sample| {
                        let bytes = sample.payload().to_bytes();
                        let mut ib = ib.lock().unwrap_or_else(|e| e.into_inner());
                        match msgs::decode_twist(&bytes) {
                            Ok(t) if t.linear.iter().chain(&t.angular).all(|v| v.is_finite()) => {
                                ib.latest = Some((t, Instant::now()));
                                ib.received += 1;
                            }
                            _ => ib.invalid += 1,
                        }
                    })
                    .wait()
                    .map_err(|e| anyhow::anyhow!("cannot subscribe {key}: {e}"))?,
            );
            let token_key = self.graph.endpoint_token(
                EntityKind::Subscription,
                next_id(),
                &cfg.commands.cmd_vel_topic,
                &msgs::TWIST,
                &ros::qos_reliable_volatile(10),
            );
            _cmd_token = Some(
                self.session
                    .liveliness()
                    .declare_token(token_key)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("cannot declare the cmd_vel token: {e}"))?,
            );
        }
        let mut _queryables = Vec::new();
        for (suffix, kind) in QUERYABLES {
            let key = format!("{}/{}", self.graph.domain_id, &self.graph.fqn(suffix)[1..]);
            let tx = query_tx.clone();
            _queryables.push(
                self.session
                    .declare_queryable(key.clone())
                    .complete(true)
                    .callback(move |q| {
                        if let Err(mpsc::TrySendError::Full((_, q))) = tx.try_send((kind, q)) {
                            let _ = q
                                .reply(
                                    q.key_expr().clone(),
                                    answer(false, "bridge busy: too many queries waiting"),
                                )
                                .wait();
                        }
                    })
                    .wait()
                    .map_err(|e| anyhow::anyhow!("cannot declare queryable {key}: {e}"))?,
            );
        }
        println!(
            "{}",
            serde_json::json!({
                "event": "bridge_ready",
                "zid": self.graph.zid,
                "namespace": self.graph.fqn("")[..].trim_end_matches('/'),
                "service_prefix": self.names.control.trim_end_matches("/daemon/control"),
                "commands_enabled": cfg.commands.enabled,
                "joint_states_key": self.graph.data_key(&t.joint_states.name, &msgs::JOINT_STATE),
            })
        );

        let mut counters = Counters::default();
        let mut joint_names: Vec<String> = Vec::new();
        let mut hal_epoch_names = 0u64;
        let mut last_state: Option<RobotState> = None;
        let mut last_telem: Option<Telemetry> = None;
        // A sample is published once at most (a stopped HAL is not reported as still moving).
        let mut state_new = [false; 2];
        let mut telem_new = false;
        let mut last_dstat: Option<DaemonStatus> = None;
        let mut last_hstat: Option<HalStatus> = None;
        let mut last_dstat_at: Option<Instant> = None;
        let mut every_js = Every::new(t.joint_states.rate_hz);
        let mut every_imu = Every::new(t.imu.rate_hz);
        let mut every_contact = Every::new(t.contact_force.rate_hz);
        let mut every_diag = Every::new(t.diagnostics.rate_hz);
        // CLOCK_MONOTONIC → Unix time, for the headers' stamps.
        let mono_to_unix = ros::unix_now_ns() as i128 - chiron_ipc_types::monotonic_ns() as i128;
        let to_unix = |mono_ns: u64| (mono_ns as i128 + mono_to_unix).max(0) as u64;

        let min_gap = Duration::from_secs_f64(1.0 / cfg.commands.max_rate_hz);
        let deadman = Duration::from_secs_f64(cfg.commands.deadman_s);
        let timeout = Duration::from_secs_f64(cfg.commands.request_timeout_s);
        let mut last_request_at: Option<Instant> = None;
        // The drive last sent; the bridge starts by assuming the daemon drives at 0.
        let mut sent_drive: Drive = [0.0; 3];
        // Arrival of the Twist the last drive request came from.
        let mut sent_twist_at: Option<Instant> = None;
        let mut drive_pending: VecDeque<(Pending, Instant)> = VecDeque::new();
        let mut query_pending: VecDeque<(Pending, zenoh::query::Query, Instant)> = VecDeque::new();
        let mut query_waiting: VecDeque<(QueryKind, zenoh::query::Query)> = VecDeque::new();
        let mut deadman_armed = false;

        while !stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            // --- out path: drain each service, keep the newest ---
            while let Ok(Some(s)) = joints_sub.receive() {
                let jl: &JointList = s.payload();
                joint_names = jl.joints().iter().map(|j| j.name().to_string()).collect();
                hal_epoch_names = jl.hal_epoch;
            }
            while let Ok(Some(s)) = state_sub.receive() {
                last_state = Some(*s.payload());
                state_new = [true; 2];
            }
            while let Ok(Some(s)) = telem_sub.receive() {
                last_telem = Some(*s.payload());
                telem_new = true;
            }
            while let Ok(Some(s)) = dstat_sub.receive() {
                last_dstat = Some(*s.payload());
                last_dstat_at = Some(now);
            }
            while let Ok(Some(s)) = hstat_sub.receive() {
                last_hstat = Some(*s.payload());
            }
            if let Some(st) = last_state.as_ref().filter(|s| s.header.hal_epoch != 0) {
                let n = (st.header.joint_count as usize).min(st.joints.len());
                let stamp = to_unix(st.header.stamp_ns);
                if let Some(p) = pub_js.as_mut()
                    && state_new[0]
                    && every_js.due(now)
                {
                    state_new[0] = false;
                    // Names only when the joint list belongs to this HAL epoch and fits.
                    let names_ok = hal_epoch_names == st.header.hal_epoch && joint_names.len() == n;
                    let fallback: Vec<String>;
                    let names: &[String] = if names_ok {
                        &joint_names
                    } else {
                        fallback = (0..n).map(|i| format!("joint_{i}")).collect();
                        &fallback
                    };
                    let j = &st.joints[..n];
                    let pos: Vec<f64> = j.iter().map(|j| j.position).collect();
                    let vel: Vec<f64> = j.iter().map(|j| j.velocity).collect();
                    let eff: Vec<f64> = j.iter().map(|j| j.effort).collect();
                    p.put(msgs::joint_state(
                        stamp,
                        &cfg.ros.base_frame,
                        names.iter().map(String::as_str),
                        &pos,
                        &vel,
                        &eff,
                    ));
                    counters.published[0] += 1;
                }
                if let Some(p) = pub_imu.as_mut()
                    && st.header.flags & chiron_ipc_types::state_flags::IMU_VALID != 0
                    && state_new[1]
                    && every_imu.due(now)
                {
                    state_new[1] = false;
                    p.put(msgs::imu(
                        stamp,
                        &cfg.ros.imu_frame,
                        st.imu.orientation_xyzw,
                        st.imu.angular_velocity,
                        st.imu.linear_acceleration,
                    ));
                    counters.published[1] += 1;
                }
            }
            if let Some(tl) = last_telem.as_ref()
                && !pub_contact.is_empty()
                && telem_new
                && every_contact.due(now)
            {
                telem_new = false;
                let stamp = ros::unix_now_ns();
                for (p, leg) in pub_contact.iter_mut().zip(&tl.legs) {
                    // Eq. 3.28's estimated vertical contact force, as a force along the base z.
                    p.put(msgs::wrench_stamped(
                        stamp,
                        &cfg.ros.base_frame,
                        [0.0, 0.0, leg.contact_fz],
                        [0.0; 3],
                    ));
                    counters.published[2] += 1;
                }
            }
            if let Some(p) = pub_diag.as_mut()
                && every_diag.due(now)
            {
                let fresh = last_dstat_at.is_some_and(|t| now - t < Duration::from_secs(2));
                let status = [
                    daemon_diag(last_dstat.as_ref().filter(|_| fresh)),
                    hal_diag(last_hstat.as_ref()),
                ];
                p.put(msgs::diagnostic_array(
                    ros::unix_now_ns(),
                    &cfg.ros.base_frame,
                    &status,
                ));
                counters.published[3] += 1;
            }

            // --- in path: answers first, then at most one new request per min_gap ---
            while let Some((pending, sent)) = drive_pending.front() {
                match pending.receive() {
                    Ok(Some(r)) => {
                        if r.payload().ok != 1 {
                            counters.drive_refused += 1;
                            if counters.drive_refused <= 5 {
                                eprintln!(
                                    "chiron-bridge: drive refused by chirond: {}",
                                    r.payload().text()
                                );
                            }
                        }
                        drive_pending.pop_front();
                    }
                    _ if now - *sent > timeout => {
                        counters.request_timeouts += 1;
                        drive_pending.pop_front();
                    }
                    _ => break,
                }
            }
            let mut i = 0;
            while i < query_pending.len() {
                let (pending, q, sent) = &query_pending[i];
                let reply = match pending.receive() {
                    Ok(Some(r)) => Some(answer(r.payload().ok == 1, r.payload().text())),
                    _ if now - *sent > timeout => {
                        counters.request_timeouts += 1;
                        Some(answer(
                            false,
                            &format!(
                                "no answer from chirond on '{}' within {timeout:?} (is it running with this service prefix?)",
                                self.names.control
                            ),
                        ))
                    }
                    _ => None,
                };
                if let Some(text) = reply {
                    let _ = q.reply(q.key_expr().clone(), text).wait();
                    counters.queries_answered += 1;
                    drop(query_pending.remove(i));
                } else {
                    i += 1;
                }
            }
            while let Ok(q) = query_rx.try_recv() {
                query_waiting.push_back(q);
            }
            let may_send = last_request_at.is_none_or(|t| now - t >= min_gap);
            let mut sent_now = false;
            if may_send && let Some((kind, q)) = query_waiting.pop_front() {
                let body = q
                    .payload()
                    .map(|p| p.to_bytes().to_vec())
                    .unwrap_or_default();
                let req = if cfg.commands.enabled {
                    query_request(kind, &body)
                } else {
                    Err("remote commands are disabled (chiron-bridge config: commands.enabled: false)".into())
                };
                match req.and_then(|r| {
                    client
                        .send_copy(r)
                        .map_err(|e| format!("cannot send the request to chirond: {e:?}"))
                }) {
                    Ok(p) => {
                        counters.requests_sent += 1;
                        sent_now = true;
                        query_pending.push_back((p, q, now));
                    }
                    Err(reason) => {
                        let _ = q.reply(q.key_expr().clone(), answer(false, &reason)).wait();
                        counters.queries_answered += 1;
                    }
                }
            }
            if cfg.commands.enabled && !sent_now && may_send {
                let (latest, received, invalid) = {
                    let ib = inbox.lock().unwrap_or_else(|e| e.into_inner());
                    (ib.latest, ib.received, ib.invalid)
                };
                counters.twists_received = received;
                counters.twists_invalid = invalid;
                let (wanted, twist_at) = match latest {
                    Some((t, at)) if now - at <= deadman => {
                        deadman_armed = true;
                        let d = drive_of(
                            &t,
                            cfg.commands.max_linear_mps,
                            cfg.commands.max_angular_rps,
                        )
                        .unwrap_or([0.0; 3]);
                        (d, Some(at))
                    }
                    _ => {
                        if deadman_armed {
                            deadman_armed = false;
                            if sent_drive != [0.0; 3] {
                                counters.deadman_stops += 1;
                            }
                        }
                        ([0.0; 3], None)
                    }
                };
                // A changed drive goes at once; a non-zero one is repeated for every newer
                // Twist (its validity in the daemon runs from the Twist it comes from).
                let refresh =
                    wanted == sent_drive && wanted != [0.0; 3] && twist_at != sent_twist_at;
                if (wanted != sent_drive || refresh) && drive_pending.len() < 8 {
                    let left = twist_at.map_or(Duration::ZERO, |at| {
                        deadman.saturating_sub(now.saturating_duration_since(at))
                    });
                    match client.send_copy(drive_request(wanted, left)) {
                        Ok(p) => {
                            drive_pending.push_back((p, now));
                            counters.requests_sent += 1;
                            counters.drive_requests += 1;
                            counters.drive_refreshes += refresh as u64;
                            sent_now = true;
                            sent_drive = wanted;
                            sent_twist_at = twist_at;
                        }
                        Err(e) => eprintln!("chiron-bridge: cannot send a drive request: {e:?}"),
                    }
                }
            }
            if sent_now {
                last_request_at = Some(now);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        // Stopping: bring a drive this bridge commanded back to 0 (best effort, answered or not).
        if cfg.commands.enabled && sent_drive != [0.0; 3] {
            let req = ControlRequest::drive(0.0, 0.0, 0.0);
            if let Ok(p) = client.send_copy(req) {
                counters.requests_sent += 1;
                counters.drive_requests += 1;
                let end = Instant::now() + Duration::from_millis(500);
                while Instant::now() < end && !matches!(p.receive(), Ok(Some(_))) {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
        }
        let ib = inbox.lock().unwrap_or_else(|e| e.into_inner());
        counters.twists_received = ib.received;
        counters.twists_invalid = ib.invalid;
        Ok(counters)
    }
}

fn kv(k: &str, v: impl ToString) -> (String, String) {
    (k.to_string(), v.to_string())
}

/// The STALE DiagnosticStatus of component `name` while no status of it arrives.
fn stale(name: &str, message: &str) -> DiagnosticStatus {
    DiagnosticStatus {
        level: level::STALE,
        name: name.into(),
        message: message.into(),
        hardware_id: String::new(),
        values: vec![],
    }
}

/// The daemon's DiagnosticStatus: ERROR in fault/hold for a fault, WARN while not running,
/// STALE when no status arrived for 2 s.
fn daemon_diag(s: Option<&DaemonStatus>) -> DiagnosticStatus {
    let Some(s) = s else {
        return stale("chirond", "no daemon status for 2 s");
    };
    let loop_state = LoopState::from_u32(s.loop_state);
    let cause = HoldCause::from_u32(s.hold_cause);
    let lvl = if matches!(loop_state, LoopState::Fault) || cause.is_fault() {
        level::ERROR
    } else if matches!(loop_state, LoopState::Running) {
        level::OK
    } else {
        level::WARN
    };
    let mut values = vec![
        kv("loop_state", loop_state.as_str()),
        kv("hold_cause", cause.as_str()),
        kv("hal_epoch", format!("{:016x}", s.hal_epoch)),
        kv("cycles", s.cycles),
        kv("deadline_misses", s.deadline_misses),
        kv("skipped_states", s.skipped_states),
        kv("rejected_states", s.rejected_states),
        kv("hold_entries", s.hold_entries),
        kv(
            "state_to_command_p99_us",
            format!("{:.1}", s.state_to_command_us[1]),
        ),
    ];
    for p in &s.plugins[..(s.plugin_count as usize).min(s.plugins.len())] {
        values.push(kv(
            &format!("plugin.{}", decode_name(&p.name)),
            if p.state == 1 { "running" } else { "stopped" },
        ));
    }
    DiagnosticStatus {
        level: lvl,
        name: "chirond".into(),
        message: format!("{} ({})", loop_state.as_str(), cause.as_str()),
        hardware_id: format!("{:016x}", s.commander_id),
        values,
    }
}

/// The HAL's DiagnosticStatus: OK in normal mode, WARN in hold, ERROR in HAL hold/damp.
fn hal_diag(s: Option<&HalStatus>) -> DiagnosticStatus {
    let Some(s) = s else {
        return stale("hal", "no HAL status");
    };
    let mode = HalMode::from_u32(s.mode);
    let lvl = match mode {
        HalMode::Normal => level::OK,
        HalMode::Hold => level::WARN,
        HalMode::Safe | HalMode::Damp => level::ERROR,
    };
    DiagnosticStatus {
        level: lvl,
        name: "hal".into(),
        message: format!(
            "{} ({})",
            mode.as_str(),
            HalCause::from_u32(s.cause).as_str()
        ),
        hardware_id: decode_name(&s.hal_kind).to_string(),
        values: vec![
            kv("mode", mode.as_str()),
            kv("cycles", s.cycles),
            kv("missed_commands", s.missed_commands),
            kv("overruns", s.overruns),
            kv("safe_mode_entries", s.safe_mode_entries),
            kv("drive_faults", s.drive_faults),
            kv("real_time_factor", format!("{:.3}", s.real_time_factor)),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::control::{Request, request_kind};

    #[test]
    fn a_non_zero_drive_expires_after_the_deadmans_remainder_and_zero_is_a_plain_drive() {
        let r = drive_request([0.3, 0.0, -0.1], Duration::from_millis(420));
        assert_eq!(r.kind, request_kind::SET_DRIVE_FOR);
        assert_eq!(
            Request::try_from(&r),
            Ok(Request::SetDriveFor {
                vx: 0.3,
                vy: 0.0,
                wz: -0.1,
                valid_for_s: 0.42
            })
        );
        // a deadman run out to the last instant: still a validity the daemon accepts
        let r = drive_request([0.3, 0.0, 0.0], Duration::ZERO);
        assert!(matches!(
            Request::try_from(&r),
            Ok(Request::SetDriveFor { valid_for_s, .. }) if valid_for_s == MIN_DRIVE_VALIDITY_S
        ));
        let r = drive_request([0.0; 3], Duration::from_millis(420));
        assert_eq!(
            Request::try_from(&r),
            Ok(Request::SetDrive {
                vx: 0.0,
                vy: 0.0,
                wz: 0.0
            })
        );
    }

    #[test]
    fn twist_is_clamped_and_non_finite_is_refused() {
        let t = msgs::Twist {
            linear: [3.0, -3.0, 9.0],
            angular: [9.0, 9.0, -2.0],
        };
        assert_eq!(drive_of(&t, 0.5, 0.4), Some([0.5, -0.5, -0.4]));
        let bad = msgs::Twist {
            linear: [f64::NAN, 0.0, 0.0],
            angular: [0.0; 3],
        };
        assert_eq!(drive_of(&bad, 0.5, 0.4), None);
    }

    #[test]
    fn queries_are_validated_like_chironctl() {
        let r = query_request(
            QueryKind::SetStiffness,
            br#"{"leg": 2, "stiffness": [1,2,3,4,5,6]}"#,
        )
        .unwrap();
        assert_eq!(
            (r.kind, r.leg),
            (chiron_ipc_types::control::request_kind::SET_STIFFNESS, 1)
        );
        assert_eq!(&r.values[..6], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        for (kind, body, why) in [
            (
                QueryKind::SetStiffness,
                &br#"{"leg": 5, "stiffness": [1,2,3,4,5,6]}"#[..],
                "leg must be 1..4",
            ),
            (
                QueryKind::SetStiffness,
                br#"{"leg": 1, "stiffness": [1,2]}"#,
                "6 numbers",
            ),
            (
                QueryKind::StartPlugin,
                br#"{"name": "aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"}"#,
                "too long",
            ),
            (QueryKind::SetAttitude, b"{", "not JSON"),
            (QueryKind::SetAttitude, br#"{"enabled": 1}"#, "true|false"),
        ] {
            let e = query_request(kind, body).unwrap_err();
            assert!(e.contains(why), "{e}");
        }
        let r = query_request(QueryKind::StartPlugin, br#"{"name": "omnisteering"}"#).unwrap();
        assert_eq!(r.name(), "omnisteering");
    }

    #[test]
    fn decimation_keeps_the_rate() {
        let mut e = Every::new(100.0);
        let t0 = Instant::now();
        let n = (0..1000)
            .filter(|i| e.due(t0 + Duration::from_millis(*i)))
            .count();
        assert!((99..=101).contains(&n), "{n}");
        assert!(!Every::new(0.0).due(t0));
    }
}
