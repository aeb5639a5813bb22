//! `felbrake-lab sim`: the lockstep simulation from the command line.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use controller::{Controller, Network};
use vplant::{Lockstep, NoObserver, Observer, Scenario, Summary};

/// Arguments of `felbrake-lab sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// A built-in scenario (step1, step2, gen_20kph_0.2g, gen_30kph_0.15g,
    /// mass_plus200, downgrade3) or a scenario file.
    #[arg(long, default_value = "step2")]
    pub scenario: String,
    /// Runs of the scenario, learning carried over.
    #[arg(long, default_value_t = 1)]
    pub trials: u32,
    /// The weights to start from: `shipped` (felbrake's, trained by the
    /// paper's step 1), `fresh` (the seeded initialisation of
    /// `controller.network.seed`, for the paper's experiment from scratch)
    /// or a felbrake weights file.
    #[arg(long, default_value = "shipped", value_name = "shipped|fresh|FILE")]
    pub weights: String,
    /// Save the weights after the last trial.
    #[arg(long)]
    pub save_weights: Option<PathBuf>,
    /// Write the vehicle's ground truth of the last trial as CSV.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Print the summary of each trial as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also run the last trial through the daemon's own loop, logger and
    /// in-process bus (simulated time) and write its MCAP log here, for
    /// Foxglove, `tests/check_mcap.py` or `felbrake replay`.
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// The first control cycle at this time of the car's clock, ms (default:
    /// one period, 100 ms). On a real bus the cycles fall at any phase of
    /// the car's time; this reproduces the phase of a bus run.
    #[arg(long, value_name = "MS")]
    pub first_cycle_ms: Option<f64>,
}

/// A built-in scenario by name, or a scenario file by path.
pub fn load_scenario(name_or_path: &str) -> Result<Scenario> {
    if Path::new(name_or_path).exists() {
        let text = std::fs::read_to_string(name_or_path)
            .with_context(|| format!("reading scenario {name_or_path}"))?;
        return Scenario::from_toml(&text).with_context(|| format!("scenario {name_or_path}"));
    }
    Ok(Scenario::builtin(name_or_path)?)
}

fn print_summary(out: &mut impl Write, trial: u32, s: &Summary) -> Result<()> {
    writeln!(
        out,
        "trial {trial}: {} ended {:?} after {:.2} s",
        s.scenario, s.end, s.duration_s
    )?;
    match s.braking_started_s {
        Some(t) => writeln!(out, "  braking began at {t:.2} s")?,
        None => writeln!(out, "  braking never began")?,
    }
    writeln!(
        out,
        "  stop: {} final speed {:.3} m/s, gap {:.2} m for a target of {:.2} m (error {:+.2} m), closest {:.2} m",
        if s.stopped {
            "at rest,"
        } else {
            "NOT at rest,"
        },
        s.final_speed_mps,
        s.final_gap_m,
        s.target_gap_m,
        s.stop_error_m,
        s.min_gap_m
    )?;
    if let Some(t) = s.time_to_stop_s {
        writeln!(out, "  time to stop {t:.2} s")?;
    }
    writeln!(
        out,
        "  velocity error rms {:.3} m/s, max {:.3} m/s; feedback share {:.3}",
        s.rms_v_error_mps, s.max_v_error_mps, s.feedback_share
    )?;
    writeln!(
        out,
        "  peak deceleration {:.2} m/s^2 ({:.3} G), peak jerk {:.2} m/s^3",
        s.peak_decel_mps2,
        s.peak_decel_mps2 / controller::G_MPS2,
        s.peak_jerk_mps3
    )?;
    let state = match (s.final_state, s.stopped) {
        (controller::CtrlState::Holding, _) => "the brake holds the car at the stop",
        (controller::CtrlState::Braking, true) => {
            "Braking, at rest (Holding is off in this scenario)"
        }
        (controller::CtrlState::Fault, _) => "Fault",
        _ => "not holding",
    };
    writeln!(out, "  final state {:?}: {state}", s.final_state)?;
    writeln!(
        out,
        "  {} learning updates; commands rejected by the brake unit {}; frames rejected by felbrake {}",
        s.learning_updates,
        s.brake_unit.rx.rejected(),
        s.controller_rx.wheel_speeds.rejected()
            + s.controller_rx.lead_object.rejected()
            + s.controller_rx.brake_pressure.rejected()
            + s.controller_rx.driver_input.rejected()
    )?;
    Ok(())
}

