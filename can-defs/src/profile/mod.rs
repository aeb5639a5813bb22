//! A vehicle profile: which of a car's CAN messages carry what felbrake
//! reads, and where it sends its commands.
//!
//! A profile is a TOML file ([`spec`]) naming the car's buses and their DBC
//! files, and for each input felbrake needs (wheel speeds, the lead as one
//! computed object or as radar tracks, the brake pressure if the car
//! measures it, the driver's arm switch, brake pedal and accelerator) the
//! message and signal it comes from; each message's integrity scheme and
//! cycle time; the fault flags that make a value unusable; and the
//! actuator's two messages felbrake sends. Loading it ([`Vehicle::load`])
//! reads the DBC files, looks up every name, and builds the tables the
//! control loop decodes with: a lookup by bus and identifier to a message
//! whose every signal is a precomputed [`Layout`] with its unit, so that a
//! frame is decoded without allocation, string compare or hashing. Every
//! problem is reported at once, each with the file and line it is at.
//!
//! felbrake's own message set (`felbrake.dbc`, one bus) is the built-in
//! profile ([`Vehicle::felbrake`]), used when the configuration names none.

use std::path::Path;
use std::sync::{Arc, OnceLock};

use crate::dbc::{DbcError, Place};
use crate::integrity::{Checksum, Counter};
use crate::layout::Layout;

mod build;
pub mod spec;
pub mod units;

pub use units::{Quantity, Unit};

/// The most buses a profile may have.
pub const MAX_BUSES: usize = 8;
/// The most radar track slots.
pub const MAX_TRACKS: usize = 32;

/// Why a profile cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The profile is not TOML, or has a key that does not exist.
    #[error("{at}: {message}")]
    Toml {
        /// Where.
        at: Place,
        /// What the TOML parser said.
        message: String,
    },
    /// A DBC file does not parse.
    #[error(transparent)]
    Dbc(#[from] DbcError),
    /// Names that are not in the DBC, units that do not convert, signals
    /// too narrow, identifiers used twice: every one, with its place.
    #[error("{}", describe(.0))]
    Invalid(Vec<Problem>),
}

/// Every problem, in order, joined by "; ": several at one place (the same
/// line checked for each of a radar's track slots) as the first and a
/// count.
fn describe(problems: &[Problem]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut k = 0;
    while k < problems.len() {
        let at = &problems[k].at;
        let n = problems[k..].iter().take_while(|p| &p.at == at).count();
        out.push(match n {
            1 => problems[k].to_string(),
            _ => format!("{} (and {} more like it there)", problems[k], n - 1),
        });
        k += n;
    }
    out.join("; ")
}

/// One problem of a profile, where it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Where (the profile's line, or a DBC's).
    pub at: Place,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.at, self.message)
    }
}

/// The texts a profile was built from: what a log carries so that its
/// drive replays on a machine without the files.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Sources {
    /// The profile's file name, as the errors name it.
    pub profile_name: String,
    /// The profile's text.
    pub profile: String,
    /// Each DBC file as the profile names it, and its text.
    pub dbcs: Vec<(String, String)>,
}

/// A signal felbrake reads: its bits, and the unit its value comes in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sig {
    /// Bits and scaling.
    pub layout: Layout,
    /// The unit of `layout`'s physical value.
    pub unit: Unit,
}

impl Sig {
    /// Its value in felbrake's unit (m/s, m, Pa, %, A, ms).
    pub fn read_si(&self, bytes: &[u8; 8]) -> f64 {
        self.unit.to_si(self.layout.decode(bytes))
    }
}

/// A one-bit meaning, perhaps inverted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flag {
    /// Bits.
    pub layout: Layout,
    /// Set means false.
    pub invert: bool,
}

impl Flag {
    /// What it says.
    pub fn read(&self, bytes: &[u8; 8]) -> bool {
        self.layout.decode_bool(bytes) != self.invert
    }
    /// Writes `value`.
    pub fn write(&self, bytes: &mut [u8; 8], value: bool) {
        self.layout.set_raw(bytes, u64::from(value != self.invert));
    }
}

/// A signal's DBC range, physical: a received value outside it (beyond
/// half a step) is refused, and a value to send must lie in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Bits and scaling.
    pub layout: Layout,
    /// Smallest valid value, in the DBC's unit.
    pub min: f64,
    /// Largest.
    pub max: f64,
}

impl Range {
    fn half_lsb(&self) -> f64 {
        self.layout.factor.abs() * 0.5
    }

    /// The stored value is within the range (half a step either side).
    pub fn holds(&self, bytes: &[u8; 8]) -> bool {
        let v = self.layout.decode(bytes);
        !(v < self.min - self.half_lsb() || v > self.max + self.half_lsb())
    }

