//! From a run's recordings to its named metrics (units in the names), and from the metrics of
//! all runs to the thesis's qualitative findings with agree / disagree and the numbers.

use crate::experiment::{Controller, RunSpec};
use crate::metrics;
use crate::record::{DaemonSample, SimTrace};
use crate::stats::{self, Verdict};
use std::collections::BTreeMap;

/// Vertical contact force below which a wheel counts as off the ground, N (world z).
pub const CONTACT_THRESHOLD_N: f64 = 20.0;

/// World x of the lab course's two drops, m (chiron-sim-hal `scenario::LAB_JUMPS_X_M`; a test
/// keeps them equal).
pub const LAB_JUMPS_X_M: [f64; 2] = [4.35, 4.8];

/// Distance of the wheels ahead of and behind the base origin along x, m (the homing posture:
/// wheels at x = ±0.35 m).
pub const WHEEL_X_OFFSET_M: f64 = 0.35;

/// The base-x window of the lab course's jumps, m: from the front wheels reaching the first
/// drop to the rear wheels 0.3 m past the second (room for the landing bounce).
pub fn lab_jump_window() -> (f64, f64) {
    (
        LAB_JUMPS_X_M[0] - WHEEL_X_OFFSET_M,
        LAB_JUMPS_X_M[1] + WHEEL_X_OFFSET_M + 0.3,
    )
}

/// Where the rough field begins along world x, m (config/scenarios/rough.yaml `x_start`).
pub const TERRAIN_X_START_M: f64 = 1.0;

/// Half width of the rough field across the driving direction, m (`area: [10.0, 4.0]` of
/// `config/scenarios/rough.yaml`, centred on the robot's start; a test keeps them equal).
pub const FIELD_HALF_WIDTH_M: f64 = 2.0;

/// Half size of the moving blocks' top faces in x and y, m (`half_size` of
/// `config/experiments/scenarios/blocks_*.yaml` and `slopes.yaml`; a test keeps them equal).
/// The blocks are placed under the wheels where the robot is put down: once the base has moved
/// this far from there, a wheel is off its block and the run no longer measures the blocks.
pub const BLOCK_HALF_SIZE_M: f64 = 0.2;

/// Whether a scenario is one of the moving-block terrains (§4.3, §5.4.2).
pub fn is_block_scenario(scenario: &str) -> bool {
    scenario.starts_with("blocks") || scenario.starts_with("slopes") || scenario == "moving_blocks"
}

/// Shortest contact loss counted as an event, s: 5 control cycles. Shorter dips are contact
/// chatter of a wheel rolling over an edge, not the wheel leaving the ground.
pub const MIN_CONTACT_LOSS_S: f64 = 0.01;

/// Settling band of the leg step response: 2 % of the step (thesis appendix A.2).
pub const STEP_BAND: f64 = 0.02;

/// Settling band of the attitude regulation: 5 % of the initial angle.
pub const ATTITUDE_BAND: f64 = 0.05;

/// One metric value: a number in the unit its name carries, or a flag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Metric {
    /// A finite number.
    Num(f64),
    /// A yes/no outcome (`fell`, `diverged`).
    Bool(bool),
}

impl Metric {
    /// The number (flags as 0/1).
    pub fn as_f64(&self) -> f64 {
        match *self {
            Metric::Num(v) => v,
            Metric::Bool(b) => b as u8 as f64,
        }
    }

    /// JSON value.
    pub fn to_json(&self) -> serde_json::Value {
        match *self {
            Metric::Num(v) => serde_json::json!(v),
            Metric::Bool(b) => serde_json::json!(b),
        }
    }

    /// Text for tables.
    pub fn display(&self) -> String {
        match *self {
            Metric::Num(v) if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) => format!("{v:.3e}"),
            Metric::Num(v) => format!("{v:.4}"),
            Metric::Bool(b) => b.to_string(),
        }
    }
}

/// Metrics of one run by name (names carry their unit: `_rad`, `_rad_s`, `_s`, `_n`, `_m`,
/// `_us`, `_pct`; counts and flags have none).
pub type Metrics = BTreeMap<String, Metric>;

