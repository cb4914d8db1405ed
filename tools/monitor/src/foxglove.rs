//! A small live-view server speaking Foxglove's WebSocket protocol (subprotocols
//! `foxglove.sdk.v1` and the legacy `foxglove.websocket.v1`, which agree on everything used
//! here): `serverInfo`, `advertise`, `subscribe`/`unsubscribe`, binary `messageData`, and
//! parameters (`getParameters`, `setParameters`, `parameterValues`,
//! `subscribeParameterUpdates`), with `status` messages for refusals.
//!
//! One thread per client (blocking tungstenite, no async runtime). The monitor's main thread
//! hands each client its messages through a bounded queue with `try_send`: a client that
//! stalls loses messages, it never slows the monitor (and the monitor never slows the daemon).

use crate::channels::{CHANNEL_COUNT, Ch, ChannelDef};
use crate::params::Params;
use std::collections::{HashMap, HashSet};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tungstenite::Message;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};

/// Subprotocols accepted, newest first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Messages queued per client before the oldest newcomers are dropped.
const CLIENT_BACKLOG: usize = 4096;

struct Client {
    tx: SyncSender<Message>,
    /// Foxglove channel id → the client's subscription id.
    subs: Mutex<HashMap<u32, u32>>,
    param_subs: Mutex<HashSet<String>>,
    alive: AtomicBool,
}

/// The clients and what they subscribed to.
pub struct Hub {
    clients: Mutex<Vec<Arc<Client>>>,
    channels: Vec<ChannelDef>,
    params: Arc<Params>,
    name: String,
    /// Messages dropped because a client's queue was full.
    pub dropped: AtomicU64,
    /// Messages queued to clients.
    pub sent: AtomicU64,
}

/// The Foxglove channel id of a channel (ids start at 1).
pub fn channel_id(ch: Ch) -> u32 {
    ch as u32 + 1
}

impl Hub {
    /// True if some client subscribed to `ch` (so the caller may skip building the message).
    pub fn wants(&self, ch: Ch) -> bool {
        let id = channel_id(ch);
        self.clients
            .lock()
            .map(|c| {
                c.iter()
                    .any(|c| c.subs.lock().map(|s| s.contains_key(&id)).unwrap_or(false))
            })
            .unwrap_or(false)
    }

