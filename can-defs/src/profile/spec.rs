//! The vehicle profile as its TOML file states it, before any name in it is
//! looked up: every name a user writes is kept with where it was written,
//! so that an error can name the line.

use serde::{Deserialize, Serialize};
use toml::Spanned;

/// A name written in the profile, with where.
pub type Name = Spanned<String>;

/// How a message protects itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IntegrityKind {
    /// felbrake's: AUTOSAR E2E profile 1, CRC-8 in byte 0 over the data ID
    /// (`E2E_DataID` in the DBC, or `data_id`) and the payload, counter 0..14.
    FelbrakeE2e,
    /// Toyota's checksum in the last byte; a counter too if `counter` names one.
    ToyotaChecksum,
    /// An alive counter only (`counter`, default `COUNTER`).
    Counter,
    /// Nothing: only the length and the ranges are checked.
    None,
}

/// The whole profile file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSpec {
    /// The profile's name (logged with every drive).
    pub name: String,
    /// What car it is for.
    #[serde(default)]
    pub description: String,
    /// The car's CAN buses, in order: the first is bus 0.
    pub bus: Vec<BusSpec>,
    /// Settings of single messages: integrity, cycle time, fault flags.
    #[serde(default)]
    pub message: Vec<MessageSpec>,
    /// Where the wheel speeds come from.
    pub wheel_speeds: WheelSpeedsSpec,
    /// Where the lead comes from.
    pub lead: LeadSpec,
    /// Where the brake pressure comes from, if the car measures it.
    #[serde(default)]
    pub brake_pressure: Option<PressureSpec>,
    /// Where the driver's controls come from.
    pub driver: DriverSpec,
    /// What felbrake sends, and where.
    pub output: OutputSpec,
}

/// One bus.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusSpec {
    /// Its name in the profile and the log (`pt`, `radar`).
    pub name: Name,
    /// The SocketCAN interface it is on (the configuration's
    /// `[can.interfaces]` may put it elsewhere).
    #[serde(default)]
    pub interface: String,
    /// Its DBC files, relative to the profile's directory.
    pub dbc: Vec<Name>,
    /// The integrity of its messages, unless a `[[message]]` says other.
    pub integrity: IntegrityKind,
}

/// Settings of one message.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MessageSpec {
    /// Its bus (needed when the profile has more than one).
    #[serde(default)]
    pub bus: Option<Name>,
    /// The message, as its DBC names it.
    pub name: Name,
    /// Its integrity, instead of the bus's.
    #[serde(default)]
    pub integrity: Option<IntegrityKind>,
    /// The checksum signal (default `CHECKSUM`).
    #[serde(default)]
    pub checksum: Option<Name>,
    /// The counter signal (default `COUNTER` for felbrake-e2e and counter).
    #[serde(default)]
    pub counter: Option<Name>,
    /// The E2E data ID, where the DBC has no `E2E_DataID`.
    #[serde(default)]
    pub data_id: Option<u16>,
    /// Its cycle time, ms, where the DBC has no `GenMsgCycleTime`.
    #[serde(default)]
    pub period_ms: Option<u32>,
    /// Flags of its own that make its values unusable when set (a wheel
    /// speed sensor's fault bit).
    #[serde(default)]
    pub faults: Vec<Name>,
}

/// One signal of one message.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalRef {
    /// The message's bus (needed when the profile has more than one).
    #[serde(default)]
    pub bus: Option<Name>,
    /// The message.
    pub message: Name,
    /// The signal.
    pub signal: Name,
    /// Its unit, where the DBC's is missing or wrong.
    #[serde(default)]
    pub unit: Option<String>,
    /// A flag that means the opposite (`GAS_RELEASED` for a pressed pedal).
    #[serde(default)]
    pub invert: bool,
}

/// The wheel speeds: four signals, or one vehicle speed.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelSpeedsSpec {
    /// The message's bus.
    #[serde(default)]
    pub bus: Option<Name>,
    /// The message.
    pub message: Name,
    /// Front left, front right, rear left, rear right.
    #[serde(default)]
    pub wheels: Option<Vec<Name>>,
    /// One vehicle speed instead.
    #[serde(default)]
    pub speed: Option<Name>,
    /// Their unit, where the DBC's is missing or wrong.
    #[serde(default)]
    pub unit: Option<String>,
}

