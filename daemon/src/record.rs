//! What the control thread hands to the logger, and how it is written.
//!
//! The control thread pushes fixed-size [`Record`]s (no heap) into a
//! preallocated ring; the logger thread turns them into the JSON messages of
//! the MCAP channels, each with a JSON Schema so that Foxglove and the Python
//! mcap reader read them without extra code.

use can_defs::{CtrlState, FaultCode, Frame};
use controller::network::N_PARAMS;
use controller::{CycleOutput, Network, Verdict};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The MCAP topics.
pub mod topic {
    /// One record per control cycle.
    pub const CYCLE: &str = "/control/cycle";
    /// Every received frame.
    pub const CAN_RX: &str = "/can/rx";
    /// Every sent frame.
    pub const CAN_TX: &str = "/can/tx";
    /// The network weights at start, on material change and at shutdown.
    pub const WEIGHTS: &str = "/controller/weights";
    /// Warnings and errors.
    pub const LOG: &str = "/log";
}

/// When a cycle ran and how the loop around the controller ran it: what a
/// replay takes from the log rather than recomputing. Defined once: the
/// loop fills it, the log carries it (in [`CycleJson`]), the replay reads it
/// back ([`CycleTiming::of`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleTiming {
    /// Cycle number, from 0.
    pub index: u64,
    /// CLOCK_MONOTONIC at the cycle's wake-up, ns.
    pub t_mono_ns: u64,
    /// CLOCK_REALTIME at the cycle's wake-up, ns since the epoch.
    pub t_wall_ns: u64,
    /// Time since the previous cycle, s, as given to the controller.
    pub dt_s: f64,
    /// A fault of the bus itself, as given to the controller.
    pub io_fault: Option<FaultCode>,
    /// Actual wake-up minus deadline, ns.
    pub wake_latency_ns: i64,
    /// From wake-up to the frames sent, ns.
    pub compute_ns: u64,
    /// The cycle ended past the next deadline.
    pub overrun: bool,
    /// Deadlines skipped because the loop was late by more than a period.
    pub missed_deadlines: u32,
    /// Records dropped so far because the logger fell behind.
    pub log_dropped: u64,
}

impl CycleTiming {
    /// Cycle `index` at `t_ns` (both clocks), `dt_s` after the last, on
    /// time, on a sound bus, nothing dropped: a bus log's cycles, a bench's.
    pub fn ideal(index: u64, t_ns: u64, dt_s: f64) -> Self {
        Self {
            index,
            t_mono_ns: t_ns,
            t_wall_ns: t_ns,
            dt_s,
            io_fault: None,
            wake_latency_ns: 0,
            compute_ns: 0,
            overrun: false,
            missed_deadlines: 0,
            log_dropped: 0,
        }
    }

    /// The timing of a logged cycle.
    pub fn of(c: &CycleJson) -> Self {
        Self {
            index: c.cycle,
            t_mono_ns: c.t_mono_ns,
            t_wall_ns: c.t_wall_ns,
            dt_s: c.dt_s,
            io_fault: c.io_fault,
            wake_latency_ns: c.wake_latency_ns,
            compute_ns: c.compute_ns,
            overrun: c.overrun,
            missed_deadlines: c.missed_deadlines,
            log_dropped: c.log_dropped,
        }
    }
}

/// One control cycle as the loop hands it to the logger: its timing, the
/// controller node's result, and what the log needs besides.
#[derive(Debug, Clone, Copy)]
pub struct CycleLog {
    /// When and how the cycle ran.
    pub timing: CycleTiming,
    /// The controller node's result.
    pub out: CycleOutput,
    /// Learning switched on.
    pub learning_enabled: bool,
    /// Frames read this cycle.
    pub rx_frames: u32,
}

/// Why the weights were logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum WeightsReason {
    /// At start, as loaded or initialised.
    Start,
    /// They moved materially since last logged.
    Changed,
    /// At shutdown, as saved.
    Shutdown,
}

/// Things worth a line in `/log`, recorded without formatting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The supervisor changed state.
    State {
        /// Before.
        from: CtrlState,
        /// After.
        to: CtrlState,
        /// The fault, when `to` is Fault.
        fault: FaultCode,
    },
    /// A received frame was rejected (at most one per ID and second).
    Rejected {
        /// CAN ID.
        id: u32,
        /// Why.
        verdict: Verdict,
        /// Rejections of this ID so far.
        total: u64,
    },
    /// The bus reported a problem, or recovered.
    Bus {
        /// Which bus, as the vehicle profile numbers them.
        bus: u8,
        /// The fault (None: recovered).
        fault: Option<FaultCode>,
    },
    /// Sending a frame failed.
    SendFailed {
        /// CAN ID.
        id: u32,
        /// errno.
        errno: i32,
    },
    /// The cycle ended past the next deadline.
    Overrun {
        /// How late, ns.
        late_ns: u64,
    },
    /// The controller flagged a non-finite computation.
    NonFinite,
}

