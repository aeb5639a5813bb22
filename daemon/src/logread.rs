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
//!
//! [`LogReader`] streams: one record, or one chunk, at a time, so its
//! memory is bounded by [`MAX_RECORD_BYTES`] plus [`MAX_CHUNK_BYTES`]
//! (about 0.3 MiB for felbrake's own 128 KiB chunks) whatever the size of
//! the file; `replay` and `convert` read through it. [`LogFile`] collects
//! a whole file for the tests, plots and reports.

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
        "a log of {size_mib} MiB needs about {need_mib} MiB of memory to read whole, and {available_mib} MiB \
         are available (plot holds the whole log, replay and convert stream it; felbrake's logs rotate at \
         log.max_file_mib, 256 by default)"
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

/// The ID of the channel of `topic` among `channels`.
fn channel_of(channels: &BTreeMap<u16, ChannelInfo>, topic: &str) -> Option<u16> {
    channels
        .iter()
        .find(|(_, c)| c.topic == topic)
        .map(|(&id, _)| id)
}

/// The metadata record called `name`, the first if there are several.
fn metadata_of<'a>(
    metadata: &'a [(String, BTreeMap<String, String>)],
    name: &str,
) -> Option<&'a BTreeMap<String, String>> {
    metadata.iter().find(|(n, _)| n == name).map(|(_, m)| m)
}

/// The MCAP magic bytes.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// A chunk larger than this, decompressed, is refused (felbrake writes
/// 128 KiB chunks): with [`MAX_RECORD_BYTES`] it bounds what
/// [`LogReader`] holds at once, whatever the file's size.
pub const MAX_CHUNK_BYTES: u64 = 16 << 20;

/// A record larger than this (a compressed chunk, a schema, the
/// metadata) is refused as damage rather than read into memory; records
/// felbrake does not use (indexes, attachments) are skipped unread.
pub const MAX_RECORD_BYTES: u64 = 2 * MAX_CHUNK_BYTES;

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

/// The first record of `buf`: its opcode and body, or what cuts it short
/// (`at`: where `buf` starts, for the message).
fn split_record(buf: &[u8], at: usize) -> Result<(u8, &[u8]), String> {
    if buf.len() < 9 {
        return Err(format!("a record header cut short at byte {at}"));
    }
    let opcode = buf[0];
    let mut l = [0u8; 8];
    l.copy_from_slice(&buf[1..9]);
    let len = u64::from_le_bytes(l);
    if len > (buf.len() - 9) as u64 {
        return Err(format!(
            "record 0x{opcode:02X} at byte {at} needs {len} bytes, {} remain",
            buf.len() - 9
        ));
    }
    Ok((opcode, &buf[9..9 + len as usize]))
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
    /// Reads a file whole: its magic first, then, if the machine has the
    /// memory for it ([`READ_MEMORY_FACTOR`] times its size), the rest.
    /// Replay and convert stream instead, with [`LogReader`].
    pub fn read_path(path: &Path) -> Result<Self, LogReadError> {
        let reader = LogReader::open(path)?;
        let need = reader.len.saturating_mul(READ_MEMORY_FACTOR);
        if let Some(available) = mem_available_bytes()
            && need > available
        {
            return Err(LogReadError::TooLarge {
                size_mib: reader.len >> 20,
                need_mib: need >> 20,
                available_mib: available >> 20,
            });
        }
        Self::collect(reader)
    }

    /// Reads the bytes of a file.
    pub fn read(bytes: &[u8]) -> Result<Self, LogReadError> {
        Self::collect(LogReader::from_bytes(bytes)?)
    }

    fn collect<R: Read>(mut reader: LogReader<R>) -> Result<Self, LogReadError> {
        let mut messages = Vec::new();
        while let Some(m) = reader.next_message()? {
            messages.push(m);
        }
        Ok(Self {
            library: reader.library,
            channels: reader.channels,
            metadata: reader.metadata,
            messages,
            truncated: reader.truncated,
        })
    }

    /// The channel ID of a topic.
    pub fn channel_of(&self, topic: &str) -> Option<u16> {
        channel_of(&self.channels, topic)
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
        metadata_of(&self.metadata, name)
    }
}

