//! Timing of one full control cycle (model update + 4 legs + contact estimate + attitude +
//! torque assembly), for `chirond bench cycle` and the criterion bench.

use std::path::Path;
use std::time::Instant;

use chiron_model::{Data, LoadOptions, Model};
use nalgebra::{DVector, UnitQuaternion, Vector3};
use serde_yaml::{Mapping, Value};

use crate::ControlError;
use crate::config::{ConfigError, SuspensionConfig};
use crate::suspension::{CycleInput, SuspensionController};

/// Errors of [`bench_cycle`] and the homing helpers.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The URDF could not be loaded.
    #[error("{0}")]
    Model(#[from] chiron_model::ModelError),
    /// A configuration file was bad.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// The controller refused the model or a cycle failed.
    #[error("{0}")]
    Control(#[from] ControlError),
    /// The model update failed.
    #[error("model update: {0}")]
    Update(String),
}

const BUILTIN_ROBOT: &str = include_str!("../../../config/robots/centauro/centauro.yaml");

/// The homing posture `q_init` (joint name → rad) of the project's robot file
/// (`config/robots/centauro/centauro.yaml`), embedded at build time.
pub fn builtin_homing() -> Vec<(String, f64)> {
    parse_q_init(BUILTIN_ROBOT).unwrap_or_default()
}

/// Reads the `q_init` table of a robot yaml text (joint name → rad).
pub fn parse_q_init(text: &str) -> Result<Vec<(String, f64)>, String> {
    let doc: Mapping = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
    let Some(Value::Mapping(m)) = doc.get(Value::String("q_init".into())) else {
        return Err("field `q_init`: missing or not a mapping".into());
    };
    let mut out = Vec::new();
    for (k, v) in m {
        let (Some(name), Some(val)) = (k.as_str(), v.as_f64()) else {
            return Err(format!("field `q_init`: bad entry {k:?}"));
        };
        out.push((name.to_string(), val));
    }
    Ok(out)
}

/// A configuration at the homing posture: base at the origin, level; joints from `homing`
/// (joints it does not name stay at 0; names the model lacks are ignored).
pub fn homing_configuration(model: &Model, homing: &[(String, f64)]) -> DVector<f64> {
    let mut q = model.neutral_configuration();
    for (name, val) in homing {
        if let Some(j) = model.joint_index(name) {
            q[model.joints()[j].idx_q] = *val;
        }
    }
    q
}

/// Runs `iterations` full control cycles on the URDF at `urdf_path` with the built-in
/// configuration at the homing posture (slightly perturbed each cycle, with non-zero joint
/// velocities and the attitude controller on) and returns each cycle's duration in µs:
/// `Data::update` + [`SuspensionController::cycle`] (4 legs, contact estimate, attitude,
/// joint impedance, omnisteering, torque assembly and effort clamp).
pub fn bench_cycle(urdf_path: impl AsRef<Path>, iterations: usize) -> Result<Vec<f64>, BenchError> {
    let model = Model::from_urdf_file(urdf_path.as_ref(), &LoadOptions::default())?;
    let cfg = SuspensionConfig::builtin()?;
    let mut ctrl = SuspensionController::new(&model, &cfg)?;
    ctrl.set_attitude_enabled(true);
    let mut data = Data::new(&model);
    let q0 = homing_configuration(&model, &builtin_homing());
    let mut q = q0.clone();
    let mut v = DVector::zeros(model.nv());
    data.update(&model, q.as_slice(), v.as_slice())
        .map_err(|e| BenchError::Update(e.to_string()))?;
    ctrl.start(&model, &data, q.as_slice())?;
    let mut tau = vec![0.0; ctrl.n_actuated()];
    let mut out = Vec::with_capacity(iterations);
    for k in 0..iterations {
        let s = (k as f64 * 0.01).sin();
        for i in 7..q.len() {
            q[i] = q0[i] + 1e-3 * s;
        }
        for i in 6..v.len() {
            v[i] = 1e-2 * s;
        }
        let imu = UnitQuaternion::from_euler_angles(0.01 * s, -0.01 * s, 0.0);
        let input = CycleInput {
            q: q.as_slice(),
            v: v.as_slice(),
            imu_orientation: imu,
            imu_angular_velocity: Vector3::new(0.01 * s, 0.0, 0.0),
        };
        let t0 = Instant::now();
        data.update(&model, q.as_slice(), v.as_slice())
            .map_err(|e| BenchError::Update(e.to_string()))?;
        ctrl.cycle(&model, &mut data, &input, &mut tau)?;
        out.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    Ok(out)
}

/// p-th percentile (0–100) of a sample by nearest rank (sorts a copy); `NaN` when empty.
pub fn percentile(samples: &[f64], p: f64) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    let mut s = samples.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let rank = ((p / 100.0) * s.len() as f64).ceil() as usize;
    s[rank.clamp(1, s.len()) - 1]
}
