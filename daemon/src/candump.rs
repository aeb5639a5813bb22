//! candump `-l` logs (can-utils) and their conversion to and from MCAP, so
//! that drives logged by can-utils replay through felbrake and felbrake's
//! frames can be read by can-utils (canplayer, log2asc, ...).
//!
//! A candump log line is `(SECONDS.MICROS) IFACE ID#DATA`, the ID in hex
//! (3 digits standard, 8 extended), DATA as hex pairs; the socketcan
//! crate's `dump` module reads it by can-utils' grammar. felbrake's bus log
//! holds classic data frames by their ID, standard up to 0x7FF and extended
//! above it, so an ID is never changed: a CAN FD frame (`ID##F...`), a
//! remote frame (`ID#R`), an error frame and an extended frame whose ID a
//! standard one could have (`000001A0#...`) cannot be kept, and are refused
//! with their line number, or left out and counted when asked
//! ([`parse_log`]).

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::Path;

use can_defs::{BrakeCmd, BrakeCtrlStatus, Frame, Message};

use crate::logread::{LogFile, LogReader};
use crate::record::{FrameJson, schema_of, topic};

/// A frame of a bus log, with its interface.
#[derive(Debug, Clone, PartialEq)]
pub struct BusFrame {
    /// Timestamp, ns (candump: wall-clock time).
    pub t_ns: u64,
    /// Interface name.
    pub iface: String,
    /// The frame (`t_ns` as above).
    pub frame: Frame,
}

/// A line that is not a candump log line, or a frame the bus log cannot
/// keep.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {reason}")]
pub struct CandumpError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub reason: String,
    /// A well-formed frame of a kind felbrake's bus log cannot keep.
    pub foreign: Option<Foreign>,
}

/// Frames of a candump log that felbrake's bus log cannot keep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Foreign {
    /// A CAN FD frame.
    Fd,
    /// A remote frame.
    Remote,
    /// An extended frame with an ID of 0x7FF or less, which the bus log
    /// would read back as a standard frame.
    ExtendedLowId,
    /// An error frame (`candump -e`): the controller's report, not traffic.
    Error,
}

/// How many frames of each foreign kind [`parse_log`] left out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Skipped {
    /// CAN FD frames.
    pub fd: usize,
    /// Remote frames.
    pub remote: usize,
    /// Extended frames with an ID a standard frame could have.
    pub extended_low_id: usize,
    /// Error frames.
    pub error: usize,
}

impl Skipped {
    /// All frames left out.
    pub fn total(&self) -> usize {
        self.fd + self.remote + self.extended_low_id + self.error
    }
}

/// Parses one line; Ok(None) for an empty line; a frame the bus log cannot
/// keep is an error with [`CandumpError::foreign`] set.
///
/// The grammar is can-utils', read by the socketcan crate's `dump` module
/// (six digits of microseconds, a 3-digit standard or an 8-digit extended
/// ID, `#` data, `##` CAN FD, `#R` remote, error frames by CAN_ERR_FLAG);
/// this adds the line number and what felbrake's bus log can keep.
pub fn parse_line(line: &str, number: usize) -> Result<Option<BusFrame>, CandumpError> {
    use socketcan::dump::{ParseError, Reader};
    use socketcan::{CanAnyFrame, CanFrame, EmbeddedFrame, Frame as _};
    let err = |reason: &str| CandumpError {
        line: number,
        reason: reason.to_string(),
        foreign: None,
    };
    let foreign = |kind: Foreign, what: &str| CandumpError {
        line: number,
        reason: format!(
            "{what}: felbrake's bus log keeps classic data frames with their IDs only \
             (convert --skip-foreign leaves such frames out and counts them)"
        ),
        foreign: Some(kind),
    };
    let line = line.trim();
    if line.is_empty() {
        return Ok(None);
    }
    let record = match Reader::from_reader(line.as_bytes()).next_record() {
        Ok(Some(r)) => r,
        Ok(None) => return Ok(None),
        Err(ParseError::InvalidTimestamp) => {
            return Err(err(
                "bad timestamp (expected `(SECONDS.MICROSECONDS)`, six digits after the point)",
            ));
        }
        Err(ParseError::UnexpectedEndOfLine) => {
            return Err(err("expected `(TIME) IFACE ID#DATA`"));
        }
        Err(ParseError::InvalidCanFrame) => {
            return Err(err(
                "bad frame (expected ID#DATA: 3 hex digits up to 7FF or 8 up to 1FFFFFFF, up to 8 data bytes as hex pairs)",
            ));
        }
        Err(e) => return Err(err(&format!("not a candump log line ({e})"))),
    };
    let data = match record.frame {
        CanAnyFrame::Normal(f) => f,
        CanAnyFrame::Remote(_) => return Err(foreign(Foreign::Remote, "a remote frame")),
        CanAnyFrame::Fd(_) => return Err(foreign(Foreign::Fd, "a CAN FD frame")),
        CanAnyFrame::Error(_) => return Err(foreign(Foreign::Error, "an error frame")),
    };
    let frame = CanFrame::Data(data);
    let id = frame.raw_id();
    if frame.is_extended() && id <= 0x7FF {
        return Err(foreign(
            Foreign::ExtendedLowId,
            "an extended frame with an ID of 0x7FF or less",
        ));
    }
    let t_ns = record
        .t_us
        .checked_mul(1000)
        .ok_or_else(|| err("timestamp beyond 2554 (u64 nanoseconds)"))?;
    Ok(Some(BusFrame {
        t_ns,
        iface: record.device,
        frame: Frame::new(id, frame.data(), t_ns),
    }))
}

