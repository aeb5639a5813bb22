//! The brake as the controller understands it: what deceleration a
//! solenoid current gives, its inverse, the most it can give, and the
//! current that holds the car where it stands.
//!
//! Two halves. Current to pressure is the actuator's calibration (its data
//! sheet: `mpa_per_a` above `i_threshold_a` on the rising branch of the
//! hysteresis loop of Figure 13, the conservative one). Pressure to
//! deceleration depends on the car (mass, pads, grade), so it is learned
//! online by recursive least squares from the measured pressure and the
//! measured deceleration:
//!
//! `decel = b p + c`, `b` in m/s^2 per MPa, `c` the deceleration with the
//! brake off (rolling resistance plus grade, negative downhill, minus any
//! engine force).
//!
//! The least squares weigh the prior against a cycle's measurement by the
//! ratio of their variances (`decel_noise_mps2`). With the noise taken as
//! 1 m/s^2, the prior weighed as much as eleven cycles of data at 1 MPa:
//! behind a lead braking at 4.9 m/s^2 (a sweep point, its brake about 1.0
//! m/s^2 per MPa) the model had 0.67 two cycles into the stop and 0.82
//! after four, its inverse asked too much current all the while, and the
//! car braked at 2.0 m/s^2 where the pattern asked 1.0. At 0.3 m/s^2 the
//! model had 0.96 after two cycles. On the sweep (with
//! `Network::residual`), the 1 s jerk beyond the pattern's own, max: 2.33
//! -> 1.63 m/s^3 (behind braking leads; p95 0.92 -> 0.84), behind standing
//! leads p95 0.23 -> 0.16 but max 0.53 -> 0.67: on a downgrade the model
//! now holds the grade's pull from the onset (see the lab's
//! `coasting_and_a_weak_brake_in_t0_add_little_jerk`). Noises of 0.15,
//! 0.2 and 0.5 m/s^2 gave maxima of 1.49, 1.48 and 2.39, p95 0.61, 0.62
//! and 0.60.
//!
//! With a forgetting factor the estimate follows a change of load or
//! road within a few seconds; `b` is kept within [0.2, 3] times its prior
//! and `c` within +-3 m/s^2, so a bad stretch of data cannot make the
//! inverse model absurd. Everything is logged each cycle.

use serde::{Deserialize, Serialize};

/// Calibration and priors of the brake model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BrakeModelConfig {
    /// Static pressure per ampere above the threshold, MPa/A (actuator
    /// data sheet).
    pub mpa_per_a: f64,
    /// Current at which pressure starts to build on the rising branch, A
    /// (dead band plus half the hysteresis).
    pub i_threshold_a: f64,
    /// Full width of the hysteresis loop, A: on the falling branch pressure
    /// lasts down to `i_threshold_a - hysteresis_a`.
    pub hysteresis_a: f64,
    /// Prior deceleration per MPa, m/s^2: the weakest brake expected
    /// (heavy load, worn pads; the nominal car gives 0.98), so that before
    /// the model has data the feedforward errs on the firm side and the
    /// safety floor's capacity on the low side; the least squares find the
    /// car's own within a few cycles of braking (see `decel_noise_mps2`).
    pub decel_per_mpa: f64,
    /// Prior deceleration with the brake off, m/s^2 (rolling resistance on
    /// the flat).
    pub decel_off_mps2: f64,
    /// Forgetting factor of the least squares, per cycle.
    pub forgetting: f64,
    /// Standard deviation of one cycle's measured deceleration about the
    /// model, m/s^2: the wheels' own noise (0.06 m/s^2 over 100 ms from
    /// four wheels at 0.03 km/h) and what the model leaves out within a
    /// stop (drag changing with speed, the pressure's lag inside a cycle).
    pub decel_noise_mps2: f64,
}

impl Default for BrakeModelConfig {
    fn default() -> Self {
        Self {
            mpa_per_a: 3.0,
            i_threshold_a: 0.3,
            hysteresis_a: 0.2,
            decel_per_mpa: 0.6,
            decel_off_mps2: 0.15,
            forgetting: 0.97,
            decel_noise_mps2: 0.3,
        }
    }
}

/// The online model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrakeModel {
    cfg: BrakeModelConfig,
    /// Parameters `[b, c]`.
    theta: [f64; 2],
    /// Covariance (symmetric 2x2: p00, p01, p11).
    p: [f64; 3],
    /// Forgotten sums of the squared residuals and of their weights: the
    /// residuals' variance, which scales `p` into the estimate's
    /// covariance. One prior pseudo-measurement at the noise's variance.
    e2: [f64; 2],
    updates: u32,
}

