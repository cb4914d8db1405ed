//! [`CanBackend`]: the CAN bus as a [`chiron_hal::RobotBackend`].
//!
//! `read_state` reports the drives' latest TxPDOs in joint units; `advance` evaluates the joint
//! drive law (`chiron_hal::drive::joint_effort`, clamped to each joint's effort limit) on the
//! latest measured state and hands the torques to the bus thread, which sends them with the
//! next SYNC (torque mode). In position / velocity mode the drive tracks `q_ref` / `qd_ref` with
//! its own gains and only `tau_ff` is sent, as torque offset. Nothing here blocks, allocates or locks: the hand-over is a wait-free triple
//! buffer each way plus `unpark`.

use std::sync::atomic::Ordering;
use std::time::Instant;

use chiron_hal::RobotBackend;
use chiron_hal::drive::{clamp_effort, joint_effort};
use chiron_ipc_types::{
    HalStatus, JointInfo, JointMode, JointSetpoint, MAX_JOINTS, RobotState, joint_status,
};

use crate::mapping::{CanConfig, OperationMode, ResolvedJoint};
use crate::master::{
    self, BusCounters, BusFeedback, BusTargets, BusThread, Connector, DrivePhase, MasterSettings,
};
use crate::transport::{BusSpec, Role};

/// The CAN HAL backend: joints, the bus thread and the last targets.
pub struct CanBackend {
    info: Vec<JointInfo>,
    joints: Vec<ResolvedJoint>,
    bus: BusThread,
    targets: BusTargets,
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    start: Instant,
    mode: OperationMode,
}

/// A connector that opens `spec` as the bus master.
pub fn master_connector(spec: BusSpec) -> Connector {
    Box::new(move || spec.open(Role::Master))
}

impl CanBackend {
    /// Starts the bus thread for `joints` (validated by [`CanConfig::resolve`]).
    pub fn start(
        config: &CanConfig,
        joints: Vec<ResolvedJoint>,
        connector: Connector,
    ) -> std::io::Result<Self> {
        let info = joints
            .iter()
            .map(|j| {
                JointInfo::new(
                    &j.name,
                    j.position_min,
                    j.position_max,
                    j.velocity_max,
                    j.effort_max,
                )
                .expect("names are length-checked by CanConfig::resolve")
            })
            .collect();
        let bus = master::spawn(MasterSettings::from_config(config), &joints, connector)?;
        Ok(CanBackend {
            info,
            joints,
            bus,
            targets: BusTargets::default(),
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            start: Instant::now(),
            mode: config.mode,
        })
    }

    /// Asks for a fault reset of every faulted drive (sent as a rising edge of controlword
    /// bit 7 on the next cycles).
    pub fn reset_faults(&self) {
        self.bus.reset_requests.fetch_add(1, Ordering::Relaxed);
    }

    /// The latest bus feedback.
    pub fn feedback(&mut self) -> &BusFeedback {
        self.bus.feedback.read()
    }

    /// The bus counters.
    pub fn counters(&self) -> &BusCounters {
        &self.bus.counters
    }

    /// The mapped joints.
    pub fn mapping(&self) -> &[ResolvedJoint] {
        &self.joints
    }
}

impl RobotBackend for CanBackend {
    fn kind(&self) -> &'static str {
        "can"
    }

    fn joints(&self) -> &[JointInfo] {
        &self.info
    }

    fn read_state(&mut self, state: &mut RobotState) {
        let fb = self.bus.feedback.read();
        for (i, d) in fb.drives().iter().enumerate() {
            let j = &mut state.joints[i];
            j.position = d.q;
            j.velocity = d.qd;
            j.effort = d.tau;
            // Torque mode: the torque this HAL demanded last cycle; position / velocity mode:
            // the drive closes its own loop, its measured torque is the best value known.
            j.applied_effort = match self.mode {
                OperationMode::Torque => self.targets.joints[i].tau,
                OperationMode::Position | OperationMode::Velocity => d.tau,
            };
            j.status = match d.phase {
                DrivePhase::Enabled => joint_status::ENABLED,
                DrivePhase::Faulted | DrivePhase::Lost => joint_status::FAULT,
                _ => 0,
            };
            self.q[i] = d.q;
            self.qd[i] = d.qd;
        }
        // no IMU on this bus: the IMU_VALID flag stays clear
        state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
        state.imu.angular_velocity = [0.0; 3];
        state.imu.linear_acceleration = [0.0; 3];
        state.header.flags = 0;
        state.header.hal_time_s = self.start.elapsed().as_secs_f64();
    }

    fn advance(&mut self, setpoints: &[JointSetpoint], _period_s: f64) {
        let fb = self.bus.feedback.read();
        let n = fb.count.min(setpoints.len());
        for (i, sp) in setpoints.iter().enumerate().take(n) {
            let (q, qd) = (fb.drives[i].q, fb.drives[i].qd);
            let t = &mut self.targets.joints[i];
            t.tau = match self.mode {
                // torque mode: the HAL runs the joint impedance law and sends the torque
                OperationMode::Torque => joint_effort(sp, q, qd, self.joints[i].effort_max),
                // position / velocity mode: the drive closes its own loop; only the
                // feed-forward travels as torque offset (drive-side gains are not mapped)
                OperationMode::Position | OperationMode::Velocity => {
                    match JointMode::from_u32(sp.mode) {
                        Some(JointMode::Off) | None => 0.0,
                        Some(_) => clamp_effort(sp.tau_ff, self.joints[i].effort_max),
                    }
                }
            };
            // a set-point without stiffness (safe-mode damping, pure torque) holds the measured
            // position in position mode instead of pulling the joint towards q_ref
            match JointMode::from_u32(sp.mode) {
                Some(JointMode::Impedance) if self.mode == OperationMode::Torque || sp.kp > 0.0 => {
                    t.q_ref = sp.q_ref;
                    t.qd_ref = sp.qd_ref;
                }
                _ => {
                    t.q_ref = q;
                    t.qd_ref = 0.0;
                }
            }
        }
        for t in self.targets.joints[n..self.joints.len()].iter_mut() {
            t.tau = 0.0;
        }
        self.targets.seq += 1;
        self.bus.trigger(&self.targets);
    }

    fn fill_status(&self, status: &mut HalStatus) {
        let c = &self.bus.counters;
        status.malformed_frames = c.malformed_frames.load(Ordering::Relaxed);
        status.bus_errors = c.bus_errors.load(Ordering::Relaxed);
        status.drive_faults = c.drive_faults.load(Ordering::Relaxed);
    }

    fn requires_safe_mode(&self) -> bool {
        !self.bus.counters.all_enabled.load(Ordering::Relaxed)
    }
}
