//! The per-cycle workspace [`Data`] and the algorithms that fill it.
//!
//! All buffers are allocated by [`Data::new`]; [`Data::update`] and every query after it
//! allocate nothing, take no lock and log nothing, so they may run on the real-time thread.
//!
//! Internally every spatial quantity is expressed in the world frame at the world origin
//! (the motion subspace of each joint, body twists, accelerations, inertias); with that
//! choice the composite inertias of the CRBA are plain sums and the RNEA backward pass
//! needs no transforms. Public frame quantities are converted to the world-aligned frame at
//! the frame's origin.

use nalgebra::{
    DMatrix, DVector, Dyn, Matrix3, Matrix3xX, Matrix6, Matrix6xX, OMatrix, U6, UnitQuaternion,
    Vector3, Vector6,
};
use thiserror::Error;

use crate::chain::FrameChain;
use crate::error::FactorizationError;
use crate::model::{FrameId, JointKind, Model};
use crate::spatial::{Force, Motion, Se3, SpatialInertia};

/// Why [`Data::update`] refused a state.
#[derive(Debug, Error, Clone, Copy, PartialEq)]
pub enum UpdateError {
    /// `q` or `v` has the wrong length.
    #[error("{what} has length {got}, the model needs {expected}")]
    Dimension {
        /// `"q"`, `"v"` or `"qdd"`.
        what: &'static str,
        /// The model's `nq` or `nv`.
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// The base quaternion is zero or not finite.
    #[error("the base quaternion is zero or not finite")]
    BadQuaternion,
    /// The mass matrix is not positive definite.
    #[error(transparent)]
    Factorization(#[from] FactorizationError),
}

/// Pose, twist and `J̇ v` of one frame from a single frame-pose evaluation
/// ([`Data::frame_motion`]): the values of [`Data::frame_pose`], [`Data::frame_velocity`] and
/// [`Data::frame_jdot_v`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameMotion {
    /// `world_T_frame`.
    pub pose: Se3,
    /// World-aligned twist `[linear velocity of the origin (m/s); angular velocity (rad/s)]`.
    pub velocity: Vector6<f64>,
    /// World-aligned classical `J̇ v` `[m/s²; rad/s²]` (zero joint acceleration).
    pub jdot_v: Vector6<f64>,
}

/// The workspace of one model: every per-cycle result and scratch buffer.
///
/// Create it once per [`Model`] with [`Data::new`] (allocates), then call
/// [`Data::update`] each cycle (allocates nothing) and read the results.
#[derive(Clone, Debug)]
pub struct Data {
    // Per body.
    pose: Vec<Se3>,
    vel: Vec<Motion>,
    acc_bias: Vec<Motion>,
    inertia_world: Vec<SpatialInertia>,
    composite: Vec<SpatialInertia>,
    force: Vec<Force>,
    acc_scratch: Vec<Motion>,
    // Per DOF.
    subspace: Vec<Motion>,
    // Outputs.
    /// `Model::path` and `Model::path_start`, to expand `m_packed` into the dense M on demand.
    path: Vec<usize>,
    path_start: Vec<usize>,
    bias: DVector<f64>,
    gravity: DVector<f64>,
    com: Vector3<f64>,
    com_jacobian: Matrix3xX<f64>,
    /// Row `k` of `M` left of and on the diagonal, on DOF `k`'s root path (the layout of
    /// `Model::path`): what the CRBA writes, the input of [`Data::factorize`].
    m_packed: Vec<f64>,
    /// The LTDL factor in the same packed layout: row `k` holds `L[k, path]` with `D[k]` as
    /// its last entry.
    ltdl: Vec<f64>,
    factorized: bool,
    scratch_v6: OMatrix<f64, Dyn, U6>,
}

/// The spatial force one body needs in the RNEA (Newton–Euler): f = I a + v ×* (I v) (N;
/// N·m, world frame), with `inertia` its spatial inertia, `v` its velocity and `a` its
/// acceleration (gravity included). Always inlined, as `backward_pass`: as calls, the two
/// cost the model update 3.2 k instructions (`scripts/bench-instructions`: 114.4 k against
/// 111.2 k written out in place).
#[inline(always)]
fn body_force(inertia: &SpatialInertia, v: &Motion, a: &Motion) -> Force {
    let mut f = inertia.mul_motion(a);
    f.add(&v.cross_force(&inertia.mul_motion(v)));
    f
}

/// The RNEA's backward pass: from the leaves to the root, each body's force projected on its
/// joint's motion subspace into `out` (N·m or N, one per velocity), then added to its
/// parent's.
#[inline(always)]
fn backward_pass(model: &Model, subspace: &[Motion], force: &mut [Force], out: &mut [f64]) {
    for (i, body) in model.bodies.iter().enumerate().rev() {
        let f = force[i];
        for d in body.idx_v..body.idx_v + body.nv {
            out[d] = subspace[d].dot(&f);
        }
        if let Some(p) = body.parent {
            force[p].add(&f);
        }
    }
}

impl Data {
    /// Allocates the workspace for `model`.
    pub fn new(model: &Model) -> Data {
        let nb = model.bodies.len();
        let nv = model.nv;
        Data {
            pose: vec![Se3::identity(); nb],
            vel: vec![Motion::zero(); nb],
            acc_bias: vec![Motion::zero(); nb],
            inertia_world: vec![SpatialInertia::zero(); nb],
            composite: vec![SpatialInertia::zero(); nb],
            force: vec![Force::zero(); nb],
            acc_scratch: vec![Motion::zero(); nb],
            subspace: vec![Motion::zero(); nv],
            path: model.path.clone(),
            path_start: model.path_start.clone(),
            bias: DVector::zeros(nv),
            gravity: DVector::zeros(nv),
            com: Vector3::zeros(),
            com_jacobian: Matrix3xX::zeros(nv),
            m_packed: vec![0.0; model.path.len()],
            ltdl: vec![0.0; model.path.len()],
            factorized: false,
            scratch_v6: OMatrix::<f64, Dyn, U6>::zeros(nv),
        }
    }

