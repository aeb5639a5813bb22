//! Replaying felbrake's MCAP logs: the logged received frames, cycle by
//! cycle and with their logged timestamps, through the same decode,
//! controller and encode path as the daemon ([`ControlNode`]), starting from
//! the logged configuration and initial weights.
//!
//! Replayed as logged, a log reproduces every `/control/cycle` record and
//! every `BRAKE_CMD` byte for byte; the first difference is reported with
//! its cycle, field and both values. With another configuration, other
//! weights or learning switched, the same inputs show what the controller
//! would have commanded (open loop: the car's motion is the logged one).

use std::sync::Arc;

use can_defs::Frame;
use can_defs::profile::Vehicle;
use controller::{ControlNode, Controller, ControllerConfig, Network, NodeConfig};

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::logread::{LogFile, LogMessage, LogReadError, LogReader};
use crate::record::{CycleJson, CycleLog, FrameJson, WeightsJson, WeightsReason, topic};
use crate::vehicle::{self, Car, VehicleError};

/// Why a log cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Not a felbrake log.
    #[error("not a felbrake log: {0}")]
    NotFelbrake(String),
    /// A record that does not parse.
    #[error("malformed record: {0}")]
    Malformed(String),
    /// No cycle to replay.
    #[error("the log holds no control cycle{0}")]
    Empty(String),
    /// A file of the run could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: LogReadError,
    },
    /// The run's vehicle profile (logged, or configured for a bus log)
    /// cannot be built.
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
}

pub use crate::record::CycleTiming;

/// One control cycle of a recording with the frames it read and sent.
#[derive(Debug, Clone)]
pub struct LoggedCycle {
    /// Frames read in this cycle, in order.
    pub rx: Vec<Frame>,
    /// How the daemon judged each (`accepted`, `bad_checksum`, ...; empty
    /// for a bus log).
    pub rx_status: Vec<String>,
    /// The BRAKE_CMD sent (data bytes), if logged.
    pub cmd: Option<Vec<u8>>,
    /// Timing and bus state.
    pub timing: CycleTiming,
    /// The cycle record as logged, parsed and as bytes (None for a bus log
    /// converted from candump, which has frames only).
    pub logged: Option<(CycleJson, Vec<u8>)>,
}

/// What a felbrake log starts with: the run's configuration and weights.
#[derive(Debug, Clone)]
pub struct RunHead {
    /// The effective configuration of the run.
    pub config: Config,
    /// The weights at the start of the run.
    pub initial: Network,
    /// The run's configuration text, as given.
    pub config_toml: String,
    /// The car it ran on: its vehicle profile and interfaces.
    pub car: Car,
    /// It was an identification run (`felbrake run --identify`): the node
    /// ran the identification program, not the control law.
    pub identify: bool,
}

/// The metadata key (in `felbrake.config`) of an identification run, and
/// its value.
pub const MODE_KEY: &str = "mode";
/// See [`MODE_KEY`].
pub const MODE_IDENTIFY: &str = "identify";

/// The configuration of a felbrake log, from its writer and metadata (the
/// weights come later, with the messages).
fn log_config(
    library: &str,
    meta: Option<&BTreeMap<String, String>>,
    profile: Option<&BTreeMap<String, String>>,
) -> Result<(Config, String, Car, bool), ReplayError> {
    if !library.starts_with("felbrake") {
        return Err(ReplayError::NotFelbrake(format!(
            "written by {:?}, not felbrake",
            if library.is_empty() {
                "an unnamed program"
            } else {
                library
            }
        )));
    }
    let meta =
        meta.ok_or_else(|| ReplayError::NotFelbrake("no felbrake.config metadata".into()))?;
    if meta.get("file_part").is_some_and(|p| p != "1") {
        return Err(ReplayError::NotFelbrake(
            "this is not the first part of its run; replay from the first part (…-001.mcap) on"
                .into(),
        ));
    }
    let config: Config = meta
        .get("effective")
        .ok_or_else(|| {
            ReplayError::NotFelbrake("no effective configuration in the metadata".into())
        })
        .and_then(|e| {
            serde_json::from_str(e)
                .map_err(|e| ReplayError::Malformed(format!("the logged configuration: {e}")))
        })?;
    let car = vehicle::from_metadata(profile)?;
    let identify = meta.get(MODE_KEY).is_some_and(|m| m == MODE_IDENTIFY);
    Ok((
        config,
        meta.get("toml").cloned().unwrap_or_default(),
        car,
        identify,
    ))
}

