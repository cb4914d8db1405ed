//! `homing`: joint impedance from the current posture to the homing posture along a quintic
//! (minimum-jerk) trajectory, then holding it. Gains are the robot's `motor_pd`; joints with no
//! homing value hold the position they had at start; joints with zero stiffness (the wheels)
//! are held at zero velocity.

use crate::plugin::{CycleInput, Dynamics, Plugin, RunError};
use crate::robot::RobotDescription;
use chiron_ipc_types::{JointMode, JointSetpoint, MAX_JOINTS};
use serde::Deserialize;

/// Parameters (`plugins.<name>.params`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomingParams {
    /// Trajectory duration, s; 0 = from `max_velocity`.
    #[serde(default)]
    pub duration: f64,
    /// Peak joint speed used to choose the duration when `duration` is 0, rad/s.
    #[serde(default = "default_max_velocity")]
    pub max_velocity: f64,
    /// Shortest duration, s.
    #[serde(default = "default_min_duration")]
    pub min_duration: f64,
}

fn default_max_velocity() -> f64 {
    0.5
}
fn default_min_duration() -> f64 {
    1.0
}

impl Default for HomingParams {
    fn default() -> Self {
        HomingParams {
            duration: 0.0,
            max_velocity: default_max_velocity(),
            min_duration: default_min_duration(),
        }
    }
}

impl HomingParams {
    /// Checks the values; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.duration.is_finite() && self.duration >= 0.0) {
            return Err(format!("duration must be >= 0 s, got {}", self.duration));
        }
        if !(self.max_velocity.is_finite() && self.max_velocity > 0.0) {
            return Err(format!(
                "max_velocity must be > 0 rad/s, got {}",
                self.max_velocity
            ));
        }
        if !(self.min_duration.is_finite() && self.min_duration >= 0.0) {
            return Err(format!(
                "min_duration must be >= 0 s, got {}",
                self.min_duration
            ));
        }
        Ok(())
    }
}

/// Quintic blend s ∈ \[0,1\] → (position fraction, velocity fraction per unit s).
pub fn quintic(s: f64) -> (f64, f64) {
    let s = s.clamp(0.0, 1.0);
    let p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
    let v = 30.0 * s * s * (1.0 - s) * (1.0 - s);
    (p, v)
}

/// The homing plugin (fixed-size state; no allocation after construction).
pub struct Homing {
    params: HomingParams,
    n: usize,
    gains: [(f64, f64); MAX_JOINTS],
    target: [Option<f64>; MAX_JOINTS],
    start_q: [f64; MAX_JOINTS],
    goal_q: [f64; MAX_JOINTS],
    start_time: f64,
    duration: f64,
}

impl Homing {
    /// Initialises (allocates) for `robot`.
    pub fn new(robot: &RobotDescription, params: HomingParams) -> Self {
        let n = robot.joints.len().min(MAX_JOINTS);
        let mut gains = [(0.0, 0.0); MAX_JOINTS];
        let mut target = [None; MAX_JOINTS];
        gains[..n].copy_from_slice(&robot.gains[..n]);
        target[..n].copy_from_slice(&robot.homing[..n]);
        Homing {
            params,
            n,
            gains,
            target,
            start_q: [0.0; MAX_JOINTS],
            goal_q: [0.0; MAX_JOINTS],
            start_time: 0.0,
            duration: 1.0,
        }
    }

    /// Trajectory duration chosen at the last start, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }
}

