//! Paths and the controller rig shared by the integration tests (included with `mod common;`).
#![allow(dead_code)]

use std::path::PathBuf;

use chiron_control::bench::{builtin_homing, homing_configuration};
use chiron_control::config::SuspensionConfig;
use chiron_control::suspension::{CycleInput, SuspensionController};
use chiron_model::{Data, LoadOptions, Model};
use nalgebra::{DVector, UnitQuaternion, Vector3};

/// The project's robot URDF.
pub fn project_urdf() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/robots/centauro/centauro.urdf"
    ))
}

/// The project's controller config folder.
pub fn controllers_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/controllers"
    ))
}

/// The read-only `shared/` folder beside the repository (walks up from the crate).
pub fn shared() -> PathBuf {
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = dir.join("shared");
        if cand.join("reference").is_dir() {
            return cand;
        }
        if !dir.pop() {
            panic!("no shared/ folder above {}", env!("CARGO_MANIFEST_DIR"));
        }
    }
}

/// The built-in suspension controller on the project's robot: model, its data, the controller
/// and the state (q, v) the test sets, with the torque buffer of the last cycle.
pub struct Rig {
    /// The project's robot.
    pub model: Model,
    /// The model's per-cycle quantities.
    pub data: Data,
    /// The controller under test.
    pub ctrl: SuspensionController,
    /// Generalised position (floating base first: m, unit quaternion; joints rad).
    pub q: DVector<f64>,
    /// Generalised velocity (base m/s, rad/s; joints rad/s).
    pub v: DVector<f64>,
    /// The actuated joints' torques of the last cycle (N·m).
    pub tau: Vec<f64>,
}

/// A [`Rig`] at the homing posture and at rest, the controller started there.
pub fn rig() -> Rig {
    rig_with_attitude(false)
}

/// [`rig`], with the attitude controller switched on before the start when `attitude`.
pub fn rig_with_attitude(attitude: bool) -> Rig {
    let model = Model::from_urdf_file(project_urdf(), &LoadOptions::default()).unwrap();
    let cfg = SuspensionConfig::builtin().unwrap();
    let mut ctrl = SuspensionController::new(&model, &cfg).unwrap();
    if attitude {
        ctrl.set_attitude_enabled(true);
    }
    let mut data = Data::new(&model);
    let q = homing_configuration(&model, &builtin_homing());
    let v = DVector::zeros(model.nv());
    data.update(&model, q.as_slice(), v.as_slice()).unwrap();
    let tau = vec![0.0; ctrl.n_actuated()];
    ctrl.start(&model, &data, q.as_slice()).unwrap();
    Rig {
        model,
        data,
        ctrl,
        q,
        v,
        tau,
    }
}

/// One control cycle at the rig's state, the IMU reading orientation `imu` and angular
/// velocity `omega` (rad/s, IMU frame); panics on an error.
pub fn cycle(r: &mut Rig, imu: UnitQuaternion<f64>, omega: Vector3<f64>) {
    r.data
        .update(&r.model, r.q.as_slice(), r.v.as_slice())
        .unwrap();
    let input = CycleInput {
        q: r.q.as_slice(),
        v: r.v.as_slice(),
        imu_orientation: imu,
        imu_angular_velocity: omega,
    };
    r.ctrl
        .cycle(&r.model, &mut r.data, &input, &mut r.tau)
        .unwrap();
}
