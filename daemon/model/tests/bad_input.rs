//! Bad robot descriptions give an error that names the file and the link or joint at fault,
//! never a panic. Massless links are legitimate.

use chiron_model::{LoadOptions, Model, ModelErrorKind};

fn link(name: &str, mass: f64, inertia: [f64; 6]) -> String {
    let [ixx, ixy, ixz, iyy, iyz, izz] = inertia;
    format!(
        r#"<link name="{name}"><inertial><origin xyz="0 0 0"/><mass value="{mass}"/>
        <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial></link>"#
    )
}

fn ok_link(name: &str) -> String {
    link(name, 1.0, [0.1, 0.0, 0.0, 0.1, 0.0, 0.1])
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>
        <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="10" velocity="1"/></joint>"#
    )
}

fn robot(parts: &[String]) -> String {
    format!("<robot name=\"bad\">{}</robot>", parts.join("\n"))
}

/// A robot of link "a" and, below it through the revolute joint "j", link `name` of `mass`
/// (kg) and `inertia` (kg·m²: ixx ixy ixz iyy iyz izz).
fn with_child(name: &str, mass: f64, inertia: [f64; 6]) -> String {
    robot(&[
        ok_link("a"),
        link(name, mass, inertia),
        joint("j", "revolute", "a", name),
    ])
}

/// A robot of the links "a" and "b" and the one joint `joint`.
fn a_and_b(joint: String) -> String {
    robot(&[ok_link("a"), ok_link("b"), joint])
}

fn load(text: &str) -> Result<Model, chiron_model::ModelError> {
    Model::from_urdf_str(text, "test.urdf", &LoadOptions::default())
}

fn err_of(text: &str) -> (ModelErrorKind, String) {
    let e = load(text).expect_err("must be rejected");
    let msg = e.to_string();
    assert!(
        msg.starts_with("test.urdf: "),
        "message names the source: {msg}"
    );
    (e.kind, msg)
}

#[test]
fn cycle_is_rejected_naming_its_links() {
    // A detached loop b → c → b beside a valid tree a → x.
    let text = robot(&[
        ok_link("a"),
        ok_link("x"),
        ok_link("b"),
        ok_link("c"),
        joint("j_ax", "revolute", "a", "x"),
        joint("j_bc", "revolute", "b", "c"),
        joint("j_cb", "revolute", "c", "b"),
    ]);
    let (kind, msg) = err_of(&text);
    assert!(
        matches!(kind, ModelErrorKind::Cycle(ref links) if links.contains(&"b".to_owned()) && links.contains(&"c".to_owned())),
        "{msg}"
    );
    // A loop through every link: no root at all.
    let text = robot(&[
        ok_link("a"),
        ok_link("b"),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "a"),
    ]);
    let (kind, msg) = err_of(&text);
    assert!(matches!(kind, ModelErrorKind::Cycle(_)), "{msg}");
    assert!(msg.contains("\"a\"") && msg.contains("\"b\""), "{msg}");
}

#[test]
fn missing_parent_is_rejected_naming_joint_and_link() {
    let text = a_and_b(joint("j_ghost", "revolute", "ghost", "b"));
    let (kind, msg) = err_of(&text);
    assert_eq!(
        kind,
        ModelErrorKind::MissingLink {
            joint: "j_ghost".into(),
            link: "ghost".into(),
            role: "parent"
        }
    );
    assert!(msg.contains("j_ghost") && msg.contains("ghost"), "{msg}");
    let text = robot(&[ok_link("a"), joint("j_child", "revolute", "a", "nowhere")]);
    assert!(matches!(
        err_of(&text).0,
        ModelErrorKind::MissingLink { role: "child", .. }
    ));
}

#[test]
fn negative_mass_is_rejected_naming_the_link() {
    let text = with_child("heavy", -2.0, [0.1, 0.0, 0.0, 0.1, 0.0, 0.1]);
    let (kind, msg) = err_of(&text);
    assert_eq!(
        kind,
        ModelErrorKind::BadMass {
            link: "heavy".into(),
            mass: -2.0
        }
    );
    assert!(msg.contains("heavy"), "{msg}");
}

#[test]
fn non_psd_inertia_is_rejected_naming_the_link() {
    // Negative principal moment.
    let text = with_child("bad_i", 1.0, [0.1, 0.0, 0.0, -0.1, 0.0, 0.1]);
    let (kind, msg) = err_of(&text);
    assert!(
        matches!(kind, ModelErrorKind::BadInertia { ref link, ref reason } if link == "bad_i" && reason.contains("semi-definite")),
        "{msg}"
    );
    // Large products of inertia make a symmetric tensor indefinite with a positive diagonal.
    let text = with_child("bad_p", 1.0, [0.1, 0.5, 0.0, 0.1, 0.0, 0.1]);
    assert!(
        matches!(err_of(&text).0, ModelErrorKind::BadInertia { ref link, .. } if link == "bad_p")
    );
}

#[test]
fn triangle_inequality_is_enforced_on_links_with_mass() {
    // Principal moments 0.1, 0.1, 0.5: 0.1 + 0.1 < 0.5 — no rigid body has them.
    let text = with_child("flat", 1.0, [0.1, 0.0, 0.0, 0.1, 0.0, 0.5]);
    let (kind, msg) = err_of(&text);
    assert!(
        matches!(kind, ModelErrorKind::BadInertia { ref link, ref reason } if link == "flat" && reason.contains("triangle")),
        "{msg}"
    );
    // A thin rod (0, I, I) is the limit case and is fine.
    let text = with_child("rod", 1.0, [0.0, 0.0, 0.0, 0.2, 0.0, 0.2]);
    assert!(load(&text).is_ok());
}

