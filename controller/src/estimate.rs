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
//! leads swung the pressure between 0.1 and 5 MPa. Below the cut-off the
//! own speed is `v_lead - v_rel` (for a stopped lead, `-v_rel`), so the
//! loop stays closed down to rest. That reading is up to a radar period
//! old ([`LeadInput::age_s`]); braking at 1 m/s^2, 50 ms is 0.05 m/s, a
//! quarter of the speed in the last centimetres, and taken as it stands it
//! kept the brake on too long and then let it off too fast. It is carried
//! to the cycle's time by the deceleration the measured pressure gives by
//! the brake model (never through rest: a braked car standing still is not
//! decelerating).
//!
//! Taken alone, each reading carries the radar's noise (0.02 m/s) into the
//! speed, and `K_p` turns it into 0.02 A of command a cycle, about 0.06
//! m/s^2 on the nominal brake (3 MPa/A, 0.98 m/s^2 per MPa): in the last
//! metres, where the pattern's deceleration is small, the feedback's
//! swings set the stop's peak 1 s jerk (25 of the 34 worst stops behind
//! standing leads peaked in their last 1.5 s). So below the cut-off the reading is blended half and half with
//! the prediction `v_prev - a dt` from the same deceleration
//! (`RADAR_SPEED_GAIN` 0.5): a complementary filter. What the pressure
//! explains reaches the estimate at once, without lag, so the loop's phase
//! is not given up; only what the model does not explain, its error `da`,
//! is followed with the filter's time constant `dt (1 - K) / K`, a bias of
//! `da dt (1 - K) / K`, while the noise falls to sqrt(K / (2 - K)) of
//! the reading's. K = 0.5 keeps the bias within 0.02 m/s even for a model
//! still 0.2 m/s^2 off (its prior's spread) and gives 0.58 of the noise; a
//! smaller K trades bias for noise (0.3: 0.047 m/s, a quarter of the
//! speed in the last centimetres, for 0.42). In the sweep, behind standing
//! leads, K 1 / 0.5 / 0.3 gave 0.30 / 0.28 / 0.26 m/s^3 of jerk beyond the
//! pattern (p95), the stop error and the roll after the stop unchanged.
//! At rest (`2 v_stopped_mps` and below), and where
//! reading and prediction differ by more than `RADAR_SPEED_GATE_MPS`, the
//! reading is taken as it stands: standing still and rolling back are seen
//! at once.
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

/// The oldest a radar reading is carried forward from, s: two of its
/// 50 ms periods; an older one is stale for the node anyway.
const MAX_READING_AGE_S: f64 = 0.1;

/// Share of the radar's reading in the own speed below the cut-off, the
/// rest the prediction from the last estimate and the pressure (see the
/// module doc for the choice).
const RADAR_SPEED_GAIN: f64 = 0.5;

/// A reading further than this from the prediction is taken as it stands,
/// m/s: five of the radar's 0.02 m/s of noise; beyond it the prediction is
/// what is wrong.
const RADAR_SPEED_GATE_MPS: f64 = 0.1;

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
    /// The lead's speed and deceleration, for where it stops.
    lead: LeadTrack,
    /// The same, filtered slowly, for whether it brakes at all.
    lead_slow: LeadTrack,
    /// A closer radar distance waiting to be confirmed: the distance and
    /// for how long it has persisted.
    pending: Option<(f64, f64)>,
    /// How long the lead has been seen braking, s.
    lead_braking_s: f64,
    /// Last cycle's own speed from the radar as read, before it was
    /// carried to the cycle's time (m/s; NaN when it was not the source).
    v_radar_read_mps: f64,
}

impl Default for Estimator {
    fn default() -> Self {
        Self::new()
    }
}

