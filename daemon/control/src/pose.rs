//! Pose and velocity errors of a leg task (eq. 3.32–3.36).
//!
//! All quantities are in the task's base frame (`base_link`); errors are "desired minus real"
//! as eq. 3.6 defines x̃ = x_desired − x_real. The six-vectors are ordered
//! `[x, y, z, roll, pitch, yaw]` (linear part first, in m and m/s, then angular in rad, rad/s).

use nalgebra::{Matrix3, Vector3, Vector6};

/// Skew-symmetric matrix S(v) with S(v) w = v × w.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Position error x̃_P = p_d − p (m, base frame).
pub fn position_error(p_desired: &Vector3<f64>, p_real: &Vector3<f64>) -> Vector3<f64> {
    p_desired - p_real
}

/// Angle-axis orientation error x̃_O = r sin θ where R(θ, r) = R_d R_rᵀ (eq. 3.33–3.34).
///
/// `r sin θ` is the axial vector of the skew part of R_d R_rᵀ, so no angle extraction is needed
/// (and nothing is singular at θ = 0). Unitless (sin of an angle), expressed in the base frame.
pub fn orientation_error(r_desired: &Matrix3<f64>, r_real: &Matrix3<f64>) -> Vector3<f64> {
    // eq. 3.33: R(θ, r) = R_d R_rᵀ
    let r = r_desired * r_real.transpose();
    // eq. 3.34: x̃_O = r sin θ = vee((R − Rᵀ) / 2)
    Vector3::new(
        0.5 * (r[(2, 1)] - r[(1, 2)]),
        0.5 * (r[(0, 2)] - r[(2, 0)]),
        0.5 * (r[(1, 0)] - r[(0, 1)]),
    )
}

/// L = −½ (S(n_d) S(n_r) + S(s_d) S(s_r) + S(a_d) S(a_r)) (eq. 3.36), where n, s, a are the
/// columns of the desired and real rotation matrices.
pub fn orientation_error_jacobian(r_desired: &Matrix3<f64>, r_real: &Matrix3<f64>) -> Matrix3<f64> {
    let mut l = Matrix3::zeros();
    for c in 0..3 {
        let d: Vector3<f64> = r_desired.column(c).into_owned();
        let r: Vector3<f64> = r_real.column(c).into_owned();
        l += skew(&d) * skew(&r);
    }
    // eq. 3.36
    -0.5 * l
}

/// Angular-velocity error dx̃_O/dt = Lᵀ ω_d − L ω_r (eq. 3.35), rad/s, base frame.
pub fn angular_velocity_error(
    l: &Matrix3<f64>,
    omega_desired: &Vector3<f64>,
    omega_real: &Vector3<f64>,
) -> Vector3<f64> {
    // eq. 3.35
    l.transpose() * omega_desired - l * omega_real
}

/// Full task errors of one leg: x̃ and dx̃/dt (eq. 3.32).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TaskError {
    /// x̃ = [p_d − p; r sin θ] (m; unitless), base frame.
    pub pose: Vector6<f64>,
    /// dx̃/dt = [ṗ_d − ṗ; Lᵀ ω_d − L ω] (m/s; rad/s), base frame.
    pub velocity: Vector6<f64>,
}

/// Computes x̃ and dx̃/dt (eq. 3.32–3.36) from the desired and real pose and twist.
/// Twists are `[linear; angular]` in the base frame.
pub fn task_error(
    p_desired: &Vector3<f64>,
    r_desired: &Matrix3<f64>,
    twist_desired: &Vector6<f64>,
    p_real: &Vector3<f64>,
    r_real: &Matrix3<f64>,
    twist_real: &Vector6<f64>,
) -> TaskError {
    let ep = position_error(p_desired, p_real);
    let eo = orientation_error(r_desired, r_real);
    let l = orientation_error_jacobian(r_desired, r_real);
    let ev: Vector3<f64> = twist_desired.fixed_rows::<3>(0) - twist_real.fixed_rows::<3>(0);
    let ew = angular_velocity_error(
        &l,
        &twist_desired.fixed_rows::<3>(3).into_owned(),
        &twist_real.fixed_rows::<3>(3).into_owned(),
    );
    let mut out = TaskError::default();
    out.pose.fixed_rows_mut::<3>(0).copy_from(&ep);
    out.pose.fixed_rows_mut::<3>(3).copy_from(&eo);
    out.velocity.fixed_rows_mut::<3>(0).copy_from(&ev);
    out.velocity.fixed_rows_mut::<3>(3).copy_from(&ew);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn orientation_error_of_known_rotations() {
        // real frame rotated by +0.3 rad about z, desired = identity: R_d R_rᵀ = Rz(−0.3),
        // so x̃_O = (0, 0, −sin 0.3) = (0, 0, −0.295520…)
        let rr = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3).into_inner();
        let e = orientation_error(&Matrix3::identity(), &rr);
        assert!((e - Vector3::new(0.0, 0.0, -0.295_520_206_661_339_6)).norm() < 1e-12);
        // desired 90° about x, real identity: x̃_O = (sin 90°, 0, 0) = (1, 0, 0)
        let rd = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let e = orientation_error(rd.matrix(), &Matrix3::identity());
        assert!((e - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        // aligned: zero
        assert!(orientation_error(&rr, &rr).norm() < 1e-15);
    }

    #[test]
    fn l_is_identity_when_aligned_so_velocity_error_is_difference() {
        let r = Rotation3::from_euler_angles(0.1, -0.2, 0.7).into_inner();
        let l = orientation_error_jacobian(&r, &r);
        assert!((l - Matrix3::identity()).norm() < 1e-12);
        let e = angular_velocity_error(
            &l,
            &Vector3::new(1.0, 2.0, 3.0),
            &Vector3::new(0.5, 0.0, -1.0),
        );
        assert!((e - Vector3::new(0.5, 2.0, 4.0)).norm() < 1e-12);
    }

    #[test]
    fn velocity_error_is_derivative_of_orientation_error() {
        // finite-difference check of eq. 3.35 with ω_d = 0 and ω_r about a tilted axis
        let rd = Rotation3::from_euler_angles(0.2, 0.1, -0.3);
        let r0 = Rotation3::from_euler_angles(-0.1, 0.3, 0.2);
        let w = Vector3::new(0.4, -0.7, 0.2);
        let dt = 1e-6;
        let r1 = Rotation3::new(w * dt) * r0; // world-frame ω
        let fd = (orientation_error(rd.matrix(), r1.matrix())
            - orientation_error(rd.matrix(), r0.matrix()))
            / dt;
        let l = orientation_error_jacobian(rd.matrix(), r0.matrix());
        let an = angular_velocity_error(&l, &Vector3::zeros(), &w);
        assert!((fd - an).norm() < 1e-5, "{fd} vs {an}");
    }

    #[test]
    fn task_error_stacks_parts() {
        let e = task_error(
            &Vector3::new(0.1, 0.0, -0.5),
            &Matrix3::identity(),
            &Vector6::zeros(),
            &Vector3::new(0.0, 0.0, -0.6),
            &Matrix3::identity(),
            &Vector6::new(0.0, 0.0, 0.2, 0.0, 0.0, 0.1),
        );
        assert!((e.pose - Vector6::new(0.1, 0.0, 0.1, 0.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((e.velocity - Vector6::new(0.0, 0.0, -0.2, 0.0, 0.0, -0.1)).norm() < 1e-12);
    }
}