impl BrakeModel {
    /// The prior model.
    pub fn new(cfg: BrakeModelConfig) -> Self {
        // `p` is the covariance in units of the noise's variance.
        let n2 = cfg.decel_noise_mps2 * cfg.decel_noise_mps2;
        Self {
            cfg,
            theta: [cfg.decel_per_mpa, cfg.decel_off_mps2],
            // Prior spread: b within about +-50 %, c within about 0.5 m/s^2.
            p: [(0.5 * cfg.decel_per_mpa).powi(2) / n2, 0.0, 0.25 / n2],
            e2: [n2, 1.0],
            updates: 0,
        }
    }

    /// Deceleration per MPa, m/s^2.
    pub fn decel_per_mpa(&self) -> f64 {
        self.theta[0]
    }
    /// The strongest the brake may still be, m/s^2 per MPa: the estimate
    /// plus twice its spread (at the prior, the nominal car and more). A
    /// rate of deceleration bounded through this bounds it on any brake
    /// the data have not yet ruled out.
    pub fn decel_per_mpa_upper(&self) -> f64 {
        let b0 = self.cfg.decel_per_mpa;
        let var = self.p[0].max(0.0) * self.e2[0] / self.e2[1];
        (self.theta[0] + 2.0 * var.sqrt()).min(3.0 * b0)
    }
    /// The same per ampere of the rising branch, m/s^2 per A: what bounds
    /// a rate of deceleration through a rate of command.
    pub fn decel_per_a_upper(&self) -> f64 {
        self.decel_per_mpa_upper() * self.cfg.mpa_per_a
    }

    /// Deceleration with the brake off, m/s^2.
    pub fn decel_off_mps2(&self) -> f64 {
        self.theta[1]
    }
    /// Updates applied.
    pub fn updates(&self) -> u32 {
        self.updates
    }

    /// One measurement: mean pressure over the cycle, MPa, and the measured
    /// deceleration over it, m/s^2. Non-finite data are ignored.
    pub fn observe(&mut self, p_mpa: f64, decel_mps2: f64) {
        if !(p_mpa.is_finite() && decel_mps2.is_finite()) {
            return;
        }
        let lambda = self.cfg.forgetting;
        let phi = [p_mpa.max(0.0), 1.0];
        let [p00, p01, p11] = self.p;
        // P phi
        let pp = [p00 * phi[0] + p01 * phi[1], p01 * phi[0] + p11 * phi[1]];
        let denom = lambda + phi[0] * pp[0] + phi[1] * pp[1];
        if !(denom.is_finite() && denom > 0.0) {
            return;
        }
        let k = [pp[0] / denom, pp[1] / denom];
        let err = decel_mps2 - (self.theta[0] * phi[0] + self.theta[1] * phi[1]);
        let b0 = self.cfg.decel_per_mpa;
        let theta = [
            (self.theta[0] + k[0] * err).clamp(0.2 * b0, 3.0 * b0),
            (self.theta[1] + k[1] * err).clamp(-3.0, 3.0),
        ];
        // P <- (P - k phi^T P) / lambda, kept bounded so that it cannot
        // wind up while the data carry no information: at most a variance
        // of 10 (m/s^2 per MPa)^2.
        let m = 10.0 / (self.cfg.decel_noise_mps2 * self.cfg.decel_noise_mps2);
        let cap = |x: f64| x.clamp(-m, m);
        let p = [
            cap((p00 - k[0] * pp[0]) / lambda),
            cap((p01 - k[0] * pp[1]) / lambda),
            cap((p11 - k[1] * pp[1]) / lambda),
        ];
        let e2 = [lambda * self.e2[0] + err * err, lambda * self.e2[1] + 1.0];
        if theta.iter().chain(&p).chain(&e2).all(|x| x.is_finite()) {
            self.theta = theta;
            self.p = p;
            self.e2 = e2;
            self.updates = self.updates.saturating_add(1);
        }
    }

    /// The static pressure of a current, MPa (rising branch).
    pub fn pressure_mpa(&self, i_a: f64) -> f64 {
        self.cfg.mpa_per_a * (i_a - self.cfg.i_threshold_a).max(0.0)
    }

    /// The deceleration a steady current gives, m/s^2.
    pub fn decel_mps2(&self, i_a: f64) -> f64 {
        self.decel_at_mpa(self.pressure_mpa(i_a))
    }

    /// The deceleration a brake pressure gives, m/s^2.
    pub fn decel_at_mpa(&self, p_mpa: f64) -> f64 {
        self.theta[0] * p_mpa + self.theta[1]
    }

    /// The current that gives deceleration `decel_mps2`, A (the threshold
    /// when the car slows that much with the brake off).
    pub fn current_for(&self, decel_mps2: f64) -> f64 {
        let brake = (decel_mps2 - self.theta[1]).max(0.0);
        self.cfg.i_threshold_a + brake / (self.theta[0] * self.cfg.mpa_per_a)
    }

    /// The least current that still gives deceleration `decel_mps2` while
    /// the current is falling (the upper branch of the loop), A.
    pub fn current_for_falling(&self, decel_mps2: f64) -> f64 {
        (self.current_for(decel_mps2) - self.cfg.hysteresis_a).max(0.0)
    }

