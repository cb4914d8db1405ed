//! The immutable [`Model`]: kinematic tree, inertias, joints and frames, built once from
//! a URDF.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{DVector, Matrix3, Vector3};

use crate::error::{ModelError, ModelErrorKind};
use crate::spatial::{Se3, SpatialInertia};

/// Standard gravity used by default, m/s² (the world z axis points up).
pub const STANDARD_GRAVITY: f64 = 9.81;

/// How the root of the tree is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BaseKind {
    /// A 6-DOF free-flyer base (a walking or driving robot). The default.
    #[default]
    Floating,
    /// The base is welded to the world (the thesis's "robot lifted in the air"
    /// experiment): no base coordinates, `nq = nv = number of joints`.
    Fixed,
}

/// Options of [`Model::from_urdf_file`] and [`Model::from_urdf_str`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoadOptions {
    /// Floating or fixed base.
    pub base: BaseKind,
    /// Gravity acceleration in the world frame, m/s². Default `(0, 0, -9.81)`.
    pub gravity: Vector3<f64>,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self {
            base: BaseKind::Floating,
            gravity: Vector3::new(0.0, 0.0, -STANDARD_GRAVITY),
        }
    }
}

impl LoadOptions {
    /// Options for a base welded to the world.
    pub fn fixed_base() -> Self {
        Self {
            base: BaseKind::Fixed,
            ..Self::default()
        }
    }
}

/// The type of an actuated (moving) joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis within position limits; q in rad, v in rad/s.
    Revolute,
    /// Unbounded rotation about the axis (wheels); q in rad, v in rad/s.
    Continuous,
    /// Translation along the axis; q in m, v in m/s.
    Prismatic,
}

/// One actuated joint of the model, in model order.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The URDF joint name.
    pub name: String,
    /// Revolute, continuous or prismatic.
    pub kind: JointKind,
    /// Index of this joint's coordinate in `q`.
    pub idx_q: usize,
    /// Index of this joint's velocity in `v` (and row/column in `M`).
    pub idx_v: usize,
    /// Lower position limit (rad or m); `-inf` for continuous joints.
    pub lower: f64,
    /// Upper position limit (rad or m); `+inf` for continuous joints.
    pub upper: f64,
    /// Effort limit (N·m or N) from the URDF `<limit effort>`.
    pub effort: f64,
    /// Velocity limit (rad/s or m/s) from the URDF `<limit velocity>`.
    pub velocity: f64,
    /// Unit joint axis in the child link's frame.
    pub axis: Vector3<f64>,
    /// The URDF parent link.
    pub parent_link: String,
    /// The URDF child link.
    pub child_link: String,
}

impl Joint {
    /// The range random states are drawn from (rad or m): the position limits, each
    /// infinite one (a continuous joint's) replaced by ±π.
    pub fn sampling_range(&self) -> (f64, f64) {
        let lo = if self.lower.is_finite() {
            self.lower
        } else {
            -std::f64::consts::PI
        };
        let hi = if self.upper.is_finite() {
            self.upper
        } else {
            std::f64::consts::PI
        };
        (lo, hi)
    }
}

/// Handle of a frame, from [`Model::frame_id`]. Frames are the URDF links (including
/// links merged into their parent body by a fixed joint, such as `contact_1`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FrameId(pub(crate) usize);

impl FrameId {
    /// Index of the frame in [`Model::frames`].
    pub fn index(self) -> usize {
        self.0
    }
}

/// A named frame rigidly attached to a body of the tree.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The link name.
    pub name: String,
    /// Index of the body (moving rigid group) it belongs to.
    pub body: usize,
    /// Pose of the frame in the body frame (`body_T_frame`).
    pub placement: Se3,
}

