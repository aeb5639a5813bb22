//! Reading felbrake's MCAP logs back: for the tests, `felbrake replay` and
//! the reports. Tolerant of a file cut short (killed mid-write): everything
//! up to the last whole record is returned, with where and why it ended.
//!
//! The reader walks the MCAP records itself rather than through the mcap
//! crate's reader, because that one trusts length fields inside records
//! (a fuzzed file made it ask for gigabytes): here every length is checked
//! against the bytes that are there before anything is allocated, a chunk
//! decompresses to at most its declared size (itself bounded), and a chunk
//! whose CRC does not match ends the file. Only the data section is read;
//! the summary repeats it.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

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
    /// Not a regular file (a fifo, a device): a log is read from a file.
    #[error("not a regular file (a log is read from a file, not a fifo or a device)")]
    NotAFile,
    /// Reading it would take more memory than the machine has available.
    #[error(
        "a log of {size_mib} MiB needs about {need_mib} MiB of memory to read, and {available_mib} MiB \
         are available (the reader holds the whole log; felbrake's logs rotate at log.max_file_mib, 256 by default)"
    )]
    TooLarge {
        /// Its size, MiB.
        size_mib: u64,
        /// What reading it takes, MiB.
        need_mib: u64,
        /// MemAvailable, MiB.
        available_mib: u64,
    },
    /// An MCAP file broken before its first message.
    #[error("unreadable MCAP file: {0}")]
    Broken(String),
    /// A whole record of the file is damaged (its CRC, its compression or
    /// its contents), or a complete file's records do not add up: not a
    /// log cut short by a crash, whose last record is merely incomplete.
    #[error("damaged MCAP file at byte {offset}: {reason}; what follows is not read")]
    Damaged {
        /// Where the damaged record starts, bytes from the file's start.
        offset: usize,
        /// What is wrong.
        reason: String,
    },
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
    /// whole record. None: read to its end.
    pub truncated: Option<String>,
}

/// Reading a log takes about this many times its size in memory: the
/// file, its decompressed messages (JSON compresses about 6:1) and what
/// the replay parses from them (measured: BENCHMARKS.md).
pub const READ_MEMORY_FACTOR: u64 = 16;

/// MemAvailable of /proc/meminfo, bytes (None where it cannot be read).
fn mem_available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib.saturating_mul(1024))
}

/// The MCAP magic bytes.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// A chunk larger than this, decompressed, is refused (felbrake writes
/// 128 KiB chunks).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const METADATA: u8 = 0x0C;
    pub const DATA_END: u8 = 0x0F;
}

/// A bounds-checked cursor over one record's body.
struct Body<'a>(&'a [u8]);

impl<'a> Body<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if n > self.0.len() {
            return Err(format!(
                "a field of {n} bytes where {} remain",
                self.0.len()
            ));
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Ok(a)
    }
    fn u16(&mut self) -> Result<u16, String> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn bytes32(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn string(&mut self) -> Result<String, String> {
        let b = self.bytes32()?;
        String::from_utf8(b.to_vec()).map_err(|_| "a string that is not UTF-8".to_string())
    }
    fn map(&mut self) -> Result<BTreeMap<String, String>, String> {
        let mut inner = Body(self.bytes32()?);
        let mut m = BTreeMap::new();
        while !inner.0.is_empty() {
            let k = inner.string()?;
            let v = inner.string()?;
            m.insert(k, v);
        }
        Ok(m)
    }
    fn rest(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.0)
    }
}

/// Splits `buf` into records; returns them and, when the buffer ends in
/// the middle of one, why.
/// One record: its opcode, its body and its offset in the buffer read.
type Record<'a> = (u8, &'a [u8], usize);

