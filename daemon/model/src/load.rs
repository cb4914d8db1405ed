//! URDF → [`Model`]: validation, tree construction, fixed-joint merging.

use std::collections::HashMap;

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use urdf_rs::JointType;

use crate::error::{ModelError, ModelErrorKind};
use crate::model::{BASE_V_NAMES, BaseKind, Body, Frame, Joint, JointKind, LoadOptions, Model};
use crate::spatial::{Se3, SpatialInertia, skew};

const KNOWN_JOINT_TYPES: [&str; 7] = [
    "revolute",
    "continuous",
    "prismatic",
    "fixed",
    "floating",
    "planar",
    "spherical",
];

/// Checks a moving joint's `<limit>`: `lower <= upper` (for revolute and prismatic joints;
/// a NaN bound is read as "none"), and an effort and a velocity limit that are not NaN nor
/// negative. Every consumer clamps positions to `[lower, upper]` and torques to
/// `[-effort, effort]` (`f64::clamp` panics on inverted bounds), so an inverted or NaN limit
/// is refused here, naming the joint, instead of panicking later.
fn check_limits(raw: &urdf_rs::Joint) -> Result<(), ModelErrorKind> {
    let bad = |reason: String| ModelErrorKind::BadLimit {
        joint: raw.name.clone(),
        reason,
    };
    let l = &raw.limit;
    if matches!(raw.joint_type, JointType::Revolute | JointType::Prismatic) && l.lower > l.upper {
        return Err(bad(format!(
            "lower limit {} is above upper limit {}",
            l.lower, l.upper
        )));
    }
    if matches!(
        raw.joint_type,
        JointType::Fixed | JointType::Floating | JointType::Planar | JointType::Spherical
    ) {
        return Ok(());
    }
    if l.effort.is_nan() || l.effort < 0.0 {
        return Err(bad(format!(
            "effort limit {} must be >= 0 (0 or absent: no limit)",
            l.effort
        )));
    }
    if l.velocity.is_nan() || l.velocity < 0.0 {
        return Err(bad(format!(
            "velocity limit {} must be >= 0 (0 or absent: no limit)",
            l.velocity
        )));
    }
    Ok(())
}

/// Finds a top-level `<joint>` whose `type` is not a URDF joint type, so the error can name
/// the joint (urdf-rs's own message names only the word). Returns `Ok(())` when the text
/// is not well-formed XML: urdf-rs reports that better.
fn prescan_joint_types(text: &str) -> Result<(), ModelErrorKind> {
    use quick_xml::events::Event;
    let mut reader = quick_xml::Reader::from_str(text);
    let mut depth = 0usize;
    loop {
        let event = match reader.read_event() {
            Ok(e) => e,
            Err(_) => return Ok(()),
        };
        let (start, is_empty) = match &event {
            Event::Start(s) => (Some(s), false),
            Event::Empty(s) => (Some(s), true),
            Event::End(_) => {
                depth = depth.saturating_sub(1);
                (None, false)
            }
            Event::Eof => return Ok(()),
            _ => (None, false),
        };
        if let Some(s) = start {
            // Depth 1 is a direct child of <robot>; <transmission> also has <joint> children.
            if depth == 1 && s.local_name().as_ref() == b"joint" {
                let mut name = String::new();
                let mut kind = None;
                for attr in s.attributes().flatten() {
                    let value = attr
                        .unescape_value()
                        .map(|v| v.into_owned())
                        .unwrap_or_default();
                    match attr.key.as_ref() {
                        b"name" => name = value,
                        b"type" => kind = Some(value),
                        _ => {}
                    }
                }
                match kind {
                    Some(k) if KNOWN_JOINT_TYPES.contains(&k.as_str()) => {}
                    Some(k) => {
                        return Err(ModelErrorKind::UnsupportedJointType {
                            joint: name,
                            kind: k,
                        });
                    }
                    None => {
                        return Err(ModelErrorKind::UnsupportedJointType {
                            joint: name,
                            kind: "(missing type attribute)".to_owned(),
                        });
                    }
                }
            }
            if !is_empty {
                depth += 1;
            }
        }
    }
}

