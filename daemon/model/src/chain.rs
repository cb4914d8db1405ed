//! The DOFs that move one frame relative to another — the non-zero columns of a relative
//! Jacobian — resolved once, so that the per-cycle leg quantities (`J`, `J M⁻¹ Jᵀ`, `J v`,
//! `Jᵀ F`) work on those few columns instead of all n_v (a CENTAURO leg: 5 of 43).

use crate::model::{FrameId, Model};

/// The chain of DOFs between frame `a` and frame `b` of a model (see [`Model::chain`]).
///
/// Built once (allocates); the [`crate::Data`] methods that take it allocate nothing.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameChain {
    pub(crate) a: FrameId,
    pub(crate) b: FrameId,
    /// DOFs in the support of exactly one of the two frames, ascending: the structural
    /// non-zero columns of the relative Jacobian of `b` with respect to `a`.
    pub(crate) dofs: Vec<usize>,
    /// +1 for a DOF that moves `b`, −1 for one that moves `a`.
    pub(crate) signs: Vec<f64>,
    /// `dofs` and all their ancestor DOFs, ascending: where `L⁻ᵀ Jᵀ` can be non-zero.
    pub(crate) closure: Vec<usize>,
    /// For closure member `k` (local index), `anc[anc_start[k]..anc_start[k + 1]]` lists its
    /// ancestors as (local index, offset of `L[k, ancestor]` in the factor's packed
    /// storage): the back-substitution of `L⁻ᵀ` as a flat list.
    pub(crate) anc: Vec<(usize, usize)>,
    pub(crate) anc_start: Vec<usize>,
    /// For each chain DOF, its local index in `closure`.
    pub(crate) dof_local: Vec<usize>,
}

impl FrameChain {
    /// The frame the chain starts at (Jacobians are expressed in it).
    pub fn from_frame(&self) -> FrameId {
        self.a
    }

    /// The frame the chain ends at.
    pub fn to_frame(&self) -> FrameId {
        self.b
    }

    /// The chain's DOFs (indices into `v`), ascending: column `k` of a compact Jacobian
    /// ([`crate::Data::relative_jacobian_compact`]) is column `dofs()[k]` of the full one.
    pub fn dofs(&self) -> &[usize] {
        &self.dofs
    }

    /// Number of DOFs in the chain (columns of a compact Jacobian).
    pub fn len(&self) -> usize {
        self.dofs.len()
    }

    /// Whether no DOF moves `b` relative to `a` (e.g. two frames on one body).
    pub fn is_empty(&self) -> bool {
        self.dofs.is_empty()
    }
}

impl Model {
    /// The DOFs that move frame `b` relative to frame `a` (the symmetric difference of their
    /// supports): the non-zero columns of [`crate::Data::relative_jacobian`]`(a, b)`.
    /// Allocates: call once, at set-up.
    pub fn chain(&self, a: FrameId, b: FrameId) -> FrameChain {
        let sa = &self.support[self.frames[a.0].body];
        let sb = &self.support[self.frames[b.0].body];
        let mut dofs = Vec::new();
        let mut signs = Vec::new();
        for d in 0..self.nv {
            match (sa.contains(&d), sb.contains(&d)) {
                (false, true) => {
                    dofs.push(d);
                    signs.push(1.0);
                }
                (true, false) => {
                    dofs.push(d);
                    signs.push(-1.0);
                }
                _ => {}
            }
        }
        let mut mark = vec![false; self.nv];
        for &d in &dofs {
            mark[d] = true;
            for &e in &self.dof_ancestors[d] {
                mark[e] = true;
            }
        }
        let closure: Vec<usize> = (0..self.nv).filter(|&d| mark[d]).collect();
        let local = |d: usize| closure.iter().position(|&c| c == d).unwrap_or(0);
        let mut anc = Vec::new();
        let mut anc_start = vec![0];
        for &k in &closure {
            for &e in &self.dof_ancestors[k] {
                // the factor keeps L[k, e] at (row e, column k): offset k·nv + e
                // L[k, e] in the packed factor: row k of `path`, at e's position in it
                let lo = self.path_start[k];
                let pos = self.path[lo..self.path_start[k + 1]]
                    .iter()
                    .position(|&x| x == e)
                    .unwrap_or(0);
                anc.push((local(e), lo + pos));
            }
            anc_start.push(anc.len());
        }
        let dof_local = dofs.iter().map(|&d| local(d)).collect();
        FrameChain {
            a,
            b,
            dofs,
            signs,
            closure,
            anc,
            anc_start,
            dof_local,
        }
    }
}
