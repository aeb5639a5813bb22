//! The controller: supervisor state machine, feedback-error learning
//! (eqns 1-2) and the output guard, as one pure `step`.
//!
//! States: Standby (driver in control) -> Armed (waiting for a stopped lead
//! vehicle within planning range) -> Braking (following the minimum-jerk
//! pattern planned from the measured speed and the lead distance minus the
//! stop gap) -> Holding (stopped, holding the car on a grade). The brake or
//! accelerator pedal, or disarming, hands control back to the driver from any
//! state. Fault is entered on lost inputs, an infeasible stop or an I/O fault
//! reported by the caller; a fault entered while the controller was braking
//! commands the fallback current until the driver takes over, one entered
//! while it was not braking clears with its cause.

use can_defs::{CtrlState, FaultCode};
use nalgebra::Vector2;

use crate::config::{ControlLaw, ControllerConfig};
use crate::network::Network;
use crate::pattern::{Pattern, PatternError, PatternPoint};

/// The lead object as the radar reports it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LeadInput {
    /// The radar tracks an object.
    pub valid: bool,
    /// Distance to it, m.
    pub dist_m: f64,
    /// Its speed minus ours, m/s.
    pub v_rel_mps: f64,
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
    /// Measured brake pressure, Pa (logged, not used by the control law).
    pub brake_pressure_pa: Option<f64>,
    /// A fault the I/O layer found (bus-off, interface down); `None` if none.
    pub io_fault: Option<FaultCode>,
}