/// What the control thread queues for the logger.
#[derive(Debug, Clone, Copy)]
pub enum Record {
    /// A control cycle.
    Cycle(CycleLog),
    /// A received frame and its verdict.
    Rx(Frame, Verdict),
    /// A sent frame, and whether the send succeeded.
    Tx(Frame, bool),
    /// The weights.
    Weights(u64, WeightsReason, u64, [f64; N_PARAMS]),
    /// An event at a monotonic time, ns.
    Event(u64, Event),
}

/// Names of a frame verdict, as logged.
pub fn verdict_name(v: Verdict) -> &'static str {
    use can_defs::e2e::RxKind;
    match v {
        Verdict::Accepted => "accepted",
        Verdict::Ignored => "ignored",
        Verdict::Rejected(RxKind::Ok) => "accepted",
        Verdict::Rejected(RxKind::WrongLength) => "wrong_length",
        Verdict::Rejected(RxKind::BadChecksum) => "bad_checksum",
        Verdict::Rejected(RxKind::CounterRepeated) => "counter_repeated",
        Verdict::Rejected(RxKind::CounterJumped) => "counter_jumped",
        Verdict::Rejected(RxKind::OutOfRange) => "out_of_range",
        Verdict::Rejected(RxKind::Implausible) => "implausible",
        Verdict::Rejected(RxKind::Faulted) => "faulted",
    }
}

/// The gap feedback's terms of a cycle, as logged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GapJson {
    /// Own speed estimate, m/s (negative rolling back; null when unknown).
    pub v_est_mps: Option<f64>,
    /// Where it came from: wheels, radar, odometry, none.
    #[schemars(with = "String")]
    pub v_source: controller::estimate::SpeedSource,
    /// Gap estimate, m (null when none).
    pub gap_m: Option<f64>,
    /// Where it came from: radar, odometry, none.
    #[schemars(with = "String")]
    pub gap_source: controller::estimate::GapSource,
    /// Lead speed estimate, m/s.
    pub v_lead_mps: Option<f64>,
    /// Lead deceleration estimate, m/s^2.
    pub a_lead_mps2: f64,
    /// Distance to the stop point, m (null when none).
    pub r_stop_m: Option<f64>,
    /// Position error r_d - r, m.
    pub pos_error_m: f64,
    /// Constant deceleration that stops at the stop point, m/s^2.
    pub a_req_mps2: f64,
    /// Deceleration the law's command gives by the brake model, m/s^2.
    pub a_cmd_mps2: f64,
    /// Current the safety floor asks for, A.
    pub i_floor_a: f64,
    /// Brake model: deceleration per MPa, m/s^2.
    pub brake_decel_per_mpa: f64,
    /// Brake model: deceleration with the brake off, m/s^2.
    pub brake_decel_off_mps2: f64,
    /// Brake model: deceleration at i_max, m/s^2.
    pub capacity_mps2: f64,
    /// Hold current, A.
    pub i_hold_a: f64,
    /// In the terminal phase.
    pub terminal: bool,
    /// The pattern's speeds are followed scaled by this (1 in logs from
    /// before it existed).
    #[serde(default = "one")]
    pub v_scale: f64,
}

fn one() -> f64 {
    1.0
}

