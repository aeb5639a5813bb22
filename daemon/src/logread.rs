//! Reading felbrake's MCAP logs back: for the tests, `felbrake replay` and
//! the reports. Tolerant of a file cut short (killed mid-write): everything
//! up to the last whole record is returned, with where and why it ended.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::read::{ChunkFlattener, Options};
use mcap::records::Record as McapRecord;

/// Why a log could not be read at all.
#[derive(Debug, thiserror::Error)]
pub enum LogReadError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// It does not start with the MCAP magic bytes.
    #[error("not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap,
    /// An MCAP file broken before its first message.
    #[error("unreadable MCAP file: {0}")]
    Broken(String),
}

/// A channel with its schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The topic.
    pub topic: String,
    /// Message encoding (`json`).
    pub message_encoding: String,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding (`jsonschema`).
    pub schema_encoding: String,
    /// The schema itself.
    pub schema: Vec<u8>,
}

/// One message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogMessage {
    /// Index into [`LogFile::channels`] by channel ID.
    pub channel_id: u16,
    /// Log time, ns since the epoch.
    pub log_time_ns: u64,
    /// The payload.
    pub data: Vec<u8>,
}

/// A log file as read.
#[derive(Debug, Clone, Default)]
pub struct LogFile {
    /// The writer's `library` field (felbrake writes `felbrake <version>`).
    pub library: String,
    /// Channels by ID.
    pub channels: BTreeMap<u16, ChannelInfo>,
    /// Metadata records, in order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Messages in file order.
    pub messages: Vec<LogMessage>,
    /// Where the file ended early, when it did: the error after the last
    /// whole record, with the byte count read. None: read to its end.
    pub truncated: Option<String>,
}

impl LogFile {
    /// Reads a file.
    pub fn read_path(path: &Path) -> Result<Self, LogReadError> {
        let bytes = std::fs::read(path).map_err(|source| LogReadError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::read(&bytes)
    }

    /// Reads the bytes of a file.
    pub fn read(bytes: &[u8]) -> Result<Self, LogReadError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(LogReadError::NotMcap);
        }
        let mut out = Self::default();
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        let reader = ChunkFlattener::new_with_options(
            bytes,
            Options::IgnoreEndMagic | Options::ValidateChunkCrcs,
        )
        .map_err(|e| LogReadError::Broken(e.to_string()))?;
        let mut ended_cleanly = false;
        for r in reader {
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    out.truncated = Some(format!(
                        "{e}, after {} messages{}",
                        out.messages.len(),
                        out.messages
                            .last()
                            .map(|m| format!(" (last at log time {} ns)", m.log_time_ns))
                            .unwrap_or_default()
                    ));
                    break;
                }
            };
            match r {
                McapRecord::Header(h) => out.library = h.library,
                McapRecord::Schema { header, data } => {
                    schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                McapRecord::Channel(c) => {
                    let (name, enc, schema) =
                        schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    out.channels.insert(
                        c.id,
                        ChannelInfo {
                            topic: c.topic,
                            message_encoding: c.message_encoding,
                            schema_name: name,
                            schema_encoding: enc,
                            schema,
                        },
                    );
                }
                McapRecord::Message { header, data } => out.messages.push(LogMessage {
                    channel_id: header.channel_id,
                    log_time_ns: header.log_time,
                    data: data.into_owned(),
                }),
                McapRecord::Metadata(m) => out.metadata.push((m.name, m.metadata)),
                McapRecord::DataEnd(_) | McapRecord::Footer(_) => ended_cleanly = true,
                _ => {}
            }
        }
        if out.truncated.is_none() && !ended_cleanly {
            out.truncated = Some(format!(
                "the file ends without its summary, after {} messages",
                out.messages.len()
            ));
        }
        if out.channels.is_empty() && out.messages.is_empty() && out.truncated.is_some() {
            return Err(LogReadError::Broken(out.truncated.unwrap_or_default()));
        }
        Ok(out)
    }

    /// The channel ID of a topic.
    pub fn channel_of(&self, topic: &str) -> Option<u16> {
        self.channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .map(|(&id, _)| id)
    }

    /// The messages of a topic, in order.
    pub fn topic<'a>(&'a self, topic: &str) -> impl Iterator<Item = &'a LogMessage> + 'a {
        let id = self.channel_of(topic);
        self.messages
            .iter()
            .filter(move |m| Some(m.channel_id) == id)
    }

    /// The messages of a topic, parsed.
    pub fn parsed<T: serde::de::DeserializeOwned>(&self, topic: &str) -> Result<Vec<T>, String> {
        self.topic(topic)
            .enumerate()
            .map(|(k, m)| {
                serde_json::from_slice(&m.data).map_err(|e| format!("{topic} message {k}: {e}"))
            })
            .collect()
    }

    /// A metadata record by name.
    pub fn metadata_of(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}
