//! Configuration: the thesis's own files read unchanged (the stack of tasks of appendix A.4,
//! the attitude file of appendix A.5 with `Safety_limit` and `SettlingTime`) and the project's
//! top-level suspension file (`config/controllers/suspension.yaml`).
//!
//! Every error names the file and the field (and the line where the YAML parser knows it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_yaml::{Mapping, Value};

use crate::attitude::{AxisGains, LegAttitudeConfig, SafetyLimits};
use crate::contact::ContactParams;
use crate::impedance::ImpedanceGains;
use crate::joint_impedance::JointGainTable;
use crate::limits::JointLimitParams;
use crate::omnisteering::DriveLimits;
use crate::regularised::Regularisation;

/// A configuration error, the one type of every configuration file the daemon reads (its
/// own file, the robot YAML, the plugins' controller files): the file, the line, the field and
/// what is wrong. Displayed `file:line: field: message`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{line}: {field}: {message}")]
pub struct ConfigError {
    /// The file that was read (or a `<built-in …>` name).
    pub file: String,
    /// 1-based line, 0 when it cannot be told.
    pub line: usize,
    /// Dotted path of the field (`Leg1.stiffness`, `plugins.homing.params`), or `<document>`
    /// for syntax errors.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl ConfigError {
    /// An error about `field` of `file` whose line is not known (line 0).
    pub fn new(file: &Path, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::at(file.display().to_string(), 0, field, message)
    }

    /// An error about `field` at 1-based `line` of `file` (0: unknown).
    pub fn at(
        file: impl Into<String>,
        line: usize,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self {
            file: file.into(),
            line,
            field: field.into(),
            message: message.into(),
        }
    }

    /// A YAML parser error about `field` of `file`, at the line the parser reports.
    pub fn yaml(file: impl Into<String>, field: impl Into<String>, e: &serde_yaml::Error) -> Self {
        Self::at(
            file,
            e.location().map(|l| l.line()).unwrap_or(0),
            field,
            e.to_string(),
        )
    }
}

/// `Ok` for a finite value > 0, else the reason (without the field's name).
pub(crate) fn finite_positive(v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("must be finite and > 0, got {v}"))
    }
}

fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path)
        .map_err(|e| ConfigError::new(path, "<document>", format!("cannot read: {e}")))
}

/// The whole of `text` (read from `path`) as YAML of type `T`; an error names the document.
fn document<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigError> {
    serde_yaml::from_str(text).map_err(|e| yaml_err(path, "<document>", e))
}

fn yaml_err(path: &Path, field: &str, e: serde_yaml::Error) -> ConfigError {
    ConfigError::yaml(path.display().to_string(), field, &e)
}

/// One `type: "Interaction"` task of the stack file (appendix A.4).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InteractionTask {
    /// Always `"Interaction"`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Task name (`leg_1`).
    pub name: String,
    /// Whether the task is active.
    #[serde(default = "yes")]
    pub active: bool,
    /// Distal (controlled) frame, `contact_i`.
    pub distal_link: String,
    /// Base frame of the task, `base_link`.
    pub base_link: String,
    /// CartesI/O orientation gain (read for completeness; unused by the impedance law).
    #[serde(default)]
    pub orientation_gain: Option<f64>,
    /// Stiffness [x, y, z, roll, pitch, yaw] (N/m, N·m/rad).
    pub stiffness: [f64; 6],
    /// Damping ratio per direction (unitless).
    pub damping: [f64; 6],
}

fn yes() -> bool {
    true
}

impl InteractionTask {
    /// Stiffness and damping ratio as [`ImpedanceGains`].
    pub fn gains(&self) -> ImpedanceGains {
        ImpedanceGains {
            stiffness: self.stiffness.into(),
            damping_ratio: self.damping.into(),
        }
    }
}

/// The stack-of-tasks file (appendix A.4), e.g. the thesis's `stack_problem.yaml`.
#[derive(Clone, Debug, PartialEq)]
pub struct StackProblem {
    /// The file it was read from.
    pub path: PathBuf,
    /// `stack`: levels of task names.
    pub stack: Vec<Vec<String>>,
    /// `constraints`: constraint task names. Those of `type: "JointLimits"` and
    /// `type: "VelocityLimits"` switch on the soft joint limits of [`crate::limits`]
    /// ([`StackProblem::joint_limits`], [`StackProblem::velocity_limits`]); others are recorded.
    pub constraints: Vec<String>,
    /// The `type` of each constraint, same order as `constraints`.
    pub constraint_types: Vec<String>,
    /// Interaction tasks of the first stack level, in stack order: (task key, definition).
    pub legs: Vec<(String, InteractionTask)>,
}

