//! `felbrake replay` and `felbrake convert`: the command line around
//! [`felbrake::replay`] and [`felbrake::candump`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use controller::Network;
use felbrake::candump::{self, BUSLOG_METADATA};
use felbrake::clock::{Clock, MonotonicClock};
use felbrake::config::{Compression, Config};
use felbrake::control::LogSink;
use felbrake::logger::{Logger, LoggerOptions};
use felbrake::logread::LogFile;
use felbrake::record::{Event, Record, WeightsReason};
use felbrake::replay::{Recording, ReplayedCycle, RunSummary, WhatIf, replay};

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
    /// canplayer), for another felbrake or a tool on the bus.
    #[arg(long, value_name = "IFACE", conflicts_with_all = ["config", "weights", "learning", "out"])]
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
    /// Interface name written into the candump log.
    #[arg(long, default_value = "can0")]
    pub iface: String,
    /// Leave out the frames of a candump log that felbrake's bus log cannot
    /// keep (CAN FD, remote, extended frames with an ID of 0x7FF or less),
    /// and say how many, instead of refusing the log at the first one.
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
            let (frames, skipped) = candump::candump_to_mcap(
                std::io::BufReader::with_capacity(64 * 1024, input),
                a.skip_foreign,
                &a.input.display().to_string(),
                &a.output,
            )
            .with_context(|| a.input.display().to_string())?;
            if skipped.total() > 0 {
                eprintln!(
                    "{}: left out {} CAN FD, {} remote and {} extended frames with an ID of 0x7FF or less",
                    a.input.display(),
                    skipped.fd,
                    skipped.remote,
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
            let log =
                LogFile::read_path(&a.input).with_context(|| a.input.display().to_string())?;
            if let Some(t) = &log.truncated {
                eprintln!("warning: {} ends early: {t}", a.input.display());
            }
            let text = candump::mcap_to_candump(&log, &a.iface)?;
            std::fs::write(&a.output, &text)
                .with_context(|| format!("writing {}", a.output.display()))?;
            eprintln!(
                "{}: {} frames -> {}",
                a.input.display(),
                text.lines().count(),
                a.output.display()
            );
        }
        _ => {
            bail!("convert a candump log (.log) to .mcap, or an .mcap file to a candump log (.log)")
        }
    }
    Ok(())
}

fn read_logs(paths: &[PathBuf]) -> Result<Vec<LogFile>> {
    paths
        .iter()
        .map(|p| LogFile::read_path(p).with_context(|| p.display().to_string()))
        .collect()
}

