//! `felbrake-lab run --sim`: the daemon's own loop, logger and weights
//! (everything `felbrake run` does on the car) against a scenario's virtual
//! car on the in-process bus, on simulated time as fast as the CPU allows,
//! or on the real clock.

use anyhow::Result;
use felbrake::run::BusChoice;
use vplant::SimBus;

use crate::run_cmd::{RunArgs, configure, run_on};

/// Arguments of `felbrake-lab run`.
#[derive(Debug, clap::Args)]
pub struct SimRunArgs {
    /// As for `felbrake run`.
    #[command(flatten)]
    pub run: RunArgs,
    /// The scenario whose virtual car is the bus: a built-in name such as
    /// step2, or a TOML file. The controller settings come from the
    /// configuration file, not the scenario (unless --controller-from).
    #[arg(long, value_name = "SCENARIO")]
    pub sim: String,
    /// Run on the real monotonic clock, one cycle per period, instead of
    /// simulated time.
    #[arg(long)]
    pub realtime: bool,
}

/// `felbrake-lab run --sim SCENARIO`.
pub fn run(a: &SimRunArgs) -> Result<()> {
    let (cfg, text) = configure(&a.run)?;
    let sc = crate::sim::load_scenario(&a.sim)?;
    let max_cycles = a.run.max_cycles.or(Some(
        (sc.end.max_s * 1e9 / cfg.period_ns() as f64).ceil() as u64,
    ));
    let where_ = format!(
        "the in-process bus with scenario {} ({})",
        sc.name,
        if a.realtime {
            "real time"
        } else {
            "simulated time"
        }
    );
    // The car speaks the configured vehicle profile, as the daemon reads it.
    let car = felbrake::vehicle::load(&cfg)?;
    let bus = BusChoice::in_process(SimBus::on(&sc, cfg.period_ns(), &car.vehicle), a.realtime);
    run_on(&a.run, &cfg, &text, bus, &where_, max_cycles)
}
