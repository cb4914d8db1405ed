//! Helpers for the daemon's command line: `chirond model inspect` (a JSON dump of the
//! model at a given state) and `chirond bench model` (timing of the full update).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use nalgebra::{DVector, Matrix6xX, Vector6};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::data::{Data, UpdateError};
use crate::error::{InspectError, StateError};
use crate::model::{FrameId, LoadOptions, Model};

/// One joint's entry in a [`NamedState`]: position (rad or m) and velocity (rad/s or m/s).
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NamedJointState {
    /// Position, rad or m. Default 0.
    #[serde(default)]
    pub q: f64,
    /// Velocity, rad/s or m/s. Default 0.
    #[serde(default)]
    pub v: f64,
}

/// A robot state by names: the state file of `chirond model inspect`.
///
/// ```json
/// {"base_position": [0, 0, 0.9], "base_quaternion_xyzw": [0, 0, 0, 1],
///  "base_twist_local": [0, 0, 0, 0, 0, 0], "joints": {"knee_pitch_1": {"q": -1.5, "v": 0}}}
/// ```
/// Missing fields take their default (origin, identity, zero twist); missing joints are 0.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NamedState {
    /// Base position in the world, m.
    #[serde(default)]
    pub base_position: [f64; 3],
    /// Base orientation, unit quaternion x, y, z, w (normalised on use).
    #[serde(default = "identity_quaternion")]
    pub base_quaternion_xyzw: [f64; 4],
    /// Base twist in the base frame: linear (m/s) then angular (rad/s).
    #[serde(default)]
    pub base_twist_local: [f64; 6],
    /// Joint positions and velocities by joint name.
    #[serde(default)]
    pub joints: BTreeMap<String, NamedJointState>,
}

fn identity_quaternion() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}

impl Default for NamedState {
    fn default() -> Self {
        Self {
            base_position: [0.0; 3],
            base_quaternion_xyzw: identity_quaternion(),
            base_twist_local: [0.0; 6],
            joints: BTreeMap::new(),
        }
    }
}

impl NamedState {
    /// Parses the JSON state file text.
    ///
    /// # Errors
    /// Malformed JSON, unknown fields, or wrong types, with serde's line and column.
    pub fn from_json(text: &str) -> Result<Self, StateError> {
        serde_json::from_str(text).map_err(|e| StateError::Json(e.to_string()))
    }

    /// `(q, v)` in the model's layout. For a fixed-base model the base fields are ignored.
    ///
    /// # Errors
    /// A joint the model does not have, a non-finite number or a zero quaternion.
    pub fn to_vectors(&self, model: &Model) -> Result<(DVector<f64>, DVector<f64>), StateError> {
        let mut q = model.neutral_configuration();
        let mut v = DVector::zeros(model.nv());
        if model.is_floating_base() {
            let finite = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
            if !finite(&self.base_position) {
                return Err(StateError::BadValue("base_position".into()));
            }
            let quat = &self.base_quaternion_xyzw;
            if !finite(quat) || quat.iter().map(|x| x * x).sum::<f64>() < 1e-24 {
                return Err(StateError::BadValue("base_quaternion_xyzw".into()));
            }
            if !finite(&self.base_twist_local) {
                return Err(StateError::BadValue("base_twist_local".into()));
            }
            let n = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
            for k in 0..3 {
                q[k] = self.base_position[k];
            }
            for k in 0..4 {
                q[3 + k] = quat[k] / n;
            }
            for k in 0..6 {
                v[k] = self.base_twist_local[k];
            }
        }
        for (name, js) in &self.joints {
            let j = model
                .joint_index(name)
                .ok_or_else(|| StateError::UnknownJoint(name.clone()))?;
            if !(js.q.is_finite() && js.v.is_finite()) {
                return Err(StateError::BadValue(format!("joints.{name}")));
            }
            let joint = &model.joints()[j];
            q[joint.idx_q] = js.q;
            v[joint.idx_v] = js.v;
        }
        Ok((q, v))
    }
}

fn rows(m: &nalgebra::DMatrix<f64>) -> Value {
    Value::Array(
        (0..m.nrows())
            .map(|r| json!(m.row(r).iter().copied().collect::<Vec<_>>()))
            .collect(),
    )
}

