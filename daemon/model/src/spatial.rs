//! Spatial algebra on fixed-size nalgebra types: rigid transforms, twists, wrenches and
//! spatial inertias.
//!
//! Every 6-vector is stored linear part first, angular part second (the order of the
//! Jacobians this crate publishes). Motions and forces of the dynamics algorithms are
//! expressed in the world frame *at the world origin* (Featherstone's "spatial" vectors,
//! Pinocchio's `WORLD` convention); the public frame quantities are converted to the
//! world-aligned frame at the frame origin before they are handed out.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3, Vector6};

/// Skew-symmetric cross-product matrix: `skew(a) * b == a × b`.
#[inline]
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// A rigid transform `A_T_B` (pose of frame B in frame A): rotation (columns are B's axes in
/// A) and translation (B's origin in A, metres).
///
/// Kept as a rotation matrix rather than a quaternion because composing and applying
/// matrices is the cheaper operation in the per-cycle algorithms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    /// Rotation from B coordinates to A coordinates.
    pub rotation: Matrix3<f64>,
    /// Origin of B in A coordinates, m.
    pub translation: Vector3<f64>,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Se3 {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// A transform from a rotation matrix and a translation (m).
    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// A transform from URDF `<origin xyz rpy>`: translation (m) and fixed-axis roll, pitch,
    /// yaw (rad), `R = Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let r = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        Self::new(*r.matrix(), Vector3::new(xyz[0], xyz[1], xyz[2]))
    }

    /// Composition `self * other`: if `self = A_T_B` and `other = B_T_C`, gives `A_T_C`.
    #[inline]
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3 {
            rotation: self.rotation * other.rotation,
            translation: self.translation + self.rotation * other.translation,
        }
    }

    /// Inverse transform: `A_T_B → B_T_A`.
    #[inline]
    pub fn inverse(&self) -> Se3 {
        let rt = self.rotation.transpose();
        Se3 {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// `inverse(self) * other` without forming the inverse.
    #[inline]
    pub fn inverse_compose(&self, other: &Se3) -> Se3 {
        let rt = self.rotation.transpose();
        Se3 {
            rotation: rt * other.rotation,
            translation: rt * (other.translation - self.translation),
        }
    }

    /// Maps a point given in B coordinates to A coordinates.
    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.translation + self.rotation * p
    }

    /// The rotation as a unit quaternion.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_matrix(&self.rotation)
    }

    /// The transform as an nalgebra isometry (for callers that prefer quaternions).
    pub fn to_isometry(&self) -> nalgebra::Isometry3<f64> {
        nalgebra::Isometry3::from_parts(self.translation.into(), self.quaternion())
    }
}

/// A spatial motion vector (twist or acceleration): linear part (m/s or m/s²) and angular
/// part (rad/s or rad/s²), expressed in some frame at some reference point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Motion {
    pub lin: Vector3<f64>,
    pub ang: Vector3<f64>,
}

impl Motion {
    #[inline]
    pub fn zero() -> Self {
        Self {
            lin: Vector3::zeros(),
            ang: Vector3::zeros(),
        }
    }

    #[inline]
    pub fn new(lin: Vector3<f64>, ang: Vector3<f64>) -> Self {
        Self { lin, ang }
    }

    #[inline]
    pub fn scaled(&self, s: f64) -> Self {
        Self::new(self.lin * s, self.ang * s)
    }

    #[inline]
    pub fn add_scaled(&mut self, other: &Motion, s: f64) {
        self.lin += other.lin * s;
        self.ang += other.ang * s;
    }

    #[inline]
    pub fn plus(&self, other: &Motion) -> Motion {
        Motion::new(self.lin + other.lin, self.ang + other.ang)
    }

    /// Motion cross product `self × m` (Featherstone's `crm`).
    #[inline]
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion::new(
            self.ang.cross(&m.lin) + self.lin.cross(&m.ang),
            self.ang.cross(&m.ang),
        )
    }

    /// Force cross product `self ×* f` (Featherstone's `crf`).
    #[inline]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force::new(
            self.ang.cross(&f.lin),
            self.ang.cross(&f.ang) + self.lin.cross(&f.lin),
        )
    }

    /// Power pairing `self · f` (W for a twist and a wrench).
    #[inline]
    pub fn dot(&self, f: &Force) -> f64 {
        self.lin.dot(&f.lin) + self.ang.dot(&f.ang)
    }

    /// Linear velocity of the point `p` of a body moving with this twist, when the twist
    /// is expressed at the origin of the same coordinates as `p`.
    #[inline]
    pub fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.lin + self.ang.cross(p)
    }

    #[inline]
    pub fn to_vector6(self) -> Vector6<f64> {
        Vector6::new(
            self.lin.x, self.lin.y, self.lin.z, self.ang.x, self.ang.y, self.ang.z,
        )
    }
}

