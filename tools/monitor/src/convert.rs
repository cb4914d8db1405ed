//! Samples of the Chiron contract turned into the monitor's messages: raw bytes for the raw
//! channels, JSON for the others (see [`crate::channels`]).

use chiron_ipc_types::{
    DaemonStatus, HalCause, HalMode, HalStatus, HoldCause, JointCommand, JointList, LoopState,
    RobotState, Telemetry, decode_name, state_flags,
};
use serde_json::{Value, json};

/// The bytes of a `#[repr(C)]` contract sample.
///
/// Only for the contract's message types, whose layout test (`layout_is_pinned` in
/// chiron-ipc-types) shows they have no padding: every byte is an initialised field.
pub fn raw_bytes<T: Copy>(sample: &T) -> &[u8] {
    // SAFETY: `sample` is a valid reference to a plain-old-data value of `size_of::<T>()`
    // bytes; the contract's types are repr(C) without padding, so all bytes are initialised.
    unsafe { std::slice::from_raw_parts(sample as *const T as *const u8, std::mem::size_of::<T>()) }
}

/// `{sec, nsec}` of a nanosecond stamp (Foxglove's time).
pub fn fox_time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A ROS-style header `{stamp: {sec, nanosec}, frame_id}`.
fn ros_header(ns: u64, frame: &str) -> Value {
    json!({"stamp": {"sec": ns / 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": frame})
}

/// Joint names and effort limits (N·m or N) in HAL order, from the HAL's joint list.
#[derive(Debug, Clone, Default)]
pub struct Joints {
    /// Names.
    pub names: Vec<String>,
    /// URDF effort limits.
    pub effort_max: Vec<f64>,
}

impl Joints {
    /// From the HAL's list.
    pub fn from_list(list: &JointList) -> Self {
        Joints {
            names: list.joints().iter().map(|j| j.name().to_string()).collect(),
            effort_max: list.joints().iter().map(|j| j.effort_max).collect(),
        }
    }

    fn name(&self, i: usize) -> String {
        self.names
            .get(i)
            .cloned()
            .unwrap_or_else(|| format!("joint_{i}"))
    }
}

fn count(n: u32) -> usize {
    (n as usize).min(chiron_ipc_types::MAX_JOINTS)
}

/// `foxglove.JointStates` of a state sample.
pub fn joint_states(s: &RobotState, joints: &Joints) -> Value {
    let list: Vec<Value> = s.joints[..count(s.header.joint_count)]
        .iter()
        .enumerate()
        .map(|(i, j)| {
            json!({"name": joints.name(i), "position": j.position, "velocity": j.velocity, "effort": j.effort})
        })
        .collect();
    json!({"timestamp": fox_time(s.header.stamp_ns), "joints": list})
}

/// The IMU reading (ROS `sensor_msgs/Imu` fields), frame `imu`.
pub fn imu(s: &RobotState) -> Value {
    let q = s.imu.orientation_xyzw;
    let w = s.imu.angular_velocity;
    let a = s.imu.linear_acceleration;
    json!({
        "header": ros_header(s.header.stamp_ns, "imu"),
        "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
        "angular_velocity": {"x": w[0], "y": w[1], "z": w[2]},
        "linear_acceleration": {"x": a[0], "y": a[1], "z": a[2]},
        "valid": s.header.flags & state_flags::IMU_VALID != 0,
    })
}

/// `foxglove.FrameTransforms` world → `base_frame`: the simulator's ground-truth pose when
/// valid, else the IMU attitude at the origin (a real robot has no absolute position here).
pub fn transforms(s: &RobotState, base_frame: &str) -> Value {
    let (p, q) = if s.header.flags & state_flags::GROUND_TRUTH_VALID != 0 {
        (
            s.ground_truth.base_position,
            s.ground_truth.base_orientation_xyzw,
        )
    } else if s.header.flags & state_flags::IMU_VALID != 0 {
        ([0.0; 3], s.imu.orientation_xyzw)
    } else {
        ([0.0; 3], [0.0, 0.0, 0.0, 1.0])
    };
    json!({"transforms": [{
        "timestamp": fox_time(s.header.stamp_ns),
        "parent_frame_id": "world",
        "child_frame_id": base_frame,
        "translation": {"x": p[0], "y": p[1], "z": p[2]},
        "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
    }]})
}

/// Applied and measured torque of every joint against its URDF effort limit.
pub fn torques(s: &RobotState, joints: &Joints) -> Value {
    let mut max_ratio = 0.0f64;
    let list: Vec<Value> = s.joints[..count(s.header.joint_count)]
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let limit = joints.effort_max.get(i).copied().unwrap_or(f64::NAN);
            let ratio = if limit > 0.0 {
                j.applied_effort.abs() / limit
            } else {
                f64::NAN
            };
            if ratio.is_finite() {
                max_ratio = max_ratio.max(ratio);
            }
            json!({"name": joints.name(i), "applied": j.applied_effort, "measured": j.effort, "limit": limit, "ratio": ratio})
        })
        .collect();
    json!({"timestamp": fox_time(s.header.stamp_ns), "sequence": s.header.sequence, "max_ratio": max_ratio, "joints": list})
}

/// The daemon's joint set-points.
pub fn joint_commands(c: &JointCommand, joints: &Joints) -> Value {
    let list: Vec<Value> = c.joints[..count(c.header.joint_count)]
        .iter()
        .enumerate()
        .map(|(i, j)| {
            json!({"name": joints.name(i), "mode": j.mode, "tau_ff": j.tau_ff, "q_ref": j.q_ref, "qd_ref": j.qd_ref, "kp": j.kp, "kd": j.kd})
        })
        .collect();
    json!({"timestamp": fox_time(c.header.state_stamp_ns), "sequence": c.header.sequence, "joints": list})
}

/// Control telemetry of one cycle.
pub fn telemetry(t: &Telemetry) -> Value {
    let legs: Vec<Value> = t
        .legs
        .iter()
        .map(|l| {
            json!({
                "contact_fz": l.contact_fz, "attitude_dz": l.attitude_dz,
                "z_reference": l.z_reference, "z_actual": l.z_actual,
                "pose_error": l.pose_error, "impedance_wrench": l.impedance_wrench,
                "stiffness_eigen": l.stiffness_eigen,
            })
        })
        .collect();
    json!({
        "sequence": t.sequence, "hal_time_s": t.hal_time_s,
        "roll": t.base_roll_pitch[0], "pitch": t.base_roll_pitch[1],
        "attitude_roll_cmd": t.attitude_command[0], "attitude_pitch_cmd": t.attitude_command[1],
        "wake_us": t.wake_us, "compute_us": t.compute_us, "legs": legs,
    })
}

/// Leg `leg` (0..3)'s impedance wrench at its contact point, base frame (N, N·m).
pub fn wrench(t: &Telemetry, leg: usize, stamp_ns: u64, base_frame: &str) -> Value {
    let l = &t.legs[leg];
    let w = l.impedance_wrench;
    json!({
        "header": ros_header(stamp_ns, base_frame),
        "wrench": {"force": {"x": w[0], "y": w[1], "z": w[2]}, "torque": {"x": w[3], "y": w[4], "z": w[5]}},
        "contact_fz": l.contact_fz,
    })
}

/// Plugin state names of [`chiron_ipc_types::PluginStatus::state`].
pub fn plugin_state(state: u32) -> &'static str {
    match state {
        0 => "stopped",
        1 => "running",
        2 => "failed",
        _ => "unknown",
    }
}

