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

/// Creates a node with iceoryx2's own signal handling disabled (signal-hook owns SIGINT/SIGTERM).
/// Creating a node also removes the resources of dead nodes (a killed peer).
pub fn create_node(name: &str) -> Result<Node<Ipc>, OpenError> {
    // iceoryx2 warns on every start that it runs on its built-in defaults (Chiron ships no
    // iceoryx2.toml on purpose); keep its log to errors unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let node_name = NodeName::new(name).map_err(|e| fail(name, e))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| fail(name, e))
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

/// Robot state, HAL → daemon: one publisher (one HAL), small buffer, safe overflow so a slow
/// reader never blocks the HAL and always finds the newest samples.
pub fn state(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<RobotState>, OpenError> {
    pubsub(
        node,
        &names.state,
        Qos {
            publishers: 1,
            subscribers: 8,
            history: 0,
            buffer: 4,
            borrowed: 2,
        },
    )
}

/// Joint commands, daemon → HAL: exactly one publisher (one commander).
pub fn command(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<JointCommand>, OpenError> {
    pubsub(
        node,
        &names.command,
        Qos {
            publishers: 1,
            subscribers: 4,
            history: 0,
            buffer: 4,
            borrowed: 2,
        },
    )
}

/// The HAL's joint list, with history 1 so a reader that starts later still gets it.
pub fn joints(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<JointList>, OpenError> {
    pubsub(
        node,
        &names.joints,
        Qos {
            publishers: 1,
            subscribers: 8,
            history: 1,
            buffer: 2,
            borrowed: 1,
        },
    )
}

/// HAL counters, with history 1.
pub fn hal_status(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<HalStatus>, OpenError> {
    pubsub(
        node,
        &names.hal_status,
        Qos {
            publishers: 1,
            subscribers: 8,
            history: 1,
            buffer: 2,
            borrowed: 1,
        },
    )
}

/// Daemon status, with history 1.
pub fn daemon_status(
    node: &Node<Ipc>,
    names: &ServiceNames,
) -> Result<PubSub<DaemonStatus>, OpenError> {
    pubsub(
        node,
        &names.daemon_status,
        Qos {
            publishers: 1,
            subscribers: 8,
            history: 1,
            buffer: 2,
            borrowed: 1,
        },
    )
}

/// Control telemetry, one sample per cycle; a recorder that falls behind loses the oldest.
pub fn telemetry(node: &Node<Ipc>, names: &ServiceNames) -> Result<PubSub<Telemetry>, OpenError> {
    pubsub(
        node,
        &names.telemetry,
        Qos {
            publishers: 1,
            subscribers: 4,
            history: 0,
            buffer: 1024,
            borrowed: 2,
        },
    )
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
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if rc <= 0 {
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
