//! Planning the stop and holding the car to the plan: the minimum-jerk
//! pattern (A5-A20) towards the measured stop point, re-planned when that
//! point moves (from the paper's pattern in its constant-speed period, as a
//! minimum-jerk stop from the moving state after it, [`crate::segment`]),
//! and the position error that ties the pattern to the radar.
//!
//! Why this way. The paper plans once and then tracks `V_d(t)` on the wheel
//! speed alone, so any error in distance is never seen again and below the
//! wheels' cut-off the loop is open. Here:
//!
//! - While `t < T0` the pattern asks for `V_d = V_in`, `G_d = 0`: exactly
//!   the state a new plan starts from. When the stop point moves (a lead
//!   whose stop point is still being estimated) by more than
//!   `replan_tol_m`, the pattern is re-planned from the *desired* state,
//!   `V_in` and the desired position kept, over the moved distance. That is
//!   continuous in `V_d`, `G_d` and `s_d`, and the car's own errors against
//!   the pattern are kept, so the feedback goes on acting on them. (Planning
//!   from the measured speed instead would hide the velocity error.) The
//!   stop point's move is told from the car's own error by odometry: `s`,
//!   the distance travelled by the speed estimate, plus `r` is where the
//!   stop point is; `s_start + L_s` is where the plan put it.
//! - Once braking, a moved stop point (a lead still braking: the radar
//!   refines where it will stop) is re-planned from the desired speed and
//!   deceleration, over the measured distance, as the minimum-jerk stop
//!   from that state ([`Plan::replanned_braking`]), continuous in `V_d` and
//!   `G_d`: a new paper pattern would start at `G_d = 0`. Without it the
//!   moved point is left to re-anchoring, the position term and the floor,
//!   whose corrections are the jerk the pattern was meant to avoid.
//!   Hence the tolerance `replan_braking_tol_m` is the radar's own distance
//!   noise (2 cm, vplant's; a car's own radar's where it is larger), not a
//!   margin: a move of `dr` left to re-anchoring runs the clock ahead by
//!   about `dr / V_d` (never back), a step of `G_d dr / V_d` in `V_d` that
//!   `K_p` turns into a step of command that cycle, and what the clock
//!   cannot take goes to the position term; re-planned, the same move only
//!   changes the plan's jerk from then on, an integration smoother. Behind
//!   braking leads the stop point moves every cycle while its estimate
//!   settles (in two traced stops, by 3 and 30 cm a cycle at the median,
//!   and by metres at times). On the sweep (behind braking leads, hold on),
//!   tolerances of 0.3 / 0.2 / 0.1 / 0.05 / 0.02 m gave 1 s jerk p50 1.04 /
//!   1.00 / 0.96 / 0.95 / 0.95 and p95 1.81 / 1.73 / 1.69 / 1.65 / 1.66
//!   m/s^3, beyond the least jerk at 0.2 s p95 1.01 / 0.91 / 0.79 / 0.79 /
//!   0.79 and max 1.90 / 1.90 / 1.90 / 1.64 / 1.55; the gentlest leads
//!   gained most (2.12 -> 1.28 m/s^3 behind one at 1.1 m/s^2). At 0 the
//!   10 ms peak jerk rose (p95 4.9 -> 5.7 m/s^3).
//!   Behind a standing lead the stop point moves only by odometry's errors
//!   and is not re-planned for.
//! - Where the minimum-jerk stop needs a deceleration beyond the limit (a
//!   lead braking hard, its stop point seen late), the stop of least jerk
//!   within the limit is planned instead ([`crate::trapezoid`]: the
//!   deceleration ramped at a constant jerk to the limit, held, released),
//!   if its jerk is no more than the safety floor's own onset; only where
//!   no such stop reaches the point is the plan `short`, and the floor's
//!   constant deceleration takes the stop. On the sweep, behind braking
//!   leads, that was the largest share of the 1 s jerk beyond what the
//!   stop needs: p95 0.84 m/s^3 with the floor, 0.34 with this (0.30 with
//!   the floor also handing a stop back as soon as its plan is one within
//!   the limits, [`crate::floor`]'s caller).
//! - Where the minimum-jerk stop from the moving state begins with more
//!   jerk than [`LEAST_ONSET_ABOVE_MPS3`], the stop of least jerk at its
//!   peak deceleration is planned instead: the same peak, reached at 0.62
//!   of the onset's jerk (`with_least_onset` gives the trade).
//! - Throughout, the pattern is re-anchored to the measured distance: its
//!   clock `tau` is the pattern time whose remaining distance
//!   `r_d(tau) = L_s - s_d(tau)` equals the measured `r` to the stop point,
//!   within `[tau_prev, tau_prev + w_max dt]` (the clock never runs back
//!   and at most `w_max` times real time forward). A car behind the plan
//!   (too far away) keeps the pattern's speed for where it is rather than
//!   for when it is; one ahead of it gets the pattern's lower speed sooner.
//!   `V_d(tau)` and `G_d(tau)` are then the pattern as a function of
//!   position, so the shape of the minimum-jerk stop is kept in space, and
//!   the velocity error `V_v - V_d(tau)` closes the loop on position. What
//!   the clock's limits leave over enters as a position term,
//!   `e = (V_v - V_d) + k_x (r_d(tau) - r)`.
//!
//! Loop gain: the velocity loop closes at about `K_p b` rad/s, with `b` the
//! deceleration per ampere (1.6 to 3.8 m/s^2 per A over the sweep's cars),
//! so 1.6 to 3.8 rad/s at `K_p = 1`, with about 0.2 s of delay (the 100 ms
//! hold, the actuator's dead time and lag): 45 to 70 degrees of phase
//! margin. Re-anchoring adds a position loop of gain
//! `dV_d/dr = G_d / V_d`, about `2 / T1` (0.3 to 0.9 /s over the sweep)
//! through the stop, three times or more below the velocity loop; it grows
//! towards the very end, where `w_max` bounds how fast `V_d` may fall
//! (`w_max G_d`). The residual term closes at about `k_x` = 0.5 /s.
//!
//! `A_max` is capped to a share of the brake's capacity as observed
//! ([`crate::brake_model`]), and while still in T0 the pattern is planned
//! again (as for a moved stop point) once the model finds the brake weaker
//! than the plan's `A_max` allows: a stop planned beyond the brake's
//! share was otherwise taken over by the safety floor halfway through,
//! a jerk of its own; where the stop needs more than the comfort
//! limit allows, the plan is the firmest the limit allows and the safety
//! floor ([`crate::floor`]) brakes harder than the plan.