impl StackProblem {
    /// Reads and validates a stack file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::parse(&read(path)?, path)
    }

    /// Parses stack-file text; `path` is used in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let doc: Mapping = document(text, path)?;
        let get = |k: &str| doc.get(Value::String(k.into()));
        let stack: Vec<Vec<String>> = match get("stack") {
            Some(v) => serde_yaml::from_value(v.clone()).map_err(|e| yaml_err(path, "stack", e))?,
            None => return Err(ConfigError::new(path, "stack", "missing")),
        };
        let constraints: Vec<String> = match get("constraints") {
            Some(v) => {
                serde_yaml::from_value(v.clone()).map_err(|e| yaml_err(path, "constraints", e))?
            }
            None => Vec::new(),
        };
        let mut constraint_types = Vec::with_capacity(constraints.len());
        for c in &constraints {
            let Some(def) = get(c) else {
                return Err(ConfigError::new(
                    path,
                    c,
                    "constraint named in `constraints` is not defined",
                ));
            };
            let kind = def
                .get(Value::String("type".into()))
                .and_then(|v| v.as_str())
                .ok_or_else(|| ConfigError::new(path, format!("{c}.type"), "missing"))?;
            constraint_types.push(kind.to_string());
        }
        let level = stack
            .first()
            .ok_or_else(|| ConfigError::new(path, "stack", "needs at least one level"))?;
        let mut legs = Vec::new();
        for key in level {
            let v = get(key).ok_or_else(|| {
                ConfigError::new(path, key, "task named in `stack` is not defined")
            })?;
            let task: InteractionTask =
                serde_yaml::from_value(v.clone()).map_err(|e| yaml_err(path, key, e))?;
            if task.kind != "Interaction" {
                return Err(ConfigError::new(
                    path,
                    format!("{key}.type"),
                    format!("expected \"Interaction\", got {:?}", task.kind),
                ));
            }
            task.gains().validate().map_err(|m| {
                ConfigError::new(path, format!("{key}.stiffness/damping"), m.to_string())
            })?;
            legs.push((key.clone(), task));
        }
        if legs.len() != 4 {
            return Err(ConfigError::new(
                path,
                "stack",
                format!(
                    "the suspension needs exactly 4 leg tasks in the first level, got {}",
                    legs.len()
                ),
            ));
        }
        Ok(Self {
            path: path.to_path_buf(),
            stack,
            constraints,
            constraint_types,
            legs,
        })
    }

    /// Whether a `JointLimits` constraint is listed: soft position limits on.
    pub fn joint_limits(&self) -> bool {
        self.constraint_types.iter().any(|t| t == "JointLimits")
    }

    /// Whether a `VelocityLimits` constraint is listed: soft velocity limits on.
    pub fn velocity_limits(&self) -> bool {
        self.constraint_types.iter().any(|t| t == "VelocityLimits")
    }

    /// Index of the leg whose distal link is `frame`.
    pub fn leg_of_frame(&self, frame: &str) -> Option<usize> {
        self.legs.iter().position(|(_, t)| t.distal_link == frame)
    }
}

/// `Roll:` / `Pitch:` block of appendix A.5.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AxisEntry {
    /// K_p (1/s²).
    pub gain: f64,
    /// Contact frame of the paired leg.
    pub relative_leg: String,
    /// ζ (unitless).
    pub damping_factor: f64,
}

/// `Safety_limit:` block (present in the thesis's shipped file, not in its printed A.5).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SafetyEntry {
    /// Largest base roll or pitch (degrees).
    pub max_angle: f64,
    /// Largest commanded angular acceleration α̈ (rad/s²).
    pub max_control_action: f64,
}

/// Default safety limits when a file has none: the thesis's shipped values (20°, 4.0 rad/s²).
pub const DEFAULT_SAFETY: SafetyEntry = SafetyEntry {
    max_angle: 20.0,
    max_control_action: 4.0,
};

/// One leg's block of the attitude file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AttitudeLegEntry {
    /// Roll axis.
    #[serde(rename = "Roll")]
    pub roll: AxisEntry,
    /// Pitch axis.
    #[serde(rename = "Pitch")]
    pub pitch: AxisEntry,
    /// Safety limits.
    #[serde(rename = "Safety_limit", default)]
    pub safety_limit: Option<SafetyEntry>,
    /// Expected settling time of the attitude loop (s); informational (compare eq. 5.7).
    #[serde(rename = "SettlingTime", default)]
    pub settling_time: Option<f64>,
}

/// The attitude controller file (appendix A.5), keyed by task name (`Leg1` …).
#[derive(Clone, Debug, PartialEq)]
pub struct AttitudeFile {
    /// The file it was read from.
    pub path: PathBuf,
    /// Blocks by task name.
    pub legs: BTreeMap<String, AttitudeLegEntry>,
}