/// A log read message by message (see the module doc for its memory
/// bound). The header, channels and metadata fill in as they are met;
/// felbrake writes them before its first message.
#[derive(Debug)]
pub struct LogReader<R> {
    input: R,
    /// The file, for errors.
    name: String,
    /// Bytes of the file (as it was when opened).
    len: u64,
    /// Where its records end: before the closing magic of a finished file.
    end: u64,
    /// It ends with the magic: a record cut short is damage, not a crash.
    finished: bool,
    /// Offset of the next top-level record from the file's start.
    pos: u64,
    /// The writer's `library` field.
    pub library: String,
    /// Channels by ID, as met so far.
    pub channels: BTreeMap<u16, ChannelInfo>,
    /// Metadata records, as met so far.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Once [`LogReader::next_message`] has returned None: where the file
    /// ended early, if it did.
    pub truncated: Option<String>,
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// The chunk being read, decompressed, and where in it.
    chunk: Vec<u8>,
    chunk_pos: usize,
    chunk_at: u64,
    done: bool,
    messages: u64,
    last_time_ns: Option<u64>,
}

impl LogReader<std::io::BufReader<std::fs::File>> {
    /// Opens a file: a regular file, with the MCAP magic at its start.
    pub fn open(path: &Path) -> Result<Self, LogReadError> {
        use std::io::{Seek, SeekFrom};
        let name = path.display().to_string();
        let io = |source| LogReadError::Io {
            path: name.clone(),
            source,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let meta = f.metadata().map_err(io)?;
        if !meta.is_file() {
            return Err(LogReadError::NotAFile);
        }
        let len = meta.len();
        let mut magic = [0u8; MAGIC.len()];
        if f.read_exact(&mut magic).is_err() || &magic != MAGIC {
            return Err(LogReadError::NotMcap);
        }
        let mut finished = false;
        if len >= 2 * MAGIC.len() as u64 {
            f.seek(SeekFrom::End(-(MAGIC.len() as i64))).map_err(io)?;
            let mut tail = [0u8; MAGIC.len()];
            f.read_exact(&mut tail).map_err(io)?;
            finished = &tail == MAGIC;
            f.seek(SeekFrom::Start(MAGIC.len() as u64)).map_err(io)?;
        }
        Ok(Self::new(
            std::io::BufReader::with_capacity(64 * 1024, f),
            name,
            len,
            finished,
        ))
    }
}

impl<'a> LogReader<&'a [u8]> {
    /// Reads the bytes of a file.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, LogReadError> {
        if !bytes.starts_with(MAGIC) {
            return Err(LogReadError::NotMcap);
        }
        let finished = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC);
        Ok(Self::new(
            &bytes[MAGIC.len()..],
            "(bytes)".into(),
            bytes.len() as u64,
            finished,
        ))
    }
}

impl<R: Read> LogReader<R> {
    /// `input` is positioned just after the opening magic.
    fn new(input: R, name: String, len: u64, finished: bool) -> Self {
        let magic = MAGIC.len() as u64;
        Self {
            input,
            name,
            len,
            end: if finished { len - magic } else { len },
            finished,
            pos: magic,
            library: String::new(),
            channels: BTreeMap::new(),
            metadata: Vec::new(),
            truncated: None,
            schemas: BTreeMap::new(),
            chunk: Vec::new(),
            chunk_pos: 0,
            chunk_at: 0,
            done: false,
            messages: 0,
            last_time_ns: None,
        }
    }

    /// The file's size, bytes.
    pub fn len(&self) -> u64 {
        self.len
    }

    /// The file holds nothing beyond its magic.
    pub fn is_empty(&self) -> bool {
        self.len <= MAGIC.len() as u64
    }

