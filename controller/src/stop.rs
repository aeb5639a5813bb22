//! The terminal phase: the last metres below the wheels' cut-off, coming
//! to rest, and holding (after Autoware's smooth_stop, as its own small
//! piece beside the law).
//!
//! - Terminal: the wheels read 0 (the speed comes from the radar or from
//!   odometry) or the pattern has ended.
//! - While terminal and the gap is closing, the command never falls below
//!   the current that keeps the car from speeding up on the grade it is on
//!   (`c` of the brake model; on the falling branch of the hysteresis, the
//!   branch a falling command is on), so the car cannot creep down a grade
//!   unseen.
//! - Once at or past the stop point, or at rest, the command is never
//!   reduced while the gap is closing or the car stands; at rest it is at
//!   least the hold current.
//! - Rolling backwards (the gap opening from a stopped lead), the command
//!   rises by `hold_step_a` a cycle from at least the hold current.
//! - Holding is entered on evidence, not on a timer: the speed at or below
//!   `v_stopped_mps` *and* the gap steady within `rest_gap_tol_m`, both for
//!   `stop_confirm_s`. The hold current is the largest of the current at
//!   the stop, the model's current that holds on this grade with
//!   `hold_margin_mps2` to spare, and `i_hold_a`; if the car moves while
//!   holding, it is raised by `hold_step_a` each cycle.

use crate::brake_model::BrakeModel;
use crate::config::ControllerConfig;
use crate::estimate::{Estimate, GapSource, SpeedSource};

/// The terminal phase's state within one stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terminal {
    /// How long the rest evidence has held, s.
    rest_s: f64,
    /// Low-passed gap, m, and its value when the evidence began.
    gap_lp_m: f64,
    gap_ref_m: f64,
}

/// The terminal phase's effect on one cycle's command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TerminalOut {
    /// The terminal phase is active.
    pub active: bool,
    /// The command after its limits, A.
    pub i_a: f64,
    /// The command was raised by them.
    pub raised: bool,
}

impl Default for Terminal {
    fn default() -> Self {
        Self::new()
    }
}

impl Terminal {
    /// A new stop.
    pub fn new() -> Self {
        Self {
            rest_s: 0.0,
            gap_lp_m: f64::NAN,
            gap_ref_m: f64::NAN,
        }
    }

    /// Whether the terminal phase applies: wheels at 0, or the pattern over.
    pub fn applies(est: &Estimate, pattern_over: bool) -> bool {
        pattern_over || matches!(est.v_source, SpeedSource::Radar | SpeedSource::Odometry)
    }

    /// Limits the law's command `i_a` in the terminal phase; `i_prev_a` is
    /// the last command sent, `r_m` the distance to the stop point.
    pub fn limit(
        cfg: &ControllerConfig,
        model: &BrakeModel,
        est: &Estimate,
        r_m: f64,
        i_a: f64,
        i_prev_a: f64,
        pattern_over: bool,
    ) -> TerminalOut {
        let mut out = TerminalOut {
            active: Self::applies(est, pattern_over),
            i_a,
            raised: false,
        };
        if !out.active {
            return out;
        }
        let hold = Self::hold_current(cfg, model, 0.0);
        // Unknown speed (NaN) counts as rolling back.
        let floor = if est.v_mps.is_nan() || est.v_mps < -cfg.v_stopped_mps {
            // Rolling backwards (or no speed at all): brake harder.
            (i_prev_a + cfg.hold_step_a).max(hold)
        } else if est.v_mps <= 2.0 * cfg.v_stopped_mps {
            // At rest, with a band above it so that the radar's noise on a
            // car standing still does not let the brake off. The car may
            // still be rolling its last centimetres in the band: there the
            // hold current is approached in steps of `hold_step_a`, not at
            // once (a step of 0.15 A was a 5 m/s^3 jolt as the car came to
            // rest); at `v_stopped_mps` and below it is applied.
            if est.v_mps > cfg.v_stopped_mps {
                i_prev_a.max(hold.min(i_prev_a + cfg.hold_step_a))
            } else {
                i_prev_a.max(hold)
            }
        } else if r_m > 0.0 {
            model.current_for_falling(0.0)
        } else {
            i_prev_a.max(model.current_for_falling(0.0))
        };
        if floor > i_a {
            out.i_a = floor;
            out.raised = true;
        }
        out
    }

    /// Accumulates the rest evidence; true once it is complete.
    pub fn at_rest(&mut self, cfg: &ControllerConfig, est: &Estimate, dt: f64) -> bool {
        let still = est.v_mps.abs() <= cfg.v_stopped_mps
            && matches!(est.v_source, SpeedSource::Radar | SpeedSource::Wheels)
            && est.gap_source == GapSource::Radar;
        if !still {
            self.rest_s = 0.0;
            self.gap_lp_m = est.gap_m;
            self.gap_ref_m = est.gap_m;
            return false;
        }
        // A light low-pass (0.3 per cycle) takes the radar's 2 cm noise off
        // the gap before it is compared.
        self.gap_lp_m = if self.gap_lp_m.is_finite() {
            self.gap_lp_m + 0.3 * (est.gap_m - self.gap_lp_m)
        } else {
            est.gap_m
        };
        if self.rest_s == 0.0 || (self.gap_lp_m - self.gap_ref_m).abs() > cfg.rest_gap_tol_m {
            self.gap_ref_m = self.gap_lp_m;
            self.rest_s = 0.0;
        }
        self.rest_s += dt;
        self.rest_s + 1e-9 >= cfg.stop_confirm_s
    }

