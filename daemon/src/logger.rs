//! The MCAP logger thread: takes the control thread's records from the ring
//! and writes them as JSON messages with JSON Schemas, chunked and
//! compressed, a new file per run and per size limit.
//!
//! A chunk is finished at least every `flush_interval_ms`, so that a kill -9
//! loses no more than that, and the file is fsync'ed every
//! `sync_interval_ms` against power loss. On a write error (disk full,
//! directory gone) the logger reports it, drops records (counting them) and
//! tries a new file every few seconds, so that the control loop is never
//! affected and logging recovers when it can.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use can_defs::FaultCode;
use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;

use crate::config::Compression;
use crate::record::{
    CycleJson, Event, FrameJson, LogJson, Record, Timestamp, WeightsJson, WeightsReason, schema_of,
    topic, verdict_name,
};

/// Log levels of `foxglove.Log`.
pub mod level {
    /// Informational.
    pub const INFO: u8 = 2;
    /// Warning.
    pub const WARNING: u8 = 3;
    /// Error.
    pub const ERROR: u8 = 4;
}

/// Where and how to log.
#[derive(Debug, Clone)]
pub struct LoggerOptions {
    /// Directory of the files.
    pub dir: PathBuf,
    /// File names start with this.
    pub prefix: String,
    /// Start a new file past this size, bytes.
    pub max_file_bytes: u64,
    /// Start a new file after it has been open this long (what bounds the
    /// writer's chunk index, kept in memory until the file is finished).
    pub max_file_age: Duration,
    /// Chunk compression.
    pub compression: Compression,
    /// Finish a chunk this often.
    pub flush_interval: Duration,
    /// fsync this often.
    pub sync_interval: Duration,
    /// MCAP metadata records written at the head of every file.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Wall-clock minus monotonic time, ns, to stamp messages with wall time.
    pub wall_minus_mono_ns: i128,
    /// One file named `<prefix>.mcap`, never rotated (replays, conversions).
    pub single_file: bool,
}

/// What the logger did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LoggerReport {
    /// Files written, in order.
    pub files: Vec<PathBuf>,
    /// Messages written.
    pub messages: u64,
    /// Records lost inside the logger (write errors).
    pub lost: u64,
    /// Write errors met.
    pub errors: u64,
    /// Bytes written.
    pub bytes: u64,
}

/// A running logger.
#[derive(Debug)]
pub struct Logger {
    thread: std::thread::JoinHandle<LoggerReport>,
    stop: Arc<AtomicBool>,
    text: mpsc::Sender<LogJson>,
}

/// A handle that other threads use to put lines into `/log`.
#[derive(Debug, Clone)]
pub struct TextLog(mpsc::Sender<LogJson>);

impl TextLog {
    /// Logs a line at `level` with the wall-clock time `wall_ns`.
    pub fn line(&self, level: u8, wall_ns: u64, message: impl Into<String>) {
        let _ = self.0.send(LogJson {
            timestamp: Timestamp::from_ns(wall_ns),
            level,
            message: message.into(),
            name: "felbrake".into(),
            file: String::new(),
            line: 0,
        });
    }
}

struct Channels {
    cycle: u16,
    rx: u16,
    tx: u16,
    weights: u16,
    log: u16,
}

struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// A second descriptor of the same file, for fsync and its size: the
    /// writer does not lend out its own while writing.
    handle: File,
    ch: Channels,
    seq: u32,
    opened: Instant,
}

