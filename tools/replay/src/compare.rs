//! Byte-for-byte comparison of two commands, and the first difference named as a field
//! (header field, or joint and set-point field) with both values.

use crate::recording::bytes_of;
use chiron_ipc_types::{CommandHeader, JointCommand, JointSetpoint};
use std::mem::{offset_of, size_of};

/// Where two commands first differ.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Joint index in HAL order (`None`: a header field).
    pub joint: Option<usize>,
    /// Field name (`tau_ff`, `kp`, … or a header field such as `stamp_ns`).
    pub field: &'static str,
    /// The recorded value, as text (floats with all their digits and their bits).
    pub recorded: String,
    /// The replayed value.
    pub replayed: String,
}

/// True when the two commands are identical byte for byte (the whole `#[repr(C)]` struct,
/// unused joint slots and padding included).
pub fn identical(a: &JointCommand, b: &JointCommand) -> bool {
    bytes_of(a) == bytes_of(b)
}

/// The first field (in memory order) where `recorded` and `replayed` differ; `None` when they
/// are identical byte for byte.
pub fn first_difference(recorded: &JointCommand, replayed: &JointCommand) -> Option<Difference> {
    let (a, b) = (bytes_of(recorded), bytes_of(replayed));
    let at = a.iter().zip(b).position(|(x, y)| x != y)?;
    let header = size_of::<CommandHeader>();
    if at < header {
        let (field, off, len) = header_field(at);
        return Some(Difference {
            joint: None,
            field,
            recorded: int_text(&a[off..off + len]),
            replayed: int_text(&b[off..off + len]),
        });
    }
    let sp = size_of::<JointSetpoint>();
    let joint = (at - header) / sp;
    let within = (at - header) % sp;
    let (field, is_float) = setpoint_field(within);
    let r = &recorded.joints[joint];
    let p = &replayed.joints[joint];
    let value = |s: &JointSetpoint| -> String {
        let v = match field {
            "tau_ff" => s.tau_ff,
            "q_ref" => s.q_ref,
            "qd_ref" => s.qd_ref,
            "kp" => s.kp,
            "kd" => s.kd,
            "mode" => return s.mode.to_string(),
            _ => return s.reserved.to_string(),
        };
        float_text(v)
    };
    debug_assert!(is_float || matches!(field, "mode" | "reserved"));
    Some(Difference {
        joint: Some(joint),
        field,
        recorded: value(r),
        replayed: value(p),
    })
}

/// A float with the digits that round-trip and its bit pattern (two values that print alike
/// still differ in their bits).
pub fn float_text(v: f64) -> String {
    format!("{v:?} (0x{:016x})", v.to_bits())
}

fn int_text(b: &[u8]) -> String {
    let mut x = 0u64;
    for (i, byte) in b.iter().enumerate() {
        x |= (*byte as u64) << (8 * i);
    }
    x.to_string()
}

/// Header field containing byte `at`: (name, offset, length).
fn header_field(at: usize) -> (&'static str, usize, usize) {
    let fields: [(&'static str, usize, usize); 9] = [
        (
            "schema_version",
            offset_of!(CommandHeader, schema_version),
            4,
        ),
        ("joint_count", offset_of!(CommandHeader, joint_count), 4),
        ("hal_epoch", offset_of!(CommandHeader, hal_epoch), 8),
        ("sequence", offset_of!(CommandHeader, sequence), 8),
        (
            "state_stamp_ns",
            offset_of!(CommandHeader, state_stamp_ns),
            8,
        ),
        ("stamp_ns", offset_of!(CommandHeader, stamp_ns), 8),
        ("commander_id", offset_of!(CommandHeader, commander_id), 8),
        ("flags", offset_of!(CommandHeader, flags), 4),
        ("reserved", offset_of!(CommandHeader, reserved), 4),
    ];
    *fields
        .iter()
        .find(|(_, off, len)| (*off..off + len).contains(&at))
        .unwrap_or(&fields[8])
}

/// Set-point field containing byte `within` of a set-point: (name, is a float).
fn setpoint_field(within: usize) -> (&'static str, bool) {
    let fields: [(&'static str, usize, usize, bool); 7] = [
        ("mode", offset_of!(JointSetpoint, mode), 4, false),
        ("reserved", offset_of!(JointSetpoint, reserved), 4, false),
        ("tau_ff", offset_of!(JointSetpoint, tau_ff), 8, true),
        ("q_ref", offset_of!(JointSetpoint, q_ref), 8, true),
        ("qd_ref", offset_of!(JointSetpoint, qd_ref), 8, true),
        ("kp", offset_of!(JointSetpoint, kp), 8, true),
        ("kd", offset_of!(JointSetpoint, kd), 8, true),
    ];
    fields
        .iter()
        .find(|(_, off, len, _)| (*off..off + len).contains(&within))
        .map(|(n, _, _, f)| (*n, *f))
        .unwrap_or(("reserved", false))
}

#[cfg(test)]
mod tests {
    use super::*;
    use chiron_ipc_types::Zeroed;

    fn cmd() -> JointCommand {
        let mut c = JointCommand::zeroed();
        c.header.sequence = 42;
        c.header.joint_count = 3;
        for (i, j) in c.joints[..3].iter_mut().enumerate() {
            j.mode = 1;
            j.tau_ff = i as f64 + 0.5;
            j.kp = 100.0;
        }
        c
    }

    #[test]
    fn identical_commands_have_no_difference() {
        let (a, b) = (cmd(), cmd());
        assert!(identical(&a, &b));
        assert_eq!(first_difference(&a, &b), None);
    }

    #[test]
    fn a_set_point_difference_names_the_joint_field_and_both_values() {
        let a = cmd();
        let mut b = cmd();
        b.joints[2].kd = 3.25;
        b.joints[1].tau_ff = f64::from_bits(a.joints[1].tau_ff.to_bits() + 1); // one ulp
        assert!(!identical(&a, &b));
        let d = first_difference(&a, &b).unwrap();
        assert_eq!(d.joint, Some(1), "the first in memory order");
        assert_eq!(d.field, "tau_ff");
        assert_eq!(d.recorded, "1.5 (0x3ff8000000000000)");
        assert_eq!(d.replayed, "1.5000000000000002 (0x3ff8000000000001)");
        b.joints[1].tau_ff = a.joints[1].tau_ff;
        let d = first_difference(&a, &b).unwrap();
        assert_eq!((d.joint, d.field), (Some(2), "kd"));
        assert_eq!(d.replayed, float_text(3.25));
    }

    #[test]
    fn a_header_difference_and_a_mode_difference() {
        let a = cmd();
        let mut b = cmd();
        b.header.stamp_ns = 7;
        let d = first_difference(&a, &b).unwrap();
        assert_eq!(d.joint, None);
        assert_eq!(d.field, "stamp_ns");
        assert_eq!((d.recorded.as_str(), d.replayed.as_str()), ("0", "7"));
        let mut b = cmd();
        b.joints[0].mode = 2;
        let d = first_difference(&a, &b).unwrap();
        assert_eq!((d.joint, d.field), (Some(0), "mode"));
        assert_eq!((d.recorded.as_str(), d.replayed.as_str()), ("1", "2"));
    }

    #[test]
    fn negative_zero_differs_from_zero() {
        // byte equality, not float equality: -0.0 == 0.0 as floats, yet not the same command
        let a = cmd();
        let mut b = cmd();
        b.joints[0].q_ref = -0.0;
        assert!(!identical(&a, &b));
        assert_eq!(first_difference(&a, &b).unwrap().field, "q_ref");
    }
}