/// The longest line read, bytes: a candump line is under 100, so a longer
/// one (a binary file, a fifo from /dev/zero) is an error, not memory.
pub const MAX_LINE_BYTES: usize = 4096;

/// Reads a candump log line by line: memory stays at one line however
/// large the input. A frame the bus log cannot keep is an error with its
/// line number, or, with `skip_foreign`, left out and counted.
#[derive(Debug)]
pub struct CandumpReader<R> {
    input: R,
    line: Vec<u8>,
    number: usize,
    skip_foreign: bool,
    /// Frames left out so far.
    pub skipped: Skipped,
}

impl<R: std::io::BufRead> CandumpReader<R> {
    /// A reader of `input`.
    pub fn new(input: R, skip_foreign: bool) -> Self {
        Self {
            input,
            line: Vec::with_capacity(128),
            number: 0,
            skip_foreign,
            skipped: Skipped::default(),
        }
    }

    /// The next frame, or None at the end.
    pub fn next_frame(&mut self) -> Result<Option<BusFrame>, ConvertError> {
        use std::io::{BufRead, Read};
        loop {
            self.line.clear();
            let n = (&mut self.input)
                .take(MAX_LINE_BYTES as u64 + 1)
                .read_until(b'\n', &mut self.line)?;
            if n == 0 {
                return Ok(None);
            }
            self.number += 1;
            let err = |reason: String| CandumpError {
                line: self.number,
                reason,
                foreign: None,
            };
            if n > MAX_LINE_BYTES {
                return Err(err(format!(
                    "longer than {MAX_LINE_BYTES} bytes: not a candump log"
                ))
                .into());
            }
            let text = std::str::from_utf8(&self.line)
                .map_err(|_| err("not text: not a candump log".into()))?;
            match parse_line(text.trim_end_matches(['\n', '\r']), self.number) {
                Ok(Some(f)) => return Ok(Some(f)),
                Ok(None) => {}
                Err(e) if self.skip_foreign && e.foreign.is_some() => match e.foreign {
                    Some(Foreign::Fd) => self.skipped.fd += 1,
                    Some(Foreign::Remote) => self.skipped.remote += 1,
                    Some(Foreign::Error) => self.skipped.error += 1,
                    _ => self.skipped.extended_low_id += 1,
                },
                Err(e) => return Err(e.into()),
            }
        }
    }
}

/// Parses a whole log held in memory (tests, the fuzzer); see
/// [`CandumpReader`].
pub fn parse_log(text: &str, skip_foreign: bool) -> Result<(Vec<BusFrame>, Skipped), CandumpError> {
    let mut r = CandumpReader::new(text.as_bytes(), skip_foreign);
    let mut out = Vec::new();
    loop {
        match r.next_frame() {
            Ok(Some(f)) => out.push(f),
            Ok(None) => return Ok((out, r.skipped)),
            Err(ConvertError::Candump(e)) => return Err(e),
            Err(e) => {
                return Err(CandumpError {
                    line: r.number,
                    reason: e.to_string(),
                    foreign: None,
                });
            }
        }
    }
}

