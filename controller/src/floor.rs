//! The safety floor: a check of the command against physics, independent of
//! the network and of the pattern.
//!
//! Each cycle the deceleration still needed to stop at the stop point at a
//! constant rate, `a_req = v^2 / 2 r`, is compared with what the command
//! will give by the inverse brake model ([`crate::brake_model`]). The
//! minimum-jerk pattern itself needs up to 0.89 `A_max` of it (0.79 `T1`
//! into the ramp; `A_max / 2` at its start), so `a_req` above
//! `floor_engage` (1.0) times the plan's `A_max` means the car is closer
//! than any point of the plan allows for. (Where the brake model has found
//! the brake weaker than the plan assumed, the capacity share
//! `a_capacity_share` of what `i_max` gives takes the place of `A_max`.)
//! The floor then raises the command to the current that gives
//! `a_req + floor_margin (a_req - c)`, up to `i_max`, until `a_req` has
//! fallen back below 80 % of the engagement level; `c >= 0` is what the car
//! slows by with the brake off (the brake model's offset, 0 on a
//! downgrade), so the margin is on the brake's share only.
//!
//! The supervisor raises the command towards the floor's current at a
//! bounded jerk (2.5 m/s^3 on the strongest brake the model has not ruled
//! out, [`BrakeModel::decel_per_mpa_upper`]), the margin paying for the
//! ramp, and at once
//! only where the deceleration needed is above [`NEAR_CAPACITY`] (0.9) of
//! what the brake can give. Engaging at the capacity share (0.8) is not
//! being near the capacity: a ramp of `da` at jerk `j` costs about
//! `da^2 / 2 j` of speed, `v da^2 / 2 j` of distance, which raises `a_req`
//! by that times `a_req / r v`, a few per cent for `da` of 1 m/s^2 at
//! 10 m/s with 20 m to go; with 10 % of the capacity in hand that is
//! affordable. Applied at once there, the floor's step was the largest
//! 1 s jerk of the sweep's weak brakes (0.93 m/s^3 beyond the pattern's
//! own, now 0.83).
//!
//! Recomputed every cycle, the floor is itself a stopping law: holding
//! `a = a_req + m (a_req - c)` gives `d(v^2)/dr = (1 + m) v^2 / r - 2 m c`,
//! whose solutions are `v^2 = 2 c r + A r^(1 + m)`: speed and distance reach
//! zero together at the stop point, the car coasting into it at the end,
//! rather than short of it (a margin on the whole of `a_req` would stop an
//! uphill car short, `v^2` falling below the coasting line `2 c r`). Past the stop point the floor is always engaged and `r` counts as
//! 5 cm, so that a car creeping past is braked firmly but not with a jolt.

use crate::brake_model::BrakeModel;
use crate::config::ControllerConfig;
use crate::estimate::Estimate;

/// Smallest distance `a_req` is computed over, m.
const R_MIN_M: f64 = 0.05;

/// The most jerk the safety floor rises with when the brake is not near
/// its capacity, m/s^3 (ISO 15622's limit, 2.5 m/s^3 averaged over 1 s).
pub const FLOOR_JERK_MPS3: f64 = 2.5;

/// Share of the brake's capacity above which the floor's current is applied
/// at once rather than ramped (see the module doc).
pub const NEAR_CAPACITY: f64 = 0.9;

/// What the floor found this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FloorOut {
    /// Constant deceleration that stops at the stop point, m/s^2.
    pub a_req_mps2: f64,
    /// Deceleration the law's command gives by the brake model, m/s^2.
    pub a_cmd_mps2: f64,
    /// Current the floor asks for when active, A.
    pub i_floor_a: f64,
    /// The floor is engaged.
    pub active: bool,
    /// Even `i_max` gives less than needed by the model.
    pub beyond_capacity: bool,
    /// `a_req` exceeds the capacity share (`a_capacity_share` of what
    /// `i_max` gives): the floor is to be reached at once, not ramped.
    pub near_capacity: bool,
}

/// One cycle's situation as the floor sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorInput {
    /// Own speed, m/s.
    pub v_mps: f64,
    /// Distance to the stop point, m.
    pub r_m: f64,
    /// The law's command, A.
    pub i_law_a: f64,
    /// The plan's `A_max`, m/s^2.
    pub a_plan_mps2: f64,
    /// Behind a lead still braking, no plan within the limits stops short
    /// of the point (the plan is `short`): an emergency stop.
    pub emergency: bool,
    /// The floor was engaged last cycle (the engagement's hysteresis).
    pub was_active: bool,
    /// The estimate, when the lead is still moving (its gap, closing speed,
    /// speed and deceleration are used).
    pub lead: Option<Estimate>,
}