    /// The full per-cycle update: [`Data::update_kinematics`], [`Data::update_dynamics`]
    /// and [`Data::factorize`]. Afterwards every query of this type is valid for `(q, v)`.
    ///
    /// `q` and `v` follow the crate's conventions (see the crate docs).
    ///
    /// # Errors
    /// Wrong lengths, a zero base quaternion, or a mass matrix that is not positive definite.
    pub fn update(&mut self, model: &Model, q: &[f64], v: &[f64]) -> Result<(), UpdateError> {
        self.update_kinematics(model, q, v)?;
        self.update_dynamics(model);
        self.factorize(model)?;
        Ok(())
    }

    /// Forward kinematics: body poses, joint motion subspaces, body twists and the bias
    /// accelerations (zero joint acceleration). Enough for frame poses, Jacobians, twists
    /// and `J̇q̇`.
    ///
    /// # Errors
    /// Wrong lengths or a zero base quaternion.
    pub fn update_kinematics(
        &mut self,
        model: &Model,
        q: &[f64],
        v: &[f64],
    ) -> Result<(), UpdateError> {
        if q.len() != model.nq {
            return Err(UpdateError::Dimension {
                what: "q",
                expected: model.nq,
                got: q.len(),
            });
        }
        if v.len() != model.nv {
            return Err(UpdateError::Dimension {
                what: "v",
                expected: model.nv,
                got: v.len(),
            });
        }
        self.factorized = false;
        // The base.
        let base = &model.bodies[0];
        let base_pose = if model.floating {
            let quat = nalgebra::Quaternion::new(q[6], q[3], q[4], q[5]);
            let n = quat.norm();
            if !(n.is_finite() && n > 1e-12) {
                return Err(UpdateError::BadQuaternion);
            }
            let r = UnitQuaternion::new_unchecked(quat / n).to_rotation_matrix();
            base.placement
                .compose(&Se3::new(*r.matrix(), Vector3::new(q[0], q[1], q[2])))
        } else {
            base.placement
        };
        self.pose[0] = base_pose;
        let mut v0 = Motion::zero();
        if model.floating {
            let r = &base_pose.rotation;
            let p = &base_pose.translation;
            for k in 0..3 {
                let axis: Vector3<f64> = r.column(k).into_owned();
                self.subspace[k] = Motion::new(axis, Vector3::zeros());
                self.subspace[3 + k] = Motion::new(p.cross(&axis), axis);
            }
            for k in 0..6 {
                v0.add_scaled(&self.subspace[k], v[k]);
            }
        }
        self.vel[0] = v0;
        self.acc_bias[0] = Motion::zero();

        for (i, body) in model.bodies.iter().enumerate().skip(1) {
            let parent = body.parent.unwrap_or(0);
            let parent_pose = self.pose[parent];
            let qi = q[body.idx_q];
            let vi = v[body.idx_v];
            // Joint frame at zero joint position, in the world.
            let r0 = if body.placement_rotation_identity {
                parent_pose.rotation
            } else {
                parent_pose.rotation * body.placement.rotation
            };
            let p0 = parent_pose.translation + parent_pose.rotation * body.placement.translation;
            let axis_w = r0 * body.axis;
            let (pose, s) = match body.kind {
                Some(JointKind::Prismatic) => {
                    let p = p0 + axis_w * qi;
                    (Se3::new(r0, p), Motion::new(axis_w, Vector3::zeros()))
                }
                _ => {
                    let (sn, cs) = qi.sin_cos();
                    let r = match body.elementary_axis {
                        // a rotation by σθ about e_k turns e_i into c e_i + s e_j and e_j into
                        // −s e_i + c e_j ((i, j, k) cyclic): two columns of R0 mix
                        Some((k, sigma)) => {
                            let (i, j) = ((k + 1) % 3, (k + 2) % 3);
                            let s = sigma * sn;
                            let (ci, cj) = (r0.column(i).into_owned(), r0.column(j).into_owned());
                            let mut r = r0;
                            r.set_column(i, &(ci * cs + cj * s));
                            r.set_column(j, &(cj * cs - ci * s));
                            r
                        }
                        // Rodrigues: R(a, θ) = 1 + sin θ [a]× + (1 − cos θ) [a]×².
                        None => {
                            r0 * (Matrix3::identity()
                                + body.axis_skew * sn
                                + body.axis_skew2 * (1.0 - cs))
                        }
                    };
                    (Se3::new(r, p0), Motion::new(p0.cross(&axis_w), axis_w))
                }
            };
            self.pose[i] = pose;
            self.subspace[body.idx_v] = s;
            let sv = s.scaled(vi);
            let vel = self.vel[parent].plus(&sv);
            self.vel[i] = vel;
            // Bias acceleration: a_i = a_λ + v_i × S_i q̇_i (world frame, q̈ = 0).
            self.acc_bias[i] = self.acc_bias[parent].plus(&vel.cross_motion(&sv));
        }
        Ok(())
    }

