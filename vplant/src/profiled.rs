//! The car's side of a vehicle profile's buses: every message the profile
//! says felbrake reads, sent at its period on its bus with its own
//! protection (Toyota's checksum, E2E, a counter), and the brake command
//! decoded as the profile lays it out. The same tables the controller
//! decodes with build the frames, so a car defined only by its DBC files
//! and a profile is simulated exactly as felbrake will read it.
//!
//! felbrake's own message set keeps its typed path ([`crate::ecu`]); this
//! one serves every other profile. Pure: the caller clocks it.

use std::sync::Arc;

use can_defs::Frame;
use can_defs::e2e::{RxError, RxStats};
use can_defs::integrity::CounterState;
use can_defs::profile::{Flag, MAX_TRACKS, Role, Sig, Vehicle, WheelSignals};

use crate::radar_scene::TrackNow;
use crate::scenario::DriverEvent;

/// What the car's sensors report this step.
#[derive(Debug, Clone, Copy)]
pub struct Reports<'a> {
    /// The four wheel speeds, km/h.
    pub wheels_kph: [f64; 4],
    /// The lead object: valid, distance (m), relative speed (m/s).
    pub lead: (bool, f64, f64),
    /// Every track slot's report.
    pub tracks: &'a [Option<TrackNow>; MAX_TRACKS],
    /// Brake pressure, Pa.
    pub pressure_pa: f64,
    /// The driver's controls.
    pub driver: DriverEvent,
}

/// The brake command as the brake unit reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Braking requested.
    pub request: bool,
    /// Solenoid current, A.
    pub current_a: f64,
    /// Ramp time, ms.
    pub ramp_ms: u32,
}

#[derive(Debug, Clone, Copy)]
struct Sending {
    next_ns: u64,
    period_ns: u64,
    counter: u16,
}

/// The car on a profile's buses.
#[derive(Debug, Clone)]
pub struct ProfiledCar {
    vehicle: Arc<Vehicle>,
    tx: Vec<Sending>,
    /// The object each track slot last reported, for its NEW_TRACK flag.
    slot_object: [Option<u16>; MAX_TRACKS],
    rx_cmd: Option<CounterState>,
    rx_stats: RxStats,
}

fn write_sig(s: &Sig, bytes: &mut [u8; 8], si: f64) {
    s.layout.encode(bytes, s.unit.from_si(si));
}

fn write_flag(f: Option<&Flag>, bytes: &mut [u8; 8], v: bool) {
    if let Some(f) = f {
        f.write(bytes, v);
    }
}

impl ProfiledCar {
    /// Nothing sent yet; the messages spread over the first milliseconds
    /// (a millisecond apart, as real ECUs start at different times).
    pub fn new(vehicle: Arc<Vehicle>, max_delta_counter: u8) -> Self {
        let tx = vehicle
            .inputs
            .iter()
            .enumerate()
            .map(|(k, i)| {
                let period_ns = u64::from(i.period_ms.max(1)) * 1_000_000;
                Sending {
                    next_ns: (1 + k as u64) * 1_000_000 % period_ns,
                    period_ns,
                    counter: 0,
                }
            })
            .collect();
        let rx_cmd = vehicle
            .output
            .cmd
            .protection
            .counter
            .map(|c| CounterState::new(max_delta_counter, c.modulus));
        Self {
            vehicle,
            tx,
            slot_object: [None; MAX_TRACKS],
            rx_cmd,
            rx_stats: RxStats::default(),
        }
    }

    /// The messages due at `now_ns`, each to `send`; `dropped(id)` leaves a
    /// message out (a sensor's dropout).
    pub fn send_due(
        &mut self,
        now_ns: u64,
        r: &Reports<'_>,
        dropped: impl Fn(u32) -> bool,
        mut send: impl FnMut(Frame),
    ) {
        for k in 0..self.vehicle.inputs.len() {
            let tx = &mut self.tx[k];
            if now_ns < tx.next_ns {
                continue;
            }
            tx.next_ns += tx.period_ns;
            let i = &self.vehicle.inputs[k];
            if dropped(i.id) {
                continue;
            }
            let mut bytes = [0u8; 8];
            match &i.role {
                Role::Wheels(WheelSignals::Four(s)) => {
                    for (sig, kph) in s.iter().zip(r.wheels_kph) {
                        write_sig(sig, &mut bytes, kph / 3.6);
                    }
                }
                Role::Wheels(WheelSignals::One(s)) => {
                    let mean = r.wheels_kph.iter().sum::<f64>() / 4.0;
                    write_sig(s, &mut bytes, mean / 3.6);
                }
                Role::Object {
                    valid,
                    distance,
                    rel_speed,
                } => {
                    let (ok, d, v) = r.lead;
                    valid.write(&mut bytes, ok);
                    if ok {
                        write_sig(distance, &mut bytes, d);
                        write_sig(rel_speed, &mut bytes, v);
                    }
                }
                Role::TrackA {
                    slot,
                    distance,
                    lateral,
                    rel_speed,
                    valid,
                    new_track,
                } => {
                    let s = usize::from(*slot);
                    let t = r.tracks.get(s).copied().flatten();
                    valid.write(&mut bytes, t.is_some());
                    if let Some(t) = t {
                        write_sig(distance, &mut bytes, t.dist_m);
                        write_sig(lateral, &mut bytes, t.lat_m);
                        write_sig(rel_speed, &mut bytes, t.v_rel_mps);
                        let fresh = self.slot_object[s] != Some(t.object);
                        write_flag(new_track.as_ref(), &mut bytes, fresh);
                    }
                    self.slot_object[s] = t.map(|t| t.object);
                }
                Role::TrackB { slot, score } => {
                    let t = r.tracks.get(usize::from(*slot)).copied().flatten();
                    if let (Some(sig), Some(t)) = (score, t) {
                        write_sig(sig, &mut bytes, t.score);
                    }
                }
                Role::Pressure(s) => write_sig(s, &mut bytes, r.pressure_pa),
                Role::Driver {
                    arm,
                    brake_pedal,
                    accelerator,
                } => {
                    write_flag(arm.as_ref(), &mut bytes, r.driver.arm);
                    write_flag(brake_pedal.as_ref(), &mut bytes, r.driver.brake_pedal);
                    if let Some(a) = accelerator {
                        write_sig(a, &mut bytes, r.driver.accel_pct);
                    }
                }
            }
            let len = usize::from(i.len).min(8);
            i.protection
                .stamp(i.id, &mut bytes, len, &mut self.tx[k].counter);
            send(Frame::new(i.id, &bytes[..len], now_ns).on_bus(i.bus));
        }
    }

