//! What the car is doing, from every sensor, every cycle: the own speed, the
//! gap to the lead, the lead's speed and deceleration, and where the lead
//! will come to rest.
//!
//! The wheel speeds read 0 below their cut-off (3 km/h), where the paper's
//! controller runs open loop. The radar measures the gap `d` and the
//! closing speed `v_rel = v_lead - v`; while the wheels read, the lead's own
//! speed is `v + v_rel`, tracked by an alpha-beta filter that also gives its
//! deceleration. `v` there is the wheel speed of the radar reading's own
//! time, paired by the caller when the frame arrives
//! ([`LeadInput::wheel_mps`]): the radar reports every 50 ms and the wheels
//! every 10, so a reading is up to 50 ms older than the newest wheel speed,
//! and pairing it with that speed makes the lead seem to brake by the own
//! jerk times the skew (0.4 m/s^2 for a pressure rising 5 MPa in 0.5 s at
//! 40 ms). That error moves the lead's stop point closer the harder the car
//! brakes: a positive feedback through the estimate, which behind braking
//! leads swung the pressure between 0.1 and 5 MPa. Below the cut-off the own speed is `v_lead - v_rel` (for a
//! stopped lead, `-v_rel`), so the loop stays closed down to rest.
//!
//! The lead's stop point, seen from our bumper, is `d + v_lead^2 / 2 a_lead`
//! while it brakes (just `d` once it has stopped); it is where the stop is
//! planned to and what the position feedback and the safety floor measure
//! against.
//!
//! Radar readings are checked against dead reckoning (`d_prev + v_rel dt`):
//! a reading further off than `radar_jump_m` is rejected and the gap is
//! carried on by wheel-speed odometry. A jump to a *closer* distance is
//! believed once it has persisted for `radar_confirm_s` (an object cutting
//! in must not be ignored); a jump further away is not believed while
//! braking (the object the stop was planned for does not vanish). A stale
//! radar is carried on by odometry too; both are flagged and logged.

use crate::config::ControllerConfig;
use crate::supervisor::LeadInput;

/// Where the own speed came from this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedSource {
    /// No estimate.
    #[default]
    None,
    /// The wheel speeds (above their cut-off).
    Wheels,
    /// The radar's closing speed and the lead's tracked speed (below the
    /// wheels' cut-off).
    Radar,
    /// Carried on from the last estimate and the measured deceleration.
    Odometry,
}

/// Where the gap came from this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GapSource {
    /// No estimate (no lead seen yet).
    #[default]
    None,
    /// The radar's distance.
    Radar,
    /// Dead reckoning from the last accepted distance (radar stale or
    /// implausible).
    Odometry,
}

/// One cycle's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Own speed, m/s, negative when rolling backwards (NaN when unknown).
    pub v_mps: f64,
    /// Where it came from.
    pub v_source: SpeedSource,
    /// Own deceleration over the last cycle, m/s^2 (positive slowing; NaN
    /// when unknown).
    pub decel_mps2: f64,
    /// Gap to the lead, m (NaN when none).
    pub gap_m: f64,
    /// Where it came from.
    pub gap_source: GapSource,
    /// Closing speed `v - v_lead`, m/s (positive closing; NaN when no lead).
    pub closing_mps: f64,
    /// Lead's speed, m/s (NaN when unknown).
    pub v_lead_mps: f64,
    /// Lead's deceleration, m/s^2 (positive slowing).
    pub a_lead_mps2: f64,
    /// Distance from our bumper to where the lead will be at rest, m
    /// (infinite when it is not stopping).
    pub lead_stop_m: f64,
    /// The lead has stopped.
    pub lead_stopped: bool,
    /// A radar reading was rejected as implausible this cycle.
    pub radar_rejected: bool,
}

impl Estimate {
    const NONE: Self = Self {
        v_mps: f64::NAN,
        v_source: SpeedSource::None,
        decel_mps2: f64::NAN,
        gap_m: f64::NAN,
        gap_source: GapSource::None,
        closing_mps: f64::NAN,
        v_lead_mps: f64::NAN,
        a_lead_mps2: 0.0,
        lead_stop_m: f64::INFINITY,
        lead_stopped: false,
        radar_rejected: false,
    };
}

impl Default for Estimate {
    fn default() -> Self {
        Self::NONE
    }
}

/// The estimator's state between cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimator {
    last: Estimate,
    /// Lead speed and deceleration of the alpha-beta filter.
    v_lead: Option<f64>,
    a_lead: f64,
    /// A closer radar distance waiting to be confirmed: the distance and
    /// for how long it has persisted.
    pending: Option<(f64, f64)>,
    /// How long the lead has been seen braking, s.
    lead_braking_s: f64,
}

