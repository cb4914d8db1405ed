//! System tests: each experiment, shortened (`--short`), against the real `chirond` and
//! `chiron-sim-hal` processes. They need those binaries and the plugins and scenarios the
//! experiments use; when a piece is missing the test FAILS and names it (it never skips).
//!
//! Binaries are found like the runner finds them: `CHIROND` / `CHIRON_SIM_HAL`, beside this
//! test's target folder, the repository's `target/{release,debug}`, or `PATH`.

use chiron_experiment::experiment;
use chiron_experiment::runner::{self, Setup};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

/// One experiment at a time: the machine has two cores.
static SERIAL: Mutex<()> = Mutex::new(());

fn repo() -> PathBuf {
    runner::find_repo_root(Path::new(env!("CARGO_MANIFEST_DIR")))
        .expect("repository root above the crate")
}

/// What is missing for experiment `name` to run end to end (empty: nothing).
fn missing_pieces(name: &str) -> Vec<String> {
    let repo = repo();
    let mut missing = Vec::new();
    let chirond = runner::find_binary("chirond", "CHIROND", &repo)
        .map_err(|e| missing.push(e.to_string()))
        .ok();
    let sim_hal = runner::find_binary("chiron-sim-hal", "CHIRON_SIM_HAL", &repo)
        .map_err(|e| missing.push(e.to_string()))
        .ok();
    let exp = experiment::by_name(name, true).expect("known experiment");
    if let Some(sim_hal) = &sim_hal {
        let setup = Setup {
            repo: repo.clone(),
            chirond: PathBuf::new(),
            sim_hal: sim_hal.clone(),
            lockstep: true,
            seed: 1,
            kill_daemon_at_s: None,
            rt_fifo: false,
        };
        let mut seen = std::collections::BTreeSet::new();
        for spec in exp.runs.iter().filter(|s| seen.insert(s.scenario.clone())) {
            if let Err(e) = runner::check_scenario(&setup, spec) {
                missing.push(format!("{e:#}"));
            }
        }
    }
    if let Some(chirond) = &chirond {
        let dir = std::env::temp_dir().join(format!("chiron-exp-check-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = dir.join("chirond.yaml");
        std::fs::write(
            &cfg,
            runner::daemon_config(&repo, &exp.runs[0], false).unwrap(),
        )
        .unwrap();
        let out = Command::new(chirond)
            .arg("check-config")
            .arg("--config")
            .arg(&cfg)
            .current_dir(&repo)
            .output()
            .unwrap();
        if !out.status.success() {
            missing.push(format!(
                "chirond rejects the experiment's daemon configuration (config/experiments/chirond.yaml: plugins impedance_control, omnisteering): {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
    }
    missing
}

fn run_short(name: &str, extra_env: &[(&str, &str)]) -> (std::process::Output, PathBuf) {
    run_short_tagged(name, extra_env, "")
}

fn run_short_tagged(
    name: &str,
    extra_env: &[(&str, &str)],
    tag: &str,
) -> (std::process::Output, PathBuf) {
    let missing = missing_pieces(name);
    assert!(
        missing.is_empty(),
        "experiment '{name}' cannot run end to end; missing:\n  - {}",
        missing.join("\n  - ")
    );
    let out_dir = std::env::temp_dir().join(format!(
        "chiron-exp-system-{name}{tag}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&out_dir);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_chiron-experiment"));
    cmd.args([name, "--short", "--seed", "3", "--out"])
        .arg(&out_dir)
        .current_dir(repo());
    for (k, v) in extra_env {
        cmd.env(k, v);
    }
    (cmd.output().expect("start chiron-experiment"), out_dir)
}

/// Physical bounds of a metric by its name (unit suffix).
fn in_bounds(name: &str, v: f64) -> bool {
    if !v.is_finite() {
        return false;
    }
    match name {
        n if n.ends_with("_rad") => {
            (0.0..=std::f64::consts::PI).contains(&v.abs()) && (!n.contains("iqr") || v >= 0.0)
        }
        n if n.ends_with("_rad_s") => (0.0..=100.0).contains(&v),
        // Rates (events per second of driving): at most one event per 2 ms cycle.
        n if n.ends_with("_per_s") => (0.0..=500.0).contains(&v),
        n if n.starts_with("contact_losses")
            || n == "samples"
            || n == "telemetry_lost"
            || n == "late_control_requests" =>
        {
            v >= 0.0 && v.fract() == 0.0
        }
        "peak_fz_n" => (0.0..=1e5).contains(&v),
        // A working 2 ms loop answers 99 % of its cycles within the period.
        "cycle_p99_us" => v > 0.0 && v <= 2000.0,
        n if n.ends_with("_us") => v > 0.0 && v <= 1e6,
        n if n.ends_with("_s") => (0.0..=600.0).contains(&v),
        n if n.ends_with("_pct") => (0.0..=1e4).contains(&v),
        n if n.ends_with("_m") => v.abs() <= 100.0,
        n if n.ends_with("_ratio") => (0.0..=1e3).contains(&v),
        _ => true,
    }
}

fn check_report(name: &str, out: &std::process::Output, dir: &Path) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "chiron-experiment {name} --short failed ({}):\n{stderr}",
        out.status
    );
    for f in ["summary.json", "summary.md", "metrics.csv"] {
        assert!(
            dir.join(f).is_file(),
            "{name}: {f} missing in {}",
            dir.display()
        );
    }
    let svg = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "svg"))
        .count();
    let png = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .count();
    assert!(
        svg > 0 && svg == png,
        "{name}: {svg} SVG and {png} PNG plots"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["experiment"], name);
    assert_eq!(
        json["complete"], true,
        "{name}: report not complete: {}",
        json["error"]
    );
    let exp = experiment::by_name(name, true).unwrap();
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), exp.runs.len());
    for r in runs {
        let m = r["metrics"].as_object().unwrap();
        assert!(
            m["samples"].as_f64().unwrap() > 100.0,
            "{name}/{}: too few samples",
            r["config"]
        );
        assert!(
            m.contains_key("cycle_p99_us"),
            "{name}/{}: no daemon telemetry",
            r["config"]
        );
        for (k, v) in m {
            match v {
                serde_json::Value::Bool(_) => {}
                serde_json::Value::Number(n) => {
                    let x = n.as_f64().unwrap();
                    assert!(
                        in_bounds(k, x),
                        "{name}/{}: {k} = {x} is outside physical bounds",
                        r["config"]
                    );
                }
                other => panic!(
                    "{name}/{}: {k} is neither a number nor a bool: {other}",
                    r["config"]
                ),
            }
        }
    }
    assert!(
        !json["findings"].as_array().unwrap().is_empty(),
        "{name}: no findings"
    );
    let _ = std::fs::remove_dir_all(dir);
}