/// Everything one run recorded.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// The run's specification.
    pub spec: RunSpec,
    /// Seed of the terrain's random parts.
    pub seed: u64,
    /// Simulation time at which the controller was started, s.
    pub t_ctrl_s: f64,
    /// Simulator ground truth (whole run, homing included).
    pub sim: SimTrace,
    /// Daemon telemetry (whole run).
    pub daemon: Vec<DaemonSample>,
    /// Telemetry samples lost (sequence gaps seen by the recorder).
    pub telemetry_lost: u64,
    /// Scheduled control requests the daemon applied after their time (0 for a run that
    /// commanded exactly what its plan says, when it says).
    pub late_requests: u64,
    /// Fault holds (safety trips, controller errors…) the daemon's status showed, in order.
    pub trips: Vec<crate::runner::TripEvent>,
    /// The run ended as planned (false: cut short by an error).
    pub complete: bool,
}

/// True when the sample carries leg `leg`'s height telemetry (a plugin without a leg task,
/// like the rigid baseline or homing, leaves it at zero).
pub fn has_leg(x: &DaemonSample, leg: usize) -> bool {
    x.z_reference[leg] != 0.0 || x.z_actual[leg] != 0.0
}

/// Inserts `v` under `name` when it is a finite number (a metric not measured is absent).
pub(crate) fn put(m: &mut Metrics, name: &str, v: Option<f64>) {
    if let Some(v) = v
        && v.is_finite()
    {
        m.insert(name.to_string(), Metric::Num(v));
    }
}

