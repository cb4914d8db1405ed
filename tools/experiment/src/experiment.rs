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

    /// Diagonal stiffness [x, y, z N/m, roll, pitch, yaw N·m/rad] of Tables 4.1–4.3.
    pub fn values(self) -> [f64; 6] {
        let z = match self {
            Stiffness::Low => 500.0,
            Stiffness::Medium => 3000.0,
            Stiffness::High => 7000.0,
        };
        [10000.0, 10000.0, z, 2000.0, 2000.0, 2000.0]
    }

    /// Damping ratio of every direction in Tables 4.1–4.3 (dimensionless).
    pub const DAMPING_RATIO: f64 = 0.7;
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

/// One experiment: its thesis section, its runs.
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

/// Names of every experiment, in the thesis's order, plus `demo`.
pub const NAMES: [&str; 8] = [
    "step-lifted",
    "step-ground",
    "rough-terrain",
    "moving-blocks",
    "attitude-step",
    "attitude-slopes",
    "lab-course",
    "demo",
];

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

fn run(
    config: impl Into<String>,
    controller: Controller,
    scenario: &str,
    dir: ScenarioDir,
) -> RunSpec {
    RunSpec {
        config: config.into(),
        controller,
        scenario: scenario.to_string(),
        scenario_dir: dir,
        settle_s: 3.0,
        duration_s: 10.0,
        drive: None,
        step: None,
        attitude_on_at_s: None,
        fall_limit_rad: FALL_LIMIT_RAD,
        contact_estimate: true,
        heading_hold_gain: 0.0,
    }
}

/// A run on the moving blocks or slopes (`config/experiments/scenarios`): homing for
/// [`BLOCKS_SETTLE_S`], then the blocks start to move as the controller starts, which runs for
/// `duration_s` (s).
fn blocks_run(
    config: impl Into<String>,
    controller: Controller,
    scenario: &str,
    duration_s: f64,
) -> RunSpec {
    let mut r = run(config, controller, scenario, ScenarioDir::Experiments);
    r.settle_s = BLOCKS_SETTLE_S;
    r.duration_s = duration_s;
    r
}

fn imp(stiffness: Stiffness) -> Controller {
    Controller::Impedance {
        stiffness,
        attitude: None,
    }
}