impl Plugin for Homing {
    fn kind(&self) -> &'static str {
        "homing"
    }

    fn start(&mut self, input: &CycleInput, _dynamics: &mut Dynamics) -> Result<(), &'static str> {
        let n = self.n.min(input.q.len());
        let mut max_delta: f64 = 0.0;
        for i in 0..n {
            self.start_q[i] = input.q[i];
            self.goal_q[i] = self.target[i].unwrap_or(input.q[i]);
            if self.gains[i].0 > 0.0 {
                max_delta = max_delta.max((self.goal_q[i] - self.start_q[i]).abs());
            }
        }
        // Peak speed of the quintic is 1.875 Δ/T.
        let auto = 1.875 * max_delta / self.params.max_velocity;
        self.duration = if self.params.duration > 0.0 {
            self.params.duration
        } else {
            auto.max(self.params.min_duration)
        };
        self.start_time = input.time_s;
        Ok(())
    }

    fn run(
        &mut self,
        input: &CycleInput,
        _dynamics: &mut Dynamics,
        out: &mut [JointSetpoint],
    ) -> Result<(), RunError> {
        let s = ((input.time_s - self.start_time) / self.duration.max(1e-6)).clamp(0.0, 1.0);
        let (p, v) = quintic(s);
        for (i, sp) in out.iter_mut().enumerate().take(self.n) {
            let (kp, kd) = self.gains[i];
            let delta = self.goal_q[i] - self.start_q[i];
            *sp = if kp > 0.0 {
                JointSetpoint {
                    mode: JointMode::Impedance as u32,
                    reserved: 0,
                    tau_ff: 0.0,
                    q_ref: self.start_q[i] + delta * p,
                    qd_ref: delta * v / self.duration.max(1e-6),
                    kp,
                    kd,
                }
            } else {
                JointSetpoint {
                    mode: JointMode::Impedance as u32,
                    reserved: 0,
                    tau_ff: 0.0,
                    q_ref: input.q[i],
                    qd_ref: 0.0,
                    kp: 0.0,
                    kd,
                }
            };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DaemonConfig;
    use chiron_ipc_types::Imu;

    #[test]
    fn quintic_endpoints_and_midpoint() {
        assert_eq!(quintic(0.0), (0.0, 0.0));
        assert_eq!(quintic(1.0), (1.0, 0.0));
        let (p, v) = quintic(0.5);
        assert!((p - 0.5).abs() < 1e-12);
        assert!((v - 1.875).abs() < 1e-12);
    }

    #[test]
    fn reference_moves_from_start_to_homing() {
        let robot = RobotDescription::load(&DaemonConfig::default()).unwrap();
        let mut h = Homing::new(
            &robot,
            HomingParams {
                duration: 2.0,
                ..Default::default()
            },
        );
        let n = robot.joints.len();
        let q = vec![0.0; n];
        let imu = Imu {
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            angular_velocity: [0.0; 3],
            linear_acceleration: [0.0; 3],
        };
        let input = |t| CycleInput {
            time_s: t,
            period_s: 0.002,
            q: &q,
            qd: &q,
            tau: &q,
            imu: &imu,
        };
        let mut dy = Dynamics::new(robot.model.clone());
        h.start(&input(10.0), &mut dy).unwrap();
        let mut out = [JointSetpoint::OFF; MAX_JOINTS];
        let knee = robot.index_of("knee_pitch_1").unwrap();
        let goal = robot.homing[knee].unwrap();
        h.run(&input(10.0), &mut dy, &mut out).unwrap();
        assert_eq!(out[knee].q_ref, 0.0);
        h.run(&input(11.0), &mut dy, &mut out).unwrap();
        assert!((out[knee].q_ref - goal * 0.5).abs() < 1e-12);
        h.run(&input(13.0), &mut dy, &mut out).unwrap();
        assert_eq!(out[knee].q_ref, goal);
        assert_eq!(out[knee].qd_ref, 0.0);
        assert_eq!(out[knee].kp, 3000.0);
        let wheel = robot.index_of("j_wheel_1").unwrap();
        assert_eq!((out[wheel].kp, out[wheel].qd_ref), (0.0, 0.0));
    }

    #[test]
    fn automatic_duration_respects_the_speed_limit() {
        let robot = RobotDescription::load(&DaemonConfig::default()).unwrap();
        let mut h = Homing::new(&robot, HomingParams::default());
        let q = vec![0.0; robot.joints.len()];
        let imu = Imu {
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            angular_velocity: [0.0; 3],
            linear_acceleration: [0.0; 3],
        };
        let mut dy = Dynamics::new(robot.model.clone());
        h.start(
            &CycleInput {
                time_s: 0.0,
                period_s: 0.002,
                q: &q,
                qd: &q,
                tau: &q,
                imu: &imu,
            },
            &mut dy,
        )
        .unwrap();
        let max_delta = robot
            .homing
            .iter()
            .flatten()
            .fold(0.0f64, |a, &b| a.max(b.abs()));
        assert!((h.duration() - (1.875 * max_delta / 0.5).max(1.0)).abs() < 1e-9);
    }
}