/// Alpha-beta gains of the lead-speed filter at 100 ms that tells where
/// the lead stops: the steady-state Kalman gains (Kalata's) for the
/// tracking index `lambda = j dt^2 / sigma = 2`, with `j` = 10 m/s^3 the
/// jerk of a lead braking hard (8 m/s^2 within a second) and `sigma` =
/// 0.05 m/s the noise of `v + v_rel` designed for (a radar's range-rate
/// noise is 0.03 to 0.1 m/s; vplant's is 0.02). With
/// `r = (4 + lambda - sqrt(8 lambda + lambda^2)) / 4`: `alpha = 1 - r^2`,
/// `beta = 2 (2 - alpha) - 4 r`. Its deceleration settles within about
/// three cycles of a lead's onset, with
/// `sigma sqrt(2 beta^2 / (alpha (4 - 2 alpha - beta))) / dt` of noise:
/// 0.47 m/s^2 at the design's `sigma`, 0.2 at vplant's. Gains for less
/// noise (0.5 and 0.15) took about 0.6 s to see how hard a lead brakes:
/// its stop point arrived late and too far, and the car had to brake the
/// harder for it once it was known.
const ALPHA: f64 = 0.8541;
const BETA: f64 = 0.7639;
/// Gains of the slow filter, which only tells whether the lead brakes
/// (`lead_decel_min_mps2`, 0.5 m/s^2, about ten of its 0.047 m/s^2 of
/// noise at the design's `sigma`): a lead at constant speed must never
/// look as if it brakes, while the 10 % of a real onset it needs to cross
/// the threshold comes within a cycle or two.
const ALPHA_SLOW: f64 = 0.5;
const BETA_SLOW: f64 = 0.15;
/// One alpha-beta filter of the lead's speed.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LeadTrack {
    /// Speed, m/s (`None`: no lead tracked).
    v: Option<f64>,
    /// Deceleration, m/s^2 (positive slowing).
    a: f64,
}

impl LeadTrack {
    const NONE: Self = Self { v: None, a: 0.0 };

    /// One cycle with the measured speed `raw` (`None`: predicted on).
    /// Measured, the prediction is the filter's own, speeding up included:
    /// without that, a deceleration estimate below zero would have nothing
    /// to pull it back and would wander off with the noise, and a lead
    /// followed for long would then take seconds to be seen braking.
    /// Predicted on without a measurement, the lead never speeds up, and
    /// one seen stopped stays stopped while `hold_stopped` (the wheels below
    /// their cut-off): otherwise our own rolling back there would show as
    /// the lead moving off.
    fn update(
        &mut self,
        raw: Option<f64>,
        hold_stopped: bool,
        stopped_mps: f64,
        (alpha, beta): (f64, f64),
        dt: f64,
    ) {
        match (raw, self.v) {
            (Some(m), Some(v)) if dt > 0.0 => {
                let p = (v - self.a * dt).max(0.0);
                let r = m - p;
                self.v = Some((p + alpha * r).max(0.0));
                self.a -= beta * r / dt;
            }
            (Some(m), _) => self.v = Some(m),
            (None, v) => {
                self.v = v.map(|v| {
                    if v <= stopped_mps && hold_stopped {
                        0.0
                    } else {
                        (v - self.a.max(0.0) * dt).max(0.0)
                    }
                });
            }
        }
        if self.v == Some(0.0) {
            self.a = self.a.max(0.0);
        }
    }
}

/// Weight of a radar distance against the dead-reckoned gap.
const GAP_GAIN: f64 = 0.4;

impl Estimator {
    /// Nothing known yet.
    pub fn new() -> Self {
        Self {
            last: Estimate::NONE,
            lead: LeadTrack::NONE,
            lead_slow: LeadTrack::NONE,
            pending: None,
            lead_braking_s: 0.0,
            v_radar_read_mps: f64::NAN,
        }
    }

    /// The last estimate.
    pub fn last(&self) -> &Estimate {
        &self.last
    }

