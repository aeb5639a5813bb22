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
pub mod identify;

/// The daemon's configuration for a scenario's run in the lab, on the
/// in-process bus: the scenario's controller and receive timeouts, no
/// real-time demands, the log in `log_dir`, the weights in `weights`.
pub fn lab_config(
    sc: &vplant::Scenario,
    log_dir: &std::path::Path,
    weights: std::path::PathBuf,
) -> felbrake::config::Config {
    let mut cfg = felbrake::config::Config {
        controller: sc.controller,
        can_rx: sc.node,
        ..Default::default()
    };
    cfg.control_loop.allow_non_realtime = true;
    cfg.control_loop.lock_memory = false;
    cfg.log.dir = log_dir.to_path_buf();
    cfg.paths.weights = weights;
    cfg
}