    /// Sends `payload` on `ch` with log time `log_ns` to every subscribed client.
    pub fn publish(&self, ch: Ch, log_ns: u64, payload: &[u8]) {
        let id = channel_id(ch);
        let Ok(mut clients) = self.clients.lock() else {
            return;
        };
        clients.retain(|c| c.alive.load(Ordering::Relaxed));
        for c in clients.iter() {
            let sub = c.subs.lock().ok().and_then(|s| s.get(&id).copied());
            let Some(sub) = sub else { continue };
            let mut frame = Vec::with_capacity(13 + payload.len());
            frame.push(0x01);
            frame.extend_from_slice(&sub.to_le_bytes());
            frame.extend_from_slice(&log_ns.to_le_bytes());
            frame.extend_from_slice(payload);
            match c.tx.try_send(Message::Binary(frame.into())) {
                Ok(()) => {
                    self.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(TrySendError::Full(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(TrySendError::Disconnected(_)) => c.alive.store(false, Ordering::Relaxed),
            }
        }
    }

    /// Sends changed parameter values to the clients that subscribed to them.
    pub fn publish_parameters(&self, values: &[serde_json::Value]) {
        let Ok(clients) = self.clients.lock() else {
            return;
        };
        for c in clients.iter() {
            let subs = c.param_subs.lock().map(|s| s.clone()).unwrap_or_default();
            let mine: Vec<&serde_json::Value> = values
                .iter()
                .filter(|v| v["name"].as_str().is_some_and(|n| subs.contains(n)))
                .collect();
            if !mine.is_empty() {
                let m = serde_json::json!({"op": "parameterValues", "parameters": mine});
                let _ = c.tx.try_send(Message::Text(m.to_string().into()));
            }
        }
    }
}

/// Starts listening on `bind:port` (0 = any free port); returns the hub and the port.
pub fn start(
    bind: &str,
    port: u16,
    channels: Vec<ChannelDef>,
    params: Arc<Params>,
) -> anyhow::Result<(Arc<Hub>, u16)> {
    let listener = TcpListener::bind((bind, port))
        .map_err(|e| anyhow::anyhow!("cannot listen on {bind}:{port}: {e}"))?;
    let port = listener.local_addr()?.port();
    let hub = Arc::new(Hub {
        clients: Mutex::new(Vec::new()),
        channels,
        params,
        name: "chiron-monitor".to_string(),
        dropped: AtomicU64::new(0),
        sent: AtomicU64::new(0),
    });
    let h = Arc::clone(&hub);
    std::thread::Builder::new()
        .name("foxglove-accept".into())
        .spawn(move || {
            for stream in listener.incoming().flatten() {
                let h = Arc::clone(&h);
                let _ = std::thread::Builder::new()
                    .name("foxglove-client".into())
                    .spawn(move || serve(stream, h));
            }
        })?;
    Ok((hub, port))
}

fn choose_subprotocol(req: &Request) -> Option<&'static str> {
    let offered: Vec<String> = req
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(|s| s.trim().to_string())
        .collect();
    SUBPROTOCOLS
        .iter()
        .find(|p| offered.iter().any(|o| o == *p))
        .copied()
}

fn serve(stream: TcpStream, hub: Arc<Hub>) {
    let _ = stream.set_nodelay(true);
    let callback = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        match choose_subprotocol(req) {
            Some(p) => {
                resp.headers_mut().insert(
                    "Sec-WebSocket-Protocol",
                    p.parse().expect("a static header value"),
                );
                Ok(resp)
            }
            None => {
                let mut e = ErrorResponse::new(Some(format!(
                    "chiron-monitor speaks the Foxglove WebSocket protocol: offer one of {SUBPROTOCOLS:?} in Sec-WebSocket-Protocol"
                )));
                *e.status_mut() = tungstenite::http::StatusCode::BAD_REQUEST;
                Err(e)
            }
        }
    };
    let Ok(mut ws) = tungstenite::accept_hdr(stream, callback) else {
        return;
    };
    let _ = ws
        .get_ref()
        .set_read_timeout(Some(Duration::from_millis(2)));
    let _ = ws.get_ref().set_write_timeout(Some(Duration::from_secs(2)));
    let (tx, rx): (SyncSender<Message>, Receiver<Message>) = sync_channel(CLIENT_BACKLOG);
    let client = Arc::new(Client {
        tx,
        subs: Mutex::new(HashMap::new()),
        param_subs: Mutex::new(HashSet::new()),
        alive: AtomicBool::new(true),
    });
    let info = serde_json::json!({
        "op": "serverInfo",
        "name": hub.name,
        "capabilities": ["parameters", "parametersSubscribe"],
        "supportedEncodings": [],
        "metadata": {
            "schema_version": chiron_ipc_types::SCHEMA_VERSION.to_string(),
            "service_prefix": hub.params.prefix(),
        },
        "sessionId": format!("{:016x}", chiron_ipc_types::random_id()),
    });
    let channels: Vec<serde_json::Value> = hub
        .channels
        .iter()
        .enumerate()
        .map(|(i, d)| {
            serde_json::json!({
                "id": i as u32 + 1, "topic": d.topic, "encoding": d.encoding,
                "schemaName": d.schema_name, "schema": d.schema,
                "schemaEncoding": d.schema_encoding,
            })
        })
        .collect();
    let adv = serde_json::json!({"op": "advertise", "channels": channels});
    if ws.send(Message::Text(info.to_string().into())).is_err()
        || ws.send(Message::Text(adv.to_string().into())).is_err()
    {
        return;
    }
    if let Ok(mut c) = hub.clients.lock() {
        c.push(Arc::clone(&client));
    }
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => {
                for reply in handle(&hub, &client, &t) {
                    if ws.write(Message::Text(reply.to_string().into())).is_err() {
                        break;
                    }
                }
            }
            Ok(Message::Close(_)) => break,
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => break,
        }
        let mut failed = false;
        while let Ok(m) = rx.try_recv() {
            if ws.write(m).is_err() {
                failed = true;
                break;
            }
        }
        if failed || ws.flush().is_err() {
            break;
        }
    }
    client.alive.store(false, Ordering::Relaxed);
}

fn status(level: u8, message: &str) -> serde_json::Value {
    serde_json::json!({"op": "status", "level": level, "message": message})
}