    /// Stores `value` if it is finite and in the range (the constructors'
    /// check of felbrake's typed messages: a thousandth of half a step of
    /// slack); false, and nothing written, if it is not.
    pub fn encode(&self, bytes: &mut [u8; 8], value: f64) -> bool {
        let slack = self.half_lsb() * 1e-3;
        let ok = value.is_finite() && value >= self.min - slack && value <= self.max + slack;
        if ok {
            self.layout.encode(bytes, value);
        }
        ok
    }

    /// `v` clamped into the range (NaN to 0).
    pub fn saturate(&self, v: f64) -> f64 {
        if v.is_finite() {
            v.clamp(self.min, self.max)
        } else {
            0.0
        }
    }
}

/// Where the wheel speeds are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WheelSignals {
    /// Front left, front right, rear left, rear right.
    Four([Sig; 4]),
    /// One vehicle speed, for all four.
    One(Sig),
}

/// What a received message carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Role {
    /// The wheel speeds.
    Wheels(WheelSignals),
    /// One computed lead object.
    Object {
        /// An object is tracked.
        valid: Flag,
        /// Distance to it.
        distance: Sig,
        /// Its speed minus ours.
        rel_speed: Sig,
    },
    /// A radar track slot's position.
    TrackA {
        /// The slot, 0-based.
        slot: u8,
        /// Longitudinal distance.
        distance: Sig,
        /// Lateral offset.
        lateral: Sig,
        /// Relative speed.
        rel_speed: Sig,
        /// The slot holds a track.
        valid: Flag,
        /// First report of a new track.
        new_track: Option<Flag>,
    },
    /// A radar track slot's second message.
    TrackB {
        /// The slot, 0-based.
        slot: u8,
        /// How sure the radar is.
        score: Option<Sig>,
    },
    /// The brake pressure.
    Pressure(Sig),
    /// Some or all of the driver's controls.
    Driver {
        /// The arm switch.
        arm: Option<Flag>,
        /// The brake pedal.
        brake_pedal: Option<Flag>,
        /// The accelerator's travel, %.
        accelerator: Option<Sig>,
    },
}

/// The inputs felbrake counts and times apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// Wheel speeds.
    WheelSpeeds,
    /// The lead (object or tracks).
    Lead,
    /// Brake pressure.
    BrakePressure,
    /// The driver's controls.
    Driver,
}

impl Role {
    /// The input it belongs to.
    pub fn kind(&self) -> InputKind {
        match self {
            Self::Wheels(_) => InputKind::WheelSpeeds,
            Self::Object { .. } | Self::TrackA { .. } | Self::TrackB { .. } => InputKind::Lead,
            Self::Pressure(_) => InputKind::BrakePressure,
            Self::Driver { .. } => InputKind::Driver,
        }
    }
}

/// How a message is protected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protection {
    /// Its checksum.
    pub checksum: Checksum,
    /// Its alive counter.
    pub counter: Option<Counter>,
}

impl Protection {
    /// Writes `counter` (and advances it, modulo the counter's values) and
    /// then the checksum over the first `len` bytes: how a sender protects
    /// a frame of this message.
    pub fn stamp(&self, id: u32, bytes: &mut [u8; 8], len: usize, counter: &mut u16) {
        if let Some(c) = self.counter {
            c.write(bytes, *counter);
            *counter = (*counter + 1) % c.modulus.max(1);
        }
        self.checksum.stamp(id, &mut bytes[..len.min(8)]);
    }
}

/// A message felbrake reads, ready to decode.
#[derive(Debug, Clone, PartialEq)]
pub struct Input {
    /// Its bus.
    pub bus: u8,
    /// Identifier.
    pub id: u32,
    /// Name.
    pub name: String,
    /// Data length, bytes.
    pub len: u8,
    /// Cycle time, ms.
    pub period_ms: u32,
    /// Checksum and counter.
    pub protection: Protection,
    /// Flags of its own that make its values unusable.
    pub faults: Vec<Flag>,
    /// The ranges its values must be in.
    pub ranges: Vec<Range>,
    /// What it carries.
    pub role: Role,
    /// Every signal but its checksum and counter, in DBC order, with its
    /// range (the field's where the DBC states none): what a sender's
    /// fault (random values, "not available") writes into.
    pub payload: Vec<Range>,
}

/// A message felbrake sends.
#[derive(Debug, Clone, PartialEq)]
pub struct TxMessage {
    /// Identifier.
    pub id: u32,
    /// Name.
    pub name: String,
    /// Data length, bytes.
    pub len: u8,
    /// Checksum and counter.
    pub protection: Protection,
}

