//! `felbrake replay` and `felbrake convert`: the command line around
//! [`felbrake::replay`] and [`felbrake::candump`].

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use controller::Network;
use felbrake::candump;
use felbrake::clock::{Clock, MonotonicClock};
use felbrake::config::{Compression, Config};
use felbrake::logger::{Logger, LoggerOptions};
use felbrake::logread::LogReader;
use felbrake::queue::LogSink;
use felbrake::record::{Event, FrameJson, Record, WeightsReason, topic};
use felbrake::replay::{
    CycleStream, CycleTiming, ReplayedCycle, Replayer, RunHead, RunSummary, SummaryBuilder, WhatIf,
};

/// Learning switch of a what-if.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    /// On.
    On,
    /// Off.
    Off,
}

/// Arguments of `felbrake replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The log: a felbrake MCAP file (several for the parts of a rotated
    /// run, first part first), or a bus log made by `felbrake convert` from
    /// a candump log.
    #[arg(required = true, value_name = "LOG.mcap")]
    pub logs: Vec<PathBuf>,
    /// What-if: the controller and receive settings of this configuration
    /// file instead of the logged ones.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// What-if: start from these weights instead of the logged initial ones.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// What-if: learning on or off.
    #[arg(long, value_enum)]
    pub learning: Option<OnOff>,
    /// Write the replayed run to this MCAP file (same channels as the
    /// daemon's log).
    #[arg(long, value_name = "FILE.mcap")]
    pub out: Option<PathBuf>,
    /// Instead of replaying through the controller, play the logged received
    /// frames onto this CAN interface at their logged timing (like
    /// canplayer), for another felbrake or a tool on the bus. A log of a
    /// vehicle profile's several buses plays each bus onto its own: give
    /// them in the profile's order, comma-separated (`vcan0,vcan1`; the
    /// log's `felbrake.profile` metadata names the buses).
    #[arg(long, value_name = "IFACE[,IFACE...]", conflicts_with_all = ["config", "weights", "learning", "out"])]
    pub to_bus: Option<String>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `felbrake convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// Input: a candump -l log (`.log`) or a felbrake MCAP file (`.mcap`).
    pub input: PathBuf,
    /// Output: `.mcap` for a candump input, `.log` (candump -l format) for
    /// an MCAP input.
    pub output: PathBuf,
    /// Interface name written into the candump log (a log of a vehicle
    /// profile's several buses names each bus's interface as logged).
    #[arg(long, default_value = "can0")]
    pub iface: String,
    /// The car's configuration (its `[vehicle] profile` and
    /// `[can.interfaces]`): which bus each interface of a candump log is,
    /// and which frames are felbrake's own. Needed for a log of several
    /// buses; without it a candump log is felbrake's own message set on
    /// one interface.
    #[arg(long, short, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Leave out the frames of a candump log that felbrake's bus log cannot
    /// keep (CAN FD, remote, error frames, extended frames with an ID of
    /// 0x7FF or less), and say how many, instead of refusing the log at the
    /// first one.
    #[arg(long)]
    pub skip_foreign: bool,
}

/// Both paths name the same existing file (through links too).
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

fn is_mcap(p: &Path) -> bool {
    p.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// `felbrake convert`.
pub fn convert(a: &ConvertArgs) -> Result<()> {
    match (is_mcap(&a.input), is_mcap(&a.output)) {
        (false, true) => {
            let input = std::fs::File::open(&a.input)
                .with_context(|| format!("reading {}", a.input.display()))?;
            let map = match &a.config {
                Some(p) => candump::BusMap::of(&felbrake::vehicle::load(&Config::load(p)?)?),
                None => candump::BusMap::Single,
            };
            let (frames, skipped) = candump::candump_to_mcap(
                std::io::BufReader::with_capacity(64 * 1024, input),
                a.skip_foreign,
                &a.input.display().to_string(),
                &a.output,
                map,
            )
            .with_context(|| a.input.display().to_string())?;
            if skipped.total() > 0 {
                eprintln!(
                    "{}: left out {} CAN FD, {} remote, {} error and {} extended frames with an ID of 0x7FF or less",
                    a.input.display(),
                    skipped.fd,
                    skipped.remote,
                    skipped.error,
                    skipped.extended_low_id
                );
            }
            eprintln!(
                "{}: {} frames -> {}",
                a.input.display(),
                frames,
                a.output.display()
            );
        }
        (true, false) => {
            let mut log =
                LogReader::open(&a.input).with_context(|| a.input.display().to_string())?;
            let file = std::fs::File::create(&a.output)
                .with_context(|| format!("writing {}", a.output.display()))?;
            let mut out = std::io::BufWriter::with_capacity(64 * 1024, file);
            let w = candump::mcap_to_candump(&mut log, &a.iface, &mut out)
                .with_context(|| a.input.display().to_string())?;
            out.flush()
                .with_context(|| format!("writing {}", a.output.display()))?;
            if let Some(t) = &log.truncated {
                eprintln!("warning: {} ends early: {t}", a.input.display());
            }
            if w.out_of_order > 0 {
                eprintln!(
                    "warning: {} frames came more than {} s after later ones and are out of time order",
                    w.out_of_order,
                    candump::REORDER_WINDOW_NS as f64 * 1e-9
                );
            }
            eprintln!(
                "{}: {} frames -> {}",
                a.input.display(),
                w.frames,
                a.output.display()
            );
        }
        _ => {
            bail!("convert a candump log (.log) to .mcap, or an .mcap file to a candump log (.log)")
        }
    }
    Ok(())
}

/// `felbrake replay`: the log streamed cycle by cycle, so that its memory
/// does not grow with the log's length.
pub fn run(a: &ReplayArgs) -> Result<()> {
    if let Some(out) = &a.out
        && let Some(log) = a.logs.iter().find(|l| same_file(l, out))
    {
        anyhow::bail!(
            "--out {} is the log being replayed ({}): it would be overwritten; choose another file",
            out.display(),
            log.display()
        );
    }
    if let Some(iface) = &a.to_bus {
        return to_bus(&a.logs, iface);
    }
    let mut what = WhatIf::default();
    // A bus log runs on the car the configuration names (a felbrake log
    // on the car it logged).
    let mut bus_car = None;
    if let Some(p) = &a.config {
        let cfg = Config::load(p)?;
        what.controller = Some(cfg.controller);
        what.can_rx = Some(cfg.can_rx);
        bus_car = Some(cfg);
    }
    if let Some(p) = &a.weights {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        what.weights =
            Some(Network::from_json(&text).with_context(|| format!("weights {}", p.display()))?);
    }
    what.learning = a.learning.map(|l| l == OnOff::On);

    // A candump log has nothing to compare with; the controller runs on
    // the given (or default) configuration and weights.
    let bus_car = match bus_car {
        Some(cfg) => felbrake::vehicle::load(&cfg)?,
        None => felbrake::vehicle::Car::felbrake("can0"),
    };
    let mut stream = CycleStream::open(&a.logs, || {
        let mut config = Config::default();
        if let Some(c) = what.controller {
            config.controller = c;
        }
        if let Some(n) = what.can_rx {
            config.can_rx = n;
        }
        let initial = what
            .weights
            .unwrap_or_else(|| Network::random(config.controller.network.seed));
        RunHead {
            config,
            initial,
            config_toml: String::new(),
            car: bus_car,
            identify: false,
        }
    })?;
    let bus_log = stream.bus_log;
    let exact = what.is_exact() && !bus_log;
    let Some(first) = stream.next_cycle()? else {
        bail!("the log holds no control cycle");
    };
    let mut writer = match &a.out {
        Some(p) => Some(ReplayWriter::start(
            p,
            &stream.head,
            &first.timing,
            &what,
            &a.logs,
        )?),
        None => None,
    };
    let mut replayer = Replayer::new(&stream.head, &what);
    let (mut logged, mut ours) = (SummaryBuilder::default(), SummaryBuilder::default());
    let mut progress = Progress::new(stream.head.config.period_ns());
    let mut next = Some(first);
    let streamed = (|| -> Result<()> {
        while let Some(lc) = next.take() {
            let c = replayer.step(&lc);
            if let Some(w) = writer.as_mut() {
                w.push(&c);
            }
            if let Some((j, _)) = &lc.logged {
                logged.push(j);
            }
            ours.push(&c.json);
            progress.tick(stream.cycles());
            next = stream.next_cycle()?;
        }
        Ok(())
    })();
    // What was replayed is written out even when the log turns out damaged
    // further on; the damage is still the result.
    if let Some(w) = writer {
        w.finish(true)?;
    }
    streamed?;
    let cycles = stream.cycles();
    if let Some(t) = stream.truncated() {
        eprintln!("note: the log ends early ({t}); replayed its {cycles} whole cycles");
    }
    if exact && stream.dropped() > 0 {
        eprintln!(
            "note: the daemon dropped {} log records; frames it read may be missing, so the replay may diverge",
            stream.dropped()
        );
    }
    let (logged, ours) = (logged.finish(), ours.finish());
    let divergence = replayer.divergence();
    if a.json {
        let j = serde_json::json!({
            "exact": exact,
            "cycles": cycles,
            "truncated": stream.truncated(),
            "divergence": divergence,
            "logged": if bus_log { None } else { Some(logged) },
            "replayed": ours,
        });
        println!("{j}");
    } else {
        print_side_by_side(&logged, &ours, bus_log);
    }
    if exact {
        match divergence {
            Some(d) => bail!("the replay diverges from the log at {d}"),
            None => eprintln!(
                "replay matches the log: {cycles} cycles, every /control/cycle record and BRAKE_CMD byte for byte"
            ),
        }
    } else if let Some(d) = divergence {
        eprintln!("what-if: first difference from the log at {d}");
    }
    Ok(())
}

/// A line on a terminal every few seconds of a long replay.
struct Progress {
    on: bool,
    period_s: f64,
    start: std::time::Instant,
    next: Duration,
}

impl Progress {
    fn new(period_ns: u64) -> Self {
        use std::io::IsTerminal;
        Self {
            on: std::io::stderr().is_terminal(),
            period_s: period_ns as f64 * 1e-9,
            start: std::time::Instant::now(),
            next: Duration::from_secs(5),
        }
    }

    fn tick(&mut self, cycles: u64) {
        // The clock is read once per 1024 cycles: a replay runs at millions.
        if !self.on || !cycles.is_multiple_of(1024) || self.start.elapsed() < self.next {
            return;
        }
        self.next += Duration::from_secs(5);
        eprintln!(
            "  {cycles} cycles replayed ({:.0} s of driving) in {:.0} s",
            cycles as f64 * self.period_s,
            self.start.elapsed().as_secs_f64()
        );
    }
}

fn print_side_by_side(l: &RunSummary, r: &RunSummary, bus_log: bool) {
    let opt = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |x| format!("{x:.3}"));
    println!(
        "{:<34} {:>12} {:>12}",
        "",
        if bus_log { "" } else { "logged" },
        "replayed"
    );
    let rows: [(&str, String, String); 7] = [
        ("cycles", l.cycles.to_string(), r.cycles.to_string()),
        (
            "braking cycles",
            l.braking_cycles.to_string(),
            r.braking_cycles.to_string(),
        ),
        ("stop gap, m", opt(l.stop_gap_m), opt(r.stop_gap_m)),
        (
            "RMS velocity error, m/s",
            format!("{:.4}", l.rms_v_error_mps),
            format!("{:.4}", r.rms_v_error_mps),
        ),
        (
            "peak jerk (100 ms wheel speed), m/s^3",
            format!("{:.2}", l.peak_jerk_mps3),
            format!("{:.2}", r.peak_jerk_mps3),
        ),
        (
            "RMS I_cmd while braking, A",
            format!("{:.4}", l.rms_i_cmd_a),
            format!("{:.4}", r.rms_i_cmd_a),
        ),
        (
            "feedback share",
            format!("{:.3}", l.feedback_share),
            format!("{:.3}", r.feedback_share),
        ),
    ];
    for (name, a, b) in rows {
        println!(
            "{name:<34} {:>12} {b:>12}",
            if bus_log { String::new() } else { a }
        );
    }
    println!(
        "(open loop: the replay sees the logged frames, so the car's motion, stop gap and jerk are the logged ones; the commands, pattern and learning are the replay's)"
    );
}

/// Writes a replayed run through the daemon's own logger.
struct ReplayWriter {
    sink: LogSink,
    logger: Logger,
    last_state: Option<can_defs::CtrlState>,
    last_t: u64,
    last_params: Option<([f64; controller::network::N_PARAMS], u64)>,
}

impl ReplayWriter {
    /// The replayed run's log carries the configuration and weights it ran
    /// with (the what-if's), so that it replays exactly in turn.
    fn start(
        path: &Path,
        head: &RunHead,
        first: &CycleTiming,
        what: &WhatIf,
        sources: &[PathBuf],
    ) -> Result<Self> {
        let mut cfg = head.config.clone();
        if let Some(c) = what.controller {
            cfg.controller = c;
        }
        if let Some(n) = what.can_rx {
            cfg.can_rx = n;
        }
        if let Some(l) = what.learning {
            cfg.controller.learning = l;
        }
        let initial = what.weights.unwrap_or(head.initial);
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let prefix = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .context("--out needs a file name")?;
        let mut meta = BTreeMap::new();
        meta.insert("toml".to_string(), head.config_toml.clone());
        if head.identify {
            meta.insert(
                felbrake::replay::MODE_KEY.to_string(),
                felbrake::replay::MODE_IDENTIFY.to_string(),
            );
        }
        meta.insert(
            "effective".to_string(),
            serde_json::to_string(&cfg).unwrap_or_default(),
        );
        meta.insert(
            "felbrake_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        meta.insert(
            "replay_of".to_string(),
            sources
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(","),
        );
        let (mut sink, rx) = felbrake::queue::channel(4096, true);
        let (wall, first) = (first.t_wall_ns, first.t_mono_ns);
        let o = LoggerOptions {
            dir: dir.to_path_buf(),
            prefix,
            max_file_bytes: u64::MAX,
            max_file_age: Duration::MAX,
            compression: Compression::Zstd,
            flush_interval: Duration::from_secs(1),
            sync_interval: Duration::from_secs(3600),
            metadata: std::iter::once(("felbrake.config".to_string(), meta))
                .chain(
                    felbrake::vehicle::metadata(&head.car)
                        .map(|m| (felbrake::vehicle::METADATA.to_string(), m)),
                )
                .collect(),
            wall_minus_mono_ns: i128::from(wall) - i128::from(first),
            single_file: true,
        };
        let (logger, _text) =
            Logger::spawn(o, rx).with_context(|| format!("writing {}", path.display()))?;
        sink.push(Record::Weights(
            first,
            WeightsReason::Start,
            0,
            initial.params(),
        ));
        Ok(Self {
            sink,
            logger,
            last_state: None,
            last_t: first,
            last_params: None,
        })
    }

    fn push(&mut self, c: &ReplayedCycle<'_>) {
        let t = c.log.timing.t_mono_ns;
        for (f, v) in c.logged.rx.iter().zip(&c.verdicts) {
            self.sink.push(Record::Rx(*f, *v));
        }
        let out = &c.log.out;
        self.sink.push(Record::Tx(out.cmd, true));
        self.sink.push(Record::Tx(out.status, true));
        let st = out.outputs.state;
        if let Some(prev) = self.last_state
            && prev != st
        {
            self.sink.push(Record::Event(
                t,
                Event::State {
                    from: prev,
                    to: st,
                    fault: out.outputs.fault,
                },
            ));
        }
        self.last_state = Some(st);
        self.sink.push(Record::Cycle(c.log));
        self.last_t = t;
        self.last_params = Some((c.params, c.updates));
    }

    fn finish(mut self, any: bool) -> Result<()> {
        if any && let Some((p, u)) = self.last_params {
            self.sink
                .push(Record::Weights(self.last_t, WeightsReason::Shutdown, u, p));
        }
        drop(self.sink);
        let r = self.logger.finish();
        if r.errors > 0 || r.lost > 0 {
            bail!(
                "writing the replayed run: {} errors, {} records lost",
                r.errors,
                r.lost
            );
        }
        for f in &r.files {
            eprintln!("replayed run written to {}", f.display());
        }
        Ok(())
    }
}

/// Frames the reader may decode ahead of the sender: about a second of
/// felbrake's own traffic (some 60 ms of a saturated 500 kbit/s bus), so
/// that its work comes in small pieces between frames.
const TO_BUS_QUEUE_FRAMES: usize = 256;

/// Plays the logged received frames onto `iface` at their logged timing,
/// read from the files as they are played.
///
/// A reader thread parses the files (a chunk's decompression and the JSON
/// of each record) and hands frames through a bounded queue, so the sending
/// thread does nothing between two frames but sleep and write: the timing
/// of the replay does not carry a chunk's decompression. Started under a
/// real-time policy (`chrt -f`), the sender keeps it and the reader drops
/// to the background, so that the reader runs only when the sender waits.
fn to_bus(paths: &[PathBuf], iface: &str) -> Result<()> {
    use socketcan::{CanSocket, Socket};
    let readers = paths
        .iter()
        .map(|p| {
            LogReader::open(p)
                .map(|r| (p.clone(), r))
                .with_context(|| p.display().to_string())
        })
        .collect::<Result<Vec<_>>>()?;
    let socks = iface
        .split(',')
        .map(|i| {
            CanSocket::open(i).with_context(|| {
                format!(
                    "opening CAN interface {i} (does it exist and is it up? `ip link show {i}`)"
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut clock = MonotonicClock;
    eprintln!("playing the received frames of {} onto {iface}", {
        let names: Vec<_> = paths.iter().map(|p| p.display().to_string()).collect();
        names.join(", ")
    });
    let (tx, rx) = std::sync::mpsc::sync_channel(TO_BUS_QUEUE_FRAMES);
    let reader = std::thread::Builder::new()
        .name("replay-read".into())
        .spawn(move || {
            // Failing only leaves it at the sender's priority.
            let _ = felbrake::rt::set_background();
            read_rx_frames(readers, &tx)
        })
        .context("starting the log reader thread")?;
    let start = clock.now_ns();
    let mut t0 = None;
    let (mut sent, mut failed) = (0u64, 0u64);
    let mut next_report = start + 5_000_000_000;
    let mut read_error = None;
    for item in rx {
        let f = match item {
            Ok(f) => f,
            Err(e) => {
                read_error = Some(e);
                break;
            }
        };
        let t0 = *t0.get_or_insert(f.t_ns);
        clock.sleep_until(start + f.t_ns.saturating_sub(t0));
        let Some(cf) = can_defs::socket::to_socketcan(&f) else {
            failed += 1;
            continue;
        };
        // One interface takes every bus; several, each bus its own.
        let sock = match socks.as_slice() {
            [one] => one,
            many => match many.get(usize::from(f.bus)) {
                Some(s) => s,
                None => {
                    failed += 1;
                    continue;
                }
            },
        };
        match sock.write_frame(&cf) {
            Ok(()) => sent += 1,
            Err(e) => {
                failed += 1;
                if failed.is_power_of_two() {
                    eprintln!("send failed ({failed} so far): {e}");
                }
            }
        }
        let now = clock.now_ns();
        if now >= next_report {
            eprintln!(
                "  {:.1} s played, {sent} frames sent",
                (now - start) as f64 * 1e-9
            );
            next_report = now + 5_000_000_000;
        }
    }
    if reader.join().is_err() {
        bail!("the log reader thread panicked");
    }
    if let Some(e) = read_error {
        return Err(e);
    }
    if t0.is_none() {
        bail!("the log holds no received frame to play");
    }
    eprintln!("played {sent} frames onto {iface}, {failed} failed");
    if failed > 0 {
        bail!("{failed} frames could not be sent");
    }
    Ok(())
}

/// The reader thread of [`to_bus`]: every `/can/rx` frame of the files in
/// order, then the end; an error is sent as the last item. It stops when the
/// sender has gone.
fn read_rx_frames(
    readers: Vec<(PathBuf, LogReader<std::io::BufReader<std::fs::File>>)>,
    tx: &std::sync::mpsc::SyncSender<Result<can_defs::Frame>>,
) {
    for (path, mut reader) in readers {
        let mut k = 0u64;
        loop {
            let item = match reader.next_message() {
                Ok(None) => break,
                Ok(Some(m)) if reader.topic_of(&m) != Some(topic::CAN_RX) => continue,
                Ok(Some(m)) => FrameJson::parse_mono(&m.data)
                    .map_err(|e| anyhow::anyhow!("{}: /can/rx record {k}: {e}", path.display())),
                Err(e) => Err(anyhow::Error::new(e).context(path.display().to_string())),
            };
            k += 1;
            let stop = item.is_err();
            if tx.send(item).is_err() || stop {
                return;
            }
        }
    }
}
