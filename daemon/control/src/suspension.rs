//! The full control cycle on `chiron-model`'s [`Data`]: four leg impedance tasks
//! (`base_link → contact_i`), contact-force estimate, attitude, joint impedance for every joint
//! no leg task owns, omnisteering, and the torque assembly of eq. 3.21 — into a preallocated
//! joint-torque vector with no allocation per cycle.
//!
//! Joint ownership: a leg task owns the joints of its chain except the steering joint
//! (ankle-yaw), which is left to steering as in the thesis (its column of the leg Jacobian is
//! zeroed, so the leg task is the 4-DOF hip-yaw/hip-pitch/knee/ankle-pitch chain and the yaw of
//! the contact frame is the steering's). Steering joints, wheel joints and every other joint
//! (upper body) get joint impedance with gains from the `joint_gains` table, on top of the
//! gravity torque of eq. 3.21: steering joints track the omnisteering angle, wheels its speed,
//! the rest hold the posture they had at [`SuspensionController::start`].
//!
//! The limits the thesis's law leaves out (issue 11): the contact estimate is non-negative and
//! skips legs the [`ContactDetector`] finds lifted; the stack's `JointLimits` /
//! `VelocityLimits` constraints are soft limits in torque mode ([`JointLimitGuard`]); the
//! attitude command is clamped with anti-windup and ramps out when switched off
//! ([`crate::attitude`]); and each leg's orientation reference turns with its steering joint,
//! so steering does not load the hip through the yaw stiffness (the steering joint is not part
//! of the leg task, so its rotation is not an error of it).

use chiron_model::{Data, FrameChain, FrameId, FrameMotion, Model};
use nalgebra::{DVector, Matrix6, Matrix6xX, UnitQuaternion, Vector3, Vector4, Vector6};

use crate::ControlError;
use crate::attitude::{AttitudeController, AttitudeLimits, AttitudeTrip, AxisGains, LegOffset};
use crate::config::{AttitudeLimitsEntry, SuspensionConfig};
use crate::contact::{ContactDetector, ContactEstimator};
use crate::impedance::{
    CartesianImpedance, ImpedanceGains, LegKinematics, LegReference, TaskTerms,
};
use crate::joint_impedance::JointImpedance;
use crate::limits::{JointBounds, JointLimitGuard};
use crate::omnisteering::{Omnisteering, WheelGeometry};
use crate::smoothing::FirstOrderFilter;
use crate::stage::{NoProbe, Stage, StageProbe};

/// Inputs of one cycle besides the model data (which must already be updated at `q`, `v`).
#[derive(Clone, Copy, Debug)]
pub struct CycleInput<'a> {
    /// Configuration q (length nq, model conventions).
    pub q: &'a [f64],
    /// Generalised velocity v (length nv, model conventions).
    pub v: &'a [f64],
    /// Base orientation in the world from the IMU.
    pub imu_orientation: UnitQuaternion<f64>,
    /// Base angular velocity from the IMU (rad/s, base frame).
    pub imu_angular_velocity: Vector3<f64>,
}

/// Per-leg telemetry of the last cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LegTelemetry {
    /// x̃ = x_d − x (m; unitless r sin θ), base frame.
    pub pose_error: Vector6<f64>,
    /// Impedance wrench F of eq. 3.20 (N; N·m), base frame.
    pub wrench: Vector6<f64>,
    /// Diagonal of K_ω (eq. 3.30), (rad/s)².
    pub k_omega: Vector6<f64>,
    /// Estimated vertical contact force F_z (N, world z, positive pushing up).
    pub contact_fz: f64,
    /// Attitude offset added to the reference (eq. 5.6).
    pub attitude: LegOffset,
    /// Current (filtered) reference position (m, base frame).
    pub reference: Vector3<f64>,
    /// Whether the contact detector has the leg in contact (it carries weight-support push).
    pub in_contact: bool,
}

/// Telemetry of the last cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Per leg, in stack order.
    pub legs: [LegTelemetry; 4],
    /// Base roll and pitch measured by the attitude controller (rad).
    pub roll_pitch: (f64, f64),
    /// Attitude trip, if any. It latches until the attitude controller is reset (plugin
    /// start) or switched off (its offsets then ramp out); the daemon's safe state keys on it.
    pub attitude_trip: Option<AttitudeTrip>,
    /// Attitude axes (roll, pitch) held by the anti-windup this cycle.
    pub attitude_frozen: [bool; 2],
    /// The attitude offsets are ramping out (controller switched off).
    pub attitude_ramping_out: bool,
    /// Number of actuated joints inside a soft position or velocity limit zone this cycle.
    pub joints_in_limit_zone: u32,
    /// Number of completed cycles since start.
    pub cycles: u64,
}

