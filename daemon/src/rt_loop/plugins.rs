//! The plugin host: the configured plugins in configuration order, their life cycle
//! (start when wanted and the joints are healthy, run, stop, fail) and the routing of run-time
//! requests to them. What a failure or a trip means for the robot (every plugin stops, the
//! daemon holds) is the loop's decision, from the [`CycleOutcome`].

use crate::plugin::{CycleInput, Dynamics, Plugin, PluginRequest, PluginState, RunError};
use crate::shared::Shared;
use chiron_ipc_types::{JointSetpoint, Telemetry};
use std::sync::atomic::Ordering;

/// One configured plugin.
pub struct PluginSlot {
    /// Instance name (config key).
    pub name: String,
    /// The plugin.
    pub plugin: Box<dyn Plugin>,
    /// Life-cycle state.
    pub state: PluginState,
    /// Start on the next cycle with a mapped HAL.
    pub want_running: bool,
    /// Started by itself on every new HAL epoch (and after a reset).
    pub autostart: bool,
}

/// What the plugins did in one cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleOutcome {
    /// A plugin started, failed or tripped (its state changed).
    pub changed: bool,
    /// A plugin failed to start or failed its cycle.
    pub failed: bool,
    /// A plugin's safety limit tripped.
    pub tripped: bool,
}

/// The configured plugins.
pub struct PluginHost {
    slots: Vec<PluginSlot>,
}

impl PluginHost {
    /// Hosts `slots` (configuration order: a later plugin's set-point for a joint overrides an
    /// earlier one's).
    pub fn new(slots: Vec<PluginSlot>) -> Self {
        PluginHost { slots }
    }

    /// The plugin of configuration index `i`.
    pub fn get_mut(&mut self, i: usize) -> Option<&mut PluginSlot> {
        self.slots.get_mut(i)
    }

    /// The plugins in configuration order.
    pub fn iter(&self) -> impl Iterator<Item = &PluginSlot> {
        self.slots.iter()
    }

    /// Any plugin runs or is about to start.
    pub fn any_active(&self) -> bool {
        self.slots
            .iter()
            .any(|s| s.state == PluginState::Running || s.want_running)
    }

    /// Any plugin runs.
    pub fn any_running(&self) -> bool {
        self.slots.iter().any(|s| s.state == PluginState::Running)
    }

    /// A running or starting plugin needs [`Dynamics`] this cycle.
    pub fn wants_dynamics(&self) -> bool {
        self.slots.iter().any(|s| {
            (s.state == PluginState::Running || s.want_running) && s.plugin.needs_dynamics()
        })
    }

    /// A running plugin needs a valid IMU reading.
    pub fn running_needs_imu(&self) -> bool {
        self.slots
            .iter()
            .any(|s| s.state == PluginState::Running && s.plugin.needs_imu())
    }

    /// No plugin starts (a fault: nothing resumes by itself).
    pub fn cancel_starts(&mut self) {
        for slot in &mut self.slots {
            slot.want_running = false;
        }
    }

    /// The autostart plugins that do not run start on the next cycle (a reset).
    pub fn want_autostart(&mut self) {
        for slot in &mut self.slots {
            if slot.autostart && slot.state != PluginState::Running {
                slot.want_running = true;
            }
        }
    }

    /// A new HAL: every plugin forgets the old one; the autostart ones start, the others wait
    /// for a request. (Call after [`PluginHost::stop_running`].)
    pub fn new_epoch(&mut self) {
        for slot in &mut self.slots {
            slot.plugin.reset();
            slot.want_running = slot.autostart;
        }
    }

    /// Stops every running plugin; none restarts by itself.
    pub fn stop_running(&mut self) {
        for slot in &mut self.slots {
            if slot.state == PluginState::Running {
                slot.plugin.stop();
                slot.state = PluginState::Stopped;
            }
        }
    }

    /// Publishes the plugins' states for the non-RT side.
    pub fn publish_states(&self, shared: &Shared) {
        for (i, slot) in self
            .slots
            .iter()
            .enumerate()
            .take(shared.plugin_states.len())
        {
            shared.plugin_states[i].store(slot.state as u32, Ordering::Relaxed);
        }
    }

