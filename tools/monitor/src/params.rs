//! The live parameters of the Foxglove view: the robot description (read-only), every plugin's
//! running flag (start/stop), each leg's Cartesian stiffness, and the view's decimation.
//!
//! Setting one sends the same `ControlRequest` `chironctl` sends (the same checks on this side:
//! leg 1..4, plugin name length, six numbers) over the daemon's control service and reports
//! the daemon's answer: a refusal comes back as the daemon's reason. Each request and its
//! answer also goes to the `/chiron/log` channel.

use chiron_ipc_types::control::ControlRequest;
use chiron_ipc_types::{MAX_LEGS, ServiceNames, service};
use serde_json::{Value, json};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

/// A request made through the monitor and the daemon's answer, for the log channel.
#[derive(Debug, Clone)]
pub struct RequestEvent {
    /// What was asked, e.g. `set /chiron/leg1/stiffness = [..]`.
    pub what: String,
    /// True if the daemon applied it.
    pub ok: bool,
    /// The daemon's answer text (the reason when refused).
    pub answer: String,
}

#[derive(Debug, Default)]
struct State {
    plugins: Vec<(String, bool)>,
    stiffness: [Option<[f64; 6]>; MAX_LEGS],
}

/// Parameter store and control-request sender.
pub struct Params {
    names: ServiceNames,
    prefix: String,
    urdf: String,
    state: Mutex<State>,
    /// Every this many state samples one goes to the live view (≥ 1).
    pub decimation: AtomicU32,
    events: Mutex<Sender<RequestEvent>>,
    timeout: Duration,
}

const ROBOT_DESCRIPTION: &str = "/robot_description";
const DECIMATION: &str = "/chiron/monitor/decimation";

fn stiffness_name(leg: usize) -> String {
    format!("/chiron/leg{}/stiffness", leg + 1)
}

fn plugin_name(p: &str) -> String {
    format!("/chiron/plugins/{p}/running")
}

impl Params {
    /// Parameters for the daemon under `prefix`; `urdf` is served as `/robot_description`.
    pub fn new(
        prefix: &str,
        urdf: String,
        decimation: u32,
        events: Sender<RequestEvent>,
        timeout: Duration,
    ) -> Params {
        Params {
            names: ServiceNames::new(prefix),
            prefix: prefix.to_string(),
            urdf,
            state: Mutex::new(State::default()),
            decimation: AtomicU32::new(decimation.max(1)),
            events: Mutex::new(events),
            timeout,
        }
    }

    /// The service prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Updates the plugin list from the daemon's status (name, running); returns the changed
    /// parameters' values (to publish to subscribers).
    pub fn update_plugins(&self, plugins: Vec<(String, bool)>) -> Vec<Value> {
        let Ok(mut s) = self.state.lock() else {
            return Vec::new();
        };
        let changed: Vec<Value> = plugins
            .iter()
            .filter(|p| !s.plugins.contains(p))
            .map(|(n, r)| json!({"name": plugin_name(n), "value": r}))
            .collect();
        s.plugins = plugins;
        changed
    }

    /// Values of `names` (all when empty). A leg's stiffness has a value only once it was set
    /// through this monitor (the daemon does not publish its gains).
    pub fn get(&self, names: &[String]) -> Vec<Value> {
        let mut all = vec![
            json!({"name": ROBOT_DESCRIPTION, "value": self.urdf}),
            json!({"name": DECIMATION, "value": self.decimation.load(Ordering::Relaxed)}),
        ];
        if let Ok(s) = self.state.lock() {
            for (n, r) in &s.plugins {
                all.push(json!({"name": plugin_name(n), "value": r}));
            }
            for (leg, k) in s.stiffness.iter().enumerate() {
                all.push(match k {
                    Some(k) => {
                        json!({"name": stiffness_name(leg), "value": k, "type": "float64_array"})
                    }
                    None => json!({"name": stiffness_name(leg)}),
                });
            }
        }
        if names.is_empty() {
            return all;
        }
        all.into_iter()
            .filter(|v| names.iter().any(|n| v["name"] == n.as_str()))
            .collect()
    }