struct Leg {
    contact: FrameId,
    steering_v: Option<usize>,
    /// q index of the steering joint.
    steering_q: Option<usize>,
    /// Steering axis in the contact frame, and the steering angle at start (rad).
    steer_axis: Vector3<f64>,
    steer_q0: f64,
    /// Actuated indices of the joints the leg task owns, chain order, and their child frames.
    owned_joints: Vec<(usize, FrameId)>,
    imp: CartesianImpedance,
    jac: Matrix6xX<f64>,
    /// The DOFs moving the contact relative to the base (the non-zero Jacobian columns).
    chain: FrameChain,
    /// The relative Jacobian on `chain`'s columns only (6 × chain length).
    jac_c: Matrix6xX<f64>,
    /// Column of the steering joint in `jac_c`.
    steer_k: Option<usize>,
    target_gains: ImpedanceGains,
    target_pos: Vector3<f64>,
    target_rot: UnitQuaternion<f64>,
    start_pos: Vector3<f64>,
    cur_pos: Vector3<f64>,
    cur_rot: UnitQuaternion<f64>,
}

/// The active-suspension controller: everything of one cycle, preallocated.
pub struct SuspensionController {
    base: FrameId,
    legs: Vec<Leg>,
    nv: usize,
    n_act: usize,
    period: f64,
    gain_filter: FirstOrderFilter,
    ref_filter: FirstOrderFilter,
    y: DVector<f64>,
    minv_c: DVector<f64>,
    z_row: DVector<f64>,
    z_rows: nalgebra::DMatrix<f64>,
    contact: ContactEstimator,
    detector: ContactDetector,
    contact_enabled: bool,
    attitude: AttitudeController,
    attitude_enabled: bool,
    attitude_cfg: AttitudeLimitsEntry,
    safety_max_angle: f64,
    guard: JointLimitGuard,
    follow_steering: bool,
    joints: JointImpedance,
    steering_slot: [Option<usize>; 4],
    wheel_slot: [Option<usize>; 4],
    wheel_frames: [Option<(usize, FrameId)>; 4],
    drive: Omnisteering,
    /// Effort limit of each actuated joint (N·m or N, model order; `+inf` if the URDF gives
    /// none): the torque is clamped to it, the torque the drive can apply. The rate of change
    /// is limited by the daemon on its final command, from the torque the HAL reports as
    /// applied (`chirond`'s `safety.torque_rate`), not here.
    effort_max: DVector<f64>,
    started: bool,
    telemetry: Telemetry,
}

fn frame(model: &Model, name: &str) -> Result<FrameId, ControlError> {
    model
        .frame_id(name)
        .ok_or_else(|| ControlError::Model(format!("frame `{name}` is not in the model")))
}

fn joint_v(model: &Model, name: &str) -> Result<usize, ControlError> {
    model
        .joint_index(name)
        .map(|j| model.joints()[j].idx_v)
        .ok_or_else(|| ControlError::Model(format!("joint `{name}` is not in the model")))
}

/// Classical J̇q̇ of frame `b` relative to frame `a`, expressed in `a` (m/s²; rad/s²): the
/// second time derivative of `ᵃp_b` and the derivative of `ᵃω_ab` at zero acceleration.
/// Built from the model's world-aligned frame quantities:
/// `R_aᵀ (r̈ − α_a × r − 2 ω_a × ṙ + ω_a × (ω_a × r))` and `R_aᵀ (α_b − α_a − ω_a × (ω_b − ω_a))`.
pub fn relative_jdot_v(data: &Data, model: &Model, a: FrameId, b: FrameId) -> Vector6<f64> {
    relative_jdot_v_of(&data.frame_motion(model, a), &data.frame_motion(model, b))
}

/// [`relative_jdot_v`] from the two frames' [`FrameMotion`]s (frame `a`'s and frame `b`'s),
/// for a caller that has them already.
pub fn relative_jdot_v_of(ma: &FrameMotion, mb: &FrameMotion) -> Vector6<f64> {
    let (pa, pb) = (&ma.pose, &mb.pose);
    let (va, vb) = (&ma.velocity, &mb.velocity);
    let (aa, ab) = (&ma.jdot_v, &mb.jdot_v);
    let r = pb.translation - pa.translation;
    let rd: Vector3<f64> = vb.fixed_rows::<3>(0) - va.fixed_rows::<3>(0);
    let rdd: Vector3<f64> = ab.fixed_rows::<3>(0) - aa.fixed_rows::<3>(0);
    let wa: Vector3<f64> = va.fixed_rows::<3>(3).into_owned();
    let wb: Vector3<f64> = vb.fixed_rows::<3>(3).into_owned();
    let al_a: Vector3<f64> = aa.fixed_rows::<3>(3).into_owned();
    let al_b: Vector3<f64> = ab.fixed_rows::<3>(3).into_owned();
    let rt = pa.rotation.transpose();
    let lin = rt * (rdd - al_a.cross(&r) - 2.0 * wa.cross(&rd) + wa.cross(&wa.cross(&r)));
    let ang = rt * (al_b - al_a - wa.cross(&(wb - wa)));
    let mut out = Vector6::zeros();
    out.fixed_rows_mut::<3>(0).copy_from(&lin);
    out.fixed_rows_mut::<3>(3).copy_from(&ang);
    out
}

