//! felbrake's control law: the paper's method as a pure library.
//!
//! Ohno, Suzuki, Aoki, Takahasi and Sugimoto, "Neural network control for
//! automatic braking control system", Neural Networks 7(8), 1994:
//!
//! - [`pattern`]: the desired velocity and deceleration from the
//!   minimum-jerk criterion (appendix, eqns A5-A20);
//! - [`network`]: the three-layer feedforward network with twelve sigmoid
//!   hidden units (Figure 5) and its gradient;
//! - [`Controller`]: `I_s = K_p (V_v - V_d) + F(V_d, G_d; W)` (eqn 1) with
//!   feedback-error learning `W <- W + eta (dF/dW)^T I_fb` once per cycle
//!   (eqn 2), inside a supervisor (Standby, Armed, Braking, Holding, Fault)
//!   and an output guard (clamp, slew limit, no NaN).
//!
//! Beyond the paper, each a small module with its own tests, the loop is
//! closed on the radar down to rest: [`estimate`] (speed below the wheels'
//! cut-off, the gap, where a braking lead will stop), [`plan`] (the pattern
//! re-anchored to the measured distance, re-planned when the stop point
//! moves), [`segment`] (the minimum-jerk stop from a moving state),
//! [`trapezoid`] (the stop of least jerk where that one needs more
//! deceleration than the limit), [`brake_model`] (the brake's
//! inverse, learned online), [`floor`] (a safety floor independent of the
//! network), [`stop`] (the terminal phase and Holding on evidence),
//! [`backlash`] (the inverse of the actuator's hysteresis), [`law`] and
//! [`guard`].
//!
//! Nothing here does I/O or reads a clock: the caller passes the inputs and
//! the cycle time, and [`Controller::step`] returns every internal term so
//! that it can be logged. `step` does not allocate.
//!
//! ```
//! use controller::{Controller, ControllerConfig, DriverInputs, Inputs, LeadInput};
//! let mut c = Controller::new(ControllerConfig::default());
//! let driver = Some(DriverInputs { armed: true, ..Default::default() });
//! let v = 30.0 / 3.6;
//! let at = |dist_m| Inputs {
//!     wheel_speeds_mps: Some([v; 4]),
//!     lead: Some(LeadInput { valid: true, dist_m, v_rel_mps: -v, wheel_mps: None, age_s: 0.0 }),
//!     driver,
//!     ..Default::default()
//! };
//! c.step(&at(43.0), 0.1); // Standby -> Armed
//! // Armed -> Braking, planned to 3 m behind the stopped lead.
//! let out = c.step(&at(43.0 - 0.1 * v), 0.1);
//! assert_eq!(out.state, can_defs::CtrlState::Braking);
//! assert!((out.l_s_m - (40.0 - 0.1 * v)).abs() < 1e-9);
//! ```
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod backlash;
pub mod brake_model;
pub mod config;
pub mod estimate;
pub mod excite;
pub mod floor;
pub mod guard;
pub mod law;
pub mod network;
pub mod node;
pub mod pattern;
pub mod plan;
pub mod radar;
pub mod segment;
pub mod stop;
mod supervisor;
#[cfg(test)]
mod testing;
pub mod trapezoid;

pub use can_defs::{CtrlState, FaultCode};
pub use config::{ConfigError, ControlLaw, ControllerConfig, G_MPS2, NetworkConfig};
pub use network::{Network, WeightsError, WeightsFile};
pub use node::{ControlNode, CycleOutput, Freshness, NodeConfig, RxCounters, Verdict};
pub use pattern::{Pattern, PatternError, PatternPoint};
pub use plan::Shape;
pub use supervisor::{Controller, DriverInputs, Flags, GapTerms, Inputs, LeadInput, Outputs};
