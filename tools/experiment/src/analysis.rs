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

fn put(m: &mut Metrics, name: &str, v: Option<f64>) {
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
    let mut outside_jumps = 0usize;
    for leg in 0..4 {
        all_fz.extend(win.fz[leg].iter().copied().filter(|v| v.is_finite()));
        let mut ev = metrics::contact_losses(&win.time_s, &win.fz[leg], CONTACT_THRESHOLD_N);
        ev.retain(|e| e.duration_s >= MIN_CONTACT_LOSS_S);
        let lt: f64 = ev.iter().map(|e| e.duration_s).sum();
        put(
            &mut m,
            &format!("contact_losses_leg{}", leg + 1),
            Some(ev.len() as f64),
        );
        losses += ev.len();
        loss_time += lt;
        if s.scenario == "lab_course" {
            let (j0, j1) = lab_jump_window();
            outside_jumps += ev
                .iter()
                .filter(|e| {
                    let i = win.time_s.iter().position(|&t| t >= e.start_s).unwrap_or(0);
                    !(j0..=j1).contains(&win.base_x[i])
                })
                .count();
        }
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
        if s.scenario == "lab_course" {
            put(
                &mut m,
                "contact_losses_outside_jumps",
                Some(outside_jumps as f64),
            );
        }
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
    if fell_early {
        // Nothing after this point would describe the controller.
        return m;
    }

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

    if let Some(step) = &s.step {
        let leg = step.leg as usize;
        let d: Vec<&DaemonSample> = d.iter().copied().filter(|x| has_leg(x, leg)).collect();
        let t: Vec<f64> = d.iter().map(|x| x.time_s).collect();
        let z: Vec<f64> = d.iter().map(|x| x.z_actual[leg]).collect();
        let t_step = rec.t_ctrl_s + step.at_s;
        let before: Vec<f64> = d
            .iter()
            .filter(|x| x.time_s < t_step)
            .map(|x| x.z_actual[leg])
            .collect();
        let initial = before.last().copied().or(z.first().copied());
        if let Some(initial) = initial
            && let Some(r) = metrics::step_response(
                &t,
                &z,
                t_step,
                initial,
                initial + step.offset_m[2],
                STEP_BAND,
            )
        {
            put(&mut m, "rise_time_s", r.rise_time_s);
            put(&mut m, "overshoot_pct", Some(r.overshoot_pct));
            put(&mut m, "settling_time_s", r.settling_time_s);
            m.insert("settled".into(), Metric::Bool(r.settling_time_s.is_some()));
            put(&mut m, "steady_error_m", Some(r.steady_error));
            put(&mut m, "oscillation_decay_ratio", r.oscillation_decay_ratio);
        }
    }
    if matches!(exp, "rough-terrain" | "demo" | "lab-course")
        && let Some(dr) = s.drive.as_ref()
    {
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
        put(&mut m, "max_lateral_offset_m", Some(max_side));
        let left_field = max_side > FIELD_HALF_WIDTH_M;
        m.insert("left_field".into(), Metric::Bool(left_field));
        let ct = ct.filter(|_| !left_field);
        m.insert("crossed".into(), Metric::Bool(ct.is_some()));
        put(&mut m, "cross_time_s", ct);
        put(
            &mut m,
            "distance_m",
            sim.base_x[..upto]
                .last()
                .map(|x| x - sim.base_x.first().copied().unwrap_or(0.0)),
        );
    }
    if let Some(on) = s.attitude_on_at_s {
        let use_roll = s.scenario.contains("roll");
        let sig = if use_roll { &sim.roll } else { &sim.pitch };
        if let Some(r) = metrics::regulation(&sim.time_s, sig, rec.t_ctrl_s + on, ATTITUDE_BAND) {
            put(&mut m, "initial_error_rad", Some(r.initial_error));
            put(&mut m, "settling_time_s", r.settling_time_s);
            m.insert("settled".into(), Metric::Bool(r.settling_time_s.is_some()));
            put(&mut m, "overshoot_pct", Some(r.overshoot_pct));
            put(&mut m, "final_peak_rad", Some(r.final_peak));
            // A trip of the attitude limit (20°) during the regulation is the divergence the
            // safety layer stopped.
            let att_trip = trip.as_ref().is_some_and(|t| t.cause == "attitude_trip");
            m.insert(
                "diverged".into(),
                Metric::Bool(r.diverged || fall.is_some() || att_trip),
            );
        }
    }
    m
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
    /// The numbers the verdict rests on.
    pub evidence: String,
    /// A comparison between configurations (an ordering claim): two identical distributions
    /// must make it "not distinguishable".
    pub comparative: bool,
    /// The finding is about an extra run the thesis did not describe (marked in reports).
    pub extra: bool,
}

impl Finding {
    fn new(claim: impl Into<String>, verdict: Verdict, test: String, evidence: String) -> Self {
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

    fn non_comparative(mut self) -> Self {
        self.comparative = false;
        self
    }

    fn extra(mut self) -> Self {
        self.extra = true;
        self.claim = format!("[extra run, not in the thesis] {}", self.claim);
        self
    }
}

/// A metric of one run as a number, `None` when not measured.
type Extract<'a> = &'a dyn Fn(&Metrics) -> Option<f64>;

fn num(name: &'static str) -> impl Fn(&Metrics) -> Option<f64> {
    move |m: &Metrics| m.get(name).map(Metric::as_f64).filter(|v| !v.is_nan())
}

fn flag_of(m: &Metrics, name: &str) -> Option<bool> {
    m.get(name).map(|v| v.as_f64() != 0.0)
}

/// Settling time with "never settled" as +∞ (s).
fn settle(m: &Metrics) -> Option<f64> {
    match flag_of(m, "settled")? {
        true => m.get("settling_time_s").map(Metric::as_f64),
        false => Some(f64::INFINITY),
    }
}

/// The overshoot of a response that settled without diverging; +∞ for one that did not
/// (it is less stable than any that settled), %.
fn settled_overshoot(m: &Metrics) -> Option<f64> {
    let settled = flag_of(m, "settled")?;
    let diverged = flag_of(m, "diverged").unwrap_or(false);
    if settled && !diverged {
        m.get("overshoot_pct").map(Metric::as_f64)
    } else {
        Some(f64::INFINITY)
    }
}

/// Instability on the moving blocks: a run that fell ranks below every run that stood (the
/// earlier the fall, the worse: 1000 − time to fall); one that stood ranks by its 95th
/// percentile tilt (rad, < π).
fn instability(m: &Metrics) -> Option<f64> {
    if flag_of(m, "fell")? {
        Some(1000.0 - m.get("time_to_fall_s").map(Metric::as_f64).unwrap_or(0.0))
    } else {
        m.get("tilt_p95_rad").map(Metric::as_f64)
    }
}

/// The experiment's runs and whether its scenario depends on the seed.
struct Ctx<'a> {
    groups: &'a [Group],
    /// The scenario has no random part: one run per configuration is the whole population.
    deterministic: bool,
}

fn fmt(v: f64) -> String {
    if v.is_infinite() {
        "never".into()
    } else if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

impl Ctx<'_> {
    fn group(&self, config: &str) -> Option<&Group> {
        self.groups.iter().find(|g| g.config == config)
    }

    fn has(&self, config: &str) -> bool {
        self.group(config).is_some()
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

    /// "median [ci95] (n)" of a configuration's metric.
    fn describe(&self, config: &str, name: &str, f: Extract) -> String {
        let v: Vec<f64> = self.values(config, f).into_iter().map(|x| x.1).collect();
        if v.is_empty() {
            return format!("{config} {name}=n/a");
        }
        if v.len() == 1 {
            return format!("{config} {name}={}", fmt(v[0]));
        }
        let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        let med =
            crate::metrics::quantile(&v.iter().map(|x| x.min(f64::MAX)).collect::<Vec<_>>(), 0.5);
        let ci = stats::bootstrap_median_ci(&v.iter().map(|x| x.min(1e300)).collect::<Vec<_>>());
        format!(
            "{config} {name} median {} [{}, {}] (n {}{})",
            med.map(fmt).unwrap_or_else(|| "n/a".into()),
            ci.map(|c| fmt(c.0)).unwrap_or_default(),
            ci.map(|c| fmt(c.1)).unwrap_or_default(),
            v.len(),
            if finite.len() < v.len() {
                format!(", {} never", v.len() - finite.len())
            } else {
                String::new()
            }
        )
    }

    /// Values of two configurations on the same seeds.
    fn pairs(&self, a: &str, b: &str, f: Extract) -> Vec<(f64, f64)> {
        let vb = self.values(b, f);
        self.values(a, f)
            .into_iter()
            .filter_map(|(seed, x)| vb.iter().find(|(s, _)| *s == seed).map(|(_, y)| (x, *y)))
            .collect()
    }

    /// The claim "a's `name` is smaller than b's".
    fn less(&self, a: &str, b: &str, name: &str, f: Extract) -> (stats::Paired, String) {
        let p = stats::paired_less(&self.pairs(a, b, f), self.deterministic);
        let detail = if p.n == 0 {
            format!("{a} < {b}: not measured")
        } else if p.p.is_none() {
            format!("{a} < {b}: {}", p.verdict.as_str())
        } else {
            format!(
                "{a} − {b} median {} [{}, {}], sign-test p {:.3}: {}",
                p.median_diff.map(fmt).unwrap_or_else(|| "n/a".into()),
                p.diff_ci95.map(|c| fmt(c.0)).unwrap_or_default(),
                p.diff_ci95.map(|c| fmt(c.1)).unwrap_or_default(),
                p.p.unwrap_or(1.0),
                p.verdict.as_str()
            )
        };
        let _ = name;
        (p, detail)
    }

    /// A conjunction of "a < b" claims on one metric, as a finding.
    fn ordering(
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
        let results: Vec<(stats::Paired, String)> = pairs
            .iter()
            .map(|(a, b)| self.less(a, b, name, f))
            .collect();
        let verdict = Verdict::all(&results.iter().map(|r| r.0.verdict).collect::<Vec<_>>());
        let test = results
            .first()
            .map(|r| r.0.test.clone())
            .unwrap_or_default();
        let measured = results.iter().all(|r| r.0.n > 0);
        let evidence = format!(
            "{}{}; {}",
            if measured {
                ""
            } else {
                "NOT MEASURED (no data for part of this claim): "
            },
            configs
                .iter()
                .map(|c| self.describe(c, name, f))
                .collect::<Vec<_>>()
                .join(", "),
            results
                .iter()
                .map(|r| r.1.clone())
                .collect::<Vec<_>>()
                .join("; ")
        );
        Finding::new(claim, verdict, test, evidence)
    }

    /// "`best` has the smallest `name` of `configs`".
    fn smallest(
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
    fn outcome(
        &self,
        claim: &str,
        configs: &[&str],
        name: &str,
        f: &dyn Fn(&Metrics) -> Option<bool>,
    ) -> Finding {
        let mut verdicts = Vec::new();
        let mut ev = Vec::new();
        let mut test = String::new();
        for c in configs {
            let v: Vec<bool> = self
                .group(c)
                .map(|g| g.runs.iter().filter_map(|(_, m)| f(m)).collect())
                .unwrap_or_default();
            let k = v.iter().filter(|x| **x).count();
            let (verdict, t) = stats::proportion(k, v.len(), self.deterministic);
            test = t;
            verdicts.push(verdict);
            ev.push(match stats::wilson(k, v.len()) {
                Some((lo, hi)) if v.len() > 1 => {
                    format!(
                        "{c} {name} {k}/{} (95 % Wilson [{lo:.2}, {hi:.2}])",
                        v.len()
                    )
                }
                Some(_) => format!("{c} {name}={}", k == 1),
                None => format!("{c} {name}=n/a (NOT MEASURED)"),
            });
        }
        Finding::new(claim, Verdict::all(&verdicts), test, ev.join(", ")).non_comparative()
    }

    /// "|a − b| ≤ margin" on one metric (two settings stay close).
    fn close(
        &self,
        a: &str,
        b: &str,
        name: &'static str,
        f: Extract,
        margin: f64,
    ) -> (stats::Paired, String) {
        let p = stats::paired_within(&self.pairs(a, b, f), margin, self.deterministic);
        let detail = format!(
            "{}, {}; {a} − {b} median {} [{}, {}]",
            self.describe(a, name, f),
            self.describe(b, name, f),
            p.median_diff.map(fmt).unwrap_or_else(|| "n/a".into()),
            p.diff_ci95.map(|c| fmt(c.0)).unwrap_or_default(),
            p.diff_ci95.map(|c| fmt(c.1)).unwrap_or_default(),
        );
        (p, detail)
    }
}

/// Whether experiment `exp`'s scenarios depend on the seed (only the rough field is random).
pub fn seeded_experiment(exp: &str) -> bool {
    // lab-course: a fixed course
    matches!(exp, "rough-terrain" | "demo")
}

/// The thesis's claims for experiment `exp`, tested on its runs (`groups` in run order, each
/// with its seeds).
pub fn findings(exp: &str, groups: &[Group]) -> Vec<Finding> {
    let cx = Ctx {
        groups,
        deterministic: !seeded_experiment(exp),
    };
    let mut out = Vec::new();
    let lmh = ["low", "medium", "high"];
    match exp {
        "step-lifted" => {
            out.push(cx.ordering(
                "§4.1, Fig. 4.1b: \"a higher gain on the position error results in a quicker settling time\" (2 % band settling time: high < medium < low)",
                &[("high", "medium"), ("medium", "low")],
                "settling_time_s",
                &settle,
            ));
            out.push(cx.ordering(
                "§4.1, A.2: a higher Z stiffness gives a quicker rise (10-90 % rise time: high < medium < low)",
                &[("high", "medium"), ("medium", "low")],
                "rise_time_s",
                &num("rise_time_s"),
            ));
            out.push(cx.outcome(
                "§4.1, Fig. 4.1b: \"the non-critical damping cause some oscillation before reaching the steady state\" (overshoot > 0 in every setting)",
                &lmh,
                "overshoot>0",
                &|m| num("overshoot_pct")(m).map(|o| o > 0.0),
            ));
        }
        "step-ground" => {
            out.push(cx.ordering(
                "§4.1, Fig. 4.2b: \"a steady state error which increases when the set stiffness values get lower, as expected from the Eq. 3.6\" (high < medium < low)",
                &[("high", "medium"), ("medium", "low")],
                "steady_error_m",
                &num("steady_error_m"),
            ));
            out.push(cx.outcome(
                "§4.1, Fig. 4.2b: \"these tests demonstrate the stability of the complete system\" (every response settles into the 2 % band within the run, no fall, no safety trip)",
                &lmh,
                "settled",
                &|m| {
                    Some(
                        flag_of(m, "settled")?
                            && !flag_of(m, "fell")?
                            && !flag_of(m, "tripped").unwrap_or(false),
                    )
                },
            ));
            let pairs: Vec<(String, String)> = lmh
                .iter()
                .filter(|c| cx.has(&format!("lifted-{c}")))
                .map(|c| (format!("lifted-{c}"), c.to_string()))
                .collect();
            let pr: Vec<(&str, &str)> = pairs
                .iter()
                .map(|(a, b)| (a.as_str(), b.as_str()))
                .collect();
            out.push(cx.ordering(
                "§4.1, Fig. 4.1b vs 4.2b: on the ground the base's inertia, which the per-leg controller neglects, makes the responses differ in the settling phase: \"the controller takes additional time to counteract these dynamics\" (read: each stiffness settles later on the ground than lifted; never settling counts as latest)",
                &pr,
                "settling_time_s",
                &settle,
            ));
        }
        "rough-terrain" | "demo" => {
            let all: Vec<&str> = groups.iter().map(|g| g.config.as_str()).collect();
            out.push(cx.smallest(
                "§4.2, Fig. 4.5b: the roll-rate spread (box plot) \"reaches its minimum in the most compliant configuration\" (IQR of roll rate on the field: low smallest)",
                "low",
                &all,
                "roll_rate_iqr_rad_s",
                &num("roll_rate_iqr_rad_s"),
            ));
            let mut pairs = vec![("low", "rigid")];
            if cx.has("medium") && cx.has("high") {
                pairs = vec![("low", "medium"), ("medium", "high"), ("low", "rigid")];
            }
            out.push(cx.ordering(
                "§4.2, Fig. 4.5a: \"a trend towards reducing both the maximum and minimum roll angle values, as depicted by the decreased variability of the data points, excluding outliers\" (whisker span of roll: low < medium < high, and low < rigid)",
                &pairs,
                "roll_whisker_span_rad",
                &num("roll_whisker_span_rad"),
            ));
            if cx.has("high") {
                // The thesis's own numbers: 100th and 0th percentiles differ by 0.02 and 0.03 rad.
                let margin = 0.03;
                let (a, ea) = cx.close(
                    "high",
                    "rigid",
                    "roll_p100_rad",
                    &num("roll_p100_rad"),
                    margin,
                );
                let (b, eb) = cx.close("high", "rigid", "roll_p0_rad", &num("roll_p0_rad"), margin);
                out.push(
                    Finding::new(
                        "§4.2, Fig. 4.5a: \"with high stiffness, the response in terms of roll angle remains similar to the scenario without the controller … the 100th and 0th percentiles … differ by only 0.02 radians and 0.03 radians\" (read: both percentiles of high within ±0.03 rad of rigid's)",
                        Verdict::all(&[a.verdict, b.verdict]),
                        a.test.clone(),
                        format!("{ea}; {eb}"),
                    )
                    .non_comparative(),
                );
            }
            let ctrl: Vec<&str> = all.iter().copied().filter(|c| *c != "rigid").collect();
            let pr: Vec<(&str, &str)> = ctrl.iter().map(|c| (*c, "rigid")).collect();
            out.push(cx.ordering(
                "§4.2, Fig. 4.5a: \"a centred distribution of roll angle deviations around zero in the scenario where the controller is active\" (|median roll| of every impedance setting smaller than rigid's)",
                &pr,
                "roll_abs_median_rad",
                &num("roll_abs_median_rad"),
            ));
            let mr: Vec<(&str, &str)> = ["medium", "high"]
                .iter()
                .copied()
                .filter(|c| cx.has(c))
                .map(|c| (c, "rigid"))
                .collect();
            if !mr.is_empty() {
                out.push(cx.ordering(
                    "§4.2, Fig. 4.4: \"both the high and medium stiffness configurations show reduced instances of contact loss during terrain traversal compared to the non-compliant scenario\" (contact-loss events per second on the field)",
                    &mr,
                    "contact_losses_per_s",
                    &num("contact_losses_per_s"),
                ));
            }
            out.push(cx.smallest(
                "§4.2, Fig. 4.4: the 500 N/m setting \"showcases the most substantial enhancement … maintaining continuous contact\" (low has the fewest contact-loss events per second of all settings)",
                "low",
                &all,
                "contact_losses_per_s",
                &num("contact_losses_per_s"),
            ));
            out.push(cx.ordering(
                "§4.2, Fig. 4.4: \"the rigid structure of the robot, coupled with its elevated weight, amplifies impact forces\" — the elevated magnitude of the vertical contact forces of rigid (blue) against low (orange) (peak vertical contact force on the field: low < rigid)",
                &[("low", "rigid")],
                "peak_fz_n",
                &num("peak_fz_n"),
            ));
        }
        "moving-blocks" => {
            out.push(cx.outcome(
                "§4.3: \"without any controller … the robot … fell and tumbled over\" (rigid falls on the 10 Hz blocks: tilt beyond 20° or base on the floor)",
                &["rigid-10hz"],
                "fell",
                &|m| flag_of(m, "fell"),
            ));
            let slow: Vec<String> = ["1hz", "0.25hz"]
                .iter()
                .flat_map(|tag| lmh.iter().map(move |c| format!("{c}-{tag}")))
                .filter(|c| cx.has(c))
                .collect();
            if !slow.is_empty() {
                let sr: Vec<&str> = slow.iter().map(String::as_str).collect();
                out.push(cx.outcome(
                    "§4.3: \"testing the controller with different settings of Eq. 4.1 demonstrated that despite initial adaptability, the robot eventually diverged and fell as the disturbances persisted\" (read: every impedance setting falls or trips at 1 and 0.25 Hz)",
                    &sr,
                    "fell_or_tripped",
                    &|m| Some(flag_of(m, "fell")? || flag_of(m, "tripped").unwrap_or(false)),
                ));
            }
            for tag in ["10hz", "1hz", "0.25hz"] {
                let low = format!("low-{tag}");
                let others: Vec<String> = ["rigid", "high"]
                    .iter()
                    .map(|c| format!("{c}-{tag}"))
                    .collect();
                let pr: Vec<(&str, &str)> =
                    others.iter().map(|o| (low.as_str(), o.as_str())).collect();
                let f = cx.ordering(
                    &format!("§4.3 ({tag}): \"with the controller set to lower stiffness … the robot demonstrated better adaptability to the changing terrain compared to the other cases\"; high \"still exhibited a rigid response … lose stability\" (read: low is more stable than high and rigid: a fall ranks below standing, an earlier fall lower; standing runs by 95th-percentile tilt)"),
                    &pr,
                    "instability",
                    &instability,
                );
                out.push(if tag == "10hz" { f } else { f.extra() });
            }
        }
        "attitude-step" => {
            for axis in ["roll", "pitch"] {
                let low = [format!("low-zeta0.7-{axis}"), format!("low-zeta1.0-{axis}")];
                let lr: Vec<&str> = low.iter().map(String::as_str).collect();
                out.push(cx.outcome(
                    &format!("§5.4.1, Fig. 5.4: \"when the Cartesian Impedance Controller is set with low stiffness … the Attitude Controller tend to diverge, exhibiting increasing oscillations\" ({axis} step; diverged = growing oscillation, a fall or the 20° attitude trip; both dampings)"),
                    &lr,
                    "diverged",
                    &|m| flag_of(m, "diverged"),
                ));
                let best = format!("high-zeta0.7-{axis}");
                let cs: Vec<String> = groups
                    .iter()
                    .map(|g| g.config.clone())
                    .filter(|c| c.ends_with(&format!("-{axis}")))
                    .collect();
                let csr: Vec<&str> = cs.iter().map(String::as_str).collect();
                let mut f = cx.smallest(
                    &format!("§5.4.1: \"the best results in terms of stability of the response are achieved through a higher stiffness setting … coupled with non-critical damping\" ({axis}; read: high ζ 0.7 settles into the 5 % band and has the least overshoot of all settings; a setting that does not settle or diverges ranks last)"),
                    &best,
                    &csr,
                    "overshoot_pct (settled)",
                    &settled_overshoot,
                );
                f.evidence = format!(
                    "{}; {}",
                    f.evidence,
                    csr.iter()
                        .map(|c| cx.describe(c, "settling_time_s", &settle))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                out.push(f);
                out.push(cx.ordering(
                    &format!("§5.4.1, Fig. 5.5: with low stiffness the leg lags its z reference (higher errors between real and desired values); high stiffness tracks \"with minimal errors\" ({axis}, ζ 0.7: RMS z tracking error high < low)"),
                    &[(best.as_str(), low[0].as_str())],
                    "z_track_rms_m",
                    &num("z_track_rms_m"),
                ));
            }
        }
        "attitude-slopes" => {
            let with = ["group3-medium-att", "group4-high-att"];
            let without = ["group1-low", "group2-medium"];
            for (suffix, extra) in [("", false), ("-slow", true)] {
                if !with.iter().all(|c| cx.has(&format!("{c}{suffix}"))) {
                    continue;
                }
                for name in ["roll_iqr_rad", "pitch_iqr_rad"] {
                    let w: Vec<String> = with.iter().map(|c| format!("{c}{suffix}")).collect();
                    let o: Vec<String> = without.iter().map(|c| format!("{c}{suffix}")).collect();
                    let pr: Vec<(&str, &str)> = w
                        .iter()
                        .flat_map(|a| o.iter().map(move |b| (a.as_str(), b.as_str())))
                        .collect();
                    let f = cx.ordering(
                        &format!(
                            "§5.4.2, Fig. 5.6: \"a smaller variability of the Roll and Pitch angles compared to the cases without the Attitude Controller\" ({}; IQR, groups 3 and 4 each below groups 1 and 2){}",
                            if name.starts_with("roll") { "roll" } else { "pitch" },
                            if extra { ", on 0.05 Hz slopes" } else { ", on §4.3's 10 Hz blocks" }
                        ),
                        &pr,
                        if name.starts_with("roll") { "roll_iqr_rad" } else { "pitch_iqr_rad" },
                        &num(if name.starts_with("roll") { "roll_iqr_rad" } else { "pitch_iqr_rad" }),
                    );
                    out.push(if extra { f.extra() } else { f });
                }
            }
            // A trip is the safety layer stopping the controller, not the controller keeping
            // the robot up: standing means no fall and no trip.
            let stood = |m: &Metrics| Some(!flag_of(m, "fell")? && !flag_of(m, "tripped")?);
            out.push(cx.outcome(
                "§5.4.2: with the attitude controller the robot does not tumble on §4.3's scenario (groups 3 and 4: no fall and no safety trip)",
                &with,
                "stood",
                &stood,
            ));
            let fast: Vec<String> = with.iter().map(|c| format!("{c}-fast")).collect();
            if fast.iter().all(|c| cx.has(c)) {
                let fr: Vec<&str> = fast.iter().map(String::as_str).collect();
                out.push(cx.outcome(
                    "§5.4.2: \"additional simulations with higher frequencies on Eq. 4.1 … the Attitude controller remains effective in preventing the robot from tumbling\" (20 Hz, groups 3 and 4: no fall and no safety trip)",
                    &fr,
                    "stood",
                    &stood,
                ));
            }
        }
        "lab-course" => {
            out.push(cx.outcome(
                "§6.2, Fig. 6.5: \"the four legs remain always in contact with the ground, except for one spike on the rear right leg during the in-air phase of the jump following the brick section\" (low: no contact-loss event while the base is outside the jumps' stretch)",
                &["low"],
                "no loss outside the jumps",
                &|m| num("contact_losses_outside_jumps")(m).map(|v| v == 0.0),
            ));
            for (name, what) in [
                ("roll_iqr_rad", "roll"),
                ("roll_rate_iqr_rad_s", "roll rate"),
            ] {
                out.push(cx.ordering(
                    &format!("§6.2, Fig. 6.4: \"the compliant behaviour facilitated by the lower stiffness setting effectively reduces oscillations about the base, obtaining results consistent with the simulation\" ({what} IQR on the course: low < rigid)"),
                    &[("low", "rigid")],
                    name,
                    &num(name),
                ));
            }
            for (name, what) in [("roll_iqr_rad", "roll"), ("pitch_iqr_rad", "pitch")] {
                out.push(cx.ordering(
                    &format!("§6.3, Fig. 6.6: \"the rotations of the base during the experiment remain limited thanks to the control action\" ({what} IQR on the course at 0.5 m/s, low stiffness: with the attitude controller < without)"),
                    &[("low-att", "low")],
                    name,
                    &num(name),
                ));
            }
            out.push(cx.outcome(
                "§6.3: with Table 4.3 and the attitude controller (K_p 0.8, ζ 0.7) at a lower speed the robot crosses the course (reaches its end with no fall and no safety trip)",
                &["high-att"],
                "crossed",
                &|m| Some(flag_of(m, "crossed")? && !flag_of(m, "fell")? && !flag_of(m, "tripped")?),
            ));
        }
        _ => {}
    }
    out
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
            *stiffness as u8 + 1
        ),
        Controller::Impedance {
            stiffness,
            attitude: Some(g),
        } => format!(
            "impedance {} (Table 4.{}) + attitude K_p {} ζ {}",
            stiffness.as_str(),
            *stiffness as u8 + 1,
            g.kp,
            g.zeta
        ),
    }
}
