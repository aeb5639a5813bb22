//! The actuator model that identification fits: the applied current
//! delayed by a dead time, through a play operator (the hysteresis loop of
//! the paper's Figure 13) and a dead band, times a static gain, through a
//! first-order lag whose time constant differs for building and releasing
//! pressure.
//!
//! The dead time, the play and the dead band are each rate-independent or a
//! pure shift, so their order does not change the output: the delay is
//! applied to the input, with linear interpolation between the 1 ms steps,
//! so that the fit's error is continuous in the dead time. The gain scales
//! the whole response (the lag's choice of time constant compares two
//! values that both scale with it), so it is solved in closed form for the
//! other five (`unit_response`, then least squares).

/// The model's step, s.
pub const DT_S: f64 = 1e-3;

/// The five shape parameters; the gain is the sixth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Shape {
    /// Centre of the dead band, A: pressure builds above `centre + width/2`
    /// on the rising branch, lasts down to `centre - width/2` falling.
    pub centre_a: f64,
    /// Full width of the hysteresis loop, A.
    pub width_a: f64,
    /// Dead time, s.
    pub dead_time_s: f64,
    /// Time constant of building pressure, s.
    pub tau_rise_s: f64,
    /// Time constant of releasing pressure, s.
    pub tau_fall_s: f64,
}

/// The applied current on the model's grid from `t0_s`, A.
#[derive(Debug, Clone)]
pub struct CurrentTrace {
    /// Time of the first step, s.
    pub t0_s: f64,
    /// One value per `DT_S`.
    pub i_a: Vec<f64>,
}

/// The lag's state at `DT_S` steps for a unit gain (pressure per A above
/// the dead band), from rest.
pub fn unit_response(shape: &Shape, input: &CurrentTrace, out: &mut Vec<f64>) {
    out.clear();
    let half = shape.width_a / 2.0;
    let kr = 1.0 - (-DT_S / shape.tau_rise_s.max(1e-4)).exp();
    let kf = 1.0 - (-DT_S / shape.tau_fall_s.max(1e-4)).exp();
    let mut play = -half;
    let mut x = 0.0;
    // The delay in steps, whole and fractional: the delayed input is the
    // same blend of two neighbouring steps everywhere.
    let d = shape.dead_time_s.max(0.0) / DT_S;
    let (m, frac) = (d.floor() as usize, d - d.floor());
    let i = &input.i_a;
    let at = |k: usize| if k < i.len() { i[k] } else { 0.0 };
    for n in 0..i.len() {
        let u = match n.checked_sub(m) {
            Some(k) => {
                let older = k.checked_sub(1).map_or(0.0, at);
                ((1.0 - frac) * at(k) + frac * older).max(0.0)
            }
            None => 0.0,
        };
        if u > play + half {
            play = u - half;
        } else if u < play - half {
            play = u + half;
        }
        let s = (play - shape.centre_a).max(0.0);
        let k = if s > x { kr } else { kf };
        x += k * (s - x);
        out.push(x);
    }
}

/// The grid's value at `t_s`, linear between steps.
pub fn sample(trace: &[f64], t0_s: f64, t_s: f64) -> f64 {
    let x = ((t_s - t0_s) / DT_S).max(0.0);
    let k = x.floor() as usize;
    match (trace.get(k), trace.get(k + 1)) {
        (Some(a), Some(b)) => a + (x - k as f64) * (b - a),
        (Some(a), None) => *a,
        _ => trace.last().copied().unwrap_or(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(f: impl Fn(f64) -> f64, len_s: f64) -> CurrentTrace {
        let n = (len_s / DT_S) as usize;
        CurrentTrace {
            t0_s: 0.0,
            i_a: (0..n).map(|k| f(k as f64 * DT_S)).collect(),
        }
    }

    #[test]
    fn a_step_waits_out_the_dead_time_then_rises_with_its_lag() {
        let shape = Shape {
            centre_a: 0.2,
            width_a: 0.2,
            dead_time_s: 0.05,
            tau_rise_s: 0.1,
            tau_fall_s: 0.1,
        };
        let input = trace(|t| if t >= 0.1 { 1.0 } else { 0.0 }, 2.0);
        let mut y = Vec::new();
        unit_response(&shape, &input, &mut y);
        assert!(sample(&y, 0.0, 0.149) < 1e-9);
        // One time constant after the delayed step: 63 % of 1.0 - 0.1 - 0.2.
        let at_tau = sample(&y, 0.0, 0.25);
        assert!((at_tau - 0.7 * 0.632).abs() < 0.01, "{at_tau}");
        assert!((sample(&y, 0.0, 1.9) - 0.7).abs() < 1e-6);
    }

    #[test]
    fn the_loop_has_two_branches() {
        let shape = Shape {
            centre_a: 0.3,
            width_a: 0.2,
            dead_time_s: 0.0,
            tau_rise_s: 0.001,
            tau_fall_s: 0.001,
        };
        // Up to 1.0 A and down to 0.6 A, slowly.
        let input = trace(
            |t| {
                if t < 10.0 {
                    t / 10.0
                } else {
                    1.0 - (t - 10.0) / 25.0
                }
            },
            20.0,
        );
        let mut y = Vec::new();
        unit_response(&shape, &input, &mut y);
        // Rising at 0.7 A: 0.7 - 0.1 - 0.3; falling at 0.7 A (t = 17.5):
        // still at the peak's play until 0.8 A, then 0.7 + 0.1 - 0.3.
        assert!((sample(&y, 0.0, 7.0) - 0.3).abs() < 0.01);
        assert!((sample(&y, 0.0, 17.5) - 0.5).abs() < 0.01);
    }
}