/// Computes every metric that applies to `rec` (experiment `exp`).
pub fn run_metrics(exp: &str, rec: &RunRecord) -> Metrics {
    let mut m = Metrics::new();
    let s = &rec.spec;
    // The run's window: controller start to its planned end (the simulator runs on for a
    // moment while the runner stops it; those samples are not part of the run).
    let sim = {
        let mut w = rec.sim.after(rec.t_ctrl_s);
        let end = rec.t_ctrl_s + s.duration_s + 1e-9;
        let n = w.time_s.iter().position(|&t| t > end).unwrap_or(w.len());
        w.truncate(n);
        w
    };
    m.insert("samples".into(), Metric::Num(sim.len() as f64));
    m.insert("complete".into(), Metric::Bool(rec.complete));
    m.insert(
        "late_control_requests".into(),
        Metric::Num(rec.late_requests as f64),
    );

    // Safety trips (fault holds) after the controller started: the analysis ends at the first.
    let trip = rec
        .trips
        .iter()
        .find(|t| t.time_s >= rec.t_ctrl_s - 1e-9)
        .cloned();
    m.insert("tripped".into(), Metric::Bool(trip.is_some()));
    m.insert(
        "trips".into(),
        Metric::Num(
            rec.trips
                .iter()
                .filter(|t| t.time_s >= rec.t_ctrl_s - 1e-9)
                .count() as f64,
        ),
    );
    if let Some(t) = &trip {
        put(&mut m, "trip_at_s", Some(t.time_s - rec.t_ctrl_s));
        m.insert(
            "attitude_trip".into(),
            Metric::Bool(t.cause == "attitude_trip"),
        );
        // After the trip the daemon holds: does the robot stay up for the rest of the
        // recording (the base never on the floor, the tilt back within the limit at the end)?
        // The trip's own sample may be beyond the limit: that is what tripped it.
        let after = sim.after(t.time_s);
        let last_beyond = match (after.roll.last(), after.pitch.last()) {
            (Some(r), Some(p)) => r.abs() > s.fall_limit_rad || p.abs() > s.fall_limit_rad,
            _ => false,
        };
        let down = last_beyond
            || metrics::base_contact_index(&after.base_z, &after.roll, &after.pitch).is_some();
        m.insert("fell_after_trip".into(), Metric::Bool(down));
    }
    let sim = match &trip {
        Some(t) => {
            let mut w = sim;
            // The trip's own state sample is kept: an attitude trip on the 20° limit is the
            // sample whose tilt is beyond it (a fall), and the analysis must see it.
            w.keep_until(t.time_s);
            w
        }
        None => sim,
    };
    // The analysed window: controller start to the planned end or the first trip.
    put(
        &mut m,
        "duration_s",
        sim.time_s.last().map(|l| l - rec.t_ctrl_s),
    );
    // Falls: ground-truth tilt beyond the attitude limit, or the base on the floor.
    let tilt_fall = metrics::fall_index(&sim.roll, &sim.pitch, s.fall_limit_rad);
    let base_down = metrics::base_contact_index(&sim.base_z, &sim.roll, &sim.pitch);
    m.insert(
        "base_ground_contact".into(),
        Metric::Bool(base_down.is_some()),
    );
    let fall = match (tilt_fall, base_down) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    m.insert("fell".into(), Metric::Bool(fall.is_some()));
    if let Some(i) = fall {
        put(&mut m, "time_to_fall_s", Some(sim.time_s[i] - rec.t_ctrl_s));
    }
    // On the moving blocks: when a wheel leaves its block (the base moved half a block from
    // where the robot was put down), the run stops measuring the blocks.
    let off_blocks = if is_block_scenario(&s.scenario) {
        let (x0, y0) = (
            rec.sim.base_x.first().copied().unwrap_or(0.0),
            rec.sim.base_y.first().copied().unwrap_or(0.0),
        );
        let i = (0..sim.len()).find(|&i| {
            (sim.base_x[i] - x0).abs() > BLOCK_HALF_SIZE_M
                || (sim.base_y[i] - y0).abs() > BLOCK_HALF_SIZE_M
        });
        m.insert("left_blocks".into(), Metric::Bool(i.is_some()));
        if let Some(i) = i {
            put(
                &mut m,
                "left_blocks_at_s",
                Some(sim.time_s[i] - rec.t_ctrl_s),
            );
        }
        i
    } else {
        None
    };
    // Distributions up to the fall (after it the numbers describe a robot on its side) and,
    // on the blocks, up to leaving them.
    let upto = fall
        .unwrap_or(sim.len())
        .min(off_blocks.unwrap_or(sim.len()));
    // Distributions and contacts: up to a fall and, when driving across a terrain, only while
    // the base is over it (§4.2's box plots describe the crossing, not the flat run-up).
    let win = {
        let mut w = sim.clone();
        w.truncate(upto);
        match &s.drive {
            Some(dr) => w.select(|x| (TERRAIN_X_START_M..=dr.goal_x_m).contains(&x)),
            None => w,
        }
    };
    let roll = &win.roll;
    let pitch = &win.pitch;
    put(&mut m, "roll_iqr_rad", metrics::iqr(roll));
    put(&mut m, "pitch_iqr_rad", metrics::iqr(pitch));
    put(&mut m, "roll_rate_iqr_rad_s", metrics::iqr(&win.roll_rate));
    put(
        &mut m,
        "pitch_rate_iqr_rad_s",
        metrics::iqr(&win.pitch_rate),
    );
    if let (Some(a), Some(b)) = (metrics::BoxStats::of(roll), metrics::BoxStats::of(pitch)) {
        put(&mut m, "roll_range_rad", Some(a.max - a.min));
        put(&mut m, "roll_median_rad", Some(a.median));
        put(&mut m, "roll_abs_median_rad", Some(a.median.abs()));
        // Fig. 4.5a's percentiles: the 0th and 100th, and the box plot's whiskers (the spread
        // "excluding outliers").
        put(&mut m, "roll_p0_rad", Some(a.min));
        put(&mut m, "roll_p100_rad", Some(a.max));
        put(
            &mut m,
            "roll_whisker_span_rad",
            Some(a.whisker_hi - a.whisker_lo),
        );
        put(&mut m, "pitch_range_rad", Some(b.max - b.min));
    }
    let tilt: Vec<f64> = roll.iter().zip(pitch).map(|(r, p)| r.hypot(*p)).collect();
    put(&mut m, "tilt_p95_rad", metrics::quantile(&tilt, 0.95));

    // Contacts.
    let mut losses = 0usize;
    let mut loss_time = 0.0;
    let mut peak_fz = 0.0f64;
    let mut all_fz: Vec<f64> = Vec::new();
    for leg in 0..4 {
        all_fz.extend(win.fz[leg].iter().copied().filter(|v| v.is_finite()));
        let ev = leg_contact_losses(&win, leg);
        let lt: f64 = ev.iter().map(|e| e.duration_s).sum();
        put(
            &mut m,
            &format!("contact_losses_leg{}", leg + 1),
            Some(ev.len() as f64),
        );
        losses += ev.len();
        loss_time += lt;
        peak_fz = win.fz[leg]
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(peak_fz, f64::max);
    }
    if !win.is_empty() {
        put(&mut m, "contact_losses", Some(losses as f64));
        // Per second over the window: runs that fall early have less time to lose contact.
        let span = match (win.time_s.first(), win.time_s.last()) {
            (Some(a), Some(b)) if b > a => Some(b - a),
            _ => None,
        };
        put(
            &mut m,
            "contact_losses_per_s",
            span.map(|d| losses as f64 / d),
        );
        put(&mut m, "contact_loss_time_s", Some(loss_time));
        put(&mut m, "peak_fz_n", Some(peak_fz));
        put(&mut m, "fz_p99_n", metrics::quantile(&all_fz, 0.99));
    }

    // A fall before the controller started (during homing) says nothing about the controller.
    let before = rec
        .sim
        .time_s
        .iter()
        .position(|&t| t >= rec.t_ctrl_s)
        .unwrap_or(rec.sim.len());
    let fell_early = metrics::fall_index(
        &rec.sim.roll[..before],
        &rec.sim.pitch[..before],
        s.fall_limit_rad,
    )
    .is_some();
    m.insert("fell_before_controller".into(), Metric::Bool(fell_early));

    // Daemon timing.
    let d: Vec<&DaemonSample> = rec
        .daemon
        .iter()
        .filter(|x| x.time_s >= rec.t_ctrl_s && x.time_s <= rec.t_ctrl_s + s.duration_s + 1e-9)
        .filter(|x| trip.as_ref().is_none_or(|t| x.time_s < t.time_s))
        .collect();
    let compute: Vec<f64> = d.iter().map(|x| x.compute_us).collect();
    let wake: Vec<f64> = d.iter().map(|x| x.wake_us).collect();
    put(&mut m, "cycle_p99_us", metrics::quantile(&compute, 0.99));
    put(
        &mut m,
        "cycle_max_us",
        compute.iter().copied().reduce(f64::max),
    );
    put(&mut m, "wake_p99_us", metrics::quantile(&wake, 0.99));
    m.insert(
        "telemetry_lost".into(),
        Metric::Num(rec.telemetry_lost as f64),
    );
    // Nothing after a fall during homing would describe the controller.
    if !fell_early {
        // Leg z tracking (reference vs actual, every leg).
        let err: Vec<f64> = d
            .iter()
            .flat_map(|x| {
                (0..4)
                    .filter(|&l| has_leg(x, l))
                    .map(move |l| x.z_reference[l] - x.z_actual[l])
            })
            .collect();
        put(&mut m, "z_track_rms_m", metrics::rms(&err));
    }
    let w = RunWindow {
        fell_early,
        rec,
        sim,
        upto,
        win,
        daemon: d,
        trip,
        fall,
    };
    if let Some(kind) = crate::experiments::kind(exp) {
        kind.extra_metrics(&w, &mut m);
    }
    m
}