    /// The channel ID of a topic, among the channels met so far.
    pub fn channel_of(&self, topic: &str) -> Option<u16> {
        channel_of(&self.channels, topic)
    }

    /// A metadata record by name, among those met so far.
    pub fn metadata_of(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        metadata_of(&self.metadata, name)
    }

    /// The topic of a message's channel.
    pub fn topic_of(&self, m: &LogMessage) -> Option<&str> {
        self.channels.get(&m.channel_id).map(|c| c.topic.as_str())
    }

    /// The next message, or None at the end (then [`Self::truncated`]
    /// says whether the file ended early). A damaged record is an error;
    /// reading after an error or the end returns None.
    pub fn next_message(&mut self) -> Result<Option<LogMessage>, LogReadError> {
        loop {
            let next = if self.chunk_pos < self.chunk.len() {
                self.next_in_chunk()
            } else if self.done {
                return Ok(None);
            } else {
                self.next_top_level()
            };
            match next {
                Ok(Some(m)) => return Ok(Some(self.count(m))),
                Ok(None) => {}
                Err(e) => {
                    self.done = true;
                    self.chunk.clear();
                    self.chunk_pos = 0;
                    return Err(e);
                }
            }
        }
    }

    fn count(&mut self, m: LogMessage) -> LogMessage {
        self.messages += 1;
        self.last_time_ns = Some(m.log_time_ns);
        m
    }

    /// One record of the current chunk: a message, or None for another
    /// kind of record.
    fn next_in_chunk(&mut self) -> Result<Option<LogMessage>, LogReadError> {
        let chunk = std::mem::take(&mut self.chunk);
        let r = split_record(&chunk[self.chunk_pos..], self.chunk_pos).and_then(|(o, body)| {
            self.chunk_pos += 9 + body.len();
            self.record(o, body)
        });
        if self.chunk_pos < chunk.len() {
            self.chunk = chunk;
        } else {
            self.chunk_pos = 0;
        }
        r.map_err(|e| LogReadError::Damaged {
            offset: self.chunk_at as usize,
            reason: format!("inside a chunk, {e}"),
        })
    }

    /// The next top-level record: a message outside a chunk, or None after
    /// reading another kind (a chunk opens it for [`Self::next_in_chunk`]).
    fn next_top_level(&mut self) -> Result<Option<LogMessage>, LogReadError> {
        let magic = MAGIC.len() as u64;
        let at = self.pos;
        let rel = at - magic;
        let remain = self.end - at;
        if remain == 0 {
            return self.end_of_records(End::NoSummary);
        }
        if remain < 9 {
            return self
                .end_of_records(End::Cut(format!("a record header cut short at byte {rel}")));
        }
        let mut head = [0u8; 9];
        self.read_exact(&mut head)?;
        let opcode = head[0];
        let mut l = [0u8; 8];
        l.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(l);
        if len > remain - 9 {
            return self.end_of_records(End::Cut(format!(
                "record 0x{opcode:02X} at byte {rel} needs {len} bytes, {} remain",
                remain - 9
            )));
        }
        self.pos = at + 9 + len;
        let damaged = |reason: String| LogReadError::Damaged {
            offset: at as usize,
            reason,
        };
        match opcode {
            op::DATA_END | op::FOOTER => self.end_of_records(End::Data),
            op::CHUNK | op::HEADER | op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => {
                if len > MAX_RECORD_BYTES {
                    return Err(damaged(format!(
                        "a record of {len} bytes (at most {MAX_RECORD_BYTES})"
                    )));
                }
                let mut body = vec![0u8; len as usize];
                self.read_exact(&mut body)?;
                if opcode == op::CHUNK {
                    // A chunk is written whole: one that is here complete
                    // but does not check or parse was damaged after it was
                    // written. That is an error, not a log that ends early.
                    self.chunk = chunk_contents(&body).map_err(damaged)?;
                    self.chunk_pos = 0;
                    self.chunk_at = at;
                    return Ok(None);
                }
                match self.record(opcode, &body) {
                    Ok(m) => Ok(m),
                    Err(trouble) => self.end_of_records(End::Unparsed(trouble)),
                }
            }
            // Not an MCAP record (0x00 is reserved, 0x10..0x7F unassigned):
            // damage, and a file of zeros is refused at its first record
            // rather than walked nine bytes at a time.
            0x00 | 0x10..=0x7F => Err(damaged(format!(
                "opcode 0x{opcode:02X} is not an MCAP record"
            ))),
            // Message indexes, attachments and the rest: skipped unread.
            _ => {
                let skipped = std::io::copy(&mut (&mut self.input).take(len), &mut std::io::sink())
                    .map_err(|source| self.io(source))?;
                if skipped != len {
                    return Err(self.io(std::io::ErrorKind::UnexpectedEof.into()));
                }
                Ok(None)
            }
        }
    }