impl McapFile {
    fn create(path: &Path, o: &LoggerOptions, part: u32) -> Result<Self, mcap::McapError> {
        // A run's own parts never replace a file that is there (O_EXCL);
        // a single named file (`replay --out`) is the user's to overwrite,
        // and so is a device or fifo put at the name on purpose.
        let special = std::fs::metadata(path).is_ok_and(|m| !m.is_file());
        let file = if o.single_file || special {
            File::create(path)?
        } else {
            File::create_new(path)?
        };
        let handle = file.try_clone()?;
        let compression = match o.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        // Single-threaded compression: zstd's worker threads would each
        // lock an 8 MiB stack and tens of MiB of buffers under mlockall.
        // Level 1: its 512 KiB window still spans a whole 128 KiB chunk
        // (each chunk is its own frame, so a longer one finds nothing
        // more), and its workspace is about a third of the default level
        // 3's (2 MiB window), all of it locked; a step-2 log is 1.1 %
        // larger.
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .compression_threads(0)
            .compression_level(1)
            .profile("")
            .library(concat!("felbrake ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(128 * 1024))
            .create(BufWriter::with_capacity(64 * 1024, file))?;
        let no_meta = BTreeMap::new();
        let s_cycle =
            writer.add_schema("felbrake.Cycle", "jsonschema", &schema_of::<CycleJson>())?;
        let s_frame =
            writer.add_schema("felbrake.CanFrame", "jsonschema", &schema_of::<FrameJson>())?;
        let s_weights = writer.add_schema(
            "felbrake.Weights",
            "jsonschema",
            &schema_of::<WeightsJson>(),
        )?;
        let s_log = writer.add_schema("foxglove.Log", "jsonschema", &schema_of::<LogJson>())?;
        let ch = Channels {
            cycle: writer.add_channel(s_cycle, topic::CYCLE, "json", &no_meta)?,
            rx: writer.add_channel(s_frame, topic::CAN_RX, "json", &no_meta)?,
            tx: writer.add_channel(s_frame, topic::CAN_TX, "json", &no_meta)?,
            weights: writer.add_channel(s_weights, topic::WEIGHTS, "json", &no_meta)?,
            log: writer.add_channel(s_log, topic::LOG, "json", &no_meta)?,
        };
        for (name, m) in &o.metadata {
            let mut m = m.clone();
            m.insert("file_part".into(), part.to_string());
            writer.write_metadata(&Metadata {
                name: name.clone(),
                metadata: m,
            })?;
        }
        writer.flush()?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            handle,
            ch,
            seq: 0,
            opened: Instant::now(),
        })
    }

    fn write<T: Serialize>(
        &mut self,
        channel: u16,
        log_time: u64,
        msg: &T,
    ) -> Result<u64, mcap::McapError> {
        let data =
            serde_json::to_vec(msg).map_err(|e| mcap::McapError::Io(std::io::Error::other(e)))?;
        self.seq = self.seq.wrapping_add(1);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id: channel,
                sequence: self.seq,
                log_time,
                publish_time: log_time,
            },
            &data,
        )?;
        Ok(data.len() as u64)
    }

    fn size(&self) -> u64 {
        self.handle.metadata().map_or(0, |m| m.len())
    }

    /// Finishes the open chunk and writes it out: what is in the file up to
    /// here stays readable whatever happens next.
    fn flush(&mut self) -> Result<(), mcap::McapError> {
        self.writer.flush()
    }

    fn sync(&mut self) -> Result<(), mcap::McapError> {
        self.flush()?;
        self.handle.sync_data()?;
        Ok(())
    }

    fn finish(mut self) -> Result<PathBuf, mcap::McapError> {
        self.writer.finish()?;
        let mut inner = self.writer.into_inner();
        inner.flush()?;
        self.handle.sync_all()?;
        Ok(self.path)
    }
}

/// Formats an event from the control thread as a `/log` line.
pub fn event_text(e: &Event) -> (u8, String) {
    match *e {
        Event::State { from, to, fault } => {
            if fault == FaultCode::None {
                (level::INFO, format!("state {from:?} -> {to:?}"))
            } else {
                (
                    level::ERROR,
                    format!("state {from:?} -> {to:?}: fault {fault:?}"),
                )
            }
        }
        Event::Rejected { id, verdict, total } => (
            level::WARNING,
            format!(
                "frame 0x{id:03X} rejected: {} ({total} rejected so far)",
                verdict_name(verdict)
            ),
        ),
        // The first bus as before (a log on one bus reads as it always did).
        Event::Bus {
            bus: 0,
            fault: Some(f),
        } => (level::ERROR, format!("CAN bus fault: {f:?}")),
        Event::Bus {
            bus: 0,
            fault: None,
        } => (level::INFO, "CAN bus recovered".to_string()),
        Event::Bus {
            bus,
            fault: Some(f),
        } => (level::ERROR, format!("CAN bus {bus} fault: {f:?}")),
        Event::Bus { bus, fault: None } => (level::INFO, format!("CAN bus {bus} recovered")),
        Event::SendFailed { id, errno } => (
            level::ERROR,
            format!(
                "sending 0x{id:03X} failed: {}",
                std::io::Error::from_raw_os_error(errno)
            ),
        ),
        Event::Overrun { late_ns } => (
            level::WARNING,
            format!("cycle overran its period by {:.3} ms", late_ns as f64 / 1e6),
        ),
        Event::NonFinite => (
            level::ERROR,
            "network output not finite: feedback only".to_string(),
        ),
    }
}

/// An MCAP error with its cause: "I/O error" alone does not say "Permission
/// denied" or "No space left on device".
fn describe(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!("{e}: {io}"),
        other => other.to_string(),
    }
}

