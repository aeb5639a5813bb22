//! A minimum-jerk stop from a moving state: from speed `v0` and
//! deceleration `d0` to rest, with no deceleration left, exactly `L` ahead.
//!
//! The paper's pattern (A5-A20) starts at constant speed; once the car is
//! braking and the stop point moves (a lead still braking, whose stop
//! point the radar refines), a new paper pattern would begin with
//! `G_d = 0`: a step in deceleration. This is the stop that begins where
//! the pattern is.
//!
//! Position along the segment is the quintic of the minimum-jerk criterion
//! with the start `(0, v0, -d0)` and the end `(L, 0, 0)` (the appendix's
//! criterion with both ends fixed); its free duration `T` is the one at
//! which the jerk also ends at zero, so the speed comes to rest as
//! `(T - t)^3`, the way the paper's pattern does. With `s = T - t`:
//!
//! `v = s^3 (p + q s)`, `G = 3 p s^2 + 4 q s^3`, remaining `p s^4/4 + q s^5/5`,
//!
//! and the three end conditions give `d0 T^2 - 8 v0 T + 20 L = 0`, whose
//! smaller root is `T = 40 L / (8 v0 + sqrt(64 v0^2 - 80 d0 L))`, with
//! `p = (4 v0 - d0 T) / T^3 >= 0` and `q = (d0 T - 3 v0) / T^4`. From
//! `d0 = 0` it is `T = 2.5 L / v0`. It exists while `d0 <= 0.8 v0^2 / L`
//! (1.6 times the constant deceleration that stops at the point): a car
//! braking harder than that must release faster than any such stop.

use crate::pattern::PatternPoint;

/// One minimum-jerk stop from a moving state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    v0_mps: f64,
    l_m: f64,
    t_end_s: f64,
    p: f64,
    q: f64,
}

impl Segment {
    /// The stop from `v0_mps` decelerating at `d0_mps2` (positive
    /// slowing) to rest `l_m` ahead; `None` when the inputs are not finite
    /// and positive, or when the car already brakes harder than any such
    /// stop allows.
    pub fn new(v0_mps: f64, d0_mps2: f64, l_m: f64) -> Option<Self> {
        if !(v0_mps.is_finite()
            && v0_mps > 0.0
            && l_m.is_finite()
            && l_m > 0.0
            && d0_mps2.is_finite())
        {
            return None;
        }
        let disc = 64.0 * v0_mps * v0_mps - 80.0 * d0_mps2 * l_m;
        if disc < 0.0 {
            return None;
        }
        let t = 40.0 * l_m / (8.0 * v0_mps + disc.sqrt());
        let (t3, t4) = (t * t * t, t * t * t * t);
        Some(Self {
            v0_mps,
            l_m,
            t_end_s: t,
            p: ((4.0 * v0_mps - d0_mps2 * t) / t3).max(0.0),
            q: (d0_mps2 * t - 3.0 * v0_mps) / t4,
        })
    }

    /// Speed at the start, m/s.
    pub fn v0_mps(&self) -> f64 {
        self.v0_mps
    }
    /// Distance to rest, m.
    pub fn l_m(&self) -> f64 {
        self.l_m
    }
    /// Time to rest, s.
    pub fn duration_s(&self) -> f64 {
        self.t_end_s
    }

    fn decel_at_s(&self, s: f64) -> f64 {
        s * s * (3.0 * self.p + 4.0 * self.q * s)
    }

    /// The largest deceleration on the way, m/s^2: at the start, or where
    /// `dG/ds = 6 p s + 12 q s^2` vanishes.
    pub fn peak_decel_mps2(&self) -> f64 {
        let mut peak = self.decel_at_s(self.t_end_s);
        if self.q < 0.0 {
            let s = -self.p / (2.0 * self.q);
            if s > 0.0 && s < self.t_end_s {
                peak = peak.max(self.decel_at_s(s));
            }
        }
        peak
    }

    /// The largest jerk on the way, m/s^3 (`|dG/dt| = |6 p s + 12 q s^2|`,
    /// greatest at an end or where `6 p + 24 q s` vanishes).
    pub fn peak_jerk_mps3(&self) -> f64 {
        let j = |s: f64| (6.0 * self.p * s + 12.0 * self.q * s * s).abs();
        let mut peak = j(self.t_end_s);
        if self.q != 0.0 {
            let s = -self.p / (4.0 * self.q);
            if s > 0.0 && s < self.t_end_s {
                peak = peak.max(j(s));
            }
        }
        peak
    }