/// Answers one text message of the client; returns the replies.
fn handle(hub: &Hub, client: &Client, text: &str) -> Vec<serde_json::Value> {
    let Ok(msg) = serde_json::from_str::<serde_json::Value>(text) else {
        return vec![status(2, "message is not JSON")];
    };
    match msg["op"].as_str().unwrap_or("") {
        "subscribe" => {
            let mut out = Vec::new();
            for s in msg["subscriptions"].as_array().into_iter().flatten() {
                let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                    out.push(status(
                        2,
                        "subscribe: each subscription needs id and channelId",
                    ));
                    continue;
                };
                if ch == 0 || ch > CHANNEL_COUNT as u64 {
                    out.push(status(2, &format!("subscribe: no channel {ch}")));
                    continue;
                }
                if let Ok(mut subs) = client.subs.lock() {
                    subs.insert(ch as u32, id as u32);
                }
            }
            out
        }
        "unsubscribe" => {
            let ids: HashSet<u64> = msg["subscriptionIds"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|v| v.as_u64())
                .collect();
            if let Ok(mut subs) = client.subs.lock() {
                subs.retain(|_, sub| !ids.contains(&(*sub as u64)));
            }
            Vec::new()
        }
        "getParameters" => {
            let names: Vec<String> = msg["parameterNames"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|v| v.as_str().map(str::to_string))
                .collect();
            let mut m =
                serde_json::json!({"op": "parameterValues", "parameters": hub.params.get(&names)});
            if let Some(id) = msg.get("id") {
                m["id"] = id.clone();
            }
            vec![m]
        }
        "setParameters" => {
            let mut out = Vec::new();
            let mut values = Vec::new();
            for p in msg["parameters"].as_array().into_iter().flatten() {
                let name = p["name"].as_str().unwrap_or("");
                match hub.params.set(name, &p["value"]) {
                    Ok(v) => values.push(v),
                    Err(reason) => {
                        out.push(status(2, &format!("{name}: {reason}")));
                        values.extend(hub.params.get(&[name.to_string()]));
                    }
                }
            }
            if let Some(id) = msg.get("id") {
                out.push(
                    serde_json::json!({"op": "parameterValues", "parameters": values, "id": id}),
                );
            }
            hub.publish_parameters(&values);
            out
        }
        "subscribeParameterUpdates" | "unsubscribeParameterUpdates" => {
            let add = msg["op"] == "subscribeParameterUpdates";
            if let Ok(mut s) = client.param_subs.lock() {
                for n in msg["parameterNames"].as_array().into_iter().flatten() {
                    if let Some(n) = n.as_str() {
                        if add {
                            s.insert(n.to_string());
                        } else {
                            s.remove(n);
                        }
                    }
                }
            }
            Vec::new()
        }
        other => vec![status(1, &format!("operation '{other}' is not supported"))],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hub() -> (Hub, Arc<Client>, Receiver<Message>) {
        let (ev, _ev_rx) = std::sync::mpsc::channel();
        let params = Arc::new(Params::new(
            "chiron_unit_foxglove",
            "<robot name=\"r\"/>".into(),
            1,
            ev,
            Duration::from_millis(100),
        ));
        let hub = Hub {
            clients: Mutex::new(Vec::new()),
            channels: crate::channels::channel_defs(),
            params,
            name: "test".into(),
            dropped: AtomicU64::new(0),
            sent: AtomicU64::new(0),
        };
        let (tx, rx) = sync_channel(4);
        let client = Arc::new(Client {
            tx,
            subs: Mutex::new(HashMap::new()),
            param_subs: Mutex::new(HashSet::new()),
            alive: AtomicBool::new(true),
        });
        hub.clients.lock().unwrap().push(Arc::clone(&client));
        (hub, client, rx)
    }

    #[test]
    fn a_subscribed_channel_gets_message_data_frames_and_a_full_queue_drops() {
        let (hub, client, rx) = hub();
        assert!(!hub.wants(Ch::RawState));
        let r = handle(
            &hub,
            &client,
            r#"{"op":"subscribe","subscriptions":[{"id":9,"channelId":1},{"id":10,"channelId":999}]}"#,
        );
        assert_eq!(r.len(), 1, "the unknown channel is refused: {r:?}");
        assert!(hub.wants(Ch::RawState));
        hub.publish(Ch::RawState, 0x1122, b"abc");
        let Ok(Message::Binary(b)) = rx.try_recv() else {
            panic!("no frame")
        };
        assert_eq!(b[0], 0x01);
        assert_eq!(&b[1..5], &9u32.to_le_bytes());
        assert_eq!(&b[5..13], &0x1122u64.to_le_bytes());
        assert_eq!(&b[13..], b"abc");
        for _ in 0..6 {
            hub.publish(Ch::RawState, 1, b"x");
        }
        assert_eq!(
            hub.dropped.load(Ordering::Relaxed),
            2,
            "queue of 4: two dropped"
        );
        handle(
            &hub,
            &client,
            r#"{"op":"unsubscribe","subscriptionIds":[9]}"#,
        );
        assert!(!hub.wants(Ch::RawState));
    }

    #[test]
    fn parameters_are_listed_and_bad_values_refused_without_asking_the_daemon() {
        let (hub, client, _rx) = hub();
        let r = handle(
            &hub,
            &client,
            r#"{"op":"getParameters","parameterNames":[],"id":"a"}"#,
        );
        assert_eq!(r[0]["id"], "a");
        let names: Vec<&str> = r[0]["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap())
            .collect();
        assert!(names.contains(&"/robot_description") && names.contains(&"/chiron/leg4/stiffness"));
        let r = handle(
            &hub,
            &client,
            r#"{"op":"setParameters","id":"b","parameters":[{"name":"/chiron/leg1/stiffness","value":[1,2,3]},{"name":"/chiron/monitor/decimation","value":10},{"name":"/robot_description","value":"x"}]}"#,
        );
        let statuses: Vec<&str> = r
            .iter()
            .filter(|m| m["op"] == "status")
            .map(|m| m["message"].as_str().unwrap())
            .collect();
        assert_eq!(statuses.len(), 2, "{r:?}");
        assert!(statuses[0].contains("6 numbers"), "{statuses:?}");
        assert!(statuses[1].contains("read-only"), "{statuses:?}");
        assert_eq!(hub.params.decimation.load(Ordering::Relaxed), 10);
        let values = &r.last().unwrap()["parameters"];
        assert_eq!(values[1]["value"], 10);
    }
}