impl AttitudeFile {
    /// Reads an attitude file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::parse(&read(path)?, path)
    }

    /// Parses attitude-file text; `path` is used in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let legs: BTreeMap<String, AttitudeLegEntry> = document(text, path)?;
        Ok(Self {
            path: path.to_path_buf(),
            legs,
        })
    }

    /// Resolves the per-leg controller configuration against the stack's leg order
    /// (task keys and contact frames). Errors name the file and the field.
    pub fn resolve(&self, stack: &StackProblem) -> Result<[LegAttitudeConfig; 4], ConfigError> {
        let p = &self.path;
        let mut out = [LegAttitudeConfig {
            roll: AxisGains { kp: 0.0, zeta: 0.0 },
            roll_pair: 0,
            pitch: AxisGains { kp: 0.0, zeta: 0.0 },
            pitch_pair: 0,
            limits: SafetyLimits {
                max_angle: 0.0,
                max_control_action: 0.0,
            },
        }; 4];
        for (i, (key, _)) in stack.legs.iter().enumerate() {
            let e = self
                .legs
                .get(key)
                .ok_or_else(|| ConfigError::new(p, key, "no block for this leg task"))?;
            let axis = |a: &AxisEntry, name: &str| -> Result<(AxisGains, usize), ConfigError> {
                let g = AxisGains {
                    kp: a.gain,
                    zeta: a.damping_factor,
                };
                g.validate()
                    .map_err(|m| ConfigError::new(p, format!("{key}.{name}"), m.to_string()))?;
                let pair = stack.leg_of_frame(&a.relative_leg).ok_or_else(|| {
                    ConfigError::new(
                        p,
                        format!("{key}.{name}.relative_leg"),
                        format!(
                            "`{}` is not the distal link of any leg task",
                            a.relative_leg
                        ),
                    )
                })?;
                if pair == i {
                    return Err(ConfigError::new(
                        p,
                        format!("{key}.{name}.relative_leg"),
                        "a leg cannot be paired with itself",
                    ));
                }
                Ok((g, pair))
            };
            let (roll, roll_pair) = axis(&e.roll, "Roll")?;
            let (pitch, pitch_pair) = axis(&e.pitch, "Pitch")?;
            let s = e.safety_limit.clone().unwrap_or(DEFAULT_SAFETY);
            if !(s.max_angle.is_finite() && s.max_angle > 0.0 && s.max_angle < 90.0) {
                return Err(ConfigError::new(
                    p,
                    format!("{key}.Safety_limit.max_angle"),
                    format!("must be in (0, 90) degrees, got {}", s.max_angle),
                ));
            }
            if !(s.max_control_action.is_finite() && s.max_control_action > 0.0) {
                return Err(ConfigError::new(
                    p,
                    format!("{key}.Safety_limit.max_control_action"),
                    format!("must be > 0, got {}", s.max_control_action),
                ));
            }
            out[i] = LegAttitudeConfig {
                roll,
                roll_pair,
                pitch,
                pitch_pair,
                limits: SafetyLimits {
                    max_angle: s.max_angle.to_radians(),
                    max_control_action: s.max_control_action,
                },
            };
        }
        Ok(out)
    }
}

const BUILTIN_SUSPENSION: &str = include_str!("../../../config/controllers/suspension.yaml");
const BUILTIN_ATTITUDE: &str = include_str!("../../../config/controllers/attitude.yaml");
const BUILTIN_STACK_LOW: &str = include_str!("../../../config/controllers/stack_problem_low.yaml");
const BUILTIN_STACK_MEDIUM: &str =
    include_str!("../../../config/controllers/stack_problem_medium.yaml");
const BUILTIN_STACK_HIGH: &str =
    include_str!("../../../config/controllers/stack_problem_high.yaml");

/// The thesis's three stiffness sets (z stiffness 500 / 3000 / 7000 N/m).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stiffness {
    /// Table 4.1.
    Low,
    /// Table 4.2.
    Medium,
    /// Table 4.3.
    High,
}

impl Stiffness {
    fn embedded(self) -> (&'static str, &'static str) {
        match self {
            Stiffness::Low => ("stack_problem_low.yaml", BUILTIN_STACK_LOW),
            Stiffness::Medium => ("stack_problem_medium.yaml", BUILTIN_STACK_MEDIUM),
            Stiffness::High => ("stack_problem_high.yaml", BUILTIN_STACK_HIGH),
        }
    }
}

/// One steerable wheel of the project's omnisteering block.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WheelEntry {
    /// Wheel joint (`j_wheel_1`).
    pub wheel_joint: String,
    /// Steering joint (`ankle_yaw_1`).
    pub steering_joint: String,
    /// Contact frame whose base-frame position gives the wheel position (`contact_1`).
    pub contact_frame: String,
    /// Wheel radius (m).
    pub radius: f64,
    /// +1 / −1, see [`crate::omnisteering::WheelGeometry::steering_sign`].
    #[serde(default = "one")]
    pub steering_sign: f64,
    /// +1 / −1, see [`crate::omnisteering::WheelGeometry::wheel_sign`].
    #[serde(default = "one")]
    pub wheel_sign: f64,
}