impl Default for Estimator {
    fn default() -> Self {
        Self::new()
    }
}

/// Alpha-beta gains of the lead-speed filter at 100 ms: alpha 0.5 lets the
/// speed follow within two or three cycles, beta 0.15 settles the
/// deceleration of a lead that starts braking in about 0.5 s while keeping
/// the radar's 0.02 m/s noise to about 0.05 m/s^2 on it.
const ALPHA: f64 = 0.5;
const BETA: f64 = 0.15;
/// Weight of a radar distance against the dead-reckoned gap.
const GAP_GAIN: f64 = 0.4;

impl Estimator {
    /// Nothing known yet.
    pub fn new() -> Self {
        Self {
            last: Estimate::NONE,
            v_lead: None,
            a_lead: 0.0,
            pending: None,
            lead_braking_s: 0.0,
        }
    }

    /// The last estimate.
    pub fn last(&self) -> &Estimate {
        &self.last
    }

    /// Forgets the gap (a new object, or the stop is over); keeps the
    /// speed.
    pub fn forget_lead(&mut self) {
        self.v_lead = None;
        self.a_lead = 0.0;
        self.pending = None;
        self.lead_braking_s = 0.0;
        self.last.gap_m = f64::NAN;
        self.last.gap_source = GapSource::None;
    }

