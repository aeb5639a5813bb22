//! The controller: one pure `step` a cycle, as a short pipeline (after
//! Autoware's longitudinal controller):
//!
//! 1. get the control data: inputs checked, the estimate of speed, gap and
//!    the lead's stop point updated ([`crate::estimate`]), the brake model
//!    fed ([`crate::brake_model`]);
//! 2. update the state (Standby, Armed, Braking, Holding, Fault);
//! 3. compute the command: in Braking the pattern re-planned or tied to
//!    the radar ([`crate::plan`]), eqns 1-2 or a baseline
//!    ([`crate::law`]), the safety floor ([`crate::floor`]) and the
//!    terminal phase ([`crate::stop`]); in Holding the hold current;
//! 4. filter: the output guard ([`crate::guard`]), then learning.
//!
//! States: Standby (driver in control) -> Armed (waiting for a lead that
//! has stopped, or is braking to a stop, within planning range) -> Braking
//! (following the minimum-jerk pattern to the stop point `gap` behind where
//! the lead comes to rest) -> Holding (at rest on evidence, holding the car
//! on its grade). The brake or accelerator pedal, or disarming, hands
//! control back to the driver from any state. Fault is entered on lost
//! inputs, a stop point already too close, or an I/O fault reported by the
//! caller; a fault entered while the controller was braking commands the
//! fallback current (full braking when the stop point is too close) until
//! the driver takes over, one entered while it was not braking clears with
//! its cause.
//!
//! With `gap_feedback = false` it is the paper's controller: planned once
//! from the distance at engagement, tracked on the wheel speed alone,
//! Holding on a timer; the experiments use it to reproduce the paper.

use can_defs::{CtrlState, FaultCode};

use crate::backlash::Backlash;
use crate::brake_model::BrakeModel;
use crate::config::{ControlLaw, ControllerConfig};
use crate::estimate::{Estimate, Estimator, GapSource, SpeedSource};
use crate::floor::{FLOOR_JERK_MPS3, FloorInput, FloorOut, floor};
use crate::guard::guard;
use crate::law::{self, PidState};
use crate::network::Network;
use crate::pattern::PatternPoint;
use crate::plan::{Plan, Shape};
use crate::stop::Terminal;

/// The lead object as the radar reports it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LeadInput {
    /// The radar tracks an object.
    pub valid: bool,
    /// Distance to it, m.
    pub dist_m: f64,
    /// Its speed minus ours, m/s.
    pub v_rel_mps: f64,
    /// The mean wheel speed current when this reading was received, m/s
    /// (`None`: this cycle's wheel speeds are taken instead).
    pub wheel_mps: Option<f64>,
    /// How long before this cycle the reading was received, s (0 when not
    /// known): the radar reports every 50 ms, so a speed taken from it is
    /// that much older than the cycle (see [`crate::estimate`]).
    pub age_s: f64,
}

/// The driver's controls.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriverInputs {
    /// Arm switch on.
    pub armed: bool,
    /// Brake pedal pressed.
    pub brake_pedal: bool,
    /// Accelerator position, %.
    pub accel_pedal_pct: f64,
}

/// How far below the pattern the car may be before the pattern's speeds
/// are scaled down to it, m/s: with `K_p` = 1 A per m/s the feedback
/// releases at most 0.3 A below the feedforward for it.
const V_SCALE_SLACK_MPS: f64 = 0.3;

/// How far the plan's `A_max` may exceed the brake's capacity share, as
/// the brake model comes to know it, before the pattern is planned again
/// while still in T0.
const OVER_CAPACITY: f64 = 1.05;

/// Changes of the wanted current smaller than this leave the actuator's
/// play where it is, A (the radar's and the wheels' noise through K_p).
const BACKLASH_DEADBAND_A: f64 = 0.02;

/// One cycle's inputs. `None` means no valid, fresh value (the caller checks
/// freshness against its timeouts).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// The four wheel speeds, m/s.
    pub wheel_speeds_mps: Option<[f64; 4]>,
    /// The lead object.
    pub lead: Option<LeadInput>,
    /// The driver's controls.
    pub driver: Option<DriverInputs>,
    /// Measured brake pressure, Pa (feeds the brake model).
    pub brake_pressure_pa: Option<f64>,
    /// A fault the I/O layer found (bus-off, interface down); `None` if none.
    pub io_fault: Option<FaultCode>,
    /// A frame of an input message was rejected since the last cycle (E2E
    /// or plausibility): the cycle is not learned from.
    pub rx_rejected: bool,
}

/// Conditions of one cycle's output, for the log (logged as they are, the
/// one definition of the flags: `flags` of `/control/cycle`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Flags {
    /// The command was clamped to [0, i_max].
    pub saturated: bool,
    /// The command was slew-rate limited.
    pub slew_limited: bool,
    /// The network's output was not finite; feedback only.
    pub nan_fallback: bool,
    /// A_max was raised above the configured value to make the stop feasible.
    pub a_max_raised: bool,
    /// A learning update was refused because it was not finite.
    pub update_refused: bool,
    /// An input was present but not finite or out of range, and was
    /// ignored; or a frame of an input message was rejected since the last
    /// cycle (E2E, plausibility).
    pub input_rejected: bool,
    /// The safety floor raised the command.
    pub floor_active: bool,
    /// Even full braking gives less than the stop needs, by the brake model.
    pub beyond_capacity: bool,
    /// The gap is dead-reckoned: the radar is stale or implausible.
    pub radar_odometry: bool,
    /// A radar reading was rejected as implausible.
    pub radar_rejected: bool,
    /// The terminal phase limited the command (it was not let fall).
    pub terminal_hold: bool,
}

/// The gap feedback's terms of one step, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GapTerms {
    /// The estimate of speed, gap and lead.
    pub est: Estimate,
    /// Distance to the stop point (`gap` behind the lead's stop point), m
    /// (NaN when none).
    pub r_stop_m: f64,
    /// Position error `r_d - r`, m (positive: closer than the pattern).
    pub pos_error_m: f64,
    /// The safety floor.
    pub floor: FloorOut,
    /// Brake model: deceleration per MPa, m/s^2.
    pub brake_decel_per_mpa: f64,
    /// Brake model: deceleration with the brake off, m/s^2.
    pub brake_decel_off_mps2: f64,
    /// Brake model: deceleration at `i_max`, m/s^2.
    pub capacity_mps2: f64,
    /// Hold current, A (0 outside Holding).
    pub i_hold_a: f64,
    /// In the terminal phase.
    pub terminal: bool,
    /// The pattern's speeds are followed scaled by this, `k <= 1`
    /// (ratcheted down when the car is slower than the pattern).
    pub v_scale: f64,
}

/// Everything one step computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// State after this step.
    pub state: CtrlState,
    /// Active fault (None outside Fault).
    pub fault: FaultCode,
    /// Braking requested from the actuator.
    pub request: bool,
    /// Solenoid current command `I_s` after the guard, A.
    pub i_cmd_a: f64,
    /// Over how long the actuator is to ramp to `i_cmd_a`, ms: the cycle's
    /// period while following the pattern, so that the current has no
    /// 100 ms staircase; 0 (at once) when the safety floor or the terminal
    /// phase raised the command, while Holding, in Fault and with the
    /// paper's controller, whose actuator took steps.
    pub ramp_ms: u8,
    /// Feedforward term, A: `F(V_d, G_d; W)`; with the gap feedback, the
    /// brake model's inverse of `G_d` plus `F` (faded out below two
    /// cut-offs).
    pub i_ff_a: f64,
    /// Feedback term `I_fb = K_p e`, A (`e` with the position term).
    pub i_fb_a: f64,
    /// Measured speed `V_v` (mean of the wheels), m/s; NaN when none.
    pub v_meas_mps: f64,
    /// Desired velocity `V_d`, m/s.
    pub v_des_mps: f64,
    /// Desired deceleration `G_d`, m/s^2.
    pub a_des_mps2: f64,
    /// Desired distance travelled since braking began, m.
    pub s_des_m: f64,
    /// Time into the pattern, s.
    pub t_pattern_s: f64,
    /// `A_max` of the current pattern, m/s^2 (0 when none).
    pub a_max_mps2: f64,
    /// `L_s` of the current pattern, m (0 when none).
    pub l_s_m: f64,
    /// A learning update was applied this step.
    pub learning: bool,
    /// Conditions of this step.
    pub flags: Flags,
    /// The gap feedback's terms.
    pub gap: GapTerms,
}

/// The felbrake controller. `step` is pure: no I/O, no clock, no allocation.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: ControllerConfig,
    net: Network,
    state: CtrlState,
    fault: FaultCode,
    /// The active fault commands the fallback current.
    fallback: bool,
    plan: Option<Plan>,
    /// Paper mode: how long the car has been stopped after the pattern.
    stopped_s: f64,
    pid: PidState,
    est: Estimator,
    brake: BrakeModel,
    terminal: Terminal,
    floor_active: bool,
    /// The pattern's speeds are followed scaled by this (see `braking`).
    v_scale: f64,
    /// The position term as last applied, m/s (see `braking`).
    pos_term_mps: f64,
    /// The actuator's play as the commands sent have moved it.
    backlash: Backlash,
    /// The current held while Holding, A.
    i_hold_a: f64,
    /// Distance travelled by the speed estimate, m (odometry).
    s_trav_m: f64,
    /// Pressure of the previous cycle, MPa.
    p_prev_mpa: Option<f64>,
    /// The previous cycle's speed came from the wheels.
    est_prev_wheels: bool,
    i_prev_a: f64,
    updates: u64,
}