/// The daemon's status.
pub fn daemon_status(d: &DaemonStatus) -> Value {
    let plugins: Vec<Value> = d.plugins[..(d.plugin_count as usize).min(d.plugins.len())]
        .iter()
        .map(|p| json!({"name": decode_name(&p.name), "state": plugin_state(p.state)}))
        .collect();
    json!({
        "loop_state": LoopState::from_u32(d.loop_state).as_str(),
        "hold_cause": HoldCause::from_u32(d.hold_cause).as_str(),
        "hal_mode": HalMode::from_u32(d.hal_mode).as_str(),
        "hal_epoch": format!("{:016x}", d.hal_epoch),
        "cycles": d.cycles, "deadline_misses": d.deadline_misses,
        "skipped_states": d.skipped_states, "rejected_states": d.rejected_states,
        "hal_lost_events": d.hal_lost_events, "hold_entries": d.hold_entries,
        "wake_us": d.wake_us, "compute_us": d.compute_us,
        "state_to_command_us": d.state_to_command_us, "plugins": plugins,
    })
}

/// The HAL's counters.
pub fn hal_status(h: &HalStatus) -> Value {
    json!({
        "hal_kind": decode_name(&h.hal_kind),
        "hal_epoch": format!("{:016x}", h.hal_epoch),
        "mode": HalMode::from_u32(h.mode).as_str(),
        "cause": HalCause::from_u32(h.cause).as_str(),
        "cycles": h.cycles, "commands_applied": h.commands_applied,
        "missed_commands": h.missed_commands, "safe_mode_entries": h.safe_mode_entries,
        "rejected_commands": h.rejected_commands, "overruns": h.overruns,
        "real_time_factor": h.real_time_factor,
    })
}

