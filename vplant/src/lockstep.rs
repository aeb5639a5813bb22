//! The lockstep simulation: the controller node and the vehicle in one
//! process, deterministic and as fast as the CPU allows.
//!
//! Frames pass between them as bytes through can-defs exactly as on the
//! bus (E2E counters and checksums, timeouts, wire faults), so everything
//! but the socket is exercised. The plant runs at its fixed step (1 ms or
//! finer); the controller every control period (100 ms). Same scenario and
//! seed, same result, bit for bit.

use can_defs::{CtrlState, Frame};
use controller::plan::Shape;
use controller::{ControlNode, Controller, CycleOutput, RxCounters};
use serde::Serialize;

use crate::CarOnWire;
use crate::ecu::{BrakeUnitStats, Truth};
use crate::metrics::MotionMetrics;
use crate::scenario::Scenario;
use crate::wire::WireStats;

/// One control cycle as the observer sees it.
#[derive(Debug, Clone, Copy)]
pub struct CycleRecord<'a> {
    /// Cycle number, from 0.
    pub index: u64,
    /// Simulated time of the cycle, ns.
    pub t_ns: u64,
    /// Time since the previous cycle, s.
    pub dt_s: f64,
    /// Frames received since the previous cycle, in arrival order.
    pub rx: &'a [Frame],
    /// What the controller node made of them.
    pub out: &'a CycleOutput,
    /// The vehicle's ground truth at the cycle.
    pub truth: &'a Truth,
    /// The stop the controller follows after the cycle, if any.
    pub pattern: Option<Shape>,
}

/// Watches a run: every control cycle and every plant step.
pub trait Observer {
    /// After each control cycle.
    fn on_cycle(&mut self, _rec: &CycleRecord<'_>) {}
    /// After each plant step.
    fn on_step(&mut self, _truth: &Truth) {}
}

/// An observer that watches nothing.
#[derive(Debug, Default)]
pub struct NoObserver;
impl Observer for NoObserver {}

/// Keeps the ground truth of every plant step.
#[derive(Debug, Default)]
pub struct TruthRecorder {
    /// Every step's truth.
    pub steps: Vec<Truth>,
}
impl Observer for TruthRecorder {
    fn on_step(&mut self, truth: &Truth) {
        self.steps.push(*truth);
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// At rest for `end.after_stop_s`.
    Stopped,
    /// The desired speed fell below `end.v_des_below_kph`.
    DesiredSpeedReached,
    /// `end.max_s` elapsed.
    TimeLimit,
}

/// The outcome of one run.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Why it ended.
    pub end: EndReason,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Control cycles run.
    pub cycles: u64,
    /// Time braking began, s (None: never).
    pub braking_started_s: Option<f64>,
    /// The car came to rest and stayed.
    pub stopped: bool,
    /// From the start of braking to rest, s.
    pub time_to_stop_s: Option<f64>,
    /// Speed at the end, m/s.
    pub final_speed_mps: f64,
    /// Gap to the lead vehicle at the end, m.
    pub final_gap_m: f64,
    /// The gap asked for, m.
    pub target_gap_m: f64,
    /// Final gap minus target gap, m: positive stopped short, negative overshot.
    pub stop_error_m: f64,
    /// Smallest gap of the run, m (negative: collision).
    pub min_gap_m: f64,
    /// Largest deceleration (10 ms average), m/s^2.
    pub peak_decel_mps2: f64,
    /// Largest jerk while moving (from the 10 ms averages), m/s^3.
    pub peak_jerk_mps3: f64,
    /// RMS of actual minus desired velocity while following the pattern, m/s.
    pub rms_v_error_mps: f64,
    /// Largest |actual - desired| velocity while following the pattern, m/s.
    pub max_v_error_mps: f64,
    /// Share of the feedback term in the command, sum|I_fb| / (sum|I_fb| + sum|I_ff|).
    pub feedback_share: f64,
    /// Controller state at the end.
    pub final_state: CtrlState,
    /// Learning updates applied in this run.
    pub learning_updates: u64,
    /// The brake unit's receive counts (rejected commands among them).
    pub brake_unit: BrakeUnitStats,
    /// The controller node's receive counts.
    pub controller_rx: RxCounters,
    /// What the wire did.
    pub wire: WireStats,
}

/// Running sums of the control metrics.
#[derive(Debug, Clone, Default)]
struct Metrics {
    braking_started_s: Option<f64>,
    se: f64,
    n_err: u64,
    max_err: f64,
    fb_sum: f64,
    ff_sum: f64,
}

/// The controller node and the vehicle, stepped together.
#[derive(Debug)]
pub struct Lockstep {
    sc: Scenario,
    car: CarOnWire,
    node: ControlNode,
    period_ns: u64,
    next_cycle_ns: u64,
    last_cycle_ns: u64,
    cycles: u64,
    rx: Vec<Frame>,
    m: Metrics,
    motion: MotionMetrics,
    updates_at_start: u64,
}

/// The controller cycle of the simulation, ns (the paper's 100 ms).
pub const CONTROL_PERIOD_NS: u64 = 100_000_000;

impl Lockstep {
    /// A run of `sc` with `ctrl`, reset to Standby: a new drive, with the
    /// weights it learned in earlier ones.
    pub fn new(sc: &Scenario, ctrl: Controller) -> Self {
        Self::with_period(sc, ctrl, CONTROL_PERIOD_NS)
    }

