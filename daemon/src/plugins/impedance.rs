//! `impedance_control`: the thesis's active suspension as an RT plugin — one Cartesian
//! impedance task per leg (base link → contact), contact-force estimate, torque assembly with
//! gravity and contact terms, joint impedance for the joints no leg task owns, omnisteering
//! for driving, and the attitude controller when enabled (the law is `chiron-control`'s
//! [`SuspensionController`]). Its output is pure joint torque (mode `Torque`).
//!
//! Parameters follow the thesis's plugin params (appendix A.3): `stack_path`,
//! `stab_controller_path` and `stab_control_enable` name the thesis's own files, read unchanged;
//! `config` is the project's suspension file (filters, limits, joint gains, omnisteering);
//! `stiffness` picks one of the shipped stiffness sets (Tables 4.1–4.3) when no `stack_path`;
//! `contact_estimate_enable` (`true` by default) switches the contact-force estimate and its
//! torque (eq. 3.25–3.28, 3.21) off for a fixed base in the air (§4.1, Fig. 4.1a);
//! `heading_hold_gain` (1/s) overrides the drive's heading hold (0 = off). The `omnisteering`
//! plugin reads the same parameters.
//!
//! An attitude safety-limit trip is a [`RunError::SafetyTrip`]: the daemon stops every plugin
//! and holds the robot (daemon hold, cause `attitude_trip`).
//!
//! Operator requests (stiffness, damping, attitude gains, drive, reference offsets and steps)
//! are checked against the robot's [`OperatorBounds`] (`operator_bounds:` of its YAML) and
//! refused with a reason naming the bound.

use crate::plugin::{CycleInput, Dynamics, Plugin, PluginRequest, RunError};
use chiron_control::attitude::AxisGains;
use chiron_control::config::{OperatorBounds, Stiffness, SuspensionConfig};
use chiron_control::suspension::{self, SuspensionController};
use chiron_ipc_types::{JointMode, JointSetpoint, MAX_LEGS, Telemetry};
use chiron_model::Model;
use chiron_model::nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Parameters (`plugins.<name>.params`).
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImpedanceParams {
    /// The project's suspension file (`config/controllers/suspension.yaml`); omitted: built-in.
    #[serde(default)]
    pub config: Option<PathBuf>,
    /// Stack of tasks file (thesis appendix A.4), overriding the suspension file's.
    #[serde(default)]
    pub stack_path: Option<PathBuf>,
    /// Attitude file (thesis appendix A.5), overriding the suspension file's.
    #[serde(default)]
    pub stab_controller_path: Option<PathBuf>,
    /// Attitude controller on (1) or off (0); omitted: the suspension file's `attitude_enable`.
    #[serde(default)]
    pub stab_control_enable: Option<u8>,
    /// `low`, `medium` or `high` (Tables 4.1–4.3) for the built-in configuration.
    #[serde(default)]
    pub stiffness: Option<String>,
    /// Contact-force estimate and its torque (eq. 3.25–3.28, 3.21) on (`true`, the default)
    /// or off (`false`: gravity compensation only, for a fixed base in the air, §4.1).
    #[serde(default, deserialize_with = "contact_estimate_flag")]
    pub contact_estimate_enable: Option<bool>,
    /// Heading hold of the drive, 1/s (`omnisteering.heading_hold_gain` of the suspension
    /// file, overridden here): 0 = off, the thesis's open-loop drive; > 0 stands in for the
    /// operator who kept the heading with the joystick (the experiments' rough-terrain drive).
    #[serde(default)]
    pub heading_hold_gain: Option<f64>,
}

/// `contact_estimate_enable`: `true` or `false` only, with the field named in the error.
fn contact_estimate_flag<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<bool>, D::Error> {
    match serde_yaml::Value::deserialize(d)? {
        serde_yaml::Value::Bool(b) => Ok(Some(b)),
        serde_yaml::Value::Null => Ok(None),
        other => {
            let shown = serde_yaml::to_string(&other).unwrap_or_default();
            Err(serde::de::Error::custom(format!(
                "contact_estimate_enable: expected a boolean (true or false), got `{}`",
                shown.trim()
            )))
        }
    }
}