/// One rigid body of the tree: a link plus every link welded to it by fixed joints.
#[derive(Clone, Debug)]
pub(crate) struct Body {
    /// Name of the link whose frame is the body frame.
    pub name: String,
    /// Parent body, `None` for the root (base) body.
    pub parent: Option<usize>,
    /// Parent body frame → joint frame at zero joint position (`parent_T_joint(0)`); for the
    /// root body, world → base at the identity base pose.
    pub placement: Se3,
    /// Joint axis in the body (child) frame, unit.
    pub axis: Vector3<f64>,
    /// `skew(axis)` and `skew(axis)²`, for Rodrigues' formula.
    pub axis_skew: Matrix3<f64>,
    pub axis_skew2: Matrix3<f64>,
    /// `Some((k, σ))` when the axis is exactly `σ e_k` (σ = ±1), the common URDF case: the
    /// joint rotation is then an elementary rotation, applied to the columns directly.
    pub elementary_axis: Option<(usize, f64)>,
    /// `placement.rotation` is exactly the identity (a joint origin without rpy, the usual
    /// case): the forward kinematics skips that product.
    pub placement_rotation_identity: bool,
    /// Joint kind (`None` for the root body).
    pub kind: Option<JointKind>,
    /// Inertia of the body in its own frame, fixed children merged.
    pub inertia: SpatialInertia,
    /// First index of the body's velocities in `v`.
    pub idx_v: usize,
    /// First index of the body's coordinates in `q`.
    pub idx_q: usize,
    /// Number of velocities: 6 (floating root), 1 (joint), 0 (fixed root).
    pub nv: usize,
}

/// The immutable robot model: kinematic tree, inertias, joints and frames.
///
/// Build it once with [`Model::from_urdf_file`]; update a [`crate::Data`] with it each
/// cycle. See the crate documentation for the coordinate conventions.
#[derive(Clone, Debug)]
pub struct Model {
    pub(crate) source: String,
    pub(crate) bodies: Vec<Body>,
    pub(crate) joints: Vec<Joint>,
    pub(crate) frames: Vec<Frame>,
    pub(crate) frame_index: HashMap<String, usize>,
    pub(crate) joint_index: HashMap<String, usize>,
    pub(crate) floating: bool,
    pub(crate) nq: usize,
    pub(crate) nv: usize,
    pub(crate) total_mass: f64,
    pub(crate) gravity: Vector3<f64>,
    /// For each DOF, its ancestor DOFs (excluding itself), nearest first: the non-zero
    /// pattern of its row of the LTDL factor. The 6 base DOFs count as a chain, which gives
    /// `M` the tree structure the factorisation exploits.
    pub(crate) dof_ancestors: Vec<Vec<usize>>,
    /// The root-to-DOF paths, packed: `path[path_start[k]..path_start[k + 1]]` is DOF `k`'s
    /// ancestors in ascending order followed by `k` itself — the non-zero pattern of row `k`
    /// of `M` left of the diagonal, and of the LTDL factor. Since the ancestors of a DOF
    /// form a chain, the path of the ancestor at position `p` of `k`'s path is the prefix
    /// `[..=p]` of `k`'s: the factorisation's updates are contiguous prefix operations on
    /// rows stored in this layout (`Data::factorize`).
    pub(crate) path: Vec<usize>,
    /// Start of each DOF's row in `path` (length nv + 1).
    pub(crate) path_start: Vec<usize>,
    /// For each body, the DOFs of the body and of its ancestors, ascending.
    pub(crate) support: Vec<Vec<usize>>,
    /// Velocity names, the order of every vector and matrix.
    pub(crate) v_names: Vec<String>,
}

/// Names of the six base velocities, in `v` order: linear x, y, z then angular x, y, z,
/// all in the base frame.
pub const BASE_V_NAMES: [&str; 6] = [
    "base_vx", "base_vy", "base_vz", "base_wx", "base_wy", "base_wz",
];

