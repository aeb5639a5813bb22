//! The controller as a node on the car's CAN buses: frames in, frames out.
//!
//! What the frames mean comes from the vehicle profile
//! ([`can_defs::profile::Vehicle`]; felbrake's own message set unless the
//! configuration names another): every received frame is looked up by its
//! bus and identifier ([`ControlNode::on_frame`]), checked (length, the
//! message's checksum and counter, the ranges of its values, its own fault
//! flags; for the wheel speeds also whether the values can be the car's,
//! since about 1 in 256 random payloads pass CRC-8) and decoded, and the
//! newest valid value of each input is kept. A lead object is paired with
//! the wheel speed current when it arrived, so that the lead's speed is
//! judged at the radar's own time; radar tracks go to [`crate::radar`],
//! which chooses the lead among them each cycle. Once per control period
//! [`ControlNode::cycle`] turns the fresh ones into [`Inputs`] (an input
//! with no valid frame within its timeout counts as absent), steps the
//! [`Controller`] and encodes the brake command and the status as the
//! profile's actuator messages. The daemon calls this with frames from its
//! sockets and the monotonic clock; the lockstep simulation and replay
//! with simulated ones. No I/O, no clock, no allocation once built.

use std::sync::Arc;

use can_defs::Frame;
use can_defs::e2e::{RxError, RxKind, RxStats};
use can_defs::integrity::CounterState;
use can_defs::profile::{
    CmdSignals, InputKind, Role, StatusSignals, TxMessage, Vehicle, WheelSignals,
};
use serde::{Deserialize, Serialize};

use crate::excite::Excitation;
use crate::radar::{Choice, TrackReport, Tracks};
use crate::supervisor::{Controller, DriverInputs, Inputs, LeadInput, Outputs};

/// Receive timeouts and counter tolerance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NodeConfig {
    /// The wheel speeds count as stale after this long without a valid
    /// frame, ms.
    pub timeout_wheel_speeds_ms: u32,
    /// The brake pressure's timeout, ms.
    pub timeout_brake_pressure_ms: u32,
    /// The lead's timeout (the lead object's, or the radar tracks'), ms.
    pub timeout_lead_object_ms: u32,
    /// The driver's controls' timeout, ms.
    pub timeout_driver_input_ms: u32,
    /// Largest accepted step of a message's alive counter between valid
    /// frames.
    pub max_delta_counter: u8,
}

impl Default for NodeConfig {
    /// Three periods of each of felbrake's own messages, five for the radar.
    fn default() -> Self {
        Self {
            timeout_wheel_speeds_ms: 30,
            timeout_brake_pressure_ms: 30,
            timeout_lead_object_ms: 250,
            timeout_driver_input_ms: 300,
            max_delta_counter: 2,
        }
    }
}

impl NodeConfig {
    /// The timeout of an input, ms.
    pub fn timeout_ms(&self, kind: InputKind) -> u32 {
        match kind {
            InputKind::WheelSpeeds => self.timeout_wheel_speeds_ms,
            InputKind::Lead => self.timeout_lead_object_ms,
            InputKind::BrakePressure => self.timeout_brake_pressure_ms,
            InputKind::Driver => self.timeout_driver_input_ms,
        }
    }
}

/// Whether each input was fresh this cycle, and how old its newest valid
/// frame was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Freshness {
    /// The wheel speeds fresh.
    pub wheel_speeds: bool,
    /// The lead fresh (its object, or any radar track).
    pub lead_object: bool,
    /// The brake pressure fresh.
    pub brake_pressure: bool,
    /// The driver's controls fresh (every message that carries them).
    pub driver_input: bool,
    /// Age of the newest valid wheel speeds, ns (`u64::MAX`: never).
    pub wheel_speeds_age_ns: u64,
    /// Age of the newest valid lead report, ns.
    pub lead_object_age_ns: u64,
    /// Age of the newest valid brake pressure, ns.
    pub brake_pressure_age_ns: u64,
    /// Age of the oldest of the driver's controls, ns.
    pub driver_input_age_ns: u64,
}

/// What became of one received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Valid; it is now the newest of its message.
    Accepted,
    /// Rejected, for this reason.
    Rejected(RxKind),
    /// Not a message felbrake reads.
    Ignored,
}

/// Receive counters of the four inputs (each the sum over its messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RxCounters {
    /// The wheel speeds.
    pub wheel_speeds: RxStats,
    /// The lead (object or tracks).
    pub lead_object: RxStats,
    /// The brake pressure.
    pub brake_pressure: RxStats,
    /// The driver's controls.
    pub driver_input: RxStats,
    /// Frames of other identifiers.
    pub ignored: u64,
}

/// The newest accepted value of one input, and when it came.
#[derive(Debug, Clone, Copy)]
struct Newest<T> {
    value: Option<(T, u64)>,
    timeout_ns: u64,
}

impl<T: Copy> Newest<T> {
    fn new(timeout_ms: u32) -> Self {
        Self {
            value: None,
            timeout_ns: u64::from(timeout_ms) * 1_000_000,
        }
    }

    /// The value if it is within its timeout at `now_ns`.
    fn fresh(&self, now_ns: u64) -> Option<T> {
        self.value
            .filter(|(_, t)| now_ns.saturating_sub(*t) <= self.timeout_ns)
            .map(|(v, _)| v)
    }

    /// Its age at `now_ns`, ns (`u64::MAX`: never received).
    fn age(&self, now_ns: u64) -> u64 {
        self.value
            .map_or(u64::MAX, |(_, t)| now_ns.saturating_sub(t))
    }
}

/// One received message's state: its counter, its counts, and when its
/// newest accepted frame came (a message that goes stale forgets its
/// counter, so that the sender's first frame after the gap is accepted).
#[derive(Debug, Clone)]
struct Received {
    counter: Option<CounterState>,
    stats: RxStats,
    newest_ns: Option<u64>,
    timeout_ns: u64,
    stale: bool,
}