/// One candump log line.
pub fn format_line(t_ns: u64, iface: &str, f: &Frame) -> String {
    let id = if f.id > 0x7FF {
        format!("{:08X}", f.id)
    } else {
        format!("{:03X}", f.id)
    };
    let data: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
    format!(
        "({}.{:06}) {iface} {id}#{data}",
        t_ns / 1_000_000_000,
        (t_ns % 1_000_000_000) / 1000
    )
}

/// Why a conversion failed.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    /// Reading or writing.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The MCAP writer.
    #[error("writing MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The candump input.
    #[error("candump log: {0}")]
    Candump(#[from] CandumpError),
    /// A frame record that does not parse.
    #[error("{0}")]
    Malformed(String),
    /// The MCAP input.
    #[error(transparent)]
    Log(#[from] crate::logread::LogReadError),
    /// A frame on an interface the conversion cannot file under a bus.
    #[error("{0}")]
    Buses(String),
}

/// How far back in log time a frame may come after a later one and still
/// be put in its place: the logger writes a cycle's received frames after
/// the previous cycle's command, so the file is in time order only to
/// within a cycle or two.
pub const REORDER_WINDOW_NS: u64 = 1_000_000_000;

/// At most this many frames wait to be put in time order (bounding the
/// memory of [`mcap_to_candump`] whatever the log's size); beyond, the
/// earliest is written.
pub const REORDER_MAX_FRAMES: usize = 1 << 16;

/// What [`mcap_to_candump`] wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CandumpWritten {
    /// Lines written.
    pub frames: u64,
    /// Frames that came later than [`REORDER_WINDOW_NS`] behind a frame
    /// already written, so are out of time order in the output.
    pub out_of_order: u64,
}

/// The frames of a felbrake MCAP log (`/can/rx` and `/can/tx`) as a
/// candump log, in time order (the MCAP log time, wall clock), streamed
/// from `log` to `out` with a bounded reordering window. A log of a
/// vehicle profile's buses (its `felbrake.profile` metadata) puts each
/// bus's frames on the interface its run had; any other on `iface`.
pub fn mcap_to_candump<R: std::io::Read, W: std::io::Write>(
    log: &mut LogReader<R>,
    iface: &str,
    mut out: W,
) -> Result<CandumpWritten, ConvertError> {
    use std::cmp::Reverse;
    let mut waiting: std::collections::BinaryHeap<Reverse<(u64, u64, String)>> =
        std::collections::BinaryHeap::new();
    let mut written = CandumpWritten::default();
    let mut last_written_ns = 0u64;
    let mut write = |line: (u64, u64, String), w: &mut CandumpWritten| {
        if line.0 < last_written_ns {
            w.out_of_order += 1;
        }
        last_written_ns = last_written_ns.max(line.0);
        w.frames += 1;
        writeln!(out, "{}", line.2)
    };
    let mut k = 0u64;
    let mut ifaces: Option<Vec<String>> = None;
    while let Some(m) = log.next_message()? {
        // The metadata precedes the messages: known by the first one.
        if ifaces.is_none() {
            ifaces = Some(match log.metadata_of(crate::vehicle::METADATA) {
                Some(meta) => {
                    crate::vehicle::from_metadata(Some(meta))
                        .map_err(|e| ConvertError::Malformed(e.to_string()))?
                        .interfaces
                }
                None => vec![iface.to_string()],
            });
        }
        if !matches!(log.topic_of(&m), Some(topic::CAN_RX | topic::CAN_TX)) {
            continue;
        }
        let j: FrameJson = serde_json::from_slice(&m.data)
            .map_err(|e| ConvertError::Malformed(format!("frame record {k}: {e}")))?;
        let f = j
            .frame(m.log_time_ns)
            .map_err(|e| ConvertError::Malformed(format!("frame record {k}: {e}")))?;
        waiting.push(Reverse((
            m.log_time_ns,
            k,
            format_line(
                m.log_time_ns,
                ifaces
                    .as_deref()
                    .and_then(|i| i.get(usize::from(f.bus)))
                    .map_or(iface, String::as_str),
                &f,
            ),
        )));
        k += 1;
        let horizon = m.log_time_ns.saturating_sub(REORDER_WINDOW_NS);
        while let Some(Reverse(first)) = waiting.peek() {
            if first.0 > horizon && waiting.len() <= REORDER_MAX_FRAMES {
                break;
            }
            if let Some(Reverse(line)) = waiting.pop() {
                write(line, &mut written)?;
            }
        }
    }
    while let Some(Reverse(line)) = waiting.pop() {
        write(line, &mut written)?;
    }
    Ok(written)
}