    /// A frame from felbrake: the brake command if it is one and valid
    /// (its bus, identifier, length, checksum and counter), counted.
    pub fn on_frame(&mut self, f: &Frame) -> Option<Command> {
        let (bus, id) = (self.vehicle.output.bus, self.vehicle.output.cmd.id);
        if f.bus != bus || f.id != id {
            return None;
        }
        let checked = self.check(f);
        self.rx_stats.record(checked.as_ref().copied());
        checked.ok()?;
        let s = &self.vehicle.output.cmd_signals;
        let (cur, cur_unit) = s.current;
        let (ramp, ramp_unit) = s.ramp;
        Some(Command {
            request: s.request.read(&f.data),
            current_a: cur_unit.to_si(cur.layout.decode(&f.data)),
            // The profile's unit for a ramp is the millisecond.
            ramp_ms: ramp_unit
                .to_si(ramp.layout.decode(&f.data))
                .round()
                .clamp(0.0, f64::from(u32::MAX)) as u32,
        })
    }

    /// Length, checksum and counter of a brake command: the frames lost
    /// before it.
    fn check(&mut self, f: &Frame) -> Result<u8, RxError> {
        let m = &self.vehicle.output.cmd;
        if f.payload().len() != usize::from(m.len) {
            return Err(can_defs::Error::WrongLength {
                id: m.id,
                expected: usize::from(m.len),
                actual: f.payload().len(),
            }
            .into());
        }
        m.protection.checksum.verify(f.id, f.payload())?;
        match (m.protection.counter, self.rx_cmd.as_mut()) {
            (Some(c), Some(st)) => Ok(st.check(c.read(&f.data))?),
            _ => Ok(0),
        }
    }

    /// The brake unit's receive counts.
    pub fn rx_stats(&self) -> &RxStats {
        &self.rx_stats
    }

    /// The next command after a gap starts a new counter sequence.
    pub fn resync(&mut self) {
        if let Some(c) = self.rx_cmd.as_mut() {
            c.resync();
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use controller::{ControlNode, Controller, Verdict};

    fn toyota() -> Arc<Vehicle> {
        let p =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018/profile.toml");
        Arc::new(Vehicle::load(&p).unwrap())
    }

    #[test]
    fn the_controller_accepts_every_frame_the_toyota_sends_and_the_car_its_command() {
        let v = toyota();
        let mut car = ProfiledCar::new(Arc::clone(&v), 2);
        let mut node = ControlNode::on(
            Controller::new(controller::ControllerConfig::default()),
            controller::NodeConfig::default(),
            Arc::clone(&v),
        );
        let mut tracks = [None; MAX_TRACKS];
        tracks[5] = Some(TrackNow {
            object: 0,
            dist_m: 30.0,
            lat_m: 0.2,
            v_rel_mps: -8.0,
            score: 90.0,
        });
        let r = Reports {
            wheels_kph: [29.0, 29.1, 28.9, 29.0],
            lead: (false, 0.0, 0.0),
            tracks: &tracks,
            pressure_pa: 0.0,
            driver: DriverEvent {
                at_s: 0.0,
                arm: true,
                brake_pedal: false,
                accel_pct: 0.0,
            },
        };
        let mut frames = Vec::new();
        for ms in 0..=300u64 {
            car.send_due(ms * 1_000_000, &r, |_| false, |f| frames.push(f));
        }
        // 16 slots of two messages at 20 Hz, wheel speeds at 83 Hz, the
        // driver's two messages at 33 Hz.
        assert!(frames.len() > 6 * 32 + 25 + 2 * 9, "{}", frames.len());
        let mut accepted = 0;
        for f in &frames {
            let verdict = node.on_frame(f);
            assert_eq!(verdict, Verdict::Accepted, "{f:?}");
            accepted += 1;
        }
        let out = node.cycle(300_000_000, 0.1, None);
        let lead = out.inputs.lead.unwrap();
        assert!(lead.valid && (lead.dist_m - 30.0).abs() < 0.02, "{lead:?}");
        assert_eq!(out.radar.unwrap().slot, Some(5));
        assert!((out.inputs.wheel_speeds_mps.unwrap()[0] - 29.0 / 3.6).abs() < 0.01);
        let cmd = car
            .on_frame(&out.cmd)
            .expect("the car takes felbrake's command");
        assert_eq!(cmd.request, out.outputs.request);
        assert!((cmd.current_a - out.outputs.i_cmd_a).abs() < 1e-3);
        assert_eq!(cmd.ramp_ms, u32::from(out.outputs.ramp_ms));
        assert!(accepted > 0);
        // A damaged command is refused.
        let mut bad = out.cmd;
        bad.data[3] ^= 1;
        assert!(car.on_frame(&bad).is_none());
    }
}
