//! The two CENTAURO descriptions: the real one from `shared/reference/` and the project's
//! own (`config/robots/centauro/`): sizes, masses, homing posture, frames, fixed base.

mod common;

use std::collections::BTreeMap;

use chiron_model::nalgebra::DVector;
use chiron_model::{BaseKind, Data, LoadOptions, Model, NamedJointState, NamedState};

/// The `q_init` block of a robot yaml.
fn q_init(yaml: &std::path::Path) -> BTreeMap<String, f64> {
    #[derive(serde::Deserialize)]
    struct Doc {
        q_init: BTreeMap<String, f64>,
    }
    let text = std::fs::read_to_string(yaml).expect("yaml");
    serde_yaml::from_str::<Doc>(&text).expect("q_init").q_init
}

fn homing(model: &Model, yaml: &std::path::Path) -> (DVector<f64>, DVector<f64>) {
    let mut state = NamedState::default();
    for (name, q) in q_init(yaml) {
        if model.joint_index(&name).is_some() {
            state.joints.insert(name, NamedJointState { q, v: 0.0 });
        }
    }
    state.to_vectors(model).expect("homing applies")
}

/// Contact frames in the pelvis frame at homing: all four 0.81 m below the pelvis, at
/// (±0.349, ±0.350) m, the posture the thesis's experiments start from.
fn check_homing_contacts(model: &Model, yaml: &std::path::Path) {
    let (q, v) = homing(model, yaml);
    let mut d = Data::new(model);
    d.update(model, q.as_slice(), v.as_slice()).unwrap();
    let pelvis = model.frame_id("pelvis").unwrap();
    for (k, (sx, sy)) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]
        .iter()
        .enumerate()
    {
        let c = model.frame_id(&format!("contact_{}", k + 1)).unwrap();
        let p = d.relative_pose(model, pelvis, c).translation;
        assert!(
            (p.z + 0.8108).abs() < 1e-3,
            "contact_{} height {} below the pelvis",
            k + 1,
            -p.z
        );
        assert!(
            (p.x - sx * 0.3494).abs() < 1e-3,
            "contact_{} x {}",
            k + 1,
            p.x
        );
        assert!(
            (p.y - sy * 0.3498).abs() < 1e-3,
            "contact_{} y {}",
            k + 1,
            p.y
        );
    }
    // The centre of mass is ahead of the pelvis origin, over the support polygon.
    let com = d.com();
    assert!(com.x > 0.05 && com.x < 0.12, "com x {}", com.x);
    assert!(com.y.abs() < 0.01, "com y {}", com.y);
}

/// CENTAURO weighs 117.118 kg (within 1 g) and its floating base is `base_link`.
fn check_centauro_mass_and_base(model: &Model) {
    assert!(
        (model.total_mass() - 117.118).abs() < 1e-3,
        "mass {}",
        model.total_mass()
    );
    assert_eq!(model.frame_name(model.base_frame()), "base_link");
}

#[test]
fn reference_centauro_sizes_mass_and_homing() {
    let model = Model::from_urdf_file(common::reference_urdf(), &LoadOptions::default()).unwrap();
    assert_eq!(model.nv(), 45);
    assert_eq!(model.nq(), 46);
    check_centauro_mass_and_base(&model);
    check_homing_contacts(
        &model,
        &common::find_up("shared/reference/centauro/centauro.yaml"),
    );
}

#[test]
fn reference_centauro_commented_duplicates_are_not_links() {
    // The real URDF carries xacro leftovers such as `arm${arm_num}_7` twice, but inside XML
    // comments: they are not links. Every real link is a frame exactly once.
    let model = Model::from_urdf_file(common::reference_urdf(), &LoadOptions::default()).unwrap();
    assert!(model.frame_id("arm${arm_num}_7").is_none());
    assert!(model.frame_id("ft_arm${arm_num}").is_none());
    // 58 links outside comments minus `world` (not part of a floating-base tree).
    assert_eq!(model.frames().len(), 57);
    for name in [
        "contact_1",
        "imu_link",
        "arm1_8",
        "D435i_camera_link",
        "ball2_tip",
    ] {
        assert!(model.frame_id(name).is_some(), "{name}");
    }
}

