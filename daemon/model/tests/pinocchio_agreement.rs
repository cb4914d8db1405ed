//! Agreement with Pinocchio: the fixtures in `tests/fixtures/` were written by
//! `tools/pinocchio_fixture.py` (Pinocchio 4.1) for the project's robot and for the real
//! CENTAURO URDF, at the homing posture and at random states. Every quantity must match to
//! 1e-9 (relative to max(1, |value|)).

mod common;

use chiron_model::{Data, LoadOptions, Model, NamedState};
use serde_json::Value;

const TOL: f64 = 1e-9;

fn close(what: &str, ours: f64, theirs: f64, worst: &mut f64) {
    let err = (ours - theirs).abs() / theirs.abs().max(1.0);
    *worst = worst.max(err);
    assert!(
        err <= TOL,
        "{what}: chiron {ours:.15e} vs pinocchio {theirs:.15e} (rel. error {err:.3e})"
    );
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("fixture number")
}

fn check_fixture(name: &str, urdf: std::path::PathBuf) {
    let text = std::fs::read_to_string(common::find_up(&format!(
        "daemon/model/tests/fixtures/{name}"
    )))
    .expect("fixture present");
    let fx: Value = serde_json::from_str(&text).expect("fixture JSON");
    let model = Model::from_urdf_file(&urdf, &LoadOptions::default()).expect("URDF loads");
    let mut worst = 0.0_f64;
    assert_eq!(model.nv(), fx["nv"].as_u64().unwrap() as usize);
    close(
        "total mass",
        model.total_mass(),
        f(&fx["total_mass"]),
        &mut worst,
    );
    // Pinocchio's velocity order → ours, by name.
    let pin_names: Vec<String> = fx["v_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    let map: Vec<usize> = pin_names
        .iter()
        .map(|n| {
            model
                .v_names()
                .iter()
                .position(|m| m == n)
                .unwrap_or_else(|| panic!("{n} missing"))
        })
        .collect();
    let nv = model.nv();
    let mut data = Data::new(&model);
    let mut jac = Data::new_jacobian(&model);
    for st in fx["states"].as_array().unwrap() {
        let label = st["label"].as_str().unwrap();
        let state: NamedState = serde_json::from_value(st["state"].clone()).expect("state");
        let (q, v) = state.to_vectors(&model).expect("state applies");
        data.update(&model, q.as_slice(), v.as_slice())
            .expect("update");
        let m = data.mass_matrix();
        let pm = st["M"].as_array().unwrap();
        for (i, row) in pm.iter().enumerate() {
            for (j, x) in row.as_array().unwrap().iter().enumerate() {
                close(
                    &format!("{label} M[{},{}]", pin_names[i], pin_names[j]),
                    m[(map[i], map[j])],
                    f(x),
                    &mut worst,
                );
            }
        }
        for (key, ours) in [("h", data.bias_forces()), ("g", data.gravity_forces())] {
            for (i, x) in st[key].as_array().unwrap().iter().enumerate() {
                close(
                    &format!("{label} {key}[{}]", pin_names[i]),
                    ours[map[i]],
                    f(x),
                    &mut worst,
                );
            }
        }
        let mut qdd = vec![0.0; nv];
        for (i, x) in st["qdd"].as_array().unwrap().iter().enumerate() {
            qdd[map[i]] = f(x);
        }
        let mut tau = vec![0.0; nv];
        data.inverse_dynamics(&model, &qdd, &mut tau).expect("rnea");
        for (i, x) in st["tau"].as_array().unwrap().iter().enumerate() {
            close(
                &format!("{label} tau[{}]", pin_names[i]),
                tau[map[i]],
                f(x),
                &mut worst,
            );
        }
        let com = data.com();
        for k in 0..3 {
            close(
                &format!("{label} com[{k}]"),
                com[k],
                f(&st["com"][k]),
                &mut worst,
            );
            for (i, x) in st["com_jacobian"][k].as_array().unwrap().iter().enumerate() {
                close(
                    &format!("{label} Jcom[{k},{}]", pin_names[i]),
                    data.com_jacobian()[(k, map[i])],
                    f(x),
                    &mut worst,
                );
            }
        }
        close(
            &format!("{label} kinetic energy"),
            data.kinetic_energy(),
            f(&st["kinetic_energy"]),
            &mut worst,
        );
        for (fname, fr) in st["frames"].as_object().unwrap() {
            let id = model
                .frame_id(fname)
                .unwrap_or_else(|| panic!("frame {fname}"));
            let pose = data.frame_pose(&model, id);
            for r in 0..3 {
                close(
                    &format!("{label} {fname} position[{r}]"),
                    pose.translation[r],
                    f(&fr["position"][r]),
                    &mut worst,
                );
                for c in 0..3 {
                    close(
                        &format!("{label} {fname} R[{r},{c}]"),
                        pose.rotation[(r, c)],
                        f(&fr["rotation"][r][c]),
                        &mut worst,
                    );
                }
            }
            data.frame_jacobian(&model, id, &mut jac);
            let vel = data.frame_velocity(&model, id);
            let jdv = data.frame_jdot_v(&model, id);
            for r in 0..6 {
                for (i, x) in fr["jacobian"][r].as_array().unwrap().iter().enumerate() {
                    close(
                        &format!("{label} {fname} J[{r},{}]", pin_names[i]),
                        jac[(r, map[i])],
                        f(x),
                        &mut worst,
                    );
                }
                close(
                    &format!("{label} {fname} velocity[{r}]"),
                    vel[r],
                    f(&fr["velocity"][r]),
                    &mut worst,
                );
                close(
                    &format!("{label} {fname} jdot_v[{r}]"),
                    jdv[r],
                    f(&fr["jdot_v"][r]),
                    &mut worst,
                );
            }
        }
    }
    eprintln!("{name}: worst relative error {worst:.3e}");
}

#[test]
fn chiron_robot_agrees_with_pinocchio() {
    check_fixture("pinocchio_chiron_centauro.json", common::chiron_urdf());
}

#[test]
fn reference_centauro_agrees_with_pinocchio() {
    check_fixture(
        "pinocchio_reference_centauro.json",
        common::reference_urdf(),
    );
}