impl Controller {
    /// A controller in Standby with freshly initialised weights
    /// ([`law::initial_network`] from `network.seed`). The configuration is
    /// used as given; callers validate it first.
    pub fn new(cfg: ControllerConfig) -> Self {
        Self::with_network(cfg, law::initial_network(&cfg, cfg.network.seed))
    }

    /// A controller in Standby with the given weights.
    pub fn with_network(cfg: ControllerConfig, net: Network) -> Self {
        Self {
            cfg,
            net,
            state: CtrlState::Standby,
            fault: FaultCode::None,
            fallback: false,
            plan: None,
            stopped_s: 0.0,
            pid: PidState::default(),
            est: Estimator::new(),
            brake: BrakeModel::new(cfg.brake),
            terminal: Terminal::new(),
            floor_active: false,
            v_scale: 1.0,
            pos_term_mps: 0.0,
            backlash: Backlash::new(cfg.brake.hysteresis_a),
            i_hold_a: 0.0,
            s_trav_m: 0.0,
            p_prev_mpa: None,
            est_prev_wheels: false,
            i_prev_a: 0.0,
            updates: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }
    /// The current weights.
    pub fn network(&self) -> &Network {
        &self.net
    }
    /// Replaces the weights.
    pub fn set_network(&mut self, net: Network) {
        self.net = net;
    }
    /// Switches learning on or off.
    pub fn set_learning(&mut self, on: bool) {
        self.cfg.learning = on;
    }
    /// Sets the learning coefficient.
    pub fn set_eta(&mut self, eta: f64) {
        self.cfg.eta = eta;
    }
    /// The current state.
    pub fn state(&self) -> CtrlState {
        self.state
    }
    /// Learning updates applied since construction.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    /// The pattern being followed, if braking.
    pub fn pattern(&self) -> Option<&Shape> {
        self.plan.as_ref().map(|p| &p.pattern)
    }
    /// The brake model as learned so far.
    pub fn brake_model(&self) -> &BrakeModel {
        &self.brake
    }

    /// Back to Standby with the command released, keeping the weights and
    /// the count of updates.
    pub fn reset(&mut self) {
        let updates = self.updates;
        *self = Self::with_network(self.cfg, self.net);
        self.updates = updates;
    }

    /// The feedforward current `F(V_d, G_d; W)` for a pattern point, A.
    pub fn feedforward_a(&self, p: &PatternPoint) -> f64 {
        self.cfg.network.output_scale_a * self.net.forward(law::normalise(&self.cfg, p)).y
    }

    #[cfg(test)]
    fn normalise(&self, p: &PatternPoint) -> nalgebra::Vector2<f64> {
        law::normalise(&self.cfg, p)
    }

    fn enter_fault(&mut self, code: FaultCode, fallback: bool) {
        if self.state != CtrlState::Fault {
            self.state = CtrlState::Fault;
            self.fault = code;
            self.fallback = fallback;
            self.plan = None;
        } else if fallback && !self.fallback {
            self.fault = code;
            self.fallback = true;
        }
    }

    fn start_braking(&mut self, plan: Plan) {
        let moving = !self.est.last().lead_stopped;
        self.plan = Some(plan.starting_at(self.s_trav_m).for_lead_moving(moving));
        self.stopped_s = 0.0;
        self.pid = PidState::default();
        self.terminal = Terminal::new();
        self.floor_active = false;
        self.v_scale = 1.0;
        self.pos_term_mps = 0.0;
        self.state = CtrlState::Braking;
    }

    /// Distance to the stop point by the estimate, m (NaN when none).
    fn r_stop(&self, e: &Estimate) -> f64 {
        if e.lead_stop_m.is_finite() {
            e.lead_stop_m - self.cfg.stop_gap_m
        } else {
            f64::NAN
        }
    }

    /// One control cycle of `dt_s` seconds.
    pub fn step(&mut self, inp: &Inputs, dt_s: f64) -> Outputs {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut flags = Flags {
            input_rejected: inp.rx_rejected,
            ..Flags::default()
        };

        // 1. Control data. Inputs that are present but unusable count as
        //    absent.
        let v_meas = inp.wheel_speeds_mps.and_then(|w| {
            let ok = w.iter().all(|v| v.is_finite() && *v >= 0.0);
            flags.input_rejected |= !ok;
            ok.then(|| w.iter().sum::<f64>() / 4.0)
        });
        let driver = inp.driver.filter(|d| {
            let ok = d.accel_pedal_pct.is_finite();
            flags.input_rejected |= !ok;
            ok
        });
        let lead = inp.lead.filter(|l| {
            let ok = !l.valid
                || (l.dist_m.is_finite()
                    && l.v_rel_mps.is_finite()
                    && l.wheel_mps.is_none_or(|w| w.is_finite() && w >= 0.0));
            flags.input_rejected |= !ok;
            ok
        });
        let pressure_mpa = inp.brake_pressure_pa.and_then(|p| {
            let ok = p.is_finite();
            flags.input_rejected |= !ok;
            ok.then_some(p * 1e-6)
        });
        let braking_now = matches!(self.state, CtrlState::Braking | CtrlState::Holding);
        let decel_model = pressure_mpa.map(|p| self.brake.decel_at_mpa(p));
        let est = self
            .est
            .update(&self.cfg, v_meas, lead, braking_now, decel_model, dt);
        self.observe_brake(&est, pressure_mpa);
        if est.v_mps.is_finite() {
            self.s_trav_m += est.v_mps * dt;
        }
        flags.radar_rejected = est.radar_rejected;
        flags.radar_odometry = braking_now && est.gap_source == GapSource::Odometry;

        // 2. The state.
        let takeover = driver
            .map(|d| !d.armed || d.brake_pedal || d.accel_pedal_pct > self.cfg.accel_override_pct);
        self.transition(v_meas, driver, lead, &est, takeover, inp.io_fault, dt);
        if self.state == CtrlState::Standby {
            self.est.forget_lead();
        }

        // 3. The command for the state reached.
        let mut out = Outputs {
            state: self.state,
            fault: if self.state == CtrlState::Fault {
                self.fault
            } else {
                FaultCode::None
            },
            request: false,
            i_cmd_a: 0.0,
            ramp_ms: 0,
            i_ff_a: 0.0,
            i_fb_a: 0.0,
            v_meas_mps: v_meas.unwrap_or(f64::NAN),
            v_des_mps: 0.0,
            a_des_mps2: 0.0,
            s_des_m: 0.0,
            t_pattern_s: 0.0,
            a_max_mps2: 0.0,
            l_s_m: 0.0,
            learning: false,
            flags,
            gap: GapTerms {
                est,
                r_stop_m: self.r_stop(&est),
                pos_error_m: 0.0,
                floor: FloorOut::default(),
                brake_decel_per_mpa: self.brake.decel_per_mpa(),
                brake_decel_off_mps2: self.brake.decel_off_mps2(),
                capacity_mps2: self.brake.capacity_mps2(self.cfg.i_max_a),
                i_hold_a: 0.0,
                terminal: false,
                v_scale: 1.0,
            },
        };
        let mut pending = None;
        let target = match self.state {
            CtrlState::Standby | CtrlState::Armed => None,
            CtrlState::Fault => self.fallback.then_some(
                if self.fault == FaultCode::PatternInfeasible && self.cfg.gap_feedback {
                    self.cfg.i_max_a
                } else {
                    self.cfg.i_fallback_a
                },
            ),
            CtrlState::Holding => Some(self.holding(&est, &mut out)),
            CtrlState::Braking => Some(self.braking(v_meas, &est, dt, &mut out, &mut pending)),
        };

        // 4. Filter, then learn from what was sent.
        match target {
            // Released: handed back to the driver, at once.
            None => {
                self.i_prev_a = 0.0;
                self.backlash.observe(0.0);
            }
            Some(i) => {
                out.request = true;
                out.i_cmd_a = guard(
                    i,
                    self.i_prev_a,
                    self.cfg.i_max_a,
                    self.cfg.slew_a_per_s,
                    dt,
                    &mut out.flags,
                );
                self.i_prev_a = out.i_cmd_a;
                self.backlash.observe(out.i_cmd_a);
                // A straight line to the new current over the period
                // delays it by half a period on average (0.05 s, 3 to 10
                // degrees of phase at the velocity loop's 1.6 to 3.8
                // rad/s), and takes away the steps, whose edges are 40 to
                // 55 % of the peak jerk: worth it where the law follows
                // the pattern, not where the command must rise now.
                let smooth = self.cfg.gap_feedback
                    && self.state == CtrlState::Braking
                    && !out.flags.floor_active
                    && !out.flags.terminal_hold;
                if smooth {
                    out.ramp_ms = (dt * 1000.0).round().clamp(0.0, 250.0) as u8;
                }
            }
        }
        // With the gap feedback, no learning from a cycle whose command the
        // guard changed: the error then answers a command that was not the
        // law's.
        let guarded = out.flags.slew_limited || out.flags.saturated;
        if let Some(l) = pending.filter(|_| !(self.cfg.gap_feedback && guarded)) {
            if law::learn(&self.cfg, &mut self.net, &l) {
                out.learning = true;
                self.updates += 1;
            } else {
                out.flags.update_refused = true;
            }
        }
        out.flags.a_max_raised |= self.plan.is_some_and(|p| p.raised);
        out
    }

    /// Feeds the brake model: the mean pressure over the cycle against the
    /// deceleration the wheels measured over it, while armed or braking
    /// (the driver's own braking and throttle are not the car's model).
    fn observe_brake(&mut self, est: &Estimate, p_mpa: Option<f64>) {
        let engaged = matches!(self.state, CtrlState::Armed | CtrlState::Braking);
        if let (true, Some(p), Some(p_prev)) = (engaged, p_mpa, self.p_prev_mpa)
            && est.v_source == SpeedSource::Wheels
            && self.est_prev_wheels
        {
            self.brake.observe(0.5 * (p + p_prev), est.decel_mps2);
        }
        self.p_prev_mpa = p_mpa;
        self.est_prev_wheels = est.v_source == SpeedSource::Wheels;
    }

    #[allow(clippy::too_many_arguments)]
    fn transition(
        &mut self,
        v_meas: Option<f64>,
        driver: Option<DriverInputs>,
        lead: Option<LeadInput>,
        est: &Estimate,
        takeover: Option<bool>,
        io_fault: Option<FaultCode>,
        dt: f64,
    ) {
        let braking = matches!(self.state, CtrlState::Braking | CtrlState::Holding);
        if takeover == Some(true) {
            // The driver's action wins over everything, faults included.
            if !(self.state == CtrlState::Fault && io_fault.is_some() && !self.fallback) {
                self.state = CtrlState::Standby;
                self.fault = FaultCode::None;
                self.fallback = false;
                self.plan = None;
                return;
            }
        }
        if let Some(code) = io_fault {
            self.enter_fault(code, braking || self.fallback);
            return;
        }
        match self.state {
            CtrlState::Standby => {
                if takeover == Some(false) {
                    self.state = CtrlState::Armed;
                }
            }
            CtrlState::Armed => {
                let Some(v) = v_meas else {
                    return self.enter_fault(FaultCode::WheelSpeedStale, false);
                };
                if driver.is_none() {
                    return self.enter_fault(FaultCode::DriverInputStale, false);
                }
                if v < self.cfg.v_engage_min_mps {
                    return;
                }
                let planned = if self.cfg.gap_feedback {
                    // A lead that has stopped, or is braking to a stop, with
                    // its stop point in range, seen by the radar now.
                    let r = self.r_stop(est);
                    if est.gap_source != GapSource::Radar || r.is_nan() || r > self.cfg.plan_range_m
                    {
                        return;
                    }
                    let cap = self.brake.capacity_mps2(self.cfg.i_max_a);
                    Plan::new(&self.cfg, est.v_mps, r, cap)
                } else {
                    let Some(l) = lead.filter(|l| l.valid) else {
                        return;
                    };
                    let l_s = l.dist_m - self.cfg.stop_gap_m;
                    if (v + l.v_rel_mps).abs() > self.cfg.lead_stopped_mps
                        || l_s > self.cfg.plan_range_m
                    {
                        return;
                    }
                    Plan::paper(&self.cfg, v, l_s)
                };
                match planned {
                    Ok(plan) => self.start_braking(plan),
                    // Moving towards a stopped car that we cannot stop
                    // short of: brake all the same.
                    Err(_) => self.enter_fault(FaultCode::PatternInfeasible, true),
                }
            }
            CtrlState::Braking | CtrlState::Holding => {
                if v_meas.is_none() {
                    return self.enter_fault(FaultCode::WheelSpeedStale, true);
                }
                if driver.is_none() {
                    return self.enter_fault(FaultCode::DriverInputStale, true);
                }
                if self.state != CtrlState::Braking || !self.cfg.hold_enabled {
                    return;
                }
                let rest = if self.cfg.gap_feedback {
                    self.terminal.at_rest(&self.cfg, est, dt)
                } else if let (Some(plan), Some(v)) = (self.plan, v_meas) {
                    // The paper's controller: on a timer after the pattern.
                    let done = plan.t_s >= plan.pattern.duration_s();
                    if done && v <= self.cfg.v_stopped_mps {
                        self.stopped_s += dt;
                    } else {
                        self.stopped_s = 0.0;
                    }
                    self.stopped_s >= self.cfg.stop_confirm_s
                } else {
                    false
                };
                if rest {
                    self.state = CtrlState::Holding;
                    self.i_hold_a = if self.cfg.gap_feedback {
                        Terminal::hold_current(&self.cfg, &self.brake, self.i_prev_a)
                    } else {
                        self.cfg.i_hold_a
                    };
                }
            }
            CtrlState::Fault => {
                // A fault that did not brake clears with its cause.
                let cause_gone = match self.fault {
                    FaultCode::WheelSpeedStale => v_meas.is_some(),
                    FaultCode::DriverInputStale => driver.is_some(),
                    FaultCode::BusOff | FaultCode::InterfaceDown | FaultCode::CanError => true,
                    _ => false,
                };
                if !self.fallback && cause_gone {
                    self.state = CtrlState::Standby;
                    self.fault = FaultCode::None;
                }
            }
        }
    }

    /// Holding: the hold current, raised while the car is seen to move.
    fn holding(&mut self, est: &Estimate, out: &mut Outputs) -> f64 {
        if self.cfg.gap_feedback && (est.v_mps.is_nan() || est.v_mps.abs() > self.cfg.v_stopped_mps)
        {
            self.i_hold_a = (self.i_hold_a + self.cfg.hold_step_a).min(self.cfg.i_max_a);
        }
        out.gap.i_hold_a = self.i_hold_a;
        self.i_hold_a
    }

    /// One Braking cycle: returns the unguarded command, fills in the terms,
    /// and leaves in `pending` the learning step if one is allowed.
    fn braking(
        &mut self,
        v_meas: Option<f64>,
        est: &Estimate,
        dt: f64,
        out: &mut Outputs,
        pending: &mut Option<law::LawOut>,
    ) -> f64 {
        let gap_mode = self.cfg.gap_feedback;
        let r = out.gap.r_stop_m;
        // Re-planned while coasting through T0 if the stop point moved:
        // continuous there.
        if gap_mode
            && let Some(plan) = self.plan
            && plan.coasting()
            && r.is_finite()
        {
            let moved = plan.stop_point_moved_m(self.s_trav_m, r);
            let cap = out.gap.capacity_mps2;
            let over_capacity = cap.is_finite()
                && plan.pattern.a_max_mps2() > OVER_CAPACITY * self.cfg.a_capacity_share * cap;
            let moved_on = moved.abs() > self.cfg.replan_tol_m;
            // Over the capacity share, taken only when it lowers A_max: a
            // stop too close for less keeps its plan rather than being
            // made again every cycle.
            if (moved_on || over_capacity)
                && let Ok(new) = plan.replanned(&self.cfg, moved, cap)
                && (moved_on || new.pattern.a_max_mps2() < plan.pattern.a_max_mps2())
            {
                self.plan = Some(new);
            }
        }
        let mut left_emergency = false;
        // Once braking, a stop point that moved (a lead still braking, its
        // stop point refined) is re-planned as in T0, from the desired
        // state: the minimum-jerk stop from the speed and deceleration the
        // pattern asks for now ([`crate::segment`]), continuous with it, so
        // that the moved point is not pulled towards by the position term
        // and the floor; as soon as it has moved by more than the radar's
        // noise (`replan_braking_tol_m`), since a move left to re-anchoring
        // is a step in `V_d` (see [`crate::plan`]). (From the car's
        // measured deceleration instead, each re-plan would start from the
        // brake's lag and put the peak off again: the stop procrastinates
        // until the floor takes it.) A plan that could not stop short of
        // the point, which the floor carries, is re-planned from the car's
        // own state as soon as a stop from there is within the limits (the
        // brake model has found the brake stronger than first assumed, or
        // the floor has slowed the car): its deceleration the brake model's
        // for the measured pressure, smooth where the wheels' differences
        // are not. A stop point measured on a standing lead moves only by
        // odometry's errors, which re-anchoring absorbs: after a plan made
        // once the lead stood, no more.
        if gap_mode
            && let Some(plan) = self.plan
            && !plan.coasting()
            && r.is_finite()
            && est.v_mps.is_finite()
        {
            let moved = plan.stop_point_moved_m(self.s_trav_m, r);
            let estimated = plan.lead_moving || !est.lead_stopped;
            let cap = out.gap.capacity_mps2;
            let new = if plan.short {
                let decel = match self.p_prev_mpa {
                    Some(p) => self.brake.decel_at_mpa(p),
                    None => self.brake.decel_mps2(self.i_prev_a),
                };
                Plan::from_state(&self.cfg, est.v_mps, decel, r, cap)
                    .map(|p| p.starting_at(self.s_trav_m))
                    .ok()
            } else if estimated && moved.abs() > self.cfg.replan_braking_tol_m {
                plan.replanned_braking(&self.cfg, r, self.v_scale, cap, dt)
                    .map(|p| p.starting_at(self.s_trav_m))
                    .ok()
            } else {
                None
            };
            if let Some(new) = new {
                left_emergency = plan.short && !new.short;
                self.plan = Some(new.for_lead_moving(!est.lead_stopped));
                self.v_scale = 1.0;
            }
        }
        if gap_mode && let Some(plan) = self.plan.as_mut() {
            plan.reanchor(r, dt, self.cfg.clock_rate_max);
        }
        let Some(plan) = self.plan else { return 0.0 };
        let mut p = plan.pattern.at(plan.t_s);
        // The brake can only add deceleration: where the car slows by
        // itself (an upgrade, the clutch out) faster than the end of the
        // pattern asks, the reference is the speed from which it coasts
        // exactly to the stop point, sqrt(2 c r).
        let c = self.brake.decel_off_mps2();
        // The feedforward's deceleration, `ff_preview_s` ahead on the
        // pattern: what is commanded now is felt only after the loop's,
        // the actuator's and the pressure's delays.
        let t_ff = plan.t_s + self.cfg.ff_preview_s;
        let mut a_ff = plan.pattern.at(t_ff).a_mps2;
        // A car slower than the pattern where it is (the floor braked it,
        // the brake was firmer than the model) cannot be sped up by the
        // brake: releasing it to coast back to V_d, then braking again,
        // is the jerk the pattern was meant to avoid. The pattern's speeds
        // are followed scaled by `k = v / V_d` instead, ratcheted down and
        // never up: the same stop point, the same shape in space,
        // `k^2 G_d` of deceleration. Ratcheted only beyond a slack
        // (`V_SCALE_SLACK_MPS`), so that the feedback still corrects small
        // errors itself and a ratchet cannot chase the car down through
        // the loop's own lag; above two cut-offs only, where the speed is
        // the wheels' and `V_d` far from 0.
        //
        // No slack while the brake cannot act on the error at all: the
        // brake released (the last command at or below the actuator's
        // threshold) and the pattern, before its peak, asking no more
        // deceleration than the car coasts with (`G_d <= c`: the paper's
        // constant-speed period T0 and the start of its ramp, with the
        // clutch out or uphill). The feedback has no authority there, so a
        // slack only stores the speed the car coasted off as an error,
        // `K_p` times it held against the feedforward: the brake came on
        // late and then had to catch up with a pattern already steep
        // (0.37 m/s^3 beyond the pattern's own on a nominal car). The
        // loop's lag cannot make it chase: nothing is applied to lag.
        let cut = self.cfg.v_sensor_min_mps;
        if gap_mode && p.v_mps > 2.0 * cut && est.v_mps.is_finite() && est.v_mps >= 0.0 {
            let k2 = self.v_scale * self.v_scale;
            let released = self.i_prev_a <= self.cfg.brake.i_threshold_a;
            let onset = a_ff >= p.a_mps2;
            let slack = if released && onset && c > 0.0 && k2 * a_ff <= c {
                0.0
            } else {
                V_SCALE_SLACK_MPS
            };
            self.v_scale = self.v_scale.min((est.v_mps + slack) / p.v_mps);
        }
        if gap_mode {
            let k = self.v_scale;
            out.gap.v_scale = k;
            p.v_mps *= k;
            p.a_mps2 *= k * k;
            a_ff *= k * k;
        }
        if gap_mode && c > 0.0 && r.is_finite() {
            let v_coast = (2.0 * c * r.max(0.0)).sqrt();
            if v_coast > p.v_mps {
                p.v_mps = v_coast;
                p.a_mps2 = p.a_mps2.max(c);
                a_ff = p.a_mps2;
            }
        }
        out.v_des_mps = p.v_mps;
        out.a_des_mps2 = p.a_mps2;
        out.s_des_m = p.s_m;
        out.t_pattern_s = plan.t_s;
        out.a_max_mps2 = plan.pattern.a_max_mps2();
        out.l_s_m = plan.pattern.l_s_m();

        // The velocity error, with the position term in gap mode.
        let (v, below_cutoff) = if gap_mode {
            let v = if est.v_mps.is_finite() {
                est.v_mps
            } else {
                p.v_mps
            };
            (v, est.v_source != SpeedSource::Wheels)
        } else {
            // The paper's controller: below the cut-off the reading is 0
            // whatever the speed; assume the pattern is followed as far as
            // the cut-off allows.
            let below = cut > 0.0 && v_meas == Some(0.0);
            let v = match v_meas {
                Some(_) if below => p.v_mps.min(cut),
                Some(v) => v,
                None => p.v_mps,
            };
            (v, below)
        };
        let mut e = v - p.v_mps;
        if gap_mode && r.is_finite() {
            out.gap.pos_error_m = plan.position_error_m(r);
            let m = self.cfg.pos_term_max_mps;
            let target = (self.cfg.kx_per_s * out.gap.pos_error_m).clamp(-m, m);
            // The position term trims what re-planning and the clock leave
            // over; a stop point that jumps (a lead's stop estimate coming
            // closer faster than a smooth re-plan allows, one further than
            // any reaches, the estimate's noise) steps it, and through
            // `K_p` a step of up to `K_p m` of command in one cycle: up to
            // 1.5 m/s^2, the onset's largest 1 s jerk behind hard-braking
            // leads (2.7 m/s^3 where the stop needs 1.8) and, behind gentle
            // ones, a brake let off in one cycle for a reading 7.6 m
            // further (1.3 m/s^3 where the stop needs 0.4). On a plan that
            // stops at the point it moves at most at the floor's own jerk
            // through the gain on the strongest brake not ruled out, the
            // way the floor rises (in the sweep behind braking leads: 0.24
            // -> 0.15 m/s^3 beyond what the stop needs, p95; 0.78 -> 0.33
            // max). A plan that cannot stop short of the point is an
            // emergency, which the term helps the floor to brake for at
            // once (slewed there too, one such stop took 2.1 -> 2.8), and
            // the plan replacing it is made to the point: taken as it
            // stands in both.
            let b = self.brake.decel_per_a_upper();
            let step = FLOOR_JERK_MPS3 * dt / (law::gain_a_per_mps(&self.cfg) * b);
            let bounded = !plan.short && !left_emergency && step.is_finite() && step >= 0.0;
            self.pos_term_mps = if bounded && self.pos_term_mps.is_finite() {
                self.pos_term_mps + (target - self.pos_term_mps).clamp(-step, step)
            } else {
                target
            };
            e += self.pos_term_mps;
        } else {
            self.pos_term_mps = 0.0;
        }
        let mut terms = law::command(&self.cfg, &self.net, &mut self.pid, &p, e, dt);
        // felbrake's feedforward: the brake model's inverse of G_d (learned
        // online from pressure and deceleration, so it follows the load and
        // the grade within seconds) plus the network's F, which learns what
        // the model misses (the hysteresis, the lags, the pattern's shape).
        // The network learns only above the wheels' cut-off, so at the end
        // of the stop it extrapolates: its share fades out over V_d from two
        // cut-offs down to one.
        let mut net_share = 1.0;
        if gap_mode && self.cfg.law == ControlLaw::Fel {
            if cut > 0.0 {
                net_share = ((p.v_mps - cut) / cut).clamp(0.0, 1.0);
            }
            // Along the path the pattern asks for dv/dt = v dV_d/ds =
            // -G_d v / V_d: a car behind the pattern in speed at this point
            // needs less deceleration than G_d, one ahead of it more.
            let a_path = if p.v_mps > 0.0 && v.is_finite() {
                a_ff * (v / p.v_mps).clamp(0.0, 1.5)
            } else {
                a_ff
            };
            // The rising branch's current: the hysteresis is taken up by
            // the inverse of the play below, whichever way the law moves.
            let i_model = self.brake.current_for(a_path);
            terms.ff_share = law::feedforward_share(&self.cfg, &p);
            terms.i_ff_a = net_share * terms.ff_share * terms.i_ff_a + i_model;
        }
        out.flags.nan_fallback = terms.nan_fallback;
        out.i_fb_a = terms.i_fb_a;
        out.i_ff_a = terms.i_ff_a;
        let raw = terms.i_ff_a + terms.i_fb_a;
        let mut i = raw;

        if gap_mode {
            // The safety floor, then the terminal phase. A plan that
            // could not stop short of the point, which the floor carried
            // from half the comfort limit, has just been replaced by one
            // that stops there: the floor is asked afresh against the new
            // plan, not held on by its hysteresis, whose margin
            // (`floor_margin` over what stops at the point) then braked
            // past the plan and was the 1 s jerk of the onset (the
            // sweep's largest, 3.2 m/s^3 where the stop needs 2.3; 2.1 so).
            let f = floor(
                &self.cfg,
                &self.brake,
                &FloorInput {
                    v_mps: v,
                    r_m: r,
                    i_law_a: raw,
                    a_plan_mps2: plan.pattern.a_max_mps2(),
                    emergency: plan.short && !est.lead_stopped,
                    was_active: self.floor_active && !left_emergency,
                    lead: (!est.lead_stopped && est.v_lead_mps.is_finite()).then_some(*est),
                },
            );
            self.floor_active = f.active;
            out.gap.floor = f;
            out.flags.floor_active = f.active;
            out.flags.beyond_capacity = f.active && f.beyond_capacity;
            if f.active {
                // The floor engages with a margin (floor_margin) over what
                // stops at the point, so it can afford to rise at a bounded
                // jerk, from the pressure there is now (the play's position
                // as the rising branch's current), rather than in one step;
                // at once only where the brake is near what it can give.
                // The jerk is bounded on the strongest brake the model
                // has not ruled out: before the least squares have data
                // the model is the weakest brake expected, and a ramp
                // sized on it rose half as fast again on the nominal car
                // (behind braking leads, where the floor takes the onset,
                // 0.91 m/s^3 of 1 s jerk (p95) beyond what the stop needs;
                // 0.84 so).
                let u_now = self.backlash.rising_current_a();
                let b = self.brake.decel_per_a_upper();
                let i_floor = if f.beyond_capacity || f.near_capacity || b <= 0.0 {
                    f.i_floor_a
                } else {
                    f.i_floor_a.min(u_now.max(raw) + FLOOR_JERK_MPS3 * dt / b)
                };
                i = i.max(i_floor);
            }
            // The law and the floor speak of the rising branch; what is
            // sent takes up the actuator's play ([`crate::backlash`]).
            i = self.backlash.command(i, self.i_prev_a, BACKLASH_DEADBAND_A);
            let over = plan.t_s >= plan.pattern.duration_s();
            let t = Terminal::limit(&self.cfg, &self.brake, est, r, i, self.i_prev_a, over);
            out.gap.terminal = t.active;
            out.flags.terminal_hold = t.raised;
            i = t.i_a;
        }

        // Learning frozen where it would push further into saturation: below
        // 0 (the actuator's threshold, with the gap feedback) the brake
        // cannot release any more, above i_max it cannot press harder (the
        // paper's unstable "negative pressure" learning); and,
        // with the gap feedback, wherever the command is not the law's own
        // or the error is not a measured one. Below the threshold the
        // current builds no pressure, the loop's gain is zero, and learning
        // there only drives F(V_d, 0) down until the next onset of the
        // pattern comes late.
        let i_fb = terms.i_fb_a;
        let i_low_a = if gap_mode {
            self.cfg.brake.i_threshold_a
        } else {
            0.0
        };
        let pushes_into_saturation =
            (raw < i_low_a && i_fb < 0.0) || (raw > self.cfg.i_max_a && i_fb > 0.0);
        let not_the_laws = gap_mode
            && (net_share < 1.0
                || out.gap.floor.active
                || out.gap.terminal
                || out.flags.input_rejected
                || est.radar_rejected
                || est.gap_source != GapSource::Radar);
        let may_learn = self.cfg.learning
            && self.cfg.law == ControlLaw::Fel
            && !terms.nan_fallback
            && !pushes_into_saturation
            && !below_cutoff
            && !not_the_laws
            && terms.ff_share > 0.0
            && self.cfg.eta > 0.0;
        if may_learn {
            *pending = Some(terms);
        }
        if let Some(plan) = self.plan.as_mut()
            && !gap_mode
        {
            plan.t_s += dt;
        }
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const V0: f64 = 30.0 / 3.6;
    const DT: f64 = 0.1;

    /// The paper's controller: the law's mechanics without the gap
    /// feedback (that has its own tests below).
    fn cfg() -> ControllerConfig {
        ControllerConfig {
            gap_feedback: false,
            i_hold_a: 1.0,
            ..ControllerConfig::default()
        }
    }

    fn inputs(v: f64, dist: f64) -> Inputs {
        Inputs {
            wheel_speeds_mps: Some([v; 4]),
            lead: Some(LeadInput {
                valid: true,
                dist_m: dist,
                v_rel_mps: -v,
                wheel_mps: None,
                age_s: 0.0,
            }),
            driver: Some(DriverInputs {
                armed: true,
                ..Default::default()
            }),
            brake_pressure_pa: None,
            io_fault: None,
            rx_rejected: false,
        }
    }

    fn braking(c: &mut Controller) -> Outputs {
        let i = inputs(V0, 43.0);
        assert_eq!(c.step(&i, DT).state, CtrlState::Armed);
        let o = c.step(&i, DT);
        assert_eq!(o.state, CtrlState::Braking);
        o
    }

    #[test]
    fn standby_arms_and_brakes_for_a_stopped_lead_in_range() {
        let mut c = Controller::new(cfg());
        let mut i = inputs(V0, 43.0);
        i.driver = Some(DriverInputs::default());
        assert_eq!(c.step(&i, DT).state, CtrlState::Standby);
        let mut i = inputs(V0, 200.0);
        assert_eq!(c.step(&i, DT).state, CtrlState::Armed);
        // Too far away: keep waiting.
        assert_eq!(c.step(&i, DT).state, CtrlState::Armed);
        // In range but moving: keep waiting.
        i.lead = Some(LeadInput {
            valid: true,
            dist_m: 40.0,
            v_rel_mps: -1.0,
            wheel_mps: None,
            age_s: 0.0,
        });
        assert_eq!(c.step(&i, DT).state, CtrlState::Armed);
        // In range but not tracked: keep waiting.
        i.lead = Some(LeadInput {
            valid: false,
            dist_m: 40.0,
            v_rel_mps: -V0,
            wheel_mps: None,
            age_s: 0.0,
        });
        assert_eq!(c.step(&i, DT).state, CtrlState::Armed);
        let o = c.step(&inputs(V0, 43.0), DT);
        assert_eq!(o.state, CtrlState::Braking);
        assert!((o.l_s_m - 40.0).abs() < 1e-12, "L_s = dist - gap");
        assert!((o.v_des_mps - V0).abs() < 1e-12);
        assert!(!o.flags.a_max_raised);
        assert!(o.request);
    }

    #[test]
    fn pedals_and_disarm_hand_back_at_once() {
        for takeover in [
            DriverInputs {
                armed: true,
                brake_pedal: true,
                accel_pedal_pct: 0.0,
            },
            DriverInputs {
                armed: true,
                brake_pedal: false,
                accel_pedal_pct: 20.0,
            },
            DriverInputs {
                armed: false,
                brake_pedal: false,
                accel_pedal_pct: 0.0,
            },
        ] {
            let mut c = Controller::new(cfg());
            braking(&mut c);
            let mut i = inputs(V0, 43.0);
            for _ in 0..10 {
                c.step(&i, DT);
            }
            i.driver = Some(takeover);
            let o = c.step(&i, DT);
            assert_eq!(o.state, CtrlState::Standby, "{takeover:?}");
            assert!(!o.request);
            assert!(o.i_cmd_a.abs() < 1e-12);
        }
        // A light touch of the accelerator does not override.
        let mut c = Controller::new(cfg());
        braking(&mut c);
        let mut i = inputs(V0, 43.0);
        i.driver = Some(DriverInputs {
            armed: true,
            brake_pedal: false,
            accel_pedal_pct: 2.0,
        });
        assert_eq!(c.step(&i, DT).state, CtrlState::Braking);
    }

    #[test]
    fn lost_wheel_speed_while_braking_holds_the_fallback_until_takeover() {
        let mut c = Controller::new(cfg());
        braking(&mut c);
        let mut i = inputs(V0, 43.0);
        i.wheel_speeds_mps = None;
        let mut last = c.step(&i, DT);
        assert_eq!(
            (last.state, last.fault),
            (CtrlState::Fault, FaultCode::WheelSpeedStale)
        );
        for _ in 0..20 {
            last = c.step(&i, DT);
        }
        assert!((last.i_cmd_a - cfg().i_fallback_a).abs() < 1e-12 && last.request);
        // Speeds come back: still the fallback, the car may be moving.
        let back = c.step(&inputs(V0, 43.0), DT);
        assert_eq!(back.state, CtrlState::Fault);
        assert!((back.i_cmd_a - cfg().i_fallback_a).abs() < 1e-12);
        // The driver brakes: released to the driver.
        i.driver = Some(DriverInputs {
            armed: true,
            brake_pedal: true,
            accel_pedal_pct: 0.0,
        });
        let o = c.step(&i, DT);
        assert_eq!(o.state, CtrlState::Standby);
        assert!(!o.request);
    }

    #[test]
    fn lost_driver_input_while_braking_is_a_braking_fault() {
        let mut c = Controller::new(cfg());
        braking(&mut c);
        let mut i = inputs(V0, 43.0);
        i.driver = None;
        let o = c.step(&i, DT);
        assert_eq!(
            (o.state, o.fault),
            (CtrlState::Fault, FaultCode::DriverInputStale)
        );
        assert!(o.request);
        // It does not clear by itself: nobody can be seen taking over.
        let o = c.step(&inputs(V0, 43.0), DT);
        assert_eq!(o.state, CtrlState::Fault);
    }

    #[test]
    fn faults_while_armed_do_not_brake_and_clear_with_their_cause() {
        let mut c = Controller::new(cfg());
        c.step(&inputs(V0, 200.0), DT);
        let mut i = inputs(V0, 200.0);
        i.wheel_speeds_mps = None;
        let o = c.step(&i, DT);
        assert_eq!(
            (o.state, o.fault, o.request),
            (CtrlState::Fault, FaultCode::WheelSpeedStale, false)
        );
        assert_eq!(c.step(&inputs(V0, 200.0), DT).state, CtrlState::Standby);
        assert_eq!(c.step(&inputs(V0, 200.0), DT).state, CtrlState::Armed);
        let mut i = inputs(V0, 200.0);
        i.io_fault = Some(FaultCode::BusOff);
        let o = c.step(&i, DT);
        assert_eq!(
            (o.state, o.fault, o.request),
            (CtrlState::Fault, FaultCode::BusOff, false)
        );
        // Not even disarming clears an I/O fault that is still there.
        i.driver = Some(DriverInputs::default());
        assert_eq!(c.step(&i, DT).state, CtrlState::Fault);
        assert_eq!(c.step(&inputs(V0, 200.0), DT).state, CtrlState::Standby);
    }

    #[test]
    fn infeasible_stops_raise_a_max_then_fault() {
        // 8.33 m/s over 15 m needs 4.63 m/s^2: above 0.2 G, below 0.5 G.
        let mut c = Controller::new(cfg());
        c.step(&inputs(V0, 18.0), DT);
        let o = c.step(&inputs(V0, 18.0), DT);
        assert_eq!(o.state, CtrlState::Braking);
        assert!(o.flags.a_max_raised);
        assert!((o.a_max_mps2 - V0 * V0 / 15.0).abs() < 1e-9);
        // Over 5 m it needs 13.9 m/s^2: a fault, braking with the fallback.
        let mut c = Controller::new(cfg());
        c.step(&inputs(V0, 8.0), DT);
        let o = c.step(&inputs(V0, 8.0), DT);
        assert_eq!(
            (o.state, o.fault),
            (CtrlState::Fault, FaultCode::PatternInfeasible)
        );
        assert!(o.request && o.i_cmd_a > 0.0);
        // Already inside the gap.
        let mut c = Controller::new(cfg());
        c.step(&inputs(V0, 2.0), DT);
        assert_eq!(
            c.step(&inputs(V0, 2.0), DT).fault,
            FaultCode::PatternInfeasible
        );
    }

    #[test]
    fn holds_after_the_pattern_once_stopped() {
        let mut c = Controller::new(cfg());
        braking(&mut c);
        let duration = c.pattern().unwrap().duration_s();
        let mut t = DT;
        let mut o = c.step(&inputs(V0, 43.0), DT);
        // Feed the desired speed back as the measurement: a perfect plant.
        while t < duration + 2.0 {
            let v = c.pattern().map_or(0.0, |p| p.at(t).v_mps);
            o = c.step(&inputs(v, 43.0), DT);
            t += DT;
            if o.state == CtrlState::Holding {
                break;
            }
        }
        assert_eq!(o.state, CtrlState::Holding);
        // (`t` here runs one cycle behind the pattern clock.)
        assert!(
            t + DT >= duration + cfg().stop_confirm_s - 1e-9,
            "{t} vs {duration}"
        );
        for _ in 0..10 {
            o = c.step(&inputs(0.0, 3.0), DT);
        }
        assert!((o.i_cmd_a - cfg().i_hold_a).abs() < 1e-12);
        assert!(!o.learning, "no learning while holding");
        // Without holding, it keeps following the finished pattern.
        let mut c = Controller::new(ControllerConfig {
            hold_enabled: false,
            ..cfg()
        });
        braking(&mut c);
        for _ in 0..200 {
            o = c.step(&inputs(0.0, 3.0), DT);
        }
        assert_eq!(o.state, CtrlState::Braking);
        assert!(o.v_des_mps.abs() < 1e-12);
    }

    #[test]
    fn nan_weights_fall_back_to_feedback_only() {
        let mut net = Network::random(1);
        net.b2 = f64::NAN;
        let mut c = Controller::with_network(cfg(), net);
        braking(&mut c);
        let o = c.step(&inputs(V0 + 1.0, 43.0), DT);
        assert!(o.flags.nan_fallback);
        assert!(o.i_ff_a.abs() < 1e-12);
        assert!((o.i_fb_a - 1.0).abs() < 1e-9);
        assert!(o.i_cmd_a.is_finite() && !o.learning);
    }

    #[test]
    fn non_finite_inputs_are_treated_as_missing() {
        let mut c = Controller::new(cfg());
        braking(&mut c);
        let mut i = inputs(V0, 43.0);
        i.wheel_speeds_mps = Some([V0, f64::NAN, V0, V0]);
        let o = c.step(&i, DT);
        assert!(o.flags.input_rejected);
        assert_eq!(o.fault, FaultCode::WheelSpeedStale);
        assert!(o.i_cmd_a.is_finite());
        let o = c.step(&inputs(V0, 43.0), f64::NAN);
        assert!(o.i_cmd_a.is_finite());
    }

    #[test]
    fn output_is_clamped_and_slew_limited() {
        let mut c = Controller::new(ControllerConfig {
            learning: false,
            ..cfg()
        });
        let mut prev = braking(&mut c).i_cmd_a;
        // 20 m/s too fast asks for 20 A: clamped to i_max, reached at the slew rate.
        let mut o = c.step(&inputs(V0 + 20.0, 43.0), DT);
        for _ in 0..10 {
            assert!(o.i_cmd_a - prev <= cfg().slew_a_per_s * DT + 1e-12);
            prev = o.i_cmd_a;
            o = c.step(&inputs(V0 + 20.0, 43.0), DT);
        }
        assert!((o.i_cmd_a - cfg().i_max_a).abs() < 1e-12);
        assert!(o.flags.saturated);
        // 20 m/s too slow asks for a negative current: 0 A.
        for _ in 0..10 {
            o = c.step(&inputs(0.0, 43.0), DT);
        }
        assert!(o.i_cmd_a.abs() < 1e-12 && o.request);
    }

    #[test]
    fn learning_follows_eqn_2_and_freezes_into_saturation() {
        // A network that starts at F = 0.4 A everywhere, inside the range.
        let mut net = Network::random(4);
        net.w2.fill(0.0);
        net.b2 = 0.1;
        let mut c = Controller::with_network(cfg(), net);
        braking(&mut c);
        let before = *c.network();
        // Too fast by 0.5 m/s: I_fb = 0.5 A, the network output must rise.
        let p = PatternPoint {
            v_mps: V0,
            a_mps2: 0.0,
            s_m: 0.0,
        };
        let ff_before = c.feedforward_a(&p);
        let o = c.step(&inputs(V0 + 0.5, 43.0), DT);
        assert!(o.learning);
        assert!((o.i_fb_a - 0.5).abs() < 1e-9);
        let g = before.gradient(&before.forward(c.normalise(&p)));
        let mut expect = before;
        expect.apply(&g, cfg().eta * cfg().network.output_scale_a * 0.5);
        assert!(c.network().distance(&expect) < 1e-15, "exactly eqn 2");
        assert!(c.feedforward_a(&p) > ff_before);
        // Far too slow: the command is below 0, learning would push further.
        let o = c.step(&inputs(0.0, 43.0), DT);
        assert!(o.i_ff_a + o.i_fb_a < 0.0);
        assert!(!o.learning);
        // Learning off: weights unchanged.
        let mut c = Controller::new(ControllerConfig {
            learning: false,
            ..cfg()
        });
        braking(&mut c);
        let w = *c.network();
        c.step(&inputs(V0 + 0.5, 43.0), DT);
        assert_eq!(*c.network(), w);
    }

    #[test]
    fn the_baseline_laws_have_no_network_and_the_pid_integrates() {
        let fb_only = ControllerConfig {
            law: ControlLaw::FeedbackOnly,
            ..cfg()
        };
        let mut c = Controller::new(fb_only);
        braking(&mut c);
        let w = *c.network();
        let o = c.step(&inputs(V0 + 0.5, 43.0), DT);
        assert_eq!(o.i_ff_a, 0.0);
        assert!((o.i_fb_a - 0.5 * cfg().kp_a_per_mps).abs() < 1e-9);
        assert!(
            !o.learning && *c.network() == w,
            "no learning without the network"
        );

        let (kp, ki, kd) = (1.5, 2.0, 0.0);
        let mut c = Controller::new(ControllerConfig {
            law: ControlLaw::Pid {
                kp_a_per_mps: kp,
                ki_a_per_m: ki,
                kd_a_per_mps2: kd,
            },
            ..cfg()
        });
        braking(&mut c);
        // A steady 0.1 m/s too fast: K_p e plus a growing K_i * integral.
        let mut fb = Vec::new();
        for _ in 0..5 {
            let o = c.step(&inputs(V0 + 0.1, 43.0), DT);
            assert_eq!(o.i_ff_a, 0.0);
            fb.push(o.i_fb_a);
        }
        assert!(fb.windows(2).all(|w| w[1] > w[0]), "{fb:?}");
        // The PID's own K_p, not eqn 1's.
        assert!((fb[0] - (kp * 0.1 + ki * 0.1 * DT)).abs() < 0.02, "{fb:?}");
        let e = fb[1] - fb[0];
        assert!((e - ki * 0.1 * DT).abs() < 0.02, "integral step {e}");
        // Bad gains are refused by validation.
        let bad = ControllerConfig {
            law: ControlLaw::Pid {
                kp_a_per_mps: -1.0,
                ki_a_per_m: f64::NAN,
                kd_a_per_mps2: -1.0,
            },
            ..cfg()
        };
        let errs = bad.validate("controller.").unwrap_err();
        assert!(errs.iter().any(|e| e.key == "controller.law.kp_a_per_mps"));
        assert!(errs.iter().any(|e| e.key == "controller.law.ki_a_per_m"));
        assert!(errs.iter().any(|e| e.key == "controller.law.kd_a_per_mps2"));
    }

    #[test]
    fn a_zero_reading_means_below_the_sensor_cut_off() {
        let mut c = Controller::new(cfg());
        braking(&mut c);
        // V_d is 8.33 m/s; a reading of 0 says "below 0.83 m/s".
        let o = c.step(&inputs(0.0, 43.0), DT);
        let cut = cfg().v_sensor_min_mps;
        assert!((o.i_fb_a - cfg().kp_a_per_mps * (cut - o.v_des_mps)).abs() < 1e-9);
        assert!(!o.learning, "the error is unknown");
        // Once the pattern itself is below the cut-off, no feedback at all.
        let mut c = Controller::new(cfg());
        braking(&mut c);
        let mut o = c.step(&inputs(V0, 43.0), DT);
        let mut t = DT;
        while o.v_des_mps > cut / 2.0 {
            let v = c.pattern().unwrap().at(t).v_mps;
            o = c.step(&inputs(if v < cut { 0.0 } else { v }, 43.0), DT);
            t += DT;
        }
        assert!(o.i_fb_a.abs() < 1e-12 && !o.learning);
        // With sensors that read down to rest, 0 is 0.
        let mut c = Controller::new(ControllerConfig {
            v_sensor_min_mps: 0.0,
            ..cfg()
        });
        braking(&mut c);
        let o = c.step(&inputs(0.0, 43.0), DT);
        assert!((o.i_fb_a + cfg().kp_a_per_mps * o.v_des_mps).abs() < 1e-9);
    }

    /// A kinematic car with the brake model's prior as its truth, on a
    /// grade: `decel = 0.98 p + c`, `p = 3 (i - 0.3)` MPa, wheels reading 0
    /// below 3 km/h, the radar exact. Returns (closest gap, final gap,
    /// distance moved after first rest, final state).
    fn drive_to_stop(c_off: f64, radar_lost_after: Option<usize>) -> (f64, f64, f64, CtrlState) {
        // An untrained (zero) network: the mechanisms alone, the feedforward
        // being the brake model's inverse.
        let mut c = Controller::with_network(ControllerConfig::default(), Network::zeros());
        let (mut v, mut x, dt) = (V0, 0.0f64, 0.1);
        let lead_x = 43.0;
        let (mut min_gap, mut rest_x, mut rolled) = (f64::INFINITY, None::<f64>, 0.0f64);
        let mut state = CtrlState::Standby;
        for k in 0..400 {
            let wheel = if v.abs() * 3.6 < 3.0 { 0.0 } else { v.abs() };
            let p_mpa = if state == CtrlState::Standby {
                0.0
            } else {
                3.0 * (c.i_prev_a - 0.3).max(0.0)
            };
            let lead = (radar_lost_after.is_none_or(|n| k < n)).then_some(LeadInput {
                valid: true,
                dist_m: lead_x - x,
                v_rel_mps: -v,
                wheel_mps: None,
                age_s: 0.0,
            });
            let o = c.step(
                &Inputs {
                    wheel_speeds_mps: Some([wheel; 4]),
                    lead,
                    driver: Some(DriverInputs {
                        armed: true,
                        ..Default::default()
                    }),
                    brake_pressure_pa: Some(p_mpa * 1e6),
                    io_fault: None,
                    rx_rejected: false,
                },
                dt,
            );
            state = o.state;
            let i = if o.request { o.i_cmd_a } else { 0.0 };
            // 10 sub-steps; the brake holds the car at rest up to its force.
            for _ in 0..10 {
                let brake = 0.98 * 3.0 * (i - 0.3).max(0.0);
                let h = dt / 10.0;
                if v == 0.0 && brake + 0.15 >= (0.15 - c_off).abs() {
                    continue;
                }
                let a = -(brake * v.signum() + c_off);
                let v_next = v + a * h;
                v = if v != 0.0 && v_next.signum() != v.signum() {
                    0.0
                } else {
                    v_next
                };
                x += v * h;
            }
            min_gap = min_gap.min(lead_x - x);
            if v == 0.0 && rest_x.is_none() && k > 5 {
                rest_x = Some(x);
            }
            if let Some(r) = rest_x {
                rolled = rolled.max((x - r).abs());
            }
        }
        (min_gap, lead_x - x, rolled, state)
    }

    #[test]
    fn closed_on_the_gap_it_stops_at_the_target_and_holds_on_any_grade() {
        // Flat, 6 % down (gravity 0.59 against 0.15 of rolling resistance),
        // 6 % up.
        for c_off in [0.15, 0.15 - 0.59, 0.15 + 0.59] {
            let (min_gap, gap, rolled, state) = drive_to_stop(c_off, None);
            assert!(min_gap > 2.8, "{c_off}: closest {min_gap}");
            assert!((gap - 3.0).abs() < 0.15, "{c_off}: stopped at {gap}");
            assert!(rolled <= 0.05, "{c_off}: rolled {rolled} m after the stop");
            assert_eq!(state, CtrlState::Holding, "{c_off}");
        }
    }

    #[test]
    fn the_feedforward_reads_the_pattern_ahead_by_the_preview() {
        // Two controllers with no network, driven alike along the pattern:
        // with the preview, the model's current is the one for G_d
        // `ff_preview_s` later, so it starts to rise that much earlier.
        let run = |preview: f64| {
            let cfg = ControllerConfig {
                ff_preview_s: preview,
                ..ControllerConfig::default()
            };
            let mut c = Controller::with_network(cfg, Network::zeros());
            let (mut first_rise, mut i_coast) = (None, None);
            let (mut x, mut v) = (0.0, V0);
            for k in 0..60 {
                let o = c.step(&inputs(v, 43.0 - x), DT);
                if o.state == CtrlState::Braking {
                    let i0 = *i_coast.get_or_insert(o.i_ff_a);
                    if first_rise.is_none() && o.i_ff_a > i0 + 1e-3 {
                        first_rise = Some(k);
                    }
                    // Follow the pattern exactly.
                    v = o.v_des_mps;
                }
                x += v * DT;
            }
            first_rise
        };
        let (late, early) = (run(0.0), run(0.2));
        assert!(
            matches!((late, early), (Some(l), Some(e)) if l == e + 2),
            "{late:?} {early:?}"
        );
    }

    #[test]
    fn the_network_adds_nothing_where_the_pattern_asks_no_deceleration() {
        // A network with F = -0.5 A everywhere (an offset learned under a
        // wrong brake prior): in T0 (G_d = 0) the feedforward is the brake
        // model's current alone, so the onset is not delayed.
        let mut net = Network::zeros();
        net.b2 = -0.5 / ControllerConfig::default().network.output_scale_a;
        let mut c = Controller::with_network(ControllerConfig::default(), net);
        let mut m = Controller::with_network(ControllerConfig::default(), Network::zeros());
        for k in 0..3 {
            let i = inputs(V0, 43.0 - V0 * DT * f64::from(k));
            let (o, z) = (c.step(&i, DT), m.step(&i, DT));
            if o.state == CtrlState::Braking {
                assert_eq!(o.a_des_mps2, 0.0);
                assert!(
                    (o.i_ff_a - z.i_ff_a).abs() < 1e-12,
                    "{} {}",
                    o.i_ff_a,
                    z.i_ff_a
                );
            }
        }
        assert!(c.feedforward_a(&PatternPoint::default()) < -0.4);
    }

    #[test]
    fn a_car_slower_than_the_pattern_follows_it_scaled_and_never_scaled_up() {
        let mut c = Controller::with_network(ControllerConfig::default(), Network::zeros());
        let (mut x, mut v) = (0.0, V0);
        let mut last = None;
        for k in 0..40 {
            let o = c.step(&inputs(v, 43.0 - x), DT);
            if o.state == CtrlState::Braking {
                // Within the slack: followed as it is.
                if k < 10 {
                    assert_eq!(o.gap.v_scale, 1.0);
                }
                if let Some(scale) = last {
                    // Scaled down to the car plus the slack, never up.
                    assert!(o.gap.v_scale <= scale);
                    if k == 11 {
                        assert!(o.gap.v_scale < 1.0);
                        assert!((o.v_des_mps - (v + V_SCALE_SLACK_MPS)).abs() < 1e-9);
                    }
                }
                // From cycle 10 the car is 1 m/s slower than asked, then
                // speeds back up to the pattern from cycle 20.
                v = if (10..20).contains(&k) {
                    o.v_des_mps / o.gap.v_scale - 1.0
                } else {
                    o.v_des_mps / o.gap.v_scale
                };
                last = Some(o.gap.v_scale);
            }
            x += v * DT;
        }
        assert!(last.is_some_and(|scale| scale < 1.0));
    }

    #[test]
    fn a_stop_point_that_moves_once_braking_is_re_planned_continuously() {
        // A lead 30 m ahead at our 12 m/s brakes at 1.5 m/s^2, then from
        // 3 s at 2.0: its stop point comes closer while we are braking.
        // The car follows the pattern exactly.
        let mut c = Controller::with_network(ControllerConfig::default(), Network::zeros());
        let (mut x, mut v) = (0.0, 12.0);
        let (mut x_lead, mut v_lead) = (30.0, 12.0);
        let mut prev: Option<Outputs> = None;
        let (mut replans, mut worst_pos_error) = (0, 0.0f64);
        for k in 0..150 {
            let t = k as f64 * DT;
            let mut i = inputs(v, x_lead - x);
            i.lead = Some(LeadInput {
                valid: true,
                dist_m: x_lead - x,
                v_rel_mps: v_lead - v,
                wheel_mps: None,
                age_s: 0.0,
            });
            let o = c.step(&i, DT);
            if o.state == CtrlState::Braking {
                if let Some(p) = prev.filter(|p| p.state == CtrlState::Braking) {
                    if o.t_pattern_s < p.t_pattern_s && p.t_pattern_s > 0.0 {
                        replans += 1;
                    }
                    // Continuous through every re-plan.
                    assert!(
                        (o.a_des_mps2 - p.a_des_mps2).abs() < 0.35,
                        "{t}: {p:?} -> {o:?}"
                    );
                    assert!((o.v_des_mps - p.v_des_mps).abs() < 0.5, "{t}");
                }
                if t > 2.0 && v > 1.0 {
                    worst_pos_error = worst_pos_error.max(o.gap.pos_error_m.abs());
                }
                v = o.v_des_mps;
            }
            x += v * DT;
            let a_lead = if t < 3.0 { 1.5 } else { 2.0 };
            v_lead = f64::max(v_lead - a_lead * DT, 0.0);
            x_lead += v_lead * DT;
            prev = Some(o);
        }
        assert!(replans > 0, "never re-planned");
        // The moved point is planned to, not chased by the position term.
        assert!(worst_pos_error < 0.5, "{worst_pos_error}");
        assert!(
            (x_lead - x - c.cfg.stop_gap_m).abs() < 0.5,
            "{}",
            x_lead - x
        );
    }

    #[test]
    fn the_law_s_command_is_ramped_over_the_period_and_nothing_else_is() {
        // Following the pattern: over the cycle's period.
        let mut c = Controller::new(ControllerConfig::default());
        let o = braking(&mut c);
        assert_eq!((o.request, o.ramp_ms), (true, 100));
        let o = c.step(&inputs(V0, 43.0 - V0 * DT), 0.05);
        assert_eq!(o.ramp_ms, 50);
        // Fault, with the fallback braking: at once.
        let mut i = inputs(V0, 40.0);
        i.wheel_speeds_mps = None;
        let o = c.step(&i, DT);
        assert_eq!((o.state, o.request, o.ramp_ms), (CtrlState::Fault, true, 0));
        // The paper's controller sends steps, as the paper's actuator had.
        let mut c = Controller::new(cfg());
        let o = braking(&mut c);
        assert_eq!((o.request, o.ramp_ms), (true, 0));
    }

    #[test]
    fn with_the_gap_feedback_no_learning_from_a_guarded_command() {
        // 1.5 m/s too fast asks for a step the slew limit cuts: the error
        // answers a command that was not the law's, so no learning step;
        // once the command is the law's own again, learning resumes.
        let mut c = Controller::new(ControllerConfig {
            slew_a_per_s: 2.0,
            ..ControllerConfig::default()
        });
        braking(&mut c);
        let mut x = V0 * DT;
        let mut seen = (false, false);
        for _ in 0..30 {
            let o = c.step(&inputs(V0 + 1.5, 43.0 - x), DT);
            x += (V0 + 1.5) * DT;
            if o.flags.slew_limited || o.flags.saturated {
                assert!(!o.learning, "{:?}", o.flags);
                seen.0 = true;
            } else if o.learning {
                seen.1 = true;
            }
        }
        assert!(seen.0 && seen.1, "{seen:?}");
    }

    #[test]
    fn the_floor_rises_at_a_bounded_jerk_unless_the_brake_is_near_its_capacity() {
        // A weak law (K_p 0.05, no position term) behind a plan of A_max
        // 1.5 m/s^2, the radar suddenly 20 m away (a_req 2.0): the floor
        // engages and the command rises by FLOOR_JERK_MPS3 dt of
        // deceleration a cycle on the strongest brake the model has not
        // ruled out.
        let run = |dist: f64| {
            let cfg = ControllerConfig {
                a_max_mps2: 1.5,
                kp_a_per_mps: 0.05,
                kx_per_s: 0.0,
                ..ControllerConfig::default()
            };
            let mut c = Controller::with_network(cfg, Network::zeros());
            let lead = |x: f64| 43.0 - x;
            let mut o = c.step(&inputs(V0, lead(0.0)), DT);
            assert_eq!(o.state, CtrlState::Armed);
            o = c.step(&inputs(V0, lead(V0 * DT)), DT);
            assert_eq!(o.state, CtrlState::Braking);
            let b = c.brake.decel_per_a_upper();
            let mut prev = o.i_cmd_a;
            let mut steps = Vec::new();
            // A closer radar jump is believed after radar_confirm_s.
            for k in 0..8 {
                o = c.step(&inputs(V0, dist - V0 * DT * f64::from(k)), DT);
                if o.flags.floor_active {
                    steps.push(o.i_cmd_a - prev);
                    // The floor's command is applied at once.
                    assert_eq!(o.ramp_ms, 0);
                }
                prev = o.i_cmd_a;
            }
            assert!(steps.len() >= 4, "{steps:?}");
            (steps, FLOOR_JERK_MPS3 * DT / b, c.cfg.slew_a_per_s * DT)
        };
        // Held at its speed, the car soon needs more than the brake's
        // share: from then on the floor rises as fast as the slew allows.
        let (steps, jerk_step, slew_step) = run(20.0);
        assert!(
            steps[..3].iter().all(|&d| d > 0.0 && d <= 1.01 * jerk_step),
            "{steps:?}"
        );
        assert!(
            steps[3..].iter().any(|&d| (d - slew_step).abs() < 1e-9),
            "{steps:?}"
        );
    }

    #[test]
    fn a_lost_radar_is_carried_on_by_odometry_and_still_stops_short() {
        let mut c = Controller::new(ControllerConfig::default());
        let before = braking(&mut c).gap.est.gap_m;
        let mut i = inputs(V0, 43.0 - V0 * DT);
        i.lead = None;
        let o = c.step(&i, DT);
        assert!(o.flags.radar_odometry && o.gap.est.gap_source == GapSource::Odometry);
        assert!((o.gap.est.gap_m - (before - V0 * DT)).abs() < 1e-9);
        // Lost from 2 s into the stop on: no collision, and no Holding
        // without the radar's evidence of rest.
        let (min_gap, _, rolled, state) = drive_to_stop(0.15, Some(20));
        assert!(min_gap > 0.0 && rolled <= 0.05, "{min_gap} {rolled}");
        assert_eq!(state, CtrlState::Braking);
    }

    #[test]
    fn unsafe_settings_are_refused() {
        for (c, key) in [
            (
                ControllerConfig {
                    stop_confirm_s: 0.0,
                    ..ControllerConfig::default()
                },
                "controller.stop_confirm_s",
            ),
            (
                ControllerConfig {
                    slew_a_per_s: 1e-9,
                    ..ControllerConfig::default()
                },
                "controller.slew_a_per_s",
            ),
            (
                ControllerConfig {
                    kx_per_s: f64::NAN,
                    ..ControllerConfig::default()
                },
                "controller.kx_per_s",
            ),
            (
                ControllerConfig {
                    floor_margin: -1.0,
                    ..ControllerConfig::default()
                },
                "controller.floor_margin",
            ),
        ] {
            let errs = c.validate("controller.").unwrap_err();
            assert!(errs.iter().any(|e| e.key == key), "{key}: {errs:?}");
            assert!(
                errs.iter()
                    .any(|e| e.to_string().contains("must be within"))
            );
        }
    }

    proptest::proptest! {
        /// Whatever arrives, the command stays finite, in [0, i_max], and
        /// moves no faster than the slew limit while requested.
        #[test]
        fn command_stays_in_its_envelope(
            steps in proptest::collection::vec(
                (proptest::option::of(proptest::array::uniform4(proptest::num::f64::ANY)),
                 proptest::option::of((proptest::bool::ANY, proptest::num::f64::ANY, proptest::num::f64::ANY)),
                 proptest::option::of((proptest::bool::ANY, proptest::bool::ANY, proptest::num::f64::ANY)),
                 proptest::num::f64::ANY),
                1..60),
            seed in 0u64..1000,
        ) {
            let config = ControllerConfig { network: crate::NetworkConfig { seed, ..Default::default() }, ..cfg() };
            let mut c = Controller::new(config);
            let mut prev = 0.0f64;
            for (w, l, d, dt) in steps {
                let inp = Inputs {
                    wheel_speeds_mps: w,
                    lead: l.map(|(valid, dist_m, v_rel_mps)| LeadInput { valid, dist_m, v_rel_mps, wheel_mps: None, age_s: 0.0 }),
                    driver: d.map(|(armed, brake_pedal, accel_pedal_pct)| DriverInputs { armed, brake_pedal, accel_pedal_pct }),
                    brake_pressure_pa: None,
                    io_fault: None,
                    rx_rejected: false,
                };
                let o = c.step(&inp, dt);
                proptest::prop_assert!(o.i_cmd_a.is_finite());
                proptest::prop_assert!((0.0..=config.i_max_a).contains(&o.i_cmd_a));
                let dt_used = if dt.is_finite() { dt.clamp(0.0, 1.0) } else { 0.0 };
                if o.request {
                    proptest::prop_assert!((o.i_cmd_a - prev).abs() <= config.slew_a_per_s * dt_used + 1e-9);
                    prev = o.i_cmd_a;
                } else {
                    proptest::prop_assert!(o.i_cmd_a == 0.0);
                    prev = 0.0;
                }
                proptest::prop_assert!(c.network().is_finite());
            }
        }
    }
}
