//! The operator socket: how users other than the daemon's own reach the control service.
//!
//! iceoryx2 0.10 makes every file and shared-memory segment owner-only (0600/0400) and has no
//! run-time knob to share them with a group, so only processes of the user `chirond` runs as
//! (user `chiron` under systemd, see `config/systemd/`) can use Chiron's iceoryx2 services at
//! all. An operator in group `chiron` talks to the daemon through this Unix stream socket
//! instead: `chirond` creates it (mode 0660, its own user and group, inside the 0750 runtime
//! directory) when [`SOCKET_ENV`] names a path, and relays each request, unchanged, to its own
//! control service, where it is validated like any other (`control::validate`). The kernel's
//! permission check on `connect(2)` decides who may talk: the daemon's user, root and members of
//! the socket's group. Nothing arriving here can publish joint commands; only requests the
//! control service accepts have any effect.
//!
//! Wire format (all little-endian): the client sends [`MAGIC`], a `u32` timeout in ms (how
//! long the relay waits for the daemon's answer, at most [`MAX_TIMEOUT_MS`]) and the 104
//! bytes of a [`ControlRequest`] field by field (kind u32, leg u32, name 24 bytes, values
//! 8 × f64, apply_at_s f64); the relay answers with ok u32, applied_at_s f64, a u32 text length
//! (at most [`RESPONSE_TEXT_LEN`]) and the UTF-8 text. A connection may carry several requests
//! one after the other. Malformed input closes the connection after an error answer; it never
//! reaches the control service.

use chiron_ipc_types::ServiceNames;
use chiron_ipc_types::control::{ControlRequest, RESPONSE_TEXT_LEN};
use chiron_ipc_types::service;
use std::io::{Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Environment variable with the socket's path (`/run/chiron/control.sock` under systemd);
/// read by `chirond` (serve there) and by `chironctl` (connect there instead of iceoryx2).
pub const SOCKET_ENV: &str = "CHIRON_CONTROL_SOCKET";

/// First bytes of every request frame (protocol version 1).
pub const MAGIC: [u8; 4] = *b"CHR1";

/// Longest wait for the daemon's answer a client may ask for, ms (scheduled requests are
/// answered only at their HAL time).
pub const MAX_TIMEOUT_MS: u32 = 600_000;

/// Connections served at once; more are answered "busy" and closed. Each holds one client
/// of the control service (which allows 8).
pub const MAX_CONNECTIONS: usize = 4;

/// Bytes of an encoded [`ControlRequest`].
pub const REQUEST_BYTES: usize = 4 + 4 + chiron_ipc_types::PLUGIN_NAME_LEN + 8 * 8 + 8;

/// How long a connected client may take to send a complete frame.
const READ_TIMEOUT: Duration = Duration::from_secs(5);

/// The daemon's answer as the relay passes it on.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// The request was done (false: refused, with the reason in `text`).
    pub ok: bool,
    /// The reason, or the requested data (JSON).
    pub text: String,
    /// HAL time (s) the request took effect at (0 if not applied by the RT thread).
    pub applied_at_s: f64,
}

/// Encodes a request (see the module docs for the layout).
pub fn encode_request(req: &ControlRequest) -> [u8; REQUEST_BYTES] {
    let mut out = [0u8; REQUEST_BYTES];
    out[0..4].copy_from_slice(&req.kind.to_le_bytes());
    out[4..8].copy_from_slice(&req.leg.to_le_bytes());
    let n = chiron_ipc_types::PLUGIN_NAME_LEN;
    out[8..8 + n].copy_from_slice(&req.name);
    let mut at = 8 + n;
    for v in req.values {
        out[at..at + 8].copy_from_slice(&v.to_le_bytes());
        at += 8;
    }
    out[at..at + 8].copy_from_slice(&req.apply_at_s.to_le_bytes());
    out
}

/// Decodes a request; every byte pattern is a request (the control service validates values).
pub fn decode_request(b: &[u8; REQUEST_BYTES]) -> ControlRequest {
    let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    let f64_at = |i: usize| {
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[i..i + 8]);
        f64::from_le_bytes(a)
    };
    let mut req = ControlRequest::new(u32_at(0));
    req.leg = u32_at(4);
    let n = chiron_ipc_types::PLUGIN_NAME_LEN;
    req.name.copy_from_slice(&b[8..8 + n]);
    let mut at = 8 + n;
    for v in req.values.iter_mut() {
        *v = f64_at(at);
        at += 8;
    }
    req.apply_at_s = f64_at(at);
    req
}

