//! The identification run: a fixed program of solenoid currents that
//! felbrake sends in place of its control law, so that the actuator's
//! response (dead time, the time constants of building and releasing
//! pressure, the dead band, the hysteresis loop of the paper's Figure 13,
//! the static gain) can be fitted from the log (`felbrake-lab identify`).
//!
//! The program runs with the car standing: pressure builds the same way
//! at rest, the brake then only holds the car, and no road, lead or speed
//! is needed. It advances only while the driver has armed felbrake, does
//! not press the brake pedal or the accelerator beyond the override, and
//! the car stands (the mean wheel speed fresh and below
//! [`STANDSTILL_MPS`]); otherwise the command is released at once and the
//! program waits where it was. The guard's clamp to `i_max` and its slew
//! limit apply as to the law's commands.
//!
//! The program, 74 s: two slow triangles (0 to 1.6 A and back over 16 s,
//! 0 to 1.2 A over 24 s) trace both branches of the loop; steps from zero
//! show the dead time through the dead band; a staircase with reversals
//! shows the lags at several pressures, rising and falling.

use can_defs::{CtrlState, FaultCode};

use crate::supervisor::{Flags, GapTerms, Inputs, Outputs};

/// The car counts as standing below this mean wheel speed, m/s (1 km/h).
pub const STANDSTILL_MPS: f64 = 1.0 / 3.6;

/// One piece of the program: from `from_a` to `to_a` over `dur_s`, in a
/// straight line (`ramp`) or at once and held.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    dur_s: f64,
    from_a: f64,
    to_a: f64,
    ramp: bool,
}

const fn hold(dur_s: f64, i_a: f64) -> Piece {
    Piece {
        dur_s,
        from_a: i_a,
        to_a: i_a,
        ramp: false,
    }
}

const fn ramp(dur_s: f64, from_a: f64, to_a: f64) -> Piece {
    Piece {
        dur_s,
        from_a,
        to_a,
        ramp: true,
    }
}

const PROGRAM: [Piece; 23] = [
    hold(2.0, 0.0),
    ramp(8.0, 0.0, 1.6),
    ramp(8.0, 1.6, 0.0),
    hold(2.0, 0.0),
    hold(2.0, 0.8),
    hold(2.0, 0.0),
    hold(2.0, 1.2),
    hold(2.0, 0.0),
    hold(1.5, 0.6),
    hold(1.5, 1.0),
    hold(1.5, 0.8),
    hold(1.5, 1.3),
    hold(1.5, 0.9),
    hold(1.5, 1.5),
    hold(1.5, 1.1),
    hold(1.5, 0.7),
    hold(1.5, 1.2),
    hold(1.5, 0.5),
    hold(2.0, 0.0),
    ramp(12.0, 0.0, 1.2),
    ramp(12.0, 1.2, 0.0),
    hold(2.0, 0.0),
    hold(3.0, 0.0),
];

/// The program's length, s, when nothing interrupts it.
pub fn program_s() -> f64 {
    PROGRAM.iter().map(|p| p.dur_s).sum()
}

/// The program's current `t_s` into it, and whether it is a ramp there;
/// `None` past its end.
fn at(t_s: f64) -> Option<(f64, bool)> {
    let mut start = 0.0;
    for p in &PROGRAM {
        if t_s < start + p.dur_s {
            let u = (t_s - start) / p.dur_s;
            return Some((p.from_a + u * (p.to_a - p.from_a), p.ramp));
        }
        start += p.dur_s;
    }
    None
}

/// The identification run's state: where in the program it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Excitation {
    i_max_a: f64,
    slew_a_per_s: f64,
    accel_override_pct: f64,
    t_s: f64,
    i_prev_a: f64,
    /// Times the program was interrupted (released while it ran).
    interruptions: u32,
    running: bool,
}

impl Excitation {
    /// A run from the program's start, within the controller's current
    /// limit, slew limit and accelerator override.
    pub fn new(i_max_a: f64, slew_a_per_s: f64, accel_override_pct: f64) -> Self {
        Self {
            i_max_a,
            slew_a_per_s,
            accel_override_pct,
            t_s: 0.0,
            i_prev_a: 0.0,
            interruptions: 0,
            running: false,
        }
    }

    /// The whole program has run.
    pub fn done(&self) -> bool {
        at(self.t_s).is_none()
    }

    /// Time into the program, s.
    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// Times the driver or the car interrupted the program.
    pub fn interruptions(&self) -> u32 {
        self.interruptions
    }

    /// May the program command now: armed, no pedal, no accelerator, the
    /// car standing and every one of these known.
    fn permitted(&self, inp: &Inputs) -> bool {
        let driver_ok = inp.driver.is_some_and(|d| {
            d.armed
                && !d.brake_pedal
                && d.accel_pedal_pct.is_finite()
                && d.accel_pedal_pct <= self.accel_override_pct
        });
        let standing = inp.wheel_speeds_mps.is_some_and(|w| {
            w.iter().all(|v| v.is_finite()) && w.iter().sum::<f64>() / 4.0 < STANDSTILL_MPS
        });
        driver_ok && standing && inp.io_fault.is_none()
    }