    /// Dynamics from the kinematics of [`Data::update_kinematics`]: world inertias,
    /// composite inertias, the mass matrix (CRBA), gravity forces, centre of mass and its
    /// Jacobian, and the bias forces `h = C(q, v) v + g(q)` (RNEA with zero acceleration).
    pub fn update_dynamics(&mut self, model: &Model) {
        let nb = model.bodies.len();
        self.factorized = false;
        for i in 0..nb {
            let w = model.bodies[i].inertia.transformed(&self.pose[i]);
            self.inertia_world[i] = w;
            self.composite[i] = w;
        }
        for i in (1..nb).rev() {
            let p = model.bodies[i].parent.unwrap_or(0);
            let c = self.composite[i];
            self.composite[p].add(&c);
        }
        // Gravity as an upward acceleration of the world.
        let a_g = Motion::new(-model.gravity, Vector3::zeros());
        let total = model.total_mass;
        // CRBA: M[e, d] = S_e · (Ic_i S_d) for e on the root path of d (d a DOF of body i;
        // e ≤ d, the upper part by symmetry), written row by row in the packed layout only:
        // the cycle reads M through its factorisation, and the dense M is expanded from these
        // rows when asked for ([`Data::mass_matrix`]).
        for (i, body) in model.bodies.iter().enumerate() {
            let ic = self.composite[i];
            let f_g = ic.mul_motion(&a_g);
            for d in body.idx_v..body.idx_v + body.nv {
                let f = ic.mul_motion(&self.subspace[d]);
                let (lo, hi) = (model.path_start[d], model.path_start[d + 1]);
                let row = &mut self.m_packed[lo..hi];
                for (m, &e) in row.iter_mut().zip(&model.path[lo..hi]) {
                    *m = self.subspace[e].dot(&f);
                }
                // Gravity: with v = 0 and q̈ = 0 the whole subtree accelerates with a_g.
                self.gravity[d] = self.subspace[d].dot(&f_g);
                // COM Jacobian: subtree momentum per unit joint velocity over total mass.
                let col = if total > 0.0 {
                    f.lin / total
                } else {
                    Vector3::zeros()
                };
                self.com_jacobian.set_column(d, &col);
            }
        }
        self.com = self.composite[0].com();
        // RNEA with q̈ = 0: f_i = I_i (a_i + a_g) + v_i ×* I_i v_i, then sum towards the root.
        for i in 0..nb {
            let a = self.acc_bias[i].plus(&a_g);
            self.force[i] = body_force(&self.inertia_world[i], &self.vel[i], &a);
        }
        backward_pass(
            model,
            &self.subspace,
            &mut self.force,
            self.bias.as_mut_slice(),
        );
    }

