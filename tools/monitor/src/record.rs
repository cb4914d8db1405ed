//! MCAP recording: one MCAP channel per [`crate::channels::Ch`], the run's files as
//! attachments and the contract's facts as metadata, so a recording is self-contained.

use crate::channels::{CHANNEL_COUNT, Ch, channel_defs};
use anyhow::Context;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// A file put into the recording as an attachment.
#[derive(Debug, Clone)]
pub struct AttachedFile {
    /// Attachment name (the path it was read from, or `<built-in ...>`).
    pub name: String,
    /// Media type (`application/yaml`, `application/xml` for URDF, ...).
    pub media_type: String,
    /// Content.
    pub data: Vec<u8>,
}

/// An open MCAP recording.
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    channel_ids: [u16; CHANNEL_COUNT],
    sequences: [u32; CHANNEL_COUNT],
    /// Messages written per channel.
    pub counts: [u64; CHANNEL_COUNT],
}

impl Recorder {
    /// Creates `path` (refuses to overwrite an existing file) and registers every channel.
    pub fn create(path: &Path) -> anyhow::Result<Recorder> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("cannot create {} (it must not exist yet)", path.display()))?;
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(format!("chiron-monitor/{}", env!("CARGO_PKG_VERSION")));
        let mut writer = opts.create(BufWriter::with_capacity(1 << 20, file))?;
        let mut channel_ids = [0u16; CHANNEL_COUNT];
        for (i, d) in channel_defs().iter().enumerate() {
            let schema =
                writer.add_schema(&d.schema_name, &d.schema_encoding, d.schema.as_bytes())?;
            channel_ids[i] = writer.add_channel(schema, &d.topic, d.encoding, &BTreeMap::new())?;
        }
        Ok(Recorder {
            writer,
            channel_ids,
            sequences: [0; CHANNEL_COUNT],
            counts: [0; CHANNEL_COUNT],
        })
    }

    /// Writes one message on `ch` with log time `log_ns` (the HAL's state stamp, ns) and
    /// publish time `publish_ns` (when the monitor received it).
    pub fn write(
        &mut self,
        ch: Ch,
        log_ns: u64,
        publish_ns: u64,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let i = ch as usize;
        self.sequences[i] = self.sequences[i].wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.channel_ids[i],
                sequence: self.sequences[i],
                log_time: log_ns,
                publish_time: publish_ns,
            },
            data,
        )?;
        self.counts[i] += 1;
        Ok(())
    }

    /// Adds a file as an attachment.
    pub fn attach(&mut self, f: &AttachedFile, now_ns: u64) -> anyhow::Result<()> {
        self.writer.attach(&mcap::Attachment {
            log_time: now_ns,
            create_time: now_ns,
            name: f.name.clone(),
            media_type: f.media_type.clone(),
            data: std::borrow::Cow::Borrowed(&f.data),
        })?;
        Ok(())
    }

    /// Adds a metadata record.
    pub fn metadata(&mut self, name: &str, map: BTreeMap<String, String>) -> anyhow::Result<()> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata: map,
        })?;
        Ok(())
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}