    /// The most deceleration the brake gives at `i_max_a`, m/s^2.
    pub fn capacity_mps2(&self, i_max_a: f64) -> f64 {
        self.decel_mps2(i_max_a)
    }

    /// The current that keeps the car at rest where it stands, plus a
    /// margin of deceleration, A. At rest the grade pulls one way or the
    /// other and rolling resistance (the prior `decel_off_mps2`, taken as
    /// the flat road's) helps hold: the brake must give
    /// `|c - c_0| - c_0` and the margin, `c - c_0` being the grade's share of
    /// `c` (and of an engine force, if one pushes).
    pub fn hold_current_a(&self, margin_mps2: f64) -> f64 {
        let c0 = self.cfg.decel_off_mps2.max(0.0);
        let pull = ((self.theta[1] - c0).abs() - c0).max(0.0);
        self.cfg.i_threshold_a + (pull + margin_mps2) / (self.theta[0] * self.cfg.mpa_per_a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_a_heavier_car_with_worn_pads_on_a_downgrade() {
        let cfg = BrakeModelConfig::default();
        let mut m = BrakeModel::new(cfg);
        // The truth: 0.55 m/s^2 per MPa, -0.45 m/s^2 with the brake off
        // (-6 %, rolling resistance 0.15).
        let (b, c) = (0.55, -0.45);
        let mut x = 0.0f64;
        for k in 0..60 {
            let p = 2.0 + 1.5 * (0.2 * f64::from(k)).sin();
            // A little measurement noise, deterministic.
            x = (x * 7.0 + 0.3).fract();
            m.observe(p, b * p + c + 0.05 * (x - 0.5));
        }
        assert!((m.decel_per_mpa() - b).abs() < 0.03, "{m:?}");
        assert!((m.decel_off_mps2() - c).abs() < 0.08, "{m:?}");
        // The strongest brake still possible: twice the prior (the nominal
        // car's 0.98 and more) before any data, near the estimate after.
        let prior = BrakeModel::new(cfg);
        assert!((prior.decel_per_mpa_upper() - 2.0 * cfg.decel_per_mpa).abs() < 1e-12);
        let upper = m.decel_per_mpa_upper();
        assert!(upper > m.decel_per_mpa() && upper < b + 0.1, "{m:?}");
        // The inverse is the inverse.
        let i = m.current_for(1.5);
        assert!((m.decel_mps2(i) - 1.5).abs() < 1e-9);
        // Holding on the downgrade: the grade pulls with 0.6 m/s^2, rolling
        // resistance holds 0.15 of it, the brake the rest and the margin.
        let hold = m.hold_current_a(0.3);
        let want = cfg.i_threshold_a + (0.45 + 0.3) / (b * cfg.mpa_per_a);
        assert!((hold - want).abs() < 0.05, "{hold} vs {want}");
        // The same grade uphill needs the same brake against rolling back.
        let mut up = BrakeModel::new(cfg);
        for k in 0..150 {
            let p = 2.0 + 1.5 * (0.2 * f64::from(k)).sin();
            up.observe(p, b * p + 0.75);
        }
        assert!(
            (up.hold_current_a(0.3) - want).abs() < 0.05,
            "{up:?}: {} vs {want}",
            up.hold_current_a(0.3)
        );
    }

    #[test]
    fn weighed_by_the_noise_the_data_outweigh_the_prior_within_cycles() {
        // A nominal brake (1.0 m/s^2 per MPa against the prior's 0.6) on a
        // 2 % downgrade: a second of coasting, then three cycles of a
        // rising pressure.
        let run = |noise: f64| {
            let cfg = BrakeModelConfig {
                decel_noise_mps2: noise,
                ..BrakeModelConfig::default()
            };
            let mut m = BrakeModel::new(cfg);
            let c = -0.05;
            for p in [0.0; 10].into_iter().chain([0.5, 1.0, 1.5]) {
                m.observe(p, 1.0 * p + c);
            }
            m.decel_per_mpa()
        };
        let found = run(BrakeModelConfig::default().decel_noise_mps2);
        assert!((found - 1.0).abs() < 0.1, "{found}");
        // Taken as 1 m/s^2, the prior outweighs them.
        let slow = run(1.0);
        assert!(slow < 0.85, "{slow}");
    }

    #[test]
    fn bad_data_cannot_make_it_absurd() {
        let mut m = BrakeModel::new(BrakeModelConfig::default());
        for _ in 0..200 {
            m.observe(3.0, -50.0);
            m.observe(f64::NAN, 1.0);
            m.observe(1.0, f64::INFINITY);
        }
        assert!(m.decel_per_mpa() >= 0.2 * BrakeModelConfig::default().decel_per_mpa - 1e-12);
        assert!(m.decel_off_mps2() >= -3.0);
        assert!(m.current_for(2.0).is_finite());
    }
}