impl SuspensionController {
    /// Resolves frames and joints against `model` and preallocates every buffer.
    /// Errors name the missing frame or joint, or the joint no gain rule matches.
    pub fn new(model: &Model, cfg: &SuspensionConfig) -> Result<Self, ControlError> {
        if !model.is_floating_base() {
            return Err(ControlError::Model(
                "the suspension controller needs a floating-base model".into(),
            ));
        }
        let nv = model.nv();
        let n_act = nv - 6;
        let base_name = &cfg.stack.legs[0].1.base_link;
        let base = frame(model, base_name)?;
        let reg = cfg.regularisation();
        // wheels / steering joints by contact frame
        let mut legs = Vec::with_capacity(4);
        let mut steering_slot = [None; 4];
        let mut wheel_slot = [None; 4];
        let mut wheel_frames = [None; 4];
        let mut wheels = Vec::with_capacity(4);
        for (i, (key, task)) in cfg.stack.legs.iter().enumerate() {
            if &task.base_link != base_name {
                return Err(ControlError::Model(format!(
                    "leg task `{key}`: all legs must share base_link `{base_name}`"
                )));
            }
            let contact = frame(model, &task.distal_link)?;
            let w = cfg
                .file
                .omnisteering
                .wheels
                .iter()
                .find(|w| w.contact_frame == task.distal_link);
            let mut steering_q = None;
            let steering_v = match w {
                Some(w) => {
                    steering_q = model
                        .joint_index(&w.steering_joint)
                        .map(|j| model.joints()[j].idx_q);
                    let sv = joint_v(model, &w.steering_joint)?;
                    let wv = joint_v(model, &w.wheel_joint)?;
                    steering_slot[i] = Some(sv - 6);
                    wheel_slot[i] = Some(wv - 6);
                    let j = model.joint_index(&w.wheel_joint).unwrap_or(0);
                    let child = &model.joints()[j].child_link;
                    wheel_frames[i] = Some((j, frame(model, child)?));
                    wheels.push(WheelGeometry {
                        position: [0.0, 0.0],
                        radius: w.radius,
                        steering_offset: 0.0,
                        steering_sign: w.steering_sign,
                        wheel_sign: w.wheel_sign,
                    });
                    Some(sv)
                }
                None => None,
            };
            let gains = task.gains();
            let chain = model.chain(base, contact);
            let steer_k = steering_v.and_then(|sv| chain.dofs().iter().position(|&d| d == sv));
            legs.push(Leg {
                contact,
                steering_v,
                steering_q,
                steer_axis: Vector3::z(),
                steer_q0: 0.0,
                owned_joints: Vec::new(),
                imp: CartesianImpedance::new(nv, gains, reg),
                jac: Matrix6xX::zeros(nv),
                jac_c: Matrix6xX::zeros(chain.len()),
                chain,
                steer_k,
                target_gains: gains,
                target_pos: Vector3::zeros(),
                target_rot: UnitQuaternion::identity(),
                start_pos: Vector3::zeros(),
                cur_pos: Vector3::zeros(),
                cur_rot: UnitQuaternion::identity(),
            });
        }
        // leg-owned joints: the chains base → contact (structural non-zero columns)
        let mut data = Data::new(model);
        let q0 = model.neutral_configuration();
        let v0 = DVector::zeros(nv);
        data.update_kinematics(model, q0.as_slice(), v0.as_slice())
            .map_err(|e| ControlError::Model(format!("model update: {e}")))?;
        let mut owned = vec![false; n_act];
        let mut jac = Matrix6xX::zeros(nv);
        for leg in &mut legs {
            data.relative_jacobian(model, base, leg.contact, &mut jac);
            for c in 6..nv {
                if jac.column(c).iter().any(|v| *v != 0.0) && Some(c) != leg.steering_v {
                    owned[c - 6] = true;
                    if let Some(j) = model.joints().iter().find(|j| j.idx_v == c) {
                        leg.owned_joints.push((c - 6, frame(model, &j.child_link)?));
                    }
                }
            }
        }
        let mut joint_list = Vec::new();
        for (k, j) in model.joints().iter().enumerate() {
            let a = j.idx_v - 6;
            if !owned[a] {
                joint_list.push((a, model.joints()[k].name.as_str()));
            }
        }
        let joints =
            JointImpedance::new(&joint_list, &cfg.joint_gains).map_err(ControlError::Model)?;
        // map steering / wheel actuated indices to slots of `joints`
        let slot_of = |a: usize| joints.joints.iter().position(|&x| x == a);
        for s in steering_slot.iter_mut().chain(wheel_slot.iter_mut()) {
            *s = s.and_then(slot_of);
        }
        let drive = Omnisteering::new(wheels, cfg.file.omnisteering.limits())
            .map_err(ControlError::Model)?;
        let period = cfg.file.period;
        let mut effort_max = DVector::from_element(n_act, f64::INFINITY);
        let mut bounds = vec![
            JointBounds {
                lower: f64::NEG_INFINITY,
                upper: f64::INFINITY,
                velocity: f64::INFINITY,
                effort: 0.0,
            };
            n_act
        ];
        for j in model.joints() {
            if j.idx_v >= 6 && j.effort.is_finite() && j.effort > 0.0 {
                effort_max[j.idx_v - 6] = j.effort;
            }
            if j.idx_v >= 6 {
                bounds[j.idx_v - 6] = JointBounds {
                    lower: j.lower,
                    upper: j.upper,
                    velocity: j.velocity,
                    effort: j.effort,
                };
            }
        }
        let guard = JointLimitGuard::new(
            &bounds,
            cfg.file.joint_limits,
            cfg.stack.joint_limits(),
            cfg.stack.velocity_limits(),
        )
        .map_err(ControlError::Model)?;
        let mut contact = ContactEstimator::new();
        contact.set_force_rate(cfg.file.contact.force_rate);
        let safety_max_angle = cfg
            .attitude_legs
            .iter()
            .map(|l| l.limits.max_angle)
            .fold(f64::INFINITY, f64::min);
        Ok(Self {
            base,
            legs,
            nv,
            n_act,
            period,
            gain_filter: FirstOrderFilter::new(cfg.file.gain_filter_rate, period),
            ref_filter: FirstOrderFilter::new(cfg.file.reference_filter_rate, period),
            y: DVector::zeros(nv),
            minv_c: DVector::zeros(nv),
            z_row: DVector::zeros(nv),
            z_rows: nalgebra::DMatrix::zeros(4, nv),
            contact,
            detector: ContactDetector::new(cfg.file.contact),
            contact_enabled: true,
            attitude: AttitudeController::new(cfg.attitude_legs),
            attitude_enabled: cfg.file.attitude_enable,
            attitude_cfg: cfg.file.attitude_limits,
            safety_max_angle,
            guard,
            follow_steering: true,
            joints,
            steering_slot,
            wheel_slot,
            wheel_frames,
            drive,
            effort_max,
            started: false,
            telemetry: Telemetry::default(),
        })
    }