/// A bus log's MCAP header names its writer `felbrake <version> convert`:
/// a bus log is known by it at its start, before its metadata.
pub fn is_buslog_library(library: &str) -> bool {
    library.starts_with("felbrake ") && library.ends_with(" convert")
}

/// The metadata record that marks an MCAP file as a bus log.
pub const BUSLOG_METADATA: &str = "felbrake.buslog";

/// Which bus each interface of a candump log is, and which frames are
/// felbrake's own.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusMap {
    /// felbrake's own message set on one bus: BRAKE_CMD and
    /// BRAKE_CTRL_STATUS are felbrake's; a second interface is refused
    /// (the same identifier may be other messages there).
    Single,
    /// A vehicle profile's buses: each interface its bus, felbrake's own
    /// frames its command and status on the actuator's bus.
    Car {
        /// The interface of each bus, in the profile's order.
        interfaces: Vec<String>,
        /// (bus, identifier) of the command and of the status.
        own: [(u8, u32); 2],
        /// `pt=can0,radar=can1`, for messages.
        describe: String,
    },
}

impl BusMap {
    /// The map of `car`'s buses (felbrake's own message set: one bus).
    pub fn of(car: &crate::vehicle::Car) -> Self {
        let v = &car.vehicle;
        if std::sync::Arc::ptr_eq(v, &can_defs::profile::Vehicle::felbrake()) {
            return Self::Single;
        }
        let bus = v.output.bus;
        Self::Car {
            interfaces: car.interfaces.clone(),
            own: [(bus, v.output.cmd.id), (bus, v.output.status.id)],
            describe: car.describe(),
        }
    }
}

/// Writes an MCAP bus log frame by frame: felbrake's own frames
/// (BRAKE_CMD, BRAKE_CTRL_STATUS, on the actuator's bus for a vehicle
/// profile) on `/can/tx`, all others on `/can/rx` with the status
/// `unchecked` and their bus; the timestamps as they are. The metadata
/// record that marks it as a bus log, with the interfaces seen, comes last.
pub struct BusLogWriter {
    map: BusMap,
    w: mcap::Writer<BufWriter<std::fs::File>>,
    rx: u16,
    tx: u16,
    seq: u32,
    source: String,
    ifaces: std::collections::BTreeSet<String>,
}

impl std::fmt::Debug for BusLogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusLogWriter")
            .field("seq", &self.seq)
            .finish()
    }
}

impl BusLogWriter {
    /// A new bus log at `path`, converted from `source`, of felbrake's own
    /// message set on one bus.
    pub fn create(path: &Path, source: &str) -> Result<Self, ConvertError> {
        Self::create_for(path, source, BusMap::Single)
    }

    /// A new bus log at `path`, its frames filed by `map`.
    pub fn create_for(path: &Path, source: &str, map: BusMap) -> Result<Self, ConvertError> {
        let file = std::fs::File::create(path)?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .profile("")
            .library(concat!("felbrake ", env!("CARGO_PKG_VERSION"), " convert"))
            .create(BufWriter::new(file))?;
        let schema = w.add_schema("felbrake.CanFrame", "jsonschema", &schema_of::<FrameJson>())?;
        let none = BTreeMap::new();
        let rx = w.add_channel(schema, topic::CAN_RX, "json", &none)?;
        let tx = w.add_channel(schema, topic::CAN_TX, "json", &none)?;
        Ok(Self {
            map,
            w,
            rx,
            tx,
            seq: 0,
            source: source.to_string(),
            ifaces: Default::default(),
        })
    }