impl Received {
    fn resync(&mut self) {
        if let Some(c) = self.counter.as_mut() {
            c.resync();
        }
    }

    /// Resynchronises the counter once the message has gone stale.
    fn age_out(&mut self, now_ns: u64) {
        let Some(t) = self.newest_ns else { return };
        if now_ns.saturating_sub(t) <= self.timeout_ns {
            self.stale = false;
        } else if !self.stale {
            self.resync();
            self.stale = true;
        }
    }
}

/// A lead object's report.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LeadReport {
    valid: bool,
    dist_m: f64,
    v_rel_mps: f64,
}

/// The driver's controls, each from its own message perhaps.
#[derive(Debug, Clone, Copy)]
struct Driver {
    arm: Newest<bool>,
    brake_pedal: Newest<bool>,
    accel_pct: Newest<f64>,
}

/// One cycle's result, with everything needed to log it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutput {
    /// The controller's inputs, as assembled from the fresh frames.
    pub inputs: Inputs,
    /// The controller's outputs.
    pub outputs: Outputs,
    /// Freshness of each input.
    pub fresh: Freshness,
    /// The brake command frame to send.
    pub cmd: Frame,
    /// The status frame to send.
    pub status: Frame,
    /// The radar track chosen as the lead, and why (None: the profile's
    /// lead is one computed object).
    pub radar: Option<Choice>,
}

/// A message felbrake sends: its counter.
#[derive(Debug, Clone, Copy)]
struct Sending {
    counter: u16,
}

/// The controller with its receive and send side of the buses.
#[derive(Debug, Clone)]
pub struct ControlNode {
    ctrl: Controller,
    cfg: NodeConfig,
    vehicle: Arc<Vehicle>,
    received: Vec<Received>,
    /// The four wheel speeds, in km/h (the plausibility limits' unit).
    wheel: Newest<[f64; 4]>,
    lead: Newest<LeadReport>,
    /// The brake pressure, Pa.
    pressure: Newest<f64>,
    driver: Driver,
    tracks: Option<Tracks>,
    lead_wheel_mps: Option<f64>,
    /// The last accepted lead report with an object: the track a report
    /// must continue (a report without an object, a radar dropout for a
    /// frame, does not end it).
    lead_track: Option<(LeadReport, u64)>,
    /// The last lead report that did not continue the track: a new object
    /// is believed once a second report continues it; a random payload
    /// that passed CRC-8 is not followed by one that continues it.
    lead_candidate: Option<(LeadReport, u64)>,
    /// A frame of an input message was rejected since the last cycle.
    rejected_since_cycle: bool,
    ignored: u64,
    tx_cmd: Sending,
    tx_status: Sending,
    /// The identification run, sent in place of the controller's commands.
    excite: Option<Excitation>,
}

/// The wheel speeds may differ by this much plus `WHEEL_SPREAD_SHARE` of
/// the fastest, km/h: a wheel reads 0 below its 3 km/h cut-off while
/// another reads just above it.
const WHEEL_SPREAD_KPH: f64 = 4.0;
/// Share of the fastest wheel the others may be below it: the inner wheels
/// of a 5 m turn with a 1.5 m track run about 25 % slower.
const WHEEL_SPREAD_SHARE: f64 = 0.25;
/// The fastest the mean wheel speed may change, km/h per s: 2.5 G, above
/// any braking the tyres give, with wheels starting to lock.
const WHEEL_RATE_KPH_PER_S: f64 = 2.5 * crate::G_MPS2 * 3.6;
/// Added to the change allowed, km/h: two quanta of 0.01 and the noise.
const WHEEL_RATE_MARGIN_KPH: f64 = 1.0;
/// Below this the rate is not judged, km/h: the sensors' cut-off (3 km/h
/// in the DBC's comment) makes a wheel fall from it to 0 in one frame.
const WHEEL_RATE_FLOOR_KPH: f64 = 4.0;

/// Whether four wheel speeds (km/h) that passed E2E can be the car's:
/// consistent with each other, and with `prev`, the last accepted within
/// its timeout, at a physical rate. About 1 in 256 random payloads pass
/// CRC-8 (a bus flooded on felbrake's IDs); their speeds are not the car's.
fn wheels_plausible(w: [f64; 4], prev: Option<([f64; 4], u64)>, t_ns: u64) -> bool {
    let (lo, hi) = w
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    if hi - lo > WHEEL_SPREAD_KPH + WHEEL_SPREAD_SHARE * hi {
        return false;
    }
    let Some((p, t_prev)) = prev else {
        return true;
    };
    let mean = |w: [f64; 4]| (w.iter().sum::<f64>() / 4.0).max(WHEEL_RATE_FLOOR_KPH);
    let dt_s = t_ns.saturating_sub(t_prev) as f64 * 1e-9;
    (mean(w) - mean(p)).abs() <= WHEEL_RATE_KPH_PER_S * dt_s + WHEEL_RATE_MARGIN_KPH
}

/// A vehicle ahead reverses at most this fast, m/s: own speed plus the
/// relative speed below -LEAD_REVERSE_MPS is no vehicle the radar sees.
const LEAD_REVERSE_MPS: f64 = 3.0;

/// Whether a lead report can follow `prev` (both with an object), as a
/// radar track must ([`crate::radar::follows_along`]). A new object (a
/// cut-in) breaks this once.
fn lead_continues(m: &LeadReport, prev: &LeadReport, dt_s: f64) -> bool {
    crate::radar::follows_along((prev.dist_m, prev.v_rel_mps), (m.dist_m, m.v_rel_mps), dt_s)
}