    /// Forgets the gap (a new object, or the stop is over); keeps the
    /// speed.
    pub fn forget_lead(&mut self) {
        self.lead = LeadTrack::NONE;
        self.lead_slow = LeadTrack::NONE;
        self.pending = None;
        self.lead_braking_s = 0.0;
        self.v_radar_read_mps = f64::NAN;
        self.last.gap_m = f64::NAN;
        self.last.gap_source = GapSource::None;
    }

    /// One cycle. `wheel_mps` is the mean wheel speed (a 0 below the
    /// cut-off), `lead` the radar if fresh and finite, `braking` whether a
    /// stop is under way (a radar jump further away is then not believed),
    /// `decel_model_mps2` the deceleration the measured brake pressure gives
    /// by the brake model, if there is one (it carries a radar reading to
    /// the cycle's time).
    pub fn update(
        &mut self,
        cfg: &ControllerConfig,
        wheel_mps: Option<f64>,
        lead: Option<LeadInput>,
        braking: bool,
        decel_model_mps2: Option<f64>,
        dt: f64,
    ) -> Estimate {
        let prev = self.last;
        let cut = cfg.v_sensor_min_mps;
        let mut e = Estimate::NONE;
        let lead = lead.filter(|l| l.valid);

        // 1. The lead's speed, from the wheels and the closing speed, while
        //    the wheels read; predicted on otherwise.
        let v_wheel = v_wheel_now(wheel_mps, cut);
        let raw = match (v_wheel, lead) {
            (Some(v), Some(l)) => {
                let v_at = v_wheel_now(l.wheel_mps.filter(|w| w.is_finite()), cut).unwrap_or(v);
                Some((v_at + l.v_rel_mps).max(0.0))
            }
            _ => None,
        };
        let hold_stopped = v_wheel.is_none();
        self.lead
            .update(raw, hold_stopped, cfg.lead_stopped_mps, (ALPHA, BETA), dt);
        self.lead_slow.update(
            raw,
            hold_stopped,
            cfg.lead_stopped_mps,
            (ALPHA_SLOW, BETA_SLOW),
            dt,
        );
        e.v_lead_mps = self.lead.v.unwrap_or(f64::NAN);
        e.a_lead_mps2 = self.lead.a;
        // A lead not braking is stopped within what the wheels' scale can
        // make of the own speed (`wheel_scale_tol`); one braking to a stop
        // is followed down to `lead_stopped_mps`, its stop point predicted.
        let not_braking = self.lead_slow.a < cfg.lead_decel_min_mps2;
        let stopped_mps = cfg.lead_stopped_mps
            + if not_braking {
                cfg.wheel_scale_tol * v_wheel.unwrap_or(0.0)
            } else {
                0.0
            };
        e.lead_stopped = self.lead.v.is_some_and(|v| v <= stopped_mps);

        // 2. The own speed. The wheels read its magnitude: a car rolling
        //    backwards from a stopped lead is told by the gap opening.
        (e.v_mps, e.v_source) = match (wheel_mps, v_wheel, lead, self.lead.v) {
            (_, Some(v), Some(l), Some(vl)) if vl <= stopped_mps && l.v_rel_mps > 0.5 * v => {
                (-v, SpeedSource::Wheels)
            }
            (_, Some(v), _, _) => (v, SpeedSource::Wheels),
            (Some(_), None, Some(l), Some(vl)) => {
                // The reading is `age_s` old: carried to this cycle by the
                // deceleration the brake pressure gives, or else by that
                // between the last two readings as read (the estimate's own
                // would feed the correction back into itself and ring), or
                // by the wheels' at the handover.
                let read = vl - l.v_rel_mps;
                let a = match decel_model_mps2 {
                    Some(a) => a,
                    None if self.v_radar_read_mps.is_finite() && dt > 0.0 => {
                        (self.v_radar_read_mps - read) / dt
                    }
                    None => prev.decel_mps2,
                };
                let a = slowing_mps2(a);
                let carried = carried_mps(read, a, reading_age_s(&l));
                self.v_radar_read_mps = read;
                // Blended with the speed the last estimate and the
                // pressure predict (see the module doc); at rest, and where
                // the two disagree by more than noise, the reading alone.
                let pred = carried_mps(prev.v_mps, a, dt);
                let blend = carried > 2.0 * cfg.v_stopped_mps
                    && prev.v_mps > 0.0
                    && pred > 0.0
                    && (carried - pred).abs() <= RADAR_SPEED_GATE_MPS;
                let v = if blend {
                    pred + RADAR_SPEED_GAIN * (carried - pred)
                } else {
                    carried
                };
                (v.clamp(-cut, cut), SpeedSource::Radar)
            }
            (Some(_), None, _, _) if prev.v_mps.is_finite() => {
                let v = carried_mps(prev.v_mps, slowing_mps2(prev.decel_mps2), dt);
                (v.clamp(-cut, cut), SpeedSource::Odometry)
            }
            _ => (f64::NAN, SpeedSource::None),
        };
        if e.v_source != SpeedSource::Radar {
            self.v_radar_read_mps = f64::NAN;
        }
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
            _ => match (e.v_mps.is_finite(), self.lead.v) {
                (true, Some(vl)) => e.v_mps - vl,
                (true, None) => e.v_mps,
                _ => closing_prev,
            },
        };