/// Writes the ground truth of every plant step as CSV while the trial
/// runs: memory stays at the writer's buffer however long the scenario.
struct TruthCsv {
    w: std::io::BufWriter<std::fs::File>,
    error: Option<std::io::Error>,
}

impl TruthCsv {
    fn create(path: &Path) -> Result<Self> {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = std::io::BufWriter::with_capacity(64 * 1024, f);
        writeln!(w, "{}", vplant::Truth::CSV_HEADER)?;
        Ok(Self { w, error: None })
    }

    /// The first write error, if any, else the flushed file.
    fn finish(mut self, path: &Path) -> Result<()> {
        if let Some(e) = self.error.take() {
            return Err(e).with_context(|| format!("writing {}", path.display()));
        }
        self.w
            .flush()
            .with_context(|| format!("writing {}", path.display()))
    }
}

impl Observer for TruthCsv {
    fn on_step(&mut self, truth: &vplant::Truth) {
        if self.error.is_none()
            && let Err(e) = writeln!(self.w, "{}", truth.csv_row())
        {
            self.error = Some(e);
        }
    }
}

/// The last trial again, through the daemon's loop on the in-process bus,
/// logged to MCAP in `dir`: from the weights the last trial started with.
fn write_log(sc: &Scenario, start: &Network, dir: &Path, first_cycle_ns: u64) -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    let tmp = tempfile::tempdir().context("a temporary directory for the weights")?;
    let cfg = felbrake_lab::lab_config(sc, dir, tmp.path().join("weights.json"));
    std::fs::write(&cfg.paths.weights, start.to_json()).context("writing the starting weights")?;
    let text = toml::to_string(&cfg).context("the configuration as TOML")?;
    let bus = felbrake::run::BusChoice::in_process(vplant::SimBus::new(sc, first_cycle_ns), false);
    let cycles = (sc.end.max_s * 10.0).ceil() as u64;
    let opts = felbrake::run::RunOptions {
        max_cycles: Some(cycles.max(1)),
        log_prefix: Some(format!("sim-{}", sc.name)),
        identify: false,
    };
    let r = felbrake::run::run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false)))?;
    for f in r.log.iter().flat_map(|l| l.files.iter()) {
        println!(
            "MCAP log of the daemon's loop on this scenario: {}\n  \
             look at it in Foxglove with the layout docs/foxglove/felbrake-layout.json, \
             draw it with felbrake-lab plot {} --out DIR, or replay it with felbrake replay {}",
            f.display(),
            f.display(),
            f.display()
        );
    }
    Ok(())
}

/// Runs `felbrake-lab sim`.
pub fn run(a: &SimArgs) -> Result<()> {
    let sc = load_scenario(&a.scenario)?;
    let mut ctrl = match a.weights.as_str() {
        "shipped" => Controller::with_network(
            sc.controller,
            felbrake::weights::shipped(sc.controller.network.seed),
        ),
        "fresh" => Controller::new(sc.controller),
        p => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {p}"))?;
            let net = Network::from_json(&text).with_context(|| format!("weights {p}"))?;
            Controller::with_network(sc.controller, net)
        }
    };
    let mut out = std::io::stdout().lock();
    let trials = a.trials.max(1);
    let mut last_start = *ctrl.network();
    for k in 1..=trials {
        last_start = *ctrl.network();
        let mut sim = match a.first_cycle_ms {
            Some(ms) if ms.is_finite() && ms >= 0.0 => Lockstep::with_timing(
                &sc,
                ctrl,
                vplant::lockstep::CONTROL_PERIOD_NS,
                (ms * 1e6) as u64,
            ),
            Some(ms) => anyhow::bail!("--first-cycle-ms must be a time of at least 0, got {ms}"),
            None => Lockstep::new(&sc, ctrl),
        };
        let summary = match &a.truth {
            Some(p) if k == trials => {
                let mut csv = TruthCsv::create(p)?;
                let s = sim.run(&mut csv);
                csv.finish(p)?;
                s
            }
            _ => sim.run(&mut NoObserver),
        };
        if a.json {
            writeln!(out, "{}", serde_json::to_string(&summary)?)?;
        } else {
            print_summary(&mut out, k, &summary)?;
        }
        ctrl = sim.into_controller();
    }
    if let Some(dir) = &a.log_dir {
        let first = a
            .first_cycle_ms
            .map_or(vplant::lockstep::CONTROL_PERIOD_NS, |ms| (ms * 1e6) as u64);
        write_log(&sc, &last_start, dir, first)?;
    }
    if let Some(p) = &a.save_weights {
        std::fs::write(p, ctrl.network().to_json())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
