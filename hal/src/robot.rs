//! The joint list of a robot, read from its URDF (names, limits) — what a HAL announces.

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
                (j.limit.lower, j.limit.upper)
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
}