fn one() -> f64 {
    1.0
}

/// The omnisteering block.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OmnisteeringEntry {
    /// The wheels.
    pub wheels: Vec<WheelEntry>,
    /// m/s².
    pub max_linear_acc: f64,
    /// rad/s².
    pub max_angular_acc: f64,
    /// rad/s.
    pub max_steering_speed: f64,
    /// Heading-hold gain (1/s): while no yaw rate is commanded the drive holds the measured
    /// heading (an operator's correction; the thesis had a human on a joystick). 0, the
    /// default, is off — the thesis's open-loop drive command.
    #[serde(default)]
    pub heading_hold_gain: f64,
    /// Largest yaw rate the heading hold adds (rad/s).
    #[serde(default = "default_heading_hold_max_rate")]
    pub heading_hold_max_rate: f64,
}

fn default_heading_hold_max_rate() -> f64 {
    0.5
}

impl OmnisteeringEntry {
    /// The ramp limits.
    pub fn limits(&self) -> DriveLimits {
        DriveLimits {
            max_linear_acc: self.max_linear_acc,
            max_angular_acc: self.max_angular_acc,
            max_steering_speed: self.max_steering_speed,
            heading_hold_gain: self.heading_hold_gain,
            heading_hold_max_rate: self.heading_hold_max_rate,
            ..DriveLimits::default()
        }
    }
}

/// The project's top-level suspension file (`config/controllers/suspension.yaml`).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SuspensionFile {
    /// Stack-of-tasks file, relative to this file (or absolute).
    pub stack_path: PathBuf,
    /// Attitude file, relative to this file (or absolute).
    pub attitude_path: PathBuf,
    /// Whether the attitude controller runs (the thesis's `stab_control_enable`).
    pub attitude_enable: bool,
    /// Control period (s).
    pub period: f64,
    /// Parameters of eq. 3.24.
    #[serde(default)]
    pub regularisation: Option<Regularisation>,
    /// First-order filter rate for stiffness/damping changes (1/s).
    pub gain_filter_rate: f64,
    /// First-order filter rate for leg reference changes (1/s).
    pub reference_filter_rate: f64,
    /// Gains for joints no leg task owns: joint name or glob → [kp N·m/rad, kd N·m·s/rad].
    pub joint_gains: Mapping,
    /// Wheel and steering controller.
    pub omnisteering: OmnisteeringEntry,
    /// Contact detector and force rate of the contact estimate (defaults:
    /// [`ContactParams::default`]).
    #[serde(default)]
    pub contact: ContactParams,
    /// Soft joint limits (defaults: [`JointLimitParams::default`]).
    #[serde(default)]
    pub joint_limits: JointLimitParams,
    /// Limits of the attitude command (defaults: [`AttitudeLimitsEntry::default`]).
    #[serde(default)]
    pub attitude_limits: AttitudeLimitsEntry,
}

/// `attitude_limits:` block of the suspension file: the clamps on α, α̇ and Δz of
/// [`crate::attitude::AttitudeLimits`] as configured. Omitted values come from the legs'
/// workspace when the controller starts (see [`crate::suspension`]).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AttitudeLimitsEntry {
    /// Largest |Δz_tot| per leg, m; `None`: 90 % of the smallest room a leg has to stretch
    /// below its start position (reach of its hip-pitch → contact chain minus its length at
    /// start), at most 0.25 m.
    pub max_offset: Option<f64>,
    /// Largest |α| per axis, degrees; `None`: the smaller of the attitude file's
    /// `Safety_limit.max_angle` and asin(max_offset / (d/2)) with the largest half lever arm.
    pub max_alpha: Option<f64>,
    /// Largest vertical speed of a leg's offset, m/s: |α̇| ≤ this / (d/2) (largest d/2).
    pub max_offset_rate: f64,
    /// Time the offsets take to ramp out when the controller is switched off, s.
    pub ramp_out_time: f64,
    /// A leg whose z tracking error exceeds this (m) is reported saturated to the
    /// anti-windup (it cannot follow its offset that way).
    pub saturation_error: f64,
}

impl Default for AttitudeLimitsEntry {
    fn default() -> Self {
        Self {
            max_offset: None,
            max_alpha: None,
            max_offset_rate: 0.2,
            ramp_out_time: 3.0,
            saturation_error: 0.05,
        }
    }
}