    /// Number of actuated joints (length of the torque vector), model joint order.
    pub fn n_actuated(&self) -> usize {
        self.n_act
    }

    /// Bumpless start. `data` must be updated at the current state `q`. References become the
    /// current contact poses, held joints hold their current position, the drive stops, the
    /// attitude integrators clear. The torque stays continuous across the start because the
    /// daemon rate-limits its final command from the torque the HAL reports as applied.
    pub fn start(&mut self, model: &Model, data: &Data, q: &[f64]) -> Result<(), ControlError> {
        if q.len() != model.nq() {
            return Err(ControlError::Dimension("q"));
        }
        let mut room = f64::INFINITY;
        let mut leg_room = [f64::NAN; 4];
        for (li, leg) in self.legs.iter_mut().enumerate() {
            let p = data.relative_pose(model, self.base, leg.contact);
            leg.start_pos = p.translation;
            leg.target_pos = p.translation;
            leg.cur_pos = p.translation;
            leg.target_rot = p.quaternion();
            leg.cur_rot = leg.target_rot;
            // the steering axis in the contact frame (constant: the contact is fixed below the
            // steering joint) and the steering angle the reference orientation was taken at
            if let (Some(sq), Some(sv)) = (leg.steering_q, leg.steering_v)
                && let Some(j) = model.joints().iter().find(|j| j.idx_v == sv)
                && let Some(cf) = model.frame_id(&j.child_link)
            {
                let axis_world = data.frame_pose(model, cf).rotation * j.axis;
                let rc = data.frame_pose(model, leg.contact).rotation;
                leg.steer_axis = rc.transpose() * axis_world;
                leg.steer_q0 = q.get(sq).copied().unwrap_or(0.0);
            }
            // room to stretch: reach of the chain from its second joint to the contact
            // minus its length now (the leg's workspace below its start position)
            let mut first: Option<Vector3<f64>> = None;
            let mut prev = Vector3::zeros();
            let mut reach = 0.0;
            let skip = if leg.owned_joints.len() > 1 { 1 } else { 0 };
            for (_, f) in leg.owned_joints.iter().skip(skip) {
                let x = data.relative_pose(model, self.base, *f).translation;
                if first.is_some() {
                    reach += (x - prev).norm();
                } else {
                    first = Some(x);
                }
                prev = x;
            }
            if let Some(x0) = first {
                reach += (p.translation - prev).norm();
                let r = reach - (p.translation - x0).norm();
                room = room.min(r);
                leg_room[li] = r;
            }
        }
        self.apply_attitude_limits(room)?;
        self.joints.hold(&q[7..]);
        for v in &mut self.joints.qd_ref {
            *v = 0.0;
        }
        // wheel geometry from the current posture
        let rb = data.frame_pose(model, self.base).rotation;
        let mut w = 0;
        for i in 0..4 {
            let (Some(slot), Some((j, wf)), Some(sv)) = (
                self.steering_slot[i],
                self.wheel_frames[i],
                self.legs[i].steering_v,
            ) else {
                continue;
            };
            let leg = &mut self.legs[i];
            let p = data
                .relative_pose(model, self.base, leg.contact)
                .translation;
            // steering sign: z component (base frame) of the ankle-yaw angular Jacobian column
            data.relative_jacobian(model, self.base, leg.contact, &mut leg.jac);
            let steer_sign = if leg.jac[(5, sv)] >= 0.0 { 1.0 } else { -1.0 };
            // wheel sign: rolling forward along +x needs v = ω a × (r ẑ), i.e. the sign of a_y
            let axis_world = data.frame_pose(model, wf).rotation * model.joints()[j].axis;
            let a = rb.transpose() * axis_world;
            if let Some(mut geo) = self.drive.wheel(w) {
                geo.position = [p.x, p.y];
                geo.steering_offset = self.joints.q_ref[slot];
                geo.steering_sign = steer_sign;
                geo.wheel_sign = if a.y >= 0.0 { 1.0 } else { -1.0 };
                self.drive.set_wheel(w, geo);
            }
            w += 1;
        }
        self.drive.halt();
        self.attitude.reset();
        self.detector.reset();
        for (i, r) in leg_room.iter().enumerate() {
            // a leg at the end of its reach cannot drop further: lift before it gets there
            self.detector.set_max_drop(i, 0.8 * r);
        }
        self.contact.clear();
        self.telemetry = Telemetry::default();
        self.started = true;
        Ok(())
    }