use crate::config::ControllerConfig;
use crate::floor::FLOOR_JERK_MPS3;
use crate::pattern::{Pattern, PatternError, PatternPoint};
use crate::segment::Segment;
use crate::trapezoid::Trapezoid;

/// The shape of the stop being followed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The paper's pattern (A5-A20), from constant speed.
    MinJerk(Pattern),
    /// The minimum-jerk stop from a moving state ([`crate::segment`]).
    FromState(Segment),
    /// The stop of least jerk within the deceleration limit, where the
    /// minimum-jerk stop needs more ([`crate::trapezoid`]).
    Bounded(Trapezoid),
}

impl Shape {
    /// Speed, deceleration and distance at `t_s` into the stop.
    pub fn at(&self, t_s: f64) -> PatternPoint {
        match self {
            Shape::MinJerk(p) => p.at(t_s),
            Shape::FromState(s) => s.at(t_s),
            Shape::Bounded(t) => t.at(t_s),
        }
    }
    /// Speed at the start, m/s.
    pub fn v_in_mps(&self) -> f64 {
        match self {
            Shape::MinJerk(p) => p.v_in_mps(),
            Shape::FromState(s) => s.v0_mps(),
            Shape::Bounded(t) => t.v0_mps(),
        }
    }
    /// The largest deceleration on the way, m/s^2 (the paper's `A_max`).
    pub fn a_max_mps2(&self) -> f64 {
        match self {
            Shape::MinJerk(p) => p.a_max_mps2(),
            Shape::FromState(s) => s.peak_decel_mps2(),
            Shape::Bounded(t) => t.peak_decel_mps2(),
        }
    }
    /// Travel distance to the stop point, m.
    pub fn l_s_m(&self) -> f64 {
        match self {
            Shape::MinJerk(p) => p.l_s_m(),
            Shape::FromState(s) => s.l_m(),
            Shape::Bounded(t) => t.l_m(),
        }
    }
    /// The constant-speed period at the start, s (none from a moving
    /// state).
    pub fn t0_s(&self) -> f64 {
        match self {
            Shape::MinJerk(p) => p.t0_s(),
            Shape::FromState(_) | Shape::Bounded(_) => 0.0,
        }
    }
    /// Time to rest, s.
    pub fn duration_s(&self) -> f64 {
        match self {
            Shape::MinJerk(p) => p.duration_s(),
            Shape::FromState(s) => s.duration_s(),
            Shape::Bounded(t) => t.duration_s(),
        }
    }
    /// The largest jerk on the way, m/s^3: what following the stop exactly
    /// costs.
    pub fn peak_jerk_mps3(&self) -> f64 {
        match self {
            Shape::MinJerk(p) => p.peak_jerk_mps3(),
            Shape::FromState(s) => s.peak_jerk_mps3(),
            Shape::Bounded(t) => t.jerk_mps3(),
        }
    }
}

