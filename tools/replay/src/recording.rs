//! Reading a `chiron-monitor` MCAP recording: the raw `#[repr(C)]` channels (states, commands,
//! joint lists, applied requests), the attachments (the daemon's configuration, URDF, robot and
//! controller files) and the `chiron` metadata.

use anyhow::Context;
use chiron_ipc_types::{AppliedRequest, JointCommand, JointList, RobotState, SCHEMA_VERSION};
use std::collections::BTreeMap;

/// Topic of the raw state samples.
pub const TOPIC_STATE: &str = "/chiron/raw/state";
/// Topic of the raw commands.
pub const TOPIC_COMMAND: &str = "/chiron/raw/command";
/// Topic of the raw joint lists.
pub const TOPIC_JOINTS: &str = "/chiron/raw/joints";
/// Topic of the raw applied requests.
pub const TOPIC_APPLIED: &str = "/chiron/raw/applied_requests";
/// Topic of the daemon status (JSON).
pub const TOPIC_DAEMON_STATUS: &str = "/chiron/daemon_status";
/// Message encoding of the raw channels.
pub const RAW_ENCODING: &str = "chiron.repr_c";

/// The contract's plain-old-data sample types: `#[repr(C)]`, no padding, every bit pattern a
/// valid value (integers, floats and byte arrays only), so a sample of exactly
/// `size_of::<Self>()` bytes can be reinterpreted.
pub trait Raw: Copy {
    /// The iceoryx2 type name the monitor gives the channel's schema.
    const TYPE_NAME: &'static str;
}
impl Raw for RobotState {
    const TYPE_NAME: &'static str = "chiron::RobotState_v2";
}
impl Raw for JointCommand {
    const TYPE_NAME: &'static str = "chiron::JointCommand_v1";
}
impl Raw for JointList {
    const TYPE_NAME: &'static str = "chiron::JointList_v1";
}
impl Raw for AppliedRequest {
    const TYPE_NAME: &'static str = "chiron::AppliedRequest_v1";
}

/// Decodes one raw sample; an error when the size is not the struct's.
pub fn decode<T: Raw>(bytes: &[u8]) -> anyhow::Result<T> {
    anyhow::ensure!(
        bytes.len() == std::mem::size_of::<T>(),
        "a {} sample of {} bytes (expected {})",
        T::TYPE_NAME,
        bytes.len(),
        std::mem::size_of::<T>()
    );
    // SAFETY: the length is the struct's size, and `T: Raw` is plain old data for which every
    // bit pattern is valid; `read_unaligned` copies without an alignment requirement.
    Ok(unsafe { std::ptr::read_unaligned(bytes.as_ptr() as *const T) })
}

/// The bytes of one raw sample (as the monitor wrote them).
pub fn bytes_of<T: Raw>(sample: &T) -> &[u8] {
    // SAFETY: `sample` is a valid reference to `size_of::<T>()` bytes of plain old data
    // without padding (all bytes initialised).
    unsafe { std::slice::from_raw_parts(sample as *const T as *const u8, std::mem::size_of::<T>()) }
}

/// A file the recording carries.
#[derive(Debug, Clone)]
pub struct Attachment {
    /// Name (the path the monitor read it from, or `<built-in …>`).
    pub name: String,
    /// Content.
    pub data: Vec<u8>,
}

/// The daemon's counters in one status sample (`/chiron/daemon_status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusCounters {
    /// The status's stamp (CLOCK_MONOTONIC ns; the message's log time).
    pub stamp_ns: u64,
    /// Commands published so far.
    pub cycles: u64,
    /// States skipped so far.
    pub skipped_states: u64,
}

/// Everything replay reads from a recording, in file order per channel.
#[derive(Default)]
pub struct Recording {
    /// State samples, in the order the monitor received them.
    pub states: Vec<RobotState>,
    /// Commands.
    pub commands: Vec<JointCommand>,
    /// Joint lists (one per HAL epoch).
    pub joint_lists: Vec<JointList>,
    /// Applied requests, in the order the daemon applied them.
    pub applied: Vec<AppliedRequest>,
    /// The daemon's counters as its status samples reported them.
    pub statuses: Vec<StatusCounters>,
    /// The daemon's plugin names (configuration order) from its first status sample.
    pub plugin_names: Option<Vec<String>>,
    /// Attached files.
    pub attachments: Vec<Attachment>,
    /// The `chiron` metadata record (empty when absent).
    pub metadata: BTreeMap<String, String>,
}

impl Recording {
    /// Reads `path`. Errors: not MCAP, a raw channel of another schema version or size.
    pub fn read(path: &std::path::Path) -> anyhow::Result<Recording> {
        let buf = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::parse(&buf)
            .with_context(|| format!("{} is not a readable Chiron recording", path.display()))
    }

    /// Parses the bytes of an MCAP file.
    pub fn parse(buf: &[u8]) -> anyhow::Result<Recording> {
        let mut rec = Recording::default();
        let want_schema = format!("{RAW_ENCODING}.v{SCHEMA_VERSION}");
        for m in mcap::MessageStream::new(buf)? {
            let m = m?;
            let topic = m.channel.topic.as_str();
            if topic == TOPIC_DAEMON_STATUS {
                let v: serde_json::Value = serde_json::from_slice(&m.data)
                    .with_context(|| format!("{topic} message {} is not JSON", m.sequence))?;
                if rec.plugin_names.is_none()
                    && let Some(p) = v["plugins"].as_array()
                {
                    rec.plugin_names = Some(
                        p.iter()
                            .map(|x| x["name"].as_str().unwrap_or("").to_string())
                            .collect(),
                    );
                }
                if let (Some(cycles), Some(skipped)) =
                    (v["cycles"].as_u64(), v["skipped_states"].as_u64())
                {
                    rec.statuses.push(StatusCounters {
                        stamp_ns: m.log_time,
                        cycles,
                        skipped_states: skipped,
                    });
                }
                continue;
            }
            if !matches!(
                topic,
                TOPIC_STATE | TOPIC_COMMAND | TOPIC_JOINTS | TOPIC_APPLIED
            ) {
                continue;
            }
            let schema_enc = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.encoding.as_str())
                .unwrap_or("");
            anyhow::ensure!(
                m.channel.message_encoding == RAW_ENCODING && schema_enc == want_schema,
                "{topic}: encoding {} / schema {schema_enc}, this replay reads {RAW_ENCODING} / {want_schema}",
                m.channel.message_encoding
            );
            let at = || format!("{topic} message {}", m.sequence);
            match topic {
                TOPIC_STATE => rec.states.push(decode(&m.data).with_context(at)?),
                TOPIC_COMMAND => rec.commands.push(decode(&m.data).with_context(at)?),
                TOPIC_JOINTS => rec.joint_lists.push(decode(&m.data).with_context(at)?),
                _ => rec.applied.push(decode(&m.data).with_context(at)?),
            }
        }
        if let Some(summary) = mcap::Summary::read(buf)? {
            for i in &summary.attachment_indexes {
                let a = mcap::read::attachment(buf, i)?;
                rec.attachments.push(Attachment {
                    name: a.name,
                    data: a.data.into_owned(),
                });
            }
            for i in &summary.metadata_indexes {
                let m = mcap::read::metadata(buf, i)?;
                if m.name == "chiron" {
                    rec.metadata = m.metadata;
                }
            }
        }
        Ok(rec)
    }
}