fn validate_inertial(link: &urdf_rs::Link) -> Result<SpatialInertia, ModelErrorKind> {
    let inertial = &link.inertial;
    let mass = inertial.mass.value;
    if !mass.is_finite() || mass < 0.0 {
        return Err(ModelErrorKind::BadMass {
            link: link.name.clone(),
            mass,
        });
    }
    if mass == 0.0 {
        // Massless links (frames, sensor mounts) carry no inertia; whatever inertia tensor
        // they list is ignored.
        return Ok(SpatialInertia::zero());
    }
    let i = &inertial.inertia;
    let m = Matrix3::new(
        i.ixx, i.ixy, i.ixz, //
        i.ixy, i.iyy, i.iyz, //
        i.ixz, i.iyz, i.izz,
    );
    let bad = |reason: String| ModelErrorKind::BadInertia {
        link: link.name.clone(),
        reason,
    };
    if m.iter().any(|x| !x.is_finite()) {
        return Err(bad("an entry is not finite".to_owned()));
    }
    let origin = &inertial.origin;
    if origin
        .xyz
        .iter()
        .chain(origin.rpy.iter())
        .any(|x| !x.is_finite())
    {
        return Err(bad("the inertial origin is not finite".to_owned()));
    }
    let eig = SymmetricEigen::new(m).eigenvalues;
    let scale = eig.iter().fold(0.0_f64, |a, &b| a.max(b.abs()));
    let tol = 1e-9 * scale + 1e-15;
    let (a, b, c) = (eig[0], eig[1], eig[2]);
    if a < -tol || b < -tol || c < -tol {
        return Err(bad(format!(
            "not positive semi-definite (principal moments {a:.6e}, {b:.6e}, {c:.6e} kg·m²)"
        )));
    }
    if a + b < c - tol || a + c < b - tol || b + c < a - tol {
        return Err(bad(format!(
            "principal moments {a:.6e}, {b:.6e}, {c:.6e} kg·m² break the triangle inequality"
        )));
    }
    let frame = Se3::from_xyz_rpy(*origin.xyz, *origin.rpy);
    // The inertia is given about the centre of mass, in the inertial frame's axes.
    let local = SpatialInertia::from_com(mass, Vector3::zeros(), m);
    Ok(local.transformed(&frame))
}

struct UJoint<'a> {
    raw: &'a urdf_rs::Joint,
    parent: usize,
    child: usize,
}