    /// The current to hold with, A, given the current at the stop.
    pub fn hold_current(cfg: &ControllerConfig, model: &BrakeModel, i_stop_a: f64) -> f64 {
        model
            .hold_current_a(cfg.hold_margin_mps2)
            .max(i_stop_a)
            .max(cfg.i_hold_a)
            .min(cfg.i_max_a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::brake_model::BrakeModelConfig;

    fn est(v: f64, src: SpeedSource, gap: f64) -> Estimate {
        Estimate {
            v_mps: v,
            v_source: src,
            gap_m: gap,
            gap_source: GapSource::Radar,
            ..Estimate::default()
        }
    }

    #[test]
    fn never_reduced_while_closing_past_the_target_or_at_rest() {
        let cfg = ControllerConfig::default();
        let m = BrakeModel::new(BrakeModelConfig::default());
        // Above the cut-off, on the pattern: untouched.
        let e = est(5.0, SpeedSource::Wheels, 20.0);
        let o = Terminal::limit(&cfg, &m, &e, 17.0, 0.2, 1.0, false);
        assert!(!o.active && o.i_a == 0.2);
        // Below the cut-off, short of the target: may come down, not below
        // what keeps the car from speeding up.
        let e = est(0.5, SpeedSource::Radar, 3.3);
        let o = Terminal::limit(&cfg, &m, &e, 0.3, 0.0, 1.0, false);
        assert!(o.active && o.raised && (o.i_a - m.current_for_falling(0.0)).abs() < 1e-12);
        // Past the target and closing: not reduced at all.
        let o = Terminal::limit(&cfg, &m, &e, -0.02, 0.4, 1.0, false);
        assert!(o.i_a == 1.0);
        // At rest: not reduced either, and at least the hold current.
        let e = est(0.0, SpeedSource::Radar, 3.1);
        assert!(Terminal::limit(&cfg, &m, &e, 0.1, 0.0, 0.7, true).i_a == 0.7);
        let hold = Terminal::hold_current(&cfg, &m, 0.0);
        assert!(Terminal::limit(&cfg, &m, &e, 0.1, 0.0, 0.0, true).i_a == hold);
        // Still rolling its last centimetres, in the band above rest: the
        // hold current approached a step at a time, not at once.
        let e = est(1.5 * cfg.v_stopped_mps, SpeedSource::Radar, 3.05);
        let o = Terminal::limit(&cfg, &m, &e, 0.05, 0.0, hold - 0.15, false);
        assert!(
            (o.i_a - (hold - 0.15 + cfg.hold_step_a)).abs() < 1e-12,
            "{o:?}"
        );
        let o = Terminal::limit(&cfg, &m, &e, 0.05, 0.0, hold - 0.05, false);
        assert!((o.i_a - hold).abs() < 1e-12, "{o:?}");
        // Rolling back: more each cycle.
        let e = est(-0.2, SpeedSource::Radar, 3.2);
        let o = Terminal::limit(&cfg, &m, &e, 0.1, 0.0, 1.0, true);
        assert!((o.i_a - (1.0 + cfg.hold_step_a)).abs() < 1e-12);
    }

    #[test]
    fn holding_needs_rest_and_a_steady_gap() {
        let cfg = ControllerConfig::default();
        let mut t = Terminal::new();
        let n = (cfg.stop_confirm_s / 0.1).round() as usize;
        // Slow but steadily closing by 4 cm a cycle: never at rest.
        for k in 0..20 {
            let e = est(0.04, SpeedSource::Radar, 3.5 - 0.04 * k as f64);
            assert!(!t.at_rest(&cfg, &e, 0.1), "cycle {k}");
        }
        // Still: at rest after stop_confirm_s.
        let mut t = Terminal::new();
        let mut got = None;
        for k in 0..20 {
            let e = est(0.0, SpeedSource::Radar, 3.0 + 0.01 * (k % 2) as f64);
            if t.at_rest(&cfg, &e, 0.1) {
                got = Some(k + 1);
                break;
            }
        }
        assert_eq!(got, Some(n));
        // Without the radar there is no evidence.
        let mut t = Terminal::new();
        let mut e = est(0.0, SpeedSource::Odometry, 3.0);
        e.gap_source = GapSource::Odometry;
        assert!((0..20).all(|_| !t.at_rest(&cfg, &e, 0.1)));
    }

    #[test]
    fn the_hold_current_covers_the_grade() {
        let cfg = ControllerConfig::default();
        let mut m = BrakeModel::new(BrakeModelConfig::default());
        // A car that rolls at 0.45 m/s^2 with the brake off (-6 %) and
        // brakes weakly (0.55 m/s^2 per MPa).
        for k in 0..80 {
            let p = 1.0 + (0.3 * f64::from(k)).sin().abs() * 2.0;
            m.observe(p, 0.55 * p - 0.45);
        }
        let i = Terminal::hold_current(&cfg, &m, 0.0);
        assert!(m.decel_mps2(i) >= cfg.hold_margin_mps2 - 1e-9);
        assert!(i >= cfg.i_hold_a);
    }
}
