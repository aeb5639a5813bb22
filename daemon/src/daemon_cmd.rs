//! `felbrake run` and `felbrake check-config` on the car: the loop on the
//! configured SocketCAN interface ([`crate::run_cmd`] does the rest).

use std::path::Path;

use anyhow::{Context, Result};
use felbrake::run::BusChoice;

use crate::run_cmd::{RunArgs, check_host, configure, load, run_on};

/// `felbrake check-config FILE`: parse and validate, print the effective
/// configuration.
pub fn check_config(path: &Path, quiet: bool) -> Result<()> {
    let (cfg, _) = load(path)?;
    check_host(&cfg)?;
    let car = felbrake::vehicle::load(&cfg).with_context(|| path.display().to_string())?;
    if !quiet {
        print!(
            "{}",
            toml::to_string(&cfg).context("printing the configuration")?
        );
    }
    eprintln!(
        "{}: ok (vehicle {}: {} messages read on {})",
        path.display(),
        car.vehicle.name,
        car.vehicle.inputs.len(),
        car.describe()
    );
    Ok(())
}

/// `felbrake run`: the loop on the configured CAN interface.
pub fn run_daemon(a: &RunArgs) -> Result<()> {
    let (cfg, text) = configure(a)?;
    let car = felbrake::vehicle::load(&cfg)?;
    let where_ = format!("vehicle {} on CAN {}", car.vehicle.name, car.describe());
    run_on(
        a,
        &cfg,
        &text,
        BusChoice::<felbrake::bus::NoBus>::Socket,
        &where_,
        a.max_cycles,
    )
}
