//! [`CanBackend`]: the CAN buses as one [`chiron_hal::RobotBackend`].
//!
//! One bus thread per bus (each with its own SYNC), gathered into one state: `read_state`
//! reports every drive's latest TxPDOs in joint units, each joint flagged
//! `joint_status::STALE` (and not `ENABLED`) when its feedback is older than `stale_cycles`
//! HAL cycles — missing TxPDOs or a stalled bus thread alike — and the HAL then requires its
//! safe state. The IMU block is flagged `state_flags::IMU_VALID` only when the IMU node's
//! complete reading arrived in the latest bus cycle. `advance` evaluates the joint drive law
//! (`chiron_hal::drive::joint_effort`, clamped to each joint's effort limit) on the latest
//! measured state and hands the torques to the bus threads, which send them with the next SYNC
//! (torque mode). In position / velocity mode the drive tracks `q_ref` (clamped to the joint's
//! position limits) / `qd_ref` with its own gains and only `tau_ff` is sent, as torque offset.
//! Nothing here blocks, allocates or locks: the hand-over is a wait-free triple buffer each way
//! plus `unpark`.

use std::sync::atomic::Ordering;
use std::time::Instant;

use chiron_hal::RobotBackend;
use chiron_hal::drive::{clamp_effort, joint_effort};
use chiron_ipc_types::{
    HalStatus, JointInfo, JointMode, JointSetpoint, MAX_JOINTS, RobotState, joint_status,
    state_flags,
};

use crate::mapping::{CanConfig, OperationMode, ResolvedImu, ResolvedJoint};
use crate::master::{
    self, BusCounters, BusFeedback, BusTargets, BusThread, Connector, DrivePhase, MasterSettings,
};
use crate::transport::{BusSpec, Role};

/// One bus: its thread, which joints (global indices) it carries, in bus order, and its targets.
struct Bus {
    thread: BusThread,
    members: Vec<usize>,
    targets: BusTargets,
}

/// The CAN HAL backend: joints, the bus threads and the last targets.
pub struct CanBackend {
    info: Vec<JointInfo>,
    joints: Vec<ResolvedJoint>,
    buses: Vec<Bus>,
    imu: Option<ResolvedImu>,
    q: [f64; MAX_JOINTS],
    qd: [f64; MAX_JOINTS],
    stale: [bool; MAX_JOINTS],
    any_stale: bool,
    imu_valid: bool,
    seq: u64,
    stale_cycles: u64,
    start: Instant,
    mode: OperationMode,
}

/// A connector that opens `spec` as the bus master.
pub fn master_connector(spec: BusSpec) -> Connector {
    Box::new(move || spec.open(Role::Master))
}

impl CanBackend {
    /// Starts the bus thread of a one-bus mapping for `joints` (validated by
    /// [`CanConfig::resolve`]); the IMU of the mapping, if any, is on that bus.
    pub fn start(
        config: &CanConfig,
        joints: Vec<ResolvedJoint>,
        connector: Connector,
    ) -> std::io::Result<Self> {
        let imu = config
            .resolve_imu("<config>")
            .map_err(|e| std::io::Error::other(e.to_string()))?
            .map(|mut i| {
                i.bus = 0;
                i
            });
        let joints = joints
            .into_iter()
            .map(|mut j| {
                j.bus = 0;
                j
            })
            .collect();
        Self::start_buses(config, joints, imu, vec![connector])
    }

    /// Starts one bus thread per connector (bus `i` of [`CanConfig::bus_list`] uses
    /// `connectors[i]`), each carrying the joints whose `bus` is `i`, and the IMU on its bus.
    pub fn start_buses(
        config: &CanConfig,
        joints: Vec<ResolvedJoint>,
        imu: Option<ResolvedImu>,
        connectors: Vec<Connector>,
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
        if let Some(j) = joints.iter().find(|j| j.bus >= connectors.len()) {
            return Err(std::io::Error::other(format!(
                "joint `{}` is on bus {} but only {} buses were given",
                j.name,
                j.bus,
                connectors.len()
            )));
        }
        let mut buses = Vec::with_capacity(connectors.len());
        for (b, connector) in connectors.into_iter().enumerate() {
            let members: Vec<usize> = (0..joints.len()).filter(|&i| joints[i].bus == b).collect();
            let bus_joints: Vec<ResolvedJoint> =
                members.iter().map(|&i| joints[i].clone()).collect();
            let settings = MasterSettings::for_bus(config, b, imu.as_ref());
            let thread = master::spawn(settings, &bus_joints, connector)?;
            buses.push(Bus {
                thread,
                members,
                targets: BusTargets::default(),
            });
        }
        Ok(CanBackend {
            info,
            joints,
            buses,
            imu,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            stale: [true; MAX_JOINTS],
            any_stale: true,
            imu_valid: false,
            seq: 0,
            stale_cycles: config.stale_cycles.max(1) as u64,
            start: Instant::now(),
            mode: config.mode,
        })
    }