/// The stop being followed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// The pattern.
    pub pattern: Shape,
    /// Time into it, s.
    pub t_s: f64,
    /// The pattern was planned past the stop point because the comfort
    /// limit cannot stop short of it: the floor must brake harder.
    pub short: bool,
    /// A_max was raised above the configured value.
    pub raised: bool,
    /// Distance travelled (by odometry) when this pattern started, m.
    pub s_start_m: f64,
    /// Planned while the lead was still moving: its stop point was an
    /// estimate.
    pub lead_moving: bool,
}

/// Why no stop can be planned.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The stop point is closer than `plan_min_m`.
    #[error("the stop point is {0} m away, closer than plan_min_m")]
    TooClose(f64),
    /// The pattern cannot be built (non-finite or non-positive input).
    #[error(transparent)]
    Pattern(#[from] PatternError),
    /// No stop from the car's state stays within the deceleration limit.
    #[error("no smooth stop from the current state within {0} m/s^2")]
    NoSmoothStop(f64),
}

/// The decelerations a plan may use, once the stop point `r_m` is far
/// enough to plan to at all: the comfort limit and the most it may be
/// raised to, both within the brake's capacity share.
fn decel_limits(
    cfg: &ControllerConfig,
    r_m: f64,
    capacity_mps2: f64,
) -> Result<(f64, f64), PlanError> {
    // NaN counts as too close.
    if r_m.partial_cmp(&cfg.plan_min_m).is_none_or(|o| o.is_lt()) {
        return Err(PlanError::TooClose(r_m));
    }
    let cap = if capacity_mps2.is_finite() {
        cfg.a_capacity_share * capacity_mps2
    } else {
        f64::INFINITY
    };
    let comfort = cfg.a_max_mps2.min(cap);
    Ok((comfort, cfg.a_emergency_mps2.min(cap).max(comfort)))
}

/// The stop of least jerk within `a_limit` ([`Trapezoid`]), where its jerk
/// is no more than the safety floor's own onset
/// ([`FLOOR_JERK_MPS3`]): a stop that needs more is left to the floor,
/// whose constant deceleration, the least peak that stops at the point,
/// leaves more of the brake in hand for a stop point still coming closer.
fn least_jerk(v_mps: f64, decel_mps2: f64, r_m: f64, a_limit: f64) -> Option<Trapezoid> {
    Trapezoid::new(v_mps, decel_mps2, r_m, a_limit).filter(|t| t.jerk_mps3() <= FLOOR_JERK_MPS3)
}

/// The minimum-jerk stop from a moving state is taken as it is where its
/// jerk is at most this, m/s^3; above it, the stop of least jerk at the
/// same peak deceleration (see `with_least_onset`).
pub const LEAST_ONSET_ABOVE_MPS3: f64 = 0.8;