    /// Appends a frame.
    pub fn write(&mut self, bf: &BusFrame) -> Result<(), ConvertError> {
        let id = bf.frame.id;
        let (bus, own) = match &self.map {
            BusMap::Single => {
                if let Some(first) = self.ifaces.first()
                    && *first != bf.iface
                {
                    return Err(ConvertError::Buses(format!(
                        "frames on {first} and on {}: a log of several buses converts with the car's \
                         configuration (--config), which says which bus each interface is",
                        bf.iface
                    )));
                }
                (0, id == BrakeCmd::ID || id == BrakeCtrlStatus::ID)
            }
            BusMap::Car {
                interfaces,
                own,
                describe,
            } => {
                let k = interfaces
                    .iter()
                    .position(|i| *i == bf.iface)
                    .and_then(|k| u8::try_from(k).ok())
                    .ok_or_else(|| {
                        ConvertError::Buses(format!(
                            "a frame on {}, which is none of the car's buses ({describe})",
                            bf.iface
                        ))
                    })?;
                (k, own.contains(&(k, id)))
            }
        };
        if !self.ifaces.contains(&bf.iface) {
            self.ifaces.insert(bf.iface.clone());
        }
        let j = FrameJson {
            t_mono_ns: bf.t_ns,
            id: bf.frame.id,
            bus,
            data: bf.frame.payload().to_vec(),
            status: if own { "sent" } else { "unchecked" }.into(),
        };
        let data = serde_json::to_vec(&j).map_err(|e| ConvertError::Malformed(e.to_string()))?;
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: if own { self.tx } else { self.rx },
                sequence: self.seq,
                log_time: bf.t_ns,
                publish_time: bf.t_ns,
            },
            &data,
        )?;
        self.seq = self.seq.wrapping_add(1);
        Ok(())
    }

    /// Writes the metadata and finishes the file.
    pub fn finish(mut self) -> Result<(), ConvertError> {
        let mut meta = BTreeMap::new();
        meta.insert("source".to_string(), self.source.clone());
        let ifaces: Vec<&str> = self.ifaces.iter().map(String::as_str).collect();
        meta.insert("interfaces".to_string(), ifaces.join(","));
        self.w.write_metadata(&mcap::records::Metadata {
            name: BUSLOG_METADATA.into(),
            metadata: meta,
        })?;
        self.w.finish()?;
        self.w.into_inner().flush()?;
        Ok(())
    }
}

/// Writes bus frames held in memory as an MCAP bus log ([`BusLogWriter`]).
pub fn frames_to_mcap(frames: &[BusFrame], source: &str, path: &Path) -> Result<(), ConvertError> {
    let mut w = BusLogWriter::create(path, source)?;
    for bf in frames {
        w.write(bf)?;
    }
    w.finish()
}