pub(crate) fn build(text: &str, source: &str, options: &LoadOptions) -> Result<Model, ModelError> {
    let err = |kind| ModelError::new(source, kind);
    prescan_joint_types(text).map_err(err)?;
    let robot =
        urdf_rs::read_from_string(text).map_err(|e| err(ModelErrorKind::Parse(e.to_string())))?;
    if robot.links.is_empty() {
        return Err(err(ModelErrorKind::NoLinks));
    }

    // Links.
    let mut link_index: HashMap<&str, usize> = HashMap::new();
    let mut inertias = Vec::with_capacity(robot.links.len());
    for (k, link) in robot.links.iter().enumerate() {
        if link_index.insert(link.name.as_str(), k).is_some() {
            return Err(err(ModelErrorKind::DuplicateLink(link.name.clone())));
        }
        inertias.push(validate_inertial(link).map_err(err)?);
    }

    // Joints.
    let mut joint_names: HashMap<&str, ()> = HashMap::new();
    let mut joints: Vec<UJoint<'_>> = Vec::with_capacity(robot.joints.len());
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for raw in &robot.joints {
        if joint_names.insert(raw.name.as_str(), ()).is_some() {
            return Err(err(ModelErrorKind::DuplicateJoint(raw.name.clone())));
        }
        let lookup = |link: &str, role: &'static str| {
            link_index.get(link).copied().ok_or_else(|| {
                err(ModelErrorKind::MissingLink {
                    joint: raw.name.clone(),
                    link: link.to_owned(),
                    role,
                })
            })
        };
        let parent = lookup(&raw.parent.link, "parent")?;
        let child = lookup(&raw.child.link, "child")?;
        match raw.joint_type {
            JointType::Planar | JointType::Spherical => {
                let kind = if raw.joint_type == JointType::Planar {
                    "planar"
                } else {
                    "spherical"
                };
                return Err(err(ModelErrorKind::UnsupportedJointType {
                    joint: raw.name.clone(),
                    kind: kind.to_owned(),
                }));
            }
            _ => {}
        }
        let o = &raw.origin;
        if o.xyz.iter().chain(o.rpy.iter()).any(|x| !x.is_finite()) {
            return Err(err(ModelErrorKind::BadOrigin(raw.name.clone())));
        }
        check_limits(raw).map_err(err)?;
        let k = joints.len();
        if let Some(first) = parent_joint[child] {
            return Err(err(ModelErrorKind::MultipleParents {
                link: raw.child.link.clone(),
                first: joints[first].raw.name.clone(),
                second: raw.name.clone(),
            }));
        }
        parent_joint[child] = Some(k);
        children[parent].push(k);
        joints.push(UJoint { raw, parent, child });
    }

    // The root, and cycles.
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&l| parent_joint[l].is_none())
        .collect();
    let link_name = |l: usize| robot.links[l].name.clone();
    let find_cycle = |start: usize| -> Vec<String> {
        // Every link has one parent: walking up from a link outside the root's tree must
        // revisit a link; that loop is the cycle.
        let mut seen = vec![false; robot.links.len()];
        let mut l = start;
        while !seen[l] {
            seen[l] = true;
            match parent_joint[l] {
                Some(j) => l = joints[j].parent,
                None => return vec![link_name(start)],
            }
        }
        let mut cycle = vec![link_name(l)];
        let mut m = joints[parent_joint[l].unwrap_or_default()].parent;
        while m != l {
            cycle.push(link_name(m));
            m = match parent_joint[m] {
                Some(j) => joints[j].parent,
                None => break,
            };
        }
        cycle.reverse();
        cycle
    };
    let root = match roots.as_slice() {
        [] => return Err(err(ModelErrorKind::Cycle(find_cycle(0)))),
        [r] => *r,
        many => {
            // Links that only sit on a cycle are not roots, but a detached extra tree is.
            return Err(err(ModelErrorKind::MultipleRoots(
                many.iter().map(|&l| link_name(l)).collect(),
            )));
        }
    };

    // Floating joints: only as the single joint leaving the root.
    let mut base_link = root;
    let mut base_placement = Se3::identity();
    let mut base_joint: Option<usize> = None;
    for (k, j) in joints.iter().enumerate() {
        if j.raw.joint_type == JointType::Floating {
            if j.parent != root || children[root].len() != 1 {
                return Err(err(ModelErrorKind::MisplacedFloatingJoint(
                    j.raw.name.clone(),
                )));
            }
            base_joint = Some(k);
        }
    }
    let floating = options.base == BaseKind::Floating;
    if let (Some(k), true) = (base_joint, floating) {
        base_link = joints[k].child;
        let o = &joints[k].raw.origin;
        base_placement = Se3::from_xyz_rpy(*o.xyz, *o.rpy);
    }

    // Depth-first traversal from the base link, merging fixed joints. The stack holds
    // (link, body it belongs to, pose of the link in that body's frame, joint that reached
    // it as a new body).
    let mut bodies: Vec<Body> = Vec::new();
    let mut out_joints: Vec<Joint> = Vec::new();
    let mut frames: Vec<Frame> = Vec::new();
    let mut visited = vec![false; robot.links.len()];
    enum Item {
        NewBody {
            link: usize,
            parent_body: usize,
            joint: usize,
            parent_pose: Se3,
        },
        Merged {
            link: usize,
            body: usize,
            pose: Se3,
        },
    }
    let nq0 = if floating { 7 } else { 0 };
    let nv0 = if floating { 6 } else { 0 };
    let mut stack: Vec<Item> = Vec::new();
    bodies.push(Body {
        name: link_name(base_link),
        parent: None,
        placement: base_placement,
        axis: Vector3::zeros(),
        axis_skew: Matrix3::zeros(),
        axis_skew2: Matrix3::zeros(),
        elementary_axis: None,
        placement_rotation_identity: false,
        kind: None,
        inertia: SpatialInertia::zero(),
        idx_v: 0,
        idx_q: 0,
        nv: nv0,
    });
    stack.push(Item::Merged {
        link: base_link,
        body: 0,
        pose: Se3::identity(),
    });
    while let Some(item) = stack.pop() {
        let (link, body, pose) = match item {
            Item::Merged { link, body, pose } => (link, body, pose),
            Item::NewBody {
                link,
                parent_body,
                joint,
                parent_pose,
            } => {
                let raw = joints[joint].raw;
                let kind = match raw.joint_type {
                    JointType::Revolute => JointKind::Revolute,
                    JointType::Continuous => JointKind::Continuous,
                    _ => JointKind::Prismatic,
                };
                let a = raw.axis.xyz;
                let axis = Vector3::new(a[0], a[1], a[2]);
                let norm = axis.norm();
                if !norm.is_finite() || norm < 1e-12 {
                    return Err(err(ModelErrorKind::BadAxis {
                        joint: raw.name.clone(),
                        axis: *a,
                    }));
                }
                let axis = axis / norm;
                let (lower, upper) = if kind == JointKind::Continuous {
                    (f64::NEG_INFINITY, f64::INFINITY)
                } else {
                    let lo = if raw.limit.lower.is_nan() {
                        f64::NEG_INFINITY
                    } else {
                        raw.limit.lower
                    };
                    let hi = if raw.limit.upper.is_nan() {
                        f64::INFINITY
                    } else {
                        raw.limit.upper
                    };
                    (lo, hi)
                };
                let ji = out_joints.len();
                let b = bodies.len();
                out_joints.push(Joint {
                    name: raw.name.clone(),
                    kind,
                    idx_q: nq0 + ji,
                    idx_v: nv0 + ji,
                    lower,
                    upper,
                    effort: raw.limit.effort,
                    velocity: raw.limit.velocity,
                    axis,
                    parent_link: raw.parent.link.clone(),
                    child_link: raw.child.link.clone(),
                });
                let s = skew(&axis);
                // The parent link may itself be welded into the parent body.
                let placement =
                    parent_pose.compose(&Se3::from_xyz_rpy(*raw.origin.xyz, *raw.origin.rpy));
                bodies.push(Body {
                    name: link_name(link),
                    parent: Some(parent_body),
                    placement_rotation_identity: placement.rotation == Matrix3::identity(),
                    placement,
                    axis,
                    axis_skew: s,
                    axis_skew2: s * s,
                    elementary_axis: elementary_axis(&axis),
                    kind: Some(kind),
                    inertia: SpatialInertia::zero(),
                    idx_v: nv0 + ji,
                    idx_q: nq0 + ji,
                    nv: 1,
                });
                (link, b, Se3::identity())
            }
        };
        visited[link] = true;
        let inertia = inertias[link].transformed(&pose);
        bodies[body].inertia.add(&inertia);
        frames.push(Frame {
            name: link_name(link),
            body,
            placement: pose,
        });
        for &k in children[link].iter().rev() {
            let j = &joints[k];
            if visited[j.child] {
                return Err(err(ModelErrorKind::Cycle(find_cycle(j.child))));
            }
            match j.raw.joint_type {
                JointType::Fixed | JointType::Floating => {
                    // A floating joint reaches here only in fixed-base mode: it is welded at
                    // its origin.
                    let o = &j.raw.origin;
                    let child_pose = pose.compose(&Se3::from_xyz_rpy(*o.xyz, *o.rpy));
                    stack.push(Item::Merged {
                        link: j.child,
                        body,
                        pose: child_pose,
                    });
                }
                _ => {
                    // A moving child: its joint placement is relative to the body frame.
                    stack.push(Item::NewBody {
                        link: j.child,
                        parent_body: body,
                        joint: k,
                        parent_pose: pose,
                    });
                }
            }
        }
    }
    if let Some(l) = (0..robot.links.len()).find(|&l| !visited[l] && l != root) {
        return Err(err(ModelErrorKind::Cycle(find_cycle(l))));
    }

    finish(source, bodies, out_joints, frames, floating, options)
}