/// The lead: one object some other unit computed, or the radar's tracks.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeadSpec {
    /// One computed object.
    #[serde(default)]
    pub object: Option<ObjectSpec>,
    /// Radar tracks, from which felbrake chooses the lead.
    #[serde(default)]
    pub tracks: Option<TracksSpec>,
}

/// One computed lead object.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// The message's bus.
    #[serde(default)]
    pub bus: Option<Name>,
    /// The message.
    pub message: Name,
    /// Set while an object is tracked.
    pub valid: Name,
    /// Distance to it.
    pub distance: Name,
    /// Its speed minus ours.
    pub rel_speed: Name,
}

/// Radar tracks: `count` slots, each a message `a_message` (and perhaps a
/// second, `b_message`) with `{n}` standing for the slot number.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TracksSpec {
    /// The radar's bus.
    #[serde(default)]
    pub bus: Option<Name>,
    /// How many slots, 1..=32.
    pub count: u8,
    /// The first slot's number in the names (usually 0).
    #[serde(default)]
    pub first: u32,
    /// The name of a slot's message with its position: `TRACK_A_{n}`.
    pub a_message: Name,
    /// The name of a slot's second message, with its score: `TRACK_B_{n}`.
    #[serde(default)]
    pub b_message: Option<Name>,
    /// Longitudinal distance (in the a message).
    pub distance: Name,
    /// Lateral offset from the radar's axis (in the a message).
    pub lateral: Name,
    /// Relative speed, its minus ours (in the a message).
    pub rel_speed: Name,
    /// Set while the slot holds a track (in the a message).
    pub valid: Name,
    /// Set on a slot's first report of a new track (in the a message).
    #[serde(default)]
    pub new_track: Option<Name>,
    /// How sure the radar is of the track (in the b message).
    #[serde(default)]
    pub score: Option<Name>,
    /// A track is in the car's path within this lateral offset, m.
    #[serde(default = "half_width")]
    pub half_width_m: f64,
    /// A track is believed after this many consecutive consistent reports.
    #[serde(default = "confirm_frames")]
    pub confirm_frames: u8,
    /// Tracks scored below this are never the lead (ghosts).
    #[serde(default)]
    pub min_score: f64,
    /// The slots' cycle time, ms, where the DBC gives none.
    #[serde(default)]
    pub period_ms: Option<u32>,
}

fn half_width() -> f64 {
    1.5
}
fn confirm_frames() -> u8 {
    3
}

/// The brake pressure.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PressureSpec {
    /// The message's bus.
    #[serde(default)]
    pub bus: Option<Name>,
    /// The message.
    pub message: Name,
    /// The signal.
    pub signal: Name,
    /// Its unit, where the DBC's is missing or wrong: `raw` for an
    /// uncalibrated value, with `pa_per_unit`.
    #[serde(default)]
    pub unit: Option<String>,
    /// Pa per raw unit, for `unit = "raw"`.
    #[serde(default)]
    pub pa_per_unit: Option<f64>,
}

/// The driver's controls.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverSpec {
    /// The switch that arms automatic braking.
    pub arm: SignalRef,
    /// The brake pedal pressed.
    pub brake_pedal: SignalRef,
    /// The accelerator's travel.
    pub accelerator: SignalRef,
}

/// What felbrake sends.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// The actuator's bus.
    #[serde(default)]
    pub bus: Option<Name>,
    /// The solenoid current command.
    pub brake_cmd: BrakeCmdSpec,
    /// The controller's state, for the HMI and diagnostics.
    pub status: StatusSpec,
}

/// The brake command's message and signals.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrakeCmdSpec {
    /// The message.
    pub message: Name,
    /// Braking requested.
    pub request: Name,
    /// The solenoid current.
    pub current: Name,
    /// The ramp time to it.
    pub ramp: Name,
}

/// The status message and its signals.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatusSpec {
    /// The message.
    pub message: Name,
    /// The supervisor's state.
    pub state: Name,
    /// The fault code.
    pub fault: Name,
    /// The safety floor acted.
    pub floor: Name,
    /// The feedforward current.
    pub i_ff: Name,
    /// The feedback current.
    pub i_fb: Name,
    /// The desired speed.
    pub v_desired: Name,
}