    /// Factorises the mass matrix as `M = Lᵀ D L` (Featherstone's LTDL), exploiting the tree:
    /// `L[k, i]` is non-zero only when DOF `i` is an ancestor of DOF `k`, so the work is the
    /// sum over DOFs of the squared depth instead of `nv³ / 3`. Needed by
    /// [`Data::solve_minv_in_place`] and [`Data::j_minv_jt`].
    ///
    /// # Errors
    /// A pivot that is not positive (a moving subtree without mass or inertia).
    pub fn factorize(&mut self, model: &Model) -> Result<(), FactorizationError> {
        let n = model.nv;
        let ps = &model.path_start;
        let path = &model.path;
        let h = self.ltdl.as_mut_slice();
        h.copy_from_slice(&self.m_packed);
        // Row k holds H[k, path_k] (the diagonal last). For the ancestor i at position p of
        // k's path, i's path is the prefix [..=p] of k's, so `H[i, j] -= a H[k, j]` over j on
        // i's path is one contiguous update of row i by the prefix of row k. Rows are stored
        // in DOF order and i < k, so row i lies wholly before row k.
        // With a floating base every joint DOF's path starts with the six base DOFs 0..6,
        // whose rows fill the first 21 entries (the packed lower triangle of the base block).
        // Each joint DOF k subtracts the rank-1 term (row_k[..6])ᵀ row_k[..6] / H[k, k] from
        // that block and nothing before k = 5 reads it, so the terms are summed in a square
        // 6×6 accumulator (fixed size) and subtracted once, before the base rows' own turn.
        let mut base_acc = [[0.0f64; 6]; 6];
        for k in (0..n).rev() {
            if model.floating && k == 5 {
                for (p, acc) in base_acc.iter().enumerate() {
                    let off = p * (p + 1) / 2;
                    for j in 0..=p {
                        h[off + j] -= acc[j];
                    }
                }
            }
            let (lo, hi) = (ps[k], ps[k + 1]);
            let hkk = h[hi - 1];
            if !(hkk > 0.0 && hkk.is_finite()) {
                self.factorized = false;
                return Err(FactorizationError { dof: k });
            }
            let (left, right) = h.split_at_mut(lo);
            let row_k = &mut right[..hi - lo];
            let base_prefix = if model.floating && k >= 6 { 6 } else { 0 };
            // ancestors nearest first (descending), as Featherstone's LTDL
            for p in (base_prefix..hi - lo - 1).rev() {
                let i = path[lo + p];
                let a = row_k[p] / hkk;
                let row_i = &mut left[ps[i]..ps[i] + p + 1];
                for (hij, hkj) in row_i.iter_mut().zip(&row_k[..=p]) {
                    *hij -= a * hkj;
                }
                row_k[p] = a;
            }
            if base_prefix == 6 {
                // the same updates for p = 5, …, 0 (i = p), into the accumulator (row p of the
                // base block: its entries j ≤ p; the rest of the square is not read)
                let mut rk = [0.0f64; 6];
                rk.copy_from_slice(&row_k[..6]);
                let a: [f64; 6] = std::array::from_fn(|p| rk[p] / hkk);
                for (acc, ap) in base_acc.iter_mut().zip(a) {
                    for (x, r) in acc.iter_mut().zip(rk) {
                        *x += ap * r;
                    }
                }
                row_k[..6].copy_from_slice(&a);
            }
        }
        self.factorized = true;
        Ok(())
    }

    /// Whether the last [`Data::update`] (or [`Data::factorize`]) produced a valid
    /// factorisation of `M`.
    pub fn is_factorized(&self) -> bool {
        self.factorized
    }

    /// Solves `M x = b` in place (`x` holds `b` on entry), with the factorisation of
    /// [`Data::factorize`]. Returns `false` and leaves `x` unchanged if `M` is not
    /// factorised or `x.len() != nv`.
    pub fn solve_minv_in_place(&self, model: &Model, x: &mut [f64]) -> bool {
        if !self.factorized || x.len() != model.nv {
            return false;
        }
        let n = model.nv;
        // x ← L⁻ᵀ x
        self.lt_solve(model, x);
        let (ps, path, h) = (&model.path_start, &model.path, self.ltdl.as_slice());
        // x ← D⁻¹ x
        for (i, xi) in x.iter_mut().enumerate() {
            *xi /= h[ps[i + 1] - 1];
        }
        // x ← L⁻¹ x
        for i in 0..n {
            let (lo, hi) = (ps[i], ps[i + 1] - 1);
            let mut acc = x[i];
            for (&j, l) in path[lo..hi].iter().zip(&h[lo..hi]) {
                acc -= x[j] * l;
            }
            x[i] = acc;
        }
        true
    }

    /// `x ← L⁻ᵀ x` with the factor of [`Data::factorize`] (`M = Lᵀ D L`, so
    /// `M⁻¹ = L⁻¹ D⁻¹ L⁻ᵀ`): the first half of [`Data::solve_minv_in_place`]. With
    /// `z = L⁻ᵀ b`, `J M⁻¹ b = (L⁻ᵀ Jᵀ)ᵀ D⁻¹ z`, which [`Data::j_minv_jt_compact_with`] forms
    /// on a chain's few DOFs: one half-solve of `b` shared by several Jacobians instead of a
    /// full solve. Returns `false` and leaves `x` unchanged if `M` is not factorised or
    /// `x.len() != nv`.
    pub fn solve_lt_in_place(&self, model: &Model, x: &mut [f64]) -> bool {
        if !self.factorized || x.len() != model.nv {
            return false;
        }
        self.lt_solve(model, x);
        true
    }

    fn lt_solve(&self, model: &Model, x: &mut [f64]) {
        let (ps, path, h) = (&model.path_start, &model.path, self.ltdl.as_slice());
        for i in (0..model.nv).rev() {
            let xi = x[i];
            let (lo, hi) = (ps[i], ps[i + 1] - 1);
            for (&j, l) in path[lo..hi].iter().zip(&h[lo..hi]) {
                x[j] -= l * xi;
            }
        }
    }

