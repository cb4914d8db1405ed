//! `inspect_json` (behind `chirond model inspect`) and the bench helper.

mod common;

use chiron_model::{
    Data, LoadOptions, Model, NamedState, bench_full_update, inspect_json, summarize_us,
};

#[test]
fn inspect_json_has_the_documented_keys_and_values() {
    let urdf = common::chiron_urdf();
    let state = r#"{"base_position": [0.1, 0.2, 0.9], "base_quaternion_xyzw": [0, 0, 0.3826834, 0.9238795],
        "base_twist_local": [0.1, 0, 0, 0, 0, 0.2],
        "joints": {"knee_pitch_1": {"q": -1.5, "v": 0.3}, "j_wheel_2": {"v": 4.0}}}"#;
    let frames = vec!["contact_1".to_owned(), "imu_link".to_owned()];
    let out = inspect_json(&urdf, state, &frames).expect("inspect");
    let model = Model::from_urdf_file(&urdf, &LoadOptions::default()).unwrap();
    assert_eq!(out["nq"], model.nq());
    assert_eq!(out["nv"], model.nv());
    assert!((out["total_mass"].as_f64().unwrap() - model.total_mass()).abs() < 1e-12);
    let names = out["v_names"].as_array().unwrap();
    assert_eq!(names[0], "base_vx");
    assert_eq!(names[5], "base_wz");
    assert_eq!(out["M"].as_array().unwrap().len(), model.nv());
    assert_eq!(out["M"][0].as_array().unwrap().len(), model.nv());
    for key in ["h", "g"] {
        assert_eq!(out[key].as_array().unwrap().len(), model.nv());
    }
    assert_eq!(out["com"].as_array().unwrap().len(), 3);
    // The same numbers as the library.
    let st = NamedState::from_json(state).unwrap();
    let (q, v) = st.to_vectors(&model).unwrap();
    let mut d = Data::new(&model);
    d.update(&model, q.as_slice(), v.as_slice()).unwrap();
    let c = model.frame_id("contact_1").unwrap();
    let fr = &out["frames"]["contact_1"];
    let pose = d.frame_pose(&model, c);
    for r in 0..3 {
        assert_eq!(fr["position"][r].as_f64().unwrap(), pose.translation[r]);
        for k in 0..3 {
            assert_eq!(
                fr["rotation"][r][k].as_f64().unwrap(),
                pose.rotation[(r, k)],
                "row-major world-from-frame"
            );
        }
    }
    let mut j = Data::new_jacobian(&model);
    d.frame_jacobian(&model, c, &mut j);
    let iknee = model
        .v_names()
        .iter()
        .position(|n| n == "knee_pitch_1")
        .unwrap();
    assert_eq!(fr["jacobian"].as_array().unwrap().len(), 6);
    assert_eq!(fr["jacobian"][2][iknee].as_f64().unwrap(), j[(2, iknee)]);
    assert_eq!(fr["jdot_v"].as_array().unwrap().len(), 6);
    assert!(out["frames"]["imu_link"].is_object());
    assert_eq!(out["h"][iknee].as_f64().unwrap(), d.bias_forces()[iknee]);
}

#[test]
fn inspect_json_rejects_bad_input_with_names() {
    let urdf = common::chiron_urdf();
    let e = inspect_json(&urdf, r#"{"joints": {"no_such_joint": {"q": 1}}}"#, &[]).unwrap_err();
    assert!(e.to_string().contains("no_such_joint"));
    let e = inspect_json(&urdf, r#"{"base_pos": [0, 0, 0]}"#, &[]).unwrap_err();
    assert!(e.to_string().contains("base_pos"), "{e}");
    let e = inspect_json(&urdf, "{}", &["no_frame".to_owned()]).unwrap_err();
    assert!(e.to_string().contains("no_frame"));
    let e = inspect_json(&urdf, r#"{"base_quaternion_xyzw": [0, 0, 0, 0]}"#, &[]).unwrap_err();
    assert!(e.to_string().contains("base_quaternion_xyzw"));
    let e = inspect_json(std::path::Path::new("/nonexistent.urdf"), "{}", &[]).unwrap_err();
    assert!(e.to_string().contains("/nonexistent.urdf"));
}

#[test]
fn bench_helper_returns_one_positive_sample_per_iteration() {
    let model = Model::from_urdf_file(common::chiron_urdf(), &LoadOptions::default()).unwrap();
    let samples = bench_full_update(&model, 50).unwrap();
    assert_eq!(samples.len(), 50);
    assert!(samples.iter().all(|&s| s > 0.0 && s.is_finite()));
    let s = summarize_us(&samples);
    assert_eq!(s.n, 50);
    assert!(s.p50_us <= s.p99_us && s.p99_us <= s.max_us);
    let json = serde_json::to_value(s).unwrap();
    for key in ["n", "p50_us", "p99_us", "max_us"] {
        assert!(json.get(key).is_some());
    }
}