/// `chirond model inspect`: loads the URDF (floating base), applies the JSON state and
/// returns the model quantities as JSON with the keys `nq`, `nv`, `total_mass` (kg),
/// `v_names`, `M` (rows), `h`, `g`, `com` (world, m) and `frames`: for each requested
/// frame name, `position` (world, m), `rotation` (3 rows, row-major, world from frame),
/// `jacobian` (6 rows × nv, world-aligned, linear first) and `jdot_v` (classical,
/// world-aligned, linear first).
///
/// # Errors
/// The URDF cannot be loaded, the state is invalid, a frame is unknown, or `M` is singular.
pub fn inspect_json(
    urdf_path: &Path,
    state_json_text: &str,
    frame_names: &[String],
) -> Result<Value, InspectError> {
    let model = Model::from_urdf_file(urdf_path, &LoadOptions::default())?;
    let state = NamedState::from_json(state_json_text)?;
    inspect_model_json(&model, &state, frame_names)
}

/// [`inspect_json`] on an already loaded model and parsed state.
///
/// # Errors
/// The state is invalid, a frame is unknown, or `M` is singular.
pub fn inspect_model_json(
    model: &Model,
    state: &NamedState,
    frame_names: &[String],
) -> Result<Value, InspectError> {
    let (q, v) = state.to_vectors(model)?;
    let frames: Vec<(String, FrameId)> = frame_names
        .iter()
        .map(|n| {
            model
                .frame_id(n)
                .map(|f| (n.clone(), f))
                .ok_or_else(|| InspectError::UnknownFrame(n.clone()))
        })
        .collect::<Result<_, _>>()?;
    let mut data = Data::new(model);
    match data.update(model, q.as_slice(), v.as_slice()) {
        Ok(()) => {}
        Err(UpdateError::Factorization(e)) => {
            return Err(InspectError::Singular(model.v_names()[e.dof].clone()));
        }
        Err(e) => return Err(InspectError::State(StateError::BadValue(e.to_string()))),
    }
    let mut jac = Data::new_jacobian(model);
    let mut out_frames = serde_json::Map::new();
    for (name, f) in frames {
        let pose = data.frame_pose(model, f);
        data.frame_jacobian(model, f, &mut jac);
        let r = &pose.rotation;
        let rot: Vec<Vec<f64>> = (0..3)
            .map(|i| (0..3).map(|j| r[(i, j)]).collect())
            .collect();
        let jrows: Vec<Vec<f64>> = (0..6)
            .map(|i| jac.row(i).iter().copied().collect())
            .collect();
        let jdv: Vector6<f64> = data.frame_jdot_v(model, f);
        out_frames.insert(
            name,
            json!({
                "position": [pose.translation.x, pose.translation.y, pose.translation.z],
                "rotation": rot,
                "jacobian": jrows,
                "jdot_v": jdv.iter().copied().collect::<Vec<_>>(),
            }),
        );
    }
    let com = data.com();
    Ok(json!({
        "nq": model.nq(),
        "nv": model.nv(),
        "total_mass": model.total_mass(),
        "v_names": model.v_names(),
        "M": rows(&data.mass_matrix()),
        "h": data.bias_forces().iter().copied().collect::<Vec<_>>(),
        "g": data.gravity_forces().iter().copied().collect::<Vec<_>>(),
        "com": [com.x, com.y, com.z],
        "frames": Value::Object(out_frames),
    }))
}

/// The full per-cycle model update the controllers need, with its buffers: FK, CRBA,
/// RNEA, LTDL, and for each contact frame its world-aligned Jacobian, its relative Jacobian
/// from the base frame and its `J̇q̇`. This is what `chirond bench model` and the criterion
/// benchmark time.
#[derive(Clone, Debug)]
pub struct FullUpdate {
    /// The workspace.
    pub data: Data,
    /// The base frame (relative Jacobians are from it).
    pub base: FrameId,
    /// The contact frames: every frame named `contact_*`, or else up to four leaf bodies.
    pub contacts: Vec<FrameId>,
    /// World-aligned Jacobian of each contact (6×nv).
    pub jacobians: Vec<Matrix6xX<f64>>,
    /// Relative Jacobian base → contact, in the base frame (6×nv).
    pub relative_jacobians: Vec<Matrix6xX<f64>>,
    /// Classical `J̇q̇` of each contact, world-aligned.
    pub jdot_v: Vec<Vector6<f64>>,
}

impl FullUpdate {
    /// Allocates the workspace and picks the contact frames.
    pub fn new(model: &Model) -> Self {
        let mut contacts: Vec<(String, FrameId)> = model
            .frames()
            .iter()
            .filter(|f| f.name.starts_with("contact_"))
            .filter_map(|f| model.frame_id(&f.name).map(|id| (f.name.clone(), id)))
            .collect();
        contacts.sort();
        let mut contacts: Vec<FrameId> = contacts.into_iter().map(|(_, id)| id).collect();
        if contacts.is_empty() {
            let nb = model.n_bodies();
            let mut has_child = vec![false; nb];
            for b in &model.bodies {
                if let Some(p) = b.parent {
                    has_child[p] = true;
                }
            }
            contacts = (0..nb)
                .filter(|&b| !has_child[b] && b != 0)
                .take(4)
                .filter_map(|b| model.frame_id(&model.bodies[b].name))
                .collect();
        }
        let n = contacts.len();
        Self {
            data: Data::new(model),
            base: model.base_frame(),
            contacts,
            jacobians: vec![Data::new_jacobian(model); n],
            relative_jacobians: vec![Data::new_jacobian(model); n],
            jdot_v: vec![Vector6::zeros(); n],
        }
    }