    /// Asks for a fault reset of every faulted drive (sent as a rising edge of controlword
    /// bit 7 on the next cycles).
    pub fn reset_faults(&self) {
        for b in &self.buses {
            b.thread.reset_requests.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The latest feedback of bus 0.
    pub fn feedback(&mut self) -> &BusFeedback {
        self.buses[0].thread.feedback.read()
    }

    /// The latest feedback of bus `bus`.
    pub fn bus_feedback(&mut self, bus: usize) -> &BusFeedback {
        self.buses[bus].thread.feedback.read()
    }

    /// The counters of bus 0.
    pub fn counters(&self) -> &BusCounters {
        &self.buses[0].thread.counters
    }

    /// The counters of bus `bus`.
    pub fn bus_counters(&self, bus: usize) -> &BusCounters {
        &self.buses[bus].thread.counters
    }

    /// Number of buses.
    pub fn bus_count(&self) -> usize {
        self.buses.len()
    }

    /// Whether joint `i`'s feedback was stale at the last `read_state`.
    pub fn is_stale(&self, i: usize) -> bool {
        self.stale.get(i).copied().unwrap_or(true)
    }

    /// Whether the IMU reading was valid at the last `read_state`.
    pub fn imu_valid(&self) -> bool {
        self.imu_valid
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
        let seq = self.seq;
        let mut any_stale = false;
        let mut imu_valid = false;
        for (b, bus) in self.buses.iter_mut().enumerate() {
            let fb = bus.thread.feedback.read();
            for (k, &i) in bus.members.iter().enumerate() {
                let d = &fb.drives[k];
                let j = &mut state.joints[i];
                j.position = d.q;
                j.velocity = d.qd;
                j.effort = d.tau;
                // Torque mode: the torque this HAL demanded last cycle; position / velocity
                // mode: the drive closes its own loop, its measured torque is the best value known.
                j.applied_effort = match self.mode {
                    OperationMode::Torque => bus.targets.joints[k].tau,
                    OperationMode::Position | OperationMode::Velocity => d.tau,
                };
                // fresh only if its TxPDOs came in one of the last `stale_cycles` cycles
                let stale = d.rx_seq == 0 || seq.saturating_sub(d.rx_seq) > self.stale_cycles;
                self.stale[i] = stale;
                any_stale |= stale;
                j.status = match d.phase {
                    DrivePhase::Enabled if !stale => joint_status::ENABLED,
                    DrivePhase::Faulted | DrivePhase::Lost => joint_status::FAULT,
                    _ => 0,
                } | if stale { joint_status::STALE } else { 0 };
                self.q[i] = d.q;
                self.qd[i] = d.qd;
            }
            if self.imu.as_ref().is_some_and(|m| m.bus == b) {
                let r = &fb.imu;
                if r.rx_seq > 0 && r.rx_seq == fb.targets_seq && seq.saturating_sub(r.rx_seq) <= 1 {
                    imu_valid = true;
                    state.imu.orientation_xyzw = r.orientation_xyzw;
                    state.imu.angular_velocity = r.angular_velocity;
                    state.imu.linear_acceleration = r.linear_acceleration;
                }
            }
        }
        self.any_stale = any_stale;
        self.imu_valid = imu_valid;
        if !imu_valid {
            // no reading this cycle: the IMU_VALID flag stays clear and the block is neutral
            state.imu.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
            state.imu.angular_velocity = [0.0; 3];
            state.imu.linear_acceleration = [0.0; 3];
        }
        state.header.flags = if imu_valid { state_flags::IMU_VALID } else { 0 };
        state.header.hal_time_s = self.start.elapsed().as_secs_f64();
    }

    fn advance(&mut self, setpoints: &[JointSetpoint], _period_s: f64) {
        self.seq += 1;
        for bus in self.buses.iter_mut() {
            let fb = *bus.thread.feedback.read();
            for (k, &i) in bus.members.iter().enumerate() {
                let t = &mut bus.targets.joints[k];
                let Some(sp) = setpoints.get(i) else {
                    t.tau = 0.0;
                    continue;
                };
                let (q, qd) = (fb.drives[k].q, fb.drives[k].qd);
                let jm = &self.joints[i];
                t.tau = match self.mode {
                    // torque mode: the HAL runs the joint impedance law and sends the torque
                    OperationMode::Torque => joint_effort(sp, q, qd, jm.effort_max),
                    // position / velocity mode: the drive closes its own loop; only the
                    // feed-forward travels as torque offset (drive-side gains are not mapped)
                    OperationMode::Position | OperationMode::Velocity => {
                        match JointMode::from_u32(sp.mode) {
                            Some(JointMode::Off) | None => 0.0,
                            Some(_) => clamp_effort(sp.tau_ff, jm.effort_max),
                        }
                    }
                };
                // a set-point without stiffness (safe-mode damping, pure torque) holds the
                // measured position in position mode instead of pulling the joint to q_ref
                match JointMode::from_u32(sp.mode) {
                    Some(JointMode::Impedance)
                        if self.mode == OperationMode::Torque || sp.kp > 0.0 =>
                    {
                        t.q_ref = sp.q_ref;
                        t.qd_ref = sp.qd_ref;
                    }
                    _ => {
                        t.q_ref = q;
                        t.qd_ref = 0.0;
                    }
                }
                if self.mode == OperationMode::Position {
                    // the drive tracks q_ref itself: never beyond the joint's limits
                    t.q_ref = t.q_ref.clamp(jm.position_min, jm.position_max);
                }
            }
            bus.targets.seq = self.seq;
            bus.thread.trigger(&bus.targets);
        }
    }

    fn fill_status(&self, status: &mut HalStatus) {
        let (mut malformed, mut errors, mut faults) = (0, 0, 0);
        for b in &self.buses {
            let c = &b.thread.counters;
            malformed += c.malformed_frames.load(Ordering::Relaxed);
            errors += c.bus_errors.load(Ordering::Relaxed);
            faults += c.drive_faults.load(Ordering::Relaxed);
        }
        status.malformed_frames = malformed;
        status.bus_errors = errors;
        status.drive_faults = faults;
    }

    fn requires_safe_mode(&self) -> bool {
        self.any_stale
            || self
                .buses
                .iter()
                .any(|b| !b.thread.counters.all_enabled.load(Ordering::Relaxed))
    }
}
