//! A stop of bounded jerk under a deceleration limit: from speed `v0` and
//! deceleration `d0` to rest exactly `L` ahead, the deceleration rising at
//! a constant jerk `J` to a plateau `A`, held, and falling at `J` to 0 as
//! the car comes to rest.
//!
//! Where it is used. The minimum-jerk stop ([`crate::segment`], the
//! paper's criterion, A5-A20) needs a peak deceleration of about twice the
//! constant one that stops at the point: behind a lead that brakes hard,
//! once the radar has seen where it will stop, the peak is beyond the
//! brake's share or the emergency limit, and there is no such stop.
//! Without this one the safety floor takes that stop over at its constant
//! deceleration, brought on at the floor's jerk; its onset and its release
//! were the largest 1 s jerks of the sweep.
//!
//! Why this shape. For a given jerk bound `J` and the limit `A`, braking
//! as hard as both allow as early as they allow (the ramp at `+J`, the
//! plateau at `A`, the release at `-J` as late as ends it at rest) is the
//! shortest stop there is; so where that stop is exactly `L` long, every
//! stop within the limit with less jerk is longer than `L`, and `J` is the
//! least peak jerk any stop to the point within the limit needs. ISO
//! 15622's 1 s-averaged jerk of it is at most `J`.
//!
//! With `t1 = (A - d0) / J`, `t3 = A / J`:
//!
//! - ramp: `v1 = v0 - d0 t1 - J t1^2 / 2`, `x1 = v0 t1 - d0 t1^2 / 2 - J t1^3 / 6`;
//! - release: it begins at `v3 = A^2 / 2 J` and covers `x3 = A^3 / 6 J^2`;
//! - plateau: from `v1` to `v3` at `A`, `x2 = (v1^2 - v3^2) / 2 A`.
//!
//! `L(J) = x1 + x2 + x3` falls as `J` rises, towards `v0^2 / 2 A` (a step to
//! the plateau); a jerk so low that ramp and release meet leaves no
//! plateau, and the peak is then `sqrt(J v0 + d0^2 / 2)`. `J` is found by
//! bisection on `ln J` (40 steps: a fixed cost, no allocation).

use crate::pattern::PatternPoint;

/// Jerks searched, m/s^3: from a stop no car would notice to a step.
const J_MIN_MPS3: f64 = 0.01;
const J_MAX_MPS3: f64 = 1000.0;
/// Bisection steps on `ln J`: the interval's ratio 1e5 to within 1e-11
/// of `J`; the search costs about 1.5 controller steps (`bench/run`,
/// `trapezoid_plan_over_controller_step`), in the cycles that re-plan.
const STEPS: usize = 40;

/// One stop of bounded jerk: ramp, plateau, release.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    v0_mps: f64,
    d0_mps2: f64,
    j_mps3: f64,
    peak_mps2: f64,
    t1_s: f64,
    t2_s: f64,
    t3_s: f64,
    v1_mps: f64,
    x1_m: f64,
    x2_m: f64,
    l_m: f64,
}

/// The profile for jerk `j` (peak, phase times and distances).
fn shape(v0: f64, d0: f64, a_lim: f64, j: f64) -> Trapezoid {
    // The peak where ramp and release meet with no plateau:
    // (a^2 - d0^2) / 2 j + a^2 / 2 j = v0.
    let peak = (j * v0 + 0.5 * d0 * d0).sqrt().min(a_lim);
    let t1 = (peak - d0) / j;
    let t3 = peak / j;
    let v1 = v0 - d0 * t1 - 0.5 * j * t1 * t1;
    let x1 = v0 * t1 - 0.5 * d0 * t1 * t1 - j * t1 * t1 * t1 / 6.0;
    let v3 = 0.5 * peak * peak / j;
    let x2 = ((v1 * v1 - v3 * v3) / (2.0 * peak)).max(0.0);
    let t2 = ((v1 - v3) / peak).max(0.0);
    let x3 = peak * peak * peak / (6.0 * j * j);
    Trapezoid {
        v0_mps: v0,
        d0_mps2: d0,
        j_mps3: j,
        peak_mps2: peak,
        t1_s: t1,
        t2_s: t2,
        t3_s: t3,
        v1_mps: v1,
        x1_m: x1,
        x2_m: x2,
        l_m: x1 + x2 + x3,
    }
}

