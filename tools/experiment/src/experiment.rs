//! The thesis's experiments (chapters 4 and 5) as data: for each, the runs (controller
//! configuration, scenario, drive profile, reference step, duration) with the thesis's
//! parameters. Runners and reports read these; nothing here starts a process.

/// The stiffness sets of the thesis's Tables 4.1–4.3 (per leg, base frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stiffness {
    /// Table 4.1: Z 500 N/m.
    Low,
    /// Table 4.2: Z 3000 N/m.
    Medium,
    /// Table 4.3: Z 7000 N/m.
    High,
}

impl Stiffness {
    /// All three, low to high.
    pub const ALL: [Stiffness; 3] = [Stiffness::Low, Stiffness::Medium, Stiffness::High];

    /// `low`, `medium` or `high` (the daemon's parameter value).
    pub fn as_str(self) -> &'static str {
        match self {
            Stiffness::Low => "low",
            Stiffness::Medium => "medium",
            Stiffness::High => "high",
        }
    }

    /// The number of its table in the thesis (4.1, 4.2 or 4.3 → 1, 2 or 3).
    pub fn table(self) -> u8 {
        self as u8 + 1
    }

    /// The controller file the daemon loads for this set (`stiffness: low|medium|high`),
    /// relative to the repository: `config/controllers/stack_problem_<set>.yaml`.
    pub fn file(self) -> String {
        format!("config/controllers/stack_problem_{}.yaml", self.as_str())
    }

    /// The per-leg stiffness and damping of this set, read from [`Stiffness::file`] under
    /// `repo` (the one place Tables 4.1–4.3 are written down).
    pub fn gains(self, repo: &std::path::Path) -> anyhow::Result<[LegGains; 4]> {
        let path = repo.join(self.file());
        let text = std::fs::read_to_string(&path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", path.display()))?;
        let doc: serde_yaml::Value =
            serde_yaml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let row = |leg: usize, key: &str| -> anyhow::Result<[f64; 6]> {
            let v: Vec<f64> = doc
                .get(format!("Leg{}", leg + 1))
                .and_then(|t| t.get(key))
                .and_then(|v| serde_yaml::from_value(v.clone()).ok())
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: Leg{}.{key}: missing or not numbers",
                        path.display(),
                        leg + 1
                    )
                })?;
            v.try_into().map_err(|v: Vec<f64>| {
                anyhow::anyhow!(
                    "{}: Leg{}.{key}: {} values, not 6",
                    path.display(),
                    leg + 1,
                    v.len()
                )
            })
        };
        let mut out = [LegGains::default(); 4];
        for (leg, g) in out.iter_mut().enumerate() {
            *g = LegGains {
                stiffness: row(leg, "stiffness")?,
                damping: row(leg, "damping")?,
            };
        }
        Ok(out)
    }
}

/// One leg's Cartesian impedance of a stiffness set (base frame), as its controller file
/// states it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LegGains {
    /// Diagonal stiffness [x, y, z N/m, roll, pitch, yaw N·m/rad].
    pub stiffness: [f64; 6],
    /// Damping ratio per direction (dimensionless).
    pub damping: [f64; 6],
}

/// Attitude controller gains (eq. 5.1–5.2): K_p (1/s²) and ζ for roll and pitch alike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeGains {
    /// Proportional gain K_p, 1/s².
    pub kp: f64,
    /// Damping ratio ζ (K_v = 2 ζ √K_p, eq. 5.2).
    pub zeta: f64,
}

/// What controls the legs in a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Controller {
    /// The rigid baseline: legs held by joint impedance, wheels and steering by `omnisteering`.
    Rigid,
    /// The thesis's Cartesian impedance (`impedance_control`) with a stiffness set, and the
    /// attitude controller when gains are given.
    Impedance {
        /// Tables 4.1–4.3.
        stiffness: Stiffness,
        /// Attitude controller on with these gains; `None`: off.
        attitude: Option<AttitudeGains>,
    },
}

impl Controller {
    /// The daemon plugin that runs this controller.
    pub fn plugin(&self) -> &'static str {
        match self {
            Controller::Rigid => "omnisteering",
            Controller::Impedance { .. } => "impedance_control",
        }
    }
}

/// Where a scenario file lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScenarioDir {
    /// The simulator's own `config/scenarios`.
    Sim,
    /// This runner's `config/experiments/scenarios`.
    Experiments,
}

/// A step of one leg's position reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceStep {
    /// Leg index 0..3 (0 = front left, leg 1).
    pub leg: u32,
    /// Offset [dx, dy, dz] from the start pose, m, base frame.
    pub offset_m: [f64; 3],
    /// Simulation time of the step after the controller started, s.
    pub at_s: f64,
}

/// A forward velocity ramp (the thesis's joystick ramp to the 1 m/s maximum).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveRamp {
    /// Time after the controller started when the ramp begins, s.
    pub start_s: f64,
    /// Ramp length, s.
    pub ramp_s: f64,
    /// Final forward speed, m/s (base frame x).
    pub speed_m_s: f64,
    /// Stop the run when the base reaches this world x, m (the end of the terrain).
    pub goal_x_m: f64,
}

