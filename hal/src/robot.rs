//! The joint list of a robot, read from its URDF (names, limits) — what a HAL announces — and
//! the position-hold gains of its joints, read from the robot's gains file (`motor_pd` of
//! `config/robots/<robot>/<robot>.yaml`), which the HAL uses in HAL hold.

use crate::timeout::HoldGains;
use chiron_ipc_types::{JOINT_NAME_LEN, JointInfo, MAX_JOINTS};
use std::path::Path;

/// Why a robot description could not be used by a HAL.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF could not be read or parsed.
    #[error("{path}: cannot read URDF: {reason}")]
    Urdf {
        /// File.
        path: String,
        /// Parser message.
        reason: String,
    },
    /// A joint type the HAL cannot drive.
    #[error(
        "{path}: joint '{joint}' has type {kind}, which a HAL cannot drive (revolute, continuous, prismatic, fixed and one floating root are supported)"
    )]
    UnsupportedJoint {
        /// File.
        path: String,
        /// Joint name.
        joint: String,
        /// Joint type.
        kind: String,
    },
    /// A joint's `<limit>` no consumer can clamp with (found by fuzzing: an inverted pair made
    /// the dummy HAL panic in `f64::clamp`).
    #[error("{path}: joint '{joint}': {reason}")]
    BadLimit {
        /// File.
        path: String,
        /// Joint name.
        joint: String,
        /// What is wrong.
        reason: String,
    },
    /// The robot gains file is malformed.
    #[error("{path}: {field}: {reason}")]
    Gains {
        /// File.
        path: String,
        /// The field at fault (`motor_pd.<key>`).
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// Too many joints or a name too long for the message format.
    #[error("{path}: {reason}")]
    Capacity {
        /// File.
        path: String,
        /// What overflowed.
        reason: String,
    },
}

/// The actuated joints of a URDF, in file order: revolute, continuous (unbounded) and
/// prismatic; fixed joints and the floating root joint are skipped.
pub fn joints_from_urdf_str(urdf: &str, origin: &str) -> Result<Vec<JointInfo>, RobotError> {
    let robot = urdf_rs::read_from_string(urdf).map_err(|e| RobotError::Urdf {
        path: origin.to_string(),
        reason: e.to_string(),
    })?;
    let mut out = Vec::new();
    for j in &robot.joints {
        let (lo, hi) = match j.joint_type {
            urdf_rs::JointType::Fixed | urdf_rs::JointType::Floating => continue,
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic => {
                // a NaN bound is read as "none" (as the daemon's model loader reads it); an
                // inverted pair is refused: every consumer clamps to [lower, upper], and
                // `f64::clamp` panics on inverted or NaN bounds
                let lo = if j.limit.lower.is_nan() {
                    f64::NEG_INFINITY
                } else {
                    j.limit.lower
                };
                let hi = if j.limit.upper.is_nan() {
                    f64::INFINITY
                } else {
                    j.limit.upper
                };
                if lo > hi {
                    return Err(RobotError::BadLimit {
                        path: origin.to_string(),
                        joint: j.name.clone(),
                        reason: format!("lower limit {lo} is above upper limit {hi}"),
                    });
                }
                (lo, hi)
            }
            urdf_rs::JointType::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
            ref other => {
                return Err(RobotError::UnsupportedJoint {
                    path: origin.to_string(),
                    joint: j.name.clone(),
                    kind: format!("{other:?}"),
                });
            }
        };
        if j.name.len() > JOINT_NAME_LEN {
            return Err(RobotError::Capacity {
                path: origin.to_string(),
                reason: format!(
                    "joint name '{}' is longer than {JOINT_NAME_LEN} bytes",
                    j.name
                ),
            });
        }
        if j.limit.effort.is_nan() || j.limit.effort < 0.0 {
            return Err(RobotError::BadLimit {
                path: origin.to_string(),
                joint: j.name.clone(),
                reason: format!(
                    "effort limit {} must be >= 0 (0 or absent: no limit)",
                    j.limit.effort
                ),
            });
        }
        let velocity = if j.limit.velocity > 0.0 {
            j.limit.velocity
        } else {
            f64::INFINITY
        };
        let info = JointInfo::new(&j.name, lo, hi, velocity, j.limit.effort).ok_or_else(|| {
            RobotError::Capacity {
                path: origin.to_string(),
                reason: format!("joint name '{}' cannot be encoded", j.name),
            }
        })?;
        out.push(info);
    }
    if out.len() > MAX_JOINTS {
        return Err(RobotError::Capacity {
            path: origin.to_string(),
            reason: format!(
                "{} actuated joints, the message format carries at most {MAX_JOINTS}",
                out.len()
            ),
        });
    }
    Ok(out)
}