impl Trapezoid {
    /// The stop of least jerk from `v0_mps`, decelerating at `d0_mps2`
    /// (positive slowing; below 0 taken as 0, above the limit as the
    /// limit), to rest `l_m` ahead with the deceleration at most
    /// `a_lim_mps2`. `None` when the inputs are not finite and positive,
    /// when even a step to the limit stops beyond the point, or when the
    /// car, braking at `d0`, must release faster than any such stop (the
    /// point is further than releasing from `d0` at the least jerk that
    /// does not stop before the deceleration is gone).
    pub fn new(v0_mps: f64, d0_mps2: f64, l_m: f64, a_lim_mps2: f64) -> Option<Self> {
        let finite = [v0_mps, d0_mps2, l_m, a_lim_mps2]
            .iter()
            .all(|x| x.is_finite());
        if !finite || v0_mps <= 0.0 || l_m <= 0.0 || a_lim_mps2 <= 0.0 {
            return None;
        }
        let d0 = d0_mps2.clamp(0.0, a_lim_mps2);
        // Below d0^2 / 2 v0 the car would rest before its deceleration is
        // released: the peak formula needs the peak at least d0.
        let lo = J_MIN_MPS3.max(d0 * d0 / (2.0 * v0_mps) * (1.0 + 1e-9));
        if lo >= J_MAX_MPS3 {
            return None;
        }
        if shape(v0_mps, d0, a_lim_mps2, J_MAX_MPS3).l_m > l_m
            || shape(v0_mps, d0, a_lim_mps2, lo).l_m < l_m
        {
            return None;
        }
        // The geometric mean halves ln J's interval; sqrt is exact IEEE
        // arithmetic, where ln and exp would be the C library's (dispatched
        // on the CPU: the replay would not be the same bits everywhere).
        let (mut j_lo, mut j_hi) = (lo, J_MAX_MPS3);
        for _ in 0..STEPS {
            let mid = (j_lo * j_hi).sqrt();
            if shape(v0_mps, d0, a_lim_mps2, mid).l_m > l_m {
                j_lo = mid;
            } else {
                j_hi = mid;
            }
        }
        Some(shape(v0_mps, d0, a_lim_mps2, j_hi))
    }

    /// Speed at the start, m/s.
    pub fn v0_mps(&self) -> f64 {
        self.v0_mps
    }
    /// Distance to rest, m (the requested one, to the bisection's
    /// precision).
    pub fn l_m(&self) -> f64 {
        self.l_m
    }
    /// Time to rest, s.
    pub fn duration_s(&self) -> f64 {
        self.t1_s + self.t2_s + self.t3_s
    }
    /// The plateau's deceleration (the peak), m/s^2.
    pub fn peak_decel_mps2(&self) -> f64 {
        self.peak_mps2
    }
    /// The jerk of the ramp and the release, m/s^3.
    pub fn jerk_mps3(&self) -> f64 {
        self.j_mps3
    }

