//! The vehicle's side of the bus: the plant integrated at a fixed step, its
//! sensors sent at their DBC periods with counters and checksums, and the
//! brake unit that applies each valid BRAKE_CMD, in a straight line over
//! its `RAMP_TIME` from the current it applies when the frame arrives (at
//! once for 0).
//!
//! Like a real brake unit, a command with a bad checksum or a stale counter
//! is ignored and counted, and when commands stop arriving the last one is
//! held for `cmd_hold_ms`, then released. Sender-side faults of the scenario
//! (stuck counter, NaN, sensor dropout, a failing actuator) happen here;
//! wire faults happen in [`crate::wire`]. Pure: time is the caller's.
//!
//! On a vehicle profile other than felbrake's own message set the car
//! speaks that profile ([`crate::profiled`]): the same plant, sensors and
//! brake unit, the profile's messages on its buses, and the radar's track
//! slots from the scenario's `[radar]` scene.

use std::sync::Arc;

use can_defs::e2e::{Receiver, RxStats, Sender, stamp};
use can_defs::profile::{MAX_TRACKS, Vehicle as Profile};
use can_defs::{BrakeCmd, BrakePressure, DriverInput, Frame, LeadObject, Message, WheelSpeeds};

use crate::actuator::Actuator;
use crate::profiled::{Command, ProfiledCar, Reports};
use crate::rng::Rng;
use crate::scenario::{FaultKind, FaultSpec, Scenario};
use crate::sensors::Sensors;
use crate::vehicle::{Forces, Vehicle};

/// The ground truth of one plant step.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Truth {
    /// Time, s.
    pub t_s: f64,
    /// Position of our front bumper, m.
    pub x_m: f64,
    /// Speed, m/s.
    pub v_mps: f64,
    /// Acceleration, m/s^2.
    pub a_mps2: f64,
    /// Brake pressure, Pa.
    pub p_brake_pa: f64,
    /// Brake force, N.
    pub f_brake_n: f64,
    /// Solenoid current applied by the brake unit, A.
    pub i_applied_a: f64,
    /// Gap to the lead vehicle's rear, m (infinite when there is none).
    pub gap_m: f64,
    /// Lead vehicle's speed, m/s.
    pub v_lead_mps: f64,
}

/// Counts of the brake unit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BrakeUnitStats {
    /// BRAKE_CMD receive outcomes.
    pub rx: RxStats,
    /// Times the last command expired and the brake was released.
    pub timeouts: u64,
}

/// Sender-side faults and the ordinary sender of one message.
#[derive(Debug, Clone)]
struct Tx<M> {
    sender: Sender<M>,
    next_ns: u64,
    period_ns: u64,
    last_counter: u8,
}

impl<M: Message> Tx<M> {
    fn new(offset_ns: u64) -> Self {
        Self {
            sender: Sender::new(),
            next_ns: offset_ns,
            period_ns: u64::from(M::PERIOD_MS) * 1_000_000,
            last_counter: 0,
        }
    }

    fn due(&mut self, now_ns: u64) -> bool {
        if now_ns >= self.next_ns {
            self.next_ns += self.period_ns;
            true
        } else {
            false
        }
    }

    /// The frame of `msg` as the sender puts it out at `now_ns`, with the
    /// scenario's sender faults (NaN, stuck counter) applied.
    fn finish(
        &mut self,
        msg: M,
        faults: &[FaultSpec],
        t_s: f64,
        now_ns: u64,
        rng: &mut Rng,
    ) -> Frame {
        let msg = if fault_active(faults, FaultKind::Nan, t_s, M::ID) {
            not_available(msg)
        } else {
            msg
        };
        let p_random = faults
            .iter()
            .filter(|f| f.kind == FaultKind::RandomValues && f.active(t_s) && f.hits(M::ID))
            .map(|f| f.probability)
            .fold(0.0, f64::max);
        let msg = if p_random > 0.0 && rng.chance(p_random) {
            random_values(msg, rng)
        } else {
            msg
        };
        let stuck = fault_active(faults, FaultKind::StuckCounter, t_s, M::ID);
        Frame::of(&self.protect(msg, stuck), now_ns)
    }

    /// Protects `msg`, with the counter stuck if asked.
    fn protect(&mut self, msg: M, stuck: bool) -> M {
        if stuck {
            stamp(msg, self.last_counter)
        } else {
            let m = self.sender.protect(msg);
            self.last_counter = m.counter();
            m
        }
    }
}