    /// Speed, deceleration and distance travelled at `t_s` after the start;
    /// before the start it is the start, after the end the car rests at
    /// `L`.
    pub fn at(&self, t_s: f64) -> PatternPoint {
        let t = if t_s.is_finite() {
            t_s.clamp(0.0, self.t_end_s)
        } else {
            0.0
        };
        let s = self.t_end_s - t;
        let s3 = s * s * s;
        let remaining = s3 * s * (0.25 * self.p + 0.2 * self.q * s);
        PatternPoint {
            v_mps: (s3 * (self.p + self.q * s)).max(0.0),
            a_mps2: self.decel_at_s(s),
            s_m: self.l_m - remaining,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn from_constant_speed_it_is_the_quartic_stop() {
        // d0 = 0: T = 2.5 L / v0, v = v0 (1 - u)^3 (1 + 3 u).
        let s = Segment::new(10.0, 0.0, 50.0).unwrap();
        assert!((s.duration_s() - 12.5).abs() < 1e-12);
        let u: f64 = 0.4;
        let v = 10.0 * (1.0 - u).powi(3) * (1.0 + 3.0 * u);
        assert!((s.at(u * 12.5).v_mps - v).abs() < 1e-9);
        // Peak 16/9 v0 / T, a third of the way.
        assert!((s.peak_decel_mps2() - 16.0 / 9.0 * 10.0 / 12.5).abs() < 1e-9);
        // Up to 0.8 v0^2 / L = 1.6 m/s^2 such a stop exists, beyond not.
        assert!(Segment::new(10.0, 1.59, 50.0).is_some());
        assert!(Segment::new(10.0, 1.61, 50.0).is_none());
        assert!(Segment::new(0.0, 1.0, 50.0).is_none());
        assert!(Segment::new(10.0, f64::NAN, 50.0).is_none());
        assert!(Segment::new(10.0, 1.0, -1.0).is_none());
    }

    proptest! {
        #[test]
        fn it_starts_at_the_state_and_rests_at_the_point(
            v0 in 0.5f64..30.0,
            l in 1.0f64..200.0,
            share in -0.5f64..1.6,
        ) {
            // d0 anywhere from accelerating to 1.6 a_req.
            let a_req = v0 * v0 / (2.0 * l);
            let d0 = share * a_req;
            let s = Segment::new(v0, d0, l).unwrap();
            let start = s.at(0.0);
            prop_assert!((start.v_mps - v0).abs() < 1e-9 * v0.max(1.0));
            prop_assert!((start.a_mps2 - d0).abs() < 1e-6 * a_req.max(1.0));
            prop_assert!(start.s_m.abs() < 1e-9 * l);
            let end = s.at(s.duration_s());
            prop_assert!(end.v_mps == 0.0 && end.a_mps2.abs() < 1e-12);
            prop_assert!((end.s_m - l).abs() < 1e-9 * l);
            // Never backwards, never beyond the point, and the peaks bound
            // every sample.
            let mut prev = start;
            let n = 200;
            for k in 1..=n {
                let t = s.duration_s() * k as f64 / n as f64;
                let x = s.at(t);
                prop_assert!(x.v_mps >= 0.0 && x.s_m >= prev.s_m - 1e-9 && x.s_m <= l + 1e-9);
                prop_assert!(x.a_mps2 <= s.peak_decel_mps2() + 1e-9);
                let dt = s.duration_s() / n as f64;
                let jerk = (x.a_mps2 - prev.a_mps2).abs() / dt;
                prop_assert!(jerk <= s.peak_jerk_mps3() * (1.0 + 1e-6) + 1e-9);
                // The speed is the integral of the deceleration.
                prop_assert!(
                    (prev.v_mps - x.v_mps - 0.5 * (prev.a_mps2 + x.a_mps2) * dt).abs()
                        < 1e-2 * v0.max(1.0) / n as f64
                );
                prev = x;
            }
        }
    }
}