/// Whether the lead's own speed (own speed plus relative speed) is one a
/// vehicle ahead can have.
fn lead_speed_plausible(m: &LeadReport, own_mps: Option<f64>) -> bool {
    own_mps.is_none_or(|v| v + m.v_rel_mps >= -LEAD_REVERSE_MPS)
}

fn kph_to_mps(v: f64) -> f64 {
    v / 3.6
}

/// The four wheel speeds of a frame, km/h: their magnitudes (a car that
/// reports reverse as a negative speed gives felbrake what its own passive
/// sensors would).
fn wheel_kph(w: &WheelSignals, bytes: &[u8; 8]) -> [f64; 4] {
    let kph = |s: &can_defs::profile::Sig| s.unit.to_kph(s.layout.decode(bytes)).abs();
    match w {
        WheelSignals::Four(s) => [kph(&s[0]), kph(&s[1]), kph(&s[2]), kph(&s[3])],
        WheelSignals::One(s) => [kph(s); 4],
    }
}

/// Length, checksum, ranges, counter, then the message's own fault flags:
/// the frames lost before it, or why it was refused.
fn check(i: &can_defs::profile::Input, st: &mut Received, f: &Frame) -> Result<u8, RxError> {
    use can_defs::Error;
    let payload = f.payload();
    if payload.len() != usize::from(i.len) {
        return Err(Error::WrongLength {
            id: i.id,
            expected: usize::from(i.len),
            actual: payload.len(),
        }
        .into());
    }
    i.protection.checksum.verify(i.id, payload)?;
    let bytes = &f.data;
    if let Some(r) = i.ranges.iter().find(|r| !r.holds(bytes)) {
        return Err(Error::OutOfRange {
            signal: "",
            raw: r.layout.raw_bits(bytes),
        }
        .into());
    }
    let lost = match (i.protection.counter, st.counter.as_mut()) {
        (Some(c), Some(s)) => s.check(c.read(bytes))?,
        _ => 0,
    };
    Ok(lost)
}

impl ControlNode {
    /// A node around `ctrl` on felbrake's own message set.
    pub fn new(ctrl: Controller, cfg: NodeConfig) -> Self {
        Self::on(ctrl, cfg, Vehicle::felbrake())
    }

    /// A node around `ctrl` on the buses of `vehicle`.
    pub fn on(ctrl: Controller, cfg: NodeConfig, vehicle: Arc<Vehicle>) -> Self {
        let d = cfg.max_delta_counter;
        let received = vehicle
            .inputs
            .iter()
            .map(|i| Received {
                counter: i
                    .protection
                    .counter
                    .map(|c| CounterState::new(d, c.modulus)),
                stats: RxStats::default(),
                newest_ns: None,
                timeout_ns: u64::from(cfg.timeout_ms(i.role.kind())) * 1_000_000,
                stale: true,
            })
            .collect();
        let tracks = vehicle.tracks.map(|sel| {
            // A lead unseen for two and a half of the radar's periods is
            // gone: a frame or two lost is held, as a dropout.
            let period_ms = vehicle
                .inputs_of(InputKind::Lead)
                .map(|(_, i)| i.period_ms)
                .max()
                .unwrap_or(50);
            let hold_ns = u64::from(period_ms) * 2_500_000;
            let timeout_ns = u64::from(cfg.timeout_lead_object_ms) * 1_000_000;
            Tracks::new(sel, timeout_ns, hold_ns)
        });
        Self {
            ctrl,
            cfg,
            received,
            wheel: Newest::new(cfg.timeout_wheel_speeds_ms),
            lead: Newest::new(cfg.timeout_lead_object_ms),
            pressure: Newest::new(cfg.timeout_brake_pressure_ms),
            driver: Driver {
                arm: Newest::new(cfg.timeout_driver_input_ms),
                brake_pedal: Newest::new(cfg.timeout_driver_input_ms),
                accel_pct: Newest::new(cfg.timeout_driver_input_ms),
            },
            tracks,
            lead_wheel_mps: None,
            lead_track: None,
            lead_candidate: None,
            rejected_since_cycle: false,
            ignored: 0,
            tx_cmd: Sending { counter: 0 },
            tx_status: Sending { counter: 0 },
            excite: None,
            vehicle,
        }
    }

    /// The same node running the identification program
    /// ([`crate::excite`]) instead of the control law: the controller's
    /// limits apply; it neither steps nor learns meanwhile.
    pub fn identifying(mut self) -> Self {
        let c = self.ctrl.config();
        self.excite = Some(Excitation::new(
            c.i_max_a,
            c.slew_a_per_s,
            c.accel_override_pct,
        ));
        self
    }