/// The brake command's signals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CmdSignals {
    /// Braking requested.
    pub request: Flag,
    /// The solenoid current, A.
    pub current: (Range, Unit),
    /// The ramp time, ms.
    pub ramp: (Range, Unit),
}

/// The status message's signals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusSignals {
    /// The supervisor's state.
    pub state: Range,
    /// The fault code.
    pub fault: Range,
    /// The safety floor acted.
    pub floor: Flag,
    /// Feedforward current, A.
    pub i_ff: (Range, Unit),
    /// Feedback current, A.
    pub i_fb: (Range, Unit),
    /// Desired speed (its DBC's unit; km/h in felbrake's).
    pub v_desired: (Range, Unit),
}

/// What felbrake sends, and where.
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    /// The actuator's bus.
    pub bus: u8,
    /// The brake command.
    pub cmd: TxMessage,
    /// Its signals.
    pub cmd_signals: CmdSignals,
    /// The status.
    pub status: TxMessage,
    /// Its signals.
    pub status_signals: StatusSignals,
}

/// How felbrake chooses the lead among radar tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackSelection {
    /// Track slots.
    pub count: u8,
    /// In the path within this lateral offset, m.
    pub half_width_m: f64,
    /// Believed after this many consecutive consistent reports.
    pub confirm_frames: u8,
    /// Never the lead below this score.
    pub min_score: f64,
    /// The tracks carry a score.
    pub scored: bool,
}

/// A bus of the car.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusInfo {
    /// Its name in the profile and the log.
    pub name: String,
    /// Its SocketCAN interface.
    pub interface: String,
}

/// A loaded profile: the tables the control loop and the virtual car work
/// from.
#[derive(Debug, Clone)]
pub struct Vehicle {
    /// The profile's name.
    pub name: String,
    /// What car it is for.
    pub description: String,
    /// The buses, in order.
    pub buses: Vec<BusInfo>,
    /// Every message felbrake reads.
    pub inputs: Vec<Input>,
    /// What felbrake sends.
    pub output: Output,
    /// How the lead is chosen among tracks (None: one computed object).
    pub tracks: Option<TrackSelection>,
    /// What it was built from.
    pub sources: Arc<Sources>,
    /// Where the values felbrake must be able to read and send are carried,
    /// for [`Vehicle::check`].
    carried: Vec<Carried>,
    lookup: Vec<BusLookup>,
}

/// A value felbrake must be able to read or send, and what its signal
/// carries (SI).
#[derive(Debug, Clone)]
struct Carried {
    need: Need,
    lo: f64,
    hi: f64,
    at: Place,
    what: String,
}

/// What a carried value must hold.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Need {
    /// The speeds felbrake brakes from.
    Speed,
    /// Closing on a standing lead at those speeds.
    ClosingSpeed,
    /// Out to the stop gap plus the planning range.
    Distance,
    /// Up to the accelerator travel that hands control back.
    Accelerator,
    /// Up to the largest current.
    Current,
    /// Up to the control period.
    Ramp,
    /// What the profile itself fixes (the path's half width, every state).
    Fixed { lo: f64, hi: f64, why: &'static str },
}

impl Need {
    fn range(self, r: &Requirements) -> (f64, f64, &'static str) {
        match self {
            Self::Speed => (0.0, r.v_max_mps, "the speeds felbrake brakes from"),
            Self::ClosingSpeed => (-r.v_max_mps, 0.0, "closing on a standing lead at those"),
            Self::Distance => (0.0, r.dist_max_m, "the stop gap plus the planning range"),
            Self::Accelerator => (
                0.0,
                r.accel_override_pct,
                "the travel that hands control back (accel_override_pct)",
            ),
            Self::Current => (0.0, r.i_max_a, "0 to i_max_a"),
            Self::Ramp => (0.0, r.period_ms.min(250.0), "0 to the control period"),
            Self::Fixed { lo, hi, why } => (lo, hi, why),
        }
    }
}

/// What the signals must carry, from the configuration felbrake runs with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Requirements {
    /// The fastest speed felbrake must read and plan from, m/s.
    pub v_max_mps: f64,
    /// The farthest lead it plans for, m.
    pub dist_max_m: f64,
    /// The largest current it commands, A.
    pub i_max_a: f64,
    /// Its control period, ms (the ramp time it sends).
    pub period_ms: f64,
    /// The accelerator travel that hands control back, %.
    pub accel_override_pct: f64,
}