/// The experiment called `name`, full length or shortened for tests (`short`); `None` for an
/// unknown name.
pub fn by_name(name: &str, short: bool) -> Option<Experiment> {
    let scale = |full: f64, s: f64| if short { s } else { full };
    let exp = match name {
        "step-lifted" | "step-ground" => {
            let lifted = name == "step-lifted";
            let runs = Stiffness::ALL
                .iter()
                .map(|&s| {
                    let mut r = run(
                        s.as_str(),
                        imp(s),
                        if lifted { "lifted" } else { "flat" },
                        // flat ground is the simulator's own `config/scenarios/flat.yaml`
                        if lifted {
                            ScenarioDir::Experiments
                        } else {
                            ScenarioDir::Sim
                        },
                    );
                    r.settle_s = scale(3.0, 1.5);
                    r.duration_s = scale(6.0, 3.0);
                    // In the air no ground carries the weight (§4.1, Fig. 4.1a).
                    r.contact_estimate = !lifted;
                    // §4.1: a Z reference change of about 10 cm on the front-left leg.
                    r.step = Some(ReferenceStep {
                        leg: 0,
                        offset_m: [0.0, 0.0, 0.10],
                        at_s: 0.5,
                    });
                    r
                })
                .collect::<Vec<RunSpec>>();
            let mut runs = runs;
            if !lifted {
                // §4.1 compares the two cases: the lifted responses, the reference of the
                // ground-vs-lifted claim, run here again (configs `lifted-<stiffness>`).
                let reference: Vec<RunSpec> = by_name("step-lifted", short)?
                    .runs
                    .into_iter()
                    .map(|mut r| {
                        r.config = format!("lifted-{}", r.config);
                        r
                    })
                    .collect();
                runs.extend(reference);
            }
            Experiment {
                name: if lifted { "step-lifted" } else { "step-ground" },
                thesis: if lifted {
                    "§4.1, Fig. 4.1"
                } else {
                    "§4.1, Fig. 4.2"
                },
                description: if lifted {
                    "Fixed base, +10 cm Z reference step on the front-left leg, Tables 4.1-4.3"
                } else {
                    "On the ground, +10 cm Z reference step on the front-left leg, Tables 4.1-4.3 (and the lifted runs again, for the ground-vs-lifted comparison)"
                },
                runs,
            }
        }
        "rough-terrain" | "demo" => {
            let mut configs = vec![("rigid".to_string(), Controller::Rigid)];
            let sets: &[Stiffness] = if name == "demo" {
                &[Stiffness::Low]
            } else {
                &Stiffness::ALL
            };
            configs.extend(sets.iter().map(|&s| (s.as_str().to_string(), imp(s))));
            let runs = configs
                .into_iter()
                .map(|(c, ctrl)| {
                    let mut r = run(c, ctrl, "rough", ScenarioDir::Sim);
                    r.settle_s = scale(3.0, 1.5);
                    // §4.2: 10 m field starting 1 m ahead; ramp to the 1 m/s maximum; 35 s leaves time
                    // for a crossing slowed by the terrain.
                    r.duration_s = scale(35.0, 5.0);
                    r.heading_hold_gain = OPERATOR_HEADING_GAIN;
                    r.drive = Some(DriveRamp {
                        start_s: 0.5,
                        ramp_s: scale(3.0, 1.0),
                        speed_m_s: 1.0,
                        goal_x_m: scale(11.5, 2.0),
                    });
                    r
                })
                .collect();
            Experiment {
                name: if name == "demo" {
                    "demo"
                } else {
                    "rough-terrain"
                },
                thesis: "§4.2, Fig. 4.4-4.5",
                description: if name == "demo" {
                    "Rough-terrain crossing: default low stiffness (Table 4.1) against the rigid baseline"
                } else {
                    "Rough-terrain crossing, velocity ramp to 1 m/s: rigid baseline, low/medium/high stiffness"
                },
                runs,
            }
        }
        "moving-blocks" => {
            let mut runs = Vec::new();
            // §4.3 eq. 4.1: A = 0.125 m, 0..0.25 m; the thesis's 10 Hz, then lower frequencies.
            for (scenario, tag) in [
                ("blocks_10hz", "10hz"),
                ("blocks_1hz", "1hz"),
                ("blocks_0_25hz", "0.25hz"),
            ] {
                let mut configs = vec![("rigid".to_string(), Controller::Rigid)];
                configs.extend(
                    Stiffness::ALL
                        .iter()
                        .map(|&s| (s.as_str().to_string(), imp(s))),
                );
                for (c, ctrl) in configs {
                    runs.push(blocks_run(
                        format!("{c}-{tag}"),
                        ctrl,
                        scenario,
                        scale(20.0, 3.0),
                    ));
                }
            }
            Experiment {
                name: "moving-blocks",
                thesis: "§4.3, eq. 4.1, Fig. 4.6",
                description: "Sinusoidal blocks under the wheels (A 0.125 m) at 10, 1 and 0.25 Hz, every configuration",
                runs,
            }
        }
        "attitude-step" => {
            let mut runs = Vec::new();
            for (scenario, axis) in [("step_roll", "roll"), ("step_pitch", "pitch")] {
                for zeta in [0.7, 1.0] {
                    for s in Stiffness::ALL {
                        let g = AttitudeGains {
                            kp: ATTITUDE_KP,
                            zeta,
                        };
                        let mut r = run(
                            format!("{}-zeta{zeta:.1}-{axis}", s.as_str()),
                            Controller::Impedance {
                                stiffness: s,
                                attitude: Some(g),
                            },
                            scenario,
                            ScenarioDir::Sim,
                        );
                        r.settle_s = scale(3.0, 1.5);
                        r.duration_s = scale(15.0, 3.0);
                        r.attitude_on_at_s = Some(0.5);
                        runs.push(r);
                    }
                }
            }
            Experiment {
                name: "attitude-step",
                thesis: "§5.4.1, Fig. 5.3-5.5",
                description: "One side (roll), then the front (pitch) on a 0.125 m platform; K_p 0.8, zeta 0.7 and 1.0, Tables 4.1-4.3",
                runs,
            }
        }
        "attitude-slopes" => {
            let g = AttitudeGains {
                kp: ATTITUDE_KP,
                zeta: 0.7,
            };
            let groups = [
                ("group1-low", imp(Stiffness::Low)),
                ("group2-medium", imp(Stiffness::Medium)),
                (
                    "group3-medium-att",
                    Controller::Impedance {
                        stiffness: Stiffness::Medium,
                        attitude: Some(g),
                    },
                ),
                (
                    "group4-high-att",
                    Controller::Impedance {
                        stiffness: Stiffness::High,
                        attitude: Some(g),
                    },
                ),
            ];
            // §5.4.2: "the scenario described in Section 4.3 is replicated": the 10 Hz blocks of
            // eq. 4.1. Then groups 3 and 4 at a higher frequency (20 Hz, "additional
            // simulations with higher frequencies"), and, as extra runs the thesis does not
            // describe, all four groups on slow (0.05 Hz) slopes.
            let mut runs: Vec<RunSpec> = groups
                .iter()
                .map(|(c, ctrl)| blocks_run(*c, *ctrl, "blocks_10hz", scale(20.0, 3.0)))
                .collect();
            runs.extend(groups[2..].iter().map(|(c, ctrl)| {
                blocks_run(format!("{c}-fast"), *ctrl, "blocks_20hz", scale(10.0, 3.0))
            }));
            runs.extend(groups.iter().map(|(c, ctrl)| {
                blocks_run(format!("{c}-slow"), *ctrl, "slopes", scale(40.0, 3.0))
            }));
            Experiment {
                name: "attitude-slopes",
                thesis: "§5.4.2, Fig. 5.6",
                description: "Groups 1-4 of Fig. 5.6 on §4.3's 10 Hz blocks, groups 3-4 at 20 Hz; extra: groups 1-4 on 0.05 Hz slopes (K_p 0.8, zeta 0.7)",
                runs,
            }
        }
        "lab-course" => {
            let g = AttitudeGains {
                kp: ATTITUDE_KP,
                zeta: 0.7,
            };
            let configs = [
                ("rigid", Controller::Rigid, LAB_SPEED_M_S),
                ("low", imp(Stiffness::Low), LAB_SPEED_M_S),
                (
                    "low-att",
                    Controller::Impedance {
                        stiffness: Stiffness::Low,
                        attitude: Some(g),
                    },
                    LAB_SPEED_M_S,
                ),
                // §6.3's configuration: Table 4.3 with the attitude controller, slower.
                (
                    "high-att",
                    Controller::Impedance {
                        stiffness: Stiffness::High,
                        attitude: Some(g),
                    },
                    LAB_ATTITUDE_SPEED_M_S,
                ),
            ];
            let runs = configs
                .into_iter()
                .map(|(c, ctrl, v)| {
                    let mut r = run(c, ctrl, "lab_course", ScenarioDir::Sim);
                    r.settle_s = scale(3.0, 1.5);
                    // Ramp to the top speed (§6.2, Fig. 6.3), then the course at that speed,
                    // with time to spare for a slowed crossing.
                    let ramp = scale(3.0, 1.0);
                    r.duration_s = scale(0.5 + ramp + 1.5 * LAB_GOAL_X_M / v, 5.0);
                    r.heading_hold_gain = OPERATOR_HEADING_GAIN;
                    r.drive = Some(DriveRamp {
                        start_s: 0.5,
                        ramp_s: ramp,
                        speed_m_s: v,
                        goal_x_m: scale(LAB_GOAL_X_M, 2.0),
                    });
                    r
                })
                .collect();
            Experiment {
                name: "lab-course",
                thesis: "§6.1-6.3, Fig. 6.1, 6.4-6.6",
                description: "The laboratory's two-lane course (dimensions chosen from §6.1's description) at 0.5 m/s: rigid, low, low + attitude; §6.3's high + attitude at 0.25 m/s",
                runs,
            }
        }
        _ => return None,
    };
    Some(exp)
}
