//! `felbrake-lab`: felbrake's lab on an engineer's machine: the lockstep
//! simulation, the paper's experiments and the sweep, the plots, the
//! pattern table. The program for the car is `felbrake`, which links none
//! of this.
#![forbid(unsafe_code)]

use std::io::Write;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use controller::{G_MPS2, Pattern};

#[path = "../../daemon/src/cli.rs"]
mod cli;
mod experiment_cmd;
mod plot_cmd;
#[path = "../../daemon/src/run_cmd.rs"]
mod run_cmd;
mod run_sim;
mod sim;

#[derive(Parser, Debug)]
#[command(
    name = "felbrake-lab",
    version,
    about = "felbrake's lab: simulation, the paper's experiments, sweeps, plots",
    long_about = "felbrake-lab runs felbrake's controller against the virtual vehicle in the \
                  lockstep simulation, reproduces the paper's experiments (Ohno et al. 1994) \
                  against baselines, sweeps beyond them, injects faults, and draws logs. The \
                  program for the car is felbrake."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the daemon's own loop, logger and weights (what `felbrake run`
    /// does on the car) against a scenario's virtual car on the in-process
    /// bus: on simulated time as fast as the CPU allows, or with --realtime
    /// on the real clock, under SCHED_FIFO where permitted.
    Run(run_sim::SimRunArgs),
    /// Brake the virtual car to a stop in the lockstep simulation and print
    /// the result.
    ///
    /// The controller and the virtual vehicle run in one process, frames
    /// passing between them as bytes exactly as on the bus, as fast as the
    /// CPU allows. Same scenario, same result. With --trials N the same
    /// scenario runs N times and the controller keeps what it learned.
    Sim(sim::SimArgs),
    /// Draw a log's drive as SVG and PNG: V_v against V_d, I_ff, I_fb and
    /// I_cmd, the gap, the state (the plots of the Foxglove layout
    /// docs/foxglove/felbrake-layout.json, for those without Foxglove).
    Plot(plot_cmd::PlotArgs),
    /// Print the minimum-jerk desired pattern (paper, eqns A5-A20) as CSV.
    ///
    /// Columns: time (s), desired velocity (km/h and m/s), desired
    /// deceleration (m/s^2 and G), distance travelled (m). The header
    /// comment gives T0 and T1.
    Pattern {
        /// Initial speed V_in, km/h.
        #[arg(long, default_value_t = 30.0)]
        v_kph: f64,
        /// Maximum deceleration A_max, in G (1 G = 9.8 m/s^2).
        #[arg(long, default_value_t = 0.2)]
        a_max_g: f64,
        /// Travel distance L_s to the stop point, m.
        #[arg(long, default_value_t = 40.0)]
        dist_m: f64,
        /// Time step of the table, s.
        #[arg(long, default_value_t = 0.1)]
        step_s: f64,
    },
    /// Fit the brake actuator from logs: its dead time, the time constants
    /// of building and releasing pressure, the dead band, the hysteresis
    /// and the gain, with 95 % intervals; writes REPORT.md, summary.json,
    /// figures of the measured against the fitted response, and brake.toml,
    /// the configuration for felbrake.toml.
    ///
    /// The logs: an identification run (`felbrake run --identify`, the car
    /// standing, armed), or ordinary stops; they need brake commands and a
    /// calibrated pressure signal.
    Identify(felbrake_lab::identify::IdentifyArgs),
    /// Reproduce the paper's experiments against baselines, or sweep beyond
    /// them; writes summary.json, REPORT.md and figures.
    #[command(subcommand)]
    Experiment(experiment_cmd::ExperimentCmd),
}

fn print_pattern(v_kph: f64, a_max_g: f64, dist_m: f64, step_s: f64) -> Result<()> {
    anyhow::ensure!(
        step_s.is_finite() && step_s >= 1e-3,
        "--step-s must be at least 0.001 s, got {step_s}"
    );
    let p = Pattern::new(v_kph / 3.6, a_max_g * G_MPS2, dist_m)
        .with_context(|| format!("no pattern for {v_kph} km/h, {a_max_g} G, {dist_m} m"))?;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    writeln!(
        out,
        "# V_in {:.3} m/s, A_max {:.3} m/s^2, L_s {:.3} m: T0 {:.3} s, T1 {:.3} s, stop at {:.3} s",
        p.v_in_mps(),
        p.a_max_mps2(),
        p.l_s_m(),
        p.t0_s(),
        p.t1_s(),
        p.duration_s()
    )?;
    writeln!(out, "t_s,v_des_kph,v_des_mps,a_des_mps2,a_des_g,s_des_m")?;
    let n = (p.duration_s() / step_s).ceil() as u64;
    for k in 0..=n {
        let t = (k as f64 * step_s).min(p.duration_s());
        let q = p.at(t);
        writeln!(
            out,
            "{t:.3},{:.3},{:.4},{:.4},{:.4},{:.3}",
            q.v_mps * 3.6,
            q.v_mps,
            q.a_mps2,
            q.a_mps2 / G_MPS2,
            q.s_m
        )?;
    }
    out.flush()?;
    Ok(())
}

fn main() -> std::process::ExitCode {
    cli::exit_code(run())
}

fn run() -> Result<()> {
    let args = Cli::parse();
    // The simulation prints its own result; the daemon loop it runs for
    // the log speaks only of what went wrong (RUST_LOG=info for the rest).
    cli::init_tracing(
        if matches!(args.command, Command::Sim(_) | Command::Experiment(_)) {
            "warn"
        } else {
            "info"
        },
    );
    cli::quiet_broken_pipe(match args.command {
        Command::Run(a) => run_sim::run(&a),
        Command::Sim(a) => sim::run(&a),
        Command::Plot(a) => plot_cmd::run(&a),
        Command::Experiment(cmd) => experiment_cmd::run(&cmd),
        Command::Identify(a) => felbrake_lab::identify::run(&a),
        Command::Pattern {
            v_kph,
            a_max_g,
            dist_m,
            step_s,
        } => print_pattern(v_kph, a_max_g, dist_m, step_s),
    })
}