    /// The identification run, if this node runs one.
    pub fn excitation(&self) -> Option<&Excitation> {
        self.excite.as_ref()
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.ctrl
    }
    /// The controller, to change weights or learning.
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.ctrl
    }
    /// The node's configuration.
    pub fn config(&self) -> &NodeConfig {
        &self.cfg
    }
    /// The vehicle profile it reads and sends by.
    pub fn vehicle(&self) -> &Arc<Vehicle> {
        &self.vehicle
    }

    /// Receive counters so far.
    pub fn counters(&self) -> RxCounters {
        let mut c = RxCounters {
            ignored: self.ignored,
            ..RxCounters::default()
        };
        for (i, r) in self.vehicle.inputs.iter().zip(&self.received) {
            let into = match i.role.kind() {
                InputKind::WheelSpeeds => &mut c.wheel_speeds,
                InputKind::Lead => &mut c.lead_object,
                InputKind::BrakePressure => &mut c.brake_pressure,
                InputKind::Driver => &mut c.driver_input,
            };
            into.add(&r.stats);
        }
        c
    }

    /// Forgets every counter state (after a bus restart), so that the first
    /// valid frame of each message is accepted whatever its counter.
    pub fn resync(&mut self) {
        for r in &mut self.received {
            r.resync();
        }
    }

    /// Checks one received frame and keeps it if valid.
    pub fn on_frame(&mut self, f: &Frame) -> Verdict {
        let verdict = self.check_frame(f);
        self.rejected_since_cycle |= matches!(verdict, Verdict::Rejected(_));
        verdict
    }

    fn check_frame(&mut self, f: &Frame) -> Verdict {
        let Some(k) = self.vehicle.input_index(f.bus, f.id) else {
            self.ignored = self.ignored.saturating_add(1);
            return Verdict::Ignored;
        };
        let vehicle = Arc::clone(&self.vehicle);
        let input = &vehicle.inputs[k];
        let outcome = check(input, &mut self.received[k], f);
        self.received[k].stats.record(outcome.as_ref().map(|&l| l));
        if let Err(e) = outcome {
            return Verdict::Rejected(e.kind());
        }
        if input.faults.iter().any(|fl| fl.read(&f.data)) {
            self.received[k].stats.reject_accepted(RxKind::Faulted);
            return Verdict::Rejected(RxKind::Faulted);
        }
        let accepted = self.take(&input.role, &f.data, f.t_ns);
        if accepted {
            self.received[k].newest_ns = Some(f.t_ns);
            Verdict::Accepted
        } else {
            self.received[k].stats.reject_accepted(RxKind::Implausible);
            Verdict::Rejected(RxKind::Implausible)
        }
    }

    /// Takes a valid frame's values into its input; false if they are not
    /// plausible (then nothing changes).
    fn take(&mut self, role: &Role, bytes: &[u8; 8], t_ns: u64) -> bool {
        match role {
            Role::Wheels(w) => {
                let kph = wheel_kph(w, bytes);
                let prev = self
                    .wheel
                    .value
                    .filter(|(_, t)| t_ns.saturating_sub(*t) <= self.wheel.timeout_ns);
                if !wheels_plausible(kph, prev, t_ns) {
                    return false;
                }
                self.wheel.value = Some((kph, t_ns));
            }
            Role::Object {
                valid,
                distance,
                rel_speed,
            } => {
                let m = LeadReport {
                    valid: valid.read(bytes),
                    dist_m: distance.read_si(bytes),
                    v_rel_mps: rel_speed.read_si(bytes),
                };
                let own_mps = self.own_mps_at(t_ns);
                if !self.lead_plausible(&m, own_mps, t_ns) {
                    return false;
                }
                self.lead.value = Some((m, t_ns));
                self.lead_wheel_mps = own_mps;
            }
            Role::TrackA {
                slot,
                distance,
                lateral,
                rel_speed,
                valid,
                new_track,
            } => {
                let r = TrackReport {
                    dist_m: distance.read_si(bytes),
                    lat_m: lateral.read_si(bytes),
                    v_rel_mps: rel_speed.read_si(bytes),
                    valid: valid.read(bytes),
                    new_track: new_track.is_some_and(|n| n.read(bytes)),
                };
                let own_mps = self.own_mps_at(t_ns);
                if let Some(t) = self.tracks.as_mut() {
                    t.on_report(*slot, r, t_ns, own_mps);
                }
            }
            Role::TrackB { slot, score } => {
                if let (Some(t), Some(s)) = (self.tracks.as_mut(), score) {
                    t.on_score(*slot, s.read_si(bytes));
                }
            }
            Role::Pressure(s) => self.pressure.value = Some((s.read_si(bytes), t_ns)),
            Role::Driver {
                arm,
                brake_pedal,
                accelerator,
            } => {
                if let Some(a) = arm {
                    self.driver.arm.value = Some((a.read(bytes), t_ns));
                }
                if let Some(b) = brake_pedal {
                    self.driver.brake_pedal.value = Some((b.read(bytes), t_ns));
                }
                if let Some(a) = accelerator {
                    self.driver.accel_pct.value = Some((a.read_si(bytes), t_ns));
                }
            }
        }
        true
    }

    /// The mean wheel speed current at `t_ns`, m/s: averaged as the
    /// controller averages the cycle's wheel speeds (in m/s), so that the
    /// two agree exactly.
    fn own_mps_at(&self, t_ns: u64) -> Option<f64> {
        self.wheel
            .fresh(t_ns)
            .map(|w| w.iter().map(|v| kph_to_mps(*v)).sum::<f64>() / 4.0)
    }

    /// Whether a lead report that passed its checks is plausible: a speed
    /// a vehicle ahead can have, and continuing the track (within the
    /// message's timeout) or the candidate. A report with no object is.
    /// Keeps the track and the candidate.
    fn lead_plausible(&mut self, m: &LeadReport, own_mps: Option<f64>, t_ns: u64) -> bool {
        if !m.valid {
            return true;
        }
        if !lead_speed_plausible(m, own_mps) {
            return false;
        }
        let timeout = self.lead.timeout_ns;
        let follows = |p: Option<(LeadReport, u64)>| {
            p.filter(|(_, t)| t_ns.saturating_sub(*t) <= timeout)
                .is_some_and(|(p, t)| lead_continues(m, &p, t_ns.saturating_sub(t) as f64 * 1e-9))
        };
        // A new object (no track, or one it does not continue) is believed
        // at its second report: a ghost from a random payload would
        // otherwise be a stop point to brake for.
        if follows(self.lead_track) || follows(self.lead_candidate) {
            self.lead_track = Some((*m, t_ns));
            self.lead_candidate = None;
            true
        } else {
            self.lead_candidate = Some((*m, t_ns));
            false
        }
    }

    /// The lead this cycle: the reading, its age, and the radar's choice.
    fn lead_at(&mut self, now_ns: u64) -> (Option<LeadInput>, u64, Option<Choice>) {
        if let Some(t) = self.tracks.as_mut() {
            let age = t.newest_ns().map_or(u64::MAX, |n| now_ns.saturating_sub(n));
            let fresh = t.fresh(now_ns);
            let (reading, choice) = t.choose(now_ns);
            return (fresh.then_some(reading), age, Some(choice));
        }
        let age = self.lead.age(now_ns);
        let lead = self.lead.fresh(now_ns).map(|l| LeadInput {
            valid: l.valid,
            dist_m: l.dist_m,
            v_rel_mps: l.v_rel_mps,
            wheel_mps: self.lead_wheel_mps,
            age_s: age as f64 * 1e-9,
        });
        (lead, age, None)
    }

    /// The driver's controls, if every one is fresh, and the oldest's age.
    fn driver_at(&self, now_ns: u64) -> (Option<DriverInputs>, u64) {
        let d = &self.driver;
        let age = d
            .arm
            .age(now_ns)
            .max(d.brake_pedal.age(now_ns))
            .max(d.accel_pct.age(now_ns));
        let inputs = match (
            d.arm.fresh(now_ns),
            d.brake_pedal.fresh(now_ns),
            d.accel_pct.fresh(now_ns),
        ) {
            (Some(armed), Some(brake_pedal), Some(accel_pedal_pct)) => Some(DriverInputs {
                armed,
                brake_pedal,
                accel_pedal_pct,
            }),
            _ => None,
        };
        (inputs, age)
    }

    /// One control cycle at `now_ns`, `dt_s` after the previous one;
    /// `io_fault` is a fault of the actuator's bus itself (bus-off,
    /// interface down).
    pub fn cycle(
        &mut self,
        now_ns: u64,
        dt_s: f64,
        io_fault: Option<can_defs::FaultCode>,
    ) -> CycleOutput {
        for r in &mut self.received {
            r.age_out(now_ns);
        }
        let wheel = self.wheel.fresh(now_ns);
        let (lead, lead_age, radar) = self.lead_at(now_ns);
        let pressure = self.pressure.fresh(now_ns);
        let (driver, driver_age) = self.driver_at(now_ns);
        let fresh = Freshness {
            wheel_speeds: wheel.is_some(),
            lead_object: lead.is_some(),
            brake_pressure: pressure.is_some(),
            driver_input: driver.is_some(),
            wheel_speeds_age_ns: self.wheel.age(now_ns),
            lead_object_age_ns: lead_age,
            brake_pressure_age_ns: self.pressure.age(now_ns),
            driver_input_age_ns: driver_age,
        };
        let inputs = Inputs {
            wheel_speeds_mps: wheel.map(|w| w.map(kph_to_mps)),
            lead,
            driver,
            brake_pressure_pa: pressure,
            io_fault,
            rx_rejected: std::mem::take(&mut self.rejected_since_cycle),
        };
        let outputs = match self.excite.as_mut() {
            Some(x) => x.step(&inputs, dt_s),
            None => self.ctrl.step(&inputs, dt_s),
        };
        let out = &self.vehicle.output;
        let cmd = encode(&out.cmd, out.bus, now_ns, &mut self.tx_cmd, |b| {
            brake_cmd(&out.cmd_signals, &outputs, b)
        });
        let status = encode(&out.status, out.bus, now_ns, &mut self.tx_status, |b| {
            status(&out.status_signals, &outputs, b)
        });
        CycleOutput {
            inputs,
            outputs,
            fresh,
            cmd,
            status,
            radar,
        }
    }
}