/// The stop from `(v_mps, decel_mps2)` to rest `r_m` ahead at no more peak
/// deceleration than the minimum-jerk stop `s` of the same state: `s`
/// itself, or where its jerk is above [`LEAST_ONSET_ABOVE_MPS3`] the stop
/// of least jerk with its plateau at `s`'s peak ([`Trapezoid`]), if that
/// has less jerk.
///
/// The minimum-jerk stop begins with its greatest jerk, `6 (2 v0 - d0 T) /
/// T^2` (`12 v0 / T^2` from constant speed, `T = 2.5 L / v0`), and behind a
/// braking lead each re-plan begins a new one, so that onset is what the
/// car feels. From constant speed, the least-jerk stop at the same peak
/// needs 0.62 of it (`1.2 v0^3 / L^2` against `1.92 v0^3 / L^2`); but it
/// holds the plateau to the end and releases it at that jerk in the last
/// seconds, where the stop point's noise and the brake's lag are largest,
/// where the minimum-jerk stop tapers to rest. Above 0.8 m/s^3 the saving
/// is at least 0.3 m/s^3, the jerk target's own p95 figure. On the sweep
/// (the 1 s jerk beyond the pattern's own, all runs): p95 0.83 -> 0.70
/// m/s^3, runs more than 1 m/s^3 beyond it 29 -> 14; the threshold at 0 /
/// 0.5 / 1.0 / 1.6 m/s^3 gave p95 0.72 / 0.70 / 0.71 / 0.81. Behind gentle
/// leads the plateau costs: beyond what the stop needs (the minimum-jerk
/// stop's), max 0.33 before, 0.58 at 0.8 and 1.0, 0.75 at 0.5 and 0.81 at
/// 0; three stops at 20 km/h went from 1.37 to 2.12 m/s^3 (their own
/// pattern's 1.78), the plateau held down to 1.4 m/s.
fn with_least_onset(v_mps: f64, decel_mps2: f64, r_m: f64, s: Segment) -> Shape {
    let jerk = s.peak_jerk_mps3();
    if jerk <= LEAST_ONSET_ABOVE_MPS3 {
        return Shape::FromState(s);
    }
    Trapezoid::new(v_mps, decel_mps2, r_m, s.peak_decel_mps2())
        .filter(|t| t.jerk_mps3() < jerk)
        .map_or(Shape::FromState(s), Shape::Bounded)
}

impl Plan {
    /// Plans the stop from speed `v_mps` over `r_m` to the stop point, with
    /// the brake able to give at most `capacity_mps2`.
    pub fn new(
        cfg: &ControllerConfig,
        v_mps: f64,
        r_m: f64,
        capacity_mps2: f64,
    ) -> Result<Self, PlanError> {
        let (a_cfg, a_limit) = decel_limits(cfg, r_m, capacity_mps2)?;
        let plan = |pattern, short| Plan {
            pattern: Shape::MinJerk(pattern),
            t_s: 0.0,
            short,
            raised: false,
            s_start_m: 0.0,
            lead_moving: false,
        };
        match Pattern::new(v_mps, a_cfg, r_m) {
            Ok(p) => Ok(plan(p, false)),
            Err(PatternError::Infeasible {
                a_required_mps2, ..
            }) => {
                // Beyond the limit the stop from the moving state (which
                // needs less than the paper's pattern, having no T0), or
                // the least jerk within the limit, if either reaches the
                // point at all.
                if a_required_mps2 > a_limit
                    && let Ok(p) = Plan::from_state(cfg, v_mps, 0.0, r_m, capacity_mps2)
                {
                    return Ok(p);
                }
                let (a, l, short) = if a_required_mps2 <= a_limit {
                    (a_required_mps2, r_m, false)
                } else {
                    (a_limit, v_mps * v_mps / a_limit, true)
                };
                let mut p = plan(Pattern::new(v_mps, a, l)?, short);
                p.raised = a > cfg.a_max_mps2;
                Ok(p)
            }
            Err(e) => Err(e.into()),
        }
    }

