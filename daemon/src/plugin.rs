//! The plugin life cycle (XBot2's): initialise (allocate, at daemon start) → start → run
//! (every cycle, real-time safe) → stop; started and stopped at run time.
//!
//! Plugins see the robot in model joint order and write joint set-points in model order; the
//! RT loop maps them to the HAL's order. Plugins run in configuration order; a later plugin's
//! set-point for a joint overrides an earlier one's.

use chiron_ipc_types::{Imu, JointSetpoint, Telemetry};
use chiron_model::nalgebra::DVector;
use chiron_model::{Data, Model};

/// Everything a plugin reads in one cycle (model joint order, SI units).
pub struct CycleInput<'a> {
    /// HAL time of the state sample, s.
    pub time_s: f64,
    /// Control period, s.
    pub period_s: f64,
    /// Joint positions, rad.
    pub q: &'a [f64],
    /// Joint velocities, rad/s.
    pub qd: &'a [f64],
    /// Measured joint efforts, N·m.
    pub tau: &'a [f64],
    /// IMU reading (IMU frame).
    pub imu: &'a Imu,
}

/// The rigid-body model and its per-cycle workspace, updated by the RT loop before the
/// plugins run whenever a running plugin needs dynamics.
///
/// The floating base is estimated from the IMU alone, as on the real robot: base position
/// (0, 0, 0) (unobserved; nothing in the control law depends on it), base orientation = the
/// IMU orientation (the IMU link is aligned with the base link), base linear velocity 0
/// (unobserved), base angular velocity = the gyro reading (base frame).
pub struct Dynamics {
    /// The model (immutable).
    pub model: Model,
    /// The workspace, valid for `q`, `v` after a successful update.
    pub data: Data,
    /// Configuration, model conventions (nq).
    pub q: DVector<f64>,
    /// Generalised velocity, model conventions (nv).
    pub v: DVector<f64>,
}

impl Dynamics {
    /// Allocates the workspace for `model`.
    pub fn new(model: Model) -> Self {
        let data = Data::new(&model);
        let q = model.neutral_configuration();
        let v = DVector::zeros(model.nv());
        Dynamics { model, data, q, v }
    }

    /// Fills `q`, `v` from joint states (model order) and the IMU, then updates the
    /// workspace. No allocation. Returns false when the update fails (non-finite input or a
    /// mass matrix that cannot be factorised).
    pub fn update(&mut self, input: &CycleInput) -> bool {
        let floating = self.model.is_floating_base();
        let (q0, v0) = if floating { (7, 6) } else { (0, 0) };
        if floating {
            let o = input.imu.orientation_xyzw;
            self.q[0] = 0.0;
            self.q[1] = 0.0;
            self.q[2] = 0.0;
            self.q[3] = o[0];
            self.q[4] = o[1];
            self.q[5] = o[2];
            self.q[6] = o[3];
            for k in 0..3 {
                self.v[k] = 0.0;
                self.v[3 + k] = input.imu.angular_velocity[k];
            }
        }
        let n = input.q.len().min(self.q.len() - q0).min(self.v.len() - v0);
        for m in 0..n {
            self.q[q0 + m] = input.q[m];
            self.v[v0 + m] = input.qd[m];
        }
        self.data
            .update(&self.model, self.q.as_slice(), self.v.as_slice())
            .is_ok()
    }
}

/// A run-time request routed to the plugins (validated before it reaches the RT thread).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PluginRequest {
    /// Leg (0..3) Cartesian stiffness x, y, z (N/m), roll, pitch, yaw (N·m/rad), base frame.
    SetStiffness { leg: usize, values: [f64; 6] },
    /// Leg damping ratios ζ.
    SetDamping { leg: usize, values: [f64; 6] },
    /// Attitude gains: K_p roll, ζ roll, K_p pitch, ζ pitch.
    SetAttitudeGains { values: [f64; 4] },
    /// Base velocity command vx, vy (m/s), ωz (rad/s), base frame.
    SetDrive { values: [f64; 3] },
    /// Leg position reference offset from its start pose, m (base frame).
    SetReferenceOffset {
        /// Leg index 0..3.
        leg: usize,
        /// [dx, dy, dz], m, base frame.
        values: [f64; 3],
        /// Jump to it at once (a step) instead of through the reference filter.
        step: bool,
    },
    /// Attitude controller on/off.
    SetAttitudeEnabled(bool),
}

/// Life-cycle state of a plugin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PluginState {
    /// Initialised, not running.
    Stopped = 0,
    /// Running every cycle.
    Running = 1,
    /// Refused to start or failed while running; stopped.
    Failed = 2,
}

impl PluginState {
    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            PluginState::Stopped => "stopped",
            PluginState::Running => "running",
            PluginState::Failed => "failed",
        }
    }

    /// From the wire value.
    pub fn from_u32(v: u32) -> Self {
        match v {
            0 => PluginState::Stopped,
            1 => PluginState::Running,
            _ => PluginState::Failed,
        }
    }
}

/// Why a running plugin stopped itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunError {
    /// The controller failed its cycle: the plugin is marked failed, every plugin stops and
    /// the daemon holds (cause `controller_error`) until a start or reset request.
    Failed(&'static str),
    /// A safety limit tripped: every plugin stops and the daemon holds (daemon hold, cause
    /// `attitude_trip`) until a start or reset request.
    SafetyTrip(&'static str),
}

/// A real-time plugin. `start`, `run` and `handle` must not allocate, lock, block or log.
pub trait Plugin: Send {
    /// Plugin type name (`homing`, …).
    fn kind(&self) -> &'static str;

    /// True when `run` needs [`Dynamics`] updated each cycle.
    fn needs_dynamics(&self) -> bool {
        false
    }

    /// True when `run` needs a valid IMU reading: the daemon holds (cause `imu_invalid`) when
    /// the HAL's IMU becomes invalid while such a plugin runs. Default: the plugins that need
    /// dynamics (the floating base is estimated from the IMU).
    fn needs_imu(&self) -> bool {
        self.needs_dynamics()
    }

    /// A new HAL appeared (new epoch): forget anything tied to the old one. No allocation.
    fn reset(&mut self) {}

    /// Starts from the current state (bumpless: references are the current posture). An error
    /// is a static reason (no allocation on the RT thread). `dynamics` is updated at the
    /// current state when [`Plugin::needs_dynamics`] is true.
    fn start(&mut self, input: &CycleInput, dynamics: &mut Dynamics) -> Result<(), &'static str>;

    /// One control cycle: writes the set-points of the joints it commands into `out`
    /// (model order).
    fn run(
        &mut self,
        input: &CycleInput,
        dynamics: &mut Dynamics,
        out: &mut [JointSetpoint],
    ) -> Result<(), RunError>;

    /// Stops; its joints fall back to the next plugin's (or the idle damping).
    fn stop(&mut self) {}

    /// Applies a run-time request; `None` when the request is not for this plugin.
    fn handle(&mut self, _request: &PluginRequest) -> Option<Result<(), &'static str>> {
        None
    }

    /// Adds this plugin's part of the cycle's telemetry.
    fn telemetry(&self, _out: &mut Telemetry) {}
}
