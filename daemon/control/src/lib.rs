//! The active-suspension control law of the thesis (chapters 3 and 5): per-leg Cartesian
//! impedance with the regularised SVD inverse and the generalised-eigenproblem damping, the
//! contact-force estimate, the torque assembly, the attitude controller, joint impedance,
//! omnisteering and the smoothing that keeps gain and plugin changes bumpless.
//!
//! Everything that runs per cycle works on buffers allocated at construction: no allocation,
//! no lock, no logging on the real-time path.

#![warn(missing_docs)]

pub mod attitude;
#[cfg(feature = "model")]
pub mod bench;
pub mod config;
pub mod contact;
pub mod damping;
pub mod eigen;
pub mod fault_injection;
pub mod impedance;
pub mod joint_impedance;
pub mod limits;
pub mod omnisteering;
pub mod pose;
pub mod regularised;
pub mod smoothing;
pub mod stage;
#[cfg(feature = "model")]
pub mod suspension;

/// Errors of the control computations (never raised for normal inputs; all are recoverable).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// A matrix or vector had the wrong shape (what it was).
    #[error("dimension mismatch: {0}")]
    Dimension(&'static str),
    /// A value was NaN or infinite (which one).
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// A matrix that must be positive definite was not (which one).
    #[error("{0} is not positive definite")]
    NotPositiveDefinite(&'static str),
    /// A frame or joint named in the configuration is not in the model.
    #[error("{0}")]
    Model(String),
    /// A gain, limit or set-point refused by a setter: which quantity, what it must be and
    /// the value given (no allocation: setters run on the real-time thread).
    #[error("{what} must be {must}, got {value}")]
    OutOfRange {
        /// The quantity (`attitude gain`, `attitude_limits.max_alpha`, …).
        what: &'static str,
        /// Its valid range in words (`finite and >= 0`).
        must: &'static str,
        /// The refused value.
        value: f64,
    },
    /// Like [`ControlError::OutOfRange`], for one component of a vector quantity.
    #[error("{what}[{index}] must be {must}, got {value}")]
    ComponentOutOfRange {
        /// The quantity (`stiffness`, `damping ratio`).
        what: &'static str,
        /// The component (0-based).
        index: usize,
        /// Its valid range in words.
        must: &'static str,
        /// The refused value.
        value: f64,
    },
    /// A setter named a leg the controller does not have (the leg index given).
    #[error("no leg {0}")]
    NoLeg(usize),
}
