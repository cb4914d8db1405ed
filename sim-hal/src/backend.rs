//! [`SimRobot`]: the MuJoCo robot as a [`RobotBackend`] for the shared HAL runtime
//! ([`chiron_hal::runtime::run`]), which owns ports, pacing (real time or lockstep), the
//! command-timeout policy and shutdown.

use chiron_hal::RobotBackend;
use chiron_ipc_types::{JointInfo, JointSetpoint, RobotState, joint_status, state_flags};

use crate::sim::Simulation;
use crate::telemetry::TelemetryWriter;

/// The simulated robot behind the HAL runtime.
pub struct SimRobot {
    sim: Simulation,
    telemetry: Option<TelemetryWriter>,
    /// Physics steps run so far.
    steps: u64,
    /// Run-time disturbance requests (`chironctl push`), when listening.
    disturbances: Option<DisturbanceInput>,
}

/// The subscriber of run-time disturbance requests, with its node.
pub struct DisturbanceInput {
    sub: iceoryx2::port::subscriber::Subscriber<
        chiron_ipc_types::service::Ipc,
        chiron_ipc_types::SimDisturbance,
        (),
    >,
    _node: iceoryx2::node::Node<chiron_ipc_types::service::Ipc>,
}

impl DisturbanceInput {
    /// Listens on the disturbance service under `names`.
    pub fn open(names: &chiron_ipc_types::ServiceNames) -> anyhow::Result<Self> {
        let node = chiron_ipc_types::service::create_node("chiron-sim-disturbance")?;
        let sub = chiron_ipc_types::service::sim_disturbance(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| {
                anyhow::anyhow!("cannot subscribe to '{}': {e:?}", names.sim_disturbance)
            })?;
        Ok(DisturbanceInput { sub, _node: node })
    }
}

impl SimRobot {
    /// Applies run-time disturbance requests from `input` (see [`DisturbanceInput`]).
    pub fn listen_for_disturbances(&mut self, input: DisturbanceInput) {
        self.disturbances = Some(input);
    }

    /// Wraps a simulation; `telemetry` (if any) gets one CSV row per control period.
    pub fn new(sim: Simulation, telemetry: Option<TelemetryWriter>) -> Self {
        SimRobot {
            sim,
            telemetry,
            steps: 0,
            disturbances: None,
        }
    }

    /// The simulation (for inspection).
    pub fn sim(&self) -> &Simulation {
        &self.sim
    }

    /// The simulation, mutable (e.g. to set a base wrench).
    pub fn sim_mut(&mut self) -> &mut Simulation {
        &mut self.sim
    }

    /// Physics steps run so far.
    pub fn physics_steps(&self) -> u64 {
        self.steps
    }

    /// Flushes the telemetry file, if any.
    pub fn flush_telemetry(&mut self) -> Result<(), crate::SimError> {
        match &mut self.telemetry {
            Some(t) => t.flush(),
            None => Ok(()),
        }
    }
}

impl RobotBackend for SimRobot {
    fn kind(&self) -> &'static str {
        "sim"
    }

    fn joints(&self) -> &[JointInfo] {
        self.sim.joints()
    }

    fn read_state(&mut self, state: &mut RobotState) {
        let n = self.sim.joints().len().min(state.joints.len());
        for (i, js) in state.joints[..n].iter_mut().enumerate() {
            let (q, qd, tau) = self.sim.joint_state(i);
            js.position = q;
            js.velocity = qd;
            js.effort = tau;
            // The drive law runs at every substep: the last substep's effort is what was
            // applied at the end of the last period (after the hold handling and the clamp).
            js.applied_effort = tau;
            js.status = joint_status::ENABLED;
            js.reserved = 0;
        }
        let m = self.sim.measure();
        state.imu.orientation_xyzw = m.imu_orientation_xyzw;
        state.imu.angular_velocity = m.imu_gyro;
        state.imu.linear_acceleration = m.imu_accel;
        let gt = &mut state.ground_truth;
        gt.base_position = m.base_position;
        gt.base_orientation_xyzw = m.base_orientation_xyzw;
        gt.base_twist_local = m.base_twist_local;
        gt.contact_force = m.contact_force;
        gt.in_contact = m.in_contact.map(u32::from);
        state.header.flags = state_flags::IMU_VALID | state_flags::GROUND_TRUTH_VALID;
        state.header.hal_time_s = m.time_s;
    }

    /// Runs the configured number of physics substeps (the period is fixed at construction:
    /// `timestep × substeps`; `period_s` is the runtime's value of the same period).
    fn advance(&mut self, setpoints: &[JointSetpoint], _period_s: f64) {
        if let Some(input) = &self.disturbances {
            while let Ok(Some(d)) = input.sub.receive() {
                let d = *d.payload();
                let valid = d.force.iter().chain(&d.torque).all(|v| v.is_finite())
                    && d.duration_s.is_finite()
                    && d.duration_s > 0.0;
                if valid {
                    self.sim.set_wrench(Some(crate::scenario::Disturbance {
                        force: d.force,
                        torque: d.torque,
                        start_s: self.sim.time(),
                        duration_s: d.duration_s,
                    }));
                }
            }
        }
        self.sim.step_period(setpoints);
        self.steps += self.sim.substeps() as u64;
        if let Some(t) = &mut self.telemetry {
            let m = self.sim.measure();
            let sim = &self.sim;
            t.row(&m, (0..sim.joints().len()).map(|i| sim.joint_state(i).2));
        }
    }
}
