//! `felbrake`: the command-line entry point.

use std::io::Write;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use controller::{G_MPS2, Pattern};

mod daemon_cmd;
mod experiment_cmd;
mod plot_cmd;
mod replay_cmd;
mod sim;

#[derive(Parser, Debug)]
#[command(
    name = "felbrake",
    version,
    about = "Automatic braking to a stop behind a stopped vehicle (Ohno et al. 1994)",
    long_about = "felbrake brakes a car smoothly to a stop at a set gap behind a stopped \
                  vehicle ahead: a minimum-jerk desired pattern, a feedforward neural network \
                  trained online by feedback-error learning, and a proportional feedback term."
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
    Run(daemon_cmd::RunArgs),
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
    /// Reproduce the paper's experiments against baselines, or sweep beyond
    /// them; writes summary.json, REPORT.md and figures.
    #[command(subcommand)]
    Experiment(experiment_cmd::ExperimentCmd),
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

/// A closed pipe (`felbrake pattern | head`) ends the output, not the program
/// with an error.
fn quiet_broken_pipe(r: Result<()>) -> Result<()> {
    match r {
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            Ok(())
        }
        other => other,
    }
}

/// Longest error line printed, bytes: a configuration value of megabytes
/// is named, not repeated.
const ERROR_LINE_MAX: usize = 2000;

/// The error for a user: one line, each cause once, at most
/// `ERROR_LINE_MAX` bytes; its backtrace only with FELBRAKE_BACKTRACE set
/// (captured when RUST_BACKTRACE or RUST_LIB_BACKTRACE is set too), since
/// a user's mistake is not a bug.
fn report_error(e: &anyhow::Error) {
    let line = format!("{e:#}");
    if line.len() > ERROR_LINE_MAX {
        let mut end = ERROR_LINE_MAX;
        while !line.is_char_boundary(end) {
            end -= 1;
        }
        eprintln!(
            "Error: {}... ({} bytes more)",
            &line[..end],
            line.len() - end
        );
    } else {
        eprintln!("Error: {line}");
    }
    if std::env::var_os("FELBRAKE_BACKTRACE").is_some() {
        eprintln!("{}", e.backtrace());
    }
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            report_error(&e);
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    // The simulation prints its own result; the daemon loop it runs for
    // the log speaks only of what went wrong (RUST_LOG=info for the rest).
    daemon_cmd::init_tracing(if matches!(cli.command, Command::Sim(_)) {
        "warn"
    } else {
        "info"
    });
    quiet_broken_pipe(match cli.command {
        Command::Run(args) => daemon_cmd::run_daemon(&args),
        Command::Replay(args) => replay_cmd::run(&args),
        Command::Convert(args) => replay_cmd::convert(&args),
        Command::Experiment(cmd) => experiment_cmd::run(&cmd),
        Command::CheckConfig { config, quiet } => daemon_cmd::check_config(&config, quiet),
        Command::Sim(args) => sim::run(&args),
        Command::Plot(args) => plot_cmd::run(&args),
        Command::Pattern {
            v_kph,
            a_max_g,
            dist_m,
            step_s,
        } => print_pattern(v_kph, a_max_g, dist_m, step_s),
    })
}
