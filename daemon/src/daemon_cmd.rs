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
    if !quiet {
        print!(
            "{}",
            toml::to_string(&cfg).context("printing the configuration")?
        );
    }
    eprintln!("{}: ok", path.display());
    Ok(())
}

/// `felbrake run`: the loop on the configured CAN interface.
pub fn run_daemon(a: &RunArgs) -> Result<()> {
    let (cfg, text) = configure(a)?;
    let where_ = format!("CAN interface {}", cfg.can.interface);
    run_on(
        a,
        &cfg,
        &text,
        BusChoice::<felbrake::bus::NoBus>::Socket,
        &where_,
        a.max_cycles,
    )
}