    /// As [`Lockstep::new`], with another control period.
    pub fn with_period(sc: &Scenario, ctrl: Controller, period_ns: u64) -> Self {
        Self::with_timing(sc, ctrl, period_ns, period_ns)
    }

    /// As [`Lockstep::with_period`], the first control cycle at
    /// `first_cycle_ns` of the car's time (then one every period). On a real
    /// bus the controller's cycles fall at any phase of the car's time; this
    /// reproduces a given phase, to compare a bus run with the lockstep
    /// run that matches it.
    pub fn with_timing(
        sc: &Scenario,
        mut ctrl: Controller,
        period_ns: u64,
        first_cycle_ns: u64,
    ) -> Self {
        ctrl.reset();
        let updates_at_start = ctrl.updates();
        Self {
            car: CarOnWire::new(sc),
            node: ControlNode::new(ctrl, sc.node),
            period_ns: period_ns.max(1_000_000),
            next_cycle_ns: first_cycle_ns,
            last_cycle_ns: 0,
            cycles: 0,
            rx: Vec::with_capacity(64),
            m: Metrics::default(),
            motion: MotionMetrics::new(u64::from(sc.ecu.step_us) * 1000),
            updates_at_start,
            sc: sc.clone(),
        }
    }

    /// The same run on the buses of a vehicle profile: the car speaks it,
    /// the node reads it.
    pub fn on_vehicle(mut self, profile: std::sync::Arc<can_defs::profile::Vehicle>) -> Self {
        self.car = CarOnWire::on(&self.sc, &profile);
        let ctrl = self.node.controller().clone();
        self.node = ControlNode::on(ctrl, self.sc.node, profile);
        self
    }

    /// The controller node.
    pub fn node(&self) -> &ControlNode {
        &self.node
    }

    /// The controller, with whatever it learned.
    pub fn into_controller(self) -> Controller {
        self.node.controller().clone()
    }

    /// Runs to the scenario's end.
    pub fn run(&mut self, obs: &mut impl Observer) -> Summary {
        let max_ns = (self.sc.end.max_s * 1e9) as u64;
        let end = loop {
            if let Some(reason) = self.step(obs) {
                break reason;
            }
            if self.car.t_ns() >= max_ns {
                break EndReason::TimeLimit;
            }
        };
        self.summary(end)
    }