        // 4. Where the lead comes to rest: predicted once the slow filter
        //    has seen it braking for `lead_confirm_s`, from the fast
        //    filter's deceleration (never below the threshold, so that its
        //    noise cannot put the stop point out of reach).
        if self.lead_slow.a >= cfg.lead_decel_min_mps2 {
            self.lead_braking_s += dt;
        } else {
            self.lead_braking_s = 0.0;
        }
        e.lead_stop_m = if !e.gap_m.is_finite() {
            f64::INFINITY
        } else if e.lead_stopped {
            e.gap_m
        } else if self.lead_slow.a >= cfg.lead_decel_min_mps2
            && self.lead_braking_s + 1e-9 >= cfg.lead_confirm_s
        {
            let a = self.lead.a.max(cfg.lead_decel_min_mps2);
            e.gap_m + e.v_lead_mps * e.v_lead_mps / (2.0 * a)
        } else {
            f64::INFINITY
        };
        self.last = e;
        e
    }
}

/// A deceleration to carry a speed forward by: slowing only, 0 when not
/// known.
fn slowing_mps2(decel_mps2: f64) -> f64 {
    if decel_mps2.is_finite() {
        decel_mps2.max(0.0)
    } else {
        0.0
    }
}

/// A speed carried forward over `t_s` by a deceleration `a_mps2 >= 0`
/// (dead reckoning). Braking slows a car to rest, never through it: a car
/// that stands, braked, is not rolling back by what the pressure would
/// decelerate it by, and one rolling back is carried as it is.
fn carried_mps(v_mps: f64, a_mps2: f64, t_s: f64) -> f64 {
    if v_mps > 0.0 {
        (v_mps - a_mps2 * t_s).max(0.0)
    } else {
        v_mps
    }
}