/// Writes a random value within its DBC range into every signal but the
/// checksum and counter (which protection writes).
fn random_values<M: Message>(msg: M, rng: &mut Rng) -> M {
    let mut bytes = msg.into_bytes();
    for s in M::SIGNALS
        .iter()
        .filter(|s| s.name != "CHECKSUM" && s.name != "COUNTER")
    {
        let v = s.min + rng.uniform() * (s.max - s.min);
        // In range by construction; a value the grid rounds past the
        // maximum is left as it was.
        let _ = s.encode(&mut bytes, v);
    }
    M::from_bytes_unchecked(bytes)
}

/// Writes raw all-ones into every unsigned signal: "not available".
fn not_available<M: Message>(msg: M) -> M {
    let mut bytes = msg.into_bytes();
    for s in M::SIGNALS.iter().filter(|s| !s.signed && s.len > 1) {
        s.encode_raw(&mut bytes, u64::MAX);
    }
    M::from_bytes_unchecked(bytes)
}

/// The car, its sensors and its brake unit on the bus.
#[derive(Debug, Clone)]
pub struct VehicleEcu {
    sc: Scenario,
    vehicle: Vehicle,
    actuator: Actuator,
    sensors: Sensors,
    /// Draws of the sender faults (random values), a stream of its own so
    /// that a fault does not change the sensors' noise.
    fault_rng: Rng,
    step_ns: u64,
    t_ns: u64,
    wheel: Tx<WheelSpeeds>,
    pressure: Tx<BrakePressure>,
    lead_tx: Tx<LeadObject>,
    driver: Tx<DriverInput>,
    rx_cmd: Receiver<BrakeCmd>,
    /// The car on another vehicle profile's buses (None: felbrake's own).
    profiled: Option<Box<ProfiledCar>>,
    cmd: Option<(Command, u64)>,
    /// The current applied when the newest command arrived, where its ramp
    /// starts, A.
    ramp_from_a: f64,
    cmd_expired: bool,
    timeouts: u64,
    lead_x_m: f64,
    lead_v_mps: f64,
    truth: Truth,
    forces: Forces,
}

impl VehicleEcu {
    /// The car at the start of the scenario, on the buses of `profile`.
    pub fn on(sc: &Scenario, profile: &Arc<Profile>) -> Self {
        let mut ecu = Self::new(sc);
        if !Arc::ptr_eq(profile, &Profile::felbrake()) {
            ecu.profiled = Some(Box::new(ProfiledCar::new(
                Arc::clone(profile),
                sc.ecu.max_delta_counter,
            )));
        }
        ecu
    }

    /// The car at the start of the scenario, on felbrake's own messages.
    pub fn new(sc: &Scenario) -> Self {
        let step_s = f64::from(sc.ecu.step_us) * 1e-6;
        let vehicle = Vehicle::new(sc.vehicle, sc.road, sc.drive);
        let mut ecu = Self {
            vehicle,
            actuator: Actuator::new(sc.actuator, step_s),
            sensors: Sensors::new(sc.sensors, Rng::new(sc.seed, 1)),
            fault_rng: Rng::new(sc.seed, 3),
            step_ns: u64::from(sc.ecu.step_us) * 1000,
            t_ns: 0,
            // Offsets spread the messages over the 10 ms grid.
            wheel: Tx::new(1_000_000),
            pressure: Tx::new(3_000_000),
            lead_tx: Tx::new(5_000_000),
            driver: Tx::new(7_000_000),
            rx_cmd: Receiver::new(sc.ecu.max_delta_counter),
            profiled: None,
            cmd: None,
            ramp_from_a: 0.0,
            cmd_expired: false,
            timeouts: 0,
            lead_x_m: sc.lead.distance_m,
            lead_v_mps: sc.lead.v_kph / 3.6,
            truth: Truth::default(),
            forces: Forces::default(),
            sc: sc.clone(),
        };
        ecu.truth = ecu.make_truth(0.0);
        ecu
    }