fn fin(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

impl GapJson {
    fn of(g: &controller::GapTerms) -> Self {
        let f = |x: f64| if x.is_finite() { x } else { 0.0 };
        Self {
            v_est_mps: fin(g.est.v_mps),
            v_source: g.est.v_source,
            gap_m: fin(g.est.gap_m),
            gap_source: g.est.gap_source,
            v_lead_mps: fin(g.est.v_lead_mps),
            a_lead_mps2: f(g.est.a_lead_mps2),
            r_stop_m: fin(g.r_stop_m),
            pos_error_m: f(g.pos_error_m),
            a_req_mps2: f(g.floor.a_req_mps2),
            a_cmd_mps2: f(g.floor.a_cmd_mps2),
            i_floor_a: f(g.floor.i_floor_a),
            brake_decel_per_mpa: f(g.brake_decel_per_mpa),
            brake_decel_off_mps2: f(g.brake_decel_off_mps2),
            capacity_mps2: f(g.capacity_mps2),
            i_hold_a: f(g.i_hold_a),
            terminal: g.terminal,
            v_scale: f(g.v_scale),
        }
    }
}

/// `/control/cycle`: one message per control cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CycleJson {
    /// Cycle number, from 0.
    pub cycle: u64,
    /// CLOCK_MONOTONIC at wake-up, ns.
    pub t_mono_ns: u64,
    /// Wall-clock time at wake-up, ns since the Unix epoch.
    pub t_wall_ns: u64,
    /// Time since the previous cycle given to the controller, s.
    pub dt_s: f64,
    /// The four wheel speeds (FL, FR, RL, RR), m/s; null when stale.
    pub wheel_speeds_mps: Option<[f64; 4]>,
    /// Vehicle speed V_v (mean of the wheels), m/s; null when stale.
    pub v_actual_mps: Option<f64>,
    /// The radar tracks a lead object; null when stale.
    pub lead_valid: Option<bool>,
    /// Distance to the lead object, m.
    pub lead_dist_m: Option<f64>,
    /// Lead speed minus own speed, m/s.
    pub lead_v_rel_mps: Option<f64>,
    /// Mean wheel speed when the radar frame arrived, m/s: what the lead's
    /// speed is computed from; null when no fresh wheel speed then.
    pub lead_wheel_mps: Option<f64>,
    /// Measured brake pressure, Pa.
    pub brake_pressure_pa: Option<f64>,
    /// Arm switch.
    pub driver_armed: Option<bool>,
    /// Brake pedal.
    pub driver_brake_pedal: Option<bool>,
    /// Accelerator, %.
    pub driver_accel_pct: Option<f64>,
    /// WHEEL_SPEEDS fresh.
    pub fresh_wheel_speeds: bool,
    /// LEAD_OBJECT fresh.
    pub fresh_lead_object: bool,
    /// BRAKE_PRESSURE fresh.
    pub fresh_brake_pressure: bool,
    /// DRIVER_INPUT fresh.
    pub fresh_driver_input: bool,
    /// Age of the newest valid WHEEL_SPEEDS, ns (null: never received).
    pub age_wheel_speeds_ns: Option<u64>,
    /// Age of the newest valid LEAD_OBJECT, ns.
    pub age_lead_object_ns: Option<u64>,
    /// Age of the newest valid BRAKE_PRESSURE, ns.
    pub age_brake_pressure_ns: Option<u64>,
    /// Age of the newest valid DRIVER_INPUT, ns.
    pub age_driver_input_ns: Option<u64>,
    /// A fault of the bus itself this cycle.
    #[schemars(with = "Option<String>")]
    pub io_fault: Option<FaultCode>,
    /// Desired velocity V_d, m/s.
    pub v_desired_mps: f64,
    /// Desired deceleration G_d, m/s^2.
    pub a_desired_mps2: f64,
    /// Desired distance travelled since braking began, m.
    pub s_desired_m: f64,
    /// Time into the pattern, s.
    pub t_pattern_s: f64,
    /// A_max of the pattern, m/s^2.
    pub a_max_mps2: f64,
    /// L_s of the pattern, m.
    pub l_s_m: f64,
    /// Feedforward current F(V_d, G_d; W), A.
    pub i_ff_a: f64,
    /// Feedback current K_p (V_v - V_d), A.
    pub i_fb_a: f64,
    /// Solenoid current command after the guard, A.
    pub i_cmd_a: f64,
    /// Over how long the actuator ramps to it (BRAKE_CMD's RAMP_TIME), ms;
    /// 0 in logs written before the field existed.
    #[serde(default)]
    pub cmd_ramp_ms: u8,
    /// Braking requested.
    pub brake_request: bool,
    /// Supervisor state.
    #[schemars(with = "String")]
    pub state: CtrlState,
    /// Active fault.
    #[schemars(with = "String")]
    pub fault: FaultCode,
    /// Learning switched on.
    pub learning_enabled: bool,
    /// A learning update was applied this cycle.
    pub learning_applied: bool,
    /// Conditions of the output.
    pub flags: controller::Flags,
    /// The gap feedback's terms.
    pub gap: GapJson,
    /// Actual wake-up minus deadline, ns.
    pub wake_latency_ns: i64,
    /// Wake-up to frames sent, ns.
    pub compute_ns: u64,
    /// The cycle ended past the next deadline.
    pub overrun: bool,
    /// Deadlines skipped.
    pub missed_deadlines: u32,
    /// Frames read this cycle.
    pub rx_frames: u32,
    /// Log records dropped so far.
    pub log_dropped: u64,
    /// The lead chosen among the radar's tracks, and why (absent where the
    /// vehicle profile's lead is one computed object).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radar: Option<RadarJson>,
}