#[test]
fn unknown_joint_type_is_rejected_naming_the_joint() {
    let text = a_and_b(joint("j_ball", "ball", "a", "b"));
    let (kind, msg) = err_of(&text);
    assert_eq!(
        kind,
        ModelErrorKind::UnsupportedJointType {
            joint: "j_ball".into(),
            kind: "ball".into()
        }
    );
    assert!(msg.contains("j_ball"), "{msg}");
    for t in ["planar", "spherical"] {
        let text = a_and_b(joint("j_x", t, "a", "b"));
        assert_eq!(
            err_of(&text).0,
            ModelErrorKind::UnsupportedJointType {
                joint: "j_x".into(),
                kind: t.into()
            }
        );
    }
}

#[test]
fn massless_links_are_fine() {
    // A massless frame link, a massless intermediate moving link with a heavy child, and a
    // link without any inertial element: all legitimate.
    let text = robot(&[
        ok_link("a"),
        link("sensor", 0.0, [0.0; 6]),
        "<link name=\"bare\"/>".to_owned(),
        link("mid", 0.0, [0.0; 6]),
        ok_link("tip"),
        joint("j_sensor", "fixed", "a", "sensor"),
        joint("j_bare", "fixed", "a", "bare"),
        joint("j_mid", "revolute", "a", "mid"),
        joint("j_tip", "revolute", "mid", "tip"),
    ]);
    let model = load(&text).expect("massless links load");
    assert_eq!(model.nv(), 8);
    assert!((model.total_mass() - 2.0).abs() < 1e-15);
    assert!(model.frame_id("sensor").is_some() && model.frame_id("bare").is_some());
}

#[test]
fn massless_moving_leaf_gives_a_factorisation_error_not_a_panic() {
    let text = with_child("ghost", 0.0, [0.0; 6]);
    let model = load(&text).unwrap();
    let mut data = chiron_model::Data::new(&model);
    let q = model.neutral_configuration();
    let err = data
        .update(&model, q.as_slice(), &vec![0.0; model.nv()])
        .unwrap_err();
    assert!(matches!(err, chiron_model::UpdateError::Factorization(e) if e.dof == 6));
    assert!(!data.is_factorized());
    let mut x = vec![1.0; model.nv()];
    assert!(!data.solve_minv_in_place(&model, &mut x));
}

#[test]
fn other_structural_errors_name_what_is_wrong() {
    let dup = robot(&[ok_link("a"), ok_link("a")]);
    assert_eq!(err_of(&dup).0, ModelErrorKind::DuplicateLink("a".into()));
    let dupj = robot(&[
        ok_link("a"),
        ok_link("b"),
        ok_link("c"),
        joint("j", "revolute", "a", "b"),
        joint("j", "revolute", "a", "c"),
    ]);
    assert_eq!(err_of(&dupj).0, ModelErrorKind::DuplicateJoint("j".into()));
    let two = robot(&[
        ok_link("a"),
        ok_link("b"),
        ok_link("c"),
        joint("j1", "revolute", "a", "c"),
        joint("j2", "revolute", "b", "c"),
    ]);
    assert!(
        matches!(err_of(&two).0, ModelErrorKind::MultipleParents { ref link, .. } if link == "c")
    );
    let roots = robot(&[ok_link("a"), ok_link("b")]);
    assert!(matches!(err_of(&roots).0, ModelErrorKind::MultipleRoots(_)));
    let floating = robot(&[
        ok_link("a"),
        ok_link("b"),
        ok_link("c"),
        joint("j1", "revolute", "a", "b"),
        joint("free", "floating", "b", "c"),
    ]);
    assert_eq!(
        err_of(&floating).0,
        ModelErrorKind::MisplacedFloatingJoint("free".into())
    );
    let axis = a_and_b(joint("j0", "revolute", "a", "b").replace("0 0 1", "0 0 0"));
    assert!(matches!(err_of(&axis).0, ModelErrorKind::BadAxis { ref joint, .. } if joint == "j0"));
    assert!(matches!(
        err_of("<robot name=\"x\"><link name=\"a\">").0,
        ModelErrorKind::Parse(_)
    ));
    assert!(matches!(
        err_of("<robot name=\"x\"></robot>").0,
        ModelErrorKind::NoLinks | ModelErrorKind::Parse(_)
    ));
    let e = Model::from_urdf_file("/nonexistent/robot.urdf", &LoadOptions::default()).unwrap_err();
    assert!(
        matches!(e.kind, ModelErrorKind::Io(_))
            && e.to_string().contains("/nonexistent/robot.urdf")
    );
}

#[test]
fn root_without_floating_joint_gets_a_floating_base() {
    let text = a_and_b(joint("j", "prismatic", "a", "b"));
    let model = load(&text).unwrap();
    assert!(model.is_floating_base());
    assert_eq!(model.nv(), 7);
    assert_eq!(model.nq(), 8);
    assert_eq!(model.frame_name(model.base_frame()), "a");
    assert_eq!(model.joints()[0].kind, chiron_model::JointKind::Prismatic);
}