/// A spatial force vector (wrench or momentum): linear part (N or kg·m/s) and moment
/// (N·m or kg·m²/s), expressed in some frame about some reference point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Force {
    pub lin: Vector3<f64>,
    pub ang: Vector3<f64>,
}

impl Force {
    #[inline]
    pub fn zero() -> Self {
        Self {
            lin: Vector3::zeros(),
            ang: Vector3::zeros(),
        }
    }

    #[inline]
    pub fn new(lin: Vector3<f64>, ang: Vector3<f64>) -> Self {
        Self { lin, ang }
    }

    #[inline]
    pub fn add(&mut self, other: &Force) {
        self.lin += other.lin;
        self.ang += other.ang;
    }
}

/// Spatial inertia of a rigid body (or a set of rigidly joined bodies), about the origin of
/// the coordinates it is expressed in: mass (kg), first moment `h = m c` (kg·m, `c` the
/// centre of mass) and rotational inertia about the origin (kg·m²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SpatialInertia {
    pub mass: f64,
    pub h: Vector3<f64>,
    pub inertia_origin: Matrix3<f64>,
}

impl Default for SpatialInertia {
    fn default() -> Self {
        Self::zero()
    }
}

impl SpatialInertia {
    #[inline]
    pub fn zero() -> Self {
        Self {
            mass: 0.0,
            h: Vector3::zeros(),
            inertia_origin: Matrix3::zeros(),
        }
    }

    /// From mass (kg), centre of mass `c` (m) and rotational inertia about the centre of
    /// mass (kg·m²), all in the same coordinates (parallel-axis theorem).
    pub fn from_com(mass: f64, com: Vector3<f64>, inertia_com: Matrix3<f64>) -> Self {
        let io = inertia_com + (Matrix3::identity() * com.dot(&com) - com * com.transpose()) * mass;
        Self {
            mass,
            h: com * mass,
            inertia_origin: io,
        }
    }

    /// Centre of mass in the inertia's coordinates (m); the origin for a massless inertia.
    #[inline]
    pub fn com(&self) -> Vector3<f64> {
        if self.mass > 0.0 {
            self.h / self.mass
        } else {
            Vector3::zeros()
        }
    }

    /// Rotational inertia about the centre of mass (kg·m²).
    #[cfg(test)]
    pub fn inertia_com(&self) -> Matrix3<f64> {
        let c = self.com();
        self.inertia_origin - (Matrix3::identity() * c.dot(&c) - c * c.transpose()) * self.mass
    }

    /// This inertia, given in B coordinates, expressed in A coordinates when `x = A_T_B`.
    #[inline]
    pub fn transformed(&self, x: &Se3) -> SpatialInertia {
        // Rotate about the B origin, then shift the reference point from B's origin to A's.
        let r = &x.rotation;
        let p = &x.translation;
        let h_rot = r * self.h;
        let i_rot = r * self.inertia_origin * r.transpose();
        // I_A = I_Brot + m (|p|² 1 - p pᵀ) + (2 p·h 1 - p hᵀ - h pᵀ) with h the rotated first
        // moment about B (shift of the reference point by p).
        let pp = p.dot(p);
        let ph = p.dot(&h_rot);
        let io = i_rot
            + (Matrix3::identity() * pp - p * p.transpose()) * self.mass
            + Matrix3::identity() * (2.0 * ph)
            - p * h_rot.transpose()
            - h_rot * p.transpose();
        SpatialInertia {
            mass: self.mass,
            h: h_rot + p * self.mass,
            inertia_origin: io,
        }
    }

    #[inline]
    pub fn add(&mut self, other: &SpatialInertia) {
        self.mass += other.mass;
        self.h += other.h;
        self.inertia_origin += other.inertia_origin;
    }

    /// Momentum `I v` of a body with twist `v` (both about the same origin).
    #[inline]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        Force::new(
            v.lin * self.mass + v.ang.cross(&self.h),
            self.inertia_origin * v.ang + self.h.cross(&v.lin),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transformed_inertia_matches_parallel_axis() {
        let ic = Matrix3::new(0.3, 0.01, 0.02, 0.01, 0.2, 0.03, 0.02, 0.03, 0.25);
        let c = Vector3::new(0.1, -0.2, 0.3);
        let body = SpatialInertia::from_com(2.0, c, ic);
        let x = Se3::from_xyz_rpy([0.5, 0.4, -0.3], [0.3, -0.7, 1.1]);
        let moved = body.transformed(&x);
        let c_a = x.transform_point(&c);
        let ic_a = x.rotation * ic * x.rotation.transpose();
        let expected = SpatialInertia::from_com(2.0, c_a, ic_a);
        assert!((moved.h - expected.h).norm() < 1e-12);
        assert!((moved.inertia_origin - expected.inertia_origin).norm() < 1e-12);
        assert!((moved.inertia_com() - ic_a).norm() < 1e-12);
    }
}