    /// Time, ns.
    pub fn t_ns(&self) -> u64 {
        self.t_ns
    }
    /// Integration step, ns.
    pub fn step_ns(&self) -> u64 {
        self.step_ns
    }
    /// The ground truth after the last step.
    pub fn truth(&self) -> Truth {
        self.truth
    }
    /// The forces of the last step.
    pub fn forces(&self) -> Forces {
        self.forces
    }
    /// The car.
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }
    /// The brake unit's counts.
    pub fn brake_unit_stats(&self) -> BrakeUnitStats {
        BrakeUnitStats {
            rx: match &self.profiled {
                Some(p) => *p.rx_stats(),
                None => *self.rx_cmd.stats(),
            },
            timeouts: self.timeouts,
        }
    }

    /// A frame from the bus; only BRAKE_CMD concerns the car.
    pub fn on_frame(&mut self, f: &Frame) {
        let cmd = match self.profiled.as_mut() {
            Some(p) => p.on_frame(f),
            None if f.id == BrakeCmd::ID => {
                self.rx_cmd.receive(f.payload()).ok().map(|acc| Command {
                    request: acc.message.request(),
                    current_a: acc.message.solenoid_current_a(),
                    ramp_ms: u32::from(acc.message.ramp_ms()),
                })
            }
            None => None,
        };
        if let Some(c) = cmd {
            self.ramp_from_a = self.truth.i_applied_a;
            self.cmd = Some((c, f.t_ns));
            self.cmd_expired = false;
        }
    }

    /// The current the brake unit applies now: the newest command's,
    /// reached in a straight line over its `RAMP_TIME` from the current
    /// applied when it arrived (at once for 0), none without a request.
    fn applied_current_a(&mut self) -> f64 {
        let hold_ns = (self.sc.ecu.cmd_hold_ms * 1e6) as u64;
        match self.cmd {
            Some((c, t)) if self.t_ns.saturating_sub(t) <= hold_ns && c.request => {
                let ramp_ns = u64::from(c.ramp_ms) * 1_000_000;
                let since_ns = self.t_ns.saturating_sub(t);
                let target = c.current_a;
                if since_ns >= ramp_ns {
                    target
                } else {
                    let u = since_ns as f64 / ramp_ns as f64;
                    self.ramp_from_a + u * (target - self.ramp_from_a)
                }
            }
            Some((_, t)) if self.t_ns.saturating_sub(t) <= hold_ns => 0.0,
            Some(_) => {
                if !self.cmd_expired {
                    self.cmd_expired = true;
                    self.timeouts += 1;
                    // Next command after a gap starts a new counter sequence.
                    self.rx_cmd.resync();
                    if let Some(p) = self.profiled.as_mut() {
                        p.resync();
                    }
                }
                0.0
            }
            None => 0.0,
        }
    }

    fn make_truth(&self, i_a: f64) -> Truth {
        let m = self.vehicle.motion();
        Truth {
            t_s: self.t_ns as f64 * 1e-9,
            x_m: m.x_m,
            v_mps: m.v_mps,
            a_mps2: m.a_mps2,
            p_brake_pa: self.actuator.pressure_pa(),
            f_brake_n: self.forces.brake_n,
            i_applied_a: i_a,
            gap_m: if self.sc.lead.present {
                self.lead_x_m - m.x_m
            } else {
                f64::INFINITY
            },
            v_lead_mps: self.lead_v_mps,
        }
    }

    /// One plant step; frames that fall due are handed to `send`.
    pub fn step(&mut self, mut send: impl FnMut(Frame)) {
        let dt = self.step_ns as f64 * 1e-9;
        let t = self.t_ns as f64 * 1e-9;
        let efficiency = self
            .sc
            .faults
            .iter()
            .filter(|f| f.kind == FaultKind::ActuatorFailure && f.active(t))
            .map(|f| f.efficiency)
            .fold(1.0, f64::min);
        self.actuator.set_efficiency(efficiency);
        let i = self.applied_current_a();
        let p = self.actuator.step(i, dt);
        self.forces = self.vehicle.step(p, dt);
        // The lead vehicle, braking to a stop if it was moving.
        if self.lead_v_mps > 0.0 && t >= self.sc.lead.brake_at_s {
            self.lead_v_mps = (self.lead_v_mps - self.sc.lead.decel_mps2 * dt).max(0.0);
        }
        self.lead_x_m += self.lead_v_mps * dt;
        self.t_ns += self.step_ns;
        self.truth = self.make_truth(i);
        self.send_due(&mut send);
    }

    fn send_due(&mut self, send: &mut impl FnMut(Frame)) {
        if self.profiled.is_some() {
            self.send_profiled(send);
            return;
        }
        let now = self.t_ns;
        let truth = self.truth;
        let faults = &self.sc.faults;
        let t_s = truth.t_s;
        let dropout = |id| fault_active(faults, FaultKind::SensorDropout, t_s, id);
        if self.wheel.due(now) && !dropout(WheelSpeeds::ID) {
            let w = self.sensors.wheel_speeds_kph(truth.v_mps);
            if let Ok(m) = WheelSpeeds::new(w[0], w[1], w[2], w[3]) {
                send(self.wheel.finish(m, faults, t_s, now, &mut self.fault_rng));
            }
        }
        if self.pressure.due(now) && !dropout(BrakePressure::ID) {
            let p = self.sensors.pressure_mpa(truth.p_brake_pa);
            if let Ok(m) = BrakePressure::new(p) {
                send(
                    self.pressure
                        .finish(m, faults, t_s, now, &mut self.fault_rng),
                );
            }
        }
        if self.lead_tx.due(now) {
            let lead = self
                .sc
                .lead
                .present
                .then_some((truth.gap_m, truth.v_lead_mps - truth.v_mps));
            let mut r = self.sensors.radar(lead);
            r.valid &= !dropout(LeadObject::ID);
            let jump: f64 = faults
                .iter()
                .filter(|f| f.kind == FaultKind::RadarJump && f.active(t_s))
                .map(|f| f.offset_m)
                .sum();
            if r.valid && jump != 0.0 {
                r.dist_m = (r.dist_m + jump).clamp(0.0, 250.0);
            }
            if let Ok(m) = LeadObject::new(r.valid, r.dist_m, r.v_rel_mps) {
                send(
                    self.lead_tx
                        .finish(m, faults, t_s, now, &mut self.fault_rng),
                );
            }
        }
        if self.driver.due(now) && !dropout(DriverInput::ID) {
            let d = self.sc.driver_at(t_s);
            if let Ok(m) = DriverInput::new(d.arm, d.brake_pedal, d.accel_pct) {
                send(self.driver.finish(m, faults, t_s, now, &mut self.fault_rng));
            }
        }
    }
}