impl ImpedanceParams {
    /// Resolves the controller configuration; relative paths are taken from `base_dir` (the
    /// daemon configuration's folder). Errors name the file and field.
    pub fn load(&self, base_dir: &Path) -> Result<SuspensionConfig, String> {
        let abs = |p: &PathBuf| {
            if p.is_relative() {
                base_dir.join(p)
            } else {
                p.clone()
            }
        };
        let cfg = match (&self.config, &self.stack_path, &self.stab_controller_path) {
            (None, None, None) => {
                let set = match self.stiffness.as_deref().unwrap_or("low") {
                    "low" => Stiffness::Low,
                    "medium" => Stiffness::Medium,
                    "high" => Stiffness::High,
                    other => {
                        return Err(format!(
                            "stiffness: unknown set '{other}' (low, medium, high)"
                        ));
                    }
                };
                SuspensionConfig::builtin_with_stack(set).map_err(|e| e.to_string())?
            }
            (None, _, _) => {
                return Err(
                    "stack_path / stab_controller_path need `config` (the suspension file)".into(),
                );
            }
            (Some(c), stack, att) => {
                let c = abs(c);
                if stack.is_none() && att.is_none() {
                    SuspensionConfig::load(&c).map_err(|e| e.to_string())?
                } else {
                    let file = chiron_control::config::SuspensionFile::load(&c)
                        .map_err(|e| e.to_string())?;
                    let dir = c.parent().unwrap_or(Path::new("."));
                    let stack = stack
                        .as_ref()
                        .map(&abs)
                        .unwrap_or_else(|| dir.join(&file.stack_path));
                    let att = att
                        .as_ref()
                        .map(&abs)
                        .unwrap_or_else(|| dir.join(&file.attitude_path));
                    SuspensionConfig::load_with(&c, &stack, &att).map_err(|e| e.to_string())?
                }
            }
        };
        if self.stiffness.is_some() && (self.config.is_some() || self.stack_path.is_some()) {
            return Err(
                "stiffness selects a built-in stack; give either stiffness or config/stack_path"
                    .into(),
            );
        }
        let mut cfg = cfg;
        if let Some(k) = self.heading_hold_gain {
            if !(k.is_finite() && k >= 0.0) {
                return Err(format!(
                    "heading_hold_gain: must be finite and >= 0 1/s (0 = off), got {k}"
                ));
            }
            cfg.file.omnisteering.heading_hold_gain = k;
        }
        Ok(cfg)
    }
}

/// The plugin.
pub struct ImpedanceControl {
    ctrl: SuspensionController,
    attitude_enabled: bool,
    bounds: OperatorBounds,
    tau: Vec<f64>,
}

impl ImpedanceControl {
    /// Initialises (allocates) the controller for `model`.
    pub fn new(
        model: &Model,
        cfg: &SuspensionConfig,
        attitude: Option<bool>,
    ) -> Result<Self, String> {
        let ctrl = SuspensionController::new(model, cfg).map_err(|e| e.to_string())?;
        let n = ctrl.n_actuated();
        let attitude_enabled = attitude.unwrap_or(cfg.file.attitude_enable);
        let mut p = ImpedanceControl {
            ctrl,
            attitude_enabled,
            bounds: OperatorBounds::default(),
            tau: vec![0.0; n],
        };
        p.ctrl.set_attitude_enabled(attitude_enabled);
        Ok(p)
    }

    /// Initialises the controller from the plugin's parameters: `cfg` is what
    /// [`ImpedanceParams::load`] resolved, `stab_control_enable` and `contact_estimate_enable`
    /// are applied on top.
    pub fn from_params(
        model: &Model,
        cfg: &SuspensionConfig,
        params: &ImpedanceParams,
    ) -> Result<Self, String> {
        let attitude = params.stab_control_enable.map(|v| v != 0);
        let mut p = Self::new(model, cfg, attitude)?;
        p.set_contact_estimate_enabled(params.contact_estimate_enable.unwrap_or(true));
        Ok(p)
    }

    /// Sets the operator bounds requests are checked against (the robot's
    /// `operator_bounds`; [`OperatorBounds::default`] until set).
    pub fn with_bounds(mut self, bounds: OperatorBounds) -> Self {
        self.bounds = bounds;
        self
    }

    /// Contact-force estimate and its torque on or off (see
    /// [`SuspensionController::set_contact_estimate_enabled`]).
    pub fn set_contact_estimate_enabled(&mut self, on: bool) {
        self.ctrl.set_contact_estimate_enabled(on);
    }

    /// The controller (for tests and benches).
    pub fn controller(&self) -> &SuspensionController {
        &self.ctrl
    }

    /// Sets one part of leg `leg`'s gains to `values` once they pass the operator bounds of
    /// that part. No leg `leg`: "no such leg", whatever the bounds say.
    fn set_leg_gain_part(
        &mut self,
        leg: usize,
        values: &[f64; 6],
        part: GainPart,
    ) -> Result<(), &'static str> {
        let Some(mut gains) = self.ctrl.leg_gains(leg) else {
            return Err("no such leg");
        };
        let (target, invalid) = match part {
            GainPart::Stiffness => {
                self.bounds.check_stiffness(values)?;
                (&mut gains.stiffness, "invalid stiffness")
            }
            GainPart::DampingRatio => {
                self.bounds.check_damping(values)?;
                (&mut gains.damping_ratio, "invalid damping ratio")
            }
        };
        target.copy_from_slice(values);
        self.ctrl.set_leg_gains(leg, gains).map_err(|_| invalid)
    }
}

/// Which part of a leg's impedance gains a request sets.
#[derive(Clone, Copy)]
enum GainPart {
    /// The stiffness diagonal (N/m, N·m/rad).
    Stiffness,
    /// The damping ratios ζ (unitless).
    DampingRatio,
}

