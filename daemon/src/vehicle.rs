//! The car felbrake runs on: its vehicle profile (felbrake's own message
//! set unless `vehicle.profile` names another), checked against what the
//! configuration asks of it, each of its buses given an interface; and the
//! profile as a log carries it, so that a drive replays on a machine
//! without the car's files.

use std::collections::BTreeMap;
use std::sync::Arc;

use can_defs::profile::{ProfileError, Requirements, Sources, Vehicle};

use crate::config::Config;

/// The MCAP metadata record that carries a run's vehicle profile.
pub const METADATA: &str = "felbrake.profile";

/// The fastest speed a profile's signals must read, m/s: felbrake engages
/// up to 60 km/h (`controller.network.v_norm_mps`); 80 km/h leaves room
/// for a car that is faster when the driver arms it.
const V_READ_MIN_MPS: f64 = 80.0 / 3.6;

/// A profile's input must stay fresh through this many of its periods
/// lost in a row: with a timeout under two periods one late frame makes it
/// stale.
const TIMEOUT_PERIODS: u32 = 2;

/// The car: its profile, and each bus's interface, in the profile's order.
#[derive(Debug, Clone)]
pub struct Car {
    /// The vehicle profile.
    pub vehicle: Arc<Vehicle>,
    /// The SocketCAN interface of each of its buses.
    pub interfaces: Vec<String>,
}

impl Car {
    /// felbrake's own message set on `interface`.
    pub fn felbrake(interface: &str) -> Self {
        Self {
            vehicle: Vehicle::felbrake(),
            interfaces: vec![interface.to_string()],
        }
    }

    /// `pt=can0,radar=can1`: the buses for the log and the start-up line.
    pub fn describe(&self) -> String {
        self.vehicle
            .buses
            .iter()
            .zip(&self.interfaces)
            .map(|(b, i)| format!("{}={i}", b.name))
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// Why the car could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    /// The profile or one of its DBC files is wrong (each place named).
    #[error("vehicle.profile: {0}")]
    Profile(ProfileError),
    /// The profile and the configuration disagree.
    #[error("{}", .0.join("; "))]
    Mismatch(Vec<String>),
    /// A log's profile cannot be read back.
    #[error("the log's vehicle profile: {0}")]
    Logged(String),
}

// By hand rather than `#[from]`, so that the profile's error is this one's
// message and not also its source (printed twice in a chain otherwise).
impl From<ProfileError> for VehicleError {
    fn from(e: ProfileError) -> Self {
        Self::Profile(e)
    }
}

/// What the configuration asks a profile's signals to carry.
pub fn requirements(cfg: &Config) -> Requirements {
    let c = &cfg.controller;
    Requirements {
        v_max_mps: V_READ_MIN_MPS.max(c.network.v_norm_mps),
        dist_max_m: c.stop_gap_m + c.plan_range_m,
        i_max_a: c.i_max_a,
        period_ms: cfg.control_loop.period_ms,
        accel_override_pct: c.accel_override_pct,
    }
}

/// The configured car: the profile loaded and checked against the
/// configuration (ranges, timeouts, interfaces), every problem at once.
pub fn load(cfg: &Config) -> Result<Car, VehicleError> {
    let vehicle = match &cfg.vehicle.profile {
        None => Vehicle::felbrake(),
        Some(p) => Arc::new(Vehicle::load(p)?),
    };
    let builtin = cfg.vehicle.profile.is_none();
    check(cfg, &vehicle, builtin)?;
    let interfaces = vehicle
        .buses
        .iter()
        .map(|b| match cfg.can.interfaces.get(&b.name) {
            Some(i) => i.clone(),
            None if builtin => cfg.can.interface.clone(),
            None => b.interface.clone(),
        })
        .collect();
    Ok(Car {
        vehicle,
        interfaces,
    })
}

/// The profile's ranges against the configuration, its buses against
/// `can.interfaces`, its periods against the receive timeouts.
pub fn check(cfg: &Config, vehicle: &Vehicle, builtin: bool) -> Result<(), VehicleError> {
    let mut problems = Vec::new();
    if let Err(e) = vehicle.check(&requirements(cfg)) {
        problems.push(format!("vehicle.profile: {e}"));
    }
    let names: Vec<&str> = vehicle.buses.iter().map(|b| b.name.as_str()).collect();
    for bus in cfg.can.interfaces.keys() {
        if !names.contains(&bus.as_str()) {
            problems.push(format!(
                "can.interfaces.{bus}: the profile has no bus {bus:?} (its buses: {})",
                names.join(", ")
            ));
        }
    }
    if !builtin && vehicle.buses.len() > 1 {
        let mut seen = BTreeMap::new();
        for b in &vehicle.buses {
            let i = cfg.can.interfaces.get(&b.name).unwrap_or(&b.interface);
            if let Some(other) = seen.insert(i.clone(), b.name.clone()) {
                problems.push(format!(
                    "buses {other} and {} both on interface {i}: give each its own (can.interfaces)",
                    b.name
                ));
            }
        }
    }
    for i in &vehicle.inputs {
        let kind = i.role.kind();
        let timeout_ms = cfg.can_rx.timeout_ms(kind);
        if timeout_ms < TIMEOUT_PERIODS * i.period_ms {
            problems.push(format!(
                "can_rx.{} = {timeout_ms}: shorter than {TIMEOUT_PERIODS} periods of {} ({} ms): \
                 one late frame would make it stale",
                timeout_key(kind),
                i.name,
                i.period_ms
            ));
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(VehicleError::Mismatch(problems))
    }
}

fn timeout_key(kind: can_defs::profile::InputKind) -> &'static str {
    use can_defs::profile::InputKind;
    match kind {
        InputKind::WheelSpeeds => "timeout_wheel_speeds_ms",
        InputKind::Lead => "timeout_lead_object_ms",
        InputKind::BrakePressure => "timeout_brake_pressure_ms",
        InputKind::Driver => "timeout_driver_input_ms",
    }
}

/// The metadata a run's log carries for its car: the profile's texts and
/// the interfaces (none for felbrake's own message set, which every
/// felbrake has built in).
pub fn metadata(car: &Car) -> Option<BTreeMap<String, String>> {
    if Arc::ptr_eq(&car.vehicle, &Vehicle::felbrake()) {
        return None;
    }
    let mut m = BTreeMap::new();
    m.insert("name".into(), car.vehicle.name.clone());
    m.insert("buses".into(), car.describe());
    m.insert(
        "sources".into(),
        serde_json::to_string(&*car.vehicle.sources).unwrap_or_default(),
    );
    Some(m)
}

/// The car of a log from its metadata: felbrake's own message set when it
/// carries none.
pub fn from_metadata(meta: Option<&BTreeMap<String, String>>) -> Result<Car, VehicleError> {
    let Some(m) = meta else {
        return Ok(Car::felbrake("can0"));
    };
    let sources: Sources = m
        .get("sources")
        .ok_or_else(|| VehicleError::Logged("no sources".into()))
        .and_then(|s| {
            serde_json::from_str(s).map_err(|e| VehicleError::Logged(format!("sources: {e}")))
        })?;
    let vehicle = Arc::new(Vehicle::from_sources(sources)?);
    let named: BTreeMap<&str, &str> = m
        .get("buses")
        .map(|b| b.split(',').filter_map(|kv| kv.split_once('=')).collect())
        .unwrap_or_default();
    let interfaces = vehicle
        .buses
        .iter()
        .map(|b| {
            named
                .get(b.name.as_str())
                .map_or_else(|| b.interface.clone(), |i| (*i).to_string())
        })
        .collect();
    Ok(Car {
        vehicle,
        interfaces,
    })
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use super::*;

    fn toyota() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018/profile.toml")
    }