impl VehicleEcu {
    /// The sensors' reports on a vehicle profile's buses: sampled each
    /// step, sent as each message falls due.
    fn send_profiled(&mut self, send: &mut impl FnMut(Frame)) {
        let now = self.t_ns;
        let truth = self.truth;
        let t_s = truth.t_s;
        let wheels_kph = self.sensors.wheel_speeds_kph(truth.v_mps);
        let pressure_pa = self.sensors.pressure_mpa(truth.p_brake_pa) * 1e6;
        let lead = self
            .sc
            .lead
            .present
            .then_some((truth.gap_m, truth.v_lead_mps - truth.v_mps));
        let r = self.sensors.radar(lead);
        let tracks: [_; MAX_TRACKS] = self.sc.radar.tracks(
            t_s,
            r.valid.then_some((r.dist_m, r.v_rel_mps)),
            truth.x_m,
            truth.v_mps,
        );
        let reports = Reports {
            wheels_kph,
            lead: (r.valid, r.dist_m, r.v_rel_mps),
            tracks: &tracks,
            pressure_pa,
            driver: self.sc.driver_at(t_s),
        };
        let faults = &self.sc.faults;
        let dropped = |id| fault_active(faults, FaultKind::SensorDropout, t_s, id);
        if let Some(p) = self.profiled.as_mut() {
            p.send_due(now, &reports, dropped, send);
        }
    }
}

