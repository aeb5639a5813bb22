//! Every parameter of the control law and the supervisor, with the paper's
//! values as defaults where the paper gives one.

use serde::{Deserialize, Serialize};

/// Standard gravity as the paper uses it (1 G = 9.8 m/s^2).
pub const G_MPS2: f64 = 9.8;

/// A parameter outside what the controller can work with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {reason}")]
pub struct ConfigError {
    /// Dotted key, as in the TOML file (`controller.kp_a_per_mps`).
    pub key: String,
    /// The value found.
    pub value: String,
    /// What it must be.
    pub reason: &'static str,
}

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
    /// command saturates (anti-windup).
    Pid {
        /// Integral gain, A per m.
        ki_a_per_m: f64,
        /// Derivative gain, A per m/s^2.
        kd_a_per_mps2: f64,
    },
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
    /// Braking engages only above this own speed, m/s.
    pub v_engage_min_mps: f64,
    /// Own speed at or below which the car counts as stopped, m/s.
    pub v_stopped_mps: f64,
    /// The car must stay stopped this long after the pattern ends before
    /// Holding, s.
    pub stop_confirm_s: f64,
    /// Go to Holding at the stop (off: keep following the finished pattern,
    /// as the paper's experiments do).
    pub hold_enabled: bool,
    /// Current while Holding, A: enough to keep the car still on a grade.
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
            a_max_mps2: 0.2 * G_MPS2,
            a_emergency_mps2: 0.5 * G_MPS2,
            stop_gap_m: 3.0,
            plan_range_m: 60.0,
            plan_min_m: 0.5,
            lead_stopped_mps: 0.5,
            v_engage_min_mps: 2.0,
            v_stopped_mps: 0.05,
            stop_confirm_s: 0.5,
            hold_enabled: true,
            i_hold_a: 1.0,
            i_fallback_a: 1.0,
            accel_override_pct: 5.0,
            v_sensor_min_mps: 3.0 / 3.6,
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
}

impl ControllerConfig {
    /// Checks every parameter; `prefix` is prepended to the keys in the
    /// errors (`"controller."` when the struct sits under `[controller]`).
    pub fn validate(&self, prefix: &str) -> Result<(), Vec<ConfigError>> {
        let mut c = Check {
            prefix,
            errors: Vec::new(),
        };
        c.non_negative("kp_a_per_mps", self.kp_a_per_mps);
        c.non_negative("eta", self.eta);
        c.at_most(
            "eta",
            self.eta,
            1.0,
            "must be at most 1 (learning diverges)",
        );
        if let ControlLaw::Pid {
            ki_a_per_m,
            kd_a_per_mps2,
        } = self.law
        {
            c.non_negative("law.ki_a_per_m", ki_a_per_m);
            c.non_negative("law.kd_a_per_mps2", kd_a_per_mps2);
        }
        c.positive("i_max_a", self.i_max_a);
        c.at_most(
            "i_max_a",
            self.i_max_a,
            5.0,
            "must be at most 5 A, the BRAKE_CMD range",
        );
        c.positive("slew_a_per_s", self.slew_a_per_s);
        c.positive("a_max_mps2", self.a_max_mps2);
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
        c.non_negative("stop_gap_m", self.stop_gap_m);
        c.positive("plan_range_m", self.plan_range_m);
        c.positive("plan_min_m", self.plan_min_m);
        if self.plan_min_m >= self.plan_range_m {
            c.push("plan_min_m", self.plan_min_m, "must be below plan_range_m");
        }
        c.non_negative("lead_stopped_mps", self.lead_stopped_mps);
        c.non_negative("v_engage_min_mps", self.v_engage_min_mps);
        c.non_negative("v_stopped_mps", self.v_stopped_mps);
        c.non_negative("stop_confirm_s", self.stop_confirm_s);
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
        c.non_negative("v_sensor_min_mps", self.v_sensor_min_mps);
        c.positive("network.v_norm_mps", self.network.v_norm_mps);
        c.positive("network.g_norm_mps2", self.network.g_norm_mps2);
        c.positive("network.output_scale_a", self.network.output_scale_a);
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