fn write_answer(s: &mut UnixStream, a: &Answer) -> std::io::Result<()> {
    let mut end = a.text.len().min(RESPONSE_TEXT_LEN);
    while !a.text.is_char_boundary(end) {
        end -= 1;
    }
    let mut buf = Vec::with_capacity(16 + end);
    buf.extend_from_slice(&(a.ok as u32).to_le_bytes());
    buf.extend_from_slice(&a.applied_at_s.to_le_bytes());
    buf.extend_from_slice(&(end as u32).to_le_bytes());
    buf.extend_from_slice(&a.text.as_bytes()[..end]);
    s.write_all(&buf)
}

fn read_answer(s: &mut UnixStream) -> std::io::Result<Answer> {
    let mut head = [0u8; 16];
    s.read_exact(&mut head)?;
    let ok = u32::from_le_bytes([head[0], head[1], head[2], head[3]]) == 1;
    let mut at = [0u8; 8];
    at.copy_from_slice(&head[4..12]);
    let len = u32::from_le_bytes([head[12], head[13], head[14], head[15]]) as usize;
    if len > RESPONSE_TEXT_LEN {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("answer text of {len} bytes (at most {RESPONSE_TEXT_LEN})"),
        ));
    }
    let mut text = vec![0u8; len];
    s.read_exact(&mut text)?;
    Ok(Answer {
        ok,
        text: String::from_utf8_lossy(&text).into_owned(),
        applied_at_s: f64::from_le_bytes(at),
    })
}

/// Errors of [`request`], each with the socket path and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The kernel refused the connection: not the daemon's user, not root, not in its group.
    #[error(
        "permission denied on chirond's control socket {0}: only the daemon's user, root and \
         members of its group (chiron) may control the daemon; an administrator adds an \
         operator with `usermod -aG chiron USER` (then log in again)"
    )]
    PermissionDenied(PathBuf),
    /// No daemon serves the socket.
    #[error(
        "chirond's control socket {0} does not exist or nobody serves it ({1}); is chirond running?"
    )]
    NotServed(PathBuf, std::io::Error),
    /// Any other I/O error.
    #[error("control socket {0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// No answer within the timeout.
    #[error("no answer from chirond on {0} within {1:?}")]
    Timeout(PathBuf, Duration),
}

/// Sends one request through the socket at `path` and waits up to `timeout` for the answer.
pub fn request(
    path: &Path,
    req: &ControlRequest,
    timeout: Duration,
) -> Result<Answer, ClientError> {
    let p = || path.to_path_buf();
    let mut s = UnixStream::connect(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::PermissionDenied => ClientError::PermissionDenied(p()),
        std::io::ErrorKind::NotFound | std::io::ErrorKind::ConnectionRefused => {
            ClientError::NotServed(p(), e)
        }
        _ => ClientError::Io(p(), e),
    })?;
    let ms = timeout.as_millis().min(MAX_TIMEOUT_MS as u128) as u32;
    let mut frame = Vec::with_capacity(8 + REQUEST_BYTES);
    frame.extend_from_slice(&MAGIC);
    frame.extend_from_slice(&ms.to_le_bytes());
    frame.extend_from_slice(&encode_request(req));
    s.write_all(&frame).map_err(|e| ClientError::Io(p(), e))?;
    s.set_read_timeout(Some(timeout + Duration::from_secs(1)))
        .map_err(|e| ClientError::Io(p(), e))?;
    read_answer(&mut s).map_err(|e| match e.kind() {
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
            ClientError::Timeout(p(), timeout)
        }
        _ => ClientError::Io(p(), e),
    })
}

/// The serving socket; removes its file when dropped.
pub struct OperatorSocket {
    path: PathBuf,
}