    /// `J M⁻¹ Jᵀ` for a 6×nv Jacobian: the inverse of the operational-space inertia
    /// Λ = (J M⁻¹ Jᵀ)⁻¹ of eq. 3.11 (the controller inverts it with the regularised SVD of
    /// eq. 3.22–3.24), computed as `Yᵀ D⁻¹ Y` with `Y = L⁻ᵀ Jᵀ`, never forming `M⁻¹`.
    /// Returns `false` (and leaves `out` unchanged) if `M` is not factorised or the
    /// Jacobian does not have nv columns.
    pub fn j_minv_jt(
        &mut self,
        model: &Model,
        jac: &Matrix6xX<f64>,
        out: &mut Matrix6<f64>,
    ) -> bool {
        let n = model.nv;
        if !self.factorized || jac.ncols() != n {
            return false;
        }
        // Y = Jᵀ, stored as 6 contiguous columns of length nv.
        let y = self.scratch_v6.as_mut_slice();
        for r in 0..6 {
            for k in 0..n {
                y[r * n + k] = jac[(r, k)];
            }
        }
        let (ps, path, h) = (&model.path_start, &model.path, self.ltdl.as_slice());
        // Y ← L⁻ᵀ Y
        for i in (0..n).rev() {
            let (lo, hi) = (ps[i], ps[i + 1] - 1);
            for r in 0..6 {
                let yr = &mut y[r * n..(r + 1) * n];
                let yi = yr[i];
                if yi == 0.0 {
                    continue;
                }
                for (&j, l) in path[lo..hi].iter().zip(&h[lo..hi]) {
                    yr[j] -= l * yi;
                }
            }
        }
        // out = Yᵀ D⁻¹ Y
        out.fill(0.0);
        for k in 0..n {
            let dinv = 1.0 / h[ps[k + 1] - 1];
            for r in 0..6 {
                let yr = y[r * n + k] * dinv;
                if yr == 0.0 {
                    continue;
                }
                for c in 0..6 {
                    out[(r, c)] += yr * y[c * n + k];
                }
            }
        }
        true
    }

    /// Inverse dynamics (RNEA): joint forces `τ = M(q) q̈ + h(q, v)` (N·m, N; the base
    /// entries are the wrench that would have to act on the base, in the base frame) for the
    /// state of the last update and the acceleration `qdd` (same layout as `v`; the base
    /// part is the base frame's spatial acceleration, linear first). Needs
    /// [`Data::update_kinematics`] and [`Data::update_dynamics`].
    ///
    /// # Errors
    /// Wrong lengths of `qdd` or `tau`.
    pub fn inverse_dynamics(
        &mut self,
        model: &Model,
        qdd: &[f64],
        tau: &mut [f64],
    ) -> Result<(), UpdateError> {
        let nv = model.nv;
        for (what, len) in [("qdd", qdd.len()), ("tau", tau.len())] {
            if len != nv {
                return Err(UpdateError::Dimension {
                    what,
                    expected: nv,
                    got: len,
                });
            }
        }
        let a_g = Motion::new(-model.gravity, Vector3::zeros());
        for (i, body) in model.bodies.iter().enumerate() {
            let mut w = match body.parent {
                Some(p) => self.acc_scratch[p],
                None => Motion::zero(),
            };
            for d in body.idx_v..body.idx_v + body.nv {
                w.add_scaled(&self.subspace[d], qdd[d]);
            }
            self.acc_scratch[i] = w;
            let a = w.plus(&self.acc_bias[i]).plus(&a_g);
            self.force[i] = body_force(&self.inertia_world[i], &self.vel[i], &a);
        }
        backward_pass(model, &self.subspace, &mut self.force, tau);
        Ok(())
    }

    /// Joint-space mass matrix `M(q)` of the equation of motion (eq. 2.2–2.3; nv×nv,
    /// symmetric positive definite; kg, kg·m, kg·m²), expanded from the CRBA's packed rows
    /// (entries off every root path are zero in a tree). Allocates: for inspection and tests,
    /// not for the RT cycle, which uses the factorisation.
    pub fn mass_matrix(&self) -> DMatrix<f64> {
        let n = self.bias.len();
        let mut m = DMatrix::zeros(n, n);
        for d in 0..n {
            let (lo, hi) = (self.path_start[d], self.path_start[d + 1]);
            for (&e, &v) in self.path[lo..hi].iter().zip(&self.m_packed[lo..hi]) {
                m[(d, e)] = v;
                m[(e, d)] = v;
            }
        }
        m
    }

    /// Bias forces `h(q, v) = C(q, v) v + g(q)` (N, N·m), the RNEA at zero acceleration.
    pub fn bias_forces(&self) -> &DVector<f64> {
        &self.bias
    }

    /// Gravity forces `g(q)` (N, N·m): the joint forces that hold the robot still.
    pub fn gravity_forces(&self) -> &DVector<f64> {
        &self.gravity
    }

    /// Centre of mass of the whole robot in the world frame, m.
    pub fn com(&self) -> Vector3<f64> {
        self.com
    }

    /// Jacobian of the centre of mass (3×nv, world frame): `ċ = J_com v`.
    pub fn com_jacobian(&self) -> &Matrix3xX<f64> {
        &self.com_jacobian
    }

