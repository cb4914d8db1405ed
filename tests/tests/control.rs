//! Plugin life cycle and the control service against the dummy HAL: start/stop/switch at run
//! time through `chironctl`, invalid requests refused without effect, the attitude safety limit
//! leading to the daemon's safe state.

use chiron_ipc_types::{JointMode, LoopState, RobotState};
use chiron_system_tests::{
    DummyRig, Monitor, TOLERANT_HAL_ARGS, bin, chironctl, chironctl_refused, plugin_state,
    prefix_and_dir, start_dummy_hal, start_tolerant_daemon, with_args, write_config,
};
use std::time::Duration;

const SECOND: Duration = Duration::from_secs(1);

fn ctl(prefix: &str, args: &[&str]) -> (i32, serde_json::Value, String) {
    let o = chironctl(prefix, args);
    (o.code, o.json, o.stderr)
}

/// homing (autostart) and impedance_control, its attitude controller on or off.
fn config(attitude: bool) -> String {
    format!(
        "plugins:\n  homing: {{type: homing, autostart: true}}\n  impedance_control: {{type: impedance_control, params: {{stiffness: low, stab_control_enable: {}}}}}\n",
        attitude as u8
    )
}

#[test]
fn plugins_start_stop_and_switch_while_the_loop_runs() {
    let mut rig = DummyRig::start("lifecycle", &config(false));

    let (code, _, err) = ctl(&rig.prefix, &["start", "impedance_control"]);
    assert_eq!(code, 0, "{err}");
    let s = rig
        .mon
        .wait_daemon("impedance running", 5 * SECOND, |s| s.plugins[1].state == 1);
    assert_eq!(s.plugins[0].state, 1, "homing keeps running underneath");
    // impedance_control owns every joint now: pure torque commands.
    let c = rig.mon.latest_command().expect("commands flow");
    assert!(
        c.joints[..c.header.joint_count as usize]
            .iter()
            .all(|sp| sp.mode == JointMode::Torque as u32 && sp.tau_ff.is_finite())
    );

    let (code, status, _) = ctl(&rig.prefix, &["status"]);
    assert_eq!(code, 0);
    assert_eq!(plugin_state(&status, "impedance_control"), "running");
    assert_eq!(status["hal_mode"], "normal");
    assert!(status["hal_epoch"].as_str().unwrap().len() == 16);
    assert!(status["cycles"].as_u64().unwrap() > 0);

    let (code, _, err) = ctl(&rig.prefix, &["stop", "impedance_control"]);
    assert_eq!(code, 0, "{err}");
    rig.mon
        .wait_daemon("impedance stopped, homing holds", 5 * SECOND, |s| {
            s.plugins[1].state == 0 && s.plugins[0].state == 1
        });
    // homing's joint impedance is back on every joint (its feed-forward carries the
    // torque-rate limiter's ramp from impedance_control's torques meanwhile: at 5000 N·m/s a
    // few hundred N·m take well under a second).
    let end = std::time::Instant::now() + 2 * SECOND;
    loop {
        let c = rig.mon.latest_command().expect("commands flow");
        if c.joints[..c.header.joint_count as usize]
            .iter()
            .all(|sp| sp.mode == JointMode::Impedance as u32)
        {
            break;
        }
        assert!(
            std::time::Instant::now() < end,
            "homing's joint impedance is not back after 2 s: {:?}",
            c.joints[..c.header.joint_count as usize]
                .iter()
                .map(|sp| (sp.mode, sp.tau_ff))
                .collect::<Vec<_>>()
        );
    }

    // Switch back and forth.
    assert_eq!(ctl(&rig.prefix, &["start", "impedance_control"]).0, 0);
    rig.mon
        .wait_daemon("impedance running again", 5 * SECOND, |s| {
            s.plugins[1].state == 1
        });
    assert_eq!(ctl(&rig.prefix, &["stop", "homing"]).0, 0);
    rig.mon.wait_daemon("homing stopped", 5 * SECOND, |s| {
        s.plugins[0].state == 0 && s.plugins[1].state == 1
    });
    let (code, v, _) = ctl(&rig.prefix, &["start", "no_such_plugin"]);
    assert_eq!(code, 1);
    assert!(
        v["reason"]
            .as_str()
            .unwrap_or("")
            .contains("unknown plugin 'no_such_plugin'"),
        "{v}"
    );
    rig.stop();
}

