//! The monitor's channels: topic, message encoding and schema of every stream it records to
//! MCAP and serves over the Foxglove WebSocket (the same table for both).
//!
//! Two kinds of channel:
//! * **raw** (`/chiron/raw/*`): the `#[repr(C)]` bytes of one `chiron-ipc-types` sample exactly
//!   as it crossed shared memory, for replay. Message encoding [`RAW_ENCODING`]; the schema is
//!   named by the struct's iceoryx2 type name (e.g. `chiron::RobotState_v2`), its encoding
//!   names the contract's `SCHEMA_VERSION` (`chiron.repr_c.v2`) and its data is a small JSON
//!   document giving the struct, the size in bytes and the byte order. A reader checks the
//!   schema encoding and the size before it reinterprets the bytes.
//! * **JSON** views for people and Foxglove panels: Foxglove's own JSON schemas where one exists
//!   (`foxglove.JointStates`, `foxglove.FrameTransforms`, `foxglove.Log`), ROS-shaped JSON for the
//!   IMU and the per-leg wrenches, and Chiron's own for telemetry, torques and status.

use chiron_ipc_types::{AppliedRequest, JointCommand, JointList, RobotState, SCHEMA_VERSION};

/// Message encoding of the raw channels: the little-endian `#[repr(C)]` bytes of one sample.
pub const RAW_ENCODING: &str = "chiron.repr_c";

/// Index of each channel in [`channel_defs`] (also its Foxglove channel id minus one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Ch {
    /// Raw `RobotState` bytes, one per state sample (every cycle).
    RawState = 0,
    /// Raw `JointCommand` bytes, one per command (every cycle the daemon answers).
    RawCommand,
    /// Raw `JointList` bytes, once per HAL epoch.
    RawJoints,
    /// `foxglove.JointStates`: measured joint positions (rad, m), velocities, efforts (N·m, N).
    JointStates,
    /// IMU (ROS `sensor_msgs/Imu` fields, no covariances).
    Imu,
    /// `foxglove.FrameTransforms`: world → base (simulator ground truth when valid, else the
    /// IMU attitude at the origin).
    Tf,
    /// Applied vs measured torque and the URDF effort limit per joint.
    Torque,
    /// The daemon's joint set-points (mode, τ_ff, q_ref, q̇_ref, K_p, K_d).
    JointCommands,
    /// Control telemetry: roll/pitch, attitude commands, per-leg Fz, z references, timing.
    Telemetry,
    /// Impedance wrench at leg 1's contact point (ROS `geometry_msgs/WrenchStamped` fields).
    Wrench1,
    /// Leg 2's wrench.
    Wrench2,
    /// Leg 3's wrench.
    Wrench3,
    /// Leg 4's wrench.
    Wrench4,
    /// Daemon status (≈10 Hz): loop state, hold cause, counters, timing percentiles, plugins.
    DaemonStatus,
    /// HAL counters.
    HalStatus,
    /// `foxglove.Log`: faults (hold causes, loop-state and HAL-mode changes) and the requests
    /// made through the monitor with the daemon's answers.
    Log,
    /// Raw `AppliedRequest` bytes: every control request the daemon applied, with the state
    /// it applied at (for replay; last so the older channels keep their Foxglove ids).
    RawAppliedRequests,
}

/// Number of channels.
pub const CHANNEL_COUNT: usize = Ch::RawAppliedRequests as usize + 1;

/// One channel's description.
#[derive(Debug, Clone)]
pub struct ChannelDef {
    /// Topic name.
    pub topic: String,
    /// Message encoding (`json` or [`RAW_ENCODING`]).
    pub encoding: &'static str,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding (`jsonschema` or `chiron.repr_c.v<SCHEMA_VERSION>`).
    pub schema_encoding: String,
    /// Schema data (text).
    pub schema: String,
}