    /// Resolves the attitude limits (configured values, or the legs' workspace: `room`, m, is
    /// the smallest stretch a leg has left below its start position) into the controller.
    fn apply_attitude_limits(&mut self, room: f64) -> Result<(), ControlError> {
        let c = self.attitude_cfg;
        let max_offset = c.max_offset.unwrap_or_else(|| {
            if room.is_finite() && room > 0.0 {
                (0.9 * room).clamp(0.01, 0.25)
            } else {
                0.01
            }
        });
        // largest half lever arm (eq. 5.3) over legs and axes at start
        let mut half_d: f64 = 0.0;
        for i in 0..4 {
            let cfg = self.attitude.leg_config(i);
            let p = self.legs[i].start_pos;
            half_d = half_d
                .max(0.5 * (p.y - self.legs[cfg.roll_pair].start_pos.y).abs())
                .max(0.5 * (p.x - self.legs[cfg.pitch_pair].start_pos.x).abs());
        }
        let half_d = half_d.max(1e-3);
        let max_alpha = match c.max_alpha {
            Some(deg) => deg.to_radians(),
            None => self
                .safety_max_angle
                .min((max_offset / half_d).min(1.0).asin()),
        };
        self.attitude.set_limits(AttitudeLimits {
            max_alpha,
            max_alpha_rate: c.max_offset_rate / half_d,
            max_offset,
            ramp_out_time: c.ramp_out_time,
        })
    }

    /// Whether each leg's orientation reference turns with its steering joint (`true`, the
    /// default). `false` is the law before issue 11 — a fixed orientation reference, so the
    /// yaw stiffness fights every steering angle through the hip — kept to measure the
    /// difference.
    pub fn set_reference_follows_steering(&mut self, on: bool) {
        self.follow_steering = on;
    }

    /// The attitude controller (its integrator states, limits and flags).
    pub fn attitude(&self) -> &AttitudeController {
        &self.attitude
    }

    /// The contact detector (which legs are in contact).
    pub fn contact_detector(&self) -> &ContactDetector {
        &self.detector
    }

    /// The attitude limits in use (resolved at [`start`](Self::start)).
    pub fn attitude_limits(&self) -> &AttitudeLimits {
        self.attitude.limits()
    }

    /// Runs every leg's Λ and damping design on the general-purpose nalgebra eigensolvers
    /// (`true`, the numerics before issue 17) instead of the warm-started ones; for the
    /// in-process comparison bench (`cargo bench -p chiron-control --bench cycle`).
    pub fn set_reference_solvers(&mut self, on: bool) {
        for leg in &mut self.legs {
            leg.imp.set_reference_solvers(on);
        }
    }

    /// Sets leg `leg`'s target gains (validated; reached through the gain filter).
    pub fn set_leg_gains(&mut self, leg: usize, gains: ImpedanceGains) -> Result<(), ControlError> {
        gains.validate()?;
        let l = self.legs.get_mut(leg).ok_or(ControlError::NoLeg(leg))?;
        l.target_gains = gains;
        Ok(())
    }

    /// Current (filtered) gains of leg `leg`.
    pub fn leg_gains(&self, leg: usize) -> Option<ImpedanceGains> {
        self.legs.get(leg).map(|l| l.imp.gains)
    }

    /// Sets leg `leg`'s target contact position (m, base frame) and optionally orientation;
    /// reached through the reference filter.
    pub fn set_leg_reference(
        &mut self,
        leg: usize,
        position: Vector3<f64>,
        rotation: Option<UnitQuaternion<f64>>,
    ) -> Result<(), ControlError> {
        if !position.iter().all(|v| v.is_finite()) {
            return Err(ControlError::NonFinite("leg reference"));
        }
        let l = self.legs.get_mut(leg).ok_or(ControlError::NoLeg(leg))?;
        l.target_pos = position;
        if let Some(r) = rotation {
            l.target_rot = r;
        }
        Ok(())
    }