    /// Sets `name` to `value`; returns its new value, or why not (ours or the daemon's reason).
    pub fn set(&self, name: &str, value: &Value) -> Result<Value, String> {
        if name == ROBOT_DESCRIPTION {
            return Err("read-only (the URDF the monitor was started with)".into());
        }
        if name == DECIMATION {
            let d = value
                .as_u64()
                .filter(|d| (1..=10_000).contains(d))
                .ok_or("decimation must be an integer 1..10000")?;
            self.decimation.store(d as u32, Ordering::Relaxed);
            return Ok(json!({"name": name, "value": d}));
        }
        if let Some(leg) = (0..MAX_LEGS).find(|l| stiffness_name(*l) == name) {
            let k: Vec<f64> = value
                .as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).collect())
                .unwrap_or_default();
            if k.len() != 6 || value.as_array().map(Vec::len) != Some(6) {
                return Err(
                    "stiffness must be 6 numbers: x y z (N/m) roll pitch yaw (N·m/rad)".into(),
                );
            }
            let mut arr = [0.0; 6];
            arr.copy_from_slice(&k);
            let req = ControlRequest::stiffness(leg, arr);
            self.send(&format!("set {name} = {k:?}"), &req)?;
            if let Ok(mut s) = self.state.lock() {
                s.stiffness[leg] = Some(arr);
            }
            return Ok(json!({"name": name, "value": k, "type": "float64_array"}));
        }
        if let Some(plugin) = name
            .strip_prefix("/chiron/plugins/")
            .and_then(|r| r.strip_suffix("/running"))
        {
            let run = value.as_bool().ok_or("running must be true or false")?;
            let req = if run {
                ControlRequest::start_plugin(plugin)
            } else {
                ControlRequest::stop_plugin(plugin)
            }
            .map_err(|e| format!("plugin '{plugin}': {e}"))?;
            self.send(&format!("set {name} = {run}"), &req)?;
            if let Ok(mut s) = self.state.lock()
                && let Some(p) = s.plugins.iter_mut().find(|p| p.0 == plugin)
            {
                p.1 = run;
            }
            return Ok(json!({"name": name, "value": run}));
        }
        Err("no such parameter".into())
    }

    fn send(&self, what: &str, req: &ControlRequest) -> Result<(), String> {
        let answer = request(&self.names, req, self.timeout);
        let (ok, text) = match &answer {
            Ok((ok, text)) => (*ok, text.clone()),
            Err(e) => (false, e.clone()),
        };
        if let Ok(tx) = self.events.lock() {
            let _ = tx.send(RequestEvent {
                what: what.to_string(),
                ok,
                answer: text.clone(),
            });
        }
        match answer {
            Ok((true, _)) => Ok(()),
            Ok((false, reason)) => Err(format!("refused by chirond: {reason}")),
            Err(e) => Err(e),
        }
    }
}

/// Sends `req` on the control service and waits for the answer (as `chironctl` does: the
/// first request may precede the server's connection, so it is re-sent until answered).
fn request(
    names: &ServiceNames,
    req: &ControlRequest,
    timeout: Duration,
) -> Result<(bool, String), String> {
    let node = service::create_node("chiron-monitor-ctl").map_err(|e| e.to_string())?;
    let client = service::control(&node, names)
        .map_err(|e| e.to_string())?
        .client_builder()
        .create()
        .map_err(|e| format!("cannot create a control client: {e:?}"))?;
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        let pending = client
            .send_copy(*req)
            .map_err(|e| format!("cannot send the request: {e:?}"))?;
        let attempt_end = (Instant::now() + Duration::from_millis(700)).min(end);
        while Instant::now() < attempt_end {
            if let Ok(Some(resp)) = pending.receive() {
                let r = resp.payload();
                return Ok((r.ok == 1, r.text().to_string()));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    Err(format!(
        "no answer from chirond on '{}' within {timeout:?}",
        names.control
    ))
}