/// The floor for one cycle.
pub fn floor(cfg: &ControllerConfig, model: &BrakeModel, inp: &FloorInput) -> FloorOut {
    let FloorInput {
        v_mps,
        r_m,
        i_law_a,
        a_plan_mps2,
        emergency,
        was_active,
        lead,
    } = *inp;
    let mut f = FloorOut {
        a_cmd_mps2: model.decel_mps2(i_law_a),
        ..FloorOut::default()
    };
    if !(v_mps.is_finite() && r_m.is_finite()) || v_mps <= cfg.v_stopped_mps {
        return f;
    }
    f.a_req_mps2 = v_mps * v_mps / (2.0 * r_m.max(R_MIN_M));
    // A lead still braking: the gap must not close below half the stop gap
    // on the way either. With constant decelerations the gap
    // `d - w t + (a - a_L) t^2 / 2` is least at `t* = w / (a - a_L)`, so
    // `a = a_L + w^2 / 2 (d - d_min)` holds it at `d_min`, which binds only
    // if that least point comes before the lead stops (`t* < v_L / a_L`);
    // after it, the stop point is the constraint.
    if let Some(l) = lead.as_ref()
        && l.closing_mps > 0.0
        && l.a_lead_mps2 > 0.0
        && l.gap_m.is_finite()
    {
        let room = (l.gap_m - 0.5 * cfg.stop_gap_m).max(R_MIN_M);
        let t_star = 2.0 * room / l.closing_mps;
        if t_star < l.v_lead_mps / l.a_lead_mps2 {
            let a = l.a_lead_mps2 + l.closing_mps * l.closing_mps / (2.0 * room);
            f.a_req_mps2 = f.a_req_mps2.max(a);
        }
    }
    // Engaged earlier when the brake turns out weaker than the plan
    // assumed: the plan's A_max or the capacity share, whichever is less.
    let capacity = model.capacity_mps2(cfg.i_max_a);
    // An emergency stop (behind a lead still braking, no plan within the
    // limits stops short of the point): the floor watches it against half
    // the comfort limit rather than the plan's A_max, so that its constant
    // deceleration (the least peak that stops at the point) takes over at
    // once. A plan only raised above the comfort limit is not one: it is
    // the minimum-jerk stop from the moving state, re-planned as the
    // lead's stop point is refined, and the floor taking it over at half
    // the comfort limit replaced that smooth stop by its own
    // constant-deceleration law, with a ramp in and a step out: behind
    // braking leads, 1.14 m/s^3 of 1 s jerk (p95) beyond what the stop
    // itself needs, 0.91 without (the sweep, same points, no collision).
    let a_ref = if emergency {
        0.5 * a_plan_mps2.min(cfg.a_max_mps2)
    } else {
        a_plan_mps2
    };
    let engage = cfg.floor_engage * a_ref.min(cfg.a_capacity_share * capacity);
    let threshold = if was_active { 0.8 * engage } else { engage };
    let past = r_m <= 0.0;
    if !past && (f.a_req_mps2 < threshold || f.a_req_mps2 <= f.a_cmd_mps2 && !was_active) {
        return f;
    }
    // The margin goes on the brake's share only: where the car slows by
    // itself (c > 0, an upgrade, the clutch out) a margin on the whole of
    // `a_req` would take off speed the brake cannot give back.
    let c = model.decel_off_mps2().max(0.0);
    let a_want = f.a_req_mps2 + cfg.floor_margin * (f.a_req_mps2 - c).max(0.0);
    f.active = true;
    f.i_floor_a = model.current_for(a_want).min(cfg.i_max_a);
    f.beyond_capacity = capacity < a_want;
    f.near_capacity = f.a_req_mps2 > NEAR_CAPACITY * capacity;
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::brake_model::BrakeModelConfig;

    /// Speed, distance, the law's current and the plan's A_max; no
    /// emergency, not engaged before, no moving lead.
    fn at(v_mps: f64, r_m: f64, i_law_a: f64, a_plan_mps2: f64) -> FloorInput {
        FloorInput {
            v_mps,
            r_m,
            i_law_a,
            a_plan_mps2,
            emergency: false,
            was_active: false,
            lead: None,
        }
    }

    #[test]
    fn engages_only_well_behind_the_plan() {
        let cfg = ControllerConfig::default();
        let m = BrakeModel::new(BrakeModelConfig::default());
        let a_plan = cfg.a_max_mps2;
        // On the pattern: at the start of the ramp a_req = A_max / 2.
        let v: f64 = 30.0 / 3.6;
        let r = v * v / a_plan;
        assert!(!floor(&cfg, &m, &at(v, r, 0.0, a_plan)).active);
        // 40 % of the distance left: a_req = 1.25 A_max, engaged, at
        // (1 + m) a_req.
        let f = floor(&cfg, &m, &at(v, 0.4 * r, 0.0, a_plan));
        assert!(f.active && !f.beyond_capacity && !f.near_capacity);
        let c = m.decel_off_mps2();
        let want = 1.25 * a_plan + cfg.floor_margin * (1.25 * a_plan - c);
        assert!((m.decel_mps2(f.i_floor_a) - want).abs() < 1e-9);
        // Not when the law already brakes harder than needed.
        assert!(!floor(&cfg, &m, &at(v, 0.4 * r, 2.0, a_plan)).active);
        // Engaged by the capacity share but with a tenth of the capacity in
        // hand: ramped, not applied at once; within a tenth of it: at once.
        let cap = m.capacity_mps2(cfg.i_max_a);
        let r_at = |share: f64| v * v / (2.0 * share * cap);
        let weak_plan = 2.0 * cap;
        let f = floor(&cfg, &m, &at(v, r_at(0.85), 0.0, weak_plan));
        assert!(f.active && !f.near_capacity, "{f:?}");
        let f = floor(&cfg, &m, &at(v, r_at(0.95), 0.0, weak_plan));
        assert!(f.active && f.near_capacity, "{f:?}");
        // Beyond what the brake can give: i_max, and said so.
        let f = floor(&cfg, &m, &at(v, 2.0, 0.0, a_plan));
        assert!(f.active && f.beyond_capacity && f.near_capacity && f.i_floor_a == cfg.i_max_a);
        // At rest, nothing to do.
        assert!(!floor(&cfg, &m, &at(0.0, -1.0, 0.0, a_plan)).active);
    }

    #[test]
    fn held_to_the_end_it_stops_at_the_point_uphill_and_down() {
        // The floor as the only law (engaged from the start, behind a plan
        // of A_max 0.1, and kept), the model exact: the car slows by c (an
        // upgrade, c = 1.0; flat; a downgrade, c = -0.4) plus what the
        // floor's current gives, from 7 m/s with 20 m to go (a_req 1.2).
        let cfg = ControllerConfig::default();
        for c in [1.0, 0.15, -0.4] {
            let m = BrakeModel::new(BrakeModelConfig {
                decel_off_mps2: c,
                ..BrakeModelConfig::default()
            });
            let (mut v, mut r, dt) = (7.0f64, 20.0f64, 1e-3);
            let mut was_active = false;
            let mut steps = 0;
            while v > cfg.v_stopped_mps && steps < 100_000 {
                steps += 1;
                let f = floor(
                    &cfg,
                    &m,
                    &FloorInput {
                        was_active,
                        ..at(v, r, 0.0, 0.1)
                    },
                );
                was_active = f.active;
                // Disengaged (only at the very end), the car is kept from
                // speeding up.
                let a = if f.active {
                    m.decel_mps2(f.i_floor_a)
                } else {
                    c.max(0.0)
                };
                v -= a * dt;
                r -= v * dt;
            }
            assert!(r.abs() < 0.1, "c = {c}: stopped {r} m from the point");
        }
    }

    #[test]
    fn a_lead_braking_gently_is_not_hit_on_the_way() {
        let cfg = ControllerConfig::default();
        let m = BrakeModel::new(BrakeModelConfig::default());
        // 15 m/s closing at 5 m/s on a lead at 10 m/s braking at 1 m/s^2,
        // 10 m ahead: the stop point is far (the lead needs 50 m), but the
        // gap would close within 2.9 s, before the lead stops (10 s).
        let lead = Estimate {
            gap_m: 10.0,
            closing_mps: 5.0,
            v_lead_mps: 10.0,
            a_lead_mps2: 1.0,
            ..Estimate::default()
        };
        let f = floor(
            &cfg,
            &m,
            &FloorInput {
                lead: Some(lead),
                ..at(15.0, 55.0, 0.0, 2.0)
            },
        );
        let want = 1.0 + 25.0 / (2.0 * 8.5);
        assert!(f.active && (f.a_req_mps2 - want).abs() < 1e-9, "{f:?}");
        // A lead about to stop: only the stop point counts.
        let stopping = Estimate {
            v_lead_mps: 1.0,
            ..lead
        };
        let f = floor(
            &cfg,
            &m,
            &FloorInput {
                lead: Some(stopping),
                ..at(15.0, 55.0, 0.0, 2.0)
            },
        );
        assert!((f.a_req_mps2 - 225.0 / 110.0).abs() < 1e-9);
    }

    #[test]
    fn the_floor_alone_stops_at_the_stop_point() {
        // A perfect brake following the floor from far behind the plan.
        let cfg = ControllerConfig::default();
        let m = BrakeModel::new(BrakeModelConfig::default());
        let (mut v, mut r, dt) = (10.0f64, 30.0f64, 0.01);
        let mut active = false;
        while v > cfg.v_stopped_mps {
            let f = floor(
                &cfg,
                &m,
                &FloorInput {
                    was_active: active,
                    ..at(v, r, 0.0, 1.0)
                },
            );
            active = f.active;
            let a = if f.active {
                m.decel_mps2(f.i_floor_a)
            } else {
                0.0
            };
            r -= v * dt;
            v = (v - a * dt).max(0.0);
        }
        // Within the last 5 cm `a_req` is taken over 5 cm, and below
        // v_stopped the floor lets go (the terminal phase takes over there).
        assert!(r > -0.15 && r < 0.3, "stopped {r} m from the stop point");
    }
}