/// A fault of `kind` hits message `id` at `t_s`.
fn fault_active(faults: &[FaultSpec], kind: FaultKind, t_s: f64, id: u32) -> bool {
    faults
        .iter()
        .any(|f| f.kind == kind && f.active(t_s) && f.hits(id))
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_defs::e2e::RxKind;

    fn scenario(extra: &str) -> Scenario {
        Scenario::from_toml(&format!("name = \"t\"\nseed = 3\n{extra}")).unwrap()
    }

    fn run_ms(ecu: &mut VehicleEcu, ms: u64) -> Vec<Frame> {
        let mut out = Vec::new();
        for _ in 0..ms {
            ecu.step(|f| out.push(f));
        }
        out
    }

    #[test]
    fn sends_every_message_at_its_period_with_valid_e2e() {
        let mut ecu = VehicleEcu::new(&scenario(""));
        let frames = run_ms(&mut ecu, 1000);
        let count = |id| frames.iter().filter(|f| f.id == id).count();
        assert_eq!(count(WheelSpeeds::ID), 100);
        assert_eq!(count(BrakePressure::ID), 100);
        assert_eq!(count(LeadObject::ID), 20);
        assert_eq!(count(DriverInput::ID), 10);
        let mut rx = Receiver::<WheelSpeeds>::new(1);
        for f in frames.iter().filter(|f| f.id == WheelSpeeds::ID) {
            rx.receive(f.payload()).unwrap();
        }
    }

    #[test]
    fn brake_unit_applies_valid_commands_ignores_bad_ones_and_releases_after_hold() {
        let mut ecu = VehicleEcu::new(&scenario("[drive]\nmode = \"cut\"\n"));
        let mut tx = Sender::<BrakeCmd>::new();
        let cmd = Frame::of(&tx.protect(BrakeCmd::new(true, 1.5, 0).unwrap()), 0);
        ecu.on_frame(&cmd);
        run_ms(&mut ecu, 300);
        assert!((ecu.truth().i_applied_a - 1.5).abs() < 1e-9);
        assert!(ecu.truth().p_brake_pa > 1e6);
        // Repeated and corrupted commands change nothing.
        ecu.on_frame(&cmd);
        let mut bad = Frame::of(&tx.protect(BrakeCmd::new(true, 0.0, 0).unwrap()), 0);
        bad.data[2] ^= 1;
        ecu.on_frame(&bad);
        let s = ecu.brake_unit_stats();
        assert_eq!(
            (s.rx.ok, s.rx.counter_repeated, s.rx.bad_checksum),
            (1, 1, 1)
        );
        // 500 ms after the last valid command: released.
        run_ms(&mut ecu, 199);
        assert!(ecu.truth().i_applied_a > 1.0);
        run_ms(&mut ecu, 3);
        assert_eq!(ecu.truth().i_applied_a, 0.0);
        assert_eq!(ecu.brake_unit_stats().timeouts, 1);
    }

    #[test]
    fn brake_unit_ramps_over_ramp_time_from_what_it_applies() {
        let mut ecu = VehicleEcu::new(&scenario("[drive]\nmode = \"cut\"\n"));
        let mut tx = Sender::<BrakeCmd>::new();
        let mut send = |ecu: &mut VehicleEcu, i: f64, request: bool, ramp_ms: u8| {
            let c = tx.protect(BrakeCmd::new(request, i, ramp_ms).unwrap());
            ecu.on_frame(&Frame::of(&c, ecu.t_ns()));
        };
        // 0 ms: at once.
        send(&mut ecu, 1.0, true, 0);
        run_ms(&mut ecu, 1);
        assert!((ecu.truth().i_applied_a - 1.0).abs() < 1e-12);
        run_ms(&mut ecu, 99);
        // 100 ms to 2 A: halfway after 50, there after 100, then held.
        send(&mut ecu, 2.0, true, 100);
        run_ms(&mut ecu, 50);
        assert!(
            (ecu.truth().i_applied_a - 1.5).abs() < 0.011,
            "{}",
            ecu.truth().i_applied_a
        );
        // (A step applies the current of its start: 100 ms is the 101st.)
        run_ms(&mut ecu, 51);
        assert!((ecu.truth().i_applied_a - 2.0).abs() < 1e-12);
        // A new command halfway through a ramp starts from where it is.
        send(&mut ecu, 0.0, true, 100);
        run_ms(&mut ecu, 50);
        let mid = ecu.truth().i_applied_a;
        send(&mut ecu, 2.0, true, 100);
        run_ms(&mut ecu, 1);
        assert!((ecu.truth().i_applied_a - mid).abs() < 0.03, "{mid}");
        // No request: released at once, whatever the ramp.
        send(&mut ecu, 2.0, false, 100);
        run_ms(&mut ecu, 1);
        assert_eq!(ecu.truth().i_applied_a, 0.0);
    }

    #[test]
    fn sender_faults_stuck_counter_nan_dropout() {
        let mut ecu = VehicleEcu::new(&scenario(
            "[[faults]]\nkind = \"stuck_counter\"\nmessage = \"WHEEL_SPEEDS\"\nfrom_s = 0.05\n\
             [[faults]]\nkind = \"nan\"\nmessage = \"LEAD_OBJECT\"\n\
             [[faults]]\nkind = \"sensor_dropout\"\nmessage = \"BRAKE_PRESSURE\"\n",
        ));
        let frames = run_ms(&mut ecu, 200);
        let mut rx = Receiver::<WheelSpeeds>::new(2);
        let verdicts: Vec<_> = frames
            .iter()
            .filter(|f| f.id == WheelSpeeds::ID)
            .map(|f| rx.receive(f.payload()).map(|_| ()).map_err(|e| e.kind()))
            .collect();
        assert!(verdicts[..5].iter().all(|v| v.is_ok()));
        assert!(
            verdicts[6..]
                .iter()
                .all(|v| *v == Err(RxKind::CounterRepeated))
        );
        let lead: Vec<_> = frames.iter().filter(|f| f.id == LeadObject::ID).collect();
        assert!(!lead.is_empty());
        for f in lead {
            assert!(matches!(
                LeadObject::decode(f.payload()),
                Err(can_defs::Error::OutOfRange {
                    signal: "LEAD_DISTANCE",
                    ..
                })
            ));
        }
        assert!(!frames.iter().any(|f| f.id == BrakePressure::ID));
    }
}
