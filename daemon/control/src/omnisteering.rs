//! Wheel and steering controller (the thesis's "omnisteering"): a commanded base velocity
//! (vx, vy, ωz) → each wheel's steering (ankle-yaw) angle and wheel speed.
//!
//! For a wheel at (x_i, y_i) in the base frame, its ground-contact velocity is
//! v_i = (vx − ωz·y_i, vy + ωz·x_i). The wheel is steered to heading atan2(v_iy, v_ix) and
//! spun at |v_i| / r_i. Headings are kept within ±90° of the rest heading by reversing the
//! wheel instead (no 180° swings). The base velocity command is ramped by acceleration
//! limits and the steering angle by a steering-speed limit.
//!
//! Optional heading hold (off by default; not part of the thesis's setup, where a human on a
//! joystick corrected the heading): while the commanded ωz is zero and a linear velocity is
//! commanded, the yaw measured when that began is held by adding
//! ωz_hold = k_ψ · wrap(ψ_ref − ψ), clamped to ±ωz_hold,max, to the ramped yaw rate — what an
//! operator does when a wheel meeting an obstacle turns the robot.

use crate::ControlError;
use nalgebra::Vector3;
use std::f64::consts::{FRAC_PI_2, PI};

/// One steerable wheel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelGeometry {
    /// Contact position (x, y) in the base frame (m).
    pub position: [f64; 2],
    /// Wheel radius (m), > 0 (CENTAURO: 0.124).
    pub radius: f64,
    /// Ankle-yaw angle (rad) at which the wheel rolls along the base +x axis.
    pub steering_offset: f64,
    /// +1 if a positive ankle-yaw rotation turns the wheel heading counter-clockwise seen from
    /// above (about base +z), −1 otherwise.
    pub steering_sign: f64,
    /// +1 if a positive wheel-joint speed drives the wheel forward along its heading, −1 otherwise.
    pub wheel_sign: f64,
}

/// Limits of the ramps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveLimits {
    /// Largest |Δv|/Δt of the base linear velocity command (m/s²).
    pub max_linear_acc: f64,
    /// Largest |Δωz|/Δt of the base yaw-rate command (rad/s²).
    pub max_angular_acc: f64,
    /// Largest steering speed (rad/s) (the thesis's `max_steering_speed: 3.0`).
    pub max_steering_speed: f64,
    /// Below this wheel ground speed (m/s) the steering angle is held instead of recomputed.
    pub min_speed_for_steering: f64,
    /// Heading-hold gain k_ψ (1/s); 0 (the default) switches the heading hold off.
    pub heading_hold_gain: f64,
    /// Largest heading-hold yaw rate ωz_hold,max (rad/s).
    pub heading_hold_max_rate: f64,
}

impl Default for DriveLimits {
    fn default() -> Self {
        Self {
            max_linear_acc: 0.5,
            max_angular_acc: 0.5,
            max_steering_speed: 3.0,
            min_speed_for_steering: 1e-3,
            heading_hold_gain: 0.0,
            heading_hold_max_rate: 0.5,
        }
    }
}

/// Per-wheel output of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WheelCommand {
    /// Ankle-yaw position reference (rad).
    pub steering_angle: f64,
    /// Wheel-joint velocity reference (rad/s).
    pub wheel_speed: f64,
}

/// The omnisteering controller for N wheels (allocation-free after `new`).
#[derive(Clone, Debug)]
pub struct Omnisteering {
    wheels: Vec<WheelGeometry>,
    limits: DriveLimits,
    target: Vector3<f64>,
    current: Vector3<f64>,
    heading: Vec<f64>,
    out: Vec<WheelCommand>,
    /// Yaw held by the heading hold (rad, world), while it holds one.
    heading_ref: Option<f64>,
    /// Yaw rate the heading hold added in the last step (rad/s).
    hold_rate: f64,
}