    /// Sets leg `leg`'s target as an offset from its start position (m, base frame), e.g.
    /// `(0, 0, 0.10)` for the thesis's step response.
    pub fn set_leg_offset(&mut self, leg: usize, offset: Vector3<f64>) -> Result<(), ControlError> {
        let start = self
            .legs
            .get(leg)
            .ok_or(ControlError::NoLeg(leg))?
            .start_pos;
        self.set_leg_reference(leg, start + offset, None)
    }

    /// Leg `leg`'s current (filtered) reference as an offset from its start position (m,
    /// base frame, without the attitude offset).
    pub fn leg_reference_offset(&self, leg: usize) -> Option<Vector3<f64>> {
        self.legs.get(leg).map(|l| l.cur_pos - l.start_pos)
    }

    /// Like [`SuspensionController::set_leg_offset`], but the reference jumps there at once
    /// instead of through the reference filter: the step of a step-response test (§4.1,
    /// Fig. 4.1–4.2).
    pub fn step_leg_offset(
        &mut self,
        leg: usize,
        offset: Vector3<f64>,
    ) -> Result<(), ControlError> {
        self.set_leg_offset(leg, offset)?;
        let l = &mut self.legs[leg];
        l.cur_pos = l.target_pos;
        Ok(())
    }

    /// Enables or disables the attitude controller (the thesis's `stab_control_enable`).
    /// Disabling ramps the offsets out over `attitude_limits.ramp_out_time` (no step);
    /// enabling resets the integrators and trip, or, mid-ramp-out, continues from the current
    /// command (no step either).
    pub fn set_attitude_enabled(&mut self, on: bool) {
        if on && !self.attitude_enabled {
            if self.attitude.ramping_out() {
                self.attitude.cancel_ramp_out();
            } else {
                self.attitude.reset();
            }
            self.telemetry.attitude_trip = None;
        }
        if !on && self.attitude_enabled {
            self.attitude.start_ramp_out();
            self.telemetry.attitude_trip = None;
        }
        self.attitude_enabled = on;
    }

    /// Enables or disables the contact-force estimate and its torque (eq. 3.25–3.28, the
    /// −J_cᵀ F_c term of eq. 3.21); on by default. Off, the torque is gravity + impedance +
    /// joint impedance only, and the reported contact forces are zero: the right law for a
    /// fixed base in the air (thesis §4.1, Fig. 4.1a), where no ground carries the weight
    /// and the estimated forces would push the legs down into nothing.
    pub fn set_contact_estimate_enabled(&mut self, on: bool) {
        self.contact_enabled = on;
    }

    /// Whether the contact-force estimate and its torque are applied.
    pub fn contact_estimate_enabled(&self) -> bool {
        self.contact_enabled
    }

    /// Whether the attitude controller runs.
    pub fn attitude_enabled(&self) -> bool {
        self.attitude_enabled
    }

    /// Sets the attitude gains of every leg (validated).
    pub fn set_attitude_gains(
        &mut self,
        roll: AxisGains,
        pitch: AxisGains,
    ) -> Result<(), ControlError> {
        roll.validate()?;
        pitch.validate()?;
        self.attitude.set_gains(roll, pitch);
        Ok(())
    }

    /// Sets the omnisteering base velocity command (m/s, m/s, rad/s; base frame).
    pub fn set_drive_velocity(&mut self, vx: f64, vy: f64, wz: f64) -> Result<(), ControlError> {
        self.drive.set_velocity(vx, vy, wz)
    }

    /// Telemetry of the last cycle.
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// The joint-impedance part (joints no leg task owns): indices, gains, references.
    pub fn joint_impedance(&self) -> &JointImpedance {
        &self.joints
    }

    /// Last estimated contact forces F_z (N, world z up), stack order; zero while the
    /// estimate is off ([`set_contact_estimate_enabled`](Self::set_contact_estimate_enabled)).
    pub fn contact_forces(&self) -> &Vector4<f64> {
        self.contact.forces()
    }

    /// One full control cycle. `data` must have been updated (`Data::update`) at
    /// `input.q`, `input.v`. Writes the joint torques (N·m, actuated joints in model order,
    /// length [`n_actuated`](Self::n_actuated)) into `tau`. Allocation-free.
    ///
    /// An attitude trip does not fail the cycle: the attitude offsets freeze and
    /// `telemetry().attitude_trip` reports it (the caller decides the safe state).
    pub fn cycle(
        &mut self,
        model: &Model,
        data: &mut Data,
        input: &CycleInput<'_>,
        tau: &mut [f64],
    ) -> Result<&Telemetry, ControlError> {
        self.cycle_probed(model, data, input, tau, &mut NoProbe)
    }

