//! Every parameter of the control law and the supervisor, with the paper's
//! values as defaults where the paper gives one.

use serde::{Deserialize, Serialize};

use crate::brake_model::BrakeModelConfig;

/// Standard gravity as the paper uses it (1 G = 9.8 m/s^2).
pub const G_MPS2: f64 = 9.8;

/// A parameter outside what the controller can work with.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// Dotted key, as in the TOML file (`controller.kp_a_per_mps`).
    pub key: String,
    /// The value found.
    pub value: String,
    /// What it must be.
    pub reason: &'static str,
    /// The range it must lie in, where there is one.
    pub range: Option<(f64, f64)>,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.range {
            Some((lo, hi)) => write!(
                f,
                "{} = {}: must be within {lo} to {hi}",
                self.key, self.value
            ),
            None => write!(f, "{} = {}: {}", self.key, self.value, self.reason),
        }
    }
}

impl std::error::Error for ConfigError {}

/// The feedforward network's scaling and initialisation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Seed of the uniform [-1, 1] initial weights.
    pub seed: u64,
    /// Desired velocity that normalises to 1, m/s: the top of the operating
    /// envelope (60 km/h); faster inputs clamp to 1.
    pub v_norm_mps: f64,
    /// Desired deceleration that normalises to 1, m/s^2: the top of the
    /// operating envelope (0.3 G).
    pub g_norm_mps2: f64,
    /// Solenoid current of one unit of network output, A. It sets how fast
    /// eqn 2 learns (the update of `F` scales with its square): 4 A lets the
    /// paper's eta = 0.001 converge within its twenty trials.
    pub output_scale_a: f64,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            v_norm_mps: 60.0 / 3.6,
            g_norm_mps2: 0.3 * G_MPS2,
            output_scale_a: 4.0,
        }
    }
}

/// The control law while Braking. The paper's is [`ControlLaw::Fel`]; the
/// others are the baselines it argues against, for the experiments.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControlLaw {
    /// Eqn 1: `K_p (V_v - V_d) + F(V_d, G_d; W)`, `W` learned by eqn 2.
    #[default]
    Fel,
    /// `K_p (V_v - V_d)` alone: no network, no learning.
    FeedbackOnly,
    /// `K_p e + K_i \int e dt + K_d de/dt` with `e = V_v - V_d`, gains
    /// fixed; the integral starts at 0 each braking and is held while the
    /// command saturates (anti-windup). Its `K_p` is its own, tuned with
    /// the other two; `kp_a_per_mps` of the configuration is eqn 1's.
    Pid {
        /// Proportional gain, A per m/s.
        kp_a_per_mps: f64,
        /// Integral gain, A per m.
        ki_a_per_m: f64,
        /// Derivative gain, A per m/s^2.
        kd_a_per_mps2: f64,
    },
}

impl ControlLaw {
    /// Short name, for tables and reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Fel => "FEL",
            Self::FeedbackOnly => "feedback only",
            Self::Pid { .. } => "PID",
        }
    }
}

