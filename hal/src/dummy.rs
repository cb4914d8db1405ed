//! The dummy robot: joints without a body, like XBot2's dummy HAL.
//!
//! Each joint is an independent inertia with viscous friction, integrated (semi-implicit Euler)
//! under the drive law at `substeps` per control period, stopped hard at its position limits.
//! The IMU reads level and at rest. Faults can be injected for tests (a NaN state sample).

use crate::RobotBackend;
use crate::drive::joint_effort;
use chiron_ipc_types::{JointInfo, JointSetpoint, RobotState, joint_status, state_flags};

/// Physical settings of the dummy joints.
#[derive(Debug, Clone)]
pub struct DummyConfig {
    /// Inertia of every joint, kg·m².
    pub inertia: f64,
    /// Viscous friction of every joint, N·m·s/rad.
    pub friction: f64,
    /// Integration substeps per control period.
    pub substeps: u32,
    /// Cycles (1-based sequence numbers) whose state sample gets a NaN joint position.
    pub nan_state_cycles: Vec<u64>,
    /// Constant roll of the IMU (a robot standing on a side slope), rad.
    pub imu_roll: f64,
}

impl Default for DummyConfig {
    fn default() -> Self {
        DummyConfig {
            inertia: 0.1,
            friction: 1.0,
            substeps: 4,
            nan_state_cycles: Vec::new(),
            imu_roll: 0.0,
        }
    }
}

/// The dummy robot backend.
pub struct DummyRobot {
    joints: Vec<JointInfo>,
    q: Vec<f64>,
    qd: Vec<f64>,
    tau: Vec<f64>,
    config: DummyConfig,
    time_s: f64,
    cycle: u64,
}

impl DummyRobot {
    /// A dummy robot with these joints, all at position 0 (clamped into their limits).
    pub fn new(joints: Vec<JointInfo>, config: DummyConfig) -> Self {
        let n = joints.len();
        let q = joints
            .iter()
            .map(|j| 0.0f64.clamp(j.position_min, j.position_max))
            .collect();
        DummyRobot {
            joints,
            q,
            qd: vec![0.0; n],
            tau: vec![0.0; n],
            config,
            time_s: 0.0,
            cycle: 0,
        }
    }

    /// Joint positions, rad.
    pub fn positions(&self) -> &[f64] {
        &self.q
    }

    /// Sets the joint positions, rad (clamped into the limits).
    pub fn set_positions(&mut self, q: &[f64]) {
        for ((qi, &v), j) in self.q.iter_mut().zip(q).zip(&self.joints) {
            *qi = v.clamp(j.position_min, j.position_max);
        }
    }
}

impl RobotBackend for DummyRobot {
    fn kind(&self) -> &'static str {
        "dummy"
    }

    fn joints(&self) -> &[JointInfo] {
        &self.joints
    }

    fn read_state(&mut self, state: &mut RobotState) {
        self.cycle += 1;
        for i in 0..self.joints.len() {
            let js = &mut state.joints[i];
            js.position = self.q[i];
            js.velocity = self.qd[i];
            js.effort = self.tau[i];
            js.applied_effort = self.tau[i];
            js.status = joint_status::ENABLED;
        }
        if self.config.nan_state_cycles.contains(&self.cycle) && !self.joints.is_empty() {
            state.joints[0].position = f64::NAN;
        }
        let (s, c) = (0.5 * self.config.imu_roll).sin_cos();
        state.imu.orientation_xyzw = [s, 0.0, 0.0, c];
        state.imu.angular_velocity = [0.0; 3];
        // Specific force of gravity seen in the rolled IMU frame.
        let (sr, cr) = self.config.imu_roll.sin_cos();
        state.imu.linear_acceleration = [0.0, 9.81 * sr, 9.81 * cr];
        state.header.flags = state_flags::IMU_VALID;
        state.header.hal_time_s = self.time_s;
    }

    fn advance(&mut self, setpoints: &[JointSetpoint], period_s: f64) {
        let substeps = self.config.substeps.max(1);
        let dt = period_s / substeps as f64;
        let inertia = self.config.inertia.max(1e-6);
        for _ in 0..substeps {
            for (i, j) in self.joints.iter().enumerate() {
                let Some(sp) = setpoints.get(i) else { break };
                let tau = joint_effort(sp, self.q[i], self.qd[i], j.effort_max);
                self.tau[i] = tau;
                let qdd = (tau - self.config.friction * self.qd[i]) / inertia;
                self.qd[i] += qdd * dt;
                if j.velocity_max.is_finite() {
                    self.qd[i] = self.qd[i].clamp(-j.velocity_max, j.velocity_max);
                }
                self.q[i] += self.qd[i] * dt;
                if self.q[i] <= j.position_min {
                    self.q[i] = j.position_min;
                    self.qd[i] = self.qd[i].max(0.0);
                } else if self.q[i] >= j.position_max {
                    self.q[i] = j.position_max;
                    self.qd[i] = self.qd[i].min(0.0);
                }
            }
        }
        self.time_s += period_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::{JointMode, Zeroed};

    /// One joint `a`: ±1 rad, 10 rad/s, 100 N·m.
    fn robot_with(config: DummyConfig) -> DummyRobot {
        let j = vec![JointInfo::new("a", -1.0, 1.0, 10.0, 100.0).unwrap()];
        DummyRobot::new(j, config)
    }

    fn robot() -> DummyRobot {
        robot_with(DummyConfig::default())
    }

    /// A pure torque set-point, N·m.
    fn torque(tau_ff: f64) -> JointSetpoint {
        JointSetpoint {
            mode: JointMode::Torque as u32,
            tau_ff,
            ..JointSetpoint::OFF
        }
    }

    #[test]
    fn impedance_drives_the_joint_to_its_reference() {
        let mut r = robot();
        let sp = JointSetpoint {
            mode: JointMode::Impedance as u32,
            q_ref: 0.5,
            kp: 300.0,
            kd: 10.0,
            ..JointSetpoint::OFF
        };
        for _ in 0..2000 {
            r.advance(&[sp], 0.002);
        }
        assert!(
            (r.positions()[0] - 0.5).abs() < 1e-3,
            "{}",
            r.positions()[0]
        );
    }

    #[test]
    fn position_limits_are_hard_stops() {
        let mut r = robot();
        for _ in 0..500 {
            r.advance(&[torque(100.0)], 0.002);
        }
        assert_eq!(r.positions()[0], 1.0);
    }

    #[test]
    fn applied_effort_is_the_clamped_torque_of_the_last_period() {
        let mut r = robot();
        r.advance(&[torque(250.0)], 0.002);
        let mut s = RobotState::zeroed();
        r.read_state(&mut s);
        assert_eq!(
            s.joints[0].applied_effort, 100.0,
            "clamped to the effort limit"
        );
    }

    #[test]
    fn nan_injection_hits_the_requested_cycle_only() {
        let mut r = robot_with(DummyConfig {
            nan_state_cycles: vec![2],
            ..Default::default()
        });
        let mut s = RobotState::zeroed();
        r.read_state(&mut s);
        assert!(s.joints[0].position.is_finite());
        r.read_state(&mut s);
        assert!(s.joints[0].position.is_nan());
        r.read_state(&mut s);
        assert!(s.joints[0].position.is_finite());
    }
}
