//! Report writing and findings on synthetic recordings (no processes).

use chiron_experiment::analysis::{self, Group, RunRecord};
use chiron_experiment::experiment;
use chiron_experiment::record::{DaemonSample, SimTrace};
use chiron_experiment::report;
use chiron_experiment::runner::TripEvent;
use chiron_experiment::stats::Verdict;
use std::path::PathBuf;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("chiron-exp-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Writes the report of `recs` into a fresh temporary folder named after `tag`; returns the
/// folder and the report.
fn write_report_in(
    tag: &str,
    exp: &experiment::Experiment,
    seeds: &[u64],
    recs: &[RunRecord],
    error: Option<&str>,
) -> (PathBuf, report::Report) {
    let dir = temp_dir(tag);
    report::prepare_out_dir(&dir).unwrap();
    let r = report::write_report(&dir, exp, seeds, recs, error).unwrap();
    (dir, r)
}

/// The `summary.json` a report wrote into `dir`.
fn summary_json(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// A synthetic rough-terrain run: roll amplitude `amp` rad, `drops` contact losses on leg 1,
/// driving at 1 m/s from t = 1 s.
fn record(spec: &experiment::RunSpec, amp: f64, drops: usize) -> RunRecord {
    let n = 5000;
    // The run's window covers every synthetic sample (controller from 0.5 s).
    let mut spec = spec.clone();
    spec.duration_s = n as f64 * 0.002 - 0.5;
    let mut sim = SimTrace::default();
    let mut daemon = Vec::new();
    for i in 0..n {
        let t = i as f64 * 0.002;
        sim.time_s.push(t);
        sim.base_x.push(1.0 + 0.11 * t); // over the field (x ≥ 1 m) from the start
        sim.base_y.push(0.0);
        sim.base_z.push(0.8);
        sim.roll.push(amp * (3.0 * t).sin());
        sim.pitch.push(0.5 * amp * (2.0 * t).cos());
        sim.roll_rate.push(3.0 * amp * (3.0 * t).cos());
        sim.pitch_rate.push(-amp * (2.0 * t).sin());
        for leg in 0..4 {
            // Leg 1 loses contact for 20 ms at `drops` evenly spaced times after t = 1 s.
            let off = leg == 0 && (0..drops).any(|j| (1000 + j * 500..1010 + j * 500).contains(&i));
            // A 4 ms dip on every leg (chatter, shorter than MIN_CONTACT_LOSS_S): never counted.
            let off = off || (300..302).contains(&i);
            sim.fz[leg].push(if off {
                0.0
            } else {
                600.0 + 50.0 * (7.0 * t).sin()
            });
        }
        daemon.push(DaemonSample {
            time_s: t,
            compute_us: 20.0 + (i % 10) as f64,
            wake_us: 30.0,
            ..Default::default()
        });
    }
    complete_run(&spec, 7, sim, daemon)
}

/// A complete run of `spec` on `seed` with these recordings, the controller started at 0.5 s,
/// no telemetry lost, no late request, no trip.
fn complete_run(
    spec: &experiment::RunSpec,
    seed: u64,
    sim: SimTrace,
    daemon: Vec<DaemonSample>,
) -> RunRecord {
    RunRecord {
        spec: spec.clone(),
        seed,
        t_ctrl_s: 0.5,
        sim,
        daemon,
        telemetry_lost: 0,
        late_requests: 0,
        trips: Vec::new(),
        complete: true,
    }
}

/// Roll amplitude (rad) and contact losses of the synthetic run of each rough-terrain
/// configuration, in run order (rigid, low, medium, high): low has the narrowest spread and no
/// losses.
const ROUGH_AMPS_DROPS: [(f64, usize); 4] = [(0.10, 6), (0.02, 0), (0.05, 2), (0.095, 4)];

/// One synthetic run per configuration of `exp` (rough-terrain), made by `make` from the run,
/// its [`ROUGH_AMPS_DROPS`] amplitude and its contact losses.
fn rough_runs(
    exp: &experiment::Experiment,
    make: impl Fn(&experiment::RunSpec, f64, usize) -> RunRecord,
) -> Vec<RunRecord> {
    exp.runs
        .iter()
        .zip(ROUGH_AMPS_DROPS)
        .map(|(s, (a, d))| make(s, a, d))
        .collect()
}

/// `record` on seed `seed`, the roll amplitude scaled by a seed-dependent factor (0.9..1.1)
/// so the seeds differ.
fn record_seed(spec: &experiment::RunSpec, amp: f64, drops: usize, seed: u64) -> RunRecord {
    let k = 0.9 + 0.2 * ((seed * 7919) % 101) as f64 / 100.0;
    let mut r = record(spec, amp * k, drops);
    r.seed = seed;
    r
}

#[test]
fn rough_terrain_report_files_shape_and_findings() {
    let exp = experiment::by_name("rough-terrain", true).unwrap();
    let seeds: Vec<u64> = (1..=8).collect();
    let recs: Vec<RunRecord> = seeds
        .iter()
        .flat_map(|&seed| rough_runs(&exp, |s, a, d| record_seed(s, a, d, seed)))
        .collect();
    let (dir, r) = write_report_in("rough", &exp, &seeds, &recs, None);
    assert!(r.complete, "{:?}", r.error);
    for f in [
        "summary.json",
        "summary.md",
        "metrics.csv",
        "roll_box.svg",
        "roll_box.png",
        "roll_rate_box.svg",
        "fz_rigid.png",
        "seeds_roll_iqr_rad.svg",
        "seeds_contact_losses_per_s.png",
    ] {
        assert!(
            dir.join(f).is_file(),
            "{f} missing; plot errors: {:?}",
            r.plot_errors
        );
    }
    let json = summary_json(&dir);
    assert_eq!(json["experiment"], "rough-terrain");
    assert_eq!(json["seed"], 1);
    assert_eq!(json["seeds"].as_array().unwrap().len(), 8);
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    assert_eq!(runs[1]["config"], "low");
    assert_eq!(runs[1]["n"], 8);
    assert_eq!(runs[1]["per_seed"].as_array().unwrap().len(), 8);
    // IQR of a sine of amplitude A sampled evenly over whole periods ≈ 2 A sin(π/4) = 1.414 A;
    // the seeds scale A by 0.9..1.1, so the median and its interval lie in that range.
    let st = &runs[1]["stats"]["roll_iqr_rad"];
    assert_eq!(st["n"], 8);
    let (med, lo, hi) = (
        st["median"].as_f64().unwrap(),
        st["ci95"][0].as_f64().unwrap(),
        st["ci95"][1].as_f64().unwrap(),
    );
    let base = 0.02 * std::f64::consts::SQRT_2;
    assert!(lo <= med && med <= hi, "{st}");
    assert!(
        lo >= 0.89 * base && hi <= 1.11 * base,
        "{st} outside {base} x 0.9..1.1"
    );
    assert_eq!(runs[1]["metrics"]["roll_iqr_rad"].as_f64(), Some(med));
    assert_eq!(
        runs[0]["stats"]["contact_losses"]["median"].as_f64(),
        Some(6.0)
    );
    // Flags: a rate with its Wilson interval.
    let fell = &runs[0]["stats"]["fell"];
    assert_eq!((fell["n"].as_u64(), fell["k"].as_u64()), (Some(8), Some(0)));
    assert!(
        (fell["ci95"][1].as_f64().unwrap() - 0.3244).abs() < 1e-3,
        "{fell}"
    );
    // 6 losses over the window on the field: t = 0.5 s (controller) to 9.09 s (x = 2.0 m).
    let per_s = runs[0]["metrics"]["contact_losses_per_s"].as_f64().unwrap();
    assert!((per_s - 6.0 / 8.59).abs() < 0.01, "{per_s}");
    let ct = runs[0]["metrics"]["cross_time_s"].as_f64().unwrap();
    assert!((ct - 8.0909).abs() < 0.01, "{ct}");
    let findings = json["findings"].as_array().unwrap();
    assert!(findings.len() >= 6);
    for f in findings {
        assert!(f["claim"].is_string() && f["agrees"].is_boolean() && f["evidence"].is_string());
        assert!(f["test"].is_string());
        assert_eq!(f["agrees"], f["verdict"] == "agrees");
    }
    let verdict = |needle: &str| {
        findings
            .iter()
            .find(|f| f["claim"].as_str().unwrap().contains(needle))
            .unwrap_or_else(|| panic!("no finding '{needle}'"))["verdict"]
            .as_str()
            .unwrap()
            .to_string()
    };
    // Low has the narrowest spread on every seed and no losses: 8 of 8 pairs, sign test
    // p = 0.008.
    assert_eq!(verdict("roll-rate spread"), "agrees");
    assert_eq!(verdict("maintaining continuous contact"), "agrees");
    assert_eq!(verdict("reduced instances of contact loss"), "agrees");
    // Every configuration has the same contact forces here: the impact claim cannot agree.
    assert_eq!(verdict("amplifies impact forces"), "not distinguishable");
    // The synthetic roll is a sine centred on zero in every run: |median| is equal noise.
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(md.contains("| roll_iqr_rad |") && md.contains("Status: **complete**"));
    assert!(md.contains("Seeds 1-8 (N = 8)") && md.contains("## Safety trips and falls"));
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4 * 8);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_terrain_cannot_give_confidence() {
    // One seed of the random field: every comparison is "not distinguishable", however clear.
    let exp = experiment::by_name("rough-terrain", true).unwrap();
    let recs = rough_runs(&exp, record);
    let (dir, r) = write_report_in("one-seed", &exp, &[7], &recs, None);
    for f in r.findings.iter().filter(|f| f.comparative) {
        assert_eq!(f.verdict, Verdict::NotDistinguishable, "{f:?}");
    }
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(md.contains("Seed 7 (one terrain"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn disagreement_is_reported() {
    // The rigid baseline has the narrowest spread on every seed: the thesis's claim disagrees.
    let exp = experiment::by_name("demo", true).unwrap();
    let groups: Vec<Group> = exp
        .runs
        .iter()
        .zip([0.01, 0.08])
        .map(|(s, a)| Group {
            config: s.config.clone(),
            runs: (1..=10)
                .map(|seed| {
                    (
                        seed,
                        analysis::run_metrics("demo", &record_seed(s, a, 0, seed)),
                    )
                })
                .collect(),
        })
        .collect();
    let f = analysis::findings("demo", &groups);
    let rate = f
        .iter()
        .find(|f| f.claim.contains("roll-rate spread"))
        .unwrap();
    assert_eq!(rate.verdict, Verdict::Disagrees, "{rate:?}");
    assert!(!rate.agrees);
    assert!(
        rate.test.contains("sign test on 10 paired seeds"),
        "{}",
        rate.test
    );
    let evidence = rate.evidence.to_string();
    assert!(
        evidence.contains("rigid roll_rate_iqr_rad_s median") && evidence.contains("(n 10)"),
        "{evidence}"
    );
}

#[test]
fn partial_report_is_marked_incomplete() {
    let exp = experiment::by_name("rough-terrain", true).unwrap();
    let mut first = record(&exp.runs[0], 0.05, 1);
    first.complete = false;
    let (dir, r) = write_report_in(
        "partial",
        &exp,
        &[1],
        &[first],
        Some("chirond died mid-run (signal 9)"),
    );
    assert!(!r.complete);
    let json = summary_json(&dir);
    assert_eq!(json["complete"], false);
    assert!(json["error"].as_str().unwrap().contains("chirond died"));
    assert_eq!(json["runs"].as_array().unwrap().len(), 1);
    assert_eq!(json["runs"][0]["metrics"]["complete"], false);
    assert!(
        std::fs::read_to_string(dir.join("summary.md"))
            .unwrap()
            .contains("INCOMPLETE")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn step_metrics_from_daemon_telemetry() {
    let exp = experiment::by_name("step-ground", true).unwrap();
    let spec = &exp.runs[0];
    let step_at = 0.5 + spec.step.unwrap().at_s; // controller at 0.5 s, step 0.5 s later
    let mut daemon = Vec::new();
    let mut sim = SimTrace::default();
    for i in 0..3000 {
        let t = i as f64 * 0.002;
        // First-order response with τ = 0.2 s to 90 % of the 0.1 m step: 1 cm steady error.
        let z = -0.6
            + if t < step_at {
                0.0
            } else {
                0.09 * (1.0 - (-(t - step_at) / 0.2).exp())
            };
        let mut s = DaemonSample {
            time_s: t,
            compute_us: 15.0,
            ..Default::default()
        };
        s.z_actual[0] = z;
        s.z_reference[0] = if t < step_at { -0.6 } else { -0.5 };
        daemon.push(s);
        sim.time_s.push(t);
        for v in [
            &mut sim.base_x,
            &mut sim.base_y,
            &mut sim.base_z,
            &mut sim.roll,
            &mut sim.pitch,
            &mut sim.roll_rate,
            &mut sim.pitch_rate,
        ] {
            v.push(0.0);
        }
        for l in 0..4 {
            sim.fz[l].push(500.0);
        }
    }
    let rec = complete_run(spec, 1, sim, daemon);
    let m = analysis::run_metrics("step-ground", &rec);
    let g = |k: &str| m.get(k).map(|v| v.as_f64());
    assert!((g("steady_error_m").unwrap() - 0.01).abs() < 1e-4, "{m:?}");
    // Against the final value (0.09 m of the 0.1 m step): 10–90 % in τ ln 9 = 0.439 s,
    // 2 % settling τ ln 50 = 0.782 s after the step, no overshoot.
    assert!(
        (g("rise_time_s").unwrap() - 0.2 * 9f64.ln()).abs() < 4e-3,
        "{m:?}"
    );
    assert!(
        (g("settling_time_s").unwrap() - 0.2 * 50f64.ln()).abs() < 1e-2,
        "{m:?}"
    );
    assert_eq!(m.get("settled").map(|v| v.as_f64()), Some(1.0));
    assert!(g("overshoot_pct").unwrap() < 0.05, "{m:?}");
    // A first-order approach: almost all of the motion is in the first third after the step.
    assert!(g("oscillation_decay_ratio").unwrap() < 0.01, "{m:?}");
}

fn repo() -> std::path::PathBuf {
    chiron_experiment::runner::find_repo_root(std::path::Path::new(env!("CARGO_MANIFEST_DIR")))
        .unwrap()
}

#[test]
fn the_block_size_and_start_the_experiments_assume_are_the_scenarios_ones() {
    let repo = repo();
    let dir = repo.join("config/experiments/scenarios");
    let mut seen = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if !analysis::is_block_scenario(&name) {
            continue;
        }
        let v: serde_yaml::Value =
            serde_yaml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let hs = &v["terrain"]["half_size"];
        for k in 0..2 {
            assert_eq!(
                hs[k].as_f64(),
                Some(analysis::BLOCK_HALF_SIZE_M),
                "{}",
                path.display()
            );
        }
        // The blocks start to move when the experiment starts the controller.
        assert_eq!(
            v["terrain"]["start"].as_f64(),
            Some(experiment::BLOCKS_SETTLE_S),
            "{}",
            path.display()
        );
        seen += 1;
    }
    assert_eq!(
        seen, 6,
        "blocks_10hz, blocks_1hz, blocks_0_25hz, blocks_20hz, slopes, slopes_fast"
    );
}

#[test]
fn leaving_the_moving_blocks_is_measured_and_ends_the_distributions() {
    let exp = experiment::by_name("moving-blocks", true).unwrap();
    // The synthetic base drives +x at 0.11 m/s from where it was put down: half a block
    // (0.2 m) away at 1.818 s, 1.318 s after the controller started at 0.5 s.
    let rec = record(&exp.runs[0], 0.05, 0);
    let m = analysis::run_metrics("moving-blocks", &rec);
    let g = |k: &str| m.get(k).map(|v| v.as_f64());
    assert_eq!(g("left_blocks"), Some(1.0));
    let at = g("left_blocks_at_s").unwrap();
    assert!((at - (0.2 / 0.11 - 0.5)).abs() < 0.003, "{at}");
    // The tilt distribution covers only the time on the blocks: the synthetic roll is
    // 0.05 sin(3t), whose p95 over 0.5..1.82 s is below its p95 over the whole run.
    let mut flat = rec.clone();
    flat.spec.scenario = "flat".into();
    let whole = analysis::run_metrics("moving-blocks", &flat);
    assert!(g("samples") == whole["samples"].as_f64().into());
    assert!(g("tilt_p95_rad").unwrap() != whole["tilt_p95_rad"].as_f64());
    // Not a block scenario: no such metric.
    assert!(!whole.contains_key("left_blocks"));
}

#[test]
fn the_field_width_the_analysis_assumes_is_the_rough_scenarios_one() {
    let repo = repo();
    let path = repo.join("config/scenarios/rough.yaml");
    let v: serde_yaml::Value =
        serde_yaml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        v["terrain"]["area"][1].as_f64().map(|w| w / 2.0),
        Some(analysis::FIELD_HALF_WIDTH_M)
    );
}

#[test]
fn a_robot_that_veers_out_of_the_field_has_not_crossed_it() {
    let exp = experiment::by_name("rough-terrain", true).unwrap();
    let spec = &exp.runs[1];
    let mut rec = record(spec, 0.02, 0);
    // Over the goal x half-way through either way; in the second case 2.7 m sideways by then.
    let n = rec.sim.len();
    for (i, x) in rec.sim.base_x.iter_mut().enumerate() {
        *x = 0.0 + 4.0 * i as f64 / n as f64;
    }
    let m = analysis::run_metrics("rough-terrain", &rec);
    assert_eq!(m["crossed"].as_f64(), 1.0, "{m:?}");
    assert_eq!(m["left_field"].as_f64(), 0.0);
    for (i, y) in rec.sim.base_y.iter_mut().enumerate() {
        *y = 6.0 * i as f64 / n as f64;
    }
    let m = analysis::run_metrics("rough-terrain", &rec);
    assert_eq!(m["left_field"].as_f64(), 1.0, "{m:?}");
    assert_eq!(m["crossed"].as_f64(), 0.0, "{m:?}");
    assert!(!m.contains_key("cross_time_s"));
    assert!(m["max_lateral_offset_m"].as_f64() > 2.0);
}

#[test]
fn the_analysis_ends_at_the_first_trip_and_a_trip_is_recorded() {
    let exp = experiment::by_name("rough-terrain", true).unwrap();
    let mut rec = record(&exp.runs[1], 0.02, 0);
    // A trip before the controller started does not count; the one at 4.0 s does.
    rec.trips = vec![
        TripEvent {
            time_s: 0.2,
            cause: "controller_error".into(),
            hold_entries: 1,
        },
        TripEvent {
            time_s: 4.0,
            cause: "attitude_trip".into(),
            hold_entries: 2,
        },
    ];
    let m = analysis::run_metrics("rough-terrain", &rec);
    let g = |k: &str| m.get(k).map(|v| v.as_f64());
    assert_eq!(g("tripped"), Some(1.0));
    assert_eq!(g("trips"), Some(1.0));
    assert_eq!(g("attitude_trip"), Some(1.0));
    assert!((g("trip_at_s").unwrap() - 3.5).abs() < 1e-9);
    // The robot stays up after the trip.
    assert_eq!(g("fell_after_trip"), Some(0.0));
    // The window (controller start 0.5 s to the trip at 4.0 s) is what the metrics describe.
    let d = g("duration_s").unwrap();
    assert!((d - 3.5).abs() < 0.01, "{d}");
    let none = analysis::run_metrics("rough-terrain", &record(&exp.runs[1], 0.02, 0));
    assert_eq!(none["tripped"].as_f64(), 0.0);
    assert!(none["duration_s"].as_f64() > 9.0);
}

#[test]
fn a_fall_is_a_tilt_beyond_the_attitude_limit_or_the_base_on_the_floor() {
    assert!((experiment::FALL_LIMIT_RAD - 20f64.to_radians()).abs() < 1e-12);
    let exp = experiment::by_name("rough-terrain", true).unwrap();
    // 0.36 rad (20.6°) of roll at t = 3 s: a fall, though far below the old 0.6 rad.
    let mut rec = record(&exp.runs[1], 0.02, 0);
    let i = rec.sim.time_s.iter().position(|&t| t >= 3.0).unwrap();
    rec.sim.roll[i] = 0.36;
    let m = analysis::run_metrics("rough-terrain", &rec);
    assert_eq!(m["fell"].as_f64(), 1.0);
    assert!((m["time_to_fall_s"].as_f64() - 2.5).abs() < 0.003);
    assert_eq!(m["base_ground_contact"].as_f64(), 0.0);
    // Level but the base down on the floor at t = 2 s (pelvis bottom 0.05 m below its origin).
    let mut rec = record(&exp.runs[1], 0.0, 0);
    let i = rec.sim.time_s.iter().position(|&t| t >= 2.0).unwrap();
    for z in &mut rec.sim.base_z[i..] {
        *z = 0.055;
    }
    let m = analysis::run_metrics("rough-terrain", &rec);
    assert_eq!(m["base_ground_contact"].as_f64(), 1.0);
    assert_eq!(m["fell"].as_f64(), 1.0);
    assert!((m["time_to_fall_s"].as_f64() - 1.5).abs() < 0.003);
    // 0.065 m: 0.015 m clear, no contact.
    let mut rec = record(&exp.runs[1], 0.0, 0);
    for z in &mut rec.sim.base_z {
        *z = 0.065;
    }
    let m = analysis::run_metrics("rough-terrain", &rec);
    assert_eq!(m["fell"].as_f64(), 0.0);
}

#[test]
fn the_lab_course_jumps_the_analysis_assumes_are_the_simulators() {
    // The scenario file names the course; the drop positions are the simulator's constants,
    // written in its source: read them there.
    let src = std::fs::read_to_string(repo().join("sim-hal/src/scenario.rs")).unwrap();
    let line = src
        .lines()
        .find(|l| l.contains("pub const LAB_JUMPS_X_M"))
        .expect("LAB_JUMPS_X_M in sim-hal");
    let want = format!(
        "[{:?}, {:?}]",
        analysis::LAB_JUMPS_X_M[0],
        analysis::LAB_JUMPS_X_M[1]
    );
    assert!(line.contains(&want), "{line} vs {want}");
    let v: serde_yaml::Value = serde_yaml::from_str(
        &std::fs::read_to_string(repo().join("config/scenarios/lab_course.yaml")).unwrap(),
    )
    .unwrap();
    assert_eq!(v["terrain"]["kind"], "lab_course");
}
