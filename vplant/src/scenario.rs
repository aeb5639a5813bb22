//! Scenario files (TOML): the car, the road, the actuator, the sensors, the
//! lead vehicle, the driver's inputs over time, the faults to inject, when
//! to stop, and (for the lockstep simulation) the controller's parameters.
//!
//! The paper's conditions ship as named scenarios (`Scenario::builtin`).

use controller::{ControllerConfig, NodeConfig};
use serde::{Deserialize, Serialize};

use crate::actuator::ActuatorParams;
use crate::radar_scene::RadarScene;
use crate::sensors::SensorParams;
use crate::vehicle::{Drive, Road, VehicleParams};

/// The lead vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LeadParams {
    /// There is a lead vehicle at all.
    pub present: bool,
    /// Gap from our front bumper to its rear at the start, m.
    pub distance_m: f64,
    /// Its speed at the start, km/h (0: stopped, the paper's case).
    pub v_kph: f64,
    /// When it starts braking to a stop, s (only when moving).
    pub brake_at_s: f64,
    /// How hard it brakes, m/s^2.
    pub decel_mps2: f64,
}

impl Default for LeadParams {
    fn default() -> Self {
        Self {
            present: true,
            distance_m: 60.0,
            v_kph: 0.0,
            brake_at_s: 0.0,
            decel_mps2: 3.0,
        }
    }
}

/// From `at_s` on, the driver's controls are these.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverEvent {
    /// Time, s.
    pub at_s: f64,
    /// Arm switch.
    #[serde(default)]
    pub arm: bool,
    /// Brake pedal.
    #[serde(default)]
    pub brake_pedal: bool,
    /// Accelerator, %.
    #[serde(default)]
    pub accel_pct: f64,
}

/// Messages a fault can target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum MessageName {
    /// `WHEEL_SPEEDS`.
    WheelSpeeds,
    /// `BRAKE_PRESSURE`.
    BrakePressure,
    /// `LEAD_OBJECT`.
    LeadObject,
    /// `DRIVER_INPUT`.
    DriverInput,
    /// `BRAKE_CMD`.
    BrakeCmd,
}

impl MessageName {
    /// The CAN ID.
    pub fn id(self) -> u32 {
        use can_defs::Message;
        match self {
            Self::WheelSpeeds => can_defs::WheelSpeeds::ID,
            Self::BrakePressure => can_defs::BrakePressure::ID,
            Self::LeadObject => can_defs::LeadObject::ID,
            Self::DriverInput => can_defs::DriverInput::ID,
            Self::BrakeCmd => can_defs::BrakeCmd::ID,
        }
    }
}

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Frames are lost on the wire, each with `probability`.
    FrameLoss,
    /// Frames arrive `delay_ms` late (with `probability`; a partial delay reorders).
    Delay,
    /// The checksum byte is corrupted (with `probability`).
    CorruptChecksum,
    /// The sender's alive counter stops advancing.
    StuckCounter,
    /// The sensor delivers nothing: the radar reports no object, other
    /// senders stop sending.
    SensorDropout,
    /// The sensor value is NaN: the sender puts raw all-ones ("not
    /// available") into its signals, correctly protected.
    Nan,
    /// The brake actuator builds only `efficiency` of its pressure.
    ActuatorFailure,
    /// The radar's distance jumps by `offset_m` (a ghost target, a lost
    /// track re-acquired on another object).
    RadarJump,
    /// The sender's signals carry random values within their DBC ranges,
    /// correctly protected (with `probability` per frame): what gets
    /// through CRC-8 of a bus flooded with random payloads on the ID.
    RandomValues,
}

