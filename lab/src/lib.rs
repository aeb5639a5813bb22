//! felbrake's lab: what runs on an engineer's machine, not on the car.
//!
//! - [`experiment`]: the paper's experiments, baselines, sweep, fault
//!   matrix, report and figures, in the lockstep simulation of `vplant`.
//!
//! The binary `felbrake-lab` adds `sim`, `plot` and `pattern`. The ECU
//! program `felbrake` links none of this (no plotting, fonts or image
//! codecs, no thread pool, no progress bars).
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod experiment;
