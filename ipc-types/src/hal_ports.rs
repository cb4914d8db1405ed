//! The HAL end of the iceoryx2 services: state out (+ event), command in (+ event), joint list
//! and status out. Every HAL process opens them through [`HalPorts`]; so do tests and benches
//! that play the HAL against a real `chirond` (without linking the HAL runtime).

use crate::service::{self, Ipc, OpenError};
use crate::{HalStatus, JointCommand, JointList, RobotState, ServiceNames};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::BackpressureStrategy;
use std::time::Duration;

/// Why the HAL's ports could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum PortsError {
    /// A service could not be opened or created.
    #[error(transparent)]
    Open(#[from] OpenError),
    /// The single state-publisher slot is taken.
    #[error("another HAL already publishes on '{0}' (only one HAL may run per service prefix)")]
    AnotherHal(String),
    /// A port could not be created.
    #[error("cannot create a port on '{service}': {reason}")]
    Port {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// Every port a HAL uses. Dropping it releases the shared memory.
pub struct HalPorts {
    state: Publisher<Ipc, RobotState, ()>,
    state_event: Notifier<Ipc>,
    command: Subscriber<Ipc, JointCommand, ()>,
    command_event: Listener<Ipc>,
    joints: Publisher<Ipc, JointList, ()>,
    status: Publisher<Ipc, HalStatus, ()>,
    // The node last: ports must drop before it.
    _node: Node<Ipc>,
}

fn port_err(service: &str, e: impl std::fmt::Debug) -> PortsError {
    PortsError::Port {
        service: service.to_string(),
        reason: format!("{e:?}"),
    }
}

impl HalPorts {
    /// Opens (or creates) every HAL service under `names`.
    pub fn open(names: &ServiceNames, node_name: &str) -> Result<Self, PortsError> {
        let node = service::create_node(node_name)?;
        let state_svc = service::state(&node, names)?;
        let state = state_svc
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| match e {
                iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers => {
                    PortsError::AnotherHal(names.state.clone())
                }
                e => port_err(&names.state, e),
            })?;
        let state_event = service::event(&node, &names.state_event)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(&names.state_event, e))?;
        let command = service::command(&node, names)?
            .subscriber_builder()
            .buffer_size(service::LOOP_BUFFER)
            .create()
            .map_err(|e| port_err(&names.command, e))?;
        let command_event = service::event(&node, &names.command_event)?
            .listener_builder()
            .create()
            .map_err(|e| port_err(&names.command_event, e))?;
        let joints = service::joints(&node, names)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| port_err(&names.joints, e))?;
        let status = service::hal_status(&node, names)?
            .publisher_builder()
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| port_err(&names.hal_status, e))?;
        Ok(HalPorts {
            state,
            state_event,
            command,
            command_event,
            joints,
            status,
            _node: node,
        })
    }

    /// Publishes one state sample (a copy into shared memory) and notifies the daemon.
    /// Never blocks; a failure is returned for counting.
    pub fn publish_state(&self, state: &RobotState) -> bool {
        let sent = match self.state.loan_uninit() {
            Ok(sample) => sample.write_payload(*state).send().is_ok(),
            Err(_) => false,
        };
        let _ = self.state_event.notify();
        sent
    }

    /// Publishes the joint list (history 1: late readers get it).
    pub fn publish_joints(&self, list: &JointList) {
        if let Ok(sample) = self.joints.loan_uninit() {
            let _ = sample.write_payload(*list).send();
        }
    }

    /// Publishes the HAL counters.
    pub fn publish_status(&self, status: &HalStatus) {
        if let Ok(sample) = self.status.loan_uninit() {
            let _ = sample.write_payload(*status).send();
        }
    }

    /// Drains every command received since the last call; calls `f` with each, oldest first.
    pub fn drain_commands(&self, mut f: impl FnMut(&JointCommand)) {
        while let Ok(Some(sample)) = self.command.receive() {
            f(sample.payload());
        }
    }

    /// Waits up to `timeout` for a "command published" event (lockstep). Returns true if one came.
    pub fn wait_command_event(&self, timeout: Duration) -> bool {
        crate::service::wait_event(&self.command_event, timeout)
    }
}
