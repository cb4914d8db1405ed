//! Opening Chiron's iceoryx2 services with the quality-of-service settings both sides agree on.
//!
//! iceoryx2 refuses to open a service whose settings differ from those it was created with, so
//! every process opens every service through these functions and never with its own settings.

use crate::{
    DaemonStatus, HalStatus, JointCommand, JointList, RobotState, ServiceNames, SimDisturbance,
    Telemetry,
};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

/// The iceoryx2 service flavour Chiron uses: inter-process, shared memory.
pub type Ipc = ipc::Service;
/// A publish-subscribe service of payload `T`.
pub type PubSub<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
/// An event service.
pub type Event = event::PortFactory<Ipc>;

/// Error opening a service, with the service name.
#[derive(Debug)]
pub struct OpenError {
    /// The service that failed.
    pub service: String,
    /// iceoryx2's reason.
    pub reason: String,
}

impl std::fmt::Display for OpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cannot open iceoryx2 service '{}': {}",
            self.service, self.reason
        )
    }
}

impl std::error::Error for OpenError {}

fn service_name(name: &str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|e| OpenError {
        service: name.to_string(),
        reason: format!("{e:?}"),
    })
}

fn fail(name: &str, e: impl std::fmt::Debug) -> OpenError {
    OpenError {
        service: name.to_string(),
        reason: format!("{e:?}"),
    }
}

/// Environment variable naming the directory iceoryx2 keeps its node and service files and its
/// sockets in (iceoryx2's `global.root-path`), e.g. `/run/chiron/iceoryx2` under systemd. Unset:
/// iceoryx2's own configuration lookup and defaults (`/tmp/iceoryx2`).
///
/// Every Chiron process that must meet the daemon (HAL, daemon, monitors) needs the same value.
/// When it is set, iceoryx2's shared-memory names also get the prefix [`IPC_ROOT_SHM_PREFIX`]
/// instead of iceoryx2's `iox2_`, so Chiron never shares iceoryx2's global management segment
/// (one per prefix, whatever the root path) with other iceoryx2 users on the machine.
pub const IPC_ROOT_ENV: &str = "CHIRON_IPC_ROOT";

/// iceoryx2's file prefix (`global.prefix`: shared memory in `/dev/shm` has no directory, so
/// only its name separates installations) when [`IPC_ROOT_ENV`] is set.
pub const IPC_ROOT_SHM_PREFIX: &str = "chiron_";

/// The iceoryx2 configuration Chiron's nodes use when [`IPC_ROOT_ENV`] is set: iceoryx2's
/// defaults with that root path and [`IPC_ROOT_SHM_PREFIX`]. `Ok(None)`: not set.
///
/// iceoryx2 0.10 has no run-time knob for file permissions: its files and shared memory are
/// owner-only (0600/0400, directories 0750), so only processes of the user that created them
/// can use them (see README "Users and permissions"). The root path's own directory decides
/// who can even look.
pub fn ipc_config() -> Result<Option<&'static Config>, OpenError> {
    static CONFIG: std::sync::OnceLock<Result<Option<Config>, String>> = std::sync::OnceLock::new();
    let made = CONFIG.get_or_init(|| {
        let Some(root) = std::env::var_os(IPC_ROOT_ENV) else {
            return Ok(None);
        };
        let root = root
            .into_string()
            .map_err(|r| format!("{IPC_ROOT_ENV}={r:?} is not UTF-8"))?;
        if !root.starts_with('/') {
            return Err(format!("{IPC_ROOT_ENV}='{root}' must be an absolute path"));
        }
        let with_slash = if root.ends_with('/') {
            root.clone()
        } else {
            format!("{root}/")
        };
        let path = Path::new(with_slash.as_bytes())
            .map_err(|e| format!("{IPC_ROOT_ENV}='{root}' is not a valid path ({e:?})"))?;
        let mut cfg = Config::default();
        cfg.global.set_root_path(&path);
        cfg.global.prefix = FileName::new(IPC_ROOT_SHM_PREFIX.as_bytes())
            .map_err(|e| format!("bad iceoryx2 prefix ({e:?})"))?;
        Ok(Some(cfg))
    });
    match made {
        Ok(c) => Ok(c.as_ref()),
        Err(e) => Err(OpenError {
            service: IPC_ROOT_ENV.to_string(),
            reason: e.clone(),
        }),
    }
}