/// Identifier to input, per bus: standard identifiers by table, extended
/// ones by binary search.
#[derive(Debug, Clone)]
struct BusLookup {
    standard: Box<[u16; 2048]>,
    extended: Vec<(u32, u16)>,
}

const NO_INPUT: u16 = u16::MAX;

/// felbrake's own message set.
pub const FELBRAKE_PROFILE: &str = include_str!("../../profiles/felbrake.toml");
/// felbrake's own DBC.
pub const FELBRAKE_DBC: &str = include_str!("../../felbrake.dbc");

impl Vehicle {
    /// felbrake's own message set, on one bus named `can`.
    pub fn felbrake() -> Arc<Vehicle> {
        static V: OnceLock<Arc<Vehicle>> = OnceLock::new();
        Arc::clone(V.get_or_init(|| {
            let sources = Sources {
                profile_name: "felbrake (built in)".into(),
                profile: FELBRAKE_PROFILE.into(),
                dbcs: vec![("felbrake.dbc".into(), FELBRAKE_DBC.into())],
            };
            // The built-in profile is part of the program, and a test
            // builds it: it cannot fail at run time.
            #[allow(clippy::expect_used)]
            Arc::new(Self::from_sources(sources).expect("the built-in felbrake profile builds"))
        }))
    }

    /// Reads the profile at `path` and the DBC files it names (relative
    /// to its directory).
    pub fn load(path: &Path) -> Result<Self, ProfileError> {
        let read = |p: &Path| {
            std::fs::read_to_string(p).map_err(|source| ProfileError::Read {
                path: p.display().to_string(),
                source,
            })
        };
        let text = read(path)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let spec = build::parse(&path.display().to_string(), &text)?;
        let mut dbcs = Vec::new();
        for bus in &spec.bus {
            for f in &bus.dbc {
                let name = f.get_ref();
                if !dbcs.iter().any(|(n, _): &(String, String)| n == name) {
                    dbcs.push((name.clone(), read(&dir.join(name))?));
                }
            }
        }
        Self::from_sources(Sources {
            profile_name: path.display().to_string(),
            profile: text,
            dbcs,
        })
    }

    /// Builds a profile from its texts (a log's, or the built-in one).
    pub fn from_sources(sources: Sources) -> Result<Self, ProfileError> {
        build::build(Arc::new(sources))
    }

    /// The input for a frame of identifier `id` on bus `bus`, if felbrake
    /// reads it.
    #[inline]
    pub fn input_index(&self, bus: u8, id: u32) -> Option<usize> {
        let b = self.lookup.get(usize::from(bus))?;
        let k = if id < 0x800 {
            b.standard[id as usize]
        } else {
            b.extended
                .binary_search_by_key(&id, |&(i, _)| i)
                .map_or(NO_INPUT, |p| b.extended[p].1)
        };
        (k != NO_INPUT).then_some(usize::from(k))
    }

    /// The identifiers felbrake reads on bus `bus` (for a socket's filter).
    pub fn input_ids(&self, bus: u8) -> Vec<u32> {
        self.inputs
            .iter()
            .filter(|i| i.bus == bus)
            .map(|i| i.id)
            .collect()
    }

    /// The index of the bus called `name`.
    pub fn bus_index(&self, name: &str) -> Option<u8> {
        self.buses
            .iter()
            .position(|b| b.name == name)
            .and_then(|k| u8::try_from(k).ok())
    }

    /// The inputs of one kind.
    pub fn inputs_of(&self, kind: InputKind) -> impl Iterator<Item = (usize, &Input)> {
        self.inputs
            .iter()
            .enumerate()
            .filter(move |(_, i)| i.role.kind() == kind)
    }

    /// What the configuration needs the signals to carry, checked: every
    /// signal too narrow for it, with its place.
    pub fn check(&self, r: &Requirements) -> Result<(), ProfileError> {
        let problems: Vec<Problem> = self
            .carried
            .iter()
            .filter_map(|c| {
                let (lo, hi, why) = c.need.range(r);
                // Slack for decimal ranges (81.9 km/h is not 22.75 m/s to the bit).
                let slack = 1e-9 * (hi - lo).abs().max(1.0);
                (c.lo > lo + slack || c.hi < hi - slack).then(|| Problem {
                    at: c.at.clone(),
                    message: format!(
                        "{} carries {} to {}, too narrow for {why} ({lo} to {hi})",
                        c.what,
                        round4(c.lo),
                        round4(c.hi)
                    ),
                })
            })
            .collect();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(ProfileError::Invalid(problems))
        }
    }
}

fn round4(v: f64) -> f64 {
    (v * 1e4).round() / 1e4
}

#[cfg(test)]
mod tests;
