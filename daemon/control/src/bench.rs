//! Timing of one full control cycle (model update + 4 legs + contact estimate + attitude +
//! torque assembly), for `chirond bench cycle` and the criterion bench.

use std::path::Path;
use std::time::{Duration, Instant};

use chiron_model::{Data, LoadOptions, Model};
use nalgebra::{DVector, UnitQuaternion, Vector3};
use serde_yaml::{Mapping, Value};

use crate::ControlError;
use crate::config::{ConfigError, SuspensionConfig};
use crate::stage::{NoProbe, Stage, StageProbe};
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

/// The bench's controller on a URDF at the homing posture with the attitude controller on.
struct Rig {
    model: Model,
    data: Data,
    ctrl: SuspensionController,
    q0: DVector<f64>,
    q: DVector<f64>,
    v: DVector<f64>,
    tau: Vec<f64>,
}

impl Rig {
    fn new(urdf_path: &Path) -> Result<Self, BenchError> {
        let model = Model::from_urdf_file(urdf_path, &LoadOptions::default())?;
        let cfg = SuspensionConfig::builtin()?;
        let mut ctrl = SuspensionController::new(&model, &cfg)?;
        ctrl.set_attitude_enabled(true);
        let mut data = Data::new(&model);
        let q0 = homing_configuration(&model, &builtin_homing());
        let q = q0.clone();
        let v = DVector::zeros(model.nv());
        data.update(&model, q.as_slice(), v.as_slice())
            .map_err(|e| BenchError::Update(e.to_string()))?;
        ctrl.start(&model, &data, q.as_slice())?;
        let tau = vec![0.0; ctrl.n_actuated()];
        Ok(Self {
            model,
            data,
            ctrl,
            q0,
            q,
            v,
            tau,
        })
    }

    /// The state of cycle `k`: the homing posture slightly perturbed, non-zero joint
    /// velocities, a slightly tilted IMU. Returns the IMU orientation and angular velocity.
    fn set_state(&mut self, k: usize) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let s = (k as f64 * 0.01).sin();
        for i in 7..self.q.len() {
            self.q[i] = self.q0[i] + 1e-3 * s;
        }
        for i in 6..self.v.len() {
            self.v[i] = 1e-2 * s;
        }
        (
            UnitQuaternion::from_euler_angles(0.01 * s, -0.01 * s, 0.0),
            Vector3::new(0.01 * s, 0.0, 0.0),
        )
    }

    /// One timed cycle: model update, then the control cycle with `probe`'s marks.
    fn cycle<P: BenchProbe>(
        &mut self,
        imu: (UnitQuaternion<f64>, Vector3<f64>),
        probe: &mut P,
    ) -> Result<(), BenchError> {
        let input = CycleInput {
            q: self.q.as_slice(),
            v: self.v.as_slice(),
            imu_orientation: imu.0,
            imu_angular_velocity: imu.1,
        };
        self.data
            .update(&self.model, self.q.as_slice(), self.v.as_slice())
            .map_err(|e| BenchError::Update(e.to_string()))?;
        probe.model_updated();
        self.ctrl
            .cycle_probed(&self.model, &mut self.data, &input, &mut self.tau, probe)?;
        Ok(())
    }
}

/// A probe that also hears the end of the model update (the stage before the controller).
trait BenchProbe: StageProbe {
    fn model_updated(&mut self) {}
}

impl BenchProbe for NoProbe {}

/// Accumulates the time of each stage of one cycle (µs).
struct StageTimer {
    last: Instant,
    model: f64,
    acc: [f64; Stage::ALL.len()],
}

impl StageProbe for StageTimer {
    fn mark(&mut self, stage: Stage) {
        let now = Instant::now();
        self.acc[stage.index()] += (now - self.last).as_secs_f64() * 1e6;
        self.last = now;
    }
}

impl BenchProbe for StageTimer {
    fn model_updated(&mut self) {
        let now = Instant::now();
        self.model += (now - self.last).as_secs_f64() * 1e6;
        self.last = now;
    }
}

/// Runs `iterations` full control cycles on the URDF at `urdf_path` with the built-in
/// configuration at the homing posture (slightly perturbed each cycle, with non-zero joint
/// velocities and the attitude controller on) and returns each cycle's duration in µs:
/// `Data::update` + [`SuspensionController::cycle`] (4 legs, contact estimate, attitude,
/// joint impedance, omnisteering, torque assembly and effort clamp).
pub fn bench_cycle(urdf_path: impl AsRef<Path>, iterations: usize) -> Result<Vec<f64>, BenchError> {
    bench_cycle_paced(urdf_path, iterations, Duration::ZERO)
}

