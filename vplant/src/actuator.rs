//! The brake actuator: solenoid current in, brake pressure out (paper,
//! section 2.1 and Figure 13).
//!
//! A play (backlash) operator of width `hysteresis_a` makes the rising and
//! falling branches of the static current-pressure curve differ, as in
//! Figure 13; below `i_dead_a` on the rising branch no pressure builds (the
//! dead band); a pure dead time and a first-order lag (different time
//! constants for building and releasing pressure) follow.

use serde::{Deserialize, Serialize};

/// Actuator parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorParams {
    /// Current below which no pressure builds, A (centre of the loop).
    pub i_dead_a: f64,
    /// Full width of the hysteresis loop, A.
    pub hysteresis_a: f64,
    /// Static pressure per A above the dead band, Pa/A.
    pub gain_pa_per_a: f64,
    /// Largest pressure, Pa.
    pub p_max_pa: f64,
    /// Time constant of building pressure, s.
    pub tau_rise_s: f64,
    /// Time constant of releasing pressure, s.
    pub tau_fall_s: f64,
    /// Dead time between current and pressure, s.
    pub dead_time_s: f64,
}

impl Default for ActuatorParams {
    fn default() -> Self {
        Self {
            i_dead_a: 0.2,
            hysteresis_a: 0.2,
            gain_pa_per_a: 3.0e6,
            p_max_pa: 10.0e6,
            tau_rise_s: 0.08,
            tau_fall_s: 0.06,
            dead_time_s: 0.03,
        }
    }
}

impl ActuatorParams {
    /// The static (steady-state) pressure of the branch selected by the play
    /// state `i_play_a`.
    fn static_pressure(&self, i_play_a: f64) -> f64 {
        (self.gain_pa_per_a * (i_play_a - self.i_dead_a)).clamp(0.0, self.p_max_pa)
    }

    /// The steady pressure a current `i_a` builds from below (the rising
    /// branch), Pa.
    pub fn rising_pressure_pa(&self, i_a: f64) -> f64 {
        self.static_pressure(i_a - self.hysteresis_a / 2.0)
    }
}

/// The actuator's state.
#[derive(Debug, Clone)]
pub struct Actuator {
    params: ActuatorParams,
    /// Output of the play operator, A.
    i_play_a: f64,
    /// Static pressures waiting out the dead time (ring buffer).
    delay: Vec<f64>,
    head: usize,
    p_pa: f64,
    /// Pressure actually built is scaled by this (1: healthy; 0: fails to build).
    efficiency: f64,
}