    /// Routes a run-time request: every plugin that understands it gets it (a stopped one
    /// keeps it for when it starts); accepted when any of them accepts it, else the first
    /// refusal's reason.
    pub fn handle(&mut self, req: &PluginRequest) -> Result<(), &'static str> {
        let mut result = Err("no configured plugin accepts this request");
        for slot in &mut self.slots {
            match (slot.plugin.handle(req), result) {
                (Some(Ok(())), _) => result = Ok(()),
                (Some(Err(e)), Err(_)) => result = Err(e),
                _ => {}
            }
        }
        result
    }

    /// One cycle of the plugins: those that want to start start (unless `joints_unhealthy`),
    /// the running ones write their set-points into `out` (model order) and their telemetry.
    /// A plugin that fails to start, fails its cycle or trips is marked failed and stopped.
    pub fn run_cycle(
        &mut self,
        input: &CycleInput,
        dynamics: &mut Dynamics,
        out: &mut [JointSetpoint],
        telemetry: &mut Telemetry,
        joints_unhealthy: bool,
    ) -> CycleOutcome {
        let mut o = CycleOutcome::default();
        for slot in &mut self.slots {
            if slot.want_running && slot.state != PluginState::Running && !joints_unhealthy {
                slot.want_running = false;
                slot.state = match slot.plugin.start(input, dynamics) {
                    Ok(()) => PluginState::Running,
                    Err(_) => {
                        o.failed = true;
                        PluginState::Failed
                    }
                };
                o.changed = true;
            }
            if slot.state == PluginState::Running {
                match slot.plugin.run(input, dynamics, out) {
                    Ok(()) => slot.plugin.telemetry(telemetry),
                    Err(RunError::Failed(_)) => {
                        slot.plugin.stop();
                        slot.state = PluginState::Failed;
                        o.failed = true;
                        o.changed = true;
                    }
                    Err(RunError::SafetyTrip(_)) => {
                        slot.plugin.stop();
                        slot.state = PluginState::Failed;
                        o.tripped = true;
                        o.changed = true;
                    }
                }
            }
        }
        o
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use chiron_ipc_types::{JointMode, Zeroed};
    use std::sync::Arc;
    use std::sync::atomic::AtomicU32;

    /// What a [`Probe`] does next, and what it saw.
    #[derive(Default)]
    pub(crate) struct ProbeCtl {
        /// 1: refuse to start; 2: fail the cycle; 3: trip.
        pub fail: AtomicU32,
        /// Starts, runs, stops, resets seen.
        pub starts: AtomicU32,
        pub runs: AtomicU32,
        pub stops: AtomicU32,
        pub resets: AtomicU32,
        /// 1: accept requests, 2: refuse them, 0: not for this plugin.
        pub answer: AtomicU32,
    }

    /// A plugin that commands joint 0 with a torque of 1 N·m and does what its control says.
    pub(crate) struct Probe(pub Arc<ProbeCtl>);

    impl Plugin for Probe {
        fn kind(&self) -> &'static str {
            "probe"
        }
        fn reset(&mut self) {
            self.0.resets.fetch_add(1, Ordering::Relaxed);
        }
        fn start(&mut self, _: &CycleInput, _: &mut Dynamics) -> Result<(), &'static str> {
            self.0.starts.fetch_add(1, Ordering::Relaxed);
            if self.0.fail.load(Ordering::Relaxed) == 1 {
                Err("probe refuses")
            } else {
                Ok(())
            }
        }
        fn run(
            &mut self,
            _: &CycleInput,
            _: &mut Dynamics,
            out: &mut [JointSetpoint],
        ) -> Result<(), RunError> {
            self.0.runs.fetch_add(1, Ordering::Relaxed);
            match self.0.fail.load(Ordering::Relaxed) {
                2 => return Err(RunError::Failed("probe fails")),
                3 => return Err(RunError::SafetyTrip("probe trips")),
                _ => {}
            }
            if let Some(sp) = out.first_mut() {
                *sp = JointSetpoint {
                    mode: JointMode::Torque as u32,
                    tau_ff: 1.0,
                    ..JointSetpoint::OFF
                };
            }
            Ok(())
        }
        fn stop(&mut self) {
            self.0.stops.fetch_add(1, Ordering::Relaxed);
        }
        fn handle(&mut self, _: &PluginRequest) -> Option<Result<(), &'static str>> {
            match self.0.answer.load(Ordering::Relaxed) {
                1 => Some(Ok(())),
                2 => Some(Err("probe refuses the request")),
                _ => None,
            }
        }
    }

    pub(crate) fn probe(name: &str, autostart: bool) -> (PluginSlot, Arc<ProbeCtl>) {
        let ctl = Arc::new(ProbeCtl::default());
        (
            PluginSlot {
                name: name.to_string(),
                plugin: Box::new(Probe(Arc::clone(&ctl))),
                state: PluginState::Stopped,
                want_running: autostart,
                autostart,
            },
            ctl,
        )
    }

    fn dynamics() -> Dynamics {
        let cfg = crate::config::DaemonConfig::parse("plugins: {}\n", "t.yaml").unwrap();
        Dynamics::new(crate::robot::RobotDescription::load(&cfg).unwrap().model)
    }

    fn run(host: &mut PluginHost, unhealthy: bool) -> (CycleOutcome, JointSetpoint) {
        let imu = chiron_ipc_types::RobotState::zeroed().imu;
        let input = CycleInput {
            time_s: 0.0,
            period_s: 0.002,
            q: &[0.0; 2],
            qd: &[0.0; 2],
            tau: &[0.0; 2],
            imu: &imu,
        };
        let mut out = [JointSetpoint::OFF; 2];
        let mut tel = Telemetry::zeroed();
        let o = host.run_cycle(&input, &mut dynamics(), &mut out, &mut tel, unhealthy);
        (o, out[0])
    }

    #[test]
    fn a_wanted_plugin_starts_only_on_healthy_joints_and_then_runs() {
        let (slot, ctl) = probe("a", true);
        let mut host = PluginHost::new(vec![slot]);
        let (o, sp) = run(&mut host, true);
        assert_eq!(o, CycleOutcome::default());
        assert!(
            crate::rt_loop::command::same_setpoint(&sp, &JointSetpoint::OFF),
            "not started: wrote nothing"
        );
        assert!(host.any_active() && !host.any_running());
        let (o, sp) = run(&mut host, false);
        assert!(o.changed && !o.failed && !o.tripped);
        assert_eq!(sp.tau_ff, 1.0);
        assert_eq!(ctl.starts.load(Ordering::Relaxed), 1);
        assert_eq!(ctl.runs.load(Ordering::Relaxed), 1);
        let (o, _) = run(&mut host, false);
        assert!(!o.changed, "running on: no change");
    }

    #[test]
    fn refusal_failure_and_trip_mark_the_plugin_failed() {
        for (fail, want_failed, want_tripped) in
            [(1, true, false), (2, true, false), (3, false, true)]
        {
            let (slot, ctl) = probe("a", true);
            ctl.fail.store(fail, Ordering::Relaxed);
            let mut host = PluginHost::new(vec![slot]);
            let (o, _) = run(&mut host, false);
            assert_eq!(
                (o.changed, o.failed, o.tripped),
                (true, want_failed, want_tripped),
                "{fail}"
            );
            assert_eq!(host.iter().next().unwrap().state, PluginState::Failed);
            assert!(!host.any_active());
            let stops = if fail == 1 { 0 } else { 1 };
            assert_eq!(ctl.stops.load(Ordering::Relaxed), stops, "{fail}");
        }
    }

    #[test]
    fn requests_go_to_every_plugin_and_any_acceptance_wins() {
        let (a, ca) = probe("a", false);
        let (b, cb) = probe("b", false);
        let mut host = PluginHost::new(vec![a, b]);
        let req = PluginRequest::SetAttitudeEnabled(true);
        assert_eq!(
            host.handle(&req),
            Err("no configured plugin accepts this request")
        );
        ca.answer.store(2, Ordering::Relaxed);
        assert_eq!(host.handle(&req), Err("probe refuses the request"));
        cb.answer.store(1, Ordering::Relaxed);
        assert_eq!(host.handle(&req), Ok(()));
    }

    #[test]
    fn a_new_epoch_resets_every_plugin_and_wants_only_the_autostart_ones() {
        let (a, ca) = probe("a", true);
        let (b, cb) = probe("b", false);
        let mut host = PluginHost::new(vec![a, b]);
        host.get_mut(1).unwrap().want_running = true;
        run(&mut host, false);
        assert!(host.iter().all(|s| s.state == PluginState::Running));
        host.stop_running();
        host.new_epoch();
        assert_eq!(ca.resets.load(Ordering::Relaxed), 1);
        assert_eq!(cb.resets.load(Ordering::Relaxed), 1);
        assert_eq!(cb.stops.load(Ordering::Relaxed), 1);
        let wanted: Vec<bool> = host.iter().map(|s| s.want_running).collect();
        assert_eq!(wanted, vec![true, false]);
        let shared = Shared::default();
        host.publish_states(&shared);
        assert_eq!(shared.plugin_states[0].load(Ordering::Relaxed), 0);
    }
}
