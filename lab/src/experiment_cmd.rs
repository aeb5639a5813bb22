//! `felbrake-lab experiment paper|sweep|faults|radar|weights`: the command line around
//! [`felbrake_lab::experiment`].

use std::path::PathBuf;

use anyhow::{Context, Result};
use controller::ControlLaw;
use felbrake_lab::experiment::{self, PaperOptions, report};
use indicatif::{ProgressBar, ProgressStyle};

/// `felbrake-lab experiment ...`.
#[derive(Debug, clap::Subcommand)]
pub enum ExperimentCmd {
    /// The paper's section 3 (step 1, step 2, generalisation, adaptation)
    /// and the baselines: summary.json, REPORT.md and figures (SVG, PNG).
    Paper {
        /// Output directory.
        #[arg(long, default_value = "experiment-paper")]
        out: PathBuf,
        /// Step-1 trials (paper: 20).
        #[arg(long, default_value_t = 20)]
        trials: u32,
        /// Seed of the initial weights.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// The fault-injection matrix: step 2 with one fault at a time (frame
    /// loss, delay, corruption, stuck counters, NaN, radar dropouts and
    /// jumps, the driver's pedals, a failing actuator, a diverging network)
    /// and non-finite inputs; writes summary.json and REPORT.md.
    Faults {
        /// Output directory.
        #[arg(long, default_value = "experiment-faults")]
        out: PathBuf,
    },
    /// The weights felbrake ships: felbrake's controller after the paper's
    /// step 1 (20 trials, seed 1), as JSON; `felbrake-lab sim` and `felbrake
    /// run` start from them. Regenerate after any change of the controller
    /// or the plant: `felbrake-lab experiment weights --out
    /// daemon/weights/shipped.json` (a test compares).
    Weights {
        /// Where to write them.
        #[arg(long)]
        out: PathBuf,
    },
    /// The sweep over plants: the sweep's cars, roads and leads with drawn
    /// brake actuators, wheel scales and, in a fifth, no pressure signal;
    /// FEL with Holding on, the shipped brake model against the one
    /// identification fits for each plant.
    Plants {
        /// Output directory.
        #[arg(long, default_value = "experiment-plants")]
        out: PathBuf,
        /// Points to draw.
        #[arg(long, default_value_t = 1000)]
        points: usize,
        /// Seed of the draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Only the shipped configuration (no identification run per point:
        /// about 30 times faster).
        #[arg(long)]
        shipped_only: bool,
    },
    /// Brake identification proven on known plants: actuators drawn from
    /// the ranges a user's brake may have, each through the identification
    /// program on the daemon's own loop against vplant, logged, fitted;
    /// every parameter against the drawn one.
    Identify {
        /// Output directory.
        #[arg(long, default_value = "experiment-identify")]
        out: PathBuf,
        /// Actuators to draw.
        #[arg(long, default_value_t = 50)]
        plants: u64,
        /// Cars to draw for the deceleration per MPa (one stop each).
        #[arg(long, default_value_t = 20)]
        cars: u64,
        /// Seed of the draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// The lead among a radar's tracks: step 2 on a vehicle profile whose
    /// lead is its radar's track slots (the Toyota's by default) in drawn
    /// scenes of next-lane cars, parked cars, ghosts, slot changes and
    /// cut-ins, on all cores with a progress bar; collisions, stops moved by
    /// cars not in the path, and how soon a cut-in becomes the lead.
    Radar {
        /// Output directory.
        #[arg(long, default_value = "experiment-radar")]
        out: PathBuf,
        /// Scenes to draw.
        #[arg(long, default_value_t = 240)]
        scenes: usize,
        /// Seed of the draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The vehicle profile (its lead must be radar tracks).
        #[arg(long, default_value = "profiles/toyota-rav4-2018/profile.toml")]
        profile: PathBuf,
    },
    /// FEL against the baselines over random cars, roads and leads (grade,
    /// mass, pad and tyre friction, speed, A_max, clutch or torque held, a
    /// standing or a braking lead), hold on and off, on all cores with a
    /// progress bar.
    Sweep {
        /// Output directory.
        #[arg(long, default_value = "experiment-sweep")]
        out: PathBuf,
        /// Cars and roads to draw.
        #[arg(long, default_value_t = 1000)]
        points: usize,
        /// Seed of the draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

/// A progress bar of `len` `unit` with their rate and the time left.
fn progress(len: u64, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {unit}, {{per_sec}}, {{eta}} left"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// `experiment plants`.
fn plants(out: &std::path::Path, points: usize, seed: u64, shipped_only: bool) -> Result<()> {
    use experiment::plants::{self, BrakeConfig};
    let pts = plants::plant_points(points, seed);
    let configs: &[BrakeConfig] = if shipped_only {
        &[BrakeConfig::Shipped]
    } else {
        &[BrakeConfig::Shipped, BrakeConfig::Identified]
    };
    let bar = progress((pts.len() * configs.len()) as u64, "runs");
    let w = experiment::shipped_weights()?;
    let results = plants::study(&pts, configs, w, || bar.inc(1))?;
    bar.finish();
    plants::write(&results, out, &command_line())
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!("report: {}", out.join("REPORT.md").display());
    Ok(())
}

/// `experiment identify`.
fn identify(out: &std::path::Path, plants: u64, cars: u64, seed: u64) -> Result<()> {
    use felbrake_lab::identify::proof;
    let bar = progress(plants + cars, "runs");
    let trials = proof::study(plants, seed, || bar.inc(1))?;
    let car_trials = proof::car_study(cars, seed, || bar.inc(1))?;
    bar.finish();
    proof::write(&trials, &car_trials, seed, out, &command_line())
        .with_context(|| format!("writing {}", out.display()))?;
    let ok = trials.iter().filter(|t| t.ok).count();
    eprintln!("  {ok} of {} plants within every tolerance", trials.len());
    eprintln!("report: {}", out.join("REPORT.md").display());
    Ok(())
}

fn command_line() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("felbrake-lab {}", args.join(" "))
}

/// Runs an experiment command.
pub fn run(cmd: &ExperimentCmd) -> Result<()> {
    match cmd {
        ExperimentCmd::Paper { out, trials, seed } => {
            let o = PaperOptions {
                step1_trials: (*trials).max(1),
                seed: *seed,
            };
            let r = experiment::paper(&o, |line| eprintln!("  {line}"))?;
            let claims = report::write_paper(&r, out, &command_line())
                .with_context(|| format!("writing {}", out.display()))?;
            eprintln!("\nthe paper's claims:");
            for c in &claims {
                eprintln!(
                    "  [{}] {}: {}",
                    if c.holds { "agrees" } else { "DIFFERS" },
                    c.paper,
                    c.ours
                );
            }
            eprintln!("\nreport: {}", out.join("REPORT.md").display());
        }
        ExperimentCmd::Faults { out } => {
            let r = experiment::paper(&PaperOptions::default(), |_| {})?;
            let w1 = r
                .weights_step1
                .context("the paper run produced no step-1 weights")?;
            let rows = experiment::faults::matrix(w1, |l| eprintln!("  {l}"))?;
            let inputs = experiment::faults::bad_inputs(w1);
            experiment::faults::write(&rows, &inputs, out, &command_line())
                .with_context(|| format!("writing {}", out.display()))?;
            eprintln!("report: {}", out.join("REPORT.md").display());
        }
        ExperimentCmd::Plants {
            out,
            points,
            seed,
            shipped_only,
        } => plants(out, *points, *seed, *shipped_only)?,
        ExperimentCmd::Identify {
            out,
            plants,
            cars,
            seed,
        } => identify(out, *plants, *cars, *seed)?,
        ExperimentCmd::Radar {
            out,
            scenes,
            seed,
            profile,
        } => {
            let vehicle = std::sync::Arc::new(
                can_defs::profile::Vehicle::load(profile)
                    .with_context(|| profile.display().to_string())?,
            );
            anyhow::ensure!(
                vehicle.tracks.is_some(),
                "{}: its lead is one object, not radar tracks: nothing to choose among",
                profile.display()
            );
            let w = experiment::shipped_weights()?;
            let pts = experiment::radar::scenes(*scenes, *seed);
            let bar = progress(pts.len() as u64, "scenes");
            let base = vplant::Scenario::builtin("step2")?;
            let results = experiment::radar::study(&base, &pts, w, &vehicle, || bar.inc(1));
            bar.finish();
            let st = experiment::radar::write(&results, &vehicle.name, out, &command_line())
                .with_context(|| format!("writing {}", out.display()))?;
            eprintln!(
                "  {} scenes ({} cut-ins): collisions {}, false stops {}, distractor cycles {}, cut-in chosen p95 {:.0} ms, |stop error| p95 {:.3} m",
                st.scenes,
                st.cut_ins,
                st.collisions,
                st.false_stops,
                st.distractor_cycles,
                st.cut_in_selected_ms.1,
                st.stop_error_abs_m.1
            );
            eprintln!("report: {}", out.join("REPORT.md").display());
        }
        ExperimentCmd::Weights { out } => {
            let w = experiment::shipped_weights()?;
            std::fs::write(out, w.to_json() + "\n")
                .with_context(|| format!("writing {}", out.display()))?;
            eprintln!("weights: {}", out.display());
        }
        ExperimentCmd::Sweep { out, points, seed } => {
            eprintln!("the paper's run first, for FEL's step-2 weights and the PID's gains");
            let r = experiment::paper(&PaperOptions::default(), |_| {})?;
            let w = r
                .weights_step2
                .context("the paper run produced no step-2 weights")?;
            let laws = [ControlLaw::Fel, ControlLaw::FeedbackOnly, r.pid.law()];
            let pts = experiment::sweep_points(*points, *seed);
            let bar = progress((2 * pts.len() * laws.len()) as u64, "runs");
            let base = vplant::Scenario::builtin("step2")?;
            let results = experiment::sweep(&base, &pts, &laws, w, || bar.inc(1));
            bar.finish();
            let stats = report::write_sweep(&results, &laws, out, &command_line())
                .with_context(|| format!("writing {}", out.display()))?;
            for s in &stats {
                eprintln!(
                    "  {:<14} hold {:<3} collisions {:>3}, rolled max {:.3} m, feasible |stop error| p95 {:.3} m max {:.3} m, jerk beyond pattern p95 {:.2} m/s^3",
                    s.law,
                    if s.hold { "on" } else { "off" },
                    s.collisions,
                    s.rolled_after_stop_max_m,
                    s.stop_error_abs_m.1,
                    s.stop_error_abs_m.2,
                    s.jerk_beyond_pattern_mps3.1
                );
            }
            eprintln!("report: {}", out.join("REPORT.md").display());
        }
    }
    Ok(())
}