#[test]
fn a_scheduled_request_applies_at_its_hal_time_and_blocks_nobody() {
    let mut rig = DummyRig::start("scheduled", &config(false));
    let mut states = Vec::new();
    let hal_time = |mon: &mut Monitor, states: &mut Vec<RobotState>| {
        states.clear();
        mon.states(states);
        states.last().map(|s| s.header.hal_time_s)
    };
    let t0 = (0..200)
        .find_map(|_| {
            std::thread::sleep(std::time::Duration::from_millis(10));
            hal_time(&mut rig.mon, &mut states)
        })
        .expect("states flow");
    let at = t0 + 1.5;

    // Scheduled start, sent now, answered only when applied.
    let sched = std::process::Command::new(bin("chironctl"))
        .args(["--json", "--timeout", "10", "--at", &format!("{at}")])
        .args(["start", "impedance_control"])
        .env("CHIRON_SERVICE_PREFIX", &rig.prefix)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run chironctl");
    // Meanwhile the service answers others, and nothing has changed yet.
    std::thread::sleep(std::time::Duration::from_millis(300));
    let (code, status, err) = ctl(&rig.prefix, &["status"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(plugin_state(&status, "impedance_control"), "stopped");
    let before = hal_time(&mut rig.mon, &mut states).unwrap();
    assert!(
        before < at,
        "the test itself was too slow ({before} >= {at})"
    );

    let out = sched.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let applied = v["applied_at_s"].as_f64().unwrap();
    assert!(
        applied >= at - 0.0005 && applied < at + 0.002 + 1e-9,
        "asked for {at} s, applied at {applied} s"
    );
    let (_, status, _) = ctl(&rig.prefix, &["status"]);
    assert_eq!(plugin_state(&status, "impedance_control"), "running");

    // A time already past applies at once; a bad time is refused.
    let (code, v, err) = ctl(&rig.prefix, &["--at", "0.001", "stop", "impedance_control"]);
    assert_eq!(code, 0, "{err}");
    assert!(v["applied_at_s"].as_f64().unwrap() > at, "{v}");
    let (code, _, err) = ctl(&rig.prefix, &["--at", "-1", "stop", "impedance_control"]);
    assert_ne!(code, 0);
    assert!(err.contains("--at must be a HAL time"), "{err}");
    rig.stop();
}

#[test]
fn invalid_gains_are_refused_with_a_reason_and_change_nothing() {
    let mut rig = DummyRig::start("badgains", &config(false));
    rig.start_plugin("impedance_control", 1);
    for (args, reason) in [
        (
            vec!["stiffness", "1", "nan", "1e4", "500", "2e3", "2e3", "0"],
            "finite",
        ),
        (
            vec!["stiffness", "2", "-5", "1e4", "500", "2e3", "2e3", "0"],
            "stiffness[0]",
        ),
        (
            vec!["stiffness", "3", "1e9", "1e4", "500", "2e3", "2e3", "0"],
            "outside",
        ),
        (
            vec!["damping", "1", "0.7", "0.7", "0", "0.7", "0.7", "0.7"],
            "damping ratio[2]",
        ),
        (vec!["drive", "9", "0", "0"], "m/s"),
        (vec!["reference", "1", "0", "0", "2"], "±0.3"),
        (
            vec!["attitude-gains", "-1", "0.7", "0.8", "0.7"],
            "roll K_p",
        ),
    ] {
        chironctl_refused(&rig.prefix, &args, reason);
    }
    // Nothing changed: the plugin still runs, no fault, and valid requests are accepted.
    let (_, status, _) = ctl(&rig.prefix, &["status"]);
    assert_eq!(plugin_state(&status, "impedance_control"), "running");
    assert_eq!(status["loop_state"], "running");
    assert_eq!(
        ctl(
            &rig.prefix,
            &["stiffness", "1", "1e4", "1e4", "800", "2e3", "2e3", "0"]
        )
        .0,
        0
    );
    assert_eq!(ctl(&rig.prefix, &["reference", "1", "0", "0", "0.1"]).0, 0);
    assert_eq!(ctl(&rig.prefix, &["drive", "0.3", "0", "-0.1"]).0, 0);
    rig.stop();
}

#[test]
fn the_attitude_safety_limit_leads_to_the_safe_state() {
    let (prefix, dir) = prefix_and_dir("attitudetrip");
    let cfg = write_config(&dir, &config(true));
    let mut mon = Monitor::new(&prefix);
    let mut d = start_tolerant_daemon(&prefix, &dir, &cfg);
    // The base rolled 30° (the thesis's files limit it to 20°).
    let mut h = start_dummy_hal(
        &prefix,
        &dir,
        &with_args(
            &["--prio", "70", "--imu-roll-deg", "30"],
            &TOLERANT_HAL_ARGS,
        ),
    );
    mon.wait_daemon("running", 10 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32
    });
    assert_eq!(ctl(&prefix, &["start", "impedance_control"]).0, 0);
    let s = mon.wait_daemon("daemon hold after the trip", 5 * SECOND, |s| {
        s.loop_state == LoopState::Hold as u32
    });
    assert_eq!(
        s.hold_cause,
        chiron_ipc_types::HoldCause::AttitudeTrip as u32
    );
    assert_eq!(s.plugins[1].state, 2, "impedance_control failed");
    assert_eq!(s.plugins[0].state, 0, "every plugin stopped");
    let (_, status, _) = ctl(&prefix, &["status"]);
    assert_eq!(status["safety_trips"], 1);
    assert_eq!(status["state"], "hold");
    assert_eq!(status["cause"], "attitude_trip");
    // The safe state is the daemon hold: joint impedance at the posture, not damping only.
    let c = mon
        .latest_command()
        .expect("commands keep flowing in the safe state");
    let joints = &c.joints[..c.header.joint_count as usize];
    assert!(
        joints
            .iter()
            .all(|sp| sp.mode == JointMode::Impedance as u32)
    );
    assert!(
        joints.iter().filter(|sp| sp.kp > 0.0).count() > joints.len() / 2,
        "the stiff joints hold their posture"
    );
    // An explicit start leaves the fault state (the operator's decision).
    assert_eq!(ctl(&prefix, &["start", "homing"]).0, 0);
    mon.wait_daemon("homing after the fault", 5 * SECOND, |s| {
        s.loop_state == LoopState::Running as u32 && s.plugins[0].state == 1
    });
    h.stop(5 * SECOND);
    assert_eq!(d.stop(5 * SECOND), Some(0));
}