/// [`bench_cycle`] with the thread asleep for `pace` before each cycle, as the daemon's thread
/// is between two states (2 ms at 500 Hz): the core goes idle, and caches, TLB and branch
/// predictors start each cycle as they do in the real loop, not warm from the cycle before.
/// `Duration::ZERO`: back to back.
pub fn bench_cycle_paced(
    urdf_path: impl AsRef<Path>,
    iterations: usize,
    pace: Duration,
) -> Result<Vec<f64>, BenchError> {
    let mut rig = Rig::new(urdf_path.as_ref())?;
    let mut out = Vec::with_capacity(iterations);
    for k in 0..iterations {
        let imu = rig.set_state(k);
        pause(pace);
        let t0 = Instant::now();
        rig.cycle(imu, &mut NoProbe)?;
        out.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    Ok(out)
}

/// Sleeps `pace` (nothing for zero).
fn pause(pace: Duration) {
    if !pace.is_zero() {
        std::thread::sleep(pace);
    }
}

/// [`bench_cycle`] twice in one process, interleaved cycle by cycle so that both see the same
/// machine load: `(fast, reference)` durations in µs, the second with
/// [`SuspensionController::set_reference_solvers`] (Λ and the damping design on nalgebra's
/// general-purpose eigensolvers, the numerics before issue 17; the model update and the rest of
/// the cycle are today's in both).
pub fn bench_cycle_vs_reference(
    urdf_path: impl AsRef<Path>,
    iterations: usize,
) -> Result<(Vec<f64>, Vec<f64>), BenchError> {
    let mut fast = Rig::new(urdf_path.as_ref())?;
    let mut slow = Rig::new(urdf_path.as_ref())?;
    slow.ctrl.set_reference_solvers(true);
    let mut out = (
        Vec::with_capacity(iterations),
        Vec::with_capacity(iterations),
    );
    for k in 0..iterations {
        for (rig, samples) in [(&mut fast, &mut out.0), (&mut slow, &mut out.1)] {
            let imu = rig.set_state(k);
            let t0 = Instant::now();
            rig.cycle(imu, &mut NoProbe)?;
            samples.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    Ok(out)
}

/// Per-cycle durations of the model update and of each [`Stage`] of the control cycle, µs
/// ([`bench_cycle_stages`]).
#[derive(Clone, Debug, Default)]
pub struct StageSamples {
    /// `Data::update` (FK, CRBA, RNEA, factorisation).
    pub model: Vec<f64>,
    /// One sample vector per stage, in [`Stage::ALL`] order (per-leg stages summed over the
    /// four legs).
    pub stages: Vec<Vec<f64>>,
    /// The whole cycle (model update + every stage, including the marks' own cost of about
    /// 20 ns each).
    pub total: Vec<f64>,
}

/// [`bench_cycle`] with the time split by stage (a clock read at the end of each stage).
pub fn bench_cycle_stages(
    urdf_path: impl AsRef<Path>,
    iterations: usize,
) -> Result<StageSamples, BenchError> {
    bench_cycle_stages_paced(urdf_path, iterations, Duration::ZERO)
}

/// [`bench_cycle_stages`] with `pace` asleep before each cycle (see [`bench_cycle_paced`]).
pub fn bench_cycle_stages_paced(
    urdf_path: impl AsRef<Path>,
    iterations: usize,
    pace: Duration,
) -> Result<StageSamples, BenchError> {
    let mut rig = Rig::new(urdf_path.as_ref())?;
    let mut out = StageSamples {
        model: Vec::with_capacity(iterations),
        stages: vec![Vec::with_capacity(iterations); Stage::ALL.len()],
        total: Vec::with_capacity(iterations),
    };
    for k in 0..iterations {
        let imu = rig.set_state(k);
        pause(pace);
        let t0 = Instant::now();
        let mut timer = StageTimer {
            last: t0,
            model: 0.0,
            acc: [0.0; Stage::ALL.len()],
        };
        rig.cycle(imu, &mut timer)?;
        out.total.push((timer.last - t0).as_secs_f64() * 1e6);
        out.model.push(timer.model);
        for (v, a) in out.stages.iter_mut().zip(timer.acc) {
            v.push(a);
        }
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