    /// Kinetic energy `½ Σ_i v_iᵀ I_i v_i` summed body by body, J.
    pub fn kinetic_energy(&self) -> f64 {
        0.5 * self
            .vel
            .iter()
            .zip(&self.inertia_world)
            .map(|(v, i)| v.dot(&i.mul_motion(v)))
            .sum::<f64>()
    }

    /// Pose of body `b` (world from body).
    pub fn body_pose(&self, body: usize) -> Se3 {
        self.pose[body]
    }

    /// Pose of a frame in the world (`world_T_frame`).
    pub fn frame_pose(&self, model: &Model, frame: FrameId) -> Se3 {
        let f = &model.frames[frame.0];
        self.pose[f.body].compose(&f.placement)
    }

    /// World-aligned frame Jacobian (6×nv, linear rows first): the frame origin's linear
    /// velocity (m/s) and the frame's angular velocity (rad/s), both in world axes, are
    /// `out * v`. `out` must be 6×nv (see [`Data::new_jacobian`]); every entry is written.
    pub fn frame_jacobian(&self, model: &Model, frame: FrameId, out: &mut Matrix6xX<f64>) {
        let f = &model.frames[frame.0];
        let p = self.frame_pose(model, frame).translation;
        out.fill(0.0);
        for &d in &model.support[f.body] {
            let s = &self.subspace[d];
            let lin = s.point_velocity(&p);
            out.fixed_view_mut::<3, 1>(0, d).copy_from(&lin);
            out.fixed_view_mut::<3, 1>(3, d).copy_from(&s.ang);
        }
    }

    /// Row `row` (0–2 linear x, y, z; 3–5 angular) of [`Data::frame_jacobian`] into `out`
    /// (length nv; every entry written): e.g. the world-z row of a contact Jacobian, which
    /// is all the contact-force estimate needs (eq. 3.27), for the cost of one row.
    /// Returns `false` (and leaves `out` unchanged) for `row > 5` or `out.len() != nv`.
    pub fn frame_jacobian_row(
        &self,
        model: &Model,
        frame: FrameId,
        row: usize,
        out: &mut [f64],
    ) -> bool {
        if row > 5 || out.len() != model.nv {
            return false;
        }
        let f = &model.frames[frame.0];
        let p = self.frame_pose(model, frame).translation;
        out.fill(0.0);
        for &d in &model.support[f.body] {
            let s = &self.subspace[d];
            out[d] = if row < 3 {
                s.point_velocity(&p)[row]
            } else {
                s.ang[row - 3]
            };
        }
        true
    }

    /// A zeroed 6×nv matrix to pass to the Jacobian functions (allocates: call once).
    pub fn new_jacobian(model: &Model) -> Matrix6xX<f64> {
        Matrix6xX::zeros(model.nv)
    }

    /// World-aligned twist of a frame: `[linear velocity of its origin (m/s); angular
    /// velocity (rad/s)]`, world axes.
    pub fn frame_velocity(&self, model: &Model, frame: FrameId) -> Vector6<f64> {
        let f = &model.frames[frame.0];
        let p = self.frame_pose(model, frame).translation;
        let v = &self.vel[f.body];
        Motion::new(v.point_velocity(&p), v.ang).to_vector6()
    }

    /// Classical `J̇ v` of a frame (the `J̇ q̇` of eq. 2.7 and 3.5), world-aligned: the frame
    /// origin's linear acceleration
    /// (m/s²) and the angular acceleration (rad/s²) at zero joint acceleration, including the
    /// centripetal term `ω × ṗ`.
    pub fn frame_jdot_v(&self, model: &Model, frame: FrameId) -> Vector6<f64> {
        let f = &model.frames[frame.0];
        let p = self.frame_pose(model, frame).translation;
        let v = &self.vel[f.body];
        let a = &self.acc_bias[f.body];
        let pdot = v.point_velocity(&p);
        let lin = a.point_velocity(&p) + v.ang.cross(&pdot);
        Motion::new(lin, a.ang).to_vector6()
    }

    /// [`Data::frame_pose`], [`Data::frame_velocity`] and [`Data::frame_jdot_v`] of `frame`
    /// at once, the pose evaluated once (the same numbers as the three calls).
    pub fn frame_motion(&self, model: &Model, frame: FrameId) -> FrameMotion {
        let f = &model.frames[frame.0];
        let pose = self.pose[f.body].compose(&f.placement);
        let p = pose.translation;
        let v = &self.vel[f.body];
        let a = &self.acc_bias[f.body];
        let pdot = v.point_velocity(&p);
        let lin = a.point_velocity(&p) + v.ang.cross(&pdot);
        FrameMotion {
            pose,
            velocity: Motion::new(pdot, v.ang).to_vector6(),
            jdot_v: Motion::new(lin, a.ang).to_vector6(),
        }
    }

    /// Pose of frame `b` in frame `a` (`a_T_b`), e.g. a contact frame in the base link.
    pub fn relative_pose(&self, model: &Model, a: FrameId, b: FrameId) -> Se3 {
        self.frame_pose(model, a)
            .inverse_compose(&self.frame_pose(model, b))
    }