/// What an experiment's own metrics are computed on (see
/// [`crate::experiments::ExperimentKind::extra_metrics`]): a run's windows as
/// [`run_metrics`] cut them.
pub struct RunWindow<'a> {
    /// The run.
    pub rec: &'a RunRecord,
    /// Ground truth from the controller's start to the planned end or the first trip (the
    /// trip's own sample included).
    pub sim: SimTrace,
    /// Samples of `sim` before a fall or leaving the moving blocks.
    pub upto: usize,
    /// The distributions' window: `sim` up to `upto`, only over the terrain when driving.
    pub win: SimTrace,
    /// Daemon telemetry of the run's window before the first trip.
    pub daemon: Vec<&'a DaemonSample>,
    /// The first fault hold after the controller started.
    pub trip: Option<crate::runner::TripEvent>,
    /// Index in `sim` of the first fall sample (tilt beyond the limit or base down).
    pub fall: Option<usize>,
    /// The robot fell during homing: nothing measured after the controller's start
    /// describes the controller (its response metrics are left out).
    pub fell_early: bool,
}

/// Contact-loss events of leg `leg` (0..3) in `win` at least [`MIN_CONTACT_LOSS_S`] long.
pub fn leg_contact_losses(win: &SimTrace, leg: usize) -> Vec<metrics::ContactLoss> {
    let mut ev = metrics::contact_losses(&win.time_s, &win.fz[leg], CONTACT_THRESHOLD_N);
    ev.retain(|e| e.duration_s >= MIN_CONTACT_LOSS_S);
    ev
}