/// The topics a replay reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `/control/cycle`.
    Cycle,
    /// `/can/rx`.
    Rx,
    /// `/can/tx`.
    Tx,
    /// `/controller/weights`.
    Weights,
    /// Anything else.
    Other,
}

impl Topic {
    /// The topic of a channel name.
    pub fn of(name: Option<&str>) -> Self {
        match name {
            Some(topic::CYCLE) => Self::Cycle,
            Some(topic::CAN_RX) => Self::Rx,
            Some(topic::CAN_TX) => Self::Tx,
            Some(topic::WEIGHTS) => Self::Weights,
            _ => Self::Other,
        }
    }
}

/// Builds the cycles of a felbrake log from its messages in file order:
/// each `/control/cycle` record closes a cycle with the frames read and the
/// command sent before it.
#[derive(Debug)]
struct Assembler {
    /// The brake command's bus and identifier.
    cmd_at: (u8, u32),
    rx: Vec<Frame>,
    rx_status: Vec<String>,
    cmd: Option<Vec<u8>>,
    initial: Option<Network>,
    cycles: u64,
}

impl Assembler {
    fn new(v: &Vehicle) -> Self {
        Self {
            cmd_at: (v.output.bus, v.output.cmd.id),
            rx: Vec::new(),
            rx_status: Vec::new(),
            cmd: None,
            initial: None,
            cycles: 0,
        }
    }

    fn push(&mut self, topic: Topic, m: LogMessage) -> Result<Option<LoggedCycle>, ReplayError> {
        let bad = |what: &str, e: serde_json::Error| {
            ReplayError::Malformed(format!("{what} after cycle {}: {e}", self.cycles))
        };
        match topic {
            Topic::Rx => {
                let j: FrameJson =
                    serde_json::from_slice(&m.data).map_err(|e| bad("a /can/rx frame", e))?;
                self.rx
                    .push(j.frame(j.t_mono_ns).map_err(ReplayError::Malformed)?);
                self.rx_status.push(j.status);
            }
            Topic::Tx => {
                let j: FrameJson =
                    serde_json::from_slice(&m.data).map_err(|e| bad("a /can/tx frame", e))?;
                if (j.bus, j.id) == self.cmd_at {
                    self.cmd = Some(j.data);
                }
            }
            Topic::Weights if self.initial.is_none() => {
                let w: WeightsJson =
                    serde_json::from_slice(&m.data).map_err(|e| bad("the weights", e))?;
                if w.reason == WeightsReason::Start {
                    self.initial = Some(w.network().map_err(|e| {
                        ReplayError::Malformed(format!("the initial weights: {e}"))
                    })?);
                }
            }
            Topic::Cycle => {
                let cycle: CycleJson = serde_json::from_slice(&m.data)
                    .map_err(|e| bad("a /control/cycle record", e))?;
                self.cycles += 1;
                return Ok(Some(LoggedCycle {
                    rx: std::mem::take(&mut self.rx),
                    rx_status: std::mem::take(&mut self.rx_status),
                    cmd: self.cmd.take(),
                    timing: CycleTiming::of(&cycle),
                    logged: Some((cycle, m.data)),
                }));
            }
            Topic::Weights | Topic::Other => {}
        }
        Ok(None)
    }

    fn initial(&self) -> Result<Network, ReplayError> {
        self.initial.ok_or_else(|| {
            ReplayError::NotFelbrake("no initial weights on /controller/weights".into())
        })
    }
}

/// Groups the frames of a bus log into cycles of the configured period
/// from the first frame on, each cycle taking the frames received up to
/// its time.
#[derive(Debug)]
struct BusGrouper {
    period_ns: u64,
    vehicle: Arc<Vehicle>,
    /// The end of the open cycle (None before the first frame).
    t_ns: Option<u64>,
    last_ns: u64,
    index: u64,
    open: Vec<Frame>,
}

impl BusGrouper {
    fn new(period_ns: u64, vehicle: Arc<Vehicle>) -> Self {
        Self {
            period_ns,
            vehicle,
            t_ns: None,
            last_ns: 0,
            index: 0,
            open: Vec::new(),
        }
    }