/// The cycle's choice of lead among the radar's tracks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RadarJson {
    /// The slot chosen (null: no reading this cycle).
    pub slot: Option<u8>,
    /// Why: `no_track`, `none_in_path`, `none_confirmed`, `same_lead`,
    /// `new_lead`, `held`.
    #[schemars(with = "String")]
    pub reason: controller::radar::Reason,
    /// Fresh valid tracks.
    pub tracks: u8,
    /// Of those, in the path.
    pub in_path: u8,
    /// Of those, eligible (confirmed, scored).
    pub eligible: u8,
    /// The chosen track's distance, m.
    pub dist_m: Option<f64>,
    /// Its lateral offset, m.
    pub lat_m: Option<f64>,
    /// Its score (null where the radar scores none).
    pub score: Option<f64>,
}

impl RadarJson {
    fn of(c: &controller::radar::Choice) -> Self {
        let finite = |v: f64| v.is_finite().then_some(v);
        Self {
            slot: c.slot,
            reason: c.reason,
            tracks: c.valid,
            in_path: c.in_path,
            eligible: c.eligible,
            dist_m: finite(c.dist_m),
            lat_m: finite(c.lat_m),
            score: finite(c.score),
        }
    }
}

fn age(ns: u64) -> Option<u64> {
    (ns != u64::MAX).then_some(ns)
}

impl CycleJson {
    /// The JSON form of a cycle.
    pub fn from_log(c: &CycleLog) -> Self {
        let i = &c.out.inputs;
        let o = &c.out.outputs;
        let f = &c.out.fresh;
        let t = &c.timing;
        Self {
            cycle: t.index,
            t_mono_ns: t.t_mono_ns,
            t_wall_ns: t.t_wall_ns,
            dt_s: t.dt_s,
            wheel_speeds_mps: i.wheel_speeds_mps,
            v_actual_mps: o.v_meas_mps.is_finite().then_some(o.v_meas_mps),
            lead_valid: i.lead.map(|l| l.valid),
            lead_dist_m: i.lead.map(|l| l.dist_m),
            lead_v_rel_mps: i.lead.map(|l| l.v_rel_mps),
            lead_wheel_mps: i.lead.and_then(|l| l.wheel_mps),
            brake_pressure_pa: i.brake_pressure_pa,
            driver_armed: i.driver.map(|d| d.armed),
            driver_brake_pedal: i.driver.map(|d| d.brake_pedal),
            driver_accel_pct: i.driver.map(|d| d.accel_pedal_pct),
            fresh_wheel_speeds: f.wheel_speeds,
            fresh_lead_object: f.lead_object,
            fresh_brake_pressure: f.brake_pressure,
            fresh_driver_input: f.driver_input,
            age_wheel_speeds_ns: age(f.wheel_speeds_age_ns),
            age_lead_object_ns: age(f.lead_object_age_ns),
            age_brake_pressure_ns: age(f.brake_pressure_age_ns),
            age_driver_input_ns: age(f.driver_input_age_ns),
            io_fault: i.io_fault,
            v_desired_mps: o.v_des_mps,
            a_desired_mps2: o.a_des_mps2,
            s_desired_m: o.s_des_m,
            t_pattern_s: o.t_pattern_s,
            a_max_mps2: o.a_max_mps2,
            l_s_m: o.l_s_m,
            i_ff_a: o.i_ff_a,
            i_fb_a: o.i_fb_a,
            i_cmd_a: o.i_cmd_a,
            cmd_ramp_ms: o.ramp_ms,
            brake_request: o.request,
            state: o.state,
            fault: o.fault,
            learning_enabled: c.learning_enabled,
            learning_applied: o.learning,
            flags: o.flags,
            gap: GapJson::of(&o.gap),
            wake_latency_ns: t.wake_latency_ns,
            compute_ns: t.compute_ns,
            overrun: t.overrun,
            missed_deadlines: t.missed_deadlines,
            rx_frames: c.rx_frames,
            log_dropped: t.log_dropped,
            radar: c.out.radar.as_ref().map(RadarJson::of),
        }
    }

