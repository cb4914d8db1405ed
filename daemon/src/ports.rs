//! The daemon's iceoryx2 ports.

use chiron_ipc_types::service::{self, Ipc, OpenError};
use chiron_ipc_types::{
    DaemonStatus, HalStatus, JointCommand, JointList, RobotState, ServiceNames, Telemetry,
};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::BackpressureStrategy;

/// Why the daemon's ports could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum PortsError {
    /// A service could not be opened or created.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// Another process already publishes commands.
    #[error(
        "another commander already publishes joint commands on '{0}': exactly one chirond may command a robot (stop the other one first)"
    )]
    AnotherCommander(String),
    /// A port could not be created.
    #[error("cannot create a port on '{service}': {reason}")]
    Port {
        /// Service.
        service: String,
        /// Reason.
        reason: String,
    },
}

fn port_err(service: &str, e: impl std::fmt::Debug) -> PortsError {
    PortsError::Port {
        service: service.to_string(),
        reason: format!("{e:?}"),
    }
}

/// Ports of the RT thread.
pub struct RtPorts {
    /// State samples in.
    pub state: Subscriber<Ipc, RobotState, ()>,
    /// State events in.
    pub state_event: Listener<Ipc>,
    /// Commands out.
    pub command: Publisher<Ipc, JointCommand, ()>,
    /// Command events out (lockstep HALs wait on it).
    pub command_event: Notifier<Ipc>,
    /// The HAL's joint list.
    pub joints: Subscriber<Ipc, JointList, ()>,
    _node: Node<Ipc>,
}

impl RtPorts {
    /// Opens the RT ports. The command publisher is the single commander slot.
    pub fn open(names: &ServiceNames) -> Result<Self, PortsError> {
        let node = service::create_node("chirond-rt")?;
        let state = service::state(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(&names.state, e))?;
        let state_event = service::event(&node, &names.state_event)?
            .listener_builder()
            .create()
            .map_err(|e| port_err(&names.state_event, e))?;
        let command = service::command(&node, names)?
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    PortsError::AnotherCommander(names.command.clone())
                }
                e => port_err(&names.command, e),
            })?;
        let command_event = service::event(&node, &names.command_event)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(&names.command_event, e))?;
        let joints = service::joints(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(&names.joints, e))?;
        Ok(RtPorts {
            state,
            state_event,
            command,
            command_event,
            joints,
            _node: node,
        })
    }
}

/// Ports of the non-RT thread.
pub struct NrtPorts {
    /// Daemon status out.
    pub status: Publisher<Ipc, DaemonStatus, ()>,
    /// Telemetry out.
    pub telemetry: Publisher<Ipc, Telemetry, ()>,
    /// HAL status in.
    pub hal_status: Subscriber<Ipc, HalStatus, ()>,
    /// The HAL's joint list (to name joints in error messages).
    pub joints: Subscriber<Ipc, JointList, ()>,
    _node: Node<Ipc>,
}

impl NrtPorts {
    /// Opens the non-RT ports.
    pub fn open(names: &ServiceNames) -> Result<Self, PortsError> {
        let node = service::create_node("chirond-nrt")?;
        let status = service::daemon_status(&node, names)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| port_err(&names.daemon_status, e))?;
        let telemetry = service::telemetry(&node, names)?
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| port_err(&names.telemetry, e))?;
        let hal_status = service::hal_status(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(&names.hal_status, e))?;
        let joints = service::joints(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| port_err(&names.joints, e))?;
        Ok(NrtPorts {
            status,
            telemetry,
            hal_status,
            joints,
            _node: node,
        })
    }
}