/// The crossing of a driven run (the rough field, the lab course): time to the goal, the
/// distance driven and whether the robot left the field sideways; nothing without a drive.
pub fn crossing_metrics(w: &RunWindow, m: &mut Metrics) {
    let (rec, sim, upto) = (w.rec, &w.sim, w.upto);
    let Some(dr) = rec.spec.drive.as_ref().filter(|_| !w.fell_early) else {
        return;
    };
    let t0 = rec.t_ctrl_s + dr.start_s;
    let ct = metrics::cross_time(&sim.time_s[..upto], &sim.base_x[..upto], t0, dr.goal_x_m);
    // Crossing means over the field to its far end: a robot that veered out of the 4 m
    // wide field on the way drove around part of it.
    let reached = match ct {
        Some(c) => sim.time_s[..upto]
            .iter()
            .position(|&t| t >= t0 + c)
            .unwrap_or(upto),
        None => upto,
    };
    let y0 = sim.base_y.first().copied().unwrap_or(0.0);
    let max_side = sim.base_y[..reached]
        .iter()
        .map(|y| (y - y0).abs())
        .fold(0.0, f64::max);
    put(m, "max_lateral_offset_m", Some(max_side));
    let left_field = max_side > FIELD_HALF_WIDTH_M;
    m.insert("left_field".into(), Metric::Bool(left_field));
    let ct = ct.filter(|_| !left_field);
    m.insert("crossed".into(), Metric::Bool(ct.is_some()));
    put(m, "cross_time_s", ct);
    put(
        m,
        "distance_m",
        sim.base_x[..upto]
            .last()
            .map(|x| x - sim.base_x.first().copied().unwrap_or(0.0)),
    );
}

/// The runs of one configuration across seeds: `(seed, metrics)` in seed order.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// Configuration label.
    pub config: String,
    /// One entry per seed that ran.
    pub runs: Vec<(u64, Metrics)>,
}

/// One of the thesis's claims, tested on the runs of an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// The thesis's claim, quoted with its section and figure, and how the check reads it.
    pub claim: String,
    /// `verdict == Agrees` (kept for summary.json's shape).
    pub agrees: bool,
    /// agrees | disagrees | not distinguishable.
    pub verdict: Verdict,
    /// The test the verdict rests on.
    pub test: String,
    /// The numbers the verdict rests on (rendered to text by the report).
    pub evidence: Evidence,
    /// A comparison between configurations (an ordering claim): two identical distributions
    /// must make it "not distinguishable".
    pub comparative: bool,
    /// The finding is about an extra run the thesis did not describe (marked in reports).
    pub extra: bool,
}

impl Finding {
    /// A comparative finding on the thesis's own runs.
    pub fn new(
        claim: impl Into<String>,
        verdict: Verdict,
        test: String,
        evidence: Evidence,
    ) -> Self {
        Finding {
            claim: claim.into(),
            agrees: verdict == Verdict::Agrees,
            verdict,
            test,
            evidence,
            comparative: true,
            extra: false,
        }
    }

    /// The same finding as a claim about outcomes, not a comparison between configurations.
    pub fn non_comparative(mut self) -> Self {
        self.comparative = false;
        self
    }

    /// The same finding about an extra run the thesis did not describe (its claim marked so).
    pub fn extra(mut self) -> Self {
        self.extra = true;
        self.claim = format!("[extra run, not in the thesis] {}", self.claim);
        self
    }
}

/// One configuration's values of one metric: `(seed, value)` in seed order (+∞ for "never").
#[derive(Debug, Clone, PartialEq)]
pub struct Values {
    /// Configuration label.
    pub config: String,
    /// The metric's name as the finding shows it.
    pub metric: String,
    /// Every seed where the metric was measured.
    pub per_seed: Vec<(u64, f64)>,
}

/// The claim "a's metric is smaller than b's" on the seeds both measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The configuration claimed smaller.
    pub a: String,
    /// The configuration claimed larger.
    pub b: String,
    /// The paired test of a − b.
    pub paired: stats::Paired,
}

