//! The desired pattern of the minimum-jerk criterion (paper, appendix,
//! eqns A5-A20).
//!
//! Three periods: a constant speed `V_in` for `T0` (A18-A19), then the
//! deceleration rises as a cubic from 0 to `A_max` over `T1` (A5), and falls
//! back to 0 over another `T1` (A12), where the car reaches rest exactly at
//! the travel distance `L_s`. `T1 = V_in / A_max` (A16) and
//! `T0 = L_s / V_in - V_in / A_max` (A19), which needs
//! `A_max >= V_in^2 / L_s` (A20).
//!
//! Deceleration is positive here, as in the paper.

/// Why a pattern cannot be planned.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PatternError {
    /// An input is NaN, infinite, zero or negative.
    #[error("{what} must be finite and positive, got {value}")]
    BadInput {
        /// Which input.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// `A_max < V_in^2 / L_s` (A20): the car cannot stop within `L_s`.
    #[error(
        "infeasible: A_max {a_max_mps2} m/s^2 is below V_in^2/L_s = {a_required_mps2} m/s^2 (A20)"
    )]
    Infeasible {
        /// The maximum deceleration given.
        a_max_mps2: f64,
        /// The least maximum deceleration that stops within `L_s`.
        a_required_mps2: f64,
    },
}

/// One point of the desired pattern.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PatternPoint {
    /// Desired velocity `V_d`, m/s.
    pub v_mps: f64,
    /// Desired deceleration `G_d`, m/s^2 (positive while slowing).
    pub a_mps2: f64,
    /// Distance travelled since the start of the pattern, m.
    pub s_m: f64,
}

/// A planned minimum-jerk stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pattern {
    v_in_mps: f64,
    a_max_mps2: f64,
    l_s_m: f64,
    t0_s: f64,
    t1_s: f64,
}

fn positive(what: &'static str, value: f64) -> Result<f64, PatternError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(PatternError::BadInput { what, value })
    }
}

impl Pattern {
    /// The least `A_max` that stops from `v_in_mps` within `l_s_m` (A20).
    pub fn required_a_max(v_in_mps: f64, l_s_m: f64) -> f64 {
        v_in_mps * v_in_mps / l_s_m
    }

    /// Plans the stop from initial speed, maximum deceleration and travel
    /// distance.
    pub fn new(v_in_mps: f64, a_max_mps2: f64, l_s_m: f64) -> Result<Self, PatternError> {
        let v_in_mps = positive("V_in", v_in_mps)?;
        let a_max_mps2 = positive("A_max", a_max_mps2)?;
        let l_s_m = positive("L_s", l_s_m)?;
        let t1_s = v_in_mps / a_max_mps2; // A16
        let t0_s = l_s_m / v_in_mps - t1_s; // A19
        // A20, with room for the rounding of an A_max set to exactly V^2/L.
        if t0_s < -1e-9 * t1_s.max(1.0) {
            return Err(PatternError::Infeasible {
                a_max_mps2,
                a_required_mps2: Self::required_a_max(v_in_mps, l_s_m),
            });
        }
        Ok(Self {
            v_in_mps,
            a_max_mps2,
            l_s_m,
            t0_s: t0_s.max(0.0),
            t1_s,
        })
    }

    /// Initial speed, m/s.
    pub fn v_in_mps(&self) -> f64 {
        self.v_in_mps
    }
    /// Maximum deceleration, m/s^2.
    pub fn a_max_mps2(&self) -> f64 {
        self.a_max_mps2
    }
    /// Travel distance to the stop point, m.
    pub fn l_s_m(&self) -> f64 {
        self.l_s_m
    }
    /// Constant-speed period `T0`, s (A19).
    pub fn t0_s(&self) -> f64 {
        self.t0_s
    }
    /// Duration of each deceleration ramp `T1`, s (A16).
    pub fn t1_s(&self) -> f64 {
        self.t1_s
    }
    /// Time at which the car reaches rest, `T0 + 2 T1`, s.
    pub fn duration_s(&self) -> f64 {
        self.t0_s + 2.0 * self.t1_s
    }
    /// The largest jerk on the way, halfway up the rising ramp (A5, and
    /// down the falling one), `1.5 A_max / T1 = 1.5 A_max^2 / V_in`, m/s^3.
    pub fn peak_jerk_mps3(&self) -> f64 {
        1.5 * self.a_max_mps2 / self.t1_s
    }