    /// Relative Jacobian `J_i` of eq. 3.5 (`ẋ_i = J_i q̇`, base link → contact): the 6×nv
    /// Jacobian of frame `b` with respect to frame `a`, expressed in `a`:
    /// `out * v = [d/dt (ᵃp_b); ᵃω_ab]`, the velocity of b's origin in a's coordinates and
    /// b's angular velocity relative to a, in a's axes. Columns of DOFs shared by both
    /// chains (the floating base) are exactly zero. `out` must be 6×nv.
    pub fn relative_jacobian(
        &self,
        model: &Model,
        a: FrameId,
        b: FrameId,
        out: &mut Matrix6xX<f64>,
    ) {
        let fa = &model.frames[a.0];
        let fb = &model.frames[b.0];
        let ra_t = self.frame_pose(model, a).rotation.transpose();
        let pb = self.frame_pose(model, b).translation;
        out.fill(0.0);
        // ṗ_rel = R_aᵀ (ṗ_b − ṗ_a − ω_a × (p_b − p_a)): a DOF moving frame a contributes the
        // velocity of a's body field at p_b, with the opposite sign.
        let sa = &model.support[fa.body];
        let sb = &model.support[fb.body];
        let (mut ia, mut ib) = (0, 0);
        // Merge the two ascending supports so shared DOFs are skipped exactly.
        while ia < sa.len() || ib < sb.len() {
            let da = sa.get(ia).copied().unwrap_or(usize::MAX);
            let db = sb.get(ib).copied().unwrap_or(usize::MAX);
            let (d, sign) = if da == db {
                ia += 1;
                ib += 1;
                continue;
            } else if db < da {
                ib += 1;
                (db, 1.0)
            } else {
                ia += 1;
                (da, -1.0)
            };
            let s = &self.subspace[d];
            let lin = ra_t * s.point_velocity(&pb) * sign;
            let ang = ra_t * s.ang * sign;
            out.fixed_view_mut::<3, 1>(0, d).copy_from(&lin);
            out.fixed_view_mut::<3, 1>(3, d).copy_from(&ang);
        }
    }

    /// [`Data::relative_jacobian`] restricted to the DOFs of `chain` (from [`Model::chain`]):
    /// column `k` of `out` (6 × `chain.len()`) is column `chain.dofs()[k]` of the full
    /// 6×nv relative Jacobian of `chain.to_frame()` with respect to `chain.from_frame()`,
    /// expressed in the latter — the same numbers, without the n_v − k zero columns.
    /// Returns `false` (and leaves `out` unchanged) if `out` does not have `chain.len()`
    /// columns.
    pub fn relative_jacobian_compact(
        &self,
        model: &Model,
        chain: &FrameChain,
        out: &mut Matrix6xX<f64>,
    ) -> bool {
        let pa = self.frame_pose(model, chain.a);
        let pb = self.frame_pose(model, chain.b);
        self.relative_jacobian_compact_at(chain, &pa, &pb, out)
    }

    /// [`Data::relative_jacobian_compact`] with the two frames' poses already at hand
    /// (`pose_a`, `pose_b`: [`Data::frame_pose`] of `chain.from_frame()` and
    /// `chain.to_frame()` in this state, e.g. from [`Data::frame_motion`]), so a caller that
    /// needs them anyway does not evaluate them twice. Returns `false` (and leaves `out`
    /// unchanged) if `out` does not have `chain.len()` columns.
    pub fn relative_jacobian_compact_at(
        &self,
        chain: &FrameChain,
        pose_a: &Se3,
        pose_b: &Se3,
        out: &mut Matrix6xX<f64>,
    ) -> bool {
        if out.ncols() != chain.dofs.len() {
            return false;
        }
        let ra_t = pose_a.rotation.transpose();
        let pb = pose_b.translation;
        for (k, (&d, &sign)) in chain.dofs.iter().zip(&chain.signs).enumerate() {
            let s = &self.subspace[d];
            let lin = ra_t * s.point_velocity(&pb) * sign;
            let ang = ra_t * s.ang * sign;
            out.fixed_view_mut::<3, 1>(0, k).copy_from(&lin);
            out.fixed_view_mut::<3, 1>(3, k).copy_from(&ang);
        }
        true
    }

    /// [`Data::j_minv_jt`] for a compact Jacobian of `chain` (6 × `chain.len()`, columns in
    /// `chain.dofs()` order, as [`Data::relative_jacobian_compact`] gives): `J M⁻¹ Jᵀ`, the
    /// inverse of the operational-space inertia of eq. 3.11, as `Yᵀ D⁻¹ Y` with
    /// `Y = L⁻ᵀ Jᵀ`. `Y` is non-zero only on the chain's DOFs and their ancestors, so the
    /// work is that of the chain, not of n_v; the result is the one of the full product.
    /// Returns `false` (and leaves `out` unchanged) if `M` is not factorised or `jac` does not
    /// have `chain.len()` columns.
    pub fn j_minv_jt_compact(
        &mut self,
        model: &Model,
        chain: &FrameChain,
        jac: &Matrix6xX<f64>,
        out: &mut Matrix6<f64>,
    ) -> bool {
        self.j_minv_jt_compact_impl(model, chain, jac, None, out)
    }

