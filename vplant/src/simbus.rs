//! The in-process bus: the scenario's virtual vehicle on the control loop's
//! own clock, for `felbrake-lab run --sim` and the daemon's tests. The car
//! is stepped up to the loop's time whenever the loop reads, with the
//! scenario's wire faults; nothing allocates once running.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use can_defs::bus::{CanBus, InProcessBus, Recv};
use can_defs::{FaultCode, Frame};

use crate::{CarOnWire, Scenario, Truth};

/// The in-process bus: the scenario's virtual vehicle, stepped up to the
/// loop's clock whenever the loop reads, with the scenario's wire faults.
/// The vehicle's time 0 is the loop's time at the first read.
#[derive(Debug)]
pub struct SimBus {
    car: CarOnWire,
    /// The loop's time of the car's time 0, set at the first read.
    origin: Option<u64>,
    /// The car's time at the loop's first read.
    first_cycle_ns: u64,
    last_now: u64,
    inbox: VecDeque<Frame>,
    scratch: Vec<Frame>,
    truth: Arc<TruthCell>,
    name: String,
    scenario_toml: String,
}

/// The latest ground truth of the in-process bus, readable from another
/// thread without locks.
#[derive(Debug, Default)]
pub struct TruthCell {
    v_mps: AtomicU64,
    gap_m: AtomicU64,
    t_ns: AtomicU64,
}

impl TruthCell {
    fn store(&self, t: &Truth, t_ns: u64) {
        self.v_mps.store(t.v_mps.to_bits(), Ordering::Relaxed);
        self.gap_m.store(t.gap_m.to_bits(), Ordering::Relaxed);
        self.t_ns.store(t_ns, Ordering::Release);
    }
    /// Speed, m/s.
    pub fn v_mps(&self) -> f64 {
        f64::from_bits(self.v_mps.load(Ordering::Relaxed))
    }
    /// Gap to the lead vehicle, m.
    pub fn gap_m(&self) -> f64 {
        f64::from_bits(self.gap_m.load(Ordering::Relaxed))
    }
    /// Simulated time, ns.
    pub fn t_ns(&self) -> u64 {
        self.t_ns.load(Ordering::Acquire)
    }
}

impl SimBus {
    /// The scenario's car on a bus that follows the loop's clock, the
    /// loop's first read at `first_cycle_ns` of the car's time: one period,
    /// as in the lockstep simulation ([`crate::Lockstep::with_period`]), so
    /// that the two see the same drive cycle for cycle. A loop that starts
    /// earlier than that on its own clock (simulated time from 0) starts
    /// the car with it instead.
    pub fn new(sc: &Scenario, first_cycle_ns: u64) -> Self {
        Self::on(sc, first_cycle_ns, &can_defs::profile::Vehicle::felbrake())
    }

    /// As [`SimBus::new`], the car on the buses of a vehicle profile.
    pub fn on(
        sc: &Scenario,
        first_cycle_ns: u64,
        profile: &Arc<can_defs::profile::Vehicle>,
    ) -> Self {
        Self {
            car: CarOnWire::on(sc, profile),
            origin: None,
            first_cycle_ns,
            last_now: 0,
            inbox: VecDeque::with_capacity(256),
            scratch: Vec::with_capacity(256),
            truth: Arc::new(TruthCell::default()),
            name: sc.name.clone(),
            scenario_toml: toml::to_string(sc).unwrap_or_default(),
        }
    }

    /// The latest ground truth, shared.
    pub fn truth(&self) -> Arc<TruthCell> {
        Arc::clone(&self.truth)
    }

    /// Steps the car up to the loop's time `now_ns`.
    fn advance(&mut self, now_ns: u64) {
        let head = self.first_cycle_ns;
        let origin = *self.origin.get_or_insert(now_ns.saturating_sub(head));
        self.last_now = now_ns;
        let target = now_ns.saturating_sub(origin);
        while self.car.t_ns() + self.car.step_ns() <= target {
            self.car.step();
        }
        self.truth.store(&self.car.truth(), self.car.t_ns());
        self.scratch.clear();
        self.car.deliver_to_ctrl(target, &mut self.scratch);
        self.inbox.extend(self.scratch.drain(..).map(|mut f| {
            f.t_ns += origin;
            f
        }));
    }
}

impl CanBus for SimBus {
    fn recv(&mut self, now_ns: u64, _wall_ns: u64) -> Recv {
        if self.inbox.is_empty() {
            self.advance(now_ns);
        }
        self.inbox.pop_front().map_or(Recv::Empty, Recv::Frame)
    }

    fn send(&mut self, f: &Frame) -> Result<(), i32> {
        // felbrake sends its command and status only; the car reads the
        // command of its profile.
        let t = self
            .last_now
            .saturating_sub(self.origin.unwrap_or(self.last_now));
        self.car.send_to_car(*f, t);
        Ok(())
    }

    fn fault(&self) -> Option<FaultCode> {
        None
    }
}

impl InProcessBus for SimBus {
    fn log_name(&self) -> String {
        format!("sim:{}", self.name)
    }
    fn log_metadata(&self) -> Vec<(String, String)> {
        vec![("scenario".to_string(), self.scenario_toml.clone())]
    }
    fn sim_start_ns(&self) -> u64 {
        self.first_cycle_ns
    }
}