    /// Takes a frame in; cycles that end before it go to `out`.
    fn push(&mut self, f: Frame, out: &mut VecDeque<LoggedCycle>) {
        if self.vehicle.input_index(f.bus, f.id).is_none() {
            return;
        }
        let mut t = self.t_ns.unwrap_or(f.t_ns.saturating_add(self.period_ns));
        while f.t_ns > t {
            out.push_back(self.close(t));
            t = t.saturating_add(self.period_ns);
        }
        self.t_ns = Some(t);
        self.last_ns = f.t_ns;
        self.open.push(f);
    }

    /// The cycles up to one period past the last frame.
    fn finish(&mut self, out: &mut VecDeque<LoggedCycle>) {
        let Some(mut t) = self.t_ns.take() else {
            return;
        };
        while t <= self.last_ns.saturating_add(self.period_ns) {
            out.push_back(self.close(t));
            t = t.saturating_add(self.period_ns);
        }
    }

    fn close(&mut self, t: u64) -> LoggedCycle {
        let c = LoggedCycle {
            rx: std::mem::take(&mut self.open),
            rx_status: Vec::new(),
            cmd: None,
            timing: CycleTiming::ideal(self.index, t, self.period_ns as f64 * 1e-9),
            logged: None,
        };
        self.index += 1;
        c
    }
}

/// A felbrake recording held whole, ready to replay (the tests' form; the
/// command line streams with [`CycleStream`]).
#[derive(Debug, Clone)]
pub struct Recording {
    /// The effective configuration of the run.
    pub config: Config,
    /// The weights at the start of the run.
    pub initial: Network,
    /// Every cycle, in order.
    pub cycles: Vec<LoggedCycle>,
    /// Where the log ended early, if it did.
    pub truncated: Option<String>,
    /// Records the daemon dropped because its logger fell behind: a log
    /// with drops cannot replay exactly.
    pub dropped: u64,
    /// The run's configuration text, as given.
    pub config_toml: String,
    /// The car it ran on.
    pub car: Car,
    /// It was an identification run.
    pub identify: bool,
}

impl Recording {
    /// The recording in one or more consecutive files of a run (the parts
    /// of a rotated log, first part first).
    pub fn from_files(files: &[LogFile]) -> Result<Self, ReplayError> {
        let first = files
            .first()
            .ok_or_else(|| ReplayError::Empty(" (no file)".into()))?;
        let (config, config_toml, car, identify) = log_config(
            &first.library,
            first.metadata_of("felbrake.config"),
            first.metadata_of(vehicle::METADATA),
        )?;
        let mut asm = Assembler::new(&car.vehicle);
        let mut cycles = Vec::new();
        let mut truncated = None;
        for f in files {
            require_cycle_channel(f.channel_of(topic::CYCLE))?;
            for m in &f.messages {
                let t = Topic::of(f.channels.get(&m.channel_id).map(|c| c.topic.as_str()));
                cycles.extend(asm.push(t, m.clone())?);
            }
            if let Some(t) = &f.truncated {
                truncated = Some(t.clone());
                break;
            }
        }
        let initial = asm.initial()?;
        if cycles.is_empty() {
            return Err(no_cycle(truncated.as_deref()));
        }
        let dropped = cycles.last().map_or(0, |c| c.timing.log_dropped);
        Ok(Self {
            config,
            initial,
            cycles,
            truncated,
            dropped,
            config_toml,
            car,
            identify,
        })
    }

    /// A recording made of bus frames alone (a candump log converted to
    /// MCAP): the frames felbrake reads are grouped into cycles of the
    /// configured period from the first frame on, each cycle taking the
    /// frames received up to its time; nothing to compare against.
    pub fn from_bus_frames(
        frames: &[Frame],
        config: Config,
        initial: Network,
    ) -> Result<Self, ReplayError> {
        let car = vehicle::load(&config)?;
        let mut g = BusGrouper::new(config.period_ns(), Arc::clone(&car.vehicle));
        let mut out = VecDeque::new();
        for f in frames {
            g.push(*f, &mut out);
        }
        g.finish(&mut out);
        if out.is_empty() {
            return Err(ReplayError::Empty(" (no frame that felbrake reads)".into()));
        }
        Ok(Self {
            config,
            initial,
            cycles: out.into(),
            truncated: None,
            dropped: 0,
            config_toml: String::new(),
            car,
            identify: false,
        })
    }