fn system(name: &str) {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (out, dir) = run_short(name, &[]);
    check_report(name, &out, &dir);
}

#[test]
fn step_lifted_short() {
    system("step-lifted");
}

#[test]
fn step_ground_short() {
    system("step-ground");
}

#[test]
fn rough_terrain_short() {
    system("rough-terrain");
}

#[test]
fn moving_blocks_short() {
    system("moving-blocks");
}

#[test]
fn attitude_step_short() {
    system("attitude-step");
}

#[test]
fn attitude_slopes_short() {
    system("attitude-slopes");
}

#[test]
fn lab_course_short() {
    system("lab-course");
}

#[test]
fn rough_terrain_two_seeds_short() {
    // Two terrains: every group has n = 2, per-seed folders, seed-spread plots and a verdict
    // with its test on every finding.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("chiron-exp-system-seeds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_chiron-experiment"))
        .args([
            "rough-terrain",
            "--short",
            "--seed",
            "3",
            "--seeds",
            "2",
            "--out",
        ])
        .arg(&dir)
        .current_dir(repo())
        .output()
        .expect("start chiron-experiment");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["seeds"], serde_json::json!([3, 4]));
    for r in json["runs"].as_array().unwrap() {
        assert_eq!(r["n"], 2, "{}", r["config"]);
        assert_eq!(r["stats"]["samples"]["n"], 2);
        let cfg = r["config"].as_str().unwrap();
        for seed in [3, 4] {
            assert!(dir.join(format!("seed{seed}/{cfg}/sim.csv")).is_file());
            assert!(dir.join(format!("seed{seed}/{cfg}/trips.csv")).is_file());
        }
    }
    for f in json["findings"].as_array().unwrap() {
        let v = f["verdict"].as_str().unwrap();
        assert!(
            ["agrees", "disagrees", "not distinguishable"].contains(&v),
            "{v}"
        );
        assert!(!f["test"].as_str().unwrap().is_empty());
    }
    assert!(dir.join("seeds_roll_iqr_rad.svg").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_short() {
    system("demo");
}

/// Metrics of every run of a report, without the wall-clock timing ones (those measure this
/// machine, not the robot).
fn physical_metrics(dir: &Path) -> Vec<(String, serde_json::Map<String, serde_json::Value>)> {
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    json["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let mut m = r["metrics"].as_object().unwrap().clone();
            m.retain(|k, _| !k.ends_with("_us"));
            (r["config"].as_str().unwrap().to_string(), m)
        })
        .collect()
}

#[test]
fn the_same_seed_gives_the_same_numbers() {
    // Control requests are scheduled at simulation times and the simulator runs in lockstep:
    // two runs with one seed must command the same thing on the same cycle and measure the
    // same robot, to the last digit.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (out_a, dir_a) = run_short_tagged("step-ground", &[], "-a");
    let (out_b, dir_b) = run_short_tagged("step-ground", &[], "-b");
    for out in [&out_a, &out_b] {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let (a, b) = (physical_metrics(&dir_a), physical_metrics(&dir_b));
    // Three stiffnesses on the ground, the same three lifted (the ground-vs-lifted reference).
    assert_eq!(a.len(), 6);
    for ((ca, ma), (cb, mb)) in a.iter().zip(&b) {
        assert_eq!(ca, cb);
        assert_eq!(ma["late_control_requests"], 0.0, "{ca}: {ma:?}");
        assert!(ma.contains_key("steady_error_m"), "{ca}: {ma:?}");
        assert_eq!(ma, mb, "run {ca}: same seed, different numbers");
    }
    let _ = std::fs::remove_dir_all(&dir_a);
    let _ = std::fs::remove_dir_all(&dir_b);
}

#[test]
fn daemon_dying_mid_run_gives_a_clear_error_and_an_incomplete_report() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Killed 0.5 s of simulation time after the controller starts in the first run.
    let at = experiment::by_name("demo", true).unwrap().runs[0].settle_s + 0.5;
    let (out, dir) = run_short(
        "demo",
        &[("CHIRON_EXPERIMENT_KILL_DAEMON_AT", &at.to_string())],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("chirond died mid-run"), "{stderr}");
    assert!(stderr.contains("marked incomplete"), "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["complete"], false);
    assert!(json["error"].as_str().unwrap().contains("chirond died"));
    assert_eq!(
        json["runs"].as_array().unwrap().len(),
        1,
        "the partial first run is kept"
    );
    assert!(
        std::fs::read_to_string(dir.join("summary.md"))
            .unwrap()
            .contains("INCOMPLETE")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
