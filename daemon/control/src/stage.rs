//! Stage marks inside one control cycle, so a benchmark can tell where the time goes
//! (`chirond bench cycle --stages`). The real-time path passes [`NoProbe`], whose marks
//! compile to nothing.

/// A stage of the control cycle (after the model update, which the caller times itself).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// `M⁻¹ C q̇`, shared by the four legs (one sparse solve).
    Bias,
    /// Attitude controller (eq. 5.1–5.6), with the contact positions it needs.
    Attitude,
    /// Per leg: gain/reference smoothing, relative Jacobian, `J M⁻¹ Jᵀ`, `J M⁻¹ C q̇`, `J q̇`,
    /// pose and `J̇ q̇`.
    LegKinematics,
    /// Per leg: Λ by the regularised SVD (eq. 3.22–3.24).
    Lambda,
    /// Per leg: damping design by the generalised eigenproblem (eq. 3.29–3.31).
    Damping,
    /// Per leg: task error, wrench and `Jᵀ F` (eq. 3.20, 3.32–3.36).
    LegWrench,
    /// Contact-force estimate and its torque (eq. 3.25–3.28, 3.21).
    Contact,
    /// Omnisteering, joint impedance, torque assembly, effort clamp and rate limiter.
    Assembly,
}

impl Stage {
    /// Every stage, in cycle order.
    pub const ALL: [Stage; 8] = [
        Stage::Bias,
        Stage::Attitude,
        Stage::LegKinematics,
        Stage::Lambda,
        Stage::Damping,
        Stage::LegWrench,
        Stage::Contact,
        Stage::Assembly,
    ];

    /// Position in [`Stage::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Bias => "bias M⁻¹Cq̇",
            Stage::Attitude => "attitude",
            Stage::LegKinematics => "leg kinematics (×4)",
            Stage::Lambda => "Λ (×4)",
            Stage::Damping => "damping (×4)",
            Stage::LegWrench => "leg wrench (×4)",
            Stage::Contact => "contact estimate",
            Stage::Assembly => "command assembly",
        }
    }
}

/// Receives a mark at the end of each stage (the time since the previous mark belongs to it).
pub trait StageProbe {
    /// `stage` has just ended.
    fn mark(&mut self, stage: Stage);
}

/// The probe of the real-time path: does nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoProbe;

impl StageProbe for NoProbe {
    #[inline(always)]
    fn mark(&mut self, _stage: Stage) {}
}