    /// Speed, deceleration and distance travelled at `t_s` after the start;
    /// before the start it is the start, after the end the car rests at
    /// `L`.
    pub fn at(&self, t_s: f64) -> PatternPoint {
        let t = if t_s.is_finite() {
            t_s.clamp(0.0, self.duration_s())
        } else {
            0.0
        };
        let (j, a, d0) = (self.j_mps3, self.peak_mps2, self.d0_mps2);
        if t <= self.t1_s {
            return PatternPoint {
                v_mps: self.v0_mps - d0 * t - 0.5 * j * t * t,
                a_mps2: d0 + j * t,
                s_m: self.v0_mps * t - 0.5 * d0 * t * t - j * t * t * t / 6.0,
            };
        }
        let t = t - self.t1_s;
        if t <= self.t2_s {
            return PatternPoint {
                v_mps: self.v1_mps - a * t,
                a_mps2: a,
                s_m: self.x1_m + self.v1_mps * t - 0.5 * a * t * t,
            };
        }
        let t = (t - self.t2_s).min(self.t3_s);
        let v3 = self.v1_mps - a * self.t2_s;
        PatternPoint {
            v_mps: (v3 - a * t + 0.5 * j * t * t).max(0.0),
            a_mps2: (a - j * t).max(0.0),
            s_m: self.x1_m + self.x2_m + v3 * t - 0.5 * a * t * t + j * t * t * t / 6.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates the profile's deceleration numerically and checks it
    /// against its own speed and distance.
    fn consistent(t: &Trapezoid) {
        let n = 20_000;
        let dt = t.duration_s() / n as f64;
        let (mut v, mut s) = (t.v0_mps, 0.0);
        for k in 0..n {
            let p0 = t.at(k as f64 * dt);
            let p1 = t.at((k + 1) as f64 * dt);
            let a = 0.5 * (p0.a_mps2 + p1.a_mps2);
            s += v * dt - 0.5 * a * dt * dt;
            v -= a * dt;
            assert!((v - p1.v_mps).abs() < 1e-3, "v {v} against {}", p1.v_mps);
            assert!((s - p1.s_m).abs() < 1e-2, "s {s} against {}", p1.s_m);
        }
    }

    #[test]
    fn stops_at_the_point_at_rest_with_nothing_left() {
        for (v0, d0, l, a) in [
            (16.7, 0.0, 72.6, 2.3),
            (16.5, 1.7, 61.0, 2.3),
            (10.0, 0.5, 25.0, 3.0),
            (5.0, 0.0, 8.0, 2.0),
        ] {
            let t = Trapezoid::new(v0, d0, l, a).unwrap();
            let end = t.at(t.duration_s());
            assert!((end.s_m - l).abs() < 1e-6 && (t.l_m() - l).abs() < 1e-6);
            assert!(end.v_mps.abs() < 1e-9 && end.a_mps2.abs() < 1e-9);
            let start = t.at(0.0);
            assert_eq!((start.v_mps, start.a_mps2, start.s_m), (v0, d0, 0.0));
            assert!(t.peak_decel_mps2() <= a + 1e-12);
            consistent(&t);
        }
    }

    #[test]
    fn the_jerk_is_the_least_a_stop_within_the_limit_needs() {
        // From 16.7 m/s over 72.6 m at 2.3 m/s^2: the plateau's constant
        // deceleration alone needs 60.6 m, the ramp and release pay for
        // the other 12 m.
        let t = Trapezoid::new(16.7, 0.0, 72.6, 2.3).unwrap();
        assert!((t.peak_decel_mps2() - 2.3).abs() < 1e-12);
        assert!((1.0..2.5).contains(&t.jerk_mps3()), "{}", t.jerk_mps3());
        // Less distance needs more jerk; more distance less.
        let shorter = Trapezoid::new(16.7, 0.0, 65.0, 2.3).unwrap();
        let longer = Trapezoid::new(16.7, 0.0, 80.0, 2.3).unwrap();
        assert!(shorter.jerk_mps3() > t.jerk_mps3() && t.jerk_mps3() > longer.jerk_mps3());
        // The deceleration moves by no more than J in any second.
        let mut prev = t.at(0.0).a_mps2;
        for k in 1..=(t.duration_s() * 100.0) as usize {
            let a = t.at(k as f64 * 0.01).a_mps2;
            assert!((a - prev).abs() <= t.jerk_mps3() * 0.01 + 1e-9);
            prev = a;
        }
    }

    #[test]
    fn a_long_way_leaves_no_plateau() {
        let t = Trapezoid::new(10.0, 0.0, 60.0, 5.0).unwrap();
        assert!(t.peak_decel_mps2() < 5.0);
        assert!(t.t2_s == 0.0);
        consistent(&t);
    }

    #[test]
    fn no_stop_where_none_within_the_limit_exists() {
        // A step to the limit still needs v0^2 / 2 A = 60.6 m.
        assert!(Trapezoid::new(16.7, 0.0, 60.0, 2.3).is_none());
        // Braking hard with far to go: it would have to release first.
        assert!(Trapezoid::new(5.0, 3.0, 50.0, 4.0).is_none());
        for bad in [
            (f64::NAN, 0.0, 10.0, 2.0),
            (10.0, f64::INFINITY, 10.0, 2.0),
            (10.0, 0.0, -1.0, 2.0),
            (0.0, 0.0, 10.0, 2.0),
            (10.0, 0.0, 10.0, 0.0),
        ] {
            assert!(
                Trapezoid::new(bad.0, bad.1, bad.2, bad.3).is_none(),
                "{bad:?}"
            );
        }
    }
}