/// Checks that this process may use the iceoryx2 root path `root` (its parent must be
/// searchable and writable, or the directory itself exist and be so), and says in plain words
/// why not: iceoryx2 only reports "insufficient permissions" for a file deep inside.
fn check_root_access(root: &str) -> Result<(), String> {
    let dir = std::path::Path::new(root);
    let probe = if dir.exists() {
        dir
    } else {
        match dir.parent() {
            Some(p) => p,
            None => return Ok(()),
        }
    };
    // A root path that does not exist yet (or cannot even be looked at) is created by
    // iceoryx2, so its parent must be usable.
    let c = std::ffi::CString::new(probe.as_os_str().as_encoded_bytes())
        .map_err(|_| format!("{root}: path contains a NUL byte"))?;
    // SAFETY: a valid NUL-terminated path; access(2) only reads it.
    let rc = unsafe { libc::access(c.as_ptr(), libc::R_OK | libc::W_OK | libc::X_OK) };
    if rc == 0 {
        return Ok(());
    }
    let err = std::io::Error::last_os_error();
    if !matches!(err.raw_os_error(), Some(libc::EACCES) | Some(libc::EPERM)) {
        return Err(format!(
            "the iceoryx2 root path {root} ({IPC_ROOT_ENV}) is not usable: {}: {err}",
            probe.display()
        ));
    }
    // SAFETY: getuid never fails.
    let uid = unsafe { libc::getuid() };
    Err(format!(
        "the iceoryx2 root path {root} ({IPC_ROOT_ENV}) is not usable by uid {uid}: {}: {err}. \
         Chiron's shared memory belongs to the user chirond and the HALs run as (user chiron \
         under systemd); other users reach the daemon only through its control socket, as \
         members of group chiron",
        probe.display()
    ))
}

/// Creates a node with iceoryx2's own signal handling disabled (signal-hook owns SIGINT/SIGTERM).
/// Creating a node also removes the resources of dead nodes (a killed peer). With
/// [`IPC_ROOT_ENV`] set, the node uses that root path ([`ipc_config`]); a root path this
/// process may not use is refused here with a message naming the path and the user.
pub fn create_node(name: &str) -> Result<Node<Ipc>, OpenError> {
    // iceoryx2 warns on every start that it runs on its built-in defaults (Chiron ships no
    // iceoryx2.toml on purpose); keep its log to errors unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let node_name = NodeName::new(name).map_err(|e| fail(name, e))?;
    let builder = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled);
    let builder = match ipc_config()? {
        Some(cfg) => {
            let root = cfg.global.root_path().to_string();
            check_root_access(root.trim_end_matches('/')).map_err(|reason| OpenError {
                service: name.to_string(),
                reason,
            })?;
            builder.config(cfg)
        }
        None => builder,
    };
    builder.create::<Ipc>().map_err(|e| fail(name, e))
}

/// Quality of service of a publish-subscribe service (always with safe overflow: a slow or
/// dead reader never blocks a writer, and readers find the newest samples).
#[derive(Debug, Clone, Copy)]
struct Qos {
    publishers: usize,
    subscribers: usize,
    history: usize,
    buffer: usize,
    borrowed: usize,
}

impl Qos {
    /// A status: one publisher, up to 8 readers, the newest sample kept for a late reader
    /// (history 1).
    const STATUS: Qos = Qos {
        publishers: 1,
        subscribers: 8,
        history: 1,
        buffer: 2,
        borrowed: 1,
    };

    /// A stream from one publisher to up to `subscribers` readers: no history, `buffer`
    /// samples waiting per reader, 2 loaned at a time.
    const fn stream(subscribers: usize, buffer: usize) -> Qos {
        Qos {
            publishers: 1,
            subscribers,
            history: 0,
            buffer,
            borrowed: 2,
        }
    }
}

fn pubsub<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    node: &Node<Ipc>,
    name: &str,
    q: Qos,
) -> Result<PubSub<T>, OpenError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers)
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.borrowed)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| fail(name, e))
}

/// A subscriber of `service` with the service's buffer; `what` names it in the error.
pub fn subscribe<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    service: &PubSub<T>,
    what: &str,
) -> Result<iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>, OpenError> {
    service
        .subscriber_builder()
        .create()
        .map_err(|e| fail(&format!("{what} (subscriber)"), e))
}

/// Buffer of the control loop's own readers of states and commands (the daemon's RT thread,
/// the HAL), samples: small, with safe overflow, so that after a stall they find the newest
/// sample at once (`subscriber_builder().buffer_size(LOOP_BUFFER)`).
pub const LOOP_BUFFER: usize = 4;

/// Buffer of every other reader of states and commands (recorder, bridge, tests), samples:
/// 256 ms at 2 ms, so that a recorder stalled by the machine for tens of ms loses nothing
/// (with 4, a monitor stalled 8 ms lost states). The default of a subscriber that asks for
/// no size.
pub const RECORDER_BUFFER: usize = 128;