/// `foxglove.Log` levels.
pub mod level {
    /// Information.
    pub const INFO: u8 = 2;
    /// Warning.
    pub const WARNING: u8 = 3;
    /// Error.
    pub const ERROR: u8 = 4;
}

/// A `foxglove.Log` message.
pub fn log(ns: u64, level: u8, name: &str, message: &str) -> Value {
    json!({"timestamp": fox_time(ns), "level": level, "message": message, "name": name, "file": "", "line": 0})
}

/// The root link of a URDF (the link that is no joint's child), for the `/tf` child frame.
pub fn urdf_root_link(urdf: &str) -> Option<String> {
    let attr = |tag: &str| -> Vec<String> {
        let mut out = Vec::new();
        let mut rest = urdf;
        while let Some(i) = rest.find(tag) {
            rest = &rest[i + tag.len()..];
            if let Some(end) = rest.find('"') {
                out.push(rest[..end].to_string());
            }
        }
        out
    };
    let children = attr("<child link=\"");
    attr("<link name=\"")
        .into_iter()
        .find(|l| !children.contains(l))
}

/// The frame the base's pose is published for: the child of a floating joint from the root
/// (e.g. `base_link` under `world`), else the root link.
pub fn base_frame(urdf: &str) -> String {
    if let Some(i) = urdf.find("type=\"floating\"") {
        let rest = &urdf[i..];
        if let Some(j) = rest.find("<child link=\"") {
            let rest = &rest[j + 13..];
            if let Some(end) = rest.find('"') {
                return rest[..end].to_string();
            }
        }
    }
    urdf_root_link(urdf).unwrap_or_else(|| "base_link".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::Zeroed;

    #[test]
    fn the_built_in_robot_floats_base_link_under_world() {
        let urdf = crate::BUILT_IN_URDF;
        assert_eq!(urdf_root_link(urdf).as_deref(), Some("world"));
        assert_eq!(base_frame(urdf), "base_link");
    }

    #[test]
    fn raw_bytes_are_the_whole_struct() {
        let mut s = RobotState::zeroed();
        s.header.sequence = 0x0102_0304_0506_0708;
        let b = raw_bytes(&s);
        assert_eq!(b.len(), std::mem::size_of::<RobotState>());
        // header: schema_version u32, joint_count u32, hal_epoch u64, then sequence (LE).
        assert_eq!(&b[16..24], &0x0102_0304_0506_0708u64.to_le_bytes());
    }

    #[test]
    fn torque_ratio_uses_the_limit() {
        let mut s = RobotState::zeroed();
        s.header.joint_count = 2;
        s.joints[0].applied_effort = -50.0;
        s.joints[1].applied_effort = 10.0;
        let j = Joints {
            names: vec!["a".into(), "b".into()],
            effort_max: vec![100.0, 200.0],
        };
        let v = torques(&s, &j);
        assert_eq!(v["joints"][0]["ratio"], 0.5);
        assert_eq!(v["max_ratio"], 0.5);
        assert_eq!(v["joints"][1]["name"], "b");
    }
}
