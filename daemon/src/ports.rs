//! The daemon's iceoryx2 ports, and the RT loop's port boundary ([`LoopPorts`]).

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
use std::cell::Cell;
use std::time::Duration;

/// The RT loop's boundary to the HAL and the clock (ros2_control's "read/write" hardware
/// interface): state samples and the joint list in, commands out, time. The daemon runs the
/// loop over [`RtPorts`] (iceoryx2, `CLOCK_MONOTONIC`); replay and fuzzing over
/// [`MemoryPorts`] (in memory, a virtual clock); unit tests over fake ports with a fake clock, so
/// watchdog timing is exact to the nanosecond. The other two directions —
/// control requests in, acknowledgements/timing/telemetry and status out — are lock-free rings
/// and atomics ([`crate::rt_loop::RtChannels`], [`crate::shared::Shared`]), the same in tests
/// and in the daemon.
///
/// Every method is called on the RT thread: none may allocate, lock or log; only the wait
/// methods may block.
///
/// One exception, iceoryx2's and not removable from here: when a new subscriber of the
/// commands or a new listener of the command event connects (a monitor, a recorder, a lockstep
/// HAL), the publisher's or notifier's next send on this thread opens the connection to it —
/// measured in `tests/rt_no_alloc.rs`: 20 allocations for a command subscriber, 89 for a
/// command-event listener, in that one cycle, then none. iceoryx2 0.10 updates a port's
/// connections only inside its own `send`/`notify` (or `update_connections`, on the same
/// port); the `ipc` service's ports are single-threaded, and the thread-safe variant would put
/// a mutex on every send instead. The cost is bounded: once per connecting port, at most the
/// services' subscriber/listener limits (4 command subscribers, 8 listeners). Subscribers of
/// the state, status and telemetry (`chironctl`, monitors) cost the RT thread nothing.
pub trait LoopPorts {
    /// The monotonic clock of every stamp in the contract (`CLOCK_MONOTONIC`), ns.
    fn now_ns(&self) -> u64;
    /// Sleeps until `t_ns` on [`LoopPorts::now_ns`]'s clock (returns at once for a past time).
    fn sleep_until(&mut self, t_ns: u64);
    /// Drains the state samples received, keeping the newest in `state`; true when there was
    /// at least one.
    fn take_newest_state(&mut self, state: &mut RobotState) -> bool;
    /// Drains the joint lists received, keeping the newest in `list`.
    fn take_joint_list(&mut self, list: &mut JointList);
    /// Waits at most `timeout` for the HAL's "state published" event.
    fn wait_state_event(&mut self, timeout: Duration);
    /// Consumes a pending "state published" event without waiting (after a spin found the
    /// sample first).
    fn clear_state_event(&mut self);
    /// Publishes `command` (dropped when no sample can be loaned) and notifies the HAL.
    fn publish_command(&mut self, command: &JointCommand);
}

/// A state offered to [`MemoryPorts`], waiting for the loop.
#[derive(Clone, Copy)]
struct OfferedState {
    arrival_ns: u64,
    taken_ns: u64,
    state: RobotState,
}

/// [`LoopPorts`] in memory on a virtual clock: the HAL side is this type's own methods. One
/// state waits at a time; the loop sees it once the clock reaches its arrival, and taking it
/// moves the clock to the time given for that (a recorded publish stamp, or a fixed compute
/// time). Waits advance the clock instead of sleeping, an empty poll costs 1 µs. No shared
/// memory, no system call, no allocation: deterministic, for replaying a recording
/// (tools/replay) and fuzzing the cycle (tests/fuzz) at memory speed.
pub struct MemoryPorts {
    now: Cell<u64>,
    pending: Option<OfferedState>,
    list: Option<JointList>,
    sent: Option<JointCommand>,
}

impl MemoryPorts {
    /// Ports whose clock starts at `now_ns` (ns, the clock of the states' stamps).
    pub fn new(now_ns: u64) -> Self {
        MemoryPorts {
            now: Cell::new(now_ns),
            pending: None,
            list: None,
            sent: None,
        }
    }

    /// Offers `state`, replacing one not taken yet: the loop sees it once the clock reaches
    /// `arrival_ns`; taking it moves the clock to `taken_ns` (never back).
    pub fn offer_state(&mut self, state: RobotState, arrival_ns: u64, taken_ns: u64) {
        self.pending = Some(OfferedState {
            arrival_ns,
            taken_ns,
            state,
        });
    }

    /// True while the offered state has not been taken.
    pub fn state_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// The joint list the loop takes at its next poll; `None` withdraws one not taken yet.
    pub fn set_joint_list(&mut self, list: Option<JointList>) {
        self.list = list;
    }

    /// The last command the loop published since the previous call, if any.
    pub fn take_command(&mut self) -> Option<JointCommand> {
        self.sent.take()
    }
}

impl LoopPorts for MemoryPorts {
    fn now_ns(&self) -> u64 {
        self.now.get()
    }
    fn sleep_until(&mut self, t_ns: u64) {
        self.now.set(self.now.get().max(t_ns));
    }
    fn take_newest_state(&mut self, state: &mut RobotState) -> bool {
        match self.pending {
            Some(p) if p.arrival_ns <= self.now.get() => {
                *state = p.state;
                self.now.set(self.now.get().max(p.taken_ns));
                self.pending = None;
                true
            }
            other => {
                // an empty poll takes time (a spinning wait reaches its end), never past the
                // next arrival
                let now = self.now.get();
                let step = other.map_or(1_000, |p| (p.arrival_ns - now).min(1_000));
                self.now.set(now + step);
                false
            }
        }
    }
    fn take_joint_list(&mut self, list: &mut JointList) {
        if let Some(l) = self.list.take() {
            *list = l;
        }
    }
    fn wait_state_event(&mut self, timeout: Duration) {
        let end = self.now.get().saturating_add(timeout.as_nanos() as u64);
        let t = match self.pending {
            Some(p) if p.arrival_ns <= end => self.now.get().max(p.arrival_ns),
            _ => end,
        };
        self.now.set(t);
    }
    fn clear_state_event(&mut self) {}
    fn publish_command(&mut self, command: &JointCommand) {
        self.sent = Some(*command);
    }
}

impl LoopPorts for RtPorts {
    fn now_ns(&self) -> u64 {
        chiron_rt::clock::monotonic_ns()
    }

    fn sleep_until(&mut self, t_ns: u64) {
        chiron_rt::clock::sleep_until(t_ns);
    }

    fn take_newest_state(&mut self, state: &mut RobotState) -> bool {
        let mut got = false;
        while let Ok(Some(sample)) = self.state.receive() {
            *state = *sample.payload();
            got = true;
        }
        got
    }

    fn take_joint_list(&mut self, list: &mut JointList) {
        while let Ok(Some(sample)) = self.joints.receive() {
            *list = *sample.payload();
        }
    }

    fn wait_state_event(&mut self, timeout: Duration) {
        service::wait_event(&self.state_event, timeout);
    }

    fn clear_state_event(&mut self) {
        let _ = self.state_event.try_wait(|_| {});
    }

    fn publish_command(&mut self, command: &JointCommand) {
        if let Ok(sample) = self.command.loan_uninit() {
            let _ = sample.write_payload(*command).send();
        }
        let _ = self.command_event.notify();
    }
}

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
            .buffer_size(service::LOOP_BUFFER)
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