    /// The logged cycle records (empty for a bus log).
    pub fn logged_cycles(&self) -> impl Iterator<Item = &CycleJson> {
        self.cycles
            .iter()
            .filter_map(|c| c.logged.as_ref().map(|(j, _)| j))
    }
}

fn require_cycle_channel(id: Option<u16>) -> Result<(), ReplayError> {
    match id {
        Some(_) => Ok(()),
        None => Err(ReplayError::NotFelbrake(format!(
            "no {} channel",
            topic::CYCLE
        ))),
    }
}

fn no_cycle(truncated: Option<&str>) -> ReplayError {
    ReplayError::Empty(truncated.map(|t| format!(" ({t})")).unwrap_or_default())
}

/// The messages of consecutive log files, read one at a time.
#[derive(Debug)]
struct Messages {
    reader: LogReader<std::io::BufReader<std::fs::File>>,
    path: PathBuf,
    /// The first message, read to learn the head.
    first: Option<LogMessage>,
    rest: VecDeque<PathBuf>,
    /// Each file must have a `/control/cycle` channel.
    felbrake: bool,
    truncated: Option<String>,
    done: bool,
}

impl Messages {
    fn open(paths: &[PathBuf]) -> Result<Self, ReplayError> {
        let (path, rest) = paths
            .split_first()
            .ok_or_else(|| ReplayError::Empty(" (no file)".into()))?;
        let mut reader = open_log(path)?;
        let first = reader.next_message().map_err(|e| read_error(path, e))?;
        Ok(Self {
            reader,
            path: path.clone(),
            first,
            rest: rest.iter().cloned().collect(),
            felbrake: false,
            truncated: None,
            done: false,
        })
    }

    fn next(&mut self) -> Result<Option<(Topic, LogMessage)>, ReplayError> {
        loop {
            if self.done {
                return Ok(None);
            }
            let m = match self.first.take() {
                Some(m) => Some(m),
                None => self
                    .reader
                    .next_message()
                    .map_err(|e| read_error(&self.path, e))?,
            };
            if let Some(m) = m {
                return Ok(Some((Topic::of(self.reader.topic_of(&m)), m)));
            }
            if self.felbrake {
                require_cycle_channel(self.reader.channel_of(topic::CYCLE))?;
            }
            if let Some(t) = self.reader.truncated.take() {
                self.truncated = Some(t);
                self.done = true;
                return Ok(None);
            }
            match self.rest.pop_front() {
                Some(p) => {
                    self.reader = open_log(&p)?;
                    self.path = p;
                }
                None => self.done = true,
            }
        }
    }
}

fn open_log(path: &Path) -> Result<LogReader<std::io::BufReader<std::fs::File>>, ReplayError> {
    LogReader::open(path).map_err(|e| read_error(path, e))
}

fn read_error(path: &Path, source: LogReadError) -> ReplayError {
    ReplayError::Read {
        path: path.display().to_string(),
        source,
    }
}

/// A recording read cycle by cycle from its files: memory bounded by one
/// chunk and one cycle, whatever the length of the run. A felbrake log
/// replays against what it logged; a bus log (a candump log converted to
/// MCAP) is grouped into cycles as [`Recording::from_bus_frames`] does.
#[derive(Debug)]
pub struct CycleStream {
    messages: Messages,
    /// The run's configuration and weights (a bus log's: the defaults, or
    /// what the caller gives [`CycleStream::open`]).
    pub head: RunHead,
    /// A bus log: nothing to compare against.
    pub bus_log: bool,
    assembler: Assembler,
    grouper: BusGrouper,
    ready: VecDeque<LoggedCycle>,
    cycles: u64,
    dropped: u64,
}

/// A felbrake log holds its starting weights before its first cycles; a
/// log without them within this many cycles is not one to replay.
const CYCLES_BEFORE_WEIGHTS: usize = 64;