/// One run of an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// Short label used in file names and the summary (`rigid`, `low`, `low-zeta0.7-roll`…).
    pub config: String,
    /// Controller configuration.
    pub controller: Controller,
    /// Scenario name (a `<name>.yaml` file).
    pub scenario: String,
    /// Which folder the scenario is in.
    pub scenario_dir: ScenarioDir,
    /// Simulation time allowed for homing before the controller starts, s.
    pub settle_s: f64,
    /// Simulation time the controller runs, s.
    pub duration_s: f64,
    /// Forward drive, if any.
    pub drive: Option<DriveRamp>,
    /// Reference step, if any.
    pub step: Option<ReferenceStep>,
    /// Start the attitude controller this long after the controller (attitude-step), s.
    pub attitude_on_at_s: Option<f64>,
    /// Stop the run early when |roll| or |pitch| exceeds this, rad (a fall).
    pub fall_limit_rad: f64,
    /// The contact-force estimate (eq. 3.25–3.28) and its torque (eq. 3.21) are on; off for
    /// the fixed base in the air (§4.1, Fig. 4.1a), where no ground carries the robot.
    pub contact_estimate: bool,
    /// Heading hold of the drive, 1/s (0 = off): on the rough field it stands in for the
    /// thesis's operator, who kept the heading with the joystick while the boxes yawed the
    /// robot (`heading_hold_gain` of the plugins).
    pub heading_hold_gain: f64,
}

/// One experiment as the runner and the report use it: its thesis section, its runs (made by
/// its [`crate::experiments::ExperimentKind`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    /// Name on the command line.
    pub name: &'static str,
    /// Thesis section and figures.
    pub thesis: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// The runs, in order.
    pub runs: Vec<RunSpec>,
}

/// Top speed on the lab course with the Cartesian impedance controller alone (§6.1: "the
/// robot velocity was limited to a max of 0.5 m/s"), m/s.
pub const LAB_SPEED_M_S: f64 = 0.5;

/// Top speed on the lab course with the attitude controller (§6.3: "limited to a lower value";
/// the thesis gives no number: half of §6.1's), m/s.
pub const LAB_ATTITUDE_SPEED_M_S: f64 = 0.25;

/// Where a lab-course run ends: the base 0.7 m past the last drop (`LAB_JUMPS_X_M[1]` of
/// chiron-sim-hal, 4.8 m), so the rear wheels are over it, world x, m.
pub const LAB_GOAL_X_M: f64 = 5.5;

/// Tilt beyond which the robot counts as fallen, rad: the attitude controller's safety limit
/// (`Safety_limit.max_angle: 20` deg in `config/controllers/attitude.yaml`). Past it the
/// daemon trips (with the attitude controller on) and what follows no longer describes the
/// suspension; the 0.125 m platform of §5.4.1 tilts the base by about 0.18 rad, below it. A
/// base on the floor is a fall too (`metrics::base_contact_index`).
pub const FALL_LIMIT_RAD: f64 = 20.0 * std::f64::consts::PI / 180.0;

/// Homing time before the controller starts on the moving blocks, s: the blocks rest at ground
/// level until then (`start: 3.0` in `config/experiments/scenarios/blocks_*.yaml` and
/// `slopes.yaml`) and start to move when the controller starts, as in §4.3.
pub const BLOCKS_SETTLE_S: f64 = 3.0;

/// Heading-hold gain standing in for the thesis's joystick operator on the rough field, 1/s
/// (§4.2: the robot was driven by hand; a pure forward command lets boxes that block a wheel
/// yaw it off the field).
pub const OPERATOR_HEADING_GAIN: f64 = 2.0;

/// The thesis's attitude gains of §5.4: K_p 0.8.
pub const ATTITUDE_KP: f64 = 0.8;

/// Names of every experiment, in the thesis's order, plus `demo` (from
/// [`crate::experiments::REGISTRY`]).
pub fn names() -> Vec<&'static str> {
    crate::experiments::REGISTRY
        .iter()
        .map(|k| k.name())
        .collect()
}

/// The experiment called `name`, full length or shortened for tests (`short`); `None` for an
/// unknown name.
pub fn by_name(name: &str, short: bool) -> Option<Experiment> {
    let kind = crate::experiments::kind(name)?;
    let info = kind.info();
    Some(Experiment {
        name: info.name,
        thesis: info.thesis,
        description: info.description,
        runs: kind.runs(short),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stiffness_sets_are_read_from_the_controller_files() {
        let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let z: Vec<f64> = Stiffness::ALL
            .iter()
            .map(|s| {
                let legs = s.gains(&repo).unwrap();
                // One set is the same on every leg.
                assert!(legs.iter().all(|g| *g == legs[0]), "{s:?}: {legs:?}");
                legs[0].stiffness[2]
            })
            .collect();
        // Tables 4.1-4.3 differ in Z only, low < medium < high.
        assert!(z[0] < z[1] && z[1] < z[2], "{z:?}");
    }
}