    fn io(&self, source: std::io::Error) -> LogReadError {
        LogReadError::Io {
            path: self.name.clone(),
            source,
        }
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> Result<(), LogReadError> {
        self.input
            .read_exact(buf)
            .map_err(|source| LogReadError::Io {
                path: self.name.clone(),
                source,
            })
    }

    /// The records end; how decides whether the file ended early.
    fn end_of_records(&mut self, how: End) -> Result<Option<LogMessage>, LogReadError> {
        self.done = true;
        self.chunk.clear();
        let n = self.messages;
        let last = self
            .last_time_ns
            .map(|t| format!(" (last at log time {t} ns)"))
            .unwrap_or_default();
        self.truncated = match how {
            End::Data => None,
            // A finished file has all its records: one cut short there is
            // damage (a length field hit), not a crash.
            End::Cut(c) if self.finished => {
                return Err(LogReadError::Damaged {
                    offset: self.pos as usize,
                    reason: format!("a finished file whose records do not add up ({c})"),
                });
            }
            End::Cut(c) | End::Unparsed(c) => Some(format!("{c}, after {n} messages{last}")),
            End::NoSummary => Some(format!(
                "the file ends without its summary, after {n} messages{last}"
            )),
        };
        if self.channels.is_empty() && n == 0 && self.truncated.is_some() {
            return Err(LogReadError::Broken(
                self.truncated.clone().unwrap_or_default(),
            ));
        }
        Ok(None)
    }

    /// Takes one record in: a message is returned, the others are kept.
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<Option<LogMessage>, String> {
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
                self.schemas.insert(id, (name, encoding, data));
            }
            op::CHANNEL => {
                let id = b.u16().map_err(what)?;
                let schema_id = b.u16().map_err(what)?;
                let topic = b.string().map_err(what)?;
                let message_encoding = b.string().map_err(what)?;
                let _meta = b.map().map_err(what)?;
                let (schema_name, schema_encoding, schema) =
                    self.schemas.get(&schema_id).cloned().unwrap_or_default();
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
                return Ok(Some(LogMessage {
                    channel_id,
                    log_time_ns,
                    data: b.rest().to_vec(),
                }));
            }
            op::METADATA => {
                let name = b.string().map_err(what)?;
                let m = b.map().map_err(what)?;
                self.metadata.push((name, m));
            }
            _ => {}
        }
        Ok(None)
    }
}

/// How the records of a file end.
enum End {
    /// At the data end record or the footer: read whole.
    Data,
    /// At the end of the file, without its summary (killed between chunks).
    NoSummary,
    /// In the middle of a record.
    Cut(String),
    /// At a record that does not parse.
    Unparsed(String),
}

/// A chunk record's contents, decompressed and checked against its CRC.
fn chunk_contents(body: &[u8]) -> Result<Vec<u8>, String> {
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
    // Its records must add up: a chunk cut inside is damage.
    let mut at = 0;
    while at < raw.len() {
        let (_, body) = split_record(&raw[at..], at).map_err(|c| format!("inside a chunk, {c}"))?;
        at += 9 + body.len();
    }
    Ok(raw)
}