    /// One plant step, and a control cycle when one falls due. Returns why
    /// the run ends, if it does.
    pub fn step(&mut self, obs: &mut impl Observer) -> Option<EndReason> {
        self.car.step();
        let now = self.car.t_ns();
        let truth = self.car.truth();
        obs.on_step(&truth);
        self.motion
            .observe(&truth, self.m.braking_started_s.is_some());

        let mut end = None;
        if now >= self.next_cycle_ns {
            self.rx.clear();
            self.car.deliver_to_ctrl(now, &mut self.rx);
            for f in &self.rx {
                self.node.on_frame(f);
            }
            let dt_s = (now - self.last_cycle_ns) as f64 * 1e-9;
            let out = self.node.cycle(now, dt_s, None);
            for f in [out.cmd, out.status] {
                self.car.send_to_car(f, now);
            }
            obs.on_cycle(&CycleRecord {
                index: self.cycles,
                t_ns: now,
                dt_s,
                rx: &self.rx,
                out: &out,
                truth: &truth,
                pattern: self.node.controller().pattern().copied(),
            });
            end = self.track_cycle(&out, &truth);
            self.cycles += 1;
            self.last_cycle_ns = now;
            self.next_cycle_ns += self.period_ns;
        }
        // What reaches the car by now is applied at the start of its next
        // step ([`CarOnWire::step`]).
        if self.m.braking_started_s.is_some()
            && self.motion.at_rest_for(truth.t_s, self.sc.end.after_stop_s)
        {
            end = end.or(Some(EndReason::Stopped));
        }
        end
    }

    fn track_cycle(&mut self, out: &CycleOutput, t: &Truth) -> Option<EndReason> {
        let o = &out.outputs;
        let m = &mut self.m;
        if o.state == CtrlState::Braking {
            m.braking_started_s.get_or_insert(t.t_s);
            if o.v_des_mps > 0.0 {
                let e = t.v_mps - o.v_des_mps;
                m.se += e * e;
                m.n_err += 1;
                m.max_err = m.max_err.max(e.abs());
                m.fb_sum += o.i_fb_a.abs();
                m.ff_sum += o.i_ff_a.abs();
            }
        }
        match self.sc.end.v_des_below_kph {
            Some(v) if m.braking_started_s.is_some() && o.v_des_mps * 3.6 < v => {
                Some(EndReason::DesiredSpeedReached)
            }
            _ => None,
        }
    }

    fn summary(&self, end: EndReason) -> Summary {
        let truth = self.car.truth();
        let m = &self.m;
        let target = self.node.controller().config().stop_gap_m;
        let stopped = end == EndReason::Stopped;
        Summary {
            scenario: self.sc.name.clone(),
            end,
            duration_s: truth.t_s,
            cycles: self.cycles,
            braking_started_s: m.braking_started_s,
            stopped,
            time_to_stop_s: match (stopped, m.braking_started_s, self.motion.stopped_since_s) {
                (true, Some(b), Some(s)) => Some(s - b),
                _ => None,
            },
            final_speed_mps: truth.v_mps,
            final_gap_m: truth.gap_m,
            target_gap_m: target,
            stop_error_m: truth.gap_m - target,
            min_gap_m: self.motion.min_gap_m,
            peak_decel_mps2: self.motion.peak_decel_mps2,
            peak_jerk_mps3: self.motion.peak_jerk_mps3,
            rms_v_error_mps: if m.n_err > 0 {
                (m.se / m.n_err as f64).sqrt()
            } else {
                0.0
            },
            max_v_error_mps: m.max_err,
            feedback_share: if m.fb_sum + m.ff_sum > 0.0 {
                m.fb_sum / (m.fb_sum + m.ff_sum)
            } else {
                0.0
            },
            final_state: self.node.controller().state(),
            learning_updates: self.node.controller().updates() - self.updates_at_start,
            brake_unit: self.car.ecu().brake_unit_stats(),
            controller_rx: self.node.counters(),
            wire: self.car.wire_stats(),
        }
    }
}
