//! The plugin life cycle (XBot2's): initialise (allocate, at daemon start) → start → run
//! (every cycle, real-time safe) → stop; started and stopped at run time.
//!
//! Plugins see the robot in model joint order and write joint set-points in model order; the
//! RT loop maps them to the HAL's order. Plugins run in configuration order; a later plugin's
//! set-point for a joint overrides an earlier one's.

use chiron_ipc_types::{Imu, JointSetpoint};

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

/// A real-time plugin. `run` must not allocate, lock, block or log.
pub trait Plugin: Send {
    /// Plugin type name (`homing`, …).
    fn kind(&self) -> &'static str;

    /// A new HAL appeared (new epoch): forget anything tied to the old one. No allocation.
    fn reset(&mut self) {}

    /// Starts from the current state (bumpless: references are the current posture). An error
    /// is a static reason (no allocation on the RT thread).
    fn start(&mut self, input: &CycleInput) -> Result<(), &'static str>;

    /// One control cycle: writes the set-points of the joints it commands into `out`
    /// (model order). Returns an error to be stopped and marked failed (e.g. a safety limit).
    fn run(&mut self, input: &CycleInput, out: &mut [JointSetpoint]) -> Result<(), &'static str>;

    /// Stops; the joints it commanded fall back to what the next plugin (or the idle hold)
    /// commands.
    fn stop(&mut self) {}
}