/// [`joints_from_urdf_str`] on a file.
pub fn joints_from_urdf_file(path: &Path) -> Result<Vec<JointInfo>, RobotError> {
    let text = std::fs::read_to_string(path).map_err(|e| RobotError::Urdf {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    joints_from_urdf_str(&text, &path.display().to_string())
}

/// The joints of the URDF file `path`, or of the built-in robot ([`crate::defaults`]) when
/// there is none: what a HAL's `--urdf` flag selects.
pub fn joints_from_urdf(path: Option<&Path>) -> Result<Vec<JointInfo>, RobotError> {
    use crate::defaults::{DEFAULT_URDF, DEFAULT_URDF_ORIGIN};
    match path {
        Some(p) => joints_from_urdf_file(p),
        None => joints_from_urdf_str(DEFAULT_URDF, DEFAULT_URDF_ORIGIN),
    }
}

/// Position-hold gains per joint (joint order) from the `motor_pd` table of a robot file
/// (`joint-name-or-glob: [kp N·m/rad, kd N·m·s/rad]`, CENTAURO's `centauro.yaml` format).
/// An exact joint name wins, else the first matching pattern in file order (the rule the
/// daemon's homing uses, so HAL hold and homing use the same gains). A joint no entry matches
/// gets `None` (damping only in HAL hold). Other top-level keys are ignored: the file is shared.
pub fn hold_gains_from_yaml(
    text: &str,
    origin: &str,
    joints: &[JointInfo],
) -> Result<Vec<Option<HoldGains>>, RobotError> {
    let err = |field: &str, reason: String| RobotError::Gains {
        path: origin.to_string(),
        field: field.to_string(),
        reason,
    };
    let doc: serde_yaml::Value =
        serde_yaml::from_str(text).map_err(|e| err("(document)", e.to_string()))?;
    let mut rows: Vec<(String, HoldGains)> = Vec::new();
    match doc.get("motor_pd") {
        None => {}
        Some(serde_yaml::Value::Mapping(map)) => {
            for (k, v) in map {
                let key = k.as_str().ok_or_else(|| {
                    err("motor_pd", "keys must be joint names or patterns".into())
                })?;
                let field = format!("motor_pd.{key}");
                let pair = v
                    .as_sequence()
                    .filter(|s| s.len() == 2)
                    .ok_or_else(|| err(&field, "expected [kp, kd]".into()))?;
                let kp = pair[0].as_f64();
                let kd = pair[1].as_f64();
                match (kp, kd) {
                    (Some(kp), Some(kd))
                        if kp.is_finite() && kd.is_finite() && kp >= 0.0 && kd >= 0.0 =>
                    {
                        rows.push((key.to_string(), HoldGains { kp, kd }))
                    }
                    _ => {
                        return Err(err(
                            &field,
                            "gains must be finite numbers >= 0 (kp N·m/rad, kd N·m·s/rad)".into(),
                        ));
                    }
                }
            }
        }
        Some(_) => return Err(err("motor_pd", "must be a mapping".into())),
    }
    Ok(joints
        .iter()
        .map(|j| {
            rows.iter()
                .find(|(k, _)| k == j.name())
                .or_else(|| rows.iter().find(|(k, _)| glob_match(k, j.name())))
                .map(|(_, g)| *g)
        })
        .collect())
}

/// Matches `name` against `pattern`, where `*` stands for any (possibly empty) substring and
/// `?` for any one character.
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    // Iterative wildcard matching with one backtrack point (the last `*`).
    let (mut i, mut j) = (0usize, 0usize);
    let mut star: Option<(usize, usize)> = None;
    while j < n.len() {
        if i < p.len() && (p[i] == '?' || p[i] == n[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some((i, j));
            i += 1;
        } else if let Some((si, sj)) = star {
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

#[cfg(test)]
mod tests {
    use super::*;

    const URDF: &str = r#"<robot name="r">
      <link name="a"/><link name="b"/><link name="c"/><link name="d"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="2" effort="30" velocity="4"/></joint>
      <joint name="fixed" type="fixed"><parent link="b"/><child link="c"/></joint>
      <joint name="wheel" type="continuous"><parent link="c"/><child link="d"/><limit effort="10" velocity="20"/></joint>
    </robot>"#;

    #[test]
    fn actuated_joints_in_order_with_limits() {
        let j = joints_from_urdf_str(URDF, "t.urdf").unwrap();
        assert_eq!(j.len(), 2);
        assert_eq!(j[0].name(), "j1");
        assert_eq!(
            (j[0].position_min, j[0].position_max, j[0].effort_max),
            (-1.0, 2.0, 30.0)
        );
        assert_eq!(j[1].name(), "wheel");
        assert!(j[1].position_max.is_infinite());
    }

    #[test]
    fn unsupported_joint_is_named() {
        let bad = URDF.replace("type=\"continuous\"", "type=\"planar\"");
        let e = joints_from_urdf_str(&bad, "t.urdf")
            .unwrap_err()
            .to_string();
        assert!(e.contains("wheel") && e.contains("t.urdf"), "{e}");
    }

    #[test]
    fn malformed_xml_names_the_file() {
        let e = joints_from_urdf_str("<robot name=", "bad.urdf")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("bad.urdf"), "{e}");
    }

    #[test]
    fn hold_gains_of_the_built_in_robot() {
        let joints = joints_from_urdf_str(crate::defaults::DEFAULT_URDF, "centauro.urdf").unwrap();
        let g = hold_gains_from_yaml(
            crate::defaults::DEFAULT_ROBOT_YAML,
            "centauro.yaml",
            &joints,
        )
        .unwrap();
        let by = |n: &str| g[joints.iter().position(|j| j.name() == n).unwrap()];
        assert_eq!(
            by("knee_pitch_2"),
            Some(HoldGains {
                kp: 3000.0,
                kd: 30.0
            })
        );
        assert_eq!(
            by("ankle_yaw_4"),
            Some(HoldGains {
                kp: 300.0,
                kd: 10.0
            })
        );
        assert_eq!(by("j_wheel_1"), Some(HoldGains { kp: 0.0, kd: 30.0 }));
        assert_eq!(by("j_arm2_6"), Some(HoldGains { kp: 100.0, kd: 5.0 }));
        assert!(g.iter().all(Option::is_some), "every joint has hold gains");
    }

    #[test]
    fn hold_gains_exact_name_wins_and_unmatched_joints_get_none() {
        let joints = joints_from_urdf_str(URDF, "t.urdf").unwrap();
        let g = hold_gains_from_yaml("motor_pd:\n  j*: [1, 2]\n  j1: [3, 4]\n", "r.yaml", &joints)
            .unwrap();
        assert_eq!(g, vec![Some(HoldGains { kp: 3.0, kd: 4.0 }), None]);
        let e = hold_gains_from_yaml("motor_pd:\n  j1: [1, -2]\n", "r.yaml", &joints)
            .unwrap_err()
            .to_string();
        assert!(e.contains("r.yaml") && e.contains("motor_pd.j1"), "{e}");
        assert_eq!(
            hold_gains_from_yaml("other: 1\n", "r.yaml", &joints).unwrap(),
            vec![None, None]
        );
    }

    #[test]
    fn glob_patterns() {
        assert!(glob_match("j_arm*_1", "j_arm2_1"));
        assert!(!glob_match("j_arm*_1", "j_arm2_2"));
        assert!(glob_match("hip_yaw_*", "hip_yaw_4"));
        assert!(glob_match("*", ""));
        assert!(glob_match("*", "anything"));
        assert!(glob_match("a*b*c", "aXbYbc"));
        assert!(glob_match("torso_yaw", "torso_yaw"));
        assert!(!glob_match("torso_yaw", "torso_yaw2"));
        assert!(glob_match("j?", "j1"));
    }
}