/// A reading's age, bounded (0 when not known).
fn reading_age_s(l: &LeadInput) -> f64 {
    if l.age_s.is_finite() {
        l.age_s.clamp(0.0, MAX_READING_AGE_S)
    } else {
        0.0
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

    #[test]
    fn dead_reckoning_slows_to_rest_and_not_through_it() {
        assert!((carried_mps(1.0, 2.0, DT) - 0.8).abs() < 1e-12);
        assert_eq!(carried_mps(0.1, 2.0, DT), 0.0);
        assert_eq!(carried_mps(0.0, 2.0, DT), 0.0);
        assert_eq!(carried_mps(-0.2, 2.0, DT), -0.2);
    }

    fn lead(d: f64, v_rel: f64) -> Option<LeadInput> {
        Some(LeadInput {
            valid: true,
            dist_m: d,
            v_rel_mps: v_rel,
            wheel_mps: None,
            age_s: 0.0,
        })
    }

    #[test]
    fn a_radar_reading_is_carried_to_the_cycle_by_the_deceleration() {
        let cfg = ControllerConfig::default();
        let aged =
            |d: f64, v_rel: f64, age_s: f64| lead(d, v_rel).map(|l| LeadInput { age_s, ..l });
        let mut est = Estimator::new();
        est.update(&cfg, Some(2.0), lead(20.0, -2.0), true, Some(1.0), DT);
        // Below the cut-off, a reading 40 ms old while the pressure gives
        // 1 m/s^2: the car is 0.04 m/s slower now than it read.
        let e = est.update(&cfg, Some(0.0), aged(19.9, -0.6, 0.04), true, Some(1.0), DT);
        assert_eq!(e.v_source, SpeedSource::Radar);
        assert!((e.v_mps - 0.56).abs() < 1e-9, "{e:?}");
        // Without a pressure, by the readings' own difference (0.6 - 0.5
        // in 0.1 s): 1 m/s^2 again.
        let e = est.update(&cfg, Some(0.0), aged(19.85, -0.5, 0.04), true, None, DT);
        assert!((e.v_mps - 0.46).abs() < 1e-9, "{e:?}");
        // An age beyond two radar periods is not believed to be that old:
        // 0.4 - 0.1, blended half and half with the prediction, 0.46 - 0.1.
        let e = est.update(&cfg, Some(0.0), aged(19.8, -0.4, 5.0), true, Some(1.0), DT);
        let carried = 0.4 - MAX_READING_AGE_S;
        let expected = 0.36 + RADAR_SPEED_GAIN * (carried - 0.36);
        assert!((e.v_mps - expected).abs() < 1e-9, "{e:?}");
        // A braked car standing still is not carried through rest into
        // rolling back (the pressure does not decelerate a standing car).
        let e = est.update(
            &cfg,
            Some(0.0),
            aged(19.8, -0.01, 0.05),
            true,
            Some(1.0),
            DT,
        );
        assert_eq!(e.v_mps, 0.0, "{e:?}");
        // Nor is a car rolling back made to roll faster.
        let e = est.update(&cfg, Some(0.0), aged(19.8, 0.1, 0.05), true, Some(1.0), DT);
        assert!((e.v_mps + 0.1).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn below_the_cut_off_the_radar_noise_is_filtered_and_a_real_change_is_not() {
        // A car braking at 1 m/s^2 from the cut-off to 0.2 m/s behind a
        // stopped lead, the radar's closing speed with 0.02 m/s of noise
        // (a fixed pseudo-random sequence): the estimate's error against
        // the true speed has less than 0.7 of the readings' spread (the
        // gain 0.5 gives sqrt(1/3) = 0.58) and no bias beyond 0.01 m/s.
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        let mut v = cfg.v_sensor_min_mps + 0.05;
        est.update(&cfg, Some(v), lead(5.0, -v), true, Some(1.0), DT);
        let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut noise = || {
            // Sum of 12 uniforms: near normal, unit variance.
            (0..12)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    (seed >> 11) as f64 / (1u64 << 53) as f64
                })
                .sum::<f64>()
                - 6.0
        };
        let (mut raw2, mut est2, mut bias, mut n) = (0.0, 0.0, 0.0, 0.0);
        let mut d = 5.0;
        while v > 0.2 {
            v -= DT;
            d -= v * DT;
            let r = 0.02 * noise();
            let e = est.update(&cfg, Some(0.0), lead(d, -(v + r)), true, Some(1.0), DT);
            assert_eq!(e.v_source, SpeedSource::Radar);
            raw2 += r * r;
            est2 += (e.v_mps - v).powi(2);
            bias += e.v_mps - v;
            n += 1.0;
        }
        assert!(n >= 5.0);
        let ratio = (est2 / raw2).sqrt();
        assert!(ratio < 0.7, "{ratio}");
        assert!((bias / n).abs() < 0.01, "{}", bias / n);
        // A reading 0.3 m/s off what the pressure predicts is believed at
        // once (the prediction is what is wrong); at rest the reading alone.
        let e = est.update(&cfg, Some(0.0), lead(d, -(v + 0.3)), true, Some(1.0), DT);
        assert!((e.v_mps - (v + 0.3)).abs() < 1e-9, "{e:?}");
        let e = est.update(&cfg, Some(0.0), lead(d, -0.05), true, Some(0.0), DT);
        assert!((e.v_mps - 0.05).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn a_standing_car_seen_on_wheels_that_read_fast_is_stopped() {
        // 14 m/s true, the wheels 4 % fast: the standing car ahead reads
        // 0.56 m/s, above lead_stopped_mps, and is not braking.
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        let (v_true, v_wheels) = (14.0, 14.0 * 1.04);
        let mut d = 80.0;
        let mut e = Estimate::NONE;
        for _ in 0..20 {
            d -= v_true * DT;
            e = est.update(&cfg, Some(v_wheels), lead(d, -v_true), false, None, DT);
        }
        assert!(e.v_lead_mps > cfg.lead_stopped_mps, "{e:?}");
        assert!(e.lead_stopped && (e.lead_stop_m - d).abs() < 1e-9, "{e:?}");
        // Without the tolerance it would never be braked for.
        let strict = ControllerConfig {
            wheel_scale_tol: 0.0,
            ..cfg
        };
        let mut est = Estimator::new();
        let mut d = 80.0;
        for _ in 0..20 {
            d -= v_true * DT;
            e = est.update(&strict, Some(v_wheels), lead(d, -v_true), false, None, DT);
        }
        assert!(!e.lead_stopped && e.lead_stop_m.is_infinite(), "{e:?}");
    }

    #[test]
    fn a_lead_braking_to_a_stop_is_followed_down_to_lead_stopped_mps() {
        // A lead braking at 3 m/s^2, now at 1 m/s, we at 14 m/s: its stop
        // point is predicted, not taken to be where it is.
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        let (mut d, mut v_lead) = (30.0, 7.0);
        let mut e = Estimate::NONE;
        while v_lead > 1.0 {
            v_lead -= 3.0 * DT;
            d -= (14.0 - v_lead) * DT;
            e = est.update(&cfg, Some(14.0), lead(d, v_lead - 14.0), false, None, DT);
        }
        assert!(!e.lead_stopped, "{e:?}");
        assert!(e.lead_stop_m > d + 0.1, "{e:?}");
    }

    #[test]
    fn below_the_cut_off_the_radar_gives_the_speed() {
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        let e = est.update(&cfg, Some(5.0), lead(20.0, -5.0), true, None, DT);
        assert_eq!(e.v_source, SpeedSource::Wheels);
        assert!(e.lead_stopped && (e.lead_stop_m - 20.0).abs() < 1e-12);
        // The wheels read 0: the car still closes at 0.6 m/s.
        let e = est.update(&cfg, Some(0.0), lead(19.5, -0.6), true, None, DT);
        assert_eq!(e.v_source, SpeedSource::Radar);
        assert!((e.v_mps - 0.6).abs() < 1e-9, "{e:?}");
        // Rolling back: the gap opens.
        let e = est.update(&cfg, Some(0.0), lead(19.55, 0.3), true, None, DT);
        assert!((e.v_mps + 0.3).abs() < 1e-9, "{e:?}");
        let e = est.update(&cfg, Some(0.0), lead(19.5, -0.6), true, None, DT);
        assert!((e.v_mps - 0.6).abs() < 1e-9);
        // Radar lost too: odometry, never above the cut-off.
        let e = est.update(&cfg, Some(0.0), None, true, None, DT);
        assert_eq!(
            (e.v_source, e.gap_source),
            (SpeedSource::Odometry, GapSource::Odometry)
        );
        assert!(e.v_mps <= cfg.v_sensor_min_mps && e.gap_m < 19.5);
    }

    #[test]
    fn the_lead_filter_gains_are_kalatas_for_the_design_index() {
        let lambda: f64 = 10.0 * DT * DT / 0.05;
        let r = (4.0 + lambda - (8.0 * lambda + lambda * lambda).sqrt()) / 4.0;
        let alpha = 1.0 - r * r;
        let beta = 2.0 * (2.0 - alpha) - 4.0 * r;
        assert!((ALPHA - alpha).abs() < 1e-4 && (BETA - beta).abs() < 1e-4);
        // Stable: 0 < alpha < 2, 0 < beta < 4 - 2 alpha.
        const { assert!(ALPHA > 0.0 && ALPHA < 2.0 && BETA > 0.0 && BETA < 4.0 - 2.0 * ALPHA) };
    }

    #[test]
    fn a_lead_at_constant_speed_never_seems_to_stop() {
        // Ten minutes behind a lead at 15 m/s, `v + v_rel` with the
        // design's 0.05 m/s of noise: the fast filter's deceleration
        // crosses the threshold now and then, the slow one never, and no
        // stop point is ever predicted.
        let cfg = ControllerConfig::default();
        let mut est = Estimator::new();
        let mut uniform = crate::testing::uniform(0x2545_f491_4f6c_dd1d);
        let (mut fast_crossings, mut stops) = (0, 0);
        for _ in 0..6000 {
            let noise = 0.05 * ((0..12).map(|_| uniform()).sum::<f64>() - 6.0);
            let e = est.update(&cfg, Some(15.0), lead(30.0, noise), false, None, DT);
            fast_crossings += usize::from(e.a_lead_mps2 >= cfg.lead_decel_min_mps2);
            stops += usize::from(e.lead_stop_m.is_finite());
        }
        assert!(
            fast_crossings > 0,
            "the test's noise is too weak to show anything"
        );
        assert_eq!(stops, 0);
        // Then it brakes at 3 m/s^2: seen within three cycles, however long
        // it was followed (a deceleration estimate left to wander below
        // zero would take seconds).
        let mut v_lead = 15.0;
        let mut seen = None;
        for k in 0..20 {
            v_lead -= 3.0 * DT;
            let noise = 0.05 * ((0..12).map(|_| uniform()).sum::<f64>() - 6.0);
            let e = est.update(
                &cfg,
                Some(15.0),
                lead(30.0, v_lead - 15.0 + noise),
                false,
                None,
                DT,
            );
            if e.lead_stop_m.is_finite() {
                seen = Some(k);
                break;
            }
        }
        assert!(seen.is_some_and(|k| k < 3), "{seen:?}");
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
            e = est.update(&cfg, Some(15.0), lead(d, v_lead - 15.0), false, None, DT);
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
            e = est.update(&cfg, Some(15.0), lead(30.0, 0.0), false, None, DT);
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
                    age_s: 0.0,
                };
                let e = est.update(&cfg, Some(v(t)), Some(reading), false, None, DT);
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
        est.update(&cfg, Some(5.0), lead(20.0, -5.0), true, None, DT);
        // 15 m further: not believed while braking, odometry goes on.
        let e = est.update(&cfg, Some(5.0), lead(34.5, -5.0), true, None, DT);
        assert!(e.radar_rejected && e.gap_source == GapSource::Odometry);
        assert!((e.gap_m - 19.5).abs() < 1e-9);
        // Consistent readings are blended with the reckoning.
        let e = est.update(&cfg, Some(5.0), lead(19.1, -5.0), true, None, DT);
        assert!((e.gap_m - (19.0 + GAP_GAIN * 0.1)).abs() < 1e-9, "{e:?}");
        // 10 m closer: believed once it has persisted radar_confirm_s.
        let mut est = Estimator::new();
        est.update(&cfg, Some(5.0), lead(20.0, -5.0), true, None, DT);
        let mut d = 9.5;
        let mut n = 0;
        loop {
            let e = est.update(&cfg, Some(5.0), lead(d, -5.0), true, None, DT);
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