/// A message to send: its signals written by `fill` (all zero where it
/// cannot write them), its counter and checksum stamped.
fn encode(
    m: &TxMessage,
    bus: u8,
    now_ns: u64,
    tx: &mut Sending,
    fill: impl FnOnce(&mut [u8; 8]) -> bool,
) -> Frame {
    let mut bytes = [0u8; 8];
    if !fill(&mut bytes) {
        bytes = [0; 8];
    }
    m.protection
        .stamp(m.id, &mut bytes, usize::from(m.len), &mut tx.counter);
    Frame::new(m.id, &bytes[..usize::from(m.len).min(8)], now_ns).on_bus(bus)
}

fn brake_cmd(s: &CmdSignals, o: &Outputs, b: &mut [u8; 8]) -> bool {
    // The guard keeps i_cmd in [0, i_max], within the signal's range (the
    // profile checks it); the saturation only makes that local.
    let (cur, unit) = s.current;
    let i = cur.saturate(unit.from_si(o.i_cmd_a));
    let (ramp, ramp_unit) = s.ramp;
    s.request.write(b, o.request);
    cur.encode(b, i) && ramp.encode(b, ramp_unit.from_si(f64::from(o.ramp_ms)))
}

fn status(s: &StatusSignals, o: &Outputs, b: &mut [u8; 8]) -> bool {
    let fault = if o.fault == can_defs::FaultCode::None && o.flags.nan_fallback {
        can_defs::FaultCode::NonFinite
    } else {
        o.fault
    };
    let sat = |(r, u): (can_defs::profile::Range, can_defs::profile::Unit), v: f64| {
        (r, r.saturate(u.from_si(v)))
    };
    let ok =
        s.state.encode(b, f64::from(o.state as u8)) && s.fault.encode(b, f64::from(fault as u8));
    s.floor.write(b, o.flags.floor_active);
    ok && [
        sat(s.i_ff, o.i_ff_a),
        sat(s.i_fb, o.i_fb_a),
        sat(s.v_desired, o.v_des_mps),
    ]
    .into_iter()
    .all(|(r, v)| r.encode(b, v))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ControllerConfig;
    use can_defs::e2e::stamp;
    use can_defs::{
        BrakeCmd, BrakeCtrlStatus, BrakePressure, CtrlState, DriverInput, FaultCode, LeadObject,
        Message, WheelSpeeds,
    };

    const MS: u64 = 1_000_000;

    fn node() -> ControlNode {
        ControlNode::new(
            Controller::new(ControllerConfig::default()),
            NodeConfig::default(),
        )
    }

    fn frames(t_ns: u64, counter: u8, v_kph: f64, dist_m: f64) -> [Frame; 4] {
        let w = stamp(
            WheelSpeeds::new(v_kph, v_kph, v_kph, v_kph).unwrap(),
            counter,
        );
        let l = stamp(
            LeadObject::new(true, dist_m, -v_kph / 3.6).unwrap(),
            counter,
        );
        let p = stamp(BrakePressure::new(0.5).unwrap(), counter);
        let d = stamp(DriverInput::new(true, false, 0.0).unwrap(), counter);
        [
            Frame::of(&w, t_ns),
            Frame::of(&l, t_ns),
            Frame::of(&p, t_ns),
            Frame::of(&d, t_ns),
        ]
    }

    #[test]
    fn frames_become_inputs_and_commands_come_out_protected() {
        let mut n = node();
        for f in frames(0, 0, 30.0, 100.0) {
            // The radar's first report of an object is held back until a
            // second continues it.
            let v = if f.id == LeadObject::ID {
                Verdict::Rejected(RxKind::Implausible)
            } else {
                Verdict::Accepted
            };
            assert_eq!(n.on_frame(&f), v);
        }
        let [_, l, _, _] = frames(4 * MS, 1, 30.0, 100.0 - 30.0 / 3.6 * 0.004);
        assert_eq!(n.on_frame(&l), Verdict::Accepted);
        let out = n.cycle(5 * MS, 0.1, None);
        assert!(out.fresh.lead_object);
        assert!(out.fresh.wheel_speeds && out.fresh.driver_input);
        assert_eq!(out.fresh.wheel_speeds_age_ns, 5 * MS);
        let w = out.inputs.wheel_speeds_mps.unwrap();
        assert!((w[0] - 30.0 / 3.6).abs() < 1e-9);
        assert!((out.inputs.brake_pressure_pa.unwrap() - 0.5e6).abs() < 1e-6);
        assert_eq!(out.outputs.state, CtrlState::Armed);
        let cmd = BrakeCmd::try_from(out.cmd.payload()).unwrap();
        assert!(!cmd.request());
        let st = BrakeCtrlStatus::try_from(out.status.payload()).unwrap();
        assert_eq!(st.state(), CtrlState::Armed as u8);
        // The next cycle's frames carry the next counter.
        let out2 = n.cycle(105 * MS, 0.1, None);
        assert_eq!(BrakeCmd::try_from(out2.cmd.payload()).unwrap().counter(), 1);
    }

    #[test]
    fn the_radar_reading_carries_the_wheel_speed_of_its_own_time() {
        let mut n = node();
        // The radar frame at 10 ms, then the car slows: 20 ms later the
        // wheels read 2 km/h less.
        for f in frames(0, 0, 30.0, 100.0) {
            n.on_frame(&f);
        }
        let w = |kph, c| Frame::of(&stamp(WheelSpeeds::new(kph, kph, kph, kph).unwrap(), c), 0);
        let mut f = w(29.0, 1);
        f.t_ns = 5 * MS;
        n.on_frame(&f);
        let l = stamp(LeadObject::new(true, 99.0, -29.0 / 3.6).unwrap(), 1);
        assert_eq!(n.on_frame(&Frame::of(&l, 10 * MS)), Verdict::Accepted);
        let mut f = w(27.0, 2);
        f.t_ns = 30 * MS;
        n.on_frame(&f);
        let out = n.cycle(35 * MS, 0.1, None);
        let lead = out.inputs.lead.unwrap();
        assert!(
            (lead.wheel_mps.unwrap() - 29.0 / 3.6).abs() < 1e-9,
            "{lead:?}"
        );
        assert!((out.inputs.wheel_speeds_mps.unwrap()[0] - 27.0 / 3.6).abs() < 1e-9);
        // A rejected radar frame does not move the pairing.
        let bad = Frame::of(
            &stamp(LeadObject::new(true, 98.0, -7.0).unwrap(), 7),
            40 * MS,
        );
        assert!(matches!(n.on_frame(&bad), Verdict::Rejected(_)));
        let out = n.cycle(45 * MS, 0.01, None);
        assert!((out.inputs.lead.unwrap().wheel_mps.unwrap() - 29.0 / 3.6).abs() < 1e-9);
    }

    #[test]
    fn wheel_speeds_that_cannot_be_the_car_s_are_rejected_and_not_learned_from() {
        let mut n = node();
        let w = |kph: [f64; 4], c: u8, t_ns: u64| {
            let m = WheelSpeeds::new(kph[0], kph[1], kph[2], kph[3]).unwrap();
            Frame::of(&stamp(m, c), t_ns)
        };
        assert_eq!(n.on_frame(&w([24.8; 4], 0, 0)), Verdict::Accepted);
        // Right checksum and counter, the flood's values: far apart.
        let flood = w([78.5, 43.7, 56.1, 12.2], 1, 10 * MS);
        assert_eq!(n.on_frame(&flood), Verdict::Rejected(RxKind::Implausible));
        // Together, but 20 km/h away 10 ms later.
        let jump = w([44.8; 4], 2, 20 * MS);
        assert_eq!(n.on_frame(&jump), Verdict::Rejected(RxKind::Implausible));
        // A tight turn and a hard stop are the car's.
        assert_eq!(
            n.on_frame(&w([24.0, 19.0, 24.0, 19.0], 3, 30 * MS)),
            Verdict::Accepted
        );
        assert_eq!(n.on_frame(&w([20.9; 4], 4, 40 * MS)), Verdict::Accepted);
        let c = n.counters().wheel_speeds;
        assert_eq!((c.ok, c.implausible, c.rejected()), (3, 2, 2));
        let out = n.cycle(45 * MS, 0.1, None);
        let v = out.inputs.wheel_speeds_mps.unwrap();
        assert!(
            (v[0] - 20.9 / 3.6).abs() < 1e-9,
            "the implausible frames never reach it"
        );
        assert!(out.inputs.rx_rejected && out.outputs.flags.input_rejected);
        // The next cycle had no rejection.
        assert_eq!(n.on_frame(&w([20.8; 4], 5, 50 * MS)), Verdict::Accepted);
        assert!(!n.cycle(145 * MS, 0.1, None).inputs.rx_rejected);
        // After the stream went stale, any speed is taken afresh.
        assert_eq!(n.on_frame(&w([60.0; 4], 6, 900 * MS)), Verdict::Accepted);
    }

    #[test]
    fn of_random_wheel_speeds_that_pass_the_checksum_hardly_any_reach_the_controller() {
        // A flood on WHEEL_SPEEDS: each frame that gets through CRC-8 (1 in
        // 256) carries four random speeds; the car does 24.8 km/h.
        let mut uniform = crate::testing::uniform(0x9e37_79b9_7f4a_7c15);
        let (mut accepted, n_frames) = (0, 10_000u64);
        for k in 0..n_frames {
            let mut n = node();
            let t = |ms: u64| ms * MS;
            let good = WheelSpeeds::new(24.8, 24.8, 24.8, 24.8).unwrap();
            n.on_frame(&Frame::of(&stamp(good, 0), t(0)));
            let kph: Vec<f64> = (0..4)
                .map(|_| (uniform() * 8190.0).round() / 100.0)
                .collect();
            let m = WheelSpeeds::new(kph[0], kph[1], kph[2], kph[3]).unwrap();
            let v = n.on_frame(&Frame::of(&stamp(m, 1), t(10 + k % 10)));
            if v == Verdict::Accepted {
                accepted += 1;
                // The few that pass are within the rate of the car's speed.
                let mean = kph.iter().sum::<f64>() / 4.0;
                assert!((mean - 24.8).abs() < 2.5, "{kph:?}");
            }
        }
        // With the spread and the rate both checked: 0.13 % here, so about
        // 1 in 200 000 frames of a flood reach the controller.
        assert!(accepted * 200 < n_frames, "{accepted} of {n_frames}");
    }

    #[test]
    fn stale_messages_are_absent_and_the_counter_resyncs() {
        let mut n = node();
        for f in frames(0, 3, 30.0, 100.0) {
            n.on_frame(&f);
        }
        // 30 ms wheel timeout: fresh at 30 ms, stale at 31 ms.
        assert!(n.cycle(30 * MS, 0.1, None).fresh.wheel_speeds);
        let out = n.cycle(31 * MS, 0.1, None);
        assert!(!out.fresh.wheel_speeds && out.inputs.wheel_speeds_mps.is_none());
        assert!(out.fresh.driver_input, "driver input has 300 ms");
        // After the gap, a frame with any counter is taken.
        let w = stamp(WheelSpeeds::new(1.0, 1.0, 1.0, 1.0).unwrap(), 11);
        assert_eq!(n.on_frame(&Frame::of(&w, 40 * MS)), Verdict::Accepted);
    }

    #[test]
    fn bad_frames_are_counted_per_message_and_change_nothing() {
        let mut n = node();
        let [w, l, _, _] = frames(0, 0, 30.0, 100.0);
        n.on_frame(&w);
        let mut bad = w;
        bad.data[3] ^= 0x40;
        assert_eq!(n.on_frame(&bad), Verdict::Rejected(RxKind::BadChecksum));
        assert_eq!(n.on_frame(&w), Verdict::Rejected(RxKind::CounterRepeated));
        let short = Frame::new(WheelSpeeds::ID, &w.data[..5], 0);
        assert_eq!(n.on_frame(&short), Verdict::Rejected(RxKind::WrongLength));
        assert_eq!(n.on_frame(&Frame::new(0x7FF, &[1], 0)), Verdict::Ignored);
        n.on_frame(&l);
        let c = n.counters();
        assert_eq!((c.wheel_speeds.ok, c.wheel_speeds.rejected()), (1, 3));
        assert_eq!(
            (c.lead_object.ok, c.lead_object.implausible, c.ignored),
            (0, 1, 1)
        );
        let out = n.cycle(MS, 0.1, None);
        assert!((out.inputs.wheel_speeds_mps.unwrap()[0] - 30.0 / 3.6).abs() < 1e-9);
    }

    #[test]
    fn braking_fault_is_visible_in_the_status_frame() {
        let mut n = node();
        let mut t = 0;
        for k in 0..3u8 {
            for f in frames(t, k, 30.0, 43.0) {
                n.on_frame(&f);
            }
            n.cycle(t + MS, 0.1, None);
            t += 100 * MS;
        }
        assert_eq!(n.controller().state(), CtrlState::Braking);
        // Nothing more arrives: the wheel speeds go stale.
        let out = n.cycle(t, 0.1, None);
        let st = BrakeCtrlStatus::try_from(out.status.payload()).unwrap();
        assert_eq!(st.state(), CtrlState::Fault as u8);
        assert_eq!(st.fault_code(), FaultCode::WheelSpeedStale as u8);
        assert!(BrakeCmd::try_from(out.cmd.payload()).unwrap().request());
    }

    fn lead(valid: bool, dist_m: f64, v_rel_mps: f64, c: u8, t_ns: u64) -> Frame {
        Frame::of(
            &stamp(LeadObject::new(valid, dist_m, v_rel_mps).unwrap(), c),
            t_ns,
        )
    }

    #[test]
    fn a_new_object_is_believed_at_its_second_report_and_a_ghost_never() {
        let mut n = node();
        let none = lead(false, 0.0, 0.0, 0, 0);
        assert_eq!(n.on_frame(&none), Verdict::Accepted);
        // One report of an object 30 m ahead, then none again: a ghost.
        let ghost = lead(true, 30.0, -8.0, 1, 50 * MS);
        assert_eq!(n.on_frame(&ghost), Verdict::Rejected(RxKind::Implausible));
        assert_eq!(
            n.on_frame(&lead(false, 0.0, 0.0, 2, 100 * MS)),
            Verdict::Accepted
        );
        let out = n.cycle(105 * MS, 0.1, None);
        assert!(
            !out.inputs.lead.unwrap().valid,
            "the ghost never reached it"
        );
        // A real object: two reports that agree.
        assert_eq!(
            n.on_frame(&lead(true, 60.0, -8.0, 3, 150 * MS)),
            Verdict::Rejected(RxKind::Implausible)
        );
        assert_eq!(
            n.on_frame(&lead(true, 59.6, -8.0, 4, 200 * MS)),
            Verdict::Accepted
        );
        let l = n.cycle(205 * MS, 0.1, None).inputs.lead.unwrap();
        assert!(l.valid && (l.dist_m - 59.6).abs() < 1e-9);
    }

    #[test]
    fn a_cut_in_is_believed_at_its_second_report() {
        let mut n = node();
        let mut c = 0u8;
        let mut send = |n: &mut ControlNode, d: f64, t_ms: u64| {
            c = (c + 1) % 15;
            n.on_frame(&lead(true, d, -5.0, c, t_ms * MS))
        };
        send(&mut n, 80.0, 0);
        assert_eq!(send(&mut n, 79.75, 50), Verdict::Accepted);
        // A car cuts in 20 m ahead: the first report is held back...
        assert_eq!(
            send(&mut n, 20.0, 100),
            Verdict::Rejected(RxKind::Implausible)
        );
        assert!((n.cycle(105 * MS, 0.1, None).inputs.lead.unwrap().dist_m - 79.75).abs() < 1e-9);
        // ...the second, continuing it, is believed.
        assert_eq!(send(&mut n, 19.75, 150), Verdict::Accepted);
        assert!((n.cycle(155 * MS, 0.1, None).inputs.lead.unwrap().dist_m - 19.75).abs() < 1e-9);
        // Braking hard behind a lead braking hard continues the track.
        assert_eq!(send(&mut n, 19.5, 200), Verdict::Accepted);
    }

    #[test]
    fn a_report_without_an_object_does_not_end_the_track() {
        // A radar that drops the object for one frame: the next report
        // continues the track and is believed at once.
        let mut n = node();
        n.on_frame(&lead(true, 40.0, -5.0, 0, 0));
        assert_eq!(
            n.on_frame(&lead(true, 39.75, -5.0, 1, 50 * MS)),
            Verdict::Accepted
        );
        assert_eq!(
            n.on_frame(&lead(false, 0.0, 0.0, 2, 100 * MS)),
            Verdict::Accepted
        );
        assert_eq!(
            n.on_frame(&lead(true, 39.25, -5.0, 3, 150 * MS)),
            Verdict::Accepted
        );
        // Beyond the message's timeout (250 ms), the track is over.
        assert_eq!(
            n.on_frame(&lead(false, 0.0, 0.0, 4, 200 * MS)),
            Verdict::Accepted
        );
        assert_eq!(
            n.on_frame(&lead(true, 37.5, -5.0, 5, 500 * MS)),
            Verdict::Rejected(RxKind::Implausible)
        );
    }

    #[test]
    fn a_lead_that_would_be_reversing_fast_is_rejected() {
        let mut n = node();
        let w = stamp(WheelSpeeds::new(36.0, 36.0, 36.0, 36.0).unwrap(), 0);
        n.on_frame(&Frame::of(&w, 0));
        n.on_frame(&lead(true, 50.0, -10.0, 0, MS));
        assert_eq!(
            n.on_frame(&lead(true, 49.5, -10.0, 1, 51 * MS)),
            Verdict::Accepted
        );
        // 10 m/s own speed, closing at 18 m/s: the lead reversing at 8 m/s.
        let back = lead(true, 49.0, -18.0, 2, 101 * MS);
        assert_eq!(n.on_frame(&back), Verdict::Rejected(RxKind::Implausible));
    }

    #[test]
    fn of_random_lead_reports_that_pass_the_checksum_hardly_any_reach_the_controller() {
        // A flood on LEAD_OBJECT: each frame that gets through CRC-8 carries
        // a random object; a stopped car is 40 m ahead of one doing 10 m/s.
        let mut uniform = crate::testing::uniform(0x2545_f491_4f6c_dd1d);
        let (mut reached, n_frames) = (0u32, 10_000u32);
        for _ in 0..n_frames {
            let mut n = node();
            let w = stamp(WheelSpeeds::new(36.0, 36.0, 36.0, 36.0).unwrap(), 0);
            n.on_frame(&Frame::of(&w, 0));
            n.on_frame(&lead(true, 40.5, -10.0, 0, 0));
            n.on_frame(&lead(true, 40.0, -10.0, 1, 50 * MS));
            let d = (uniform() * 25_000.0).round() / 100.0;
            let v = (uniform() * 20_000.0 - 10_000.0).round() / 100.0;
            let valid = uniform() < 0.5;
            let random = lead(valid, d, v, 2, 75 * MS);
            if n.on_frame(&random) == Verdict::Accepted {
                let l = n.cycle(80 * MS, 0.1, None).inputs.lead.unwrap();
                if l.valid {
                    reached += 1;
                    // The few that pass are where the car is.
                    assert!((l.dist_m - 39.75).abs() < 1.5, "{l:?}");
                }
            }
        }
        assert!(
            reached < n_frames / 200,
            "{reached} of {n_frames} random objects reached the controller"
        );
    }
}
