//! systemd notification (`sd_notify`) without libsystemd: one datagram to `$NOTIFY_SOCKET`
//! (a path, or an abstract socket when it starts with `@`). Silent no-op when not under systemd.

use std::os::unix::net::UnixDatagram;

/// A connection to systemd's notification socket, if there is one.
pub struct Notifier {
    socket: Option<(UnixDatagram, String)>,
}

impl Notifier {
    /// Reads `$NOTIFY_SOCKET`; without it every call does nothing.
    pub fn from_env() -> Self {
        let socket = std::env::var("NOTIFY_SOCKET")
            .ok()
            .filter(|s| !s.is_empty())
            .and_then(|path| {
                let sock = UnixDatagram::unbound().ok()?;
                Some((sock, path))
            });
        Notifier { socket }
    }

    /// True when a notification socket is configured.
    pub fn enabled(&self) -> bool {
        self.socket.is_some()
    }

    /// Sends one notification (e.g. `READY=1`, `WATCHDOG=1`, `STATUS=...`).
    pub fn notify(&self, message: &str) -> std::io::Result<()> {
        let Some((sock, path)) = &self.socket else {
            return Ok(());
        };
        if let Some(name) = path.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
            sock.send_to_addr(message.as_bytes(), &addr).map(|_| ())
        } else {
            sock.send_to(message.as_bytes(), path).map(|_| ())
        }
    }

    /// The watchdog interval systemd asked for (`$WATCHDOG_USEC`), if any.
    pub fn watchdog_interval() -> Option<std::time::Duration> {
        let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
        if let Ok(pid) = std::env::var("WATCHDOG_PID")
            && pid.parse::<u32>().ok() != Some(std::process::id())
        {
            return None;
        }
        Some(std::time::Duration::from_micros(usec))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datagrams_reach_a_path_socket() {
        let dir = std::env::temp_dir().join(format!("chiron-notify-test-{}", std::process::id()));
        let _ = std::fs::remove_file(&dir);
        let server = UnixDatagram::bind(&dir).unwrap();
        let n = Notifier {
            socket: Some((UnixDatagram::unbound().unwrap(), dir.display().to_string())),
        };
        n.notify("READY=1").unwrap();
        let mut buf = [0u8; 64];
        let len = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1");
        let _ = std::fs::remove_file(&dir);
    }

    #[test]
    fn without_socket_it_is_a_no_op() {
        let n = Notifier { socket: None };
        assert!(!n.enabled());
        n.notify("READY=1").unwrap();
    }
}