/// A yes/no event of one configuration: `(seed, happened)` per seed measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Configuration label.
    pub config: String,
    /// The event's name as the finding shows it (`fell`, `settled`…).
    pub event: String,
    /// Every seed where the event could be judged.
    pub per_seed: Vec<(u64, bool)>,
}

/// The claim "|a − b| ≤ margin" on one metric: both configurations' values and the paired test.
#[derive(Debug, Clone, PartialEq)]
pub struct Closeness {
    /// The first configuration's values.
    pub a: Values,
    /// The second configuration's values.
    pub b: Values,
    /// The paired equivalence test of a − b.
    pub paired: stats::Paired,
}

/// The data a finding is judged on, typed; the report renders it (`Display`).
#[derive(Debug, Clone, PartialEq)]
pub enum Evidence {
    /// An ordering: the values of every configuration named and each "a < b" test.
    Ordering {
        /// The configurations' values, in the order the claim names them.
        values: Vec<Values>,
        /// One test per claimed pair.
        comparisons: Vec<Comparison>,
    },
    /// Outcomes per configuration.
    Outcomes(Vec<Outcome>),
    /// "Stays close" tests.
    Close(Vec<Closeness>),
    /// Another finding's evidence with further values shown beside it.
    WithValues(Box<Evidence>, Vec<Values>),
}

/// A metric of one run as a number, `None` when not measured.
pub type Extract<'a> = &'a dyn Fn(&Metrics) -> Option<f64>;

/// The extractor of the numeric metric `name` (flags as 0/1; NaN as not measured).
pub fn num(name: &'static str) -> impl Fn(&Metrics) -> Option<f64> {
    move |m: &Metrics| m.get(name).map(Metric::as_f64).filter(|v| !v.is_nan())
}

/// The flag `name` of a run, `None` when not measured.
pub fn flag_of(m: &Metrics, name: &str) -> Option<bool> {
    m.get(name).map(|v| v.as_f64() != 0.0)
}

/// Settling time with "never settled" as +∞ (s).
pub fn settle(m: &Metrics) -> Option<f64> {
    match flag_of(m, "settled")? {
        true => m.get("settling_time_s").map(Metric::as_f64),
        false => Some(f64::INFINITY),
    }
}

/// The experiment's runs and whether its scenario depends on the seed: what the findings
/// are computed from.
pub struct Ctx<'a> {
    /// The run groups, in run order.
    pub groups: &'a [Group],
    /// The scenario has no random part: one run per configuration is the whole population.
    pub deterministic: bool,
}

