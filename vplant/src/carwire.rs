//! The car and the wire both ways, stepped by one routine: the lockstep
//! simulation ([`crate::Lockstep`]) and the daemon's in-process bus
//! ([`crate::SimBus`]) both drive the car through it, so that they see the
//! same drive (`lab/tests/same_drive.rs` holds them to it, byte for byte).

use can_defs::Frame;

use crate::rng::Rng;
use crate::wire::{WIRE_NS, Wire, WireFaults, WireStats};
use crate::{Scenario, Truth, VehicleEcu};

/// The scenario's car, the wire to the controller and the wire back, with
/// the scenario's wire faults on both.
#[derive(Debug)]
pub struct CarOnWire {
    ecu: VehicleEcu,
    to_ctrl: Wire,
    to_car: Wire,
    faults: WireFaults,
    arrived: Vec<Frame>,
}

impl CarOnWire {
    /// The scenario's car at time 0, nothing in flight.
    pub fn new(sc: &Scenario) -> Self {
        Self::on(sc, &can_defs::profile::Vehicle::felbrake())
    }

    /// The scenario's car on the buses of `profile`.
    pub fn on(sc: &Scenario, profile: &std::sync::Arc<can_defs::profile::Vehicle>) -> Self {
        Self {
            ecu: VehicleEcu::on(sc, profile),
            to_ctrl: Wire::with_capacity(256),
            to_car: Wire::with_capacity(16),
            faults: WireFaults::new(&sc.faults, Rng::new(sc.seed, 2)),
            arrived: Vec::with_capacity(16),
        }
    }

    /// One plant step: what has reached the car by now is applied, the car
    /// steps, and what it sends goes onto the wire to the controller.
    pub fn step(&mut self) {
        self.arrived.clear();
        self.to_car.deliver(self.ecu.t_ns(), &mut self.arrived);
        for f in &self.arrived {
            self.ecu.on_frame(f);
        }
        let (faults, to_ctrl) = (&mut self.faults, &mut self.to_ctrl);
        self.ecu.step(|f| {
            if let Some((f, delay)) = faults.apply(f.t_ns as f64 * 1e-9, f) {
                to_ctrl.send(f, f.t_ns + WIRE_NS + delay);
            }
        });
    }

    /// A frame from the controller, sent at `t_ns` of the car's time.
    pub fn send_to_car(&mut self, f: Frame, t_ns: u64) {
        if let Some((f, delay)) = self.faults.apply(t_ns as f64 * 1e-9, f) {
            self.to_car.send(f, t_ns + WIRE_NS + delay);
        }
    }

    /// The frames that have reached the controller by `t_ns`, in arrival
    /// order, into `out`.
    pub fn deliver_to_ctrl(&mut self, t_ns: u64, out: &mut Vec<Frame>) {
        self.to_ctrl.deliver(t_ns, out);
    }

    /// The car's time, ns.
    pub fn t_ns(&self) -> u64 {
        self.ecu.t_ns()
    }

    /// The car's plant step, ns.
    pub fn step_ns(&self) -> u64 {
        self.ecu.step_ns()
    }

    /// The car's ground truth.
    pub fn truth(&self) -> Truth {
        self.ecu.truth()
    }

    /// The car's side of the bus.
    pub fn ecu(&self) -> &VehicleEcu {
        &self.ecu
    }

    /// What the wire did to frames.
    pub fn wire_stats(&self) -> WireStats {
        self.faults.stats()
    }
}