impl AttitudeLimitsEntry {
    /// Checks finite positive values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos =
            |v: f64, n: &str| finite_positive(v).map_err(|e| format!("attitude_limits.{n}: {e}"));
        if let Some(v) = self.max_offset {
            pos(v, "max_offset")?;
        }
        if let Some(v) = self.max_alpha {
            pos(v, "max_alpha")?;
            if v >= 90.0 {
                return Err(format!(
                    "attitude_limits.max_alpha: must be below 90 degrees, got {v}"
                ));
            }
        }
        pos(self.max_offset_rate, "max_offset_rate")?;
        pos(self.ramp_out_time, "ramp_out_time")?;
        pos(self.saturation_error, "saturation_error")
    }
}

/// Everything the suspension controller needs, resolved and validated.
#[derive(Clone, Debug)]
pub struct SuspensionConfig {
    /// The top-level file (or `None` for built-ins).
    pub file: SuspensionFile,
    /// The stack of tasks.
    pub stack: StackProblem,
    /// The attitude file.
    pub attitude: AttitudeFile,
    /// Resolved attitude configuration per leg (stack order).
    pub attitude_legs: [LegAttitudeConfig; 4],
    /// Resolved joint gain table.
    pub joint_gains: JointGainTable,
}

impl SuspensionFile {
    /// Reads and validates the top-level file (not the files it refers to).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::parse(&read(path)?, path)
    }

    /// Parses top-level text; `path` is used in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let f: SuspensionFile = document(text, path)?;
        let pos =
            |name: &str, v: f64| finite_positive(v).map_err(|e| ConfigError::new(path, name, e));
        pos("period", f.period)?;
        pos("gain_filter_rate", f.gain_filter_rate)?;
        pos("reference_filter_rate", f.reference_filter_rate)?;
        pos("omnisteering.max_linear_acc", f.omnisteering.max_linear_acc)?;
        pos(
            "omnisteering.max_angular_acc",
            f.omnisteering.max_angular_acc,
        )?;
        pos(
            "omnisteering.max_steering_speed",
            f.omnisteering.max_steering_speed,
        )?;
        let hold = f.omnisteering.heading_hold_gain;
        if !(hold.is_finite() && hold >= 0.0) {
            return Err(ConfigError::new(
                path,
                "omnisteering.heading_hold_gain",
                format!("must be finite and >= 0 (0 = off), got {hold}"),
            ));
        }
        pos(
            "omnisteering.heading_hold_max_rate",
            f.omnisteering.heading_hold_max_rate,
        )?;
        for (i, w) in f.omnisteering.wheels.iter().enumerate() {
            pos(&format!("omnisteering.wheels[{i}].radius"), w.radius)?;
        }
        if let Some(r) = &f.regularisation {
            r.validate()
                .map_err(|m| ConfigError::new(path, "regularisation", m))?;
        }
        f.contact
            .validate()
            .map_err(|m| ConfigError::new(path, "contact", m))?;
        f.joint_limits
            .validate()
            .map_err(|m| ConfigError::new(path, "joint_limits", m))?;
        f.attitude_limits
            .validate()
            .map_err(|m| ConfigError::new(path, "attitude_limits", m))?;
        Ok(f)
    }
}

/// What an operator may ask of a robot's controllers through the control service
/// (`operator_bounds:` of the robot's YAML, e.g. `config/robots/centauro/centauro.yaml`).
/// Requests outside are refused with a reason naming the bound. The defaults are plausible
/// for CENTAURO's hardware and cover the thesis's experiments.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorBounds {
    /// Largest |offset| of a leg's reference from its start position per axis x, y, z, m
    /// (base frame).
    pub reference_offset: [f64; 3],
    /// Largest jump of a stepped reference (`step = true`: no reference filter), m (norm).
    pub reference_step: f64,
    /// Range [min, max] of the x, y, z leg stiffness, N/m.
    pub stiffness_linear: [f64; 2],
    /// Range [min, max] of the roll, pitch, yaw leg stiffness, N·m/rad.
    pub stiffness_angular: [f64; 2],
    /// Range [min, max] of every leg damping ratio (unitless).
    pub damping_ratio: [f64; 2],
    /// Range [min, max] of the attitude gain K_p, 1/s² (eq. 5.1).
    pub attitude_gain: [f64; 2],
    /// Range [min, max] of the attitude damping factor ζ (eq. 5.2).
    pub attitude_damping: [f64; 2],
    /// Largest commanded planar speed √(vx² + vy²), m/s.
    pub drive_linear_speed: f64,
    /// Largest commanded yaw rate |ωz|, rad/s.
    pub drive_angular_speed: f64,
}