    /// One cycle. `wheel_mps` is the mean wheel speed (a 0 below the
    /// cut-off), `lead` the radar if fresh and finite, `braking` whether a
    /// stop is under way (a radar jump further away is then not believed).
    pub fn update(
        &mut self,
        cfg: &ControllerConfig,
        wheel_mps: Option<f64>,
        lead: Option<LeadInput>,
        braking: bool,
        dt: f64,
    ) -> Estimate {
        let prev = self.last;
        let cut = cfg.v_sensor_min_mps;
        let mut e = Estimate::NONE;
        let lead = lead.filter(|l| l.valid);

        // 1. The lead's speed, from the wheels and the closing speed, while
        //    the wheels read; predicted on otherwise.
        let v_wheel = v_wheel_now(wheel_mps, cut);
        // Predicted on without a measurement, the lead never speeds up, and
        // one seen stopped stays stopped: otherwise our own rolling back
        // below the cut-off would show as the lead moving off.
        let predicted = self.v_lead.map(|v| {
            if v <= cfg.lead_stopped_mps && v_wheel.is_none() {
                0.0
            } else {
                (v - self.a_lead.max(0.0) * dt).max(0.0)
            }
        });
        match (v_wheel, lead) {
            (Some(v), Some(l)) => {
                let v_at = v_wheel_now(l.wheel_mps.filter(|w| w.is_finite()), cut).unwrap_or(v);
                let raw = (v_at + l.v_rel_mps).max(0.0);
                match predicted {
                    Some(p) if dt > 0.0 => {
                        let r = raw - p;
                        self.v_lead = Some((p + ALPHA * r).max(0.0));
                        self.a_lead -= BETA * r / dt;
                    }
                    _ => self.v_lead = Some(raw),
                }
            }
            _ => self.v_lead = predicted,
        }
        if self.v_lead == Some(0.0) {
            self.a_lead = self.a_lead.max(0.0);
        }
        e.v_lead_mps = self.v_lead.unwrap_or(f64::NAN);
        e.a_lead_mps2 = self.a_lead;
        e.lead_stopped = self.v_lead.is_some_and(|v| v <= cfg.lead_stopped_mps);

        // 2. The own speed. The wheels read its magnitude: a car rolling
        //    backwards from a stopped lead is told by the gap opening.
        (e.v_mps, e.v_source) = match (wheel_mps, v_wheel, lead, self.v_lead) {
            (_, Some(v), Some(l), Some(vl))
                if vl <= cfg.lead_stopped_mps && l.v_rel_mps > 0.5 * v =>
            {
                (-v, SpeedSource::Wheels)
            }
            (_, Some(v), _, _) => (v, SpeedSource::Wheels),
            (Some(_), None, Some(l), Some(vl)) => {
                ((vl - l.v_rel_mps).clamp(-cut, cut), SpeedSource::Radar)
            }
            (Some(_), None, _, _) if prev.v_mps.is_finite() => {
                let a = if prev.decel_mps2.is_finite() {
                    prev.decel_mps2.max(0.0)
                } else {
                    0.0
                };
                let v = if prev.v_mps >= 0.0 {
                    (prev.v_mps - a * dt).clamp(0.0, cut)
                } else {
                    prev.v_mps.max(-cut)
                };
                (v, SpeedSource::Odometry)
            }
            _ => (f64::NAN, SpeedSource::None),
        };
        e.decel_mps2 = if prev.v_mps.is_finite() && e.v_mps.is_finite() && dt > 0.0 {
            (prev.v_mps - e.v_mps) / dt
        } else {
            f64::NAN
        };

        // 3. The gap: the radar, checked against dead reckoning.
        let closing_prev = if prev.closing_mps.is_finite() {
            prev.closing_mps
        } else {
            0.0
        };
        let reckoned = prev
            .gap_m
            .is_finite()
            .then_some(prev.gap_m - closing_prev * dt);
        // An accepted distance is blended with the dead-reckoned one (the
        // closing speed is the radar's own, so this adds no lag): 0.4 takes
        // the radar's 2 cm of noise to about 1 cm.
        let accept = |d: f64, e: &mut Estimate| {
            e.gap_m = match reckoned {
                Some(r) if (d - r).abs() <= cfg.radar_jump_m => r + GAP_GAIN * (d - r),
                _ => d,
            };
            e.gap_source = GapSource::Radar;
        };
        match (lead, reckoned) {
            (Some(l), None) => accept(l.dist_m, &mut e),
            (Some(l), Some(r)) => {
                if (l.dist_m - r).abs() <= cfg.radar_jump_m {
                    self.pending = None;
                    accept(l.dist_m, &mut e);
                } else if l.dist_m < r || !braking {
                    // Closer (or not braking yet): believed once it persists.
                    let held = match self.pending {
                        Some((d, t)) if (l.dist_m - d).abs() <= cfg.radar_jump_m => t + dt,
                        _ => 0.0,
                    };
                    self.pending = Some((l.dist_m, held));
                    if held + 1e-9 >= cfg.radar_confirm_s {
                        self.pending = None;
                        accept(l.dist_m, &mut e);
                    } else {
                        e.radar_rejected = true;
                    }
                } else {
                    e.radar_rejected = true;
                }
            }
            (None, _) => {}
        }
        if e.gap_source == GapSource::None
            && let Some(r) = reckoned
        {
            e.gap_m = r.max(0.0);
            e.gap_source = GapSource::Odometry;
        }
        e.closing_mps = match (e.gap_source, lead) {
            (GapSource::Radar, Some(l)) => -l.v_rel_mps,
            (GapSource::None, _) => f64::NAN,
            _ => match (e.v_mps.is_finite(), self.v_lead) {
                (true, Some(vl)) => e.v_mps - vl,
                (true, None) => e.v_mps,
                _ => closing_prev,
            },
        };

        // 4. Where the lead comes to rest: predicted once it has been seen
        //    braking for `lead_confirm_s`, while the filter's deceleration
        //    settles.
        if self.a_lead >= cfg.lead_decel_min_mps2 {
            self.lead_braking_s += dt;
        } else {
            self.lead_braking_s = 0.0;
        }
        e.lead_stop_m = if !e.gap_m.is_finite() {
            f64::INFINITY
        } else if e.lead_stopped {
            e.gap_m
        } else if self.a_lead >= cfg.lead_decel_min_mps2
            && self.lead_braking_s + 1e-9 >= cfg.lead_confirm_s
        {
            e.gap_m + e.v_lead_mps * e.v_lead_mps / (2.0 * self.a_lead)
        } else {
            f64::INFINITY
        };
        self.last = e;
        e
    }
}