impl Actuator {
    /// An actuator at rest, for a fixed step of `dt_s`.
    pub fn new(params: ActuatorParams, dt_s: f64) -> Self {
        let steps = if dt_s > 0.0 {
            (params.dead_time_s.max(0.0) / dt_s).round() as usize
        } else {
            0
        };
        Self {
            params,
            i_play_a: -params.hysteresis_a / 2.0,
            delay: vec![0.0; steps.max(1)],
            head: 0,
            p_pa: 0.0,
            efficiency: 1.0,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &ActuatorParams {
        &self.params
    }

    /// Current pressure, Pa.
    pub fn pressure_pa(&self) -> f64 {
        self.p_pa
    }

    /// Scales the pressure the actuator can build (fault injection).
    pub fn set_efficiency(&mut self, e: f64) {
        self.efficiency = if e.is_finite() {
            e.clamp(0.0, 1.0)
        } else {
            0.0
        };
    }

    /// The static pressure the rising or falling branch gives for `i_a`,
    /// after the play operator has moved; exposed for tests of the loop.
    pub fn static_step(&mut self, i_a: f64) -> f64 {
        let i = if i_a.is_finite() { i_a.max(0.0) } else { 0.0 };
        let half = self.params.hysteresis_a / 2.0;
        if i > self.i_play_a + half {
            self.i_play_a = i - half;
        } else if i < self.i_play_a - half {
            self.i_play_a = i + half;
        }
        self.params.static_pressure(self.i_play_a)
    }

    /// Advances by `dt_s` with solenoid current `i_a`; returns the pressure, Pa.
    pub fn step(&mut self, i_a: f64, dt_s: f64) -> f64 {
        let target = self.static_step(i_a) * self.efficiency;
        // Dead time: what went in `delay.len()` steps ago comes out now.
        let delayed = if self.params.dead_time_s > 0.0 {
            let out = self.delay[self.head];
            self.delay[self.head] = target;
            self.head = (self.head + 1) % self.delay.len();
            out
        } else {
            target
        };
        let tau = if delayed > self.p_pa {
            self.params.tau_rise_s
        } else {
            self.params.tau_fall_s
        };
        // Exact discretisation of the first-order lag (libm's exp, the
        // same bits on every CPU, like the controller's: the experiments'
        // figures do not depend on the machine).
        let k = if tau > 0.0 {
            1.0 - libm::exp(-dt_s / tau)
        } else {
            1.0
        };
        self.p_pa += k * (delayed - self.p_pa);
        self.p_pa
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Figure 13's shape: the falling branch lies above the rising one by the
    /// loop width, both share the slope, and no pressure builds in the dead band.
    #[test]
    fn hysteresis_loop_has_the_right_shape() {
        let p = ActuatorParams::default();
        let mut a = Actuator::new(p, 0.001);
        let sweep: Vec<f64> = (0..=200).map(|k| f64::from(k) * 0.01).collect();
        let rising: Vec<f64> = sweep.iter().map(|&i| a.static_step(i)).collect();
        let falling: Vec<f64> = sweep.iter().rev().map(|&i| a.static_step(i)).collect();
        let falling: Vec<f64> = falling.into_iter().rev().collect();
        let half = p.hysteresis_a / 2.0;
        for (k, &i) in sweep.iter().enumerate() {
            let up = p.static_pressure(i - half);
            let down = p.static_pressure(i + half);
            assert!((rising[k] - up).abs() < 1e-6, "rising at {i}");
            // Past the top of the sweep the falling branch first runs flat
            // across the loop, then follows its curve.
            if i <= 2.0 - p.hysteresis_a {
                assert!((falling[k] - down).abs() < 1e-6, "falling at {i}");
            }
            assert!(falling[k] >= rising[k]);
        }
        // Dead band on the way up: nothing until i_dead + half.
        assert_eq!(rising[30], 0.0);
        assert!(rising[31] > 0.0);
        // Between the branches, the loop is as wide as the hysteresis: at
        // 1.0 A the falling branch is 0.2 A * 3 MPa/A = 0.6 MPa higher.
        assert!((falling[100] - rising[100] - 0.6e6).abs() < 1.0);
        // A reversal inside the loop holds the pressure (the flat part).
        let mut b = Actuator::new(p, 0.001);
        let top = b.static_step(1.5);
        assert!((b.static_step(1.45) - top).abs() < 1e-9);
        assert!(
            (b.static_step(1.31) - top).abs() < 1e-9,
            "still inside the loop"
        );
        assert!(b.static_step(1.25) < top);
    }

    #[test]
    fn dead_time_then_first_order_lag() {
        let p = ActuatorParams::default();
        let mut a = Actuator::new(p, 0.001);
        let target = p.static_pressure(1.0 - p.hysteresis_a / 2.0);
        let mut trace = Vec::new();
        for _ in 0..500 {
            trace.push(a.step(1.0, 0.001));
        }
        assert!(trace[..30].iter().all(|&x| x == 0.0), "30 ms dead time");
        assert!(trace[31] > 0.0);
        // One time constant after the dead time: 63 % of the way.
        let at_tau = trace[30 + 80];
        assert!(
            (at_tau / target - 0.632).abs() < 0.02,
            "{}",
            at_tau / target
        );
        assert!((trace[499] / target - 1.0).abs() < 0.01);
        // A failed actuator builds nothing.
        let mut f = Actuator::new(p, 0.001);
        f.set_efficiency(0.0);
        assert!((0..300).all(|_| f.step(2.0, 0.001) == 0.0));
    }
}