    /// Runs the full update at `(q, v)`. Allocates nothing.
    ///
    /// # Errors
    /// As [`Data::update`].
    pub fn run(&mut self, model: &Model, q: &[f64], v: &[f64]) -> Result<(), UpdateError> {
        self.data.update(model, q, v)?;
        for (k, &c) in self.contacts.iter().enumerate() {
            self.data.frame_jacobian(model, c, &mut self.jacobians[k]);
            self.data
                .relative_jacobian(model, self.base, c, &mut self.relative_jacobians[k]);
            self.jdot_v[k] = self.data.frame_jdot_v(model, c);
        }
        Ok(())
    }
}

/// A deterministic pseudo-random state for tests and benchmarks: joints uniform within
/// their limits (±π where unbounded), velocities uniform in ±1 (rad/s, m/s), a random base
/// position within ±1 m and a random unit base quaternion. Same `seed`, same state.
pub fn random_state(model: &Model, seed: u64) -> (DVector<f64>, DVector<f64>) {
    // splitmix64: tiny, good enough to spread test states.
    let mut s = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut next = move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut q = model.neutral_configuration();
    let mut v = DVector::zeros(model.nv());
    if model.is_floating_base() {
        for k in 0..3 {
            q[k] = 2.0 * next() - 1.0;
        }
        let mut quat = [0.0; 4];
        let mut n = 0.0;
        while n < 1e-3 {
            for x in &mut quat {
                *x = 2.0 * next() - 1.0;
            }
            n = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
        }
        for k in 0..4 {
            q[3 + k] = quat[k] / n;
        }
    }
    for j in model.joints() {
        let (lo, hi) = j.sampling_range();
        q[j.idx_q] = lo + (hi - lo) * next();
    }
    for k in 0..model.nv() {
        v[k] = 2.0 * next() - 1.0;
    }
    (q, v)
}

/// `chirond bench model`: times `iterations` full updates ([`FullUpdate::run`]) on a cycle
/// of 16 random states, after 100 warm-up runs, and returns each update's duration in µs.
///
/// # Errors
/// As [`Data::update`] (a singular mass matrix at a random state).
pub fn bench_full_update(model: &Model, iterations: usize) -> Result<Vec<f64>, UpdateError> {
    let states: Vec<_> = (0..16).map(|k| random_state(model, k)).collect();
    let mut fu = FullUpdate::new(model);
    for k in 0..100 {
        let (q, v) = &states[k % states.len()];
        fu.run(model, q.as_slice(), v.as_slice())?;
    }
    let mut out = Vec::with_capacity(iterations);
    for k in 0..iterations {
        let (q, v) = &states[k % states.len()];
        let t = Instant::now();
        fu.run(model, q.as_slice(), v.as_slice())?;
        out.push(t.elapsed().as_secs_f64() * 1e6);
        std::hint::black_box(&fu.data);
    }
    Ok(out)
}

/// Summary of timing samples, µs: the JSON of `chirond bench model --json` uses these
/// field names (`n`, `p50_us`, `p99_us`, `max_us`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchSummary {
    /// Number of samples.
    pub n: usize,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile (nearest rank), µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
}

/// Median, 99th percentile (nearest rank) and maximum of samples in µs; zeros when empty.
pub fn summarize_us(samples: &[f64]) -> BenchSummary {
    if samples.is_empty() {
        return BenchSummary {
            n: 0,
            p50_us: 0.0,
            p99_us: 0.0,
            max_us: 0.0,
        };
    }
    let mut s = samples.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = |p: f64| {
        let k = ((p * s.len() as f64).ceil() as usize).clamp(1, s.len());
        s[k - 1]
    };
    BenchSummary {
        n: s.len(),
        p50_us: rank(0.50),
        p99_us: rank(0.99),
        max_us: s[s.len() - 1],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_percentiles() {
        let xs: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = summarize_us(&xs);
        assert_eq!(s.n, 100);
        assert_eq!(s.p50_us, 50.0);
        assert_eq!(s.p99_us, 99.0);
        assert_eq!(s.max_us, 100.0);
    }
}