impl Drop for OperatorSocket {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The peer's credentials (`SO_PEERCRED`), for the log.
fn peer(s: &UnixStream) -> Option<libc::ucred> {
    use std::os::fd::AsRawFd;
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: a valid socket and out-buffer of the stated length.
    let rc = unsafe {
        libc::getsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (rc == 0).then_some(cred)
}

impl OperatorSocket {
    /// Serves the socket named by [`SOCKET_ENV`], if set (`Ok(None)` otherwise).
    pub fn from_env(names: &ServiceNames) -> anyhow::Result<Option<OperatorSocket>> {
        match std::env::var_os(SOCKET_ENV) {
            Some(p) if !p.is_empty() => Ok(Some(Self::serve(Path::new(&p), names)?)),
            _ => Ok(None),
        }
    }

    /// Binds `path` (mode 0660: this user and its group) and relays every request on it to the
    /// control service under `names`, from a thread of its own (never the RT thread). A stale
    /// socket file of a dead daemon is replaced; one another daemon still serves is an error.
    pub fn serve(path: &Path, names: &ServiceNames) -> anyhow::Result<OperatorSocket> {
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            anyhow::ensure!(
                meta.file_type().is_socket(),
                "{}: exists and is not a socket; refusing to replace it",
                path.display()
            );
            anyhow::ensure!(
                UnixStream::connect(path).is_err(),
                "{}: another chirond serves this control socket",
                path.display()
            );
            std::fs::remove_file(path)
                .map_err(|e| anyhow::anyhow!("cannot remove the stale {}: {e}", path.display()))?;
        }
        let listener = UnixListener::bind(path).map_err(|e| {
            anyhow::anyhow!("cannot create the control socket {}: {e}", path.display())
        })?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))
            .map_err(|e| anyhow::anyhow!("cannot set the mode of {}: {e}", path.display()))?;
        let names = names.clone();
        let active = Arc::new(AtomicUsize::new(0));
        std::thread::Builder::new()
            .name("chirond-operator".into())
            .spawn(move || {
                for conn in listener.incoming() {
                    let Ok(mut s) = conn else { continue };
                    if active.load(Ordering::Relaxed) >= MAX_CONNECTIONS {
                        let _ = write_answer(
                            &mut s,
                            &Answer {
                                ok: false,
                                text: format!(
                                    "busy: {MAX_CONNECTIONS} operator connections are open"
                                ),
                                applied_at_s: 0.0,
                            },
                        );
                        continue;
                    }
                    active.fetch_add(1, Ordering::Relaxed);
                    let names = names.clone();
                    let active = Arc::clone(&active);
                    let spawned = std::thread::Builder::new()
                        .name("chirond-op-conn".into())
                        .spawn(move || {
                            serve_connection(s, &names);
                            active.fetch_sub(1, Ordering::Relaxed);
                        });
                    if spawned.is_err() {
                        tracing::warn!("cannot start a thread for an operator connection");
                    }
                }
            })
            .map_err(|e| anyhow::anyhow!("cannot start the operator socket thread: {e}"))?;
        tracing::info!(socket = %path.display(), "control socket for group members (mode 0660)");
        Ok(OperatorSocket {
            path: path.to_path_buf(),
        })
    }
}

/// Reads frames from one connection, relays each to the control service, writes the answers.
fn serve_connection(mut s: UnixStream, names: &ServiceNames) {
    let who = peer(&s);
    if let Some(c) = who {
        tracing::info!(uid = c.uid, gid = c.gid, pid = c.pid, "operator connection");
    }
    let _ = s.set_read_timeout(Some(READ_TIMEOUT));
    let refuse = |s: &mut UnixStream, text: String| {
        let _ = write_answer(
            s,
            &Answer {
                ok: false,
                text,
                applied_at_s: 0.0,
            },
        );
    };
    let relay = match Relay::open(names) {
        Ok(r) => r,
        Err(e) => {
            refuse(
                &mut s,
                format!("the daemon's control service is not available: {e:#}"),
            );
            return;
        }
    };
    loop {
        let mut head = [0u8; 8];
        match s.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return,
            Err(e) => {
                refuse(&mut s, format!("incomplete request: {e}"));
                return;
            }
        }
        if head[0..4] != MAGIC {
            refuse(
                &mut s,
                "not a Chiron control request (bad magic; protocol CHR1)".into(),
            );
            return;
        }
        let ms = u32::from_le_bytes([head[4], head[5], head[6], head[7]]).min(MAX_TIMEOUT_MS);
        let mut body = [0u8; REQUEST_BYTES];
        if let Err(e) = s.read_exact(&mut body) {
            refuse(&mut s, format!("incomplete request: {e}"));
            return;
        }
        let req = decode_request(&body);
        let answer = relay.ask(&req, Duration::from_millis(ms.max(100) as u64));
        if write_answer(&mut s, &answer).is_err() {
            return;
        }
    }
}