fn raw(topic: &str, type_name: &str, size: usize, what: &str) -> ChannelDef {
    ChannelDef {
        topic: topic.into(),
        encoding: RAW_ENCODING,
        schema_name: type_name.into(),
        schema_encoding: format!("{RAW_ENCODING}.v{SCHEMA_VERSION}"),
        schema: serde_json::json!({
            "type_name": type_name,
            "schema_version": SCHEMA_VERSION,
            "size_bytes": size,
            "byte_order": "little",
            "layout": "#[repr(C)] struct of chiron-ipc-types (ipc-types/src/lib.rs), no padding",
            "content": what,
        })
        .to_string(),
    }
}

fn json(topic: &str, name: &str, schema: serde_json::Value) -> ChannelDef {
    ChannelDef {
        topic: topic.into(),
        encoding: "json",
        schema_name: name.into(),
        schema_encoding: "jsonschema".into(),
        schema: schema.to_string(),
    }
}

fn num() -> serde_json::Value {
    serde_json::json!({"type": "number"})
}

fn time_schema() -> serde_json::Value {
    serde_json::json!({
        "type": "object",
        "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}
    })
}

fn ros_header() -> serde_json::Value {
    serde_json::json!({
        "type": "object",
        "properties": {
            "stamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nanosec": {"type": "integer"}}},
            "frame_id": {"type": "string"}
        }
    })
}

fn xyz() -> serde_json::Value {
    serde_json::json!({"type": "object", "properties": {"x": num(), "y": num(), "z": num()}})
}

fn xyzw() -> serde_json::Value {
    serde_json::json!({"type": "object", "properties": {"x": num(), "y": num(), "z": num(), "w": num()}})
}

fn object(props: serde_json::Value) -> serde_json::Value {
    serde_json::json!({"type": "object", "properties": props})
}

fn array_of(item: serde_json::Value) -> serde_json::Value {
    serde_json::json!({"type": "array", "items": item})
}