impl Plugin for ImpedanceControl {
    fn kind(&self) -> &'static str {
        "impedance_control"
    }

    fn needs_dynamics(&self) -> bool {
        true
    }

    fn start(&mut self, _input: &CycleInput, dy: &mut Dynamics) -> Result<(), &'static str> {
        self.ctrl.set_attitude_enabled(self.attitude_enabled);
        // bumpless through the daemon's final rate limit (from the applied torque)
        self.ctrl
            .start(&dy.model, &dy.data, dy.q.as_slice())
            .map_err(|_| "the suspension controller could not start at this state")
    }

    fn run(
        &mut self,
        input: &CycleInput,
        dy: &mut Dynamics,
        out: &mut [JointSetpoint],
    ) -> Result<(), RunError> {
        let o = input.imu.orientation_xyzw;
        let imu = UnitQuaternion::from_quaternion(Quaternion::new(o[3], o[0], o[1], o[2]));
        let w = input.imu.angular_velocity;
        let cin = suspension::CycleInput {
            q: dy.q.as_slice(),
            v: dy.v.as_slice(),
            imu_orientation: imu,
            imu_angular_velocity: Vector3::new(w[0], w[1], w[2]),
        };
        let trip = match self
            .ctrl
            .cycle(&dy.model, &mut dy.data, &cin, &mut self.tau)
        {
            Ok(t) => t.attitude_trip.is_some(),
            Err(_) => return Err(RunError::Failed("suspension control cycle failed")),
        };
        if trip {
            return Err(RunError::SafetyTrip("attitude safety limit tripped"));
        }
        for (sp, &t) in out.iter_mut().zip(&self.tau) {
            *sp = JointSetpoint {
                mode: JointMode::Torque as u32,
                tau_ff: t,
                ..JointSetpoint::OFF
            };
        }
        Ok(())
    }

    fn handle(&mut self, request: &PluginRequest) -> Option<Result<(), &'static str>> {
        let r = match *request {
            PluginRequest::SetStiffness { leg, values } => {
                self.set_leg_gain_part(leg, &values, GainPart::Stiffness)
            }
            PluginRequest::SetDamping { leg, values } => {
                self.set_leg_gain_part(leg, &values, GainPart::DampingRatio)
            }
            PluginRequest::SetAttitudeGains { values } => {
                self.bounds.check_attitude(&values).and_then(|()| {
                    self.ctrl
                        .set_attitude_gains(
                            AxisGains {
                                kp: values[0],
                                zeta: values[1],
                            },
                            AxisGains {
                                kp: values[2],
                                zeta: values[3],
                            },
                        )
                        .map_err(|_| "invalid attitude gains")
                })
            }
            PluginRequest::SetDrive { values } => self.bounds.check_drive(&values).and_then(|()| {
                self.ctrl
                    .set_drive_velocity(values[0], values[1], values[2])
                    .map_err(|_| "invalid velocity")
            }),
            PluginRequest::SetReferenceOffset { leg, values, step } => {
                let current = match self.ctrl.leg_reference_offset(leg) {
                    Some(c) => [c.x, c.y, c.z],
                    None => return Some(Err("no such leg")),
                };
                if let Err(e) = self.bounds.check_reference(&values, &current, step) {
                    return Some(Err(e));
                }
                let offset = Vector3::new(values[0], values[1], values[2]);
                if step {
                    self.ctrl.step_leg_offset(leg, offset)
                } else {
                    self.ctrl.set_leg_offset(leg, offset)
                }
                .map_err(|_| "invalid reference offset")
            }
            PluginRequest::SetAttitudeEnabled(on) => {
                self.attitude_enabled = on;
                self.ctrl.set_attitude_enabled(on);
                Ok(())
            }
        };
        Some(r)
    }

    fn telemetry(&self, out: &mut Telemetry) {
        let t = self.ctrl.telemetry();
        out.base_roll_pitch = [t.roll_pitch.0, t.roll_pitch.1];
        // the integrated attitude command α (eq. 5.1), roll and pitch (every leg's integrator
        // is the same with the shared gains: leg 1's)
        let (ar, ap) = self.ctrl.attitude().axis_states(0);
        out.attitude_command = [ar.alpha, ap.alpha];
        for (i, leg) in t.legs.iter().enumerate().take(MAX_LEGS) {
            let o = &mut out.legs[i];
            for k in 0..6 {
                o.pose_error[k] = leg.pose_error[k];
                o.impedance_wrench[k] = leg.wrench[k];
                o.stiffness_eigen[k] = leg.k_omega[k];
            }
            o.contact_fz = leg.contact_fz;
            o.attitude_dz = leg.attitude.dz;
            o.z_reference = leg.reference.z + leg.attitude.dz;
            o.z_actual = leg.reference.z - leg.pose_error[2] + leg.attitude.dz;
        }
    }
}