    /// The desired velocity, deceleration and distance at `t_s` after the
    /// start; before the start it is the start, after the end the car rests
    /// at `L_s`.
    pub fn at(&self, t_s: f64) -> PatternPoint {
        let (v, a_max, t0, t1) = (self.v_in_mps, self.a_max_mps2, self.t0_s, self.t1_s);
        let t = if t_s.is_finite() { t_s.max(0.0) } else { 0.0 };
        // Speed and distance at the end of the rising ramp (A7 at T1).
        let v1 = v - 0.5 * a_max * t1;
        let s0 = v * t0;
        let s1 = s0 + v * t1 - 0.15 * a_max * t1 * t1;
        if t <= t0 {
            PatternPoint {
                v_mps: v,
                a_mps2: 0.0,
                s_m: v * t,
            }
        } else if t <= t0 + t1 {
            let u = t - t0;
            let (u2, u3) = (u * u, u * u * u);
            let (k2, k3) = (a_max / (t1 * t1), a_max / (t1 * t1 * t1));
            PatternPoint {
                v_mps: v + 0.5 * k3 * u3 * u - k2 * u3, // A7
                a_mps2: -2.0 * k3 * u3 + 3.0 * k2 * u2, // A5
                s_m: s0 + v * u + 0.1 * k3 * u3 * u2 - 0.25 * k2 * u3 * u, // ∫A7
            }
        } else if t < t0 + 2.0 * t1 {
            let u = t - t0 - t1;
            let (u2, u3) = (u * u, u * u * u);
            let (k2, k3) = (a_max / (t1 * t1), a_max / (t1 * t1 * t1));
            PatternPoint {
                v_mps: (v1 - 0.5 * k3 * u3 * u + k2 * u3 - a_max * u).max(0.0), // A14
                a_mps2: 2.0 * k3 * u3 - 3.0 * k2 * u2 + a_max,                  // A12
                s_m: s1 + v1 * u - 0.1 * k3 * u3 * u2 + 0.25 * k2 * u3 * u - 0.5 * a_max * u2,
            }
        } else {
            PatternPoint {
                v_mps: 0.0,
                a_mps2: 0.0,
                s_m: self.l_s_m,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: f64 = 9.8;

    fn paper() -> Pattern {
        Pattern::new(30.0 / 3.6, 0.2 * G, 40.0).unwrap()
    }

    #[test]
    fn paper_example_times_by_hand() {
        // V_in = 8.3333 m/s, A_max = 1.96 m/s^2, L_s = 40 m:
        // T1 = 8.3333 / 1.96 = 4.2517 s; T0 = 40 / 8.3333 - T1 = 4.8 - 4.2517 = 0.5483 s.
        let p = paper();
        assert!((p.t1_s() - 4.2517).abs() < 1e-4, "T1 {}", p.t1_s());
        assert!((p.t0_s() - 0.5483).abs() < 1e-4, "T0 {}", p.t0_s());
        assert_eq!(format!("{:.3} {:.3}", p.t0_s(), p.t1_s()), "0.548 4.252");
    }

    #[test]
    fn the_peak_jerk_is_halfway_up_each_ramp() {
        let p = paper();
        let v = 8.3333f64;
        assert!((p.peak_jerk_mps3() - 1.5 * 1.96 * 1.96 / (30.0 / 3.6)).abs() < 1e-12);
        // The sampled jerk never exceeds it and reaches it at T0 + T1 / 2.
        let dt = 1e-4;
        let jerk = |t: f64| (p.at(t + dt).a_mps2 - p.at(t).a_mps2) / dt;
        let (mut worst, n) = (0.0f64, 2000);
        for k in 0..n {
            worst = worst.max(jerk(p.duration_s() * k as f64 / n as f64).abs());
        }
        assert!(worst <= p.peak_jerk_mps3() * (1.0 + 1e-3), "{worst}");
        let mid = jerk(p.t0_s() + 0.5 * p.t1_s() - 0.5 * dt);
        assert!((mid - p.peak_jerk_mps3()).abs() < 1e-3 * v, "{mid}");
    }

    #[test]
    fn ends_at_rest_at_exactly_l_s() {
        let p = paper();
        let end = p.at(p.duration_s());
        assert!(end.v_mps.abs() < 1e-12);
        assert!(end.a_mps2.abs() < 1e-12);
        assert!((end.s_m - 40.0).abs() < 1e-9, "{}", end.s_m);
        // And just before the end, from the closed-form phase-2 branch.
        let before = p.at(p.duration_s() - 1e-9);
        assert!((before.s_m - 40.0).abs() < 1e-6, "{}", before.s_m);
        assert!(before.v_mps < 1e-6);
        assert_eq!(p.at(1e6), end);
    }

    #[test]
    fn boundary_values_of_the_phases() {
        let p = paper();
        let (t0, t1, a) = (p.t0_s(), p.t1_s(), p.a_max_mps2());
        // A2-A4: zero deceleration and zero jerk at T0, A_max at T0 + T1.
        assert!(p.at(t0).a_mps2.abs() < 1e-12);
        assert!((p.at(t0 + t1).a_mps2 - a).abs() < 1e-12);
        // Halfway up the ramp the cubic is at A_max / 2, symmetric.
        assert!((p.at(t0 + t1 / 2.0).a_mps2 - a / 2.0).abs() < 1e-12);
        // Speed halves at the peak deceleration (symmetry of the ramps).
        assert!((p.at(t0 + t1).v_mps - p.v_in_mps() / 2.0).abs() < 1e-12);
        // Distance during the constant phase.
        assert!((p.at(t0).s_m - p.v_in_mps() * t0).abs() < 1e-12);
    }

    #[test]
    fn velocity_and_distance_agree_with_integrating_the_deceleration() {
        let p = paper();
        let dt = 1e-4;
        let (mut v, mut s) = (p.v_in_mps(), 0.0);
        let mut t = 0.0;
        while t < p.duration_s() {
            let a0 = p.at(t).a_mps2;
            let a1 = p.at(t + dt).a_mps2;
            let v_next = v - 0.5 * (a0 + a1) * dt;
            s += 0.5 * (v + v_next) * dt;
            v = v_next;
            t += dt;
            let q = p.at(t);
            assert!((q.v_mps - v).abs() < 1e-6, "v at {t}: {} vs {v}", q.v_mps);
            assert!((q.s_m - s).abs() < 1e-5, "s at {t}: {} vs {s}", q.s_m);
        }
    }

    #[test]
    fn infeasible_below_a20() {
        let v = 30.0 / 3.6;
        let need = Pattern::required_a_max(v, 20.0);
        assert!((need - v * v / 20.0).abs() < 1e-12);
        match Pattern::new(v, 0.2 * G, 20.0) {
            Err(PatternError::Infeasible {
                a_required_mps2, ..
            }) => {
                assert!((a_required_mps2 - need).abs() < 1e-12)
            }
            other => panic!("{other:?}"),
        }
        // Exactly at the limit: no constant-speed period.
        let p = Pattern::new(v, need, 20.0).unwrap();
        assert!(p.t0_s().abs() < 1e-12);
        assert!((p.at(p.duration_s()).s_m - 20.0).abs() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        for (v, a, l) in [
            (f64::NAN, 1.0, 1.0),
            (1.0, 0.0, 1.0),
            (1.0, 1.0, -3.0),
            (f64::INFINITY, 1.0, 1.0),
        ] {
            assert!(matches!(
                Pattern::new(v, a, l),
                Err(PatternError::BadInput { .. })
            ));
        }
        let p = paper();
        assert_eq!(p.at(f64::NAN), p.at(0.0));
        assert_eq!(p.at(-5.0), p.at(0.0));
    }

    proptest::proptest! {
        #[test]
        fn monotone_and_bounded(v in 0.5f64..30.0, a in 0.5f64..6.0, extra in 0.0f64..100.0) {
            let l = v * v / a + extra;
            let p = Pattern::new(v, a, l).unwrap();
            let mut last = p.at(0.0);
            for i in 1..=400 {
                let q = p.at(p.duration_s() * f64::from(i) / 400.0);
                proptest::prop_assert!(q.v_mps <= last.v_mps + 1e-9);
                proptest::prop_assert!(q.s_m >= last.s_m - 1e-9);
                proptest::prop_assert!(q.a_mps2 >= -1e-9 && q.a_mps2 <= a + 1e-9);
                last = q;
            }
            proptest::prop_assert!((last.s_m - l).abs() < 1e-6 * l.max(1.0));
        }
    }
}
