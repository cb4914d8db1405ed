//! Errors of model loading and of the helpers around it.

use thiserror::Error;

/// Why a robot description could not be turned into a [`crate::Model`].
///
/// Each error names the file (or the label given to an in-memory text) and the link,
/// joint or field at fault, so a user can fix the description without a debugger.
#[derive(Debug, Error)]
#[error("{source_name}: {kind}")]
pub struct ModelError {
    /// The file path, or the label passed with an in-memory URDF text.
    pub source_name: String,
    /// What is wrong.
    pub kind: ModelErrorKind,
}

impl ModelError {
    pub(crate) fn new(source_name: &str, kind: ModelErrorKind) -> Self {
        Self {
            source_name: source_name.to_owned(),
            kind,
        }
    }
}

/// The specific problem of a [`ModelError`].
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum ModelErrorKind {
    /// The file could not be read.
    #[error("cannot read the file: {0}")]
    Io(String),
    /// The text is not a well-formed URDF (XML or schema error reported by urdf-rs).
    #[error("not a valid URDF: {0}")]
    Parse(String),
    /// Two `<link>` elements share a name.
    #[error("link `{0}` is defined more than once")]
    DuplicateLink(String),
    /// Two `<joint>` elements share a name.
    #[error("joint `{0}` is defined more than once")]
    DuplicateJoint(String),
    /// A joint names a parent or child link that does not exist.
    #[error("joint `{joint}` refers to link `{link}` as its {role}, but no such link is defined")]
    MissingLink {
        /// The joint at fault.
        joint: String,
        /// The link it names.
        link: String,
        /// `"parent"` or `"child"`.
        role: &'static str,
    },
    /// A link is the child of more than one joint.
    #[error("link `{link}` is the child of two joints, `{first}` and `{second}`")]
    MultipleParents {
        /// The link.
        link: String,
        /// The first joint naming it as child.
        first: String,
        /// The second joint naming it as child.
        second: String,
    },
    /// The joints form a closed loop.
    #[error("the kinematic graph has a cycle through links {0:?}")]
    Cycle(Vec<String>),
    /// More than one link has no parent joint: the description is not one tree.
    #[error("the description has more than one root link: {0:?}")]
    MultipleRoots(Vec<String>),
    /// The description has no link.
    #[error("the description has no link")]
    NoLinks,
    /// A joint type the model does not support (planar, spherical, or an unknown word).
    #[error(
        "joint `{joint}` has type `{kind}`, which is not supported (revolute, continuous, prismatic, fixed, and one floating root joint are)"
    )]
    UnsupportedJointType {
        /// The joint.
        joint: String,
        /// Its `type` attribute.
        kind: String,
    },
    /// A `floating` joint that is not the single joint leaving the root link.
    #[error(
        "joint `{0}` is floating but is not the only joint of the root link; only a world→base floating joint is supported"
    )]
    MisplacedFloatingJoint(String),
    /// A joint's axis is zero or not finite.
    #[error("joint `{joint}` has an invalid axis {axis:?} (must be a finite non-zero vector)")]
    BadAxis {
        /// The joint.
        joint: String,
        /// The axis as written.
        axis: [f64; 3],
    },
    /// A joint's origin has a non-finite number.
    #[error("joint `{0}` has a non-finite origin")]
    BadOrigin(String),
    /// A link's mass is negative or not finite.
    #[error("link `{link}` has an invalid mass {mass} kg (must be finite and >= 0)")]
    BadMass {
        /// The link.
        link: String,
        /// The mass as written, kg.
        mass: f64,
    },
    /// A link with mass has an inertia that no rigid body can have.
    #[error("link `{link}` has a physically invalid inertia: {reason}")]
    BadInertia {
        /// The link.
        link: String,
        /// Which condition failed (not finite, not positive semi-definite, triangle inequality).
        reason: String,
    },
    /// A joint's `<limit>` is unusable: `lower > upper`, or a NaN or negative effort or
    /// velocity limit.
    #[error("joint `{joint}` has an invalid limit: {reason}")]
    BadLimit {
        /// The joint.
        joint: String,
        /// What is wrong, with the values as written.
        reason: String,
    },
}

/// Why a state could not be read or applied (the `chirond model inspect` state file).
#[derive(Debug, Error)]
pub enum StateError {
    /// The JSON text is malformed or has unknown or mistyped fields.
    #[error("state file: {0}")]
    Json(String),
    /// The state names a joint the model does not have.
    #[error("state file: joint `{0}` is not a joint of the model")]
    UnknownJoint(String),
    /// A number is not finite, or the quaternion is zero.
    #[error("state file: field `{0}` is not valid (non-finite number or zero quaternion)")]
    BadValue(String),
}

/// Errors of [`crate::inspect_json`].
#[derive(Debug, Error)]
pub enum InspectError {
    /// The URDF could not be loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The state file could not be applied.
    #[error(transparent)]
    State(#[from] StateError),
    /// A requested frame does not exist.
    #[error("frame `{0}` is not a frame of the model (frames are link names)")]
    UnknownFrame(String),
    /// The mass matrix is singular at this state (a moving body without mass).
    #[error("the mass matrix is not positive definite at this state (degree of freedom `{0}`)")]
    Singular(String),
}

/// The mass matrix could not be factorised: the pivot of this degree of freedom (index in
/// `v`) was not positive. Happens when a moving subtree has no mass or inertia.
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
#[error("mass matrix not positive definite at degree of freedom {dof}")]
pub struct FactorizationError {
    /// Index of the degree of freedom in `v`.
    pub dof: usize,
}