struct State {
    o: LoggerOptions,
    file: Option<McapFile>,
    part: u32,
    report: LoggerReport,
    retry_at: Option<Instant>,
}

impl State {
    fn log_time(&self, mono_ns: u64) -> u64 {
        (i128::from(mono_ns) + self.o.wall_minus_mono_ns).max(0) as u64
    }

    fn open_next(&mut self) {
        self.part += 1;
        if !self.o.single_file {
            // The names have 1 s resolution: a second start within it
            // (systemd's Restart= after a crash, two simulations) takes
            // PREFIX-2, PREFIX-3, ... rather than the first run's log,
            // the one most needed.
            let base = self.o.prefix.clone();
            let mut n = 1;
            while std::fs::metadata(
                self.o
                    .dir
                    .join(format!("{}-{:03}.mcap", self.o.prefix, self.part)),
            )
            .is_ok_and(|m| m.is_file())
            {
                n += 1;
                self.o.prefix = format!("{base}-{n}");
            }
        }
        let path = if self.o.single_file {
            self.o.dir.join(format!("{}.mcap", self.o.prefix))
        } else {
            self.o
                .dir
                .join(format!("{}-{:03}.mcap", self.o.prefix, self.part))
        };
        let result = std::fs::create_dir_all(&self.o.dir)
            .map_err(mcap::McapError::from)
            .and_then(|()| McapFile::create(&path, &self.o, self.part));
        match result {
            Ok(f) => {
                tracing::info!(file = %path.display(), "logging to MCAP");
                self.report.files.push(path);
                self.file = Some(f);
                self.retry_at = None;
            }
            Err(e) => self.failed(&e),
        }
    }

    fn failed(&mut self, e: &mcap::McapError) {
        self.report.errors += 1;
        tracing::error!(
            error = %describe(e),
            dir = %self.o.dir.display(),
            "MCAP logging failed; records are dropped until a new file can be written (retrying every 2 s)"
        );
        // What was finished before stays readable; the broken writer goes
        // (its drop tries to write the summary and ignores failure).
        drop(self.file.take());
        self.retry_at = Some(Instant::now() + Duration::from_secs(2));
    }

    fn write<T: Serialize>(&mut self, pick: fn(&Channels) -> u16, mono_ns: u64, msg: &T) {
        if self.file.is_none() {
            if self.retry_at.is_some_and(|t| Instant::now() >= t) {
                self.open_next();
            }
            if self.file.is_none() {
                self.report.lost += 1;
                return;
            }
        }
        let log_time = self.log_time(mono_ns);
        let Some(f) = self.file.as_mut() else { return };
        let ch = pick(&f.ch);
        match f.write(ch, log_time, msg) {
            Ok(n) => {
                self.report.messages += 1;
                self.report.bytes += n;
            }
            Err(e) => {
                self.report.lost += 1;
                self.failed(&e);
            }
        }
    }

    fn record(&mut self, r: &Record) {
        match r {
            Record::Cycle(c) => {
                self.write(|c| c.cycle, c.timing.t_mono_ns, &CycleJson::from_log(c))
            }
            Record::Rx(f, v) => {
                let j = FrameJson {
                    t_mono_ns: f.t_ns,
                    id: f.id,
                    bus: f.bus,
                    data: f.payload().to_vec(),
                    status: verdict_name(*v).to_string(),
                };
                self.write(|c| c.rx, f.t_ns, &j);
            }
            Record::Tx(f, ok) => {
                let j = FrameJson {
                    t_mono_ns: f.t_ns,
                    id: f.id,
                    bus: f.bus,
                    data: f.payload().to_vec(),
                    status: if *ok { "sent" } else { "failed" }.to_string(),
                };
                self.write(|c| c.tx, f.t_ns, &j);
            }
            Record::Weights(t, reason, updates, params) => {
                self.write(
                    |c| c.weights,
                    *t,
                    &WeightsJson::new(*t, *reason, *updates, params),
                );
                // The starting weights make a log replayable: their chunk is
                // finished at once, so that a kill in the first flush interval
                // (the watchdog on a loop stopped at start) still leaves a log
                // that replays as far as it goes.
                if *reason == WeightsReason::Start
                    && let Some(f) = self.file.as_mut()
                    && let Err(e) = f.flush()
                {
                    self.failed(&e);
                }
            }
            Record::Event(t, e) => {
                let (lvl, message) = event_text(e);
                let log_time = self.log_time(*t);
                self.text(
                    &LogJson {
                        timestamp: Timestamp::from_ns(log_time),
                        level: lvl,
                        message,
                        name: "felbrake.control".into(),
                        file: String::new(),
                        line: 0,
                    },
                    *t,
                );
            }
        }
    }