#[test]
fn chiron_centauro_sizes_mass_and_homing() {
    let model = Model::from_urdf_file(common::chiron_urdf(), &LoadOptions::default()).unwrap();
    assert_eq!(model.nv(), 43);
    check_centauro_mass_and_base(&model);
    for leg in 1..=4 {
        for j in [
            "hip_yaw",
            "hip_pitch",
            "knee_pitch",
            "ankle_pitch",
            "ankle_yaw",
            "j_wheel",
        ] {
            let name = format!("{j}_{leg}");
            let k = model.joint_index(&name).unwrap_or_else(|| panic!("{name}"));
            assert!(model.joints()[k].effort > 0.0 && model.joints()[k].velocity > 0.0);
        }
    }
    // Every joint of the yaml's homing posture exists and is within its limits.
    let yaml = common::find_up("config/robots/centauro/centauro.yaml");
    for (name, q) in q_init(&yaml) {
        let k = model
            .joint_index(&name)
            .unwrap_or_else(|| panic!("homing joint {name} not in the URDF"));
        let j = &model.joints()[k];
        assert!(
            q >= j.lower && q <= j.upper,
            "{name} homing {q} outside [{}, {}]",
            j.lower,
            j.upper
        );
    }
    check_homing_contacts(&model, &yaml);
    // Wheel radius: the contact is 0.124 m below the wheel centre.
    let (q, v) = homing(&model, &yaml);
    let mut d = Data::new(&model);
    d.update(&model, q.as_slice(), v.as_slice()).unwrap();
    let w = model.frame_id("wheel_1").unwrap();
    let c = model.frame_id("contact_1").unwrap();
    let dz = d.frame_pose(&model, w).translation - d.frame_pose(&model, c).translation;
    assert!((dz.norm() - 0.124).abs() < 1e-12);
}

#[test]
fn fixed_base_mass_matrix_is_the_joint_block() {
    for path in [common::chiron_urdf(), common::reference_urdf()] {
        let float = Model::from_urdf_file(&path, &LoadOptions::default()).unwrap();
        let fixed = Model::from_urdf_file(&path, &LoadOptions::fixed_base()).unwrap();
        assert_eq!(fixed.nv(), float.nv() - 6);
        assert_eq!(fixed.nq(), fixed.nv());
        assert!(!fixed.is_floating_base());
        assert_eq!(LoadOptions::fixed_base().base, BaseKind::Fixed);
        let (qf, _) = chiron_model::random_state(&float, 3);
        let mut qb = float.neutral_configuration();
        qb.rows_mut(7, float.nq() - 7)
            .copy_from(&qf.rows(7, float.nq() - 7));
        let mut df = Data::new(&float);
        df.update(&float, qb.as_slice(), DVector::zeros(float.nv()).as_slice())
            .unwrap();
        let mut dx = Data::new(&fixed);
        let qx: Vec<f64> = qb.iter().skip(7).copied().collect();
        dx.update(&fixed, &qx, &vec![0.0; fixed.nv()]).unwrap();
        for name in fixed.v_names() {
            let i = fixed.v_names().iter().position(|n| n == name).unwrap();
            let k = float.v_names().iter().position(|n| n == name).unwrap();
            for other in fixed.v_names() {
                let j = fixed.v_names().iter().position(|n| n == other).unwrap();
                let l = float.v_names().iter().position(|n| n == other).unwrap();
                let (a, b) = (dx.mass_matrix()[(i, j)], df.mass_matrix()[(k, l)]);
                assert!((a - b).abs() < 1e-12, "{name},{other}: {a} vs {b}");
            }
            // With the base held, gravity torques of the joints are those of the floating
            // model at rest (the base rows differ, they are not part of the fixed model).
            let (a, b) = (dx.gravity_forces()[i], df.gravity_forces()[k]);
            assert!((a - b).abs() < 1e-10, "g {name}: {a} vs {b}");
        }
        let p = fixed.frame_id("contact_2").unwrap();
        let pf = float.frame_id("contact_2").unwrap();
        assert!(
            (dx.frame_pose(&fixed, p).translation - df.frame_pose(&float, pf).translation).norm()
                < 1e-12
        );
    }
}
