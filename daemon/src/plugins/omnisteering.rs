//! `omnisteering`: drive the robot on its wheels with rigid legs — the thesis's baseline.
//!
//! Every joint is held by joint impedance (`motor_pd`) at the posture it had at start; the
//! steering (ankle-yaw) joints track the steering angles and the wheels the speeds that
//! `chiron-control`'s [`Omnisteering`] computes from the commanded base velocity
//! (vx, vy, ωz), with its acceleration ramps. Wheel positions, steering and wheel signs are
//! read from the model at start, as the suspension controller does.

use crate::plugin::{CycleInput, Dynamics, Plugin, PluginRequest, RunError};
use crate::robot::RobotDescription;
use chiron_control::config::{OperatorBounds, SuspensionConfig};
use chiron_control::omnisteering::{Omnisteering, WheelGeometry};
use chiron_ipc_types::{JointMode, JointSetpoint, MAX_JOINTS};
use chiron_model::nalgebra::Matrix6xX;
use chiron_model::{Data, FrameId};

struct Wheel {
    steering: usize,
    wheel: usize,
    wheel_model_joint: usize,
    wheel_frame: FrameId,
    contact: FrameId,
}

/// The plugin (fixed-size state after construction).
pub struct OmniSteering {
    drive: Omnisteering,
    wheels: Vec<Wheel>,
    base: FrameId,
    jac: Matrix6xX<f64>,
    n: usize,
    gains: [(f64, f64); MAX_JOINTS],
    hold: [f64; MAX_JOINTS],
    bounds: OperatorBounds,
}

impl OmniSteering {
    /// Sets the operator bounds drive requests are checked against (the robot's
    /// `operator_bounds`; [`OperatorBounds::default`] until set).
    pub fn with_bounds(mut self, bounds: OperatorBounds) -> Self {
        self.bounds = bounds;
        self
    }

    /// Initialises from the robot and the suspension configuration's `omnisteering` block.
    pub fn new(robot: &RobotDescription, cfg: &SuspensionConfig) -> Result<Self, String> {
        let model = &robot.model;
        let om = &cfg.file.omnisteering;
        let index = |name: &str| {
            robot
                .index_of(name)
                .ok_or_else(|| format!("omnisteering: joint '{name}' is not in the model"))
        };
        let frame = |name: &str| {
            model
                .frame_id(name)
                .ok_or_else(|| format!("omnisteering: frame '{name}' is not in the model"))
        };
        let mut wheels = Vec::new();
        let mut geos = Vec::new();
        for w in &om.wheels {
            let wheel_model_joint = model.joint_index(&w.wheel_joint).ok_or_else(|| {
                format!(
                    "omnisteering: joint '{}' is not in the model",
                    w.wheel_joint
                )
            })?;
            wheels.push(Wheel {
                steering: index(&w.steering_joint)?,
                wheel: index(&w.wheel_joint)?,
                wheel_model_joint,
                wheel_frame: frame(&model.joints()[wheel_model_joint].child_link)?,
                contact: frame(&w.contact_frame)?,
            });
            geos.push(WheelGeometry {
                position: [0.0, 0.0],
                radius: w.radius,
                steering_offset: 0.0,
                steering_sign: w.steering_sign,
                wheel_sign: w.wheel_sign,
            });
        }
        let drive = Omnisteering::new(geos, om.limits())?;
        let n = robot.joints.len().min(MAX_JOINTS);
        let mut gains = [(0.0, 0.0); MAX_JOINTS];
        gains[..n].copy_from_slice(&robot.gains[..n]);
        Ok(OmniSteering {
            bounds: OperatorBounds::default(),
            drive,
            wheels,
            base: model.base_frame(),
            jac: Data::new_jacobian(model),
            n,
            gains,
            hold: [0.0; MAX_JOINTS],
        })
    }
}

impl Plugin for OmniSteering {
    fn kind(&self) -> &'static str {
        "omnisteering"
    }

    fn needs_dynamics(&self) -> bool {
        true
    }

    fn start(&mut self, input: &CycleInput, dy: &mut Dynamics) -> Result<(), &'static str> {
        let n = self.n.min(input.q.len());
        self.hold[..n].copy_from_slice(&input.q[..n]);
        let rb = dy.data.frame_pose(&dy.model, self.base).rotation;
        for (i, w) in self.wheels.iter().enumerate() {
            let p = dy
                .data
                .relative_pose(&dy.model, self.base, w.contact)
                .translation;
            dy.data
                .relative_jacobian(&dy.model, self.base, w.contact, &mut self.jac);
            let steer_col = 6 + w.steering;
            let steering_sign = if self.jac[(5, steer_col)] >= 0.0 {
                1.0
            } else {
                -1.0
            };
            let axis_world = dy.data.frame_pose(&dy.model, w.wheel_frame).rotation
                * dy.model.joints()[w.wheel_model_joint].axis;
            let a = rb.transpose() * axis_world;
            let Some(mut geo) = self.drive.wheel(i) else {
                return Err("omnisteering: wheel table changed");
            };
            geo.position = [p.x, p.y];
            geo.steering_offset = input.q[w.steering];
            geo.steering_sign = steering_sign;
            geo.wheel_sign = if a.y >= 0.0 { 1.0 } else { -1.0 };
            self.drive.set_wheel(i, geo);
        }
        self.drive.halt();
        Ok(())
    }

    fn run(
        &mut self,
        input: &CycleInput,
        _dy: &mut Dynamics,
        out: &mut [JointSetpoint],
    ) -> Result<(), RunError> {
        for (j, sp) in out.iter_mut().enumerate().take(self.n) {
            let (kp, kd) = self.gains[j];
            *sp = JointSetpoint {
                mode: JointMode::Impedance as u32,
                q_ref: self.hold[j],
                kp,
                kd,
                ..JointSetpoint::OFF
            };
        }
        let o = input.imu.orientation_xyzw;
        let (x, y, z, w) = (o[0], o[1], o[2], o[3]);
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let cmds = self.drive.step_with_yaw(input.period_s, yaw);
        for (w, c) in self.wheels.iter().zip(cmds) {
            out[w.steering].q_ref = c.steering_angle;
            let wheel = &mut out[w.wheel];
            wheel.kp = 0.0;
            wheel.q_ref = input.q[w.wheel];
            wheel.qd_ref = c.wheel_speed;
        }
        Ok(())
    }

    fn handle(&mut self, request: &PluginRequest) -> Option<Result<(), &'static str>> {
        match *request {
            PluginRequest::SetDrive { values } => {
                Some(self.bounds.check_drive(&values).and_then(|()| {
                    self.drive
                        .set_velocity(values[0], values[1], values[2])
                        .map_err(|_| "invalid velocity")
                }))
            }
            _ => None,
        }
    }
}