    /// One cycle, `dt_s` after the previous: the command and what the
    /// status frame and the log show of it.
    pub fn step(&mut self, inp: &Inputs, dt_s: f64) -> Outputs {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let v_meas = inp
            .wheel_speeds_mps
            .map_or(f64::NAN, |w| w.iter().sum::<f64>() / 4.0);
        let mut flags = Flags {
            input_rejected: inp.rx_rejected,
            ..Flags::default()
        };
        let permitted = self.permitted(inp);
        let target = if permitted { at(self.t_s) } else { None };
        if self.running && target.is_none() && !self.done() {
            self.interruptions += 1;
        }
        self.running = target.is_some();
        let (request, i_cmd_a, ramp_ms) = match target {
            Some((i, is_ramp)) => {
                let i = crate::guard::guard(
                    i,
                    self.i_prev_a,
                    self.i_max_a,
                    self.slew_a_per_s,
                    dt,
                    &mut flags,
                );
                self.t_s += dt;
                // A ramp is sent as a straight line over the period, a
                // step at once: the edges are what show the dead time.
                let ramp_ms = if is_ramp {
                    (dt * 1000.0).round().clamp(0.0, 250.0) as u8
                } else {
                    0
                };
                (true, i, ramp_ms)
            }
            None => (false, 0.0, 0),
        };
        self.i_prev_a = i_cmd_a;
        let armed = inp.driver.is_some_and(|d| d.armed);
        Outputs {
            state: if request {
                CtrlState::Braking
            } else if armed {
                CtrlState::Armed
            } else {
                CtrlState::Standby
            },
            fault: FaultCode::None,
            request,
            i_cmd_a,
            ramp_ms,
            i_ff_a: i_cmd_a,
            i_fb_a: 0.0,
            v_meas_mps: v_meas,
            v_des_mps: 0.0,
            a_des_mps2: 0.0,
            s_des_m: 0.0,
            t_pattern_s: self.t_s,
            a_max_mps2: 0.0,
            l_s_m: 0.0,
            learning: false,
            flags,
            gap: GapTerms::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervisor::DriverInputs;

    fn inputs(armed: bool, v_mps: f64) -> Inputs {
        Inputs {
            wheel_speeds_mps: Some([v_mps; 4]),
            lead: None,
            driver: Some(DriverInputs {
                armed,
                brake_pedal: false,
                accel_pedal_pct: 0.0,
            }),
            brake_pressure_pa: None,
            io_fault: None,
            rx_rejected: false,
        }
    }

    #[test]
    fn runs_the_whole_program_within_the_limits() {
        let mut x = Excitation::new(2.0, 8.0, 5.0);
        let mut peak = 0.0_f64;
        let mut cycles = 0;
        let mut prev = 0.0;
        while !x.done() {
            let o = x.step(&inputs(true, 0.0), 0.1);
            assert!(o.request && o.i_cmd_a >= 0.0 && o.i_cmd_a <= 2.0);
            assert!((o.i_cmd_a - prev).abs() <= 0.8 + 1e-12);
            prev = o.i_cmd_a;
            peak = peak.max(o.i_cmd_a);
            cycles += 1;
            assert!(cycles < 2000);
        }
        assert_eq!(cycles, (program_s() / 0.1).round() as usize);
        // The module doc, the --identify help and the README say 74 s.
        assert!((program_s() - 74.0).abs() < 1e-9);
        assert!((peak - 1.6).abs() < 0.05);
        let o = x.step(&inputs(true, 0.0), 0.1);
        assert!(!o.request && o.state == CtrlState::Armed);
        assert_eq!(x.interruptions(), 0);
    }

    #[test]
    fn a_tight_current_limit_clamps_the_program() {
        let mut x = Excitation::new(1.0, 8.0, 5.0);
        while !x.done() {
            let o = x.step(&inputs(true, 0.0), 0.1);
            assert!(o.i_cmd_a <= 1.0);
        }
    }

    #[test]
    fn waits_while_disarmed_moving_pedalled_or_blind() {
        let mut x = Excitation::new(2.0, 8.0, 5.0);
        for _ in 0..30 {
            x.step(&inputs(true, 0.0), 0.1);
        }
        let t = x.t_s();
        let mut pedal = inputs(true, 0.0);
        if let Some(d) = pedal.driver.as_mut() {
            d.brake_pedal = true;
        }
        let mut accel = inputs(true, 0.0);
        if let Some(d) = accel.driver.as_mut() {
            d.accel_pedal_pct = 20.0;
        }
        let mut blind = inputs(true, 0.0);
        blind.wheel_speeds_mps = None;
        for inp in [inputs(false, 0.0), inputs(true, 2.0), pedal, accel, blind] {
            let o = x.step(&inp, 0.1);
            assert!(!o.request && o.i_cmd_a == 0.0);
            assert_eq!(x.t_s(), t);
        }
        assert_eq!(x.interruptions(), 1);
        let o = x.step(&inputs(true, 0.0), 0.1);
        assert!(o.request);
        assert!(x.t_s() > t);
    }

    #[test]
    fn steps_are_sent_at_once_and_ramps_over_the_period() {
        let mut x = Excitation::new(2.0, 8.0, 5.0);
        // 2 s of rest, then the first ramp.
        for _ in 0..20 {
            assert_eq!(x.step(&inputs(true, 0.0), 0.1).ramp_ms, 0);
        }
        assert_eq!(x.step(&inputs(true, 0.0), 0.1).ramp_ms, 100);
    }
}