/// Parameters of [`crate::Controller`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Proportional feedback gain `K_p` of eqn 1, A per m/s (paper: 1.0).
    pub kp_a_per_mps: f64,
    /// Learning coefficient `eta` of eqn 2, per cycle (paper: 0.001 in
    /// step 1, 0.005 in step 2).
    pub eta: f64,
    /// Feedback-error learning on.
    pub learning: bool,
    /// Largest solenoid current commanded, A.
    pub i_max_a: f64,
    /// Largest rate of change of the command, A/s.
    pub slew_a_per_s: f64,
    /// Maximum deceleration `A_max` of the pattern, m/s^2 (paper: 0.2 G).
    pub a_max_mps2: f64,
    /// Largest `A_max` the supervisor may raise to when the pattern is
    /// infeasible at `a_max_mps2` (A20); past it, a fault.
    pub a_emergency_mps2: f64,
    /// Gap to leave to the stopped lead vehicle, m.
    pub stop_gap_m: f64,
    /// Largest travel distance `L_s` to plan for; a stopped lead vehicle
    /// further away than `stop_gap_m + plan_range_m` does not start braking.
    pub plan_range_m: f64,
    /// Smallest `L_s` to plan for; closer than that is infeasible.
    pub plan_min_m: f64,
    /// A lead vehicle slower than this (absolute) counts as stopped, m/s.
    pub lead_stopped_mps: f64,
    /// How far the wheels' speed may be off the car's, relative (tyre
    /// radius, wear, inflation): a lead's speed is the wheels' plus the
    /// radar's closing speed, so a standing car seen from 14 m/s on wheels
    /// 4 % fast reads 0.6 m/s. A lead that is not braking and slower than
    /// `lead_stopped_mps` plus this share of the own speed counts as
    /// stopped (before, such a car was never braked for).
    pub wheel_scale_tol: f64,
    /// Braking engages only above this own speed, m/s.
    pub v_engage_min_mps: f64,
    /// Own speed at or below which the car counts as stopped, m/s.
    pub v_stopped_mps: f64,
    /// The car must be at rest, with the gap steady, this long before
    /// Holding, s (at least two 100 ms cycles).
    pub stop_confirm_s: f64,
    /// Go to Holding at the stop (off: keep following the finished pattern,
    /// as the paper's experiments do).
    pub hold_enabled: bool,
    /// Least current while Holding, A (the hold current is also at least
    /// what the brake model says holds the car on its grade, and the
    /// current at the stop).
    pub i_hold_a: f64,
    /// Current of the safe fallback when the wheel speed is lost while
    /// braking, A: sized for a controlled stop.
    pub i_fallback_a: f64,
    /// Accelerator travel above which the driver overrides, %.
    pub accel_override_pct: f64,
    /// The wheel speed sensors' low-speed cut-off, m/s: below it they read
    /// 0. While braking, a reading of 0 is taken as "somewhere below the
    /// cut-off" (the pattern's speed, at most the cut-off), and learning
    /// pauses, because the velocity error is unknown (0: sensors read down
    /// to rest).
    pub v_sensor_min_mps: f64,
    /// Close the loop on the radar every cycle (the gap, the speed below
    /// the wheels' cut-off, the lead's stop point), with the terminal phase
    /// and the safety floor. Off: the paper's controller, planned once and
    /// tracked on the wheel speed alone, for the experiments that reproduce
    /// it; never on a car.
    pub gap_feedback: bool,
    /// Position gain `k_x` of the gap feedback, 1/s: a metre closer to the
    /// stop point than the pattern counts as `k_x` m/s too fast.
    pub kx_per_s: f64,
    /// Largest change of `F` per cycle per ampere of `I_fb` that one
    /// learning step may make (felbrake's law; see `law::learn`).
    pub learn_gain_max: f64,
    /// Fastest the pattern clock may run when re-anchored to the measured
    /// distance, times real time.
    pub clock_rate_max: f64,
    /// How far ahead on the pattern the brake model's feedforward reads the
    /// deceleration, s: the loop's, the actuator's and the pressure's
    /// delays together (gap feedback only).
    pub ff_preview_s: f64,
    /// Largest difference between a radar distance and the dead-reckoned
    /// one that is believed at once, m.
    pub radar_jump_m: f64,
    /// A closer radar distance beyond `radar_jump_m` is believed once it has
    /// persisted this long, s.
    pub radar_confirm_s: f64,
    /// The pattern is re-planned during `T0` when the stop point has moved
    /// by more than this from where it was planned, m.
    pub replan_tol_m: f64,
    /// Once braking behind a lead still moving, the stop is re-planned when
    /// its stop point has moved by more than this from where the plan put
    /// it, m: the radar's own distance noise (see [`crate::plan`] for why
    /// no larger).
    pub replan_braking_tol_m: f64,
    /// A lead slowing harder than this is braking to a stop, m/s^2: its
    /// stop point is planned for before it has stopped.
    pub lead_decel_min_mps2: f64,
    /// A lead must be seen braking this long before its stop point is
    /// planned for, s (the lead's deceleration estimate settles).
    pub lead_confirm_s: f64,
    /// The position term `k_x (r_d - r)` is limited to this, m/s: it trims
    /// what the re-anchored clock leaves over; larger errors are the
    /// clock's and the safety floor's. On a plan that stops at the point it
    /// moves no faster than the floor's onset jerk allows.
    pub pos_term_max_mps: f64,
    /// `A_max` is at most this share of the brake capacity observed.
    pub a_capacity_share: f64,
    /// The safety floor engages when the constant deceleration needed
    /// exceeds this share of the plan's `A_max` (the pattern itself needs
    /// up to 0.89 of it).
    pub floor_engage: f64,
    /// The floor asks for this much more deceleration than needed.
    pub floor_margin: f64,
    /// The gap must stay within this while at rest to enter Holding, m.
    pub rest_gap_tol_m: f64,
    /// Deceleration to spare in the hold current, m/s^2.
    pub hold_margin_mps2: f64,
    /// Added to the hold current each cycle the car moves while Holding, A.
    pub hold_step_a: f64,
    /// The brake model's calibration and priors.
    pub brake: BrakeModelConfig,
    /// The feedforward network.
    pub network: NetworkConfig,
    /// The control law (default: the paper's FEL).
    pub law: ControlLaw,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kp_a_per_mps: 1.0,
            eta: 0.001,
            learning: true,
            i_max_a: 2.0,
            slew_a_per_s: 8.0,
            a_max_mps2: 1.96, // 0.2 G, as the example configuration writes it
            a_emergency_mps2: 0.5 * G_MPS2,
            stop_gap_m: 3.0,
            plan_range_m: 60.0,
            plan_min_m: 0.5,
            lead_stopped_mps: 0.5,
            wheel_scale_tol: 0.06,
            v_engage_min_mps: 2.0,
            v_stopped_mps: 0.05,
            stop_confirm_s: 0.5,
            hold_enabled: true,
            i_hold_a: 0.6,
            i_fallback_a: 1.0,
            accel_override_pct: 5.0,
            v_sensor_min_mps: 3.0 / 3.6,
            gap_feedback: true,
            kx_per_s: 0.5,
            learn_gain_max: 0.05,
            clock_rate_max: 2.0,
            ff_preview_s: 0.2,
            radar_jump_m: 1.0,
            radar_confirm_s: 0.2,
            replan_tol_m: 0.3,
            replan_braking_tol_m: 0.02,
            lead_decel_min_mps2: 0.5,
            lead_confirm_s: 0.0,
            pos_term_max_mps: 0.5,
            a_capacity_share: 0.8,
            floor_engage: 1.0,
            floor_margin: 0.2,
            rest_gap_tol_m: 0.05,
            hold_margin_mps2: 0.5,
            hold_step_a: 0.1,
            brake: BrakeModelConfig::default(),
            network: NetworkConfig::default(),
            law: ControlLaw::Fel,
        }
    }
}