    /// The paper's plan (for `gap_feedback = false`): `L_s` from the lead
    /// distance at engagement, `A_max` raised up to `a_emergency_mps2` if
    /// A20 needs it, an error beyond.
    pub fn paper(cfg: &ControllerConfig, v_mps: f64, l_s_m: f64) -> Result<Self, PlanError> {
        // Plan::new with no capacity limit is the paper's plan, except that
        // beyond the emergency limit the paper has no stop to offer.
        let plan = Plan::new(cfg, v_mps, l_s_m, f64::INFINITY)?;
        // Nor a stop of another shape: beyond the emergency limit
        // `Plan::new` offers the stop from the moving state or the least
        // jerk within the limit, which are felbrake's, not the paper's.
        if plan.short || !matches!(plan.pattern, Shape::MinJerk(_)) {
            return Err(PlanError::Pattern(PatternError::Infeasible {
                a_max_mps2: cfg.a_emergency_mps2,
                a_required_mps2: Pattern::required_a_max(v_mps, l_s_m),
            }));
        }
        Ok(plan)
    }

    /// The stop from the car's state, once it is braking
    /// ([`crate::segment`]): from speed `v_mps` and deceleration
    /// `decel_mps2` to rest `r_m` ahead, if its peak deceleration is within
    /// the emergency limit and the capacity share.
    pub fn from_state(
        cfg: &ControllerConfig,
        v_mps: f64,
        decel_mps2: f64,
        r_m: f64,
        capacity_mps2: f64,
    ) -> Result<Self, PlanError> {
        let (_, a_limit) = decel_limits(cfg, r_m, capacity_mps2)?;
        Segment::new(v_mps, decel_mps2, r_m)
            .filter(|s| s.peak_decel_mps2() <= a_limit)
            .map(|s| with_least_onset(v_mps, decel_mps2, r_m, s))
            .or_else(|| least_jerk(v_mps, decel_mps2, r_m, a_limit).map(Shape::Bounded))
            .map(|shape| Self::following(cfg, shape))
            .ok_or(PlanError::NoSmoothStop(a_limit))
    }

    /// The plan that follows `shape` from its start, a stop to the point
    /// (not `short`), raised where its peak is above the comfort limit.
    fn following(cfg: &ControllerConfig, shape: Shape) -> Self {
        Plan {
            pattern: shape,
            t_s: 0.0,
            short: false,
            raised: shape.a_max_mps2() > cfg.a_max_mps2,
            s_start_m: 0.0,
            lead_moving: false,
        }
    }

    /// The plan, marked as made for a lead still moving (`moving`).
    pub fn for_lead_moving(mut self, moving: bool) -> Self {
        self.lead_moving = moving;
        self
    }

    /// Starts the plan at odometry distance `s_m`.
    pub fn starting_at(mut self, s_m: f64) -> Self {
        self.s_start_m = s_m;
        self
    }

    /// How far the stop point has moved from where this plan put it, m,
    /// with the car at odometry distance `s_m` and `r_m` from the stop point.
    pub fn stop_point_moved_m(&self, s_m: f64, r_m: f64) -> f64 {
        (s_m + r_m) - (self.s_start_m + self.pattern.l_s_m())
    }

    /// The plan re-planned during `T0` for a stop point moved by `moved_m`:
    /// from the desired state (speed `V_in`, the desired position), so that
    /// `V_d`, `G_d` and `s_d` are continuous.
    pub fn replanned(
        &self,
        cfg: &ControllerConfig,
        moved_m: f64,
        capacity_mps2: f64,
    ) -> Result<Self, PlanError> {
        let s_d = self.pattern.at(self.t_s).s_m;
        let r = self.remaining_m() + moved_m;
        Ok(Plan::new(cfg, self.pattern.v_in_mps(), r, capacity_mps2)?
            .starting_at(self.s_start_m + s_d)
            .for_lead_moving(self.lead_moving))
    }

    /// The plan re-planned once braking, for a stop point now `r_m` away:
    /// the stop over that distance from the desired speed and deceleration
    /// one cycle of `dt` on (scaled by `k`, the pattern's speed scale), so
    /// that `V_d` and `G_d` are continuous. Over the measured distance, not
    /// the pattern's own remaining one: until the move exceeded the
    /// tolerance, re-anchoring ran the clock ahead to absorb it.
    pub fn replanned_braking(
        &self,
        cfg: &ControllerConfig,
        r_m: f64,
        k: f64,
        capacity_mps2: f64,
        dt: f64,
    ) -> Result<Self, PlanError> {
        let d = self
            .pattern
            .at((self.t_s + dt).min(self.pattern.duration_s()));
        Ok(
            Plan::from_state(cfg, k * d.v_mps, k * k * d.a_mps2, r_m, capacity_mps2)?
                .for_lead_moving(self.lead_moving),
        )
    }

