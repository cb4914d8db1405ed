//! `chiron-replay alter` / `strip-requests`: rewrites a recording with one recorded state value
//! changed, or without its applied requests (every other record copied as it is), to check that
//! a replay catches a changed input at its cycle.

use anyhow::Context;
use chiron_ipc_types::RobotState;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// The state field `alter` changes, of one joint (HAL order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StateField {
    /// Position, rad (m).
    Position,
    /// Velocity, rad/s (m/s).
    Velocity,
    /// Measured effort, N·m (N).
    Effort,
    /// Applied effort, N·m (N).
    AppliedEffort,
}

/// Copies `input` to `output` (which must not exist) with `field` of joint `joint` of the state
/// with `sequence` (the first with it) increased by `delta`; returns the old and new values.
pub fn alter(
    input: &Path,
    output: &Path,
    sequence: u64,
    joint: usize,
    field: StateField,
    delta: f64,
) -> anyhow::Result<(f64, f64)> {
    let mut done = None;
    rewrite(input, output, |topic, data| {
        if topic != crate::recording::TOPIC_STATE || done.is_some() {
            return Ok(true);
        }
        let mut s: RobotState = crate::recording::decode(data)?;
        if s.header.sequence != sequence {
            return Ok(true);
        }
        anyhow::ensure!(
            joint < (s.header.joint_count as usize).min(s.joints.len()),
            "state {sequence} has {} joints, no joint {joint}",
            s.header.joint_count
        );
        let j = &mut s.joints[joint];
        let v = match field {
            StateField::Position => &mut j.position,
            StateField::Velocity => &mut j.velocity,
            StateField::Effort => &mut j.effort,
            StateField::AppliedEffort => &mut j.applied_effort,
        };
        let old = *v;
        *v += delta;
        anyhow::ensure!(
            v.to_bits() != old.to_bits(),
            "adding {delta} leaves {old} unchanged"
        );
        done = Some((old, *v));
        *data = crate::recording::bytes_of(&s).to_vec();
        Ok(true)
    })?;
    done.with_context(|| format!("the recording has no state with sequence {sequence}"))
}

/// Copies `input` to `output` (which must not exist) without its applied requests; returns
/// how many were dropped.
pub fn strip_requests(input: &Path, output: &Path) -> anyhow::Result<u64> {
    let mut n = 0;
    rewrite(input, output, |topic, _| {
        let keep = topic != crate::recording::TOPIC_APPLIED;
        n += u64::from(!keep);
        Ok(keep)
    })?;
    Ok(n)
}

/// Copies every message (through `edit`: change the bytes, or return false to drop it), the
/// attachments and the metadata of `input` into a new MCAP file `output`.
fn rewrite(
    input: &Path,
    output: &Path,
    mut edit: impl FnMut(&str, &mut Vec<u8>) -> anyhow::Result<bool>,
) -> anyhow::Result<()> {
    let buf = std::fs::read(input).with_context(|| format!("cannot read {}", input.display()))?;
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(std::io::BufWriter::new(file))?;
    let mut channels: HashMap<u16, u16> = HashMap::new();
    for m in mcap::MessageStream::new(&buf)? {
        let m = m?;
        let id = match channels.get(&m.channel.id) {
            Some(&id) => id,
            None => {
                let schema = match &m.channel.schema {
                    Some(s) => w.add_schema(&s.name, &s.encoding, &s.data)?,
                    None => 0,
                };
                let id = w.add_channel(
                    schema,
                    &m.channel.topic,
                    &m.channel.message_encoding,
                    &m.channel.metadata,
                )?;
                channels.insert(m.channel.id, id);
                id
            }
        };
        let mut data = m.data.to_vec();
        if !edit(&m.channel.topic, &mut data)? {
            continue;
        }
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            &data,
        )?;
    }
    if let Some(summary) = mcap::Summary::read(&buf)? {
        for i in &summary.attachment_indexes {
            w.attach(&mcap::read::attachment(&buf, i)?)?;
        }
        for i in &summary.metadata_indexes {
            let m = mcap::read::metadata(&buf, i)?;
            let map: BTreeMap<String, String> = m.metadata;
            w.write_metadata(&mcap::records::Metadata {
                name: m.name,
                metadata: map,
            })?;
        }
    }
    w.finish()?;
    Ok(())
}