/// Conditions of one cycle's output, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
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
    /// An input was present but not finite or out of range, and was ignored.
    pub input_rejected: bool,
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
    /// Feedforward term `F(V_d, G_d; W)`, A.
    pub i_ff_a: f64,
    /// Feedback term `I_fb = K_p (V_v - V_d)`, A.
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
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Plan {
    pattern: Pattern,
    t_s: f64,
    stopped_s: f64,
    /// PID baseline: the integral of the velocity error, m, and the last error.
    e_int_m: f64,
    e_prev_mps: Option<f64>,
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
    i_prev_a: f64,
    updates: u64,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl Controller {
    /// A controller in Standby with freshly initialised weights. The
    /// configuration is used as given; callers validate it first.
    pub fn new(cfg: ControllerConfig) -> Self {
        Self::with_network(cfg, Network::random(cfg.network.seed))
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
    pub fn pattern(&self) -> Option<&Pattern> {
        self.plan.as_ref().map(|p| &p.pattern)
    }

    /// Back to Standby with the command released, keeping the weights and
    /// the count of updates.
    pub fn reset(&mut self) {
        let updates = self.updates;
        *self = Self::with_network(self.cfg, self.net);
        self.updates = updates;
    }

    fn normalise(&self, p: &PatternPoint) -> Vector2<f64> {
        let n = &self.cfg.network;
        Vector2::new(
            (p.v_mps / n.v_norm_mps).clamp(0.0, 1.0),
            (p.a_mps2 / n.g_norm_mps2).clamp(0.0, 1.0),
        )
    }

    /// The feedforward current `F(V_d, G_d; W)` for a pattern point, A.
    pub fn feedforward_a(&self, p: &PatternPoint) -> f64 {
        self.cfg.network.output_scale_a * self.net.forward(self.normalise(p)).y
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

    fn plan(&self, v_mps: f64, lead: &LeadInput) -> Result<(Pattern, bool), PatternError> {
        let l_s = lead.dist_m - self.cfg.stop_gap_m;
        if l_s < self.cfg.plan_min_m {
            return Err(PatternError::Infeasible {
                a_max_mps2: self.cfg.a_max_mps2,
                a_required_mps2: f64::INFINITY,
            });
        }
        match Pattern::new(v_mps, self.cfg.a_max_mps2, l_s) {
            Ok(p) => Ok((p, false)),
            Err(PatternError::Infeasible {
                a_required_mps2, ..
            }) if a_required_mps2 <= self.cfg.a_emergency_mps2 => {
                Pattern::new(v_mps, a_required_mps2, l_s).map(|p| (p, true))
            }
            Err(e) => Err(e),
        }
    }

    /// One control cycle of `dt_s` seconds.
    pub fn step(&mut self, inp: &Inputs, dt_s: f64) -> Outputs {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mut flags = Flags::default();

        // Inputs that are present but unusable count as absent.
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
            let ok = !l.valid || (l.dist_m.is_finite() && l.v_rel_mps.is_finite());
            flags.input_rejected |= !ok;
            ok
        });
        let takeover = driver
            .map(|d| !d.armed || d.brake_pedal || d.accel_pedal_pct > self.cfg.accel_override_pct);

        self.transition(v_meas, driver, lead, takeover, inp.io_fault, dt, &mut flags);

        // The command for the state reached.
        let mut out = Outputs {
            state: self.state,
            fault: if self.state == CtrlState::Fault {
                self.fault
            } else {
                FaultCode::None
            },
            request: false,
            i_cmd_a: 0.0,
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
        };
        let target = match self.state {
            CtrlState::Standby | CtrlState::Armed => None,
            CtrlState::Fault => self.fallback.then_some(self.cfg.i_fallback_a),
            CtrlState::Holding => Some(self.cfg.i_hold_a),
            CtrlState::Braking => Some(self.braking(v_meas, dt, &mut out)),
        };
        match target {
            // Released: handed back to the driver, at once.
            None => self.i_prev_a = 0.0,
            Some(i) => {
                out.request = true;
                out.i_cmd_a = self.guard(i, dt, &mut out.flags);
            }
        }
        out.flags.a_max_raised = out.flags.a_max_raised
            || self
                .plan
                .is_some_and(|p| p.pattern.a_max_mps2() > self.cfg.a_max_mps2);
        out
    }

    #[allow(clippy::too_many_arguments)]
    fn transition(
        &mut self,
        v_meas: Option<f64>,
        driver: Option<DriverInputs>,
        lead: Option<LeadInput>,
        takeover: Option<bool>,
        io_fault: Option<FaultCode>,
        dt: f64,
        flags: &mut Flags,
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
                let Some(l) = lead.filter(|l| l.valid) else {
                    return;
                };
                let lead_speed = v + l.v_rel_mps;
                let in_range = l.dist_m - self.cfg.stop_gap_m <= self.cfg.plan_range_m;
                if lead_speed.abs() <= self.cfg.lead_stopped_mps
                    && in_range
                    && v >= self.cfg.v_engage_min_mps
                {
                    match self.plan(v, &l) {
                        Ok((pattern, raised)) => {
                            flags.a_max_raised = raised;
                            self.plan = Some(Plan {
                                pattern,
                                t_s: 0.0,
                                stopped_s: 0.0,
                                e_int_m: 0.0,
                                e_prev_mps: None,
                            });
                            self.state = CtrlState::Braking;
                        }
                        // Moving towards a stopped car that we cannot stop
                        // short of: brake with the fallback all the same.
                        Err(_) => self.enter_fault(FaultCode::PatternInfeasible, true),
                    }
                }
            }
            CtrlState::Braking | CtrlState::Holding => {
                if v_meas.is_none() {
                    return self.enter_fault(FaultCode::WheelSpeedStale, true);
                }
                if driver.is_none() {
                    return self.enter_fault(FaultCode::DriverInputStale, true);
                }
                if self.state == CtrlState::Braking
                    && self.cfg.hold_enabled
                    && let (Some(plan), Some(v)) = (self.plan.as_mut(), v_meas)
                {
                    let done = plan.t_s >= plan.pattern.duration_s();
                    if done && v <= self.cfg.v_stopped_mps {
                        plan.stopped_s += dt;
                    } else {
                        plan.stopped_s = 0.0;
                    }
                    if plan.stopped_s >= self.cfg.stop_confirm_s {
                        self.state = CtrlState::Holding;
                    }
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

    /// Eqns 1-2 for one Braking cycle: returns the unguarded command and
    /// fills in the terms; learns when allowed.
    fn braking(&mut self, v_meas: Option<f64>, dt: f64, out: &mut Outputs) -> f64 {
        let Some(plan) = self.plan else { return 0.0 };
        let p = plan.pattern.at(plan.t_s);
        out.v_des_mps = p.v_mps;
        out.a_des_mps2 = p.a_mps2;
        out.s_des_m = p.s_m;
        out.t_pattern_s = plan.t_s;
        out.a_max_mps2 = plan.pattern.a_max_mps2();
        out.l_s_m = plan.pattern.l_s_m();

        let scale = self.cfg.network.output_scale_a;
        let fw = self.net.forward(self.normalise(&p));
        // Below the sensors' cut-off the reading is 0 whatever the speed:
        // assume the pattern is followed as far as the cut-off allows.
        let below_cutoff = self.cfg.v_sensor_min_mps > 0.0 && v_meas == Some(0.0);
        let v = match v_meas {
            Some(_) if below_cutoff => p.v_mps.min(self.cfg.v_sensor_min_mps),
            Some(v) => v,
            None => p.v_mps,
        };
        let e = v - p.v_mps;
        let mut i_fb = self.cfg.kp_a_per_mps * e;
        let i_ff = match self.cfg.law {
            ControlLaw::Fel => match finite(scale * fw.y) {
                Some(i) => i,
                None => {
                    out.flags.nan_fallback = true;
                    0.0
                }
            },
            ControlLaw::FeedbackOnly => 0.0,
            ControlLaw::Pid {
                ki_a_per_m,
                kd_a_per_mps2,
            } => {
                if let Some(plan) = self.plan.as_mut() {
                    let de = plan.e_prev_mps.map_or(0.0, |ep| (e - ep) / dt.max(1e-6));
                    let trial = i_fb + ki_a_per_m * (plan.e_int_m + e * dt) + kd_a_per_mps2 * de;
                    // Anti-windup: integrate only while not pushing further
                    // into a saturated command.
                    let saturating =
                        (trial < 0.0 && e < 0.0) || (trial > self.cfg.i_max_a && e > 0.0);
                    if !saturating {
                        plan.e_int_m += e * dt;
                    }
                    plan.e_prev_mps = Some(e);
                    i_fb += ki_a_per_m * plan.e_int_m + kd_a_per_mps2 * de;
                }
                0.0
            }
        };
        let i_fb = finite(i_fb).unwrap_or(0.0);
        out.i_fb_a = i_fb;
        out.i_ff_a = i_ff;
        let raw = i_ff + i_fb;

        // Learning frozen where it would push further into saturation: below
        // 0 the brake cannot release any more, above i_max it cannot press
        // harder (the paper's unstable "negative pressure" learning).
        let pushes_into_saturation =
            (raw < 0.0 && i_fb < 0.0) || (raw > self.cfg.i_max_a && i_fb > 0.0);
        let may_learn = self.cfg.learning
            && self.cfg.law == ControlLaw::Fel
            && !out.flags.nan_fallback
            && !pushes_into_saturation
            && !below_cutoff
            && self.cfg.eta > 0.0;
        if may_learn {
            let g = self.net.gradient(&fw);
            if self.net.apply(&g, self.cfg.eta * scale * i_fb) {
                out.learning = true;
                self.updates += 1;
            } else {
                out.flags.update_refused = true;
            }
        }
        if let Some(plan) = self.plan.as_mut() {
            plan.t_s += dt;
        }
        raw
    }

    /// Clamp to [0, i_max], then limit the slew rate; never NaN.
    fn guard(&mut self, i_a: f64, dt: f64, flags: &mut Flags) -> f64 {
        let i = if i_a.is_finite() { i_a } else { 0.0 };
        let clamped = i.clamp(0.0, self.cfg.i_max_a);
        flags.saturated |= clamped != i;
        let max_step = self.cfg.slew_a_per_s * dt;
        let limited = clamped.clamp(self.i_prev_a - max_step, self.i_prev_a + max_step);
        flags.slew_limited |= limited != clamped;
        self.i_prev_a = limited;
        limited
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const V0: f64 = 30.0 / 3.6;
    const DT: f64 = 0.1;

    fn cfg() -> ControllerConfig {
        ControllerConfig::default()
    }

    fn inputs(v: f64, dist: f64) -> Inputs {
        Inputs {
            wheel_speeds_mps: Some([v; 4]),
            lead: Some(LeadInput {
                valid: true,
                dist_m: dist,
                v_rel_mps: -v,
            }),
            driver: Some(DriverInputs {
                armed: true,
                ..Default::default()
            }),
            brake_pressure_pa: None,
            io_fault: None,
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
        });
        assert_eq!(c.step(&i, DT).state, CtrlState::Armed);
        // In range but not tracked: keep waiting.
        i.lead = Some(LeadInput {
            valid: false,
            dist_m: 40.0,
            v_rel_mps: -V0,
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

        let (ki, kd) = (2.0, 0.0);
        let mut c = Controller::new(ControllerConfig {
            law: ControlLaw::Pid {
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
        let e = fb[1] - fb[0];
        assert!((e - ki * 0.1 * DT).abs() < 0.02, "integral step {e}");
        // Bad gains are refused by validation.
        let bad = ControllerConfig {
            law: ControlLaw::Pid {
                ki_a_per_m: f64::NAN,
                kd_a_per_mps2: -1.0,
            },
            ..cfg()
        };
        let errs = bad.validate("controller.").unwrap_err();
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
                    lead: l.map(|(valid, dist_m, v_rel_mps)| LeadInput { valid, dist_m, v_rel_mps }),
                    driver: d.map(|(armed, brake_pedal, accel_pedal_pct)| DriverInputs { armed, brake_pedal, accel_pedal_pct }),
                    brake_pressure_pa: None,
                    io_fault: None,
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
