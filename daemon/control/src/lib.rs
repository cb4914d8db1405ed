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
}
