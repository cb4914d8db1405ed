//! From a run's recordings to its named metrics (units in the names), and from the metrics of
//! all runs to the thesis's qualitative findings with agree / disagree and the numbers.

use crate::experiment::{Controller, RunSpec};
use crate::metrics;
use crate::record::{DaemonSample, SimTrace};
use std::collections::BTreeMap;

/// Vertical contact force below which a wheel counts as off the ground, N (world z).
pub const CONTACT_THRESHOLD_N: f64 = 20.0;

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
    put(
        &mut m,
        "duration_s",
        sim.time_s.last().map(|l| l - rec.t_ctrl_s),
    );

    // Falls: ground-truth tilt beyond the limit.
    let fall = metrics::fall_index(&sim.roll, &sim.pitch, s.fall_limit_rad);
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
        put(&mut m, "pitch_range_rad", Some(b.max - b.min));
    }
    let tilt: Vec<f64> = roll.iter().zip(pitch).map(|(r, p)| r.hypot(*p)).collect();
    put(&mut m, "tilt_p95_rad", metrics::quantile(&tilt, 0.95));

    // Contacts.
    let mut losses = 0usize;
    let mut loss_time = 0.0;
    let mut peak_fz = 0.0f64;
    for leg in 0..4 {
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
    if (exp == "rough-terrain" || exp == "demo")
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
            m.insert(
                "diverged".into(),
                Metric::Bool(r.diverged || fall.is_some()),
            );
        }
    }
    m
}

/// One of the thesis's qualitative findings, checked against this run's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// The thesis's claim (with its section).
    pub claim: String,
    /// Whether this run's numbers agree.
    pub agrees: bool,
    /// The numbers the verdict rests on.
    pub evidence: String,
}

fn get(runs: &[(String, Metrics)], config: &str, name: &str) -> Option<f64> {
    runs.iter()
        .find(|(c, _)| c == config)
        .and_then(|(_, m)| m.get(name))
        .map(Metric::as_f64)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.4}")).unwrap_or_else(|| "n/a".into())
}