impl CycleStream {
    /// Opens the files of a run (first part first). For a bus log,
    /// `bus_head` gives the configuration and weights to run with.
    pub fn open(
        paths: &[PathBuf],
        bus_head: impl FnOnce() -> RunHead,
    ) -> Result<Self, ReplayError> {
        let mut messages = Messages::open(paths)?;
        // A bus log's metadata comes at its end (the interfaces are known
        // only then); its writer names itself at the start.
        let r = &messages.reader;
        let bus_log = r.metadata_of(crate::candump::BUSLOG_METADATA).is_some()
            || crate::candump::is_buslog_library(&r.library);
        let head = if bus_log {
            bus_head()
        } else {
            let (config, config_toml, car, identify) = log_config(
                &messages.reader.library,
                messages.reader.metadata_of("felbrake.config"),
                messages.reader.metadata_of(vehicle::METADATA),
            )?;
            messages.felbrake = true;
            RunHead {
                config,
                // Until the logged weights are read, just below.
                initial: Network::random(0),
                config_toml,
                car,
                identify,
            }
        };
        let mut s = Self {
            grouper: BusGrouper::new(head.config.period_ns(), Arc::clone(&head.car.vehicle)),
            assembler: Assembler::new(&head.car.vehicle),
            messages,
            head,
            bus_log,
            ready: VecDeque::new(),
            cycles: 0,
            dropped: 0,
        };
        if !bus_log {
            while s.assembler.initial.is_none() && s.ready.len() <= CYCLES_BEFORE_WEIGHTS {
                if !s.fill()? {
                    break;
                }
            }
            s.head.initial = s.assembler.initial()?;
        }
        Ok(s)
    }

    /// Reads messages until a cycle is ready; false at the end.
    fn fill(&mut self) -> Result<bool, ReplayError> {
        while self.ready.is_empty() {
            let Some((topic, m)) = self.messages.next()? else {
                if self.bus_log {
                    self.grouper.finish(&mut self.ready);
                }
                return Ok(!self.ready.is_empty());
            };
            if self.bus_log {
                if topic == Topic::Rx {
                    let f = FrameJson::parse_mono(&m.data)
                        .map_err(|e| ReplayError::Malformed(format!("a /can/rx record: {e}")))?;
                    self.grouper.push(f, &mut self.ready);
                }
            } else if let Some(c) = self.assembler.push(topic, m)? {
                self.ready.push_back(c);
            }
        }
        Ok(true)
    }

    /// The next cycle, or None at the end of the run.
    pub fn next_cycle(&mut self) -> Result<Option<LoggedCycle>, ReplayError> {
        if self.ready.is_empty() && !self.fill()? {
            if self.cycles == 0 {
                return Err(if self.bus_log {
                    ReplayError::Empty(" (no frame that felbrake reads)".into())
                } else {
                    no_cycle(self.messages.truncated.as_deref())
                });
            }
            return Ok(None);
        }
        let c = self.ready.pop_front();
        if let Some(c) = &c {
            self.cycles += 1;
            self.dropped = c.timing.log_dropped;
        }
        Ok(c)
    }

    /// Cycles returned so far.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Once at the end: where the log ended early, if it did.
    pub fn truncated(&self) -> Option<&str> {
        self.messages.truncated.as_deref()
    }

    /// Records the daemon had dropped by the last cycle read: a log with
    /// drops cannot replay exactly.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// What to change in a replay (all None: replay as logged).
#[derive(Debug, Clone, Default)]
pub struct WhatIf {
    /// Another controller configuration.
    pub controller: Option<ControllerConfig>,
    /// Other receive settings.
    pub can_rx: Option<NodeConfig>,
    /// Other initial weights.
    pub weights: Option<Network>,
    /// Learning on or off.
    pub learning: Option<bool>,
}

impl WhatIf {
    /// Nothing changed: the replay must reproduce the log.
    pub fn is_exact(&self) -> bool {
        self.controller.is_none()
            && self.can_rx.is_none()
            && self.weights.is_none()
            && self.learning.is_none()
    }
}

/// The first difference between a log and its replay.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Divergence {
    /// Cycle index.
    pub cycle: u64,
    /// The field (of `/control/cycle`, or `BRAKE_CMD.data`).
    pub field: String,
    /// As logged.
    pub logged: String,
    /// As replayed.
    pub replayed: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycle {}: {}: logged {}, replayed {}",
            self.cycle, self.field, self.logged, self.replayed
        )
    }
}