/// One fault, active from `from_s` to `to_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// What goes wrong.
    pub kind: FaultKind,
    /// The message it hits (all messages when absent; ignored by
    /// `actuator_failure`).
    #[serde(default)]
    pub message: Option<MessageName>,
    /// Start, s.
    #[serde(default)]
    pub from_s: f64,
    /// End, s.
    #[serde(default = "forever")]
    pub to_s: f64,
    /// Probability per frame, for loss, delay, corruption and random
    /// values.
    #[serde(default = "one")]
    pub probability: f64,
    /// Extra delay, ms.
    #[serde(default)]
    pub delay_ms: f64,
    /// Remaining actuator efficiency, 0..1.
    #[serde(default)]
    pub efficiency: f64,
    /// Radar distance offset of `radar_jump`, m.
    #[serde(default)]
    pub offset_m: f64,
}

fn forever() -> f64 {
    f64::INFINITY
}
fn one() -> f64 {
    1.0
}

impl FaultSpec {
    /// Active at `t_s`.
    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.from_s && t_s < self.to_s
    }
    /// Applies to frames of `id`.
    pub fn hits(&self, id: u32) -> bool {
        self.message.is_none_or(|m| m.id() == id)
    }
}

/// The vehicle side's bus behaviour and integration step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EcuParams {
    /// The brake unit holds the last valid command this long, then releases, ms.
    pub cmd_hold_ms: f64,
    /// Integration step of the plant, µs (1 ms or finer).
    pub step_us: u32,
    /// Largest accepted step of BRAKE_CMD's counter.
    pub max_delta_counter: u8,
}

impl Default for EcuParams {
    fn default() -> Self {
        Self {
            cmd_hold_ms: 500.0,
            step_us: 1000,
            max_delta_counter: 2,
        }
    }
}

/// When a run ends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EndParams {
    /// Never longer than this, s.
    pub max_s: f64,
    /// This long after the car has come to rest, s.
    pub after_stop_s: f64,
    /// Once the controller's desired speed falls below this after braking
    /// began, km/h (the paper's step 1 ends at 5 km/h). Lockstep only.
    pub v_des_below_kph: Option<f64>,
}

impl Default for EndParams {
    fn default() -> Self {
        Self {
            max_s: 30.0,
            after_stop_s: 2.0,
            v_des_below_kph: None,
        }
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// What it reproduces.
    #[serde(default)]
    pub description: String,
    /// Seed of every random draw (noise, dropouts, frame loss).
    #[serde(default)]
    pub seed: u64,
    /// The car.
    #[serde(default)]
    pub vehicle: VehicleParams,
    /// The engine.
    #[serde(default)]
    pub drive: Drive,
    /// The road.
    #[serde(default)]
    pub road: Road,
    /// The brake actuator.
    #[serde(default)]
    pub actuator: ActuatorParams,
    /// The sensors.
    #[serde(default)]
    pub sensors: SensorParams,
    /// The lead vehicle.
    #[serde(default)]
    pub lead: LeadParams,
    /// The driver's controls over time (none: armed from the start).
    #[serde(default)]
    pub driver: Vec<DriverEvent>,
    /// Faults to inject.
    #[serde(default)]
    pub faults: Vec<FaultSpec>,
    /// The vehicle side's bus behaviour.
    #[serde(default)]
    pub ecu: EcuParams,
    /// When the run ends.
    #[serde(default)]
    pub end: EndParams,
    /// Controller parameters for the lockstep simulation.
    #[serde(default)]
    pub controller: ControllerConfig,
    /// Receive timeouts of the controller node, for the lockstep simulation.
    #[serde(default)]
    pub node: NodeConfig,
    /// The radar's scene around the lead, for a vehicle profile whose lead
    /// is the radar's tracks.
    #[serde(default, skip_serializing_if = "RadarScene::is_plain")]
    pub radar: RadarScene,
}

/// A scenario that does not parse or is out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// Not TOML of the scenario's shape.
    #[error("scenario does not parse: {0}")]
    Parse(String),
    /// A value out of range.
    #[error("scenario: {key} = {value}: {reason}")]
    Invalid {
        /// The dotted key.
        key: String,
        /// The value found.
        value: String,
        /// What it must be.
        reason: String,
    },
    /// No built-in scenario of that name.
    #[error("no built-in scenario {0:?}; known: {known}", known = BUILTIN.iter().map(|b| b.0).collect::<Vec<_>>().join(", "))]
    Unknown(String),
}