impl Default for OperatorBounds {
    fn default() -> Self {
        Self {
            reference_offset: [0.15, 0.15, 0.15],
            reference_step: 0.12,
            stiffness_linear: [0.0, 20000.0],
            stiffness_angular: [0.0, 5000.0],
            damping_ratio: [0.0, 2.0],
            attitude_gain: [0.0, 5.0],
            attitude_damping: [0.0, 2.0],
            drive_linear_speed: 1.5,
            drive_angular_speed: 1.0,
        }
    }
}

fn within(v: f64, r: [f64; 2]) -> bool {
    v >= r[0] && v <= r[1]
}

impl OperatorBounds {
    /// Reads `operator_bounds:` from a robot YAML text (`origin` names it in errors);
    /// missing: the defaults. Unknown keys, non-finite or negative values and inverted
    /// ranges are errors naming the field.
    pub fn from_robot_yaml(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let doc: Value = document(text, origin)?;
        let b = match doc.get("operator_bounds") {
            None | Some(Value::Null) => Self::default(),
            Some(v) => serde_yaml::from_value(v.clone())
                .map_err(|e| yaml_err(origin, "operator_bounds", e))?,
        };
        b.validate()
            .map_err(|(f, m)| ConfigError::new(origin, format!("operator_bounds.{f}"), m))?;
        Ok(b)
    }