    /// The pattern's remaining distance at pattern time `t_s`, m.
    pub fn remaining_at_m(&self, t_s: f64) -> f64 {
        self.pattern.l_s_m() - self.pattern.at(t_s).s_m
    }

    /// Re-anchors the pattern clock to `r_m` from the stop point, one cycle
    /// of `dt` on: the time in `[t, t + w_max dt]` (clipped to the
    /// pattern's end) whose remaining distance is `r_m`, the nearest end of
    /// that window when none is.
    pub fn reanchor(&mut self, r_m: f64, dt: f64, w_max: f64) {
        let lo = self.t_s;
        let hi = (self.t_s + w_max * dt).min(self.pattern.duration_s().max(lo));
        if !r_m.is_finite() {
            self.t_s = (lo + dt).min(hi.max(lo));
            return;
        }
        if self.remaining_at_m(lo) <= r_m {
            return; // behind the plan: the clock waits
        }
        if self.remaining_at_m(hi) >= r_m {
            self.t_s = hi; // ahead of the plan: as fast as allowed
            return;
        }
        // The remaining distance falls monotonically with time: bisect.
        // 24 halvings of a window of at most w_max dt (0.2 s) leave 12 ns.
        let (mut a, mut b) = (lo, hi);
        for _ in 0..24 {
            let m = 0.5 * (a + b);
            if self.remaining_at_m(m) > r_m {
                a = m;
            } else {
                b = m;
            }
        }
        self.t_s = 0.5 * (a + b);
    }

    /// Still in the constant-speed period `T0`, where a new plan is
    /// continuous with this one.
    pub fn coasting(&self) -> bool {
        self.t_s < self.pattern.t0_s()
    }

    /// The pattern's remaining distance at its current time, m.
    pub fn remaining_m(&self) -> f64 {
        self.pattern.l_s_m() - self.pattern.at(self.t_s).s_m
    }

