//! vplant: the virtual vehicle felbrake is tested against.
//!
//! - [`vehicle`]: longitudinal dynamics with grade, rolling resistance, drag,
//!   a held or cut engine force and static friction at rest;
//! - [`actuator`]: solenoid current to brake pressure with the hysteresis of
//!   the paper's Figure 13, a dead band, a dead time and a first-order lag;
//! - [`sensors`]: wheel speeds with a low-speed cut-off, brake pressure and
//!   the radar, quantised to the DBC and with seeded noise;
//! - [`scenario`]: TOML scenario files, and the paper's conditions built in;
//! - [`ecu`]: the car's side of the bus (sends the sensors at their periods,
//!   applies BRAKE_CMD like a real brake unit), pure and clocked by the caller;
//! - [`profiled`]: the car's side of any vehicle profile's buses (a real
//!   car's messages, its radar's track slots from [`radar_scene`]);
//! - [`carwire`]: the car and the wire both ways, stepped by one routine;
//! - [`lockstep`]: the controller node and the car in one process, frames
//!   passing as bytes, deterministic;
//! - [`simbus`]: the car as a bus for a control loop on its own clock (the
//!   daemon's loop in the lab and in its tests).
//!
//! The `vplant` binary runs the same [`ecu::VehicleEcu`] in real time on a
//! SocketCAN interface.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod actuator;
pub mod carwire;
pub mod ecu;
pub mod lockstep;
pub mod metrics;
pub mod profiled;
pub mod radar_scene;
pub mod rng;
pub mod scenario;
pub mod sensors;
pub mod simbus;
pub mod vehicle;
pub mod wire;

pub use carwire::CarOnWire;
pub use ecu::{Truth, VehicleEcu};
pub use lockstep::{
    CycleRecord, EndReason, Lockstep, NoObserver, Observer, Summary, TruthRecorder,
};
pub use scenario::{Scenario, ScenarioError};
pub use simbus::{SimBus, TruthCell};