/// The wheel reading when it is a measurement (above the cut-off, or
/// sensors that read down to rest).
fn v_wheel_now(wheel_mps: Option<f64>, cut: f64) -> Option<f64> {
    wheel_mps.filter(|v| *v > 0.0 || cut <= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.1;

    fn lead(d: f64, v_rel: f64) -> Option<LeadInput> {
        Some(LeadInput {
            valid: true,
            dist_m: d,
            v_rel_mps: v_rel,
            wheel_mps: None,
        })
    }

    #[test]
    fn below_the_cut_off_the_radar_gives_the_speed() {
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        let e = est.update(&cfg, Some(5.0), lead(20.0, -5.0), true, DT);
        assert_eq!(e.v_source, SpeedSource::Wheels);
        assert!(e.lead_stopped && (e.lead_stop_m - 20.0).abs() < 1e-12);
        // The wheels read 0: the car still closes at 0.6 m/s.
        let e = est.update(&cfg, Some(0.0), lead(19.5, -0.6), true, DT);
        assert_eq!(e.v_source, SpeedSource::Radar);
        assert!((e.v_mps - 0.6).abs() < 1e-9, "{e:?}");
        // Rolling back: the gap opens.
        let e = est.update(&cfg, Some(0.0), lead(19.55, 0.3), true, DT);
        assert!((e.v_mps + 0.3).abs() < 1e-9, "{e:?}");
        let e = est.update(&cfg, Some(0.0), lead(19.5, -0.6), true, DT);
        assert!((e.v_mps - 0.6).abs() < 1e-9);
        // Radar lost too: odometry, never above the cut-off.
        let e = est.update(&cfg, Some(0.0), None, true, DT);
        assert_eq!(
            (e.v_source, e.gap_source),
            (SpeedSource::Odometry, GapSource::Odometry)
        );
        assert!(e.v_mps <= cfg.v_sensor_min_mps && e.gap_m < 19.5);
    }

    #[test]
    fn a_braking_lead_gives_its_stop_point() {
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        // We hold 15 m/s; the lead brakes from 15 m/s at 4 m/s^2.
        let (mut v_lead, mut d) = (15.0, 30.0);
        let mut e = Estimate::default();
        for _ in 0..15 {
            v_lead = f64::max(v_lead - 4.0 * DT, 0.0);
            d += (v_lead - 15.0) * DT;
            e = est.update(&cfg, Some(15.0), lead(d, v_lead - 15.0), false, DT);
        }
        assert!((e.a_lead_mps2 - 4.0).abs() < 0.3, "{e:?}");
        let truth = d + v_lead * v_lead / 8.0;
        assert!(
            (e.lead_stop_m - truth).abs() < 1.0,
            "{} vs {truth}",
            e.lead_stop_m
        );
        // A lead at constant speed is not stopping.
        let mut est = Estimator::new();
        for _ in 0..10 {
            e = est.update(&cfg, Some(15.0), lead(30.0, 0.0), false, DT);
        }
        assert!(e.lead_stop_m.is_infinite() && !e.lead_stopped);
    }

    #[test]
    fn the_lead_is_judged_by_the_wheel_speed_of_the_radar_time() {
        // A lead at a steady 10 m/s; we brake harder and harder (jerk
        // 4 m/s^3, as when the pressure rises), and every radar reading is
        // 40 ms older than the wheel speeds of the cycle.
        let cfg = ControllerConfig::default();
        let run = |paired: bool| {
            let mut est = Estimator::new();
            let mut worst: f64 = 0.0;
            for k in 0..12 {
                let t = k as f64 * DT;
                let v = |t: f64| 15.0 - 2.0 * t * t;
                let t_radar = t - 0.04;
                let reading = LeadInput {
                    valid: true,
                    dist_m: 30.0,
                    v_rel_mps: 10.0 - v(t_radar),
                    wheel_mps: paired.then_some(v(t_radar)),
                };
                let e = est.update(&cfg, Some(v(t)), Some(reading), false, DT);
                if k >= 6 {
                    worst = worst.max(e.a_lead_mps2.abs());
                }
            }
            worst
        };
        // Unpaired, the lead seems to brake at jerk times skew (0.16 m/s^2
        // here, and with it the stop point it is planned to): the own
        // braking feeds back on itself.
        assert!(run(false) > 0.1, "{}", run(false));
        assert!(run(true) < 0.01, "{}", run(true));
    }

    #[test]
    fn radar_jumps_are_checked_against_odometry() {
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        est.update(&cfg, Some(5.0), lead(20.0, -5.0), true, DT);
        // 15 m further: not believed while braking, odometry goes on.
        let e = est.update(&cfg, Some(5.0), lead(34.5, -5.0), true, DT);
        assert!(e.radar_rejected && e.gap_source == GapSource::Odometry);
        assert!((e.gap_m - 19.5).abs() < 1e-9);
        // Consistent readings are blended with the reckoning.
        let e = est.update(&cfg, Some(5.0), lead(19.1, -5.0), true, DT);
        assert!((e.gap_m - (19.0 + GAP_GAIN * 0.1)).abs() < 1e-9, "{e:?}");
        // 10 m closer: believed once it has persisted radar_confirm_s.
        let mut est = Estimator::new();
        est.update(&cfg, Some(5.0), lead(20.0, -5.0), true, DT);
        let mut d = 9.5;
        let mut n = 0;
        loop {
            let e = est.update(&cfg, Some(5.0), lead(d, -5.0), true, DT);
            if e.gap_source == GapSource::Radar {
                assert!((e.gap_m - d).abs() < 1e-12);
                break;
            }
            assert!(e.radar_rejected);
            d -= 0.5;
            n += 1;
            assert!(n < 10);
        }
        assert_eq!(n, (cfg.radar_confirm_s / DT).round() as usize);
    }
}
