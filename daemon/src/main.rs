//! `felbrake`: the program for the vehicle ECU PC: the daemon, its
//! configuration check, and the log tools an engineer needs on the car
//! (replay, convert). The lab (simulation, experiments, plots, the
//! pattern table) is `felbrake-lab`.
#![forbid(unsafe_code)]

use anyhow::Result;
use clap::{Parser, Subcommand};

mod cli;
mod daemon_cmd;
mod replay_cmd;
mod run_cmd;

#[derive(Parser, Debug)]
#[command(
    name = "felbrake",
    version,
    about = "Automatic braking to a stop behind a stopped vehicle (Ohno et al. 1994)",
    long_about = "felbrake brakes a car smoothly to a stop at a set gap behind a stopped \
                  vehicle ahead: a minimum-jerk desired pattern, a feedforward neural network \
                  trained online by feedback-error learning, and a proportional feedback term. \
                  This is the program for the car; the simulation, experiments and plots are \
                  felbrake-lab."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the daemon: the real-time control loop on the CAN interface.
    ///
    /// Reads WHEEL_SPEEDS, LEAD_OBJECT, BRAKE_PRESSURE and DRIVER_INPUT,
    /// sends BRAKE_CMD and BRAKE_CTRL_STATUS every period, logs every cycle
    /// to MCAP and keeps the learned weights on disk. Needs SCHED_FIFO and
    /// mlock (root, CAP_SYS_NICE + CAP_IPC_LOCK, or the systemd unit) unless
    /// allowed to run without. SIGTERM or Ctrl-C stop it after the cycle; a
    /// summary of loop timing and counters is printed at exit.
    Run(run_cmd::RunArgs),
    /// Replay an MCAP log through the same decode, controller and encode
    /// path, and check that it reproduces the log; or a what-if.
    ///
    /// As logged (no --config, --weights, --learning): every /control/cycle
    /// record and BRAKE_CMD must come out byte for byte; the first
    /// difference (cycle, field, both values) is reported and the exit code
    /// is 1. With a what-if option the logged frames drive the changed
    /// controller (open loop) and a side-by-side summary is printed;
    /// --out writes the replayed run as MCAP. --to-bus plays the logged
    /// frames onto a CAN interface instead. A log cut short (killed
    /// mid-write) replays up to its last whole chunk.
    Replay(replay_cmd::ReplayArgs),
    /// Convert a candump -l log to MCAP, or the frames of an MCAP log to a
    /// candump -l log (by the file extensions: .log, .mcap).
    Convert(replay_cmd::ConvertArgs),
    /// Check a configuration file and print the effective configuration
    /// (every key, defaults filled in).
    CheckConfig {
        /// The configuration file.
        #[arg(default_value = "/etc/felbrake/felbrake.toml")]
        config: std::path::PathBuf,
        /// Only say whether it is valid.
        #[arg(long, short)]
        quiet: bool,
    },
}

fn main() -> std::process::ExitCode {
    cli::exit_code(run())
}

fn run() -> Result<()> {
    let args = Cli::parse();
    cli::init_tracing("info");
    cli::quiet_broken_pipe(match args.command {
        Command::Run(args) => daemon_cmd::run_daemon(&args),
        Command::Replay(args) => replay_cmd::run(&args),
        Command::Convert(args) => replay_cmd::convert(&args),
        Command::CheckConfig { config, quiet } => daemon_cmd::check_config(&config, quiet),
    })
}
