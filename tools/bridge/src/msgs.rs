//! The ROS 2 message types the bridge publishes and subscribes, their rmw_zenoh type names and
//! RIHS01 type hashes, and their CDR encoders/decoders.
//!
//! Field order and types follow the ROS 2 Jazzy message definitions (`sensor_msgs`,
//! `geometry_msgs`, `diagnostic_msgs`, `std_msgs`, `builtin_interfaces`); the hashes were
//! computed with rosbags' `Typestore.hash_rihs01` (ROS2_JAZZY store) and the four named in
//! /work/shared/notes/zenoh-ros2.md §1 match it. The Python test client re-checks every hash
//! and decodes every payload with rosbags (tests/tests/bridge.rs).

use crate::cdr::{DecodeError, Reader, Writer};

/// A ROS 2 message type the bridge knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    /// The ROS name, `pkg/msg/Name`.
    pub ros_name: &'static str,
    /// The DDS-mangled name rmw_zenoh puts in keys and tokens, `pkg::msg::dds_::Name_`.
    pub dds_name: &'static str,
    /// `RIHS01_` + 64 hex digits.
    pub hash: &'static str,
}

/// Declares one [`RosType`] constant per line from its package, message name and RIHS01 hash:
/// the ROS name `pkg/msg/Name` and the DDS name `pkg::msg::dds_::Name_` follow from the first
/// two, so they cannot disagree.
macro_rules! ros_types {
    ($($(#[$doc:meta])* $konst:ident = $pkg:literal / $name:literal, $hash:literal;)*) => {
        $(
            $(#[$doc])*
            pub const $konst: RosType = RosType {
                ros_name: concat!($pkg, "/msg/", $name),
                dds_name: concat!($pkg, "::msg::dds_::", $name, "_"),
                hash: $hash,
            };
        )*
    };
}

ros_types! {
    /// `sensor_msgs/msg/JointState`.
    JOINT_STATE = "sensor_msgs" / "JointState", "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e";
    /// `sensor_msgs/msg/Imu`.
    IMU = "sensor_msgs" / "Imu", "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b";
    /// `geometry_msgs/msg/WrenchStamped`.
    WRENCH_STAMPED = "geometry_msgs" / "WrenchStamped", "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77";
    /// `geometry_msgs/msg/Twist`.
    TWIST = "geometry_msgs" / "Twist", "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";
    /// `diagnostic_msgs/msg/DiagnosticArray`.
    DIAGNOSTIC_ARRAY = "diagnostic_msgs" / "DiagnosticArray", "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e";
}

/// `builtin_interfaces/msg/Time` from a Unix time in ns (system clock).
fn time(w: &mut Writer, unix_ns: u64) {
    w.i32((unix_ns / 1_000_000_000) as i32);
    w.u32((unix_ns % 1_000_000_000) as u32);
}

/// `std_msgs/msg/Header`: stamp (Unix time, ns) and frame id.
fn header(w: &mut Writer, unix_ns: u64, frame_id: &str) {
    time(w, unix_ns);
    w.string(frame_id);
}

fn vector3(w: &mut Writer, v: [f64; 3]) {
    for x in v {
        w.f64(x);
    }
}

/// A 3×3 covariance (row-major `float64[9]`) of all zeros: "unknown" by the message convention.
fn unknown_covariance(w: &mut Writer) {
    for _ in 0..9 {
        w.f64(0.0);
    }
}

/// `sensor_msgs/msg/JointState`: joint positions (rad or m), velocities (rad/s or m/s) and
/// efforts (N·m or N), one entry per name.
pub fn joint_state<'a>(
    unix_ns: u64,
    frame_id: &str,
    names: impl ExactSizeIterator<Item = &'a str>,
    position: &[f64],
    velocity: &[f64],
    effort: &[f64],
) -> Vec<u8> {
    let mut w = Writer::new();
    header(&mut w, unix_ns, frame_id);
    w.string_seq(names);
    w.f64_seq(position);
    w.f64_seq(velocity);
    w.f64_seq(effort);
    w.finish()
}

/// `sensor_msgs/msg/Imu` in the IMU link's frame: orientation quaternion (x, y, z, w), angular
/// velocity (rad/s), linear acceleration (m/s²). Covariances are unknown: per the message's
/// convention all zero means "unknown", and `orientation_covariance[0] = -1` would mean "no
/// orientation"; Chiron's HALs report one, so it stays 0.
pub fn imu(
    unix_ns: u64,
    frame_id: &str,
    orientation_xyzw: [f64; 4],
    angular_velocity: [f64; 3],
    linear_acceleration: [f64; 3],
) -> Vec<u8> {
    let mut w = Writer::new();
    header(&mut w, unix_ns, frame_id);
    for x in orientation_xyzw {
        w.f64(x);
    }
    unknown_covariance(&mut w);
    vector3(&mut w, angular_velocity);
    unknown_covariance(&mut w);
    vector3(&mut w, linear_acceleration);
    unknown_covariance(&mut w);
    w.finish()
}

/// `geometry_msgs/msg/WrenchStamped`: force (N) and torque (N·m) in `frame_id`.
pub fn wrench_stamped(unix_ns: u64, frame_id: &str, force: [f64; 3], torque: [f64; 3]) -> Vec<u8> {
    let mut w = Writer::new();
    header(&mut w, unix_ns, frame_id);
    vector3(&mut w, force);
    vector3(&mut w, torque);
    w.finish()
}

/// `diagnostic_msgs/msg/DiagnosticStatus` levels.
pub mod level {
    /// OK.
    pub const OK: u8 = 0;
    /// WARN.
    pub const WARN: u8 = 1;
    /// ERROR.
    pub const ERROR: u8 = 2;
    /// STALE (no data).
    pub const STALE: u8 = 3;
}

/// One `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagnosticStatus {
    /// One of [`level`].
    pub level: u8,
    /// Component name, e.g. `chirond`.
    pub name: String,
    /// Human-readable summary.
    pub message: String,
    /// Hardware id, e.g. the HAL kind.
    pub hardware_id: String,
    /// Key-value pairs (counters, modes).
    pub values: Vec<(String, String)>,
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
pub fn diagnostic_array(unix_ns: u64, frame_id: &str, status: &[DiagnosticStatus]) -> Vec<u8> {
    let mut w = Writer::new();
    header(&mut w, unix_ns, frame_id);
    w.u32(status.len() as u32);
    for s in status {
        w.u8(s.level);
        w.string(&s.name);
        w.string(&s.message);
        w.string(&s.hardware_id);
        w.u32(s.values.len() as u32);
        for (k, v) in &s.values {
            w.string(k);
            w.string(v);
        }
    }
    w.finish()
}

/// A decoded `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Twist {
    /// Linear velocity x, y, z, m/s.
    pub linear: [f64; 3],
    /// Angular velocity x, y, z, rad/s.
    pub angular: [f64; 3],
}

/// Decodes a `geometry_msgs/msg/Twist` payload.
pub fn decode_twist(payload: &[u8]) -> Result<Twist, DecodeError> {
    let mut r = Reader::new(payload)?;
    let mut v = [0.0; 6];
    for x in &mut v {
        *x = r.f64()?;
    }
    Ok(Twist {
        linear: [v[0], v[1], v[2]],
        angular: [v[3], v[4], v[5]],
    })
}

/// Encodes a `geometry_msgs/msg/Twist` (used by the bridge's own tests).
pub fn twist(t: &Twist) -> Vec<u8> {
    let mut w = Writer::new();
    vector3(&mut w, t.linear);
    vector3(&mut w, t.angular);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_and_dds_names_follow_the_package_and_message_name() {
        assert_eq!(JOINT_STATE.ros_name, "sensor_msgs/msg/JointState");
        assert_eq!(JOINT_STATE.dds_name, "sensor_msgs::msg::dds_::JointState_");
        assert_eq!(
            DIAGNOSTIC_ARRAY.ros_name,
            "diagnostic_msgs/msg/DiagnosticArray"
        );
        assert_eq!(
            DIAGNOSTIC_ARRAY.dds_name,
            "diagnostic_msgs::msg::dds_::DiagnosticArray_"
        );
    }

    #[test]
    fn a_two_joint_joint_state_is_byte_for_byte_what_rosbags_makes() {
        // rosbags 0.11.9, ROS2_JAZZY: serialize_cdr(JointState(header(stamp 0, "base"),
        // name [a, b], position [1, 2], velocity [3, 4], effort [5, 6])).
        let rosbags = "00010000000000000000000005000000626173650000000002000000020000006100000002000000620000000200000000000000000000000000f03f0000000000000040020000000000000000000000000008400000000000001040020000000000000000000000000014400000000000001840";
        let p = joint_state(
            0,
            "base",
            ["a", "b"].into_iter(),
            &[1.0, 2.0],
            &[3.0, 4.0],
            &[5.0, 6.0],
        );
        let hex: String = p.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, rosbags);
    }

    #[test]
    fn twist_round_trips_and_truncation_is_an_error() {
        let t = Twist {
            linear: [0.3, -0.1, 0.0],
            angular: [0.0, 0.0, 0.2],
        };
        let p = twist(&t);
        assert_eq!(p.len(), 4 + 48);
        assert_eq!(decode_twist(&p), Ok(t));
        assert_eq!(decode_twist(&p[..30]), Err(DecodeError::Truncated));
        assert!(matches!(
            decode_twist(&[1, 2, 3, 4, 0, 0]),
            Err(DecodeError::BadHeader(_))
        ));
        assert_eq!(decode_twist(&[]), Err(DecodeError::Truncated));
    }

    #[test]
    fn big_endian_twist_is_read_too() {
        let mut p = vec![0, 0, 0, 0];
        for x in [1.5f64, 0.0, 0.0, 0.0, 0.0, -0.5] {
            p.extend_from_slice(&x.to_be_bytes());
        }
        let t = decode_twist(&p).unwrap();
        assert_eq!(t.linear[0], 1.5);
        assert_eq!(t.angular[2], -0.5);
    }
}