impl Ctx<'_> {
    fn group(&self, config: &str) -> Option<&Group> {
        self.groups.iter().find(|g| g.config == config)
    }

    /// Whether configuration `config` ran.
    pub fn has(&self, config: &str) -> bool {
        self.group(config).is_some()
    }

    /// The configurations that ran, in run order.
    pub fn configs(&self) -> Vec<&str> {
        self.groups.iter().map(|g| g.config.as_str()).collect()
    }

    fn values(&self, config: &str, f: Extract) -> Vec<(u64, f64)> {
        self.group(config)
            .map(|g| {
                g.runs
                    .iter()
                    .filter_map(|(seed, m)| f(m).map(|v| (*seed, v)))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// A configuration's values of metric `name` (read by `f`).
    pub fn measured(&self, config: &str, name: &str, f: Extract) -> Values {
        Values {
            config: config.to_string(),
            metric: name.to_string(),
            per_seed: self.values(config, f),
        }
    }

    /// Values of two configurations on the same seeds.
    fn pairs(&self, a: &str, b: &str, f: Extract) -> Vec<(f64, f64)> {
        let vb = self.values(b, f);
        self.values(a, f)
            .into_iter()
            .filter_map(|(seed, x)| vb.iter().find(|(s, _)| *s == seed).map(|(_, y)| (x, *y)))
            .collect()
    }

    /// A conjunction of "a < b" claims on one metric, as a finding.
    pub fn ordering(
        &self,
        claim: &str,
        pairs: &[(&str, &str)],
        name: &'static str,
        f: Extract,
    ) -> Finding {
        let mut configs: Vec<&str> = Vec::new();
        for (a, b) in pairs {
            for c in [*a, *b] {
                if !configs.contains(&c) {
                    configs.push(c);
                }
            }
        }
        let comparisons: Vec<Comparison> = pairs
            .iter()
            .map(|(a, b)| Comparison {
                a: a.to_string(),
                b: b.to_string(),
                paired: stats::paired_less(&self.pairs(a, b, f), self.deterministic),
            })
            .collect();
        let verdict = Verdict::all(
            &comparisons
                .iter()
                .map(|c| c.paired.verdict)
                .collect::<Vec<_>>(),
        );
        let test = comparisons
            .first()
            .map(|c| c.paired.test.clone())
            .unwrap_or_default();
        let values = configs.iter().map(|c| self.measured(c, name, f)).collect();
        Finding::new(
            claim,
            verdict,
            test,
            Evidence::Ordering {
                values,
                comparisons,
            },
        )
    }

    /// "`best` has the smallest `name` of `configs`".
    pub fn smallest(
        &self,
        claim: &str,
        best: &str,
        configs: &[&str],
        name: &'static str,
        f: Extract,
    ) -> Finding {
        let pairs: Vec<(&str, &str)> = configs
            .iter()
            .filter(|c| **c != best)
            .map(|c| (best, *c))
            .collect();
        self.ordering(claim, &pairs, name, f)
    }

    /// A yes/no outcome per run (`flag` true = the claim's event happened) for each of
    /// `configs`; the claim is that it happens in every one of them.
    pub fn outcome(
        &self,
        claim: &str,
        configs: &[&str],
        name: &str,
        f: &dyn Fn(&Metrics) -> Option<bool>,
    ) -> Finding {
        let mut verdicts = Vec::new();
        let mut outcomes = Vec::new();
        let mut test = String::new();
        for c in configs {
            let per_seed: Vec<(u64, bool)> = self
                .group(c)
                .map(|g| {
                    g.runs
                        .iter()
                        .filter_map(|(seed, m)| f(m).map(|v| (*seed, v)))
                        .collect()
                })
                .unwrap_or_default();
            let k = per_seed.iter().filter(|x| x.1).count();
            let (verdict, t) = stats::proportion(k, per_seed.len(), self.deterministic);
            test = t;
            verdicts.push(verdict);
            outcomes.push(Outcome {
                config: c.to_string(),
                event: name.to_string(),
                per_seed,
            });
        }
        Finding::new(
            claim,
            Verdict::all(&verdicts),
            test,
            Evidence::Outcomes(outcomes),
        )
        .non_comparative()
    }

    /// "|a − b| ≤ margin" on one metric (two settings stay close).
    pub fn close(
        &self,
        a: &str,
        b: &str,
        name: &'static str,
        f: Extract,
        margin: f64,
    ) -> Closeness {
        Closeness {
            a: self.measured(a, name, f),
            b: self.measured(b, name, f),
            paired: stats::paired_within(&self.pairs(a, b, f), margin, self.deterministic),
        }
    }
}

/// Whether experiment `exp`'s scenarios depend on the seed (only the rough field is random).
pub fn seeded_experiment(exp: &str) -> bool {
    crate::experiments::kind(exp).is_some_and(|k| k.seeded())
}

/// The thesis's claims for experiment `exp`, tested on its runs (`groups` in run order, each
/// with its seeds); none for an unknown name.
pub fn findings(exp: &str, groups: &[Group]) -> Vec<Finding> {
    let Some(kind) = crate::experiments::kind(exp) else {
        return Vec::new();
    };
    let cx = Ctx {
        groups,
        deterministic: !kind.seeded(),
    };
    kind.findings(&cx)
}

/// Label of a controller for tables.
pub fn controller_label(c: &Controller) -> String {
    match c {
        Controller::Rigid => "rigid (omnisteering, joint impedance)".into(),
        Controller::Impedance {
            stiffness,
            attitude: None,
        } => format!(
            "impedance {} (Table 4.{})",
            stiffness.as_str(),
            stiffness.table()
        ),
        Controller::Impedance {
            stiffness,
            attitude: Some(g),
        } => format!(
            "impedance {} (Table 4.{}) + attitude K_p {} ζ {}",
            stiffness.as_str(),
            stiffness.table(),
            g.kp,
            g.zeta
        ),
    }
}