fn finish(
    source: &str,
    bodies: Vec<Body>,
    joints: Vec<Joint>,
    frames: Vec<Frame>,
    floating: bool,
    options: &LoadOptions,
) -> Result<Model, ModelError> {
    let nv0 = if floating { 6 } else { 0 };
    let nv = nv0 + joints.len();
    let nq = if floating { 7 } else { 0 } + joints.len();
    let mut dof_parent = vec![None; nv];
    let mut support: Vec<Vec<usize>> = Vec::with_capacity(bodies.len());
    for body in &bodies {
        let mut s = match body.parent {
            Some(p) => support[p].clone(),
            None => Vec::new(),
        };
        let last_ancestor_dof = s.last().copied();
        for k in 0..body.nv {
            let d = body.idx_v + k;
            dof_parent[d] = if k == 0 {
                last_ancestor_dof
            } else {
                Some(d - 1)
            };
            s.push(d);
        }
        support.push(s);
    }
    let dof_ancestors: Vec<Vec<usize>> = (0..nv)
        .map(|k| {
            let mut a = Vec::new();
            let mut i = dof_parent[k];
            while let Some(ii) = i {
                a.push(ii);
                i = dof_parent[ii];
            }
            a
        })
        .collect();
    let mut path = Vec::new();
    let mut path_start = Vec::with_capacity(nv + 1);
    for (k, a) in dof_ancestors.iter().enumerate() {
        path_start.push(path.len());
        path.extend(a.iter().rev());
        path.push(k);
    }
    path_start.push(path.len());
    let mut v_names: Vec<String> = Vec::with_capacity(nv);
    if floating {
        v_names.extend(BASE_V_NAMES.iter().map(|s| (*s).to_owned()));
    }
    v_names.extend(joints.iter().map(|j| j.name.clone()));
    let frame_index = frames
        .iter()
        .enumerate()
        .map(|(k, f)| (f.name.clone(), k))
        .collect();
    let joint_index = joints
        .iter()
        .enumerate()
        .map(|(k, j)| (j.name.clone(), k))
        .collect();
    let total_mass = bodies.iter().map(|b| b.inertia.mass).sum();
    Ok(Model {
        source: source.to_owned(),
        bodies,
        joints,
        frames,
        frame_index,
        joint_index,
        floating,
        nq,
        nv,
        total_mass,
        gravity: options.gravity,
        dof_ancestors,
        path,
        path_start,
        support,
        v_names,
    })
}