/// Every channel, indexed by [`Ch`].
pub fn channel_defs() -> Vec<ChannelDef> {
    let wrench = |leg: usize| {
        json(
            &format!("/chiron/leg{leg}/wrench"),
            "chiron.WrenchStamped",
            object(serde_json::json!({
                "header": ros_header(),
                "wrench": object(serde_json::json!({"force": xyz(), "torque": xyz()})),
                "contact_fz": num(),
            })),
        )
    };
    let defs = vec![
        raw(
            "/chiron/raw/state",
            "chiron::RobotState_v2",
            std::mem::size_of::<RobotState>(),
            "one RobotState per state sample, HAL -> daemon",
        ),
        raw(
            "/chiron/raw/command",
            "chiron::JointCommand_v1",
            std::mem::size_of::<JointCommand>(),
            "one JointCommand per command, daemon -> HAL",
        ),
        raw(
            "/chiron/raw/joints",
            "chiron::JointList_v1",
            std::mem::size_of::<JointList>(),
            "the HAL's joint list, once per HAL epoch",
        ),
        json(
            "/joint_states",
            "foxglove.JointStates",
            object(serde_json::json!({
                "timestamp": time_schema(),
                "joints": array_of(object(serde_json::json!({
                    "name": {"type": "string"},
                    "position": num(), "velocity": num(), "effort": num()
                })))
            })),
        ),
        json(
            "/imu",
            "chiron.Imu",
            object(serde_json::json!({
                "header": ros_header(),
                "orientation": xyzw(),
                "angular_velocity": xyz(),
                "linear_acceleration": xyz(),
            })),
        ),
        json(
            "/tf",
            "foxglove.FrameTransforms",
            object(serde_json::json!({
                "transforms": array_of(object(serde_json::json!({
                    "timestamp": time_schema(),
                    "parent_frame_id": {"type": "string"},
                    "child_frame_id": {"type": "string"},
                    "translation": xyz(),
                    "rotation": xyzw(),
                })))
            })),
        ),
        json(
            "/chiron/torque",
            "chiron.JointTorques",
            object(serde_json::json!({
                "timestamp": time_schema(),
                "sequence": {"type": "integer"},
                "max_ratio": num(),
                "joints": array_of(object(serde_json::json!({
                    "name": {"type": "string"},
                    "applied": num(), "measured": num(), "limit": num(), "ratio": num()
                })))
            })),
        ),
        json(
            "/chiron/joint_commands",
            "chiron.JointCommands",
            object(serde_json::json!({
                "timestamp": time_schema(),
                "sequence": {"type": "integer"},
                "joints": array_of(object(serde_json::json!({
                    "name": {"type": "string"}, "mode": {"type": "integer"},
                    "tau_ff": num(), "q_ref": num(), "qd_ref": num(), "kp": num(), "kd": num()
                })))
            })),
        ),
        json(
            "/chiron/telemetry",
            "chiron.Telemetry",
            object(serde_json::json!({
                "sequence": {"type": "integer"},
                "hal_time_s": num(),
                "roll": num(), "pitch": num(),
                "attitude_roll_cmd": num(), "attitude_pitch_cmd": num(),
                "wake_us": num(), "compute_us": num(),
                "legs": array_of(object(serde_json::json!({
                    "contact_fz": num(), "attitude_dz": num(),
                    "z_reference": num(), "z_actual": num(),
                    "pose_error": array_of(num()),
                    "impedance_wrench": array_of(num()),
                    "stiffness_eigen": array_of(num()),
                })))
            })),
        ),
        wrench(1),
        wrench(2),
        wrench(3),
        wrench(4),
        json(
            "/chiron/daemon_status",
            "chiron.DaemonStatus",
            object(serde_json::json!({
                "loop_state": {"type": "string"}, "hold_cause": {"type": "string"},
                "cycles": {"type": "integer"}, "deadline_misses": {"type": "integer"},
                "skipped_states": {"type": "integer"}, "rejected_states": {"type": "integer"},
                "hal_lost_events": {"type": "integer"},
                "wake_us": array_of(num()), "compute_us": array_of(num()),
                "state_to_command_us": array_of(num()),
                "plugins": array_of(object(serde_json::json!({
                    "name": {"type": "string"}, "state": {"type": "string"}
                })))
            })),
        ),
        json(
            "/chiron/hal_status",
            "chiron.HalStatus",
            object(serde_json::json!({
                "hal_kind": {"type": "string"}, "mode": {"type": "string"},
                "cause": {"type": "string"}, "cycles": {"type": "integer"},
                "commands_applied": {"type": "integer"}, "missed_commands": {"type": "integer"},
                "safe_mode_entries": {"type": "integer"}, "overruns": {"type": "integer"},
                "real_time_factor": num()
            })),
        ),
        json(
            "/chiron/log",
            "foxglove.Log",
            object(serde_json::json!({
                "timestamp": time_schema(),
                "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer"},
            })),
        ),
        raw(
            "/chiron/raw/applied_requests",
            "chiron::AppliedRequest_v1",
            std::mem::size_of::<AppliedRequest>(),
            "one AppliedRequest per control request the daemon applied (with the state sequence it applied at)",
        ),
    ];
    debug_assert_eq!(defs.len(), CHANNEL_COUNT);
    defs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_has_a_parseable_schema_and_a_unique_topic() {
        let defs = channel_defs();
        assert_eq!(defs.len(), CHANNEL_COUNT);
        let mut topics: Vec<&str> = defs.iter().map(|d| d.topic.as_str()).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), CHANNEL_COUNT);
        for d in &defs {
            let v: serde_json::Value = serde_json::from_str(&d.schema).unwrap();
            assert!(v.is_object(), "{}", d.topic);
            assert!(!d.schema_name.is_empty());
        }
        let raw: serde_json::Value =
            serde_json::from_str(&defs[Ch::RawState as usize].schema).unwrap();
        assert_eq!(raw["size_bytes"], std::mem::size_of::<RobotState>());
        assert_eq!(
            defs[Ch::RawState as usize].schema_encoding,
            format!("chiron.repr_c.v{SCHEMA_VERSION}")
        );
    }
}