/// The named scenarios shipped with vplant: the paper's conditions.
pub const BUILTIN: &[(&str, &str)] = &[
    ("step1", include_str!("../scenarios/step1.toml")),
    ("step2", include_str!("../scenarios/step2.toml")),
    (
        "gen_20kph_0.2g",
        include_str!("../scenarios/gen_20kph_0.2g.toml"),
    ),
    (
        "gen_30kph_0.15g",
        include_str!("../scenarios/gen_30kph_0.15g.toml"),
    ),
    (
        "mass_plus200",
        include_str!("../scenarios/mass_plus200.toml"),
    ),
    ("downgrade3", include_str!("../scenarios/downgrade3.toml")),
    ("identify", include_str!("../scenarios/identify.toml")),
];

impl Scenario {
    /// Parses and validates a scenario file's text.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let s: Self = toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        s.validate()?;
        Ok(s)
    }

    /// A built-in scenario by name.
    pub fn builtin(name: &str) -> Result<Self, ScenarioError> {
        let text = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| ScenarioError::Unknown(name.to_string()))?;
        Self::from_toml(text)
    }

    /// The driver's controls at `t_s`.
    pub fn driver_at(&self, t_s: f64) -> DriverEvent {
        let armed = DriverEvent {
            at_s: 0.0,
            arm: true,
            brake_pedal: false,
            accel_pct: 0.0,
        };
        self.driver
            .iter()
            .filter(|e| e.at_s <= t_s)
            .max_by(|a, b| a.at_s.total_cmp(&b.at_s))
            .copied()
            .unwrap_or(if self.driver.is_empty() {
                armed
            } else {
                DriverEvent {
                    arm: false,
                    ..armed
                }
            })
    }

    /// Checks every value a run depends on.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |key: &str, value: f64, reason: &str| {
            Err(ScenarioError::Invalid {
                key: key.to_string(),
                value: value.to_string(),
                reason: reason.to_string(),
            })
        };
        if let Err((key, value, reason)) = self.radar.validate() {
            return Err(ScenarioError::Invalid {
                key,
                value,
                reason: reason.to_string(),
            });
        }
        let v = &self.vehicle;
        // Each within its bounds: above 0 (`true`) or 0 and above, and at
        // most a 50 t vehicle, a tyre's friction of 3, an hour of
        // simulated time, 250 km/h, the radar's 250 m.
        for (key, x, above_zero, hi) in [
            ("vehicle.mass_kg", v.mass_kg, true, 50_000.0),
            (
                "vehicle.brake_gain_n_per_pa",
                v.brake_gain_n_per_pa,
                true,
                1.0,
            ),
            ("vehicle.pad_mu_scale", v.pad_mu_scale, true, 10.0),
            ("vehicle.tyre_mu", v.tyre_mu, true, 3.0),
            (
                "actuator.gain_pa_per_a",
                self.actuator.gain_pa_per_a,
                true,
                1e8,
            ),
            ("actuator.p_max_pa", self.actuator.p_max_pa, true, 1e8),
            ("end.max_s", self.end.max_s, true, 3600.0),
            ("vehicle.added_mass_kg", v.added_mass_kg, false, 50_000.0),
            ("vehicle.c_rr", v.c_rr, false, 1.0),
            ("vehicle.cd_a_m2", v.cd_a_m2, false, 20.0),
            (
                "vehicle.air_density_kg_m3",
                v.air_density_kg_m3,
                false,
                10.0,
            ),
            ("vehicle.v0_kph", v.v0_kph, false, 250.0),
            ("actuator.i_dead_a", self.actuator.i_dead_a, false, 5.0),
            (
                "actuator.hysteresis_a",
                self.actuator.hysteresis_a,
                false,
                5.0,
            ),
            ("actuator.tau_rise_s", self.actuator.tau_rise_s, false, 10.0),
            ("actuator.tau_fall_s", self.actuator.tau_fall_s, false, 10.0),
            (
                "actuator.dead_time_s",
                self.actuator.dead_time_s,
                false,
                1.0,
            ),
            (
                "sensors.wheel_cutoff_kph",
                self.sensors.wheel_cutoff_kph,
                false,
                81.9,
            ),
            (
                "sensors.wheel_noise_kph",
                self.sensors.wheel_noise_kph,
                false,
                10.0,
            ),
            (
                "sensors.pressure_noise_pa",
                self.sensors.pressure_noise_pa,
                false,
                1e6,
            ),
            (
                "sensors.radar_noise_m",
                self.sensors.radar_noise_m,
                false,
                10.0,
            ),
            (
                "sensors.radar_rel_noise_mps",
                self.sensors.radar_rel_noise_mps,
                false,
                10.0,
            ),
            (
                "sensors.radar_range_m",
                self.sensors.radar_range_m,
                false,
                250.0,
            ),
            ("lead.distance_m", self.lead.distance_m, false, 250.0),
            ("lead.v_kph", self.lead.v_kph, false, 250.0),
            ("lead.brake_at_s", self.lead.brake_at_s, false, 3600.0),
            ("ecu.cmd_hold_ms", self.ecu.cmd_hold_ms, false, 60_000.0),
            ("end.after_stop_s", self.end.after_stop_s, false, 3600.0),
        ] {
            let low_ok = if above_zero { x > 0.0 } else { x >= 0.0 };
            if !(x.is_finite() && low_ok && x <= hi) {
                let range = if above_zero {
                    format!("must be above 0 and at most {hi}")
                } else {
                    format!("must be within 0..{hi}")
                };
                return bad(key, x, &range);
            }
        }
        for (k, x) in self.sensors.wheel_scale.iter().enumerate() {
            if !(x.is_finite() && (0.5..=1.5).contains(x)) {
                return bad(
                    &format!("sensors.wheel_scale[{k}]"),
                    *x,
                    "must be within 0.5..1.5 (the tyre's radius against nominal)",
                );
            }
        }
        if self.lead.present && self.lead.distance_m <= 0.0 {
            return bad(
                "lead.distance_m",
                self.lead.distance_m,
                "must be above 0 when there is a lead (0 starts in contact)",
            );
        }
        if !(self.road.grade_pct.is_finite() && self.road.grade_pct.abs() <= 30.0) {
            return bad(
                "road.grade_pct",
                self.road.grade_pct,
                "must be within -30..30",
            );
        }
        if !(0.0..=1.0).contains(&self.sensors.radar_dropout) {
            return bad(
                "sensors.radar_dropout",
                self.sensors.radar_dropout,
                "must be within 0..1",
            );
        }
        if self.ecu.step_us == 0 || self.ecu.step_us > 1000 {
            return bad(
                "ecu.step_us",
                f64::from(self.ecu.step_us),
                "must be 1..1000 (1 ms or finer)",
            );
        }
        if self.lead.v_kph > 0.0
            && !(self.lead.decel_mps2.is_finite() && self.lead.decel_mps2 > 0.0)
        {
            return bad(
                "lead.decel_mps2",
                self.lead.decel_mps2,
                "must be above 0 for a moving lead",
            );
        }
        if let Drive::Held { v_ref_kph } = self.drive
            && !(v_ref_kph.is_finite() && v_ref_kph >= 0.0)
        {
            return bad(
                "drive.v_ref_kph",
                v_ref_kph,
                "must be a finite number, 0 or above",
            );
        }
        for (k, e) in self.driver.iter().enumerate() {
            if !(e.at_s.is_finite() && e.at_s >= 0.0 && (0.0..=100.0).contains(&e.accel_pct)) {
                return bad(
                    &format!("driver[{k}]"),
                    e.at_s,
                    "needs at_s >= 0 and accel_pct in 0..100",
                );
            }
        }
        for (k, f) in self.faults.iter().enumerate() {
            let ok = f.from_s.is_finite()
                && f.to_s >= f.from_s
                && (0.0..=1.0).contains(&f.probability)
                && f.delay_ms.is_finite()
                && (0.0..=10_000.0).contains(&f.delay_ms)
                && (0.0..=1.0).contains(&f.efficiency);
            if !ok {
                return bad(
                    &format!("faults[{k}]"),
                    f.from_s,
                    "needs from_s <= to_s, probability and efficiency in 0..1, delay_ms in 0..10000",
                );
            }
        }
        if let Err(errs) = self.controller.validate("controller.") {
            let e = &errs[0];
            return Err(ScenarioError::Invalid {
                key: e.key.clone(),
                value: e.value.clone(),
                reason: e.reason.to_string(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_parses_and_validates() {
        for (name, _) in BUILTIN {
            let s = Scenario::builtin(name).unwrap();
            assert_eq!(&s.name, name);
        }
        assert!(matches!(
            Scenario::builtin("nope"),
            Err(ScenarioError::Unknown(_))
        ));
    }

    #[test]
    fn errors_name_the_key() {
        let e = Scenario::from_toml("name = \"x\"\n[vehicle]\nmass_kg = -3\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "scenario: vehicle.mass_kg = -3: must be above 0 and at most 50000"
        );
        // Beyond the bounds, and the values that once ran silently.
        for (toml, key) in [
            ("[vehicle]\nmass_kg = 1e308\n", "vehicle.mass_kg"),
            (
                "[sensors]\nwheel_scale = [1.0, nan, 1.0, 1.0]\n",
                "sensors.wheel_scale[1]",
            ),
            (
                "[sensors]\nwheel_scale = [1.0, 0.0, 1.0, 1.0]\n",
                "sensors.wheel_scale[1]",
            ),
            (
                "[sensors]\nwheel_scale = [-1.0, 1.0, 1.0, 1.0]\n",
                "sensors.wheel_scale[0]",
            ),
            (
                "[lead]\npresent = true\ndistance_m = 0\n",
                "lead.distance_m",
            ),
            ("[end]\nmax_s = 1e9\n", "end.max_s"),
        ] {
            let e = Scenario::from_toml(&format!("name = \"x\"\n{toml}")).unwrap_err();
            assert!(e.to_string().contains(key), "{toml}: {e}");
        }
        let e = Scenario::from_toml("name = \"x\"\n[vehicle]\nmass = 3\n").unwrap_err();
        assert!(matches!(e, ScenarioError::Parse(_)), "{e}");
        let e = Scenario::from_toml("name = \"x\"\n[controller]\neta = -1\n").unwrap_err();
        assert!(e.to_string().contains("controller.eta"), "{e}");
        let e = Scenario::from_toml(
            "name = \"x\"\n[[faults]]\nkind = \"frame_loss\"\nprobability = 2\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("faults[0]"), "{e}");
    }

    #[test]
    fn driver_schedule() {
        let s = Scenario::from_toml(
            "name = \"x\"\n[[driver]]\nat_s = 1\narm = true\n[[driver]]\nat_s = 3\narm = true\nbrake_pedal = true\n",
        )
        .unwrap();
        assert!(!s.driver_at(0.5).arm);
        assert!(s.driver_at(1.0).arm && !s.driver_at(2.0).brake_pedal);
        assert!(s.driver_at(3.5).brake_pedal);
        let none = Scenario::from_toml("name = \"x\"\n").unwrap();
        assert!(none.driver_at(0.0).arm);
    }
}