    #[test]
    fn the_builtin_car_is_on_can_interface_and_logs_nothing_extra() {
        let mut cfg = Config::default();
        cfg.can.interface = "vcan0".into();
        let car = load(&cfg).unwrap();
        assert_eq!(car.interfaces, ["vcan0"]);
        assert!(metadata(&car).is_none());
        assert_eq!(from_metadata(None).unwrap().vehicle.name, car.vehicle.name);
    }

    #[test]
    fn a_profile_s_buses_take_their_interfaces_and_its_log_rebuilds_it() {
        let mut cfg = Config::default();
        cfg.vehicle.profile = Some(toyota());
        cfg.can.interfaces.insert("radar".into(), "vcan1".into());
        let car = load(&cfg).unwrap();
        assert_eq!(car.describe(), "pt=can0,radar=vcan1");
        let again = from_metadata(metadata(&car).as_ref()).unwrap();
        assert_eq!(again.interfaces, car.interfaces);
        assert_eq!(again.vehicle.inputs, car.vehicle.inputs);
    }

    #[test]
    fn a_bus_the_profile_lacks_a_shared_interface_and_a_short_timeout_are_refused() {
        let mut cfg = Config::default();
        cfg.vehicle.profile = Some(toyota());
        cfg.can.interfaces.insert("chassis".into(), "can2".into());
        cfg.can.interfaces.insert("radar".into(), "can0".into());
        cfg.can_rx.timeout_wheel_speeds_ms = 20;
        let e = load(&cfg).unwrap_err().to_string();
        assert!(
            e.contains(
                "can.interfaces.chassis: the profile has no bus \"chassis\" (its buses: pt, radar)"
            ),
            "{e}"
        );
        assert!(
            e.contains("buses pt and radar both on interface can0"),
            "{e}"
        );
        assert!(
            e.contains("can_rx.timeout_wheel_speeds_ms = 20: shorter than 2 periods of WHEEL_SPEEDS (12 ms)"),
            "{e}"
        );
    }

    #[test]
    fn a_configuration_the_signals_cannot_carry_is_refused_with_the_profile_line() {
        let mut cfg = Config::default();
        cfg.vehicle.profile = Some(toyota());
        // BRAKE_CMD's current is 0 to 5 A in felbrake_actuator.dbc.
        cfg.controller.i_max_a = 6.0;
        let e = load(&cfg).unwrap_err().to_string();
        assert!(e.contains("profile.toml:"), "{e}");
        assert!(
            e.contains(
                "BRAKE_CMD.SOLENOID_CURRENT carries 0 to 5, too narrow for 0 to i_max_a (0 to 6)"
            ),
            "{e}"
        );
    }
}