    /// [`Data::j_minv_jt_compact`] and, in the same pass, `J M⁻¹ b` (into `jminv_b`) from
    /// `z = L⁻ᵀ b` of [`Data::solve_lt_in_place`] (length nv): `J M⁻¹ b = Yᵀ D⁻¹ z` with the
    /// same `Y = L⁻ᵀ Jᵀ`, which is non-zero only on the chain's closure, so the product costs
    /// the chain's few DOFs. E.g. `J M⁻¹ C q̇` of eq. 3.13 for each leg from one half-solve.
    /// Returns `false` (and leaves both outputs unchanged) if `M` is not factorised, `jac`
    /// does not have `chain.len()` columns or `z` not nv entries.
    pub fn j_minv_jt_compact_with(
        &mut self,
        model: &Model,
        chain: &FrameChain,
        jac: &Matrix6xX<f64>,
        z: &[f64],
        out: &mut Matrix6<f64>,
        jminv_b: &mut Vector6<f64>,
    ) -> bool {
        if z.len() != model.nv {
            return false;
        }
        self.j_minv_jt_compact_impl(model, chain, jac, Some((z, jminv_b)), out)
    }

    fn j_minv_jt_compact_impl(
        &mut self,
        model: &Model,
        chain: &FrameChain,
        jac: &Matrix6xX<f64>,
        bias: Option<(&[f64], &mut Vector6<f64>)>,
        out: &mut Matrix6<f64>,
    ) -> bool {
        if !self.factorized || jac.ncols() != chain.dofs.len() {
            return false;
        }
        // Y = Jᵀ on the closure, stored per closure member as 6 contiguous entries (the six
        // Jacobian rows), so that each update below is one 6-wide operation.
        let m = chain.closure.len();
        let (y, _) = self.scratch_v6.as_mut_slice()[..m * 6].as_chunks_mut::<6>();
        y.fill([0.0; 6]);
        for (k, &lk) in chain.dof_local.iter().enumerate() {
            y[lk].copy_from_slice(jac.column(k).as_slice());
        }
        let h = self.ltdl.as_slice();
        // Y ← L⁻ᵀ Y: a DOF only feeds its ancestors, which the closure holds (descending)
        for li in (0..m).rev() {
            let yi = y[li];
            for &(lj, off) in &chain.anc[chain.anc_start[li]..chain.anc_start[li + 1]] {
                let l = h[off];
                for (yjr, yir) in y[lj].iter_mut().zip(yi) {
                    *yjr -= l * yir;
                }
            }
        }
        // out = Yᵀ D⁻¹ Y over the closure (symmetric: upper triangle, mirrored)
        let mut acc = [[0.0f64; 6]; 6];
        // (a full square rank-1 update per closure member: fixed loops, no branches; only
        // its upper triangle is used, mirrored, so `out` is exactly symmetric)
        for (li, &k) in chain.closure.iter().enumerate() {
            let dinv = 1.0 / h[model.path_start[k + 1] - 1];
            let yk = y[li];
            for (row, ykr) in acc.iter_mut().zip(yk) {
                let yr = ykr * dinv;
                for (a, ykc) in row.iter_mut().zip(yk) {
                    *a += yr * ykc;
                }
            }
        }
        for r in 0..6 {
            for c in r..6 {
                out[(r, c)] = acc[r][c];
                out[(c, r)] = acc[r][c];
            }
        }
        if let Some((z, jminv_b)) = bias {
            let mut jb = [0.0f64; 6];
            for (li, &k) in chain.closure.iter().enumerate() {
                let zk = z[k] / h[model.path_start[k + 1] - 1];
                for (b, ykr) in jb.iter_mut().zip(&y[li]) {
                    *b += ykr * zk;
                }
            }
            *jminv_b = Vector6::from(jb);
        }
        true
    }

    /// Relative twist of frame `b` with respect to frame `a`, in `a`:
    /// `[d/dt (ᵃp_b) (m/s); ᵃω_ab (rad/s)]` (equal to the relative Jacobian times `v`).
    pub fn relative_twist(&self, model: &Model, a: FrameId, b: FrameId) -> Vector6<f64> {
        let fa = &model.frames[a.0];
        let fb = &model.frames[b.0];
        let ra_t = self.frame_pose(model, a).rotation.transpose();
        let pb = self.frame_pose(model, b).translation;
        let va = &self.vel[fa.body];
        let vb = &self.vel[fb.body];
        let lin = ra_t * (vb.point_velocity(&pb) - va.point_velocity(&pb));
        let ang = ra_t * (vb.ang - va.ang);
        Motion::new(lin, ang).to_vector6()
    }
}