/// Converts a candump log to an MCAP bus log, streaming: memory stays at a
/// line and a chunk however large the input. On an error the partial
/// output is removed. The frames written, and those left out.
pub fn candump_to_mcap<R: std::io::BufRead>(
    input: R,
    skip_foreign: bool,
    source: &str,
    path: &Path,
    map: BusMap,
) -> Result<(u64, Skipped), ConvertError> {
    let mut r = CandumpReader::new(input, skip_foreign);
    let mut w = BusLogWriter::create_for(path, source, map)?;
    let result = (|| {
        let mut n = 0u64;
        while let Some(f) = r.next_frame()? {
            w.write(&f)?;
            n += 1;
        }
        w.finish()?;
        Ok((n, r.skipped))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(path);
    }
    result
}

/// The frames of a bus log (or of any felbrake log's `/can/rx`), stamped
/// with their `t_mono_ns`.
pub fn rx_frames(log: &LogFile) -> Result<Vec<Frame>, ConvertError> {
    log.topic(topic::CAN_RX)
        .enumerate()
        .map(|(k, m)| {
            FrameJson::parse_mono(&m.data)
                .map_err(|e| ConvertError::Malformed(format!("/can/rx record {k}: {e}")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip_and_bad_lines_are_errors_not_panics() {
        let l = "(1765750000.012345) vcan0 1A0#00A1E803E803E803";
        let f = parse_line(l, 1).unwrap().unwrap();
        assert_eq!(f.t_ns, 1_765_750_000_012_345_000);
        assert_eq!((f.frame.id, f.frame.len), (0x1A0, 8));
        assert_eq!(format_line(f.t_ns, &f.iface, &f.frame), l);
        let ext = parse_line("(1.500000) can0 18FF0011#", 2).unwrap().unwrap();
        assert_eq!(
            (ext.frame.id, ext.frame.len, ext.t_ns),
            (0x18FF_0011, 0, 1_500_000_000)
        );
        assert_eq!(
            format_line(ext.t_ns, "can0", &ext.frame),
            "(1.500000) can0 18FF0011#"
        );
        // Kept or refused, never changed: FD, remote and an extended frame
        // with a standard-looking ID are refused; a 3-digit ID beyond 11
        // bits is not a standard frame.
        let kind = |l: &str| parse_line(l, 3).unwrap_err().foreign;
        assert_eq!(kind("(1.000000) can0 123#R"), Some(Foreign::Remote));
        assert_eq!(kind("(1.000000) can0 123##1AA"), Some(Foreign::Fd));
        assert_eq!(
            kind("(1.000000) can0 000001A0#00"),
            Some(Foreign::ExtendedLowId)
        );
        assert_eq!(
            kind("(1.000000) can0 20000004#000C000000000000"),
            Some(Foreign::Error)
        );
        assert_eq!(kind("(1.000000) can0 800#00"), None);
        let log = "(1.000000) can0 1A0#00\n(1.100000) can0 123#R\n(1.200000) can0 000001A0#00\n\
                   (1.300000) can0 123##1AA\n(1.400000) can0 20000004#000C000000000000\n";
        let e = parse_log(log, false).unwrap_err();
        assert_eq!((e.line, e.foreign), (2, Some(Foreign::Remote)));
        let (frames, skipped) = parse_log(log, true).unwrap();
        assert_eq!(frames.len(), 1);
        assert_eq!(
            skipped,
            Skipped {
                fd: 1,
                remote: 1,
                extended_low_id: 1,
                error: 1
            }
        );
        for bad in [
            "garbage",
            "(x.1) can0 123#00",
            "(1.000000) can0 12#00",
            "(1.000000) can0 123#0",
            "(1.000000) can0 123#001122334455667788",
            "(1.000000) can0 FFFFFFFF#00",
            "(1.000000) can0 123",
            "(99999999999999999999.000000) can0 123#00",
            "(1.0000000001) can0 123#00",
            "(1.5) can0 123#00",
        ] {
            assert!(parse_line(bad, 9).is_err(), "{bad}");
        }
    }

    #[test]
    fn an_endless_line_is_an_error_at_its_number_not_memory() {
        // A fifo from /dev/zero: one line that never ends.
        let mut r = CandumpReader::new(std::io::BufReader::new(std::io::repeat(0)), false);
        let e = r.next_frame().unwrap_err().to_string();
        assert!(
            e.contains("line 1") && e.contains("longer than 4096"),
            "{e}"
        );
        let text = "(1.000000) vcan0 1A0#00\n(1.100000) vcan0 1A0#01\n\u{1}\u{ff}";
        let mut r = CandumpReader::new(text.as_bytes(), false);
        assert!(r.next_frame().unwrap().is_some());
        assert!(r.next_frame().unwrap().is_some());
        let e = r.next_frame().unwrap_err().to_string();
        assert!(e.contains("line 3"), "{e}");
    }

    #[test]
    fn a_conversion_that_fails_leaves_no_partial_output() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("bus.mcap");
        let text = "(1.000000) vcan0 1A0#00\n(1.100000) vcan0 1A0##F00\n";
        let e = candump_to_mcap(text.as_bytes(), false, "t", &out, BusMap::Single).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        assert!(!out.exists());
        let (n, skipped) =
            candump_to_mcap(text.as_bytes(), true, "t", &out, BusMap::Single).unwrap();
        assert_eq!((n, skipped.fd), (1, 1));
        let log = LogFile::read_path(&out).unwrap();
        assert!(log.truncated.is_none());
        let meta = log.metadata_of(BUSLOG_METADATA).unwrap();
        assert_eq!(meta.get("interfaces").map(String::as_str), Some("vcan0"));
        assert_eq!(rx_frames(&log).unwrap().len(), 1);
    }
}