/// `Some((k, σ))` when `axis` is exactly `σ e_k` with σ = ±1 (see `Body::elementary_axis`).
fn elementary_axis(axis: &Vector3<f64>) -> Option<(usize, f64)> {
    (0..3).find_map(|k| {
        let others_zero = (0..3).all(|i| i == k || axis[i] == 0.0);
        (others_zero && axis[k].abs() == 1.0).then_some((k, axis[k]))
    })
}

#[cfg(test)]
mod tests {
    use crate::{LoadOptions, Model, ModelErrorKind};

    fn one_joint(limit: &str) -> String {
        format!(
            r#"<robot name="r">
            <link name="a"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
            <link name="b"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
            <joint name="knee" type="revolute"><parent link="a"/><child link="b"/>
            <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>{limit}</joint></robot>"#
        )
    }

    fn load(limit: &str) -> Result<Model, crate::ModelError> {
        Model::from_urdf_str(&one_joint(limit), "inv.urdf", &LoadOptions::default())
    }

    #[test]
    fn inverted_limits_are_refused_naming_the_joint() {
        let e = load(r#"<limit lower="1.0" upper="-1.0" effort="10" velocity="1"/>"#)
            .expect_err("lower > upper must be refused");
        let msg = e.to_string();
        assert!(
            matches!(e.kind, ModelErrorKind::BadLimit { ref joint, .. } if joint == "knee"),
            "{msg}"
        );
        assert!(
            msg.starts_with("inv.urdf: ") && msg.contains("knee") && msg.contains("above"),
            "{msg}"
        );
        let e = load(r#"<limit lower="-1" upper="1" effort="-5" velocity="1"/>"#).unwrap_err();
        assert!(e.to_string().contains("effort"), "{e}");
        let e = load(r#"<limit lower="-1" upper="1" effort="5" velocity="NaN"/>"#).unwrap_err();
        assert!(e.to_string().contains("velocity"), "{e}");
        // equal bounds (a locked joint) and ordinary ones load
        let m = load(r#"<limit lower="0.5" upper="0.5" effort="10" velocity="1"/>"#).unwrap();
        assert_eq!(m.joints()[0].lower, 0.5);
        assert!(load(r#"<limit lower="-1" upper="1" effort="10" velocity="1"/>"#).is_ok());
    }
}