    fn text(&mut self, l: &LogJson, mono_ns: u64) {
        self.write(|c| c.log, mono_ns, l);
    }

    fn maintain(&mut self, last_flush: &mut Instant, last_sync: &mut Instant) {
        let now = Instant::now();
        if now.duration_since(*last_flush) >= self.o.flush_interval {
            *last_flush = now;
            if let Some(f) = self.file.as_mut()
                && let Err(e) = f.flush()
            {
                self.failed(&e);
            }
        }
        if now.duration_since(*last_sync) >= self.o.sync_interval {
            *last_sync = now;
            if let Some(f) = self.file.as_mut()
                && let Err(e) = f.sync()
            {
                self.failed(&e);
            }
        }
        let full = !self.o.single_file
            && self.file.as_ref().is_some_and(|f| {
                f.size() >= self.o.max_file_bytes
                    || now.duration_since(f.opened) >= self.o.max_file_age
            });
        if full {
            self.close();
            self.open_next();
        }
        if self.file.is_none() && self.retry_at.is_some_and(|t| now >= t) {
            self.open_next();
        }
    }

    fn close(&mut self) {
        if let Some(f) = self.file.take() {
            let path = f.path.clone();
            match f.finish() {
                Ok(_) => {
                    tracing::info!(file = %path.display(), "MCAP file finished");
                }
                Err(e) => {
                    self.report.errors += 1;
                    tracing::error!(file = %path.display(), error = %describe(&e), "finishing the MCAP file failed");
                }
            }
        }
    }
}

impl Logger {
    /// Starts the logger thread on the consumer end of the ring. The first
    /// file is created before this returns, so that a bad directory is
    /// reported at start (and then retried); only a failure to start the
    /// thread is an error.
    pub fn spawn(
        o: LoggerOptions,
        mut rx: crate::queue::LogSource,
    ) -> std::io::Result<(Self, TextLog)> {
        let stop = Arc::new(AtomicBool::new(false));
        let (text_tx, text_rx) = mpsc::channel::<LogJson>();
        let mut st = State {
            o,
            file: None,
            part: 0,
            report: LoggerReport::default(),
            retry_at: None,
        };
        // A directory that cannot be written does not stop the daemon: the
        // brake matters more than its log. The error is reported now and
        // the logger retries every 2 s.
        st.open_next();
        let stop2 = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("felbrake-log".into())
            // Locked under mlockall: no more than it needs.
            .stack_size(512 * 1024)
            .spawn(move || {
                let mut last_flush = Instant::now();
                let mut last_sync = Instant::now();
                loop {
                    let mut n = 0;
                    while let Some(r) = rx.pop() {
                        st.record(&r);
                        n += 1;
                        if n % 256 == 0 {
                            st.maintain(&mut last_flush, &mut last_sync);
                        }
                    }
                    while let Ok(l) = text_rx.try_recv() {
                        let mono = (i128::from(l.timestamp.sec) * 1_000_000_000
                            + i128::from(l.timestamp.nsec)
                            - st.o.wall_minus_mono_ns)
                            .max(0) as u64;
                        st.text(&l, mono);
                    }
                    st.maintain(&mut last_flush, &mut last_sync);
                    let stopping = stop2.load(Ordering::Acquire) || rx.is_abandoned();
                    if stopping && rx.is_empty() {
                        break;
                    }
                    if n == 0 {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
                while let Ok(l) = text_rx.try_recv() {
                    let t = st.o.wall_minus_mono_ns;
                    let mono = (i128::from(l.timestamp.sec) * 1_000_000_000
                        + i128::from(l.timestamp.nsec)
                        - t)
                        .max(0) as u64;
                    st.text(&l, mono);
                }
                st.close();
                st.report
            })?;
        Ok((
            Self {
                thread,
                stop,
                text: text_tx.clone(),
            },
            TextLog(text_tx),
        ))
    }

    /// A handle for `/log` lines from other threads.
    pub fn text(&self) -> TextLog {
        TextLog(self.text.clone())
    }

    /// Writes what is queued, finishes the file (summary and footer) and
    /// returns what was written. Call it explicitly: dropping the logger
    /// would lose the errors of finishing.
    pub fn finish(self) -> LoggerReport {
        self.stop.store(true, Ordering::Release);
        self.thread.join().unwrap_or_default()
    }
}