/// One replayed cycle.
#[derive(Debug, Clone)]
pub struct ReplayedCycle<'a> {
    /// What was logged.
    pub logged: &'a LoggedCycle,
    /// The replayed record, with the logged timing fields.
    pub log: CycleLog,
    /// Its JSON form.
    pub json: CycleJson,
    /// How each frame was judged.
    pub verdicts: Vec<controller::Verdict>,
    /// The replayed controller's weights after the cycle.
    pub params: [f64; controller::network::N_PARAMS],
    /// Learning updates so far.
    pub updates: u64,
}

/// The replaying controller, one logged cycle at a time.
#[derive(Debug)]
pub struct Replayer {
    node: ControlNode,
    first: Option<Divergence>,
}

impl Replayer {
    /// A controller as the run's head says, changed as `w` says.
    pub fn new(head: &RunHead, w: &WhatIf) -> Self {
        let mut ccfg = w.controller.unwrap_or(head.config.controller);
        if let Some(l) = w.learning {
            ccfg.learning = l;
        }
        let ncfg = w.can_rx.unwrap_or(head.config.can_rx);
        let net = w.weights.unwrap_or(head.initial);
        let node = ControlNode::on(
            Controller::with_network(ccfg, net),
            ncfg,
            Arc::clone(&head.car.vehicle),
        );
        Self {
            node: if head.identify {
                node.identifying()
            } else {
                node
            },
            first: None,
        }
    }

    /// Replays one cycle.
    pub fn step<'a>(&mut self, lc: &'a LoggedCycle) -> ReplayedCycle<'a> {
        let node = &mut self.node;
        let c = &lc.timing;
        let verdicts: Vec<_> = lc.rx.iter().map(|f| node.on_frame(f)).collect();
        let out = node.cycle(c.t_mono_ns, c.dt_s, c.io_fault);
        let log = CycleLog {
            timing: *c,
            out,
            learning_enabled: node.controller().config().learning,
            rx_frames: lc.rx.len() as u32,
        };
        let json = CycleJson::from_log(&log);
        if self.first.is_none() {
            self.first =
                compare_rx(lc, &verdicts).or_else(|| compare(lc, &json, out.cmd.payload()));
        }
        ReplayedCycle {
            logged: lc,
            log,
            json,
            verdicts,
            params: node.controller().network().params(),
            updates: node.controller().updates(),
        }
    }

    /// The first difference from the log so far (for a what-if,
    /// differences are the point and the first one is only informative).
    pub fn divergence(&self) -> Option<&Divergence> {
        self.first.as_ref()
    }
}

/// Replays `rec`, calling `each` after every cycle; returns the first
/// divergence from the log.
pub fn replay(
    rec: &Recording,
    w: &WhatIf,
    mut each: impl FnMut(&ReplayedCycle<'_>),
) -> Option<Divergence> {
    let head = RunHead {
        config: rec.config.clone(),
        initial: rec.initial,
        config_toml: String::new(),
        car: rec.car.clone(),
        identify: rec.identify,
    };
    let mut r = Replayer::new(&head, w);
    for lc in &rec.cycles {
        each(&r.step(lc));
    }
    r.first
}

fn compare_rx(lc: &LoggedCycle, verdicts: &[controller::Verdict]) -> Option<Divergence> {
    lc.rx_status
        .iter()
        .zip(verdicts)
        .enumerate()
        .find_map(|(k, (logged, v))| {
            let replayed = crate::record::verdict_name(*v);
            (logged != replayed).then(|| Divergence {
                cycle: lc.timing.index,
                field: format!("/can/rx[{k}] (0x{:03X}) status", lc.rx[k].id),
                logged: logged.clone(),
                replayed: replayed.to_string(),
            })
        })
}

fn compare(lc: &LoggedCycle, json: &CycleJson, cmd: &[u8]) -> Option<Divergence> {
    let (_, raw) = lc.logged.as_ref()?;
    let bytes = serde_json::to_vec(json).unwrap_or_default();
    if &bytes != raw {
        let a: serde_json::Value = serde_json::from_slice(raw).unwrap_or_default();
        let b = serde_json::to_value(json).unwrap_or_default();
        let field = first_difference("", &a, &b)
            .unwrap_or_else(|| ("(encoding)".into(), a.to_string(), b.to_string()));
        return Some(Divergence {
            cycle: lc.timing.index,
            field: field.0,
            logged: field.1,
            replayed: field.2,
        });
    }
    match &lc.cmd {
        Some(logged) if logged.as_slice() != cmd => Some(Divergence {
            cycle: lc.timing.index,
            field: "BRAKE_CMD.data".into(),
            logged: hex(logged),
            replayed: hex(cmd),
        }),
        _ => None,
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02X}")).collect()
}

/// The path of the first differing leaf, and both values.
fn first_difference(
    path: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = first_difference(&p, va, vb) {
                            return Some(d);
                        }
                    }
                    None => return Some((p, va.to_string(), "(missing)".into())),
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (va, vb))| first_difference(&format!("{path}[{i}]"), va, vb)),
        _ if a == b => None,
        _ => Some((path.to_string(), a.to_string(), b.to_string())),
    }
}