    /// The position error `r_d - r`, m: positive when the car is closer to
    /// the stop point than the pattern (it must slow more).
    pub fn position_error_m(&self, r_m: f64) -> f64 {
        self.remaining_m() - r_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const V0: f64 = 30.0 / 3.6;

    #[test]
    fn each_shape_s_peak_jerk_is_its_own() {
        let cfg = ControllerConfig::default();
        let p = Plan::new(&cfg, V0, 40.0, f64::INFINITY).unwrap();
        let Shape::MinJerk(pattern) = p.pattern else {
            panic!("{p:?}")
        };
        let formula = 1.5 * pattern.a_max_mps2() * pattern.a_max_mps2() / V0;
        assert!((p.pattern.peak_jerk_mps3() - formula).abs() < 1e-12);
        let s = Segment::new(10.0, 1.0, 40.0).unwrap();
        assert_eq!(Shape::FromState(s).peak_jerk_mps3(), s.peak_jerk_mps3());
        let t = Trapezoid::new(10.0, 0.0, 25.0, 3.0).unwrap();
        assert_eq!(Shape::Bounded(t).peak_jerk_mps3(), t.jerk_mps3());
    }

    #[test]
    fn plans_re_plans_and_raises() {
        let cfg = ControllerConfig::default();
        let p = Plan::new(&cfg, V0, 40.0, f64::INFINITY).unwrap();
        assert!(!p.raised && !p.short && p.coasting());
        assert!((p.position_error_m(40.0)).abs() < 1e-12);
        // Re-planned during T0: continuous in V_d, G_d and s_d.
        let mut p = p;
        p.t_s = 0.3;
        let before = p.pattern.at(p.t_s);
        assert!((p.stop_point_moved_m(before.s_m, 40.0 - before.s_m)).abs() < 1e-12);
        let q = p.replanned(&cfg, 6.0, f64::INFINITY).unwrap();
        let after = q.pattern.at(0.0);
        assert_eq!((after.v_mps, after.a_mps2), (before.v_mps, 0.0));
        assert!((q.s_start_m - before.s_m).abs() < 1e-12);
        assert!((q.stop_point_moved_m(before.s_m, 46.0 - before.s_m)).abs() < 1e-9);
        // 15 m needs 4.63 m/s^2: raised within the emergency limit.
        let p = Plan::new(&cfg, V0, 15.0, f64::INFINITY).unwrap();
        assert!(p.raised && !p.short);
        assert!((p.pattern.a_max_mps2() - V0 * V0 / 15.0).abs() < 1e-9);
        // 5 m needs 13.9 m/s^2: the firmest plan allowed, the floor to help.
        let p = Plan::new(&cfg, V0, 5.0, f64::INFINITY).unwrap();
        assert!(p.short && (p.pattern.a_max_mps2() - cfg.a_emergency_mps2).abs() < 1e-9);
        assert!(p.position_error_m(5.0) > 0.0);
        assert!(matches!(
            Plan::new(&cfg, V0, 0.1, f64::INFINITY),
            Err(PlanError::TooClose(_))
        ));
    }

    #[test]
    fn from_a_moving_state_within_the_limits_only() {
        let cfg = ControllerConfig::default();
        // 10 m/s, braking at 1 m/s^2, 40 m to go: a segment that starts
        // there and peaks within the comfort limit.
        let p = Plan::from_state(&cfg, 10.0, 1.0, 40.0, f64::INFINITY).unwrap();
        let start = p.pattern.at(0.0);
        assert!((start.v_mps - 10.0).abs() < 1e-9 && (start.a_mps2 - 1.0).abs() < 1e-9);
        assert!(!p.coasting() && !p.short && !p.raised);
        assert!((p.remaining_m() - 40.0).abs() < 1e-9);
        // 12 m to go needs more than the emergency limit allows beyond the
        // brake's capacity share: refused, the floor's to handle.
        assert!(matches!(
            Plan::from_state(&cfg, 10.0, 1.0, 12.0, 4.0),
            Err(PlanError::NoSmoothStop(_))
        ));
        assert!(matches!(
            Plan::from_state(&cfg, 10.0, 1.0, 0.1, f64::INFINITY),
            Err(PlanError::TooClose(_))
        ));
        // Re-planned one cycle on: continuous in V_d and G_d, over the
        // measured distance.
        let mut p = Plan::new(&cfg, V0, 40.0, f64::INFINITY).unwrap();
        p.t_s = p.pattern.t0_s() + 2.0;
        let next = p.pattern.at(p.t_s + 0.1);
        let q = p
            .replanned_braking(&cfg, 20.0, 1.0, f64::INFINITY, 0.1)
            .unwrap();
        let start = q.pattern.at(0.0);
        assert!((start.v_mps - next.v_mps).abs() < 1e-9);
        assert!((start.a_mps2 - next.a_mps2).abs() < 1e-9);
        assert!((q.remaining_m() - 20.0).abs() < 1e-9);
    }

    #[test]
    fn the_clock_follows_the_measured_distance() {
        let cfg = ControllerConfig::default();
        let mut p = Plan::new(&cfg, V0, 40.0, f64::INFINITY).unwrap();
        // On the plan: the clock runs at real time.
        let r = p.remaining_at_m(1.0);
        p.t_s = 0.9;
        p.reanchor(r, 0.1, 2.0);
        assert!((p.t_s - 1.0).abs() < 1e-6, "{}", p.t_s);
        // Behind it (further away than planned): the clock waits.
        let t = p.t_s;
        p.reanchor(r + 0.5, 0.1, 2.0);
        assert_eq!(p.t_s, t);
        // Far ahead of it: twice real time at most.
        p.reanchor(r - 5.0, 0.1, 2.0);
        assert!((p.t_s - (t + 0.2)).abs() < 1e-12);
        // At the end it stays at the end.
        p.t_s = p.pattern.duration_s();
        p.reanchor(-0.1, 0.1, 2.0);
        assert!((p.t_s - p.pattern.duration_s()).abs() < 1e-12);
    }

    #[test]
    fn a_steep_minimum_jerk_onset_gives_way_to_the_least_jerk_at_its_peak() {
        let cfg = ControllerConfig::default();
        // From constant speed, 12 v0 / T^2 = 1.88 m/s^3: the least-jerk stop
        // at the same peak, with 0.62 of that jerk, to the same point.
        let whole = Segment::new(12.0, 0.0, 42.0).unwrap();
        let p = Plan::from_state(&cfg, 12.0, 0.0, 42.0, f64::INFINITY).unwrap();
        let Shape::Bounded(t) = p.pattern else {
            panic!("{:?}", p.pattern)
        };
        assert!((t.peak_decel_mps2() - whole.peak_decel_mps2()).abs() < 1e-6);
        let ratio = t.jerk_mps3() / whole.peak_jerk_mps3();
        assert!((0.61..0.64).contains(&ratio), "{ratio}");
        assert!((t.l_m() - 42.0).abs() < 1e-9);
        // A gentle one (0.19 m/s^3) stays the minimum-jerk stop, tapering
        // to rest.
        let p = Plan::from_state(&cfg, 10.0, 0.0, 100.0, f64::INFINITY).unwrap();
        assert!(matches!(p.pattern, Shape::FromState(_)), "{:?}", p.pattern);
    }

    #[test]
    fn a_max_is_capped_by_the_brake_capacity() {
        let cfg = ControllerConfig::default();
        // A brake that gives 2 m/s^2 at most: A_max at most 0.8 of that.
        // The paper's pattern would need more over 40 m; the stop from the
        // moving state, or the least jerk within the share, stops there.
        let p = Plan::new(&cfg, V0, 40.0, 2.0).unwrap();
        assert!(p.pattern.a_max_mps2() <= cfg.a_capacity_share * 2.0 + 1e-12);
        assert!(!p.short && (p.pattern.l_s_m() - 40.0).abs() < 1e-6);
        // Over 20 m only a stop past the point stays within it (a step to
        // 1.6 m/s^2 needs 21.7 m): short, the floor brakes harder.
        let p = Plan::new(&cfg, V0, 20.0, 2.0).unwrap();
        assert!((p.pattern.a_max_mps2() - cfg.a_capacity_share * 2.0).abs() < 1e-12);
        assert!(p.short);
    }

    #[test]
    fn the_papers_plan_is_the_papers_pattern_or_none() {
        let cfg = ControllerConfig::default();
        let mut other_shapes = 0;
        for l in (10..=60).map(f64::from) {
            let plan = Plan::new(&cfg, 16.7, l, f64::INFINITY).unwrap();
            let papers = !plan.short && matches!(plan.pattern, Shape::MinJerk(_));
            other_shapes += usize::from(!papers && !plan.short);
            assert_eq!(Plan::paper(&cfg, 16.7, l).is_ok(), papers, "{l} m");
        }
        // The distances where only felbrake's stops reach the point exist.
        assert!(other_shapes > 0);
    }

    #[test]
    fn beyond_the_limit_the_least_jerk_within_it() {
        let cfg = ControllerConfig::default();
        // From 16.7 m/s over 70 m with 2.3 m/s^2 allowed: the minimum-jerk
        // stop would need about 4 m/s^2 (no Segment), the stop of least jerk
        // within the limit plateaus at it, at about 2 m/s^3.
        let p = Plan::from_state(&cfg, 16.7, 0.0, 70.0, 2.3 / cfg.a_capacity_share).unwrap();
        let Shape::Bounded(t) = p.pattern else {
            panic!("{:?}", p.pattern)
        };
        assert!((t.peak_decel_mps2() - 2.3).abs() < 1e-9 && !p.short);
        assert!(t.jerk_mps3() <= FLOOR_JERK_MPS3);
        assert!((p.pattern.at(p.pattern.duration_s()).s_m - 70.0).abs() < 1e-6);
        // Where even that needs a steeper onset than the floor's own (65 m:
        // about 4.4 m/s^3), none: the floor takes the stop.
        assert!(Plan::from_state(&cfg, 16.7, 0.0, 65.0, 2.3 / cfg.a_capacity_share).is_err());
    }
}