/// Robot state, HAL → daemon: one publisher (one HAL), safe overflow so a slow reader never
/// blocks the HAL; the daemon reads with [`LOOP_BUFFER`], others with [`RECORDER_BUFFER`].
pub fn state(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<RobotState>, OpenError> {
    pubsub(node, &names.state, Qos::stream(8, RECORDER_BUFFER))
}

/// Joint commands, daemon → HAL: exactly one publisher (one commander); the HAL reads with
/// [`LOOP_BUFFER`], others with [`RECORDER_BUFFER`].
pub fn command(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<JointCommand>, OpenError> {
    pubsub(node, &names.command, Qos::stream(4, RECORDER_BUFFER))
}

/// The HAL's joint list, with history 1 so a reader that starts later still gets it.
pub fn joints(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<JointList>, OpenError> {
    pubsub(node, &names.joints, Qos::STATUS)
}

/// HAL counters, with history 1.
pub fn hal_status(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<HalStatus>, OpenError> {
    pubsub(node, &names.hal_status, Qos::STATUS)
}

/// Daemon status, with history 1.
pub fn daemon_status(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<PubSub<DaemonStatus>, OpenError> {
    pubsub(node, &names.daemon_status, Qos::STATUS)
}

/// Control telemetry, one sample per cycle; a recorder that falls behind loses the oldest.
pub fn telemetry(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<Telemetry>, OpenError> {
    pubsub(node, &names.telemetry, Qos::stream(4, 1024))
}

/// Control requests the daemon applied (one sample per applied request); a recorder that
/// falls behind loses the oldest.
pub fn applied_requests(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<PubSub<crate::AppliedRequest>, OpenError> {
    pubsub(node, &names.applied_requests, Qos::stream(4, 256))
}

/// An event service (state_event or command_event).
pub fn event(node: &Node<Ipc>, name: &str) -> Result<Event, OpenError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(4)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| fail(name, e))
}

/// Waits until `fd` is readable or `timeout` passes (`ppoll`, whose timeout is a
/// high-resolution timer); true if readable, false on timeout or an interrupting signal.
pub fn wait_readable(
    fd: std::os::fd::RawFd,
    timeout: std::time::Duration,
) -> std::io::Result<bool> {
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `pfd` and `ts` are valid for the duration of the call; one descriptor is passed;
    // a null signal mask leaves the mask unchanged.
    let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if r < 0 {
        let e = std::io::Error::last_os_error();
        return if e.kind() == std::io::ErrorKind::Interrupted {
            Ok(false)
        } else {
            Err(e)
        };
    }
    Ok(r > 0)
}

/// Waits until `listener` has an event or `timeout` passes, then drains its events; returns
/// true if any arrived.
///
/// iceoryx2 0.10's own `Listener::timed_wait` rounds timeouts up to ~10 ms on this kind of
/// machine (measured: a 0.5 ms timeout returned after 10.4 ms on average), far too coarse for a
/// 2 ms watchdog. This polls the listener's file descriptor with `ppoll`, whose timeout is a
/// high-resolution timer, and uses iceoryx2 only to drain.
pub fn wait_event(
    listener: &iceoryx2::port::listener::Listener<Ipc>,
    timeout: std::time::Duration,
) -> bool {
    use iceoryx2::prelude::FileDescriptorBased;
    // SAFETY: the descriptor belongs to `listener`, which outlives this call; we only poll it.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    if !matches!(wait_readable(fd, timeout), Ok(true)) {
        return false;
    }
    matches!(listener.try_wait(|_| {}), Ok(n) if n > 0)
}

/// Requests one client may have waiting for their answer at a time: a script schedules its
/// requests ahead of time ([`crate::control::ControlRequest::apply_at_s`]) and each stays
/// outstanding until the RT thread applies it. The daemon's RT thread holds as many.
pub const MAX_PENDING_CONTROL_REQUESTS: usize = 64;

/// The control service: request-response, one server (the daemon), a few clients.
pub type Control = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    crate::control::ControlRequest,
    (),
    crate::control::ControlResponse,
    (),
>;

/// Opens the control service.
pub fn control(node: &Node<Ipc>, names: &ServiceNames) -> Result<Control, OpenError> {
    node.service_builder(&service_name(&names.control)?)
        .request_response::<crate::control::ControlRequest, crate::control::ControlResponse>()
        .max_servers(1)
        .max_clients(8)
        .max_active_requests_per_client(MAX_PENDING_CONTROL_REQUESTS)
        .max_response_buffer_size(2)
        .open_or_create()
        .map_err(|e| fail(&names.control, e))
}

/// Run-time disturbances for the simulator (`chironctl push` → `chiron-sim-hal`).
pub fn sim_disturbance(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<PubSub<SimDisturbance>, OpenError> {
    pubsub(
        node,
        &names.sim_disturbance,
        Qos {
            publishers: 4,
            subscribers: 2,
            history: 0,
            buffer: 4,
            borrowed: 1,
        },
    )
}