    /// [`cycle`](Self::cycle) with a mark at the end of each [`Stage`] (for the stage
    /// benchmark; `cycle` passes [`NoProbe`], whose marks compile to nothing).
    pub fn cycle_probed<P: StageProbe>(
        &mut self,
        model: &Model,
        data: &mut Data,
        input: &CycleInput<'_>,
        tau: &mut [f64],
        probe: &mut P,
    ) -> Result<&Telemetry, ControlError> {
        if !self.started {
            return Err(ControlError::Model("cycle before start".into()));
        }
        let nv = self.nv;
        if tau.len() != self.n_act || input.v.len() != nv || input.q.len() != model.nq() {
            return Err(ControlError::Dimension("cycle input/output"));
        }
        // C q̇ = h − g, and L⁻ᵀ C q̇ (M = Lᵀ D L; one sparse half-solve shared by the four
        // legs, each forms J M⁻¹ C q̇ = (L⁻ᵀ Jᵀ)ᵀ D⁻¹ L⁻ᵀ C q̇ on its chain)
        let h = data.bias_forces();
        let g = data.gravity_forces();
        for i in 0..nv {
            self.minv_c[i] = h[i] - g[i];
        }
        if !data.solve_lt_in_place(model, self.minv_c.as_mut_slice()) {
            return Err(ControlError::NotPositiveDefinite(
                "mass matrix (not factorised)",
            ));
        }
        probe.mark(Stage::Bias);
        // attitude (eq. 5.1–5.6)
        // the base's and each contact's pose, twist and J̇q̇, evaluated once for the cycle
        let base_m = data.frame_motion(model, self.base);
        let mut contact_m = [base_m; 4];
        let mut contacts = [Vector3::zeros(); 4];
        for (i, leg) in self.legs.iter().enumerate() {
            contact_m[i] = data.frame_motion(model, leg.contact);
            contacts[i] = base_m.pose.inverse_compose(&contact_m[i].pose).translation;
        }
        let mut offsets = [LegOffset::default(); 4];
        // legs that cannot follow their offset (tracking error, a joint in its limit zone,
        // both from the last cycle) hold the attitude integration that way (anti-windup)
        let sat = self.attitude_cfg.saturation_error;
        for i in 0..4 {
            let e = self.telemetry.legs[i].pose_error[2];
            let in_zone = self.legs[i]
                .owned_joints
                .iter()
                .any(|(a, _)| self.guard.active(*a));
            self.attitude
                .set_leg_saturated(i, in_zone || e > sat, in_zone || e < -sat);
        }
        if !self.attitude_enabled && !self.attitude.is_at_rest() {
            self.attitude.step_ramp_out(&contacts, self.period);
            offsets = *self.attitude.offsets();
        }
        if self.attitude_enabled {
            match self.attitude.step(
                &input.imu_orientation,
                &input.imu_angular_velocity,
                &contacts,
                self.period,
            ) {
                Ok(o) => offsets = *o,
                Err(t) => {
                    offsets = *self.attitude.offsets();
                    self.telemetry.attitude_trip = Some(t);
                }
            }
            self.telemetry.roll_pitch = self.attitude.measured;
        }
        self.telemetry.attitude_frozen = self.attitude.frozen_axes();
        self.telemetry.attitude_ramping_out = self.attitude.ramping_out();
        probe.mark(Stage::Attitude);
        // legs (eq. 3.20)
        self.y.fill(0.0);
        for (i, leg) in self.legs.iter_mut().enumerate() {
            // smoothing of gains and references
            let gf = self.gain_filter;
            for k in 0..6 {
                leg.imp.gains.stiffness[k] =
                    gf.step(leg.imp.gains.stiffness[k], leg.target_gains.stiffness[k]);
                leg.imp.gains.damping_ratio[k] = gf.step(
                    leg.imp.gains.damping_ratio[k],
                    leg.target_gains.damping_ratio[k],
                );
            }
            let rf = self.ref_filter;
            for k in 0..3 {
                leg.cur_pos[k] = rf.step(leg.cur_pos[k], leg.target_pos[k]);
            }
            leg.cur_rot = leg
                .cur_rot
                .try_slerp(&leg.target_rot, rf.alpha(), 1e-12)
                .unwrap_or(leg.target_rot);

            // the leg Jacobian on its chain's columns only (the other n_v − k are zero)
            data.relative_jacobian_compact_at(
                &leg.chain,
                &base_m.pose,
                &contact_m[i].pose,
                &mut leg.jac_c,
            );
            if let Some(k) = leg.steer_k {
                leg.jac_c.column_mut(k).fill(0.0);
            }
            let mut l = Matrix6::zeros();
            let mut jminv_c = Vector6::zeros();
            if !data.j_minv_jt_compact_with(
                model,
                &leg.chain,
                &leg.jac_c,
                self.minv_c.as_slice(),
                &mut l,
                &mut jminv_c,
            ) {
                return Err(ControlError::NotPositiveDefinite(
                    "mass matrix (not factorised)",
                ));
            }
            let mut twist = Vector6::zeros();
            for (k, &d) in leg.chain.dofs().iter().enumerate() {
                let col = leg.jac_c.column(k);
                let vc = input.v[d];
                if d >= 6 && vc != 0.0 {
                    twist += col * vc;
                }
            }
            let pose = base_m.pose.inverse_compose(&contact_m[i].pose);
            // J̇q̇ of the full chain; the steering joint's column is zeroed in J but its rate
            // still enters here (small: the ankle-yaw axis passes close to the contact point)
            let jd = relative_jdot_v_of(&base_m, &contact_m[i]);
            let off = offsets[i];
            // the orientation reference turns with the steering joint (its rotation about
            // its own axis, expressed in the contact frame, since the start)
            let mut rot = leg.cur_rot.to_rotation_matrix().into_inner();
            if self.follow_steering
                && let Some(sq) = leg.steering_q
                && let Some(qs) = input.q.get(sq)
            {
                let turn = nalgebra::Rotation3::from_axis_angle(
                    &nalgebra::Unit::new_normalize(leg.steer_axis),
                    qs - leg.steer_q0,
                );
                rot *= turn.matrix();
            }
            let mut reference = LegReference {
                position: leg.cur_pos,
                rotation: rot,
                velocity: Vector6::zeros(),
                acceleration: Vector6::zeros(),
            };
            reference.position.z += off.dz;
            reference.velocity[2] = off.dz_dot;
            reference.acceleration[2] = off.dz_ddot;
            let kin = LegKinematics {
                position: &pose.translation,
                rotation: &pose.rotation,
                jacobian: &leg.jac_c,
                jdot_qdot: &jd,
            };
            probe.mark(Stage::LegKinematics);
            leg.imp.compute_compact_probe(
                &kin,
                leg.chain.dofs(),
                &reference,
                &TaskTerms { l, jminv_c, twist },
                self.y.as_mut_slice(),
                probe,
            )?;
            let out = leg.imp.output();
            let t = &mut self.telemetry.legs[i];
            t.pose_error = out.error.pose;
            t.wrench = out.wrench;
            t.k_omega = out.k_omega;
            t.attitude = off;
            t.reference = reference.position;
        }
        // contact estimate (eq. 3.25–3.28) and its torque (eq. 3.21), unless switched off
        let g = data.gravity_forces();
        if self.contact_enabled {
            for (i, leg) in self.legs.iter().enumerate() {
                // the world-z row of the contact Jacobian (eq. 3.27 needs no other)
                data.frame_jacobian_row(model, leg.contact, 2, self.z_row.as_mut_slice());
                for c in 0..nv {
                    self.z_rows[(i, c)] = self.z_row[c];
                }
            }
            let g_fb = Vector6::from_iterator(g.iter().take(6).copied());
            let mut err_z = [0.0; 4];
            let mut kz = [0.0; 4];
            let mut zc = [0.0; 4];
            for i in 0..4 {
                err_z[i] = self.telemetry.legs[i].pose_error[2];
                kz[i] = self.legs[i].imp.gains.stiffness[2];
                zc[i] = contacts[i].z;
            }
            let in_contact = self
                .detector
                .update(self.contact.forces(), &err_z, &zc, &kz);
            self.contact
                .estimate_in_contact(&g_fb, &self.z_rows, in_contact, self.period)?;
            self.contact.add_contact_torque(&self.z_rows, &mut self.y)?;
        } else {
            self.contact.clear();
            self.detector.reset();
        }
        let in_contact = self.detector.in_contact();
        for (i, (t, c)) in self.telemetry.legs.iter_mut().zip(in_contact).enumerate() {
            t.contact_fz = self.contact.forces()[i];
            t.in_contact = c;
        }
        probe.mark(Stage::Contact);
        // omnisteering → joint references of steering and wheel joints
        let cmds = self
            .drive
            .step_with_yaw(self.period, input.imu_orientation.euler_angles().2);
        let mut w = 0;
        for i in 0..4 {
            if let (Some(s), Some(wh)) = (self.steering_slot[i], self.wheel_slot[i])
                && let Some(c) = cmds.get(w)
            {
                self.joints.q_ref[s] = c.steering_angle;
                self.joints.qd_ref[wh] = c.wheel_speed;
                w += 1;
            }
        }
        // eq. 3.21: τ = g − J_cᵀ F_c + Σ y_i (actuated rows) + joint impedance
        for a in 0..self.n_act {
            tau[a] = g[6 + a] + self.y[6 + a];
        }
        self.joints.compute(&input.q[7..], &input.v[6..], tau);
        // soft joint position / velocity limits (the stack's JointLimits / VelocityLimits)
        self.guard.apply(&input.q[7..], &input.v[6..], tau);
        self.telemetry.joints_in_limit_zone =
            (0..self.n_act).filter(|a| self.guard.active(*a)).count() as u32;
        // the drives cannot exceed their effort limits (a NaN stays NaN and fails the cycle
        // below: it is never replaced by an earlier value)
        for (t, m) in tau.iter_mut().zip(self.effort_max.iter()) {
            *t = t.clamp(-*m, *m);
        }
        if !tau.iter().all(|t| t.is_finite()) {
            return Err(ControlError::NonFinite("joint torque"));
        }
        self.telemetry.cycles += 1;
        probe.mark(Stage::Assembly);
        Ok(&self.telemetry)
    }
}