    /// The same cycle with the fields that depend on the machine and the
    /// moment (wall time, latency, compute time, drops) zeroed: what a
    /// replay must reproduce bit for bit.
    pub fn deterministic(&self) -> Self {
        Self {
            t_wall_ns: 0,
            wake_latency_ns: 0,
            compute_ns: 0,
            overrun: false,
            missed_deadlines: 0,
            log_dropped: 0,
            ..self.clone()
        }
    }
}

fn is_first_bus(b: &u8) -> bool {
    *b == 0
}

/// `/can/rx` and `/can/tx`: one raw frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct FrameJson {
    /// CLOCK_MONOTONIC when received or sent, ns.
    pub t_mono_ns: u64,
    /// CAN ID.
    pub id: u32,
    /// The bus, as the vehicle profile numbers them (the log's
    /// `felbrake.profile` metadata names them); absent for the first, so
    /// that a log on one bus reads as it always did.
    #[serde(default, skip_serializing_if = "is_first_bus")]
    pub bus: u8,
    /// Data bytes.
    pub data: Vec<u8>,
    /// rx: accepted, ignored, wrong_length, bad_checksum, counter_repeated,
    /// counter_jumped, out_of_range; tx: sent or failed.
    pub status: String,
}

impl FrameJson {
    /// The frame, stamped `t_ns`; refused when it has more data bytes than
    /// classic CAN carries (a damaged or foreign log).
    pub fn frame(&self, t_ns: u64) -> Result<Frame, String> {
        if self.data.len() > can_defs::DLC {
            return Err(format!(
                "frame 0x{:X} with {} data bytes (classic CAN has at most 8)",
                self.id,
                self.data.len()
            ));
        }
        Ok(Frame::new(self.id, &self.data, t_ns).on_bus(self.bus))
    }

    /// A frame record's payload as the frame, stamped with its
    /// `t_mono_ns` (how a bus log and the replay time received frames).
    pub fn parse_mono(data: &[u8]) -> Result<Frame, String> {
        let j: Self = serde_json::from_slice(data).map_err(|e| e.to_string())?;
        j.frame(j.t_mono_ns)
    }
}

/// `/controller/weights`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct WeightsJson {
    /// CLOCK_MONOTONIC, ns.
    pub t_mono_ns: u64,
    /// Why logged.
    pub reason: WeightsReason,
    /// Learning updates applied so far in this run.
    pub updates: u64,
    /// Input-to-hidden weights, one [w_v, w_g] row per hidden unit.
    pub w1: Vec<[f64; 2]>,
    /// Hidden biases.
    pub b1: Vec<f64>,
    /// Hidden-to-output weights.
    pub w2: Vec<f64>,
    /// Output bias.
    pub b2: f64,
}

impl WeightsJson {
    /// The JSON form of a weights record.
    pub fn new(
        t_mono_ns: u64,
        reason: WeightsReason,
        updates: u64,
        params: &[f64; N_PARAMS],
    ) -> Self {
        let net = Network::from_params(params);
        let f = net.to_file();
        Self {
            t_mono_ns,
            reason,
            updates,
            w1: f.w1,
            b1: f.b1,
            w2: f.w2,
            b2: f.b2,
        }
    }

    /// The network these weights describe.
    pub fn network(&self) -> Result<Network, controller::WeightsError> {
        Network::from_file(&controller::WeightsFile {
            format: controller::network::WEIGHTS_FORMAT.to_string(),
            version: controller::network::WEIGHTS_VERSION,
            hidden: controller::network::HIDDEN,
            w1: self.w1.clone(),
            b1: self.b1.clone(),
            w2: self.w2.clone(),
            b2: self.b2,
        })
    }
}

/// `/log`: Foxglove's `foxglove.Log` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LogJson {
    /// Wall-clock time.
    pub timestamp: Timestamp,
    /// 1 debug, 2 info, 3 warning, 4 error, 5 fatal.
    pub level: u8,
    /// The message.
    pub message: String,
    /// The process or thread that logged it.
    pub name: String,
    /// Source file, when known.
    pub file: String,
    /// Source line, when known.
    pub line: u32,
}

/// A time as Foxglove writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Timestamp {
    /// Seconds since the epoch.
    pub sec: u64,
    /// Nanoseconds within the second.
    pub nsec: u32,
}

impl Timestamp {
    /// From ns since the epoch.
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// The JSON Schema of a message type, as bytes for an MCAP schema record.
pub fn schema_of<T: JsonSchema>() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(T)).unwrap_or_default()
}
