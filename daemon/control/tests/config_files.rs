//! Loads the thesis's own configuration files unchanged and the project's equivalents.

mod common;

use chiron_control::config::{
    AttitudeFile, ConfigError, StackProblem, Stiffness, SuspensionConfig, load_motor_pd,
};
use std::path::Path;

#[test]
fn thesis_stack_problem_loads_unchanged() {
    let p = common::shared().join("reference/thesis-config/stack_problem.yaml");
    let s = StackProblem::load(&p).unwrap();
    assert_eq!(s.stack, vec![vec!["Leg1", "Leg2", "Leg3", "Leg4"]]);
    assert_eq!(s.constraints, vec!["JointLimits", "VelocityLimits"]);
    assert_eq!(s.legs.len(), 4);
    let (key, t) = &s.legs[2];
    assert_eq!(key, "Leg3");
    assert_eq!(t.distal_link, "contact_3");
    assert_eq!(t.base_link, "base_link");
    assert_eq!(t.stiffness, [10000.0, 10000.0, 500.0, 2000.0, 2000.0, 0.0]);
    assert_eq!(t.damping, [0.7; 6]);
    assert_eq!(s.leg_of_frame("contact_4"), Some(3));
}

#[test]
fn thesis_attitude_file_loads_unchanged_with_safety_and_settling() {
    let sp = common::shared().join("reference/thesis-config/stack_problem.yaml");
    let ap = common::shared().join("reference/thesis-config/roll_pitch_controller_config.yaml");
    let stack = StackProblem::load(&sp).unwrap();
    let att = AttitudeFile::load(&ap).unwrap();
    let leg1 = &att.legs["Leg1"];
    assert_eq!(leg1.roll.gain, 0.8);
    assert_eq!(leg1.pitch.gain, 0.0);
    assert_eq!(leg1.settling_time, Some(10.0));
    let s = leg1.safety_limit.as_ref().unwrap();
    assert_eq!((s.max_angle, s.max_control_action), (20.0, 4.0));
    let cfg = att.resolve(&stack).unwrap();
    // Leg1: roll pair contact_2 (index 1), pitch pair contact_3 (index 2)
    assert_eq!((cfg[0].roll_pair, cfg[0].pitch_pair), (1, 2));
    assert_eq!((cfg[3].roll_pair, cfg[3].pitch_pair), (2, 1));
    assert!((cfg[0].limits.max_angle - 20f64.to_radians()).abs() < 1e-15);
}

#[test]
fn project_configs_load_with_the_three_stiffness_sets() {
    let dir = common::controllers_dir();
    for (file, kz) in [
        ("stack_problem_low.yaml", 500.0),
        ("stack_problem_medium.yaml", 3000.0),
        ("stack_problem_high.yaml", 7000.0),
    ] {
        let s = StackProblem::load(&dir.join(file)).unwrap();
        for (i, (_, t)) in s.legs.iter().enumerate() {
            assert_eq!(
                t.stiffness,
                [10000.0, 10000.0, kz, 2000.0, 2000.0, 2000.0],
                "{file}"
            );
            assert_eq!(t.distal_link, format!("contact_{}", i + 1));
        }
    }
    let cfg = SuspensionConfig::load(&dir.join("suspension.yaml")).unwrap();
    assert_eq!(cfg.stack.legs[0].1.stiffness[2], 3000.0);
    assert_eq!(cfg.attitude_legs[1].roll_pair, 0);
    assert_eq!(cfg.joint_gains.lookup("j_arm2_5"), Some((100.0, 5.0)));
    assert_eq!(cfg.regularisation().rho, 0.001);
    // the same top-level file with the thesis's own files, as A.3's plugin params do
    let th = common::shared().join("reference/thesis-config");
    let cfg2 = SuspensionConfig::load_with(
        &dir.join("suspension.yaml"),
        &th.join("stack_problem.yaml"),
        &th.join("roll_pitch_controller_config.yaml"),
    )
    .unwrap();
    assert_eq!(cfg2.stack.legs[0].1.stiffness[5], 0.0);
    // built-ins equal the shipped files
    let b = SuspensionConfig::builtin_with_stack(Stiffness::High).unwrap();
    assert_eq!(b.stack.legs[3].1.stiffness[2], 7000.0);
    assert_eq!(b.file, cfg.file);
}

#[test]
fn motor_pd_of_the_robot_files() {
    let t = load_motor_pd(&common::shared().join("reference/centauro/centauro.yaml")).unwrap();
    assert_eq!(t.lookup("hip_pitch_2"), Some((3000.0, 30.0)));
    assert_eq!(t.lookup("j_wheel_4"), Some((0.0, 30.0)));
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/centauro/centauro.yaml"
    );
    let t = load_motor_pd(Path::new(p)).unwrap();
    assert_eq!(t.lookup("j_arm1_6"), Some((100.0, 5.0)));
}

#[test]
fn bad_files_name_file_and_field() {
    let dir = std::env::temp_dir().join(format!("chiron-control-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let th = common::shared().join("reference/thesis-config");
    // a stiffness with five entries
    let text = std::fs::read_to_string(th.join("stack_problem.yaml"))
        .unwrap()
        .replacen(
            "[10000.0, 10000.0, 500.0, 2000.0, 2000.0, 0.0]",
            "[1, 2, 3, 4, 5]",
            1,
        );
    let p = dir.join("stack.yaml");
    std::fs::write(&p, text).unwrap();
    let e: ConfigError = StackProblem::load(&p).unwrap_err();
    assert_eq!(e.field, "Leg1");
    assert!(e.to_string().contains("stack.yaml"), "{e}");
    // a negative stiffness
    let text = std::fs::read_to_string(th.join("stack_problem.yaml"))
        .unwrap()
        .replacen("500.0", "-500.0", 1);
    std::fs::write(&p, text).unwrap();
    let e = StackProblem::load(&p).unwrap_err();
    assert!(e.field.starts_with("Leg1"), "{e}");
    // an attitude file whose relative leg does not exist
    let text = std::fs::read_to_string(th.join("roll_pitch_controller_config.yaml"))
        .unwrap()
        .replacen("relative_leg: contact_2", "relative_leg: contact_9", 1);
    let a = dir.join("att.yaml");
    std::fs::write(&a, text).unwrap();
    let stack = StackProblem::load(&th.join("stack_problem.yaml")).unwrap();
    let e = AttitudeFile::load(&a).unwrap().resolve(&stack).unwrap_err();
    assert_eq!(e.field, "Leg1.Roll.relative_leg");
    assert!(e.to_string().contains("att.yaml") && e.to_string().contains("contact_9"));
    // unknown field in the top-level file, with a line number
    let text = std::fs::read_to_string(common::controllers_dir().join("suspension.yaml"))
        .unwrap()
        .replace("period: 0.002", "period: 0.002\nperiode: 1");
    let s = dir.join("suspension.yaml");
    std::fs::write(&s, text).unwrap();
    let e = chiron_control::config::SuspensionFile::load(&s).unwrap_err();
    assert!(
        e.message.contains("periode") && e.message.contains("line"),
        "{e}"
    );
    let e = StackProblem::load(&dir.join("missing.yaml")).unwrap_err();
    assert!(e.to_string().contains("missing.yaml"));
    std::fs::remove_dir_all(&dir).ok();
}