struct Check<'a> {
    prefix: &'a str,
    errors: Vec<ConfigError>,
}

impl Check<'_> {
    fn push(&mut self, key: &str, value: f64, reason: &'static str) {
        self.errors.push(ConfigError {
            key: format!("{}{key}", self.prefix),
            value: value.to_string(),
            reason,
            range: None,
        });
    }
    fn positive(&mut self, key: &str, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.push(key, v, "must be a finite number above 0");
        }
    }
    fn non_negative(&mut self, key: &str, v: f64) {
        if !(v.is_finite() && v >= 0.0) {
            self.push(key, v, "must be a finite number, 0 or above");
        }
    }
    fn at_most(&mut self, key: &str, v: f64, limit: f64, reason: &'static str) {
        if v.is_finite() && v > limit {
            self.push(key, v, reason);
        }
    }
    /// `v` finite and within [lo, hi]; the message names the range.
    fn within(&mut self, key: &str, v: f64, lo: f64, hi: f64) {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            self.errors.push(ConfigError {
                key: format!("{}{key}", self.prefix),
                value: v.to_string(),
                reason: "out of range",
                range: Some((lo, hi)),
            });
        }
    }
}

impl ControllerConfig {
    /// Checks every parameter; `prefix` is prepended to the keys in the
    /// errors (`"controller."` when the struct sits under `[controller]`).
    pub fn validate(&self, prefix: &str) -> Result<(), Vec<ConfigError>> {
        let mut c = Check {
            prefix,
            errors: Vec::new(),
        };
        c.non_negative("eta", self.eta);
        c.at_most(
            "eta",
            self.eta,
            1.0,
            "must be at most 1 (learning diverges)",
        );
        if let ControlLaw::Pid {
            kp_a_per_mps,
            ki_a_per_m,
            kd_a_per_mps2,
        } = self.law
        {
            c.within("law.kp_a_per_mps", kp_a_per_mps, 0.0, 10.0);
            c.within("law.ki_a_per_m", ki_a_per_m, 0.0, 100.0);
            c.within("law.kd_a_per_mps2", kd_a_per_mps2, 0.0, 100.0);
        }
        c.positive("i_max_a", self.i_max_a);
        c.at_most(
            "i_max_a",
            self.i_max_a,
            5.0,
            "must be at most 5 A, the BRAKE_CMD range",
        );
        c.positive("a_max_mps2", self.a_max_mps2);
        c.at_most(
            "a_max_mps2",
            self.a_max_mps2,
            1.2 * G_MPS2,
            "must be at most 1.2 G",
        );
        c.positive("a_emergency_mps2", self.a_emergency_mps2);
        if self.a_emergency_mps2 < self.a_max_mps2 {
            c.push(
                "a_emergency_mps2",
                self.a_emergency_mps2,
                "must be at least a_max_mps2",
            );
        }
        c.at_most(
            "a_emergency_mps2",
            self.a_emergency_mps2,
            1.2 * G_MPS2,
            "must be at most 1.2 G",
        );
        // Finite ranges for every length and speed: 1e308 is a number, and
        // downstream it becomes NaN.
        c.within("stop_gap_m", self.stop_gap_m, 0.0, 50.0);
        c.within("plan_range_m", self.plan_range_m, 1.0, 1000.0);
        c.within("plan_min_m", self.plan_min_m, 0.1, 100.0);
        if self.plan_min_m >= self.plan_range_m {
            c.push("plan_min_m", self.plan_min_m, "must be below plan_range_m");
        }
        c.within("lead_stopped_mps", self.lead_stopped_mps, 0.0, 3.0);
        c.within("wheel_scale_tol", self.wheel_scale_tol, 0.0, 0.2);
        c.within("v_engage_min_mps", self.v_engage_min_mps, 0.0, 30.0);
        // Holding is entered on evidence gathered over this window: shorter
        // than two cycles is no evidence, longer than 5 s never holds.
        c.within("stop_confirm_s", self.stop_confirm_s, 0.2, 5.0);
        // A slower slew cannot reach full braking in time (8.3 m/s to rest
        // takes about 4 s at 0.2 G; 1 A/s gives 2 A in 2 s).
        c.within("slew_a_per_s", self.slew_a_per_s, 1.0, 100.0);
        c.within("kp_a_per_mps", self.kp_a_per_mps, 0.0, 10.0);
        c.within("kx_per_s", self.kx_per_s, 0.0, 2.0);
        c.within("learn_gain_max", self.learn_gain_max, 0.001, 0.5);
        c.within("clock_rate_max", self.clock_rate_max, 1.0, 5.0);
        c.within("ff_preview_s", self.ff_preview_s, 0.0, 1.0);
        c.within("radar_jump_m", self.radar_jump_m, 0.1, 10.0);
        c.within("radar_confirm_s", self.radar_confirm_s, 0.0, 1.0);
        c.within("replan_tol_m", self.replan_tol_m, 0.05, 10.0);
        c.within(
            "replan_braking_tol_m",
            self.replan_braking_tol_m,
            0.01,
            10.0,
        );
        c.within("lead_decel_min_mps2", self.lead_decel_min_mps2, 0.1, 5.0);
        c.within("lead_confirm_s", self.lead_confirm_s, 0.0, 2.0);
        c.within("pos_term_max_mps", self.pos_term_max_mps, 0.0, 5.0);
        c.within("a_capacity_share", self.a_capacity_share, 0.3, 1.0);
        c.within("floor_engage", self.floor_engage, 0.9, 2.0);
        c.within("floor_margin", self.floor_margin, 0.0, 1.0);
        c.within("rest_gap_tol_m", self.rest_gap_tol_m, 0.01, 0.5);
        c.within("hold_margin_mps2", self.hold_margin_mps2, 0.0, 5.0);
        c.within("hold_step_a", self.hold_step_a, 0.01, 1.0);
        c.within("v_stopped_mps", self.v_stopped_mps, 0.01, 0.5);
        c.within("i_fallback_a", self.i_fallback_a, 0.5, 5.0);
        let b = &self.brake;
        c.within("brake.mpa_per_a", b.mpa_per_a, 0.1, 100.0);
        c.within("brake.i_threshold_a", b.i_threshold_a, 0.0, 2.0);
        c.within("brake.hysteresis_a", b.hysteresis_a, 0.0, 1.0);
        c.within("brake.decel_per_mpa", b.decel_per_mpa, 0.01, 20.0);
        c.within("brake.decel_off_mps2", b.decel_off_mps2, -3.0, 3.0);
        c.within("brake.forgetting", b.forgetting, 0.8, 1.0);
        c.within("brake.decel_noise_mps2", b.decel_noise_mps2, 0.01, 3.0);
        for (key, v) in [
            ("i_hold_a", self.i_hold_a),
            ("i_fallback_a", self.i_fallback_a),
        ] {
            c.non_negative(key, v);
            if v.is_finite() && v > self.i_max_a {
                c.push(key, v, "must be at most i_max_a");
            }
        }
        c.non_negative("accel_override_pct", self.accel_override_pct);
        c.at_most(
            "accel_override_pct",
            self.accel_override_pct,
            100.0,
            "must be at most 100",
        );
        c.within("v_sensor_min_mps", self.v_sensor_min_mps, 0.0, 5.0);
        c.within("network.v_norm_mps", self.network.v_norm_mps, 1.0, 100.0);
        c.within("network.g_norm_mps2", self.network.g_norm_mps2, 0.5, 20.0);
        c.within(
            "network.output_scale_a",
            self.network.output_scale_a,
            0.1,
            20.0,
        );
        if c.errors.is_empty() {
            Ok(())
        } else {
            Err(c.errors)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_the_papers() {
        let c = ControllerConfig::default();
        c.validate("").unwrap();
        assert!((c.kp_a_per_mps - 1.0).abs() < 1e-12);
        assert!((c.a_max_mps2 - 1.96).abs() < 1e-12);
    }

    #[test]
    fn no_float_key_takes_1e308() {
        // Every length, speed, gain and scale has a finite range: 1e308 is
        // refused for each, naming the key and the range.
        type Set = fn(&mut ControllerConfig, f64);
        let keys: [(&str, Set); 13] = [
            ("kp_a_per_mps", |c, v| c.kp_a_per_mps = v),
            ("stop_gap_m", |c, v| c.stop_gap_m = v),
            ("plan_range_m", |c, v| c.plan_range_m = v),
            ("plan_min_m", |c, v| c.plan_min_m = v),
            ("lead_stopped_mps", |c, v| c.lead_stopped_mps = v),
            ("v_engage_min_mps", |c, v| c.v_engage_min_mps = v),
            ("v_stopped_mps", |c, v| c.v_stopped_mps = v),
            ("v_sensor_min_mps", |c, v| c.v_sensor_min_mps = v),
            ("network.v_norm_mps", |c, v| c.network.v_norm_mps = v),
            ("network.g_norm_mps2", |c, v| c.network.g_norm_mps2 = v),
            ("network.output_scale_a", |c, v| {
                c.network.output_scale_a = v
            }),
            ("a_max_mps2", |c, v| c.a_max_mps2 = v),
            ("i_max_a", |c, v| c.i_max_a = v),
        ];
        for (key, set) in keys {
            let mut c = ControllerConfig::default();
            set(&mut c, 1e308);
            let errs = c.validate("").unwrap_err();
            assert!(
                errs.iter()
                    .any(|e| e.key == key && e.to_string().contains("must")),
                "{key}: {errs:?}"
            );
        }
        assert!(ControllerConfig::default().validate("").is_ok());
    }

    #[test]
    fn errors_name_key_and_value() {
        let c = ControllerConfig {
            kp_a_per_mps: f64::NAN,
            i_hold_a: 3.0,
            network: NetworkConfig {
                v_norm_mps: -1.0,
                ..NetworkConfig::default()
            },
            ..ControllerConfig::default()
        };
        let errs = c.validate("controller.").unwrap_err();
        let keys: Vec<&str> = errs.iter().map(|e| e.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "controller.kp_a_per_mps",
                "controller.i_hold_a",
                "controller.network.v_norm_mps"
            ]
        );
        assert_eq!(
            errs[1].to_string(),
            "controller.i_hold_a = 3: must be at most i_max_a"
        );
    }

    #[test]
    fn toml_with_unknown_key_is_refused() {
        let ok: ControllerConfig = toml::from_str("eta = 0.005\n[network]\nseed = 9\n").unwrap();
        assert!((ok.eta - 0.005).abs() < 1e-12);
        assert_eq!(ok.network.seed, 9);
        assert!(toml::from_str::<ControllerConfig>("etaa = 0.005\n").is_err());
    }
}