impl Model {
    /// Loads a URDF file. Meshes are never opened.
    ///
    /// # Errors
    /// A [`ModelError`] naming the file and the link or joint at fault.
    pub fn from_urdf_file(
        path: impl AsRef<Path>,
        options: &LoadOptions,
    ) -> Result<Model, ModelError> {
        let path = path.as_ref();
        let label = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ModelError::new(&label, ModelErrorKind::Io(e.to_string())))?;
        Self::from_urdf_str(&text, &label, options)
    }

    /// Loads a URDF from text; `source_name` labels the errors (a path or a description).
    ///
    /// # Errors
    /// A [`ModelError`] naming `source_name` and the link or joint at fault.
    pub fn from_urdf_str(
        text: &str,
        source_name: &str,
        options: &LoadOptions,
    ) -> Result<Model, ModelError> {
        crate::load::build(text, source_name, options)
    }

    /// The file or label the model was loaded from.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Number of configuration coordinates: 7 + joints (floating), joints (fixed).
    pub fn nq(&self) -> usize {
        self.nq
    }

    /// Number of velocities: 6 + joints (floating), joints (fixed).
    pub fn nv(&self) -> usize {
        self.nv
    }

    /// Whether the base is a 6-DOF free flyer.
    pub fn is_floating_base(&self) -> bool {
        self.floating
    }

    /// Sum of all link masses that move with the robot, kg.
    pub fn total_mass(&self) -> f64 {
        self.total_mass
    }

    /// Gravity acceleration in the world frame, m/s².
    pub fn gravity(&self) -> Vector3<f64> {
        self.gravity
    }

    /// Actuated joints in model order (the order of `q` and `v` after the base).
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Index (into [`Model::joints`]) of the joint with this URDF name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joint_index.get(name).copied()
    }

    /// Every addressable frame (one per URDF link reached from the base).
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// The frame of the link with this name.
    pub fn frame_id(&self, name: &str) -> Option<FrameId> {
        self.frame_index.get(name).copied().map(FrameId)
    }

    /// The frame's link name.
    pub fn frame_name(&self, id: FrameId) -> &str {
        &self.frames[id.0].name
    }

    /// The base body's frame (the link carried by the floating joint, or the root link).
    pub fn base_frame(&self) -> FrameId {
        FrameId(self.frame_index[&self.bodies[0].name])
    }

    /// Names of the velocities, the order of `v`, of `M`'s rows and columns and of every
    /// Jacobian's columns: the six [`BASE_V_NAMES`] (floating base) then the joint names.
    pub fn v_names(&self) -> &[String] {
        &self.v_names
    }

    /// Number of rigid bodies (moving rigid groups of links).
    pub fn n_bodies(&self) -> usize {
        self.bodies.len()
    }

    /// The neutral configuration: base at the origin with identity orientation, every joint
    /// at zero (clamped into its limits).
    pub fn neutral_configuration(&self) -> DVector<f64> {
        let mut q = DVector::zeros(self.nq);
        if self.floating {
            q[6] = 1.0;
        }
        for j in &self.joints {
            // Limits are validated finite-or-infinite and ordered at load time.
            q[j.idx_q] = if j.lower > 0.0 {
                j.lower
            } else if j.upper < 0.0 {
                j.upper
            } else {
                0.0
            };
        }
        q
    }
}

impl Model {
    /// Integrates a velocity over `dt` seconds: `q_out = q ⊕ v·dt`. Joints move by
    /// `v·dt`; the base moves along the screw of its local twist (the SE(3) exponential, as
    /// Pinocchio's `integrate`), so the quaternion stays unit. Returns `false` (and leaves
    /// `q_out` unchanged) on wrong lengths.
    pub fn integrate(&self, q: &[f64], v: &[f64], dt: f64, q_out: &mut [f64]) -> bool {
        if q.len() != self.nq || v.len() != self.nv || q_out.len() != self.nq {
            return false;
        }
        let off_q = if self.floating { 7 } else { 0 };
        let off_v = if self.floating { 6 } else { 0 };
        for k in 0..self.joints.len() {
            q_out[off_q + k] = q[off_q + k] + v[off_v + k] * dt;
        }
        if self.floating {
            let quat = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q[6], q[3], q[4], q[5],
            ));
            let nu = Vector3::new(v[0], v[1], v[2]) * dt;
            let w = Vector3::new(v[3], v[4], v[5]) * dt;
            let th2 = w.norm_squared();
            let th = th2.sqrt();
            let (a, b) = if th < 1e-4 {
                (0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0)
            } else {
                ((1.0 - th.cos()) / th2, (th - th.sin()) / (th2 * th))
            };
            let k = crate::spatial::skew(&w);
            let t = nu + k * nu * a + k * k * nu * b;
            let p = Vector3::new(q[0], q[1], q[2]) + quat * t;
            let qn = quat * nalgebra::UnitQuaternion::from_scaled_axis(w);
            q_out[0] = p.x;
            q_out[1] = p.y;
            q_out[2] = p.z;
            q_out[3] = qn.i;
            q_out[4] = qn.j;
            q_out[5] = qn.k;
            q_out[6] = qn.w;
        }
        true
    }
}