/// A client of the daemon's control service (iceoryx2 request-response).
pub type ControlClient = iceoryx2::port::client::Client<
    service::Ipc,
    ControlRequest,
    (),
    chiron_ipc_types::control::ControlResponse,
    (),
>;

/// Sends `req` through `client` and waits up to `timeout` for the daemon's answer: `Ok(None)`
/// when none came, `Err` (the iceoryx2 error) when the request could not be sent. The first
/// request may be sent before the server's connection is seen, so it is sent again every
/// 0.7 s until answered; a scheduled request (`apply_at_s > 0`) is answered only at its
/// time, so it is sent once. Used by `chironctl` and by the socket relay.
pub fn ask_daemon(
    client: &ControlClient,
    req: &ControlRequest,
    timeout: Duration,
) -> Result<Option<Answer>, String> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        let pending = client.send_copy(*req).map_err(|e| format!("{e:?}"))?;
        let attempt_end = if req.apply_at_s > 0.0 {
            end
        } else {
            (Instant::now() + Duration::from_millis(700)).min(end)
        };
        while Instant::now() < attempt_end {
            if let Ok(Some(resp)) = pending.receive() {
                let r = resp.payload();
                return Ok(Some(Answer {
                    ok: r.ok == 1,
                    text: r.text().to_string(),
                    applied_at_s: r.applied_at_s,
                }));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    Ok(None)
}

/// One client of the daemon's own control service.
struct Relay {
    client: ControlClient,
    _node: iceoryx2::node::Node<service::Ipc>,
}

impl Relay {
    fn open(names: &ServiceNames) -> anyhow::Result<Relay> {
        let node = service::create_node("chirond-operator")?;
        let client = service::control(&node, names)?
            .client_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create a control client: {e:?}"))?;
        Ok(Relay {
            client,
            _node: node,
        })
    }

    /// Sends `req` through [`ask_daemon`] (as `chironctl` does) and passes on its answer, or
    /// a refusal naming why none came.
    fn ask(&self, req: &ControlRequest, timeout: Duration) -> Answer {
        match ask_daemon(&self.client, req, timeout) {
            Ok(Some(answer)) => answer,
            Ok(None) => Answer {
                ok: false,
                text: format!("the daemon did not answer within {timeout:?}"),
                applied_at_s: 0.0,
            },
            Err(e) => Answer {
                ok: false,
                text: format!("cannot pass the request on: {e}"),
                applied_at_s: 0.0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_survive_the_wire_format() {
        let mut req = ControlRequest::new(chiron_ipc_types::control::request_kind::SET_STIFFNESS);
        req.leg = 2;
        req.name = chiron_ipc_types::encode_name("impedance_control").unwrap();
        req.values = [1e4, -2.5, f64::NAN, 0.0, 7.0, 8.0, 9.0, 10.0];
        req.apply_at_s = 12.5;
        let back = decode_request(&encode_request(&req));
        assert_eq!(back.kind, req.kind);
        assert_eq!(back.leg, 2);
        assert_eq!(back.name(), "impedance_control");
        assert_eq!(back.values[..2], req.values[..2]);
        assert!(
            back.values[2].is_nan(),
            "NaN passes through, to be refused by validate()"
        );
        assert_eq!(back.apply_at_s, 12.5);
        assert_eq!(REQUEST_BYTES, std::mem::size_of::<ControlRequest>());
    }

    #[test]
    fn malformed_frames_are_refused_and_a_missing_socket_is_named() {
        let dir = std::env::temp_dir().join(format!("chiron-op-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("control.sock");
        let names = ServiceNames::new(&format!("chiron_unit_op_{}", std::process::id()));
        let sock = OperatorSocket::serve(&path, &names).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o660);
        let mut s = UnixStream::connect(&path).unwrap();
        s.write_all(b"GET / HTTP/1.0\r\n\r\n").unwrap();
        let a = read_answer(&mut s).unwrap();
        assert!(!a.ok);
        assert!(
            a.text.contains("bad magic") || a.text.contains("not available"),
            "{}",
            a.text
        );
        drop(sock);
        assert!(!path.exists(), "the socket file is removed with the server");
        match request(&path, &ControlRequest::status(), Duration::from_millis(200)) {
            Err(ClientError::NotServed(p, _)) => assert_eq!(p, path),
            other => panic!("expected NotServed, got {other:?}"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