fn evidence(runs: &[(String, Metrics)], configs: &[&str], name: &str) -> String {
    configs
        .iter()
        .map(|c| format!("{c} {name}={}", fmt_opt(get(runs, c, name))))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `a < b` when both are known; unknown compares as "does not hold".
fn lt(a: Option<f64>, b: Option<f64>) -> bool {
    matches!((a, b), (Some(a), Some(b)) if a < b)
}

/// A claim that `name` strictly decreases (or increases with `increasing`) along `configs`.
fn monotone(
    runs: &[(String, Metrics)],
    configs: &[&str],
    name: &str,
    increasing: bool,
    claim: &str,
) -> Finding {
    let vals: Vec<Option<f64>> = configs.iter().map(|c| get(runs, c, name)).collect();
    let agrees = vals.windows(2).all(|w| {
        if increasing {
            lt(w[0], w[1])
        } else {
            lt(w[1], w[0])
        }
    });
    Finding {
        claim: claim.into(),
        agrees,
        evidence: evidence(runs, configs, name),
    }
}

/// A claim that config `best` has the smallest `name` of `configs`.
fn smallest(
    runs: &[(String, Metrics)],
    configs: &[&str],
    best: &str,
    name: &str,
    claim: &str,
) -> Finding {
    let b = get(runs, best, name);
    let agrees = b.is_some()
        && configs
            .iter()
            .filter(|c| **c != best)
            .all(|c| get(runs, c, name).is_none_or(|v| b.is_some_and(|b| b <= v)));
    Finding {
        claim: claim.into(),
        agrees,
        evidence: evidence(runs, configs, name),
    }
}

fn flag(runs: &[(String, Metrics)], config: &str, name: &str) -> Option<bool> {
    runs.iter()
        .find(|(c, _)| c == config)
        .and_then(|(_, m)| m.get(name))
        .map(|v| v.as_f64() != 0.0)
}

/// The thesis's findings for experiment `exp`, checked on the metrics of its runs
/// (`(config, metrics)` in run order).
pub fn findings(exp: &str, runs: &[(String, Metrics)]) -> Vec<Finding> {
    let mut out = raw_findings(exp, runs);
    for f in &mut out {
        let values: Vec<&str> = f.evidence.split('=').skip(1).collect();
        if !values.is_empty()
            && values
                .iter()
                .all(|v| v.starts_with("n/a") || v.starts_with("None"))
        {
            f.agrees = false;
            f.evidence = format!(
                "NOT MEASURED (no data for this claim in this run): {}",
                f.evidence
            );
        }
    }
    out
}

fn raw_findings(exp: &str, runs: &[(String, Metrics)]) -> Vec<Finding> {
    let mut out = Vec::new();
    match exp {
        "step-lifted" => {
            out.push(monotone(
                runs,
                &["low", "medium", "high"],
                "settling_time_s",
                false,
                "§4.1/Fig. 4.1b: in the air, a higher Z stiffness gives a quicker settling time",
            ));
            out.push(monotone(
                runs,
                &["low", "medium", "high"],
                "rise_time_s",
                false,
                "§4.1/A.2: a higher Z stiffness gives a quicker rise",
            ));
            let o: Vec<Option<f64>> = ["low", "medium", "high"]
                .iter()
                .map(|c| get(runs, c, "overshoot_pct"))
                .collect();
            out.push(Finding {
                claim: "§4.1: the non-critical damping (ζ 0.7) causes some oscillation (overshoot > 0) before steady state".into(),
                agrees: o.iter().all(|v| v.is_some_and(|v| v > 0.0)),
                evidence: evidence(runs, &["low", "medium", "high"], "overshoot_pct"),
            });
        }
        "step-ground" => {
            out.push(monotone(
                runs,
                &["low", "medium", "high"],
                "steady_error_m",
                false,
                "§4.1/Fig. 4.2b: on the ground the steady-state error grows as the stiffness decreases (eq. 3.6)",
            ));
            // "The observed oscillations … Still, these tests demonstrate the stability of the
            // complete system": stable = the oscillation decays and the robot stays up; the 2 %
            // settling time is reported beside it.
            let stable = ["low", "medium", "high"].iter().all(|c| {
                flag(runs, c, "fell") == Some(false)
                    && get(runs, c, "oscillation_decay_ratio").is_some_and(|r| r < 1.0)
            });
            out.push(Finding {
                claim: "§4.1/Fig. 4.2b: the complete system is stable on the ground (the oscillation after the step decays, no fall)".into(),
                agrees: stable,
                evidence: format!(
                    "{}; {}",
                    evidence(runs, &["low", "medium", "high"], "oscillation_decay_ratio"),
                    evidence(runs, &["low", "medium", "high"], "settling_time_s")
                ),
            });
            let osc = ["low", "medium", "high"]
                .iter()
                .all(|c| get(runs, c, "overshoot_pct").is_some_and(|o| o > 0.0));
            out.push(Finding {
                claim: "§4.1/Fig. 4.2b: on the ground the base's inertia, which the per-leg controller neglects, makes the responses oscillate (overshoot > 0)".into(),
                agrees: osc,
                evidence: evidence(runs, &["low", "medium", "high"], "overshoot_pct"),
            });
        }
        "rough-terrain" | "demo" => {
            let all: Vec<&str> = runs.iter().map(|(c, _)| c.as_str()).collect();
            out.push(smallest(
                runs,
                &all,
                "low",
                "roll_rate_iqr_rad_s",
                "§4.2/Fig. 4.5b: the lowest Z stiffness gives the narrowest roll-rate spread",
            ));
            out.push(smallest(
                runs,
                &all,
                "low",
                "roll_iqr_rad",
                "§4.2/Fig. 4.5a: the lowest Z stiffness gives the narrowest roll spread",
            ));
            out.push(smallest(
                runs,
                &all,
                "low",
                "contact_losses_per_s",
                "§4.2/Fig. 4.4: the lowest Z stiffness loses contact least often (fewest contact-loss events per second on the field)",
            ));
            let ctrl: Vec<&str> = all.iter().copied().filter(|c| *c != "rigid").collect();
            let r = get(runs, "rigid", "contact_losses_per_s");
            out.push(Finding {
                claim:
                    "§4.2: every impedance setting loses contact less often (per second on the field) than the rigid baseline"
                        .into(),
                agrees: !ctrl.is_empty()
                    && ctrl.iter().all(|c| lt(get(runs, c, "contact_losses_per_s"), r)),
                evidence: evidence(runs, &all, "contact_losses_per_s"),
            });
            if all.contains(&"high") {
                let d = match (
                    get(runs, "high", "roll_range_rad"),
                    get(runs, "rigid", "roll_range_rad"),
                ) {
                    (Some(a), Some(b)) => Some((a - b).abs()),
                    _ => None,
                };
                out.push(Finding {
                    claim: "§4.2: with high stiffness the roll spread stays close to the rigid baseline (range within 0.03 rad)".into(),
                    agrees: d.is_some_and(|d| d <= 0.03),
                    evidence: format!("{}, |difference|={}", evidence(runs, &["high", "rigid"], "roll_range_rad"), fmt_opt(d)),
                });
            }
        }
        "moving-blocks" => {
            let fell = |c: &str| flag(runs, c, "fell");
            out.push(Finding {
                claim: "§4.3: without the controller (rigid) the robot falls at the thesis's amplitude and frequency (10 Hz)".into(),
                agrees: fell("rigid-10hz") == Some(true),
                evidence: format!(
                    "rigid-10hz fell={:?}, time_to_fall_s={}, left_blocks_at_s={}",
                    fell("rigid-10hz"),
                    fmt_opt(get(runs, "rigid-10hz", "time_to_fall_s")),
                    fmt_opt(get(runs, "rigid-10hz", "left_blocks_at_s"))
                ),
            });
            let slow: Vec<String> = ["1hz", "0.25hz"]
                .iter()
                .flat_map(|tag| {
                    ["low", "medium", "high"]
                        .iter()
                        .map(move |c| format!("{c}-{tag}"))
                })
                .filter(|c| runs.iter().any(|(r, _)| r == c))
                .collect();
            if !slow.is_empty() {
                out.push(Finding {
                    claim: "§4.3: at other settings of eq. 4.1 (lower frequencies) the impedance controller adapts at first but the robot eventually falls as the disturbance persists".into(),
                    agrees: slow.iter().all(|c| fell(c) == Some(true)),
                    evidence: slow
                        .iter()
                        .map(|c| format!("{c} fell={:?} time_to_fall_s={}", fell(c), fmt_opt(get(runs, c, "time_to_fall_s"))))
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            for tag in ["10hz", "1hz", "0.25hz"] {
                let cs: Vec<String> = ["rigid", "low", "medium", "high"]
                    .iter()
                    .map(|c| format!("{c}-{tag}"))
                    .collect();
                let csr: Vec<&str> = cs.iter().map(String::as_str).collect();
                // "Better adaptability": low falls no sooner than the others and tilts least.
                let survive = |c: &str| {
                    if fell(c) == Some(true) {
                        get(runs, c, "time_to_fall_s").unwrap_or(0.0)
                    } else {
                        f64::INFINITY
                    }
                };
                let low = survive(csr[1]);
                let agrees = csr.iter().all(|c| survive(c) <= low)
                    && smallest(runs, &csr, csr[1], "tilt_p95_rad", "").agrees;
                out.push(Finding {
                    claim: format!("§4.3 ({tag}): low stiffness adapts best: it falls no sooner than any other setting and tilts least"),
                    agrees,
                    evidence: format!(
                        "{}; {}; {}",
                        evidence(runs, &csr, "time_to_fall_s"),
                        evidence(runs, &csr, "tilt_p95_rad"),
                        evidence(runs, &csr, "left_blocks_at_s")
                    ),
                });
            }
        }
        "attitude-step" => {
            for axis in ["roll", "pitch"] {
                let low = [format!("low-zeta0.7-{axis}"), format!("low-zeta1.0-{axis}")];
                let d: Vec<Option<bool>> = low.iter().map(|c| flag(runs, c, "diverged")).collect();
                out.push(Finding {
                    claim: format!("§5.4.1/Fig. 5.4: with low stiffness the attitude controller diverges ({axis} step)"),
                    agrees: d.contains(&Some(true)),
                    evidence: format!("{} diverged={:?}, {} diverged={:?}", low[0], d[0], low[1], d[1]),
                });
                let best = format!("high-zeta0.7-{axis}");
                let cs: Vec<String> = runs
                    .iter()
                    .map(|(c, _)| c.clone())
                    .filter(|c| c.ends_with(&format!("-{axis}")))
                    .collect();
                let csr: Vec<&str> = cs.iter().map(String::as_str).collect();
                let settled = flag(runs, &best, "settled") == Some(true)
                    && flag(runs, &best, "diverged") == Some(false);
                // "Settling into a steady state", "fewer oscillations and a cleaner response":
                // the configuration that reaches its steady state (5 % band) first. Not the
                // smallest overshoot: ζ 1.0 always overshoots less than ζ 0.7, and the thesis
                // still calls ζ 0.7 the more stable choice.
                let soonest = csr.iter().all(|c| {
                    *c == best
                        || get(runs, c, "settling_time_s").is_none_or(|v| {
                            get(runs, &best, "settling_time_s").is_some_and(|b| b <= v)
                        })
                });
                out.push(Finding {
                    claim: format!(
                        "§5.4.1: high stiffness with ζ 0.7 gives the most stable {axis} response (reaches its steady state first of all settings)"
                    ),
                    agrees: settled && soonest,
                    evidence: format!(
                        "{}; {}",
                        evidence(runs, &csr, "settling_time_s"),
                        evidence(runs, &csr, "overshoot_pct")
                    ),
                });
                let high = format!("high-zeta0.7-{axis}");
                out.push(Finding {
                    claim: format!("§5.4.1/Fig. 5.5: low stiffness tracks the leg z reference worse than high stiffness ({axis})"),
                    agrees: lt(get(runs, &high, "z_track_rms_m"), get(runs, &low[0], "z_track_rms_m")),
                    evidence: evidence(runs, &[high.as_str(), low[0].as_str()], "z_track_rms_m"),
                });
            }
        }
        "attitude-slopes" => {
            for name in ["roll_iqr_rad", "pitch_iqr_rad"] {
                let with = ["group3-medium-att", "group4-high-att"];
                let without = ["group1-low", "group2-medium"];
                let agrees = with.iter().all(|w| {
                    without
                        .iter()
                        .all(|o| lt(get(runs, w, name), get(runs, o, name)))
                });
                out.push(Finding {
                    claim: format!(
                        "§5.4.2/Fig. 5.6: with the attitude controller (groups 3, 4) the {} spread is smaller than without (groups 1, 2)",
                        if name.starts_with("roll") { "roll" } else { "pitch" }
                    ),
                    agrees,
                    evidence: evidence(runs, &["group1-low", "group2-medium", "group3-medium-att", "group4-high-att"], name),
                });
            }
            let f: Vec<String> = ["group3-medium-att", "group4-high-att"]
                .iter()
                .map(|c| format!("{c} fell={:?}", flag(runs, c, "fell")))
                .collect();
            let fast = ["group3-medium-att-fast", "group4-high-att-fast"];
            if fast.iter().all(|c| runs.iter().any(|(r, _)| r == c)) {
                out.push(Finding {
                    claim: "§5.4.2: at higher frequencies of eq. 4.1 (0.2 Hz) the attitude controller still keeps the robot from tumbling".into(),
                    agrees: fast.iter().all(|c| flag(runs, c, "fell") == Some(false)),
                    evidence: fast
                        .iter()
                        .map(|c| format!("{c} fell={:?} tilt_p95_rad={}", flag(runs, c, "fell"), fmt_opt(get(runs, c, "tilt_p95_rad"))))
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            out.push(Finding {
                claim: "§5.4.2: with the attitude controller the robot does not tumble".into(),
                agrees: ["group3-medium-att", "group4-high-att"]
                    .iter()
                    .all(|c| flag(runs, c, "fell") == Some(false)),
                evidence: f.join(", "),
            });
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