impl Omnisteering {
    /// Builds the controller; every radius must be finite and > 0 (error names the wheel index).
    pub fn new(wheels: Vec<WheelGeometry>, limits: DriveLimits) -> Result<Self, String> {
        for (i, w) in wheels.iter().enumerate() {
            if !(w.radius.is_finite() && w.radius > 0.0) {
                return Err(format!("wheel {i}: radius must be > 0, got {}", w.radius));
            }
        }
        let n = wheels.len();
        let out = wheels
            .iter()
            .map(|w| WheelCommand {
                steering_angle: w.steering_offset,
                wheel_speed: 0.0,
            })
            .collect();
        Ok(Self {
            wheels,
            limits,
            target: Vector3::zeros(),
            current: Vector3::zeros(),
            heading: vec![0.0; n],
            out,
            heading_ref: None,
            hold_rate: 0.0,
        })
    }

    /// Sets the commanded base velocity (vx, vy in m/s, ωz in rad/s, base frame).
    /// Non-finite values are refused.
    pub fn set_velocity(&mut self, vx: f64, vy: f64, wz: f64) -> Result<(), ControlError> {
        if !(vx.is_finite() && vy.is_finite() && wz.is_finite()) {
            return Err(ControlError::NonFinite("velocity command"));
        }
        self.target = Vector3::new(vx, vy, wz);
        Ok(())
    }

    /// The ramped base velocity currently applied (vx, vy, ωz).
    pub fn current_velocity(&self) -> Vector3<f64> {
        self.current
    }

    /// Geometry of wheel `i`.
    pub fn wheel(&self, i: usize) -> Option<WheelGeometry> {
        self.wheels.get(i).copied()
    }

    /// Replaces the geometry of wheel `i` (e.g. positions measured at start); a radius that
    /// is not > 0 is ignored.
    pub fn set_wheel(&mut self, i: usize, geo: WheelGeometry) {
        if let Some(w) = self.wheels.get_mut(i)
            && geo.radius.is_finite()
            && geo.radius > 0.0
        {
            *w = geo;
            if let Some(h) = self.heading.get_mut(i) {
                *h = 0.0;
            }
            if let Some(o) = self.out.get_mut(i) {
                o.steering_angle = geo.steering_offset;
                o.wheel_speed = 0.0;
            }
        }
    }

    /// Outputs of the last step.
    pub fn commands(&self) -> &[WheelCommand] {
        &self.out
    }

    /// Yaw rate (rad/s) the heading hold added in the last step (0 when off or not holding).
    pub fn heading_hold_rate(&self) -> f64 {
        self.hold_rate
    }

    /// Stops at once (no ramp): zero velocity, steering held, heading hold released.
    pub fn halt(&mut self) {
        self.target = Vector3::zeros();
        self.current = Vector3::zeros();
        self.heading_ref = None;
        self.hold_rate = 0.0;
        for o in &mut self.out {
            o.wheel_speed = 0.0;
        }
    }

    /// One step of period `dt` (s): ramps the velocity, then computes each wheel's command.
    /// No heading hold (see [`step_with_yaw`](Self::step_with_yaw)).
    pub fn step(&mut self, dt: f64) -> &[WheelCommand] {
        self.hold_rate = 0.0;
        self.step_inner(dt)
    }

    /// As [`step`](Self::step), with the base's measured yaw ψ (rad, world, about +z) for the
    /// heading hold. With `heading_hold_gain` 0, or a non-finite ψ, this is `step`.
    pub fn step_with_yaw(&mut self, dt: f64, yaw: f64) -> &[WheelCommand] {
        self.hold_rate = 0.0;
        let k = self.limits.heading_hold_gain;
        if k > 0.0 && yaw.is_finite() {
            let driving = self.target.x != 0.0 || self.target.y != 0.0;
            if self.target.z != 0.0 || !driving {
                // the operator turns (or stands): follow the heading, hold none
                self.heading_ref = None;
            } else {
                let r = *self.heading_ref.get_or_insert(yaw);
                let mut e = r - yaw;
                e = (e + PI).rem_euclid(2.0 * PI) - PI;
                let m = self.limits.heading_hold_max_rate;
                self.hold_rate = (k * e).clamp(-m, m);
            }
        }
        self.step_inner(dt)
    }