/// The records of `buf`, and what cut the list short, if anything did.
fn records(buf: &[u8]) -> (Vec<Record<'_>>, Option<String>) {
    let mut out = Vec::new();
    let mut rest = buf;
    let mut at = 0usize;
    while !rest.is_empty() {
        if rest.len() < 9 {
            return (out, Some(format!("a record header cut short at byte {at}")));
        }
        let opcode = rest[0];
        let mut l = [0u8; 8];
        l.copy_from_slice(&rest[1..9]);
        let len = u64::from_le_bytes(l);
        if len > (rest.len() - 9) as u64 {
            return (
                out,
                Some(format!(
                    "record 0x{opcode:02X} at byte {at} needs {len} bytes, {} remain",
                    rest.len() - 9
                )),
            );
        }
        let len = len as usize;
        out.push((opcode, &rest[9..9 + len], at));
        rest = &rest[9 + len..];
        at += 9 + len;
    }
    (out, None)
}

fn decompress(compression: &str, data: &[u8], size: u64) -> Result<Vec<u8>, String> {
    if size > MAX_CHUNK_BYTES {
        return Err(format!(
            "a chunk of {size} bytes (at most {MAX_CHUNK_BYTES})"
        ));
    }
    let out = match compression {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, size as usize).map_err(|e| format!("zstd: {e}"))?,
        "lz4" => {
            let mut d = lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?;
            let mut v = Vec::new();
            (&mut d)
                .take(size + 1)
                .read_to_end(&mut v)
                .map_err(|e| format!("lz4: {e}"))?;
            v
        }
        other => return Err(format!("compression {other:?} is not known")),
    };
    if out.len() as u64 != size {
        return Err(format!(
            "a chunk of {} bytes where its header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

impl LogFile {
    /// Reads a file: its magic first, then, if the machine has the memory
    /// for it ([`READ_MEMORY_FACTOR`] times its size), the rest.
    pub fn read_path(path: &Path) -> Result<Self, LogReadError> {
        let io = |source| LogReadError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let meta = f.metadata().map_err(io)?;
        if !meta.is_file() {
            return Err(LogReadError::NotAFile);
        }
        let mut magic = [0u8; MAGIC.len()];
        if f.read_exact(&mut magic).is_err() || &magic != MAGIC {
            return Err(LogReadError::NotMcap);
        }
        let need = meta.len().saturating_mul(READ_MEMORY_FACTOR);
        if let Some(available) = mem_available_bytes()
            && need > available
        {
            return Err(LogReadError::TooLarge {
                size_mib: meta.len() >> 20,
                need_mib: need >> 20,
                available_mib: available >> 20,
            });
        }
        let mut bytes = Vec::with_capacity(usize::try_from(meta.len()).unwrap_or(0));
        bytes.extend_from_slice(&magic);
        f.read_to_end(&mut bytes).map_err(io)?;
        Self::read(&bytes)
    }

    /// Reads the bytes of a file.
    pub fn read(bytes: &[u8]) -> Result<Self, LogReadError> {
        if !bytes.starts_with(MAGIC) {
            return Err(LogReadError::NotMcap);
        }
        let mut out = Self::default();
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        // A file that ends with the magic was finished: its records fill
        // what lies between the two magics, and a list cut short there is
        // damage (a length field hit), not a crash.
        let finished = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC);
        let end = if finished {
            bytes.len() - MAGIC.len()
        } else {
            bytes.len()
        };
        let (recs, cut) = records(&bytes[MAGIC.len()..end]);
        if let Some(c) = &cut
            && finished
        {
            return Err(LogReadError::Damaged {
                offset: MAGIC.len() + recs.last().map_or(0, |r| r.2 + 9 + r.1.len()),
                reason: format!("a finished file whose records do not add up ({c})"),
            });
        }
        let mut ended = false;
        let mut trouble = None;
        for (opcode, body, at) in recs {
            let damaged = |reason: String| LogReadError::Damaged {
                offset: MAGIC.len() + at,
                reason,
            };
            match opcode {
                op::CHUNK => {
                    let inner = (|| {
                        let mut b = Body(body);
                        let (_start, _end) = (b.u64()?, b.u64()?);
                        let size = b.u64()?;
                        let crc = b.u32()?;
                        let compression = b.string()?;
                        let n = b.u64()?;
                        let n = usize::try_from(n).map_err(|_| "a chunk too long".to_string())?;
                        let data = b.take(n)?;
                        let raw = decompress(&compression, data, size)?;
                        if crc != 0 && crc32fast::hash(&raw) != crc {
                            return Err("a chunk whose CRC does not match".to_string());
                        }
                        Ok(raw)
                    })();
                    // A chunk is written whole: one that is here complete
                    // but does not check or parse was damaged after it was
                    // written. That is an error, not a log that ends early.
                    let raw = inner.map_err(damaged)?;
                    let (inner_recs, inner_cut) = records(&raw);
                    if let Some(c) = inner_cut {
                        return Err(damaged(format!("inside a chunk, {c}")));
                    }
                    for (o, b, _) in inner_recs {
                        out.record(o, b, &mut schemas)
                            .map_err(|e| damaged(format!("inside a chunk, {e}")))?;
                    }
                }
                op::DATA_END | op::FOOTER => {
                    ended = true;
                    break;
                }
                o => {
                    if let Err(e) = out.record(o, body, &mut schemas) {
                        trouble = Some(e);
                        break;
                    }
                }
            }
        }
        let n = out.messages.len();
        let last = out
            .messages
            .last()
            .map(|m| format!(" (last at log time {} ns)", m.log_time_ns))
            .unwrap_or_default();
        out.truncated = match (trouble, cut, ended) {
            (Some(t), _, _) => Some(format!("{t}, after {n} messages{last}")),
            (None, _, true) => None,
            (None, Some(c), false) => Some(format!("{c}, after {n} messages{last}")),
            (None, None, false) => Some(format!(
                "the file ends without its summary, after {n} messages{last}"
            )),
        };
        if out.channels.is_empty() && out.messages.is_empty() && out.truncated.is_some() {
            return Err(LogReadError::Broken(out.truncated.unwrap_or_default()));
        }
        Ok(out)
    }

    fn record(
        &mut self,
        opcode: u8,
        body: &[u8],
        schemas: &mut BTreeMap<u16, (String, String, Vec<u8>)>,
    ) -> Result<(), String> {
        let mut b = Body(body);
        let what = |e: String| format!("record 0x{opcode:02X}: {e}");
        match opcode {
            op::HEADER => {
                let _profile = b.string().map_err(what)?;
                self.library = b.string().map_err(what)?;
            }
            op::SCHEMA => {
                let id = b.u16().map_err(what)?;
                let name = b.string().map_err(what)?;
                let encoding = b.string().map_err(what)?;
                let data = b.bytes32().map_err(what)?.to_vec();
                schemas.insert(id, (name, encoding, data));
            }
            op::CHANNEL => {
                let id = b.u16().map_err(what)?;
                let schema_id = b.u16().map_err(what)?;
                let topic = b.string().map_err(what)?;
                let message_encoding = b.string().map_err(what)?;
                let _meta = b.map().map_err(what)?;
                let (schema_name, schema_encoding, schema) =
                    schemas.get(&schema_id).cloned().unwrap_or_default();
                self.channels.insert(
                    id,
                    ChannelInfo {
                        topic,
                        message_encoding,
                        schema_name,
                        schema_encoding,
                        schema,
                    },
                );
            }
            op::MESSAGE => {
                let channel_id = b.u16().map_err(what)?;
                let _sequence = b.u32().map_err(what)?;
                let log_time_ns = b.u64().map_err(what)?;
                let _publish = b.u64().map_err(what)?;
                self.messages.push(LogMessage {
                    channel_id,
                    log_time_ns,
                    data: b.rest().to_vec(),
                });
            }
            op::METADATA => {
                let name = b.string().map_err(what)?;
                let m = b.map().map_err(what)?;
                self.metadata.push((name, m));
            }
            // Message indexes, attachments and the rest: not needed here.
            _ => {}
        }
        Ok(())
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