/// What a run did, from its cycle records: for the side-by-side summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RunSummary {
    /// Cycles.
    pub cycles: u64,
    /// Cycles braking (Braking, or a Fault with the fallback requested).
    pub braking_cycles: u64,
    /// Distance to the lead vehicle when the car came to rest after
    /// braking, m (None: it did not, in the log).
    pub stop_gap_m: Option<f64>,
    /// RMS of V_v - V_d while braking, where V_v was measured, m/s.
    pub rms_v_error_mps: f64,
    /// Peak jerk from the wheel speeds at the control period, m/s^3.
    pub peak_jerk_mps3: f64,
    /// RMS of the commanded current while braking, A.
    pub rms_i_cmd_a: f64,
    /// Share of |I_fb| in |I_ff| + |I_fb| while braking.
    pub feedback_share: f64,
    /// Cycles that applied a learning update.
    pub learning_updates: u64,
}

impl RunSummary {
    /// The summary of a sequence of cycle records.
    pub fn of<'a>(cycles: impl IntoIterator<Item = &'a CycleJson>) -> Self {
        let mut s = SummaryBuilder::default();
        for c in cycles {
            s.push(c);
        }
        s.finish()
    }
}

/// [`RunSummary`] built one cycle record at a time.
#[derive(Debug, Clone, Default)]
pub struct SummaryBuilder {
    s: RunSummary,
    e2: f64,
    ne: u64,
    i2: f64,
    fb: f64,
    ff: f64,
    /// The last measured speed and the deceleration before it.
    prev: Option<(f64, Option<f64>)>,
    braked: bool,
}

impl SummaryBuilder {
    /// Takes the next cycle record in.
    pub fn push(&mut self, c: &CycleJson) {
        let s = &mut self.s;
        s.cycles += 1;
        if c.brake_request {
            self.braked = true;
            s.braking_cycles += 1;
            self.i2 += c.i_cmd_a * c.i_cmd_a;
            self.fb += c.i_fb_a.abs();
            self.ff += c.i_ff_a.abs();
            if let Some(v) = c.v_actual_mps {
                self.e2 += (v - c.v_desired_mps).powi(2);
                self.ne += 1;
            }
        }
        if c.learning_applied {
            s.learning_updates += 1;
        }
        // Below the sensor's cut-off the wheel speed reads as absent.
        let v = c.v_actual_mps.unwrap_or(0.0);
        if self.braked && v == 0.0 && s.stop_gap_m.is_none() {
            s.stop_gap_m = c.lead_dist_m;
        }
        // Jerk only between measured speeds: the drop to "below the
        // cut-off" is the sensor's, not the car's.
        match (c.v_actual_mps.filter(|&v| v > 0.0), self.prev) {
            (Some(v), Some((pv, pa))) if c.dt_s > 0.0 => {
                let a = (pv - v) / c.dt_s;
                if let Some(pa) = pa {
                    s.peak_jerk_mps3 = s.peak_jerk_mps3.max(((a - pa) / c.dt_s).abs());
                }
                self.prev = Some((v, Some(a)));
            }
            (Some(v), _) => self.prev = Some((v, None)),
            (None, _) => self.prev = None,
        }
    }

    /// The summary of the records taken in.
    pub fn finish(&self) -> RunSummary {
        let mut s = self.s;
        let n = s.braking_cycles.max(1) as f64;
        s.rms_v_error_mps = if self.ne > 0 {
            (self.e2 / self.ne as f64).sqrt()
        } else {
            0.0
        };
        s.rms_i_cmd_a = (self.i2 / n).sqrt();
        s.feedback_share = if self.fb + self.ff > 0.0 {
            self.fb / (self.fb + self.ff)
        } else {
            0.0
        };
        s
    }
}