    fn step_inner(&mut self, dt: f64) -> &[WheelCommand] {
        let dv = self.limits.max_linear_acc * dt;
        let dw = self.limits.max_angular_acc * dt;
        let mut lin = self.target.xy() - self.current.xy();
        if lin.norm() > dv {
            lin *= dv / lin.norm();
        }
        self.current.x += lin.x;
        self.current.y += lin.y;
        self.current.z += (self.target.z - self.current.z).clamp(-dw, dw);
        let (vx, vy, wz) = (
            self.current.x,
            self.current.y,
            self.current.z + self.hold_rate,
        );
        let max_steer = self.limits.max_steering_speed * dt;
        for i in 0..self.wheels.len() {
            let w = self.wheels[i];
            let ux = vx - wz * w.position[1];
            let uy = vy + wz * w.position[0];
            let speed = (ux * ux + uy * uy).sqrt();
            let mut sign = 1.0;
            if speed > self.limits.min_speed_for_steering {
                let mut h = uy.atan2(ux);
                if h > FRAC_PI_2 {
                    h -= PI;
                    sign = -1.0;
                } else if h < -FRAC_PI_2 {
                    h += PI;
                    sign = -1.0;
                }
                let step = (h - self.heading[i]).clamp(-max_steer, max_steer);
                self.heading[i] += step;
            } else {
                // keep the heading; the sign follows the direction along it
                let c = ux * self.heading[i].cos() + uy * self.heading[i].sin();
                if c < 0.0 {
                    sign = -1.0;
                }
            }
            // roll only the component along the current heading (no scrub while steering)
            let along = (ux * self.heading[i].cos() + uy * self.heading[i].sin()).abs();
            self.out[i] = WheelCommand {
                steering_angle: w.steering_offset + w.steering_sign * self.heading[i],
                wheel_speed: w.wheel_sign * sign * along / w.radius,
            };
        }
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wheels() -> Vec<WheelGeometry> {
        [(0.35, 0.35), (0.35, -0.35), (-0.35, 0.35), (-0.35, -0.35)]
            .iter()
            .map(|&(x, y)| WheelGeometry {
                position: [x, y],
                radius: 0.124,
                steering_offset: 0.0,
                steering_sign: 1.0,
                wheel_sign: 1.0,
            })
            .collect()
    }

    fn fast() -> DriveLimits {
        DriveLimits {
            max_linear_acc: 1e6,
            max_angular_acc: 1e6,
            max_steering_speed: 1e6,
            min_speed_for_steering: 1e-3,
            ..DriveLimits::default()
        }
    }

    #[test]
    fn heading_hold_is_off_by_default() {
        let mut a = Omnisteering::new(wheels(), fast()).unwrap();
        let mut b = a.clone();
        a.set_velocity(0.5, 0.0, 0.0).unwrap();
        b.set_velocity(0.5, 0.0, 0.0).unwrap();
        a.step_with_yaw(0.002, 0.0);
        assert_eq!(a.step_with_yaw(0.002, -0.3), b.step(0.002));
        assert_eq!(a.heading_hold_rate(), 0.0);
    }

    #[test]
    fn heading_hold_turns_back_to_the_held_yaw() {
        let lim = DriveLimits {
            heading_hold_gain: 2.0,
            heading_hold_max_rate: 0.5,
            ..fast()
        };
        let mut o = Omnisteering::new(wheels(), lim).unwrap();
        o.set_velocity(1.0, 0.0, 0.0).unwrap();
        o.step_with_yaw(0.002, 0.1); // holds ψ = 0.1 rad
        // a box turned the robot right by 0.05 rad: ωz = 2 · 0.05 = 0.1 rad/s to the left
        o.step_with_yaw(0.002, 0.05);
        assert!((o.heading_hold_rate() - 0.1).abs() < 1e-12);
        // left wheels (y > 0) roll slower than right ones: v_i = (vx − ωz·y_i, ωz·x_i)
        let c = o.commands();
        let v = |y: f64| (1.0 - 0.1 * y).hypot(0.1 * 0.35);
        assert!((c[0].wheel_speed * 0.124 - v(0.35)).abs() < 1e-9, "{c:?}");
        assert!((c[1].wheel_speed * 0.124 - v(-0.35)).abs() < 1e-9, "{c:?}");
        // large errors are clamped, and wrap across ±π
        o.step_with_yaw(0.002, 0.1 - 1.0);
        assert!((o.heading_hold_rate() - 0.5).abs() < 1e-12);
        o.step_with_yaw(0.002, 0.1 + 2.0 * PI + 0.01);
        assert!((o.heading_hold_rate() + 0.02).abs() < 1e-9);
        // a commanded turn releases the hold; going straight again holds the new heading
        o.set_velocity(1.0, 0.0, 0.3).unwrap();
        o.step_with_yaw(0.002, 0.7);
        assert_eq!(o.heading_hold_rate(), 0.0);
        o.set_velocity(1.0, 0.0, 0.0).unwrap();
        o.step_with_yaw(0.002, 0.8);
        assert_eq!(o.heading_hold_rate(), 0.0);
        o.step_with_yaw(0.002, 0.75);
        assert!((o.heading_hold_rate() - 0.1).abs() < 1e-12);
        // standing still holds nothing
        o.halt();
        o.step_with_yaw(0.002, 0.0);
        assert_eq!(o.heading_hold_rate(), 0.0);
    }

    #[test]
    fn straight_and_sideways() {
        let mut o = Omnisteering::new(wheels(), fast()).unwrap();
        o.set_velocity(0.5, 0.0, 0.0).unwrap();
        for c in o.step(0.002) {
            assert!(c.steering_angle.abs() < 1e-12);
            assert!((c.wheel_speed - 0.5 / 0.124).abs() < 1e-9); // 4.0323 rad/s
        }
        o.set_velocity(0.0, 0.3, 0.0).unwrap();
        for c in o.step(0.002) {
            assert!((c.steering_angle - FRAC_PI_2).abs() < 1e-9);
            assert!((c.wheel_speed - 0.3 / 0.124).abs() < 1e-9);
        }
    }

    #[test]
    fn turning_in_place() {
        // ωz = 1 rad/s: front-left wheel (0.35, 0.35) moves at (−0.35, 0.35) → heading 135°,
        // folded to −45° with the wheel reversed; speed 0.35√2 / 0.124
        let mut o = Omnisteering::new(wheels(), fast()).unwrap();
        o.set_velocity(0.0, 0.0, 1.0).unwrap();
        let c = o.step(0.002)[0];
        assert!(
            (c.steering_angle + std::f64::consts::FRAC_PI_4).abs() < 1e-9,
            "{c:?}"
        );
        assert!((c.wheel_speed + 0.35 * 2f64.sqrt() / 0.124).abs() < 1e-9);
    }

    #[test]
    fn ramps_limit_acceleration_and_steering() {
        let lim = DriveLimits {
            max_linear_acc: 0.5,
            max_angular_acc: 0.5,
            max_steering_speed: 3.0,
            min_speed_for_steering: 1e-3,
            ..DriveLimits::default()
        };
        let mut o = Omnisteering::new(wheels(), lim).unwrap();
        o.set_velocity(1.0, 0.0, 0.0).unwrap();
        o.step(0.002);
        assert!((o.current_velocity().x - 0.001).abs() < 1e-12); // 0.5 m/s² · 2 ms
        for _ in 0..999 {
            o.step(0.002);
        }
        assert!((o.current_velocity().x - 1.0).abs() < 1e-9);
        o.set_velocity(0.0, 1.0, 0.0).unwrap();
        let before = o.commands()[0].steering_angle;
        o.step(0.002);
        let after = o.commands()[0].steering_angle;
        assert!((after - before).abs() <= 3.0 * 0.002 + 1e-12);
        assert!(o.set_velocity(f64::NAN, 0.0, 0.0).is_err());
        assert!(
            Omnisteering::new(
                vec![WheelGeometry {
                    radius: 0.0,
                    ..wheels()[0]
                }],
                lim
            )
            .is_err()
        );
    }
}