    /// Checks finite, non-negative values and ordered ranges: (field, message) on error.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let ranges = [
            ("stiffness_linear", self.stiffness_linear),
            ("stiffness_angular", self.stiffness_angular),
            ("damping_ratio", self.damping_ratio),
            ("attitude_gain", self.attitude_gain),
            ("attitude_damping", self.attitude_damping),
        ];
        for (f, r) in ranges {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] >= 0.0 && r[0] <= r[1]) {
                return Err((
                    f,
                    format!("must be [min, max] with 0 <= min <= max, got {r:?}"),
                ));
            }
        }
        let scalars = [
            ("reference_step", self.reference_step),
            ("drive_linear_speed", self.drive_linear_speed),
            ("drive_angular_speed", self.drive_angular_speed),
            ("reference_offset", self.reference_offset[0]),
            ("reference_offset", self.reference_offset[1]),
            ("reference_offset", self.reference_offset[2]),
        ];
        for (f, v) in scalars {
            if !(v.is_finite() && v >= 0.0) {
                return Err((f, format!("must be finite and >= 0, got {v}")));
            }
        }
        Ok(())
    }

    /// A leg stiffness request [x, y, z N/m, roll, pitch, yaw N·m/rad].
    pub fn check_stiffness(&self, k: &[f64; 6]) -> Result<(), &'static str> {
        if !k[..3].iter().all(|v| within(*v, self.stiffness_linear)) {
            return Err("stiffness x/y/z outside operator_bounds.stiffness_linear (N/m)");
        }
        if !k[3..].iter().all(|v| within(*v, self.stiffness_angular)) {
            return Err(
                "stiffness roll/pitch/yaw outside operator_bounds.stiffness_angular (N·m/rad)",
            );
        }
        Ok(())
    }

    /// A leg damping-ratio request.
    pub fn check_damping(&self, z: &[f64; 6]) -> Result<(), &'static str> {
        if !z.iter().all(|v| within(*v, self.damping_ratio)) {
            return Err("damping ratio outside operator_bounds.damping_ratio");
        }
        Ok(())
    }

    /// An attitude-gain request [K_p roll, ζ roll, K_p pitch, ζ pitch].
    pub fn check_attitude(&self, g: &[f64; 4]) -> Result<(), &'static str> {
        if !(within(g[0], self.attitude_gain) && within(g[2], self.attitude_gain)) {
            return Err("attitude gain outside operator_bounds.attitude_gain (1/s²)");
        }
        if !(within(g[1], self.attitude_damping) && within(g[3], self.attitude_damping)) {
            return Err("attitude damping factor outside operator_bounds.attitude_damping");
        }
        Ok(())
    }

    /// A drive request (vx, vy m/s, ωz rad/s).
    pub fn check_drive(&self, v: &[f64; 3]) -> Result<(), &'static str> {
        let speed = v[0].hypot(v[1]);
        if speed.is_nan() || speed > self.drive_linear_speed {
            return Err("drive speed above operator_bounds.drive_linear_speed (m/s)");
        }
        if v[2].is_nan() || v[2].abs() > self.drive_angular_speed {
            return Err("yaw rate above operator_bounds.drive_angular_speed (rad/s)");
        }
        Ok(())
    }

    /// A reference request: `offset` (m, from the start position), `current` the offset the
    /// leg's reference has now, `step` whether it jumps there unfiltered.
    pub fn check_reference(
        &self,
        offset: &[f64; 3],
        current: &[f64; 3],
        step: bool,
    ) -> Result<(), &'static str> {
        if !(0..3).all(|k| offset[k].abs() <= self.reference_offset[k]) {
            return Err("reference offset outside operator_bounds.reference_offset (m per axis)");
        }
        if step {
            let d = (0..3)
                .map(|k| (offset[k] - current[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            if d.is_nan() || d > self.reference_step {
                return Err("reference step above operator_bounds.reference_step (m)");
            }
        }
        Ok(())
    }
}

/// Parses a `motor_pd`-style mapping (`name_or_glob: [kp, kd]`) in file order.
pub fn gain_table(map: &Mapping, path: &Path, field: &str) -> Result<JointGainTable, ConfigError> {
    let mut rows = Vec::new();
    for (k, v) in map {
        let key = k
            .as_str()
            .ok_or_else(|| ConfigError::new(path, field, "keys must be joint names or patterns"))?;
        let pair: [f64; 2] = serde_yaml::from_value(v.clone())
            .map_err(|e| yaml_err(path, &format!("{field}.{key}"), e))?;
        rows.push((key.to_string(), pair[0], pair[1]));
    }
    JointGainTable::new(rows).map_err(|m| ConfigError::new(path, field, m))
}

/// Reads the `motor_pd` table of a robot file like CENTAURO's `centauro.yaml`
/// (other top-level sections are ignored).
pub fn load_motor_pd(path: &Path) -> Result<JointGainTable, ConfigError> {
    let text = read(path)?;
    let doc: Mapping = document(&text, path)?;
    match doc.get(Value::String("motor_pd".into())) {
        Some(Value::Mapping(m)) => gain_table(m, path, "motor_pd"),
        Some(_) => Err(ConfigError::new(path, "motor_pd", "must be a mapping")),
        None => Err(ConfigError::new(path, "motor_pd", "missing")),
    }
}

impl SuspensionConfig {
    /// Reads the top-level suspension file and the stack and attitude files it names
    /// (relative paths are taken from the top-level file's folder).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = SuspensionFile::load(path)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let stack = StackProblem::load(&dir.join(&file.stack_path))?;
        let attitude = AttitudeFile::load(&dir.join(&file.attitude_path))?;
        Self::assemble(file, stack, attitude, path)
    }

    /// Like [`load`](Self::load) but with explicit stack and attitude files (e.g. the
    /// thesis's own, as the plugin params of appendix A.3 reference them).
    pub fn load_with(path: &Path, stack: &Path, attitude: &Path) -> Result<Self, ConfigError> {
        let file = SuspensionFile::load(path)?;
        Self::assemble(
            file,
            StackProblem::load(stack)?,
            AttitudeFile::load(attitude)?,
            path,
        )
    }

    /// The project's shipped configuration (`config/controllers/suspension.yaml` with the
    /// medium stack and `attitude.yaml`), embedded at build time so every binary runs without
    /// files.
    pub fn builtin() -> Result<Self, ConfigError> {
        Self::builtin_with_stack(Stiffness::Medium)
    }

    /// The shipped configuration with one of the thesis's stiffness sets (Tables 4.1–4.3).
    pub fn builtin_with_stack(set: Stiffness) -> Result<Self, ConfigError> {
        let (name, text) = set.embedded();
        let file =
            SuspensionFile::parse(BUILTIN_SUSPENSION, Path::new("<builtin>/suspension.yaml"))?;
        let stack = StackProblem::parse(text, &Path::new("<builtin>").join(name))?;
        let attitude = AttitudeFile::parse(BUILTIN_ATTITUDE, Path::new("<builtin>/attitude.yaml"))?;
        Self::assemble(
            file,
            stack,
            attitude,
            Path::new("<builtin>/suspension.yaml"),
        )
    }

    fn assemble(
        file: SuspensionFile,
        stack: StackProblem,
        attitude: AttitudeFile,
        path: &Path,
    ) -> Result<Self, ConfigError> {
        let attitude_legs = attitude.resolve(&stack)?;
        let joint_gains = gain_table(&file.joint_gains, path, "joint_gains")?;
        Ok(Self {
            file,
            stack,
            attitude,
            attitude_legs,
            joint_gains,
        })
    }

    /// The regularisation of eq. 3.24 (thesis defaults when the file has none).
    pub fn regularisation(&self) -> Regularisation {
        self.file.regularisation.unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_file_errors_carry_the_line_in_the_shared_format() {
        let p = Path::new("dir/suspension.yaml");
        let e = SuspensionFile::parse("stack_path: a.yaml\nnot_a_field: 1\n", p).unwrap_err();
        assert_eq!(e.file, "dir/suspension.yaml");
        assert_eq!(e.field, "<document>");
        assert_eq!(e.line, 2, "{e}");
        assert!(e.message.contains("not_a_field"), "{e}");
        assert!(
            e.to_string()
                .starts_with("dir/suspension.yaml:2: <document>: "),
            "{e}"
        );
        // a field error without a parser location: line 0, the field named
        let e = ConfigError::new(p, "Leg1.stiffness", "must be >= 0");
        assert_eq!(
            e.to_string(),
            "dir/suspension.yaml:0: Leg1.stiffness: must be >= 0"
        );
    }

    #[test]
    fn operator_bounds_default_parse_and_refuse_naming_the_bound() {
        let p = Path::new("robot.yaml");
        let b = OperatorBounds::from_robot_yaml("motor_pd: {}\n", p).unwrap();
        assert_eq!(b, OperatorBounds::default());
        let b = OperatorBounds::from_robot_yaml(
            "operator_bounds:\n  drive_linear_speed: 0.5\n  stiffness_linear: [100, 12000]\n",
            p,
        )
        .unwrap();
        assert_eq!(b.drive_linear_speed, 0.5);
        assert!(b.check_drive(&[0.4, 0.0, 0.0]).is_ok());
        assert!(
            b.check_drive(&[0.4, 0.4, 0.0])
                .unwrap_err()
                .contains("drive_linear_speed")
        );
        assert!(b.check_drive(&[f64::NAN, 0.0, 0.0]).is_err());
        assert!(
            b.check_drive(&[0.0, 0.0, 2.0])
                .unwrap_err()
                .contains("drive_angular_speed")
        );
        let k = [10000.0, 10000.0, 500.0, 2000.0, 2000.0, 2000.0];
        assert!(b.check_stiffness(&k).is_ok());
        let mut hi = k;
        hi[2] = 50.0;
        assert!(
            b.check_stiffness(&hi)
                .unwrap_err()
                .contains("stiffness_linear")
        );
        hi = k;
        hi[5] = 1e5;
        assert!(
            b.check_stiffness(&hi)
                .unwrap_err()
                .contains("stiffness_angular")
        );
        assert!(b.check_damping(&[0.7; 6]).is_ok());
        assert!(
            b.check_damping(&[3.0; 6])
                .unwrap_err()
                .contains("damping_ratio")
        );
        assert!(b.check_attitude(&[0.8, 0.7, 0.8, 0.7]).is_ok());
        assert!(
            b.check_attitude(&[50.0, 0.7, 0.8, 0.7])
                .unwrap_err()
                .contains("attitude_gain")
        );
        assert!(
            b.check_attitude(&[0.8, 9.0, 0.8, 0.7])
                .unwrap_err()
                .contains("attitude_damping")
        );
        // the thesis's 0.10 m step is allowed; a 0.2 m step or a 0.5 m offset is not
        assert!(
            b.check_reference(&[0.0, 0.0, 0.10], &[0.0; 3], true)
                .is_ok()
        );
        assert!(
            b.check_reference(&[0.0, 0.0, 0.14], &[0.0, 0.0, -0.06], true)
                .unwrap_err()
                .contains("reference_step")
        );
        assert!(
            b.check_reference(&[0.0, 0.0, 0.14], &[0.0, 0.0, -0.06], false)
                .is_ok()
        );
        assert!(
            b.check_reference(&[0.0, 0.0, 0.5], &[0.0; 3], false)
                .unwrap_err()
                .contains("reference_offset")
        );
        // bad files name the field
        let e = OperatorBounds::from_robot_yaml("operator_bounds:\n  damping_ratio: [2, 1]\n", p)
            .unwrap_err();
        assert_eq!(e.field, "operator_bounds.damping_ratio");
        let e = OperatorBounds::from_robot_yaml("operator_bounds:\n  speed: 1\n", p).unwrap_err();
        assert!(e.message.contains("speed"), "{e}");
    }

    #[test]
    fn errors_name_file_and_field() {
        let p = Path::new("/x/stack.yaml");
        let bad = "stack:\n  - [Leg1]\nLeg1:\n  type: Interaction\n  name: l\n  distal_link: c\n  base_link: b\n  stiffness: [1, 2, 3]\n  damping: [1,1,1,1,1,1]\n";
        let e = StackProblem::parse(bad, p).unwrap_err();
        assert_eq!(e.field, "Leg1");
        assert!(e.to_string().contains("/x/stack.yaml"), "{e}");
        let e = StackProblem::parse("stack: [[Leg9]]\n", p).unwrap_err();
        assert_eq!(e.field, "Leg9");
        let e = StackProblem::parse("stack: [[\n", p).unwrap_err();
        assert!(e.message.contains("line"), "{e}");
        let att = "Leg1:\n  Roll: {gain: 1, relative_leg: c, damping_factor: 1, extra: 2}\n";
        let e = AttitudeFile::parse(att, Path::new("a.yaml")).unwrap_err();
        assert!(e.message.contains("extra"), "{e}");
    }
}