/// `felbrake replay`.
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
    let files = read_logs(&a.logs)?;
    if let Some(iface) = &a.to_bus {
        return to_bus(&files, iface);
    }
    let mut what = WhatIf::default();
    if let Some(p) = &a.config {
        let cfg = Config::load(p)?;
        what.controller = Some(cfg.controller);
        what.can_rx = Some(cfg.can_rx);
    }
    if let Some(p) = &a.weights {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        what.weights =
            Some(Network::from_json(&text).with_context(|| format!("weights {}", p.display()))?);
    }
    what.learning = a.learning.map(|l| l == OnOff::On);

    let bus_log = files[0].metadata_of(BUSLOG_METADATA).is_some();
    let rec = if bus_log {
        // A candump log: nothing to compare with; the controller runs on
        // the given (or default) configuration and weights.
        let mut cfg = Config::default();
        if let Some(c) = what.controller {
            cfg.controller = c;
        }
        if let Some(n) = what.can_rx {
            cfg.can_rx = n;
        }
        let frames = files
            .iter()
            .map(candump::rx_frames)
            .collect::<Result<Vec<_>, _>>()?
            .concat();
        let net = what
            .weights
            .unwrap_or_else(|| Network::random(cfg.controller.network.seed));
        Recording::from_bus_frames(&frames, cfg, net)?
    } else {
        Recording::from_files(&files)?
    };
    let exact = what.is_exact() && !bus_log;
    if let Some(t) = &rec.truncated {
        eprintln!(
            "note: the log ends early ({t}); replaying its {} whole cycles",
            rec.cycles.len()
        );
    }
    if exact && rec.dropped > 0 {
        eprintln!(
            "note: the daemon dropped {} log records; frames it read may be missing, so the replay may diverge",
            rec.dropped
        );
    }

    let mut writer = match &a.out {
        Some(p) => Some(ReplayWriter::start(p, &rec, &what, &a.logs)?),
        None => None,
    };
    let mut replayed = Vec::with_capacity(rec.cycles.len());
    let divergence = replay(&rec, &what, |c| {
        if let Some(w) = writer.as_mut() {
            w.push(c);
        }
        replayed.push(c.json.clone());
    });
    if let Some(w) = writer {
        w.finish(replayed.last().is_some())?;
    }

    let logged = RunSummary::of(rec.logged_cycles());
    let ours = RunSummary::of(replayed.iter());
    if a.json {
        let j = serde_json::json!({
            "exact": exact,
            "cycles": rec.cycles.len(),
            "truncated": rec.truncated,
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
                "replay matches the log: {} cycles, every /control/cycle record and BRAKE_CMD byte for byte",
                rec.cycles.len()
            ),
        }
    } else if let Some(d) = divergence {
        eprintln!("what-if: first difference from the log at {d}");
    }
    Ok(())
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
    fn start(path: &Path, rec: &Recording, what: &WhatIf, sources: &[PathBuf]) -> Result<Self> {
        let mut cfg = rec.config.clone();
        if let Some(c) = what.controller {
            cfg.controller = c;
        }
        if let Some(n) = what.can_rx {
            cfg.can_rx = n;
        }
        if let Some(l) = what.learning {
            cfg.controller.learning = l;
        }
        let initial = what.weights.unwrap_or(rec.initial);
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let prefix = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .context("--out needs a file name")?;
        let mut meta = BTreeMap::new();
        meta.insert("toml".to_string(), rec.config_toml.clone());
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
        let (tx, rx) = rtrb::RingBuffer::new(4096);
        let first = rec.cycles.first().map_or(0, |c| c.timing.t_mono_ns);
        let wall = rec.cycles.first().map_or(0, |c| c.timing.t_wall_ns);
        let o = LoggerOptions {
            dir: dir.to_path_buf(),
            prefix,
            max_file_bytes: u64::MAX,
            compression: Compression::Zstd,
            flush_interval: Duration::from_secs(1),
            sync_interval: Duration::from_secs(3600),
            metadata: vec![("felbrake.config".into(), meta)],
            wall_minus_mono_ns: i128::from(wall) - i128::from(first),
            single_file: true,
            weights_path: None,
        };
        let (logger, _text) =
            Logger::spawn(o, rx).with_context(|| format!("writing {}", path.display()))?;
        let mut sink = LogSink::lossless(tx);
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
        let t = c.log.t_mono_ns;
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

/// Plays the logged received frames onto `iface` at their logged timing.
fn to_bus(files: &[LogFile], iface: &str) -> Result<()> {
    use socketcan::{CanSocket, Socket};
    let frames = files
        .iter()
        .map(candump::rx_frames)
        .collect::<Result<Vec<_>, _>>()?
        .concat();
    let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
        bail!("the log holds no received frame to play");
    };
    let sock = CanSocket::open(iface).with_context(|| {
        format!(
            "opening CAN interface {iface} (does it exist and is it up? `ip link show {iface}`)"
        )
    })?;
    let mut clock = MonotonicClock;
    let t0 = first.t_ns;
    let span_s = (last.t_ns.saturating_sub(t0)) as f64 * 1e-9;
    eprintln!(
        "playing {} frames ({span_s:.1} s) onto {iface}",
        frames.len()
    );
    let start = clock.now_ns();
    let (mut sent, mut failed) = (0u64, 0u64);
    let mut next_report = start + 5_000_000_000;
    for f in &frames {
        clock.sleep_until(start + f.t_ns.saturating_sub(t0));
        let Some(cf) = can_defs::socket::to_socketcan(f) else {
            failed += 1;
            continue;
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
                "  {:.1} of {span_s:.1} s, {sent} frames sent",
                (now - start) as f64 * 1e-9
            );
            next_report = now + 5_000_000_000;
        }
    }
    eprintln!("played {sent} frames onto {iface}, {failed} failed");
    if failed > 0 {
        bail!("{failed} frames could not be sent");
    }
    Ok(())
}
