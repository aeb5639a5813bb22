//! Identification proven on known plants: vplant's car with actuators
//! drawn (seeded) from the ranges a user's brake may have, each driven
//! through the identification program by the daemon's own loop on the
//! in-process bus, logged to MCAP as on the car, read back and fitted
//! exactly as `felbrake-lab identify` does; each fitted parameter against
//! the drawn one.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use vplant::actuator::ActuatorParams;
use vplant::rng::Rng;

use super::data;
use super::fit::{Fit, fit};

/// The ranges drawn from (issue 36): dead time, s; rise and fall time
/// constants, s; the dead band's centre, A; the loop's width, A; gain, Pa/A.
pub const RANGES: [(f64, f64); 6] = [
    (0.02, 0.10),
    (0.05, 0.30),
    (0.05, 0.30),
    (0.1, 0.5),
    (0.1, 0.5),
    (2.0e6, 4.5e6),
];

/// What is required of a fit: the dead time within 10 ms, the dead band's
/// centre and the width within 0.03 A, the time constants and the gain
/// within 10 %.
pub const DEAD_TIME_TOL_S: f64 = 0.010;
/// See [`DEAD_TIME_TOL_S`].
pub const CURRENT_TOL_A: f64 = 0.03;
/// See [`DEAD_TIME_TOL_S`].
pub const RELATIVE_TOL: f64 = 0.10;

/// The `k`-th actuator of `seed`.
pub fn draw(seed: u64, k: u64) -> ActuatorParams {
    let mut r = Rng::new(seed, 36_000 + k);
    let mut u = |(lo, hi): (f64, f64)| lo + (hi - lo) * r.uniform();
    ActuatorParams {
        dead_time_s: u(RANGES[0]),
        tau_rise_s: u(RANGES[1]),
        tau_fall_s: u(RANGES[2]),
        i_dead_a: u(RANGES[3]),
        hysteresis_a: u(RANGES[4]),
        gain_pa_per_a: u(RANGES[5]),
        ..ActuatorParams::default()
    }
}

/// One plant's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Trial {
    /// The drawn actuator.
    pub truth: ActuatorParams,
    /// The fit.
    pub fit: Fit,
    /// Errors: dead time, s; rise, fall (relative); centre, width, A;
    /// gain (relative).
    pub errors: [f64; 6],
    /// Every error within its tolerance.
    pub ok: bool,
    /// Length of the identification run, s.
    pub run_s: f64,
}

impl Trial {
    /// `fit` against the actuator `truth`.
    pub fn judge(truth: ActuatorParams, fit: Fit, run_s: f64) -> Self {
        let s = &fit.shape;
        let errors = [
            s.dead_time_s - truth.dead_time_s,
            s.tau_rise_s / truth.tau_rise_s - 1.0,
            s.tau_fall_s / truth.tau_fall_s - 1.0,
            s.centre_a - truth.i_dead_a,
            s.width_a - truth.hysteresis_a,
            fit.gain_pa_per_a / truth.gain_pa_per_a - 1.0,
        ];
        let tol = [
            DEAD_TIME_TOL_S,
            RELATIVE_TOL,
            RELATIVE_TOL,
            CURRENT_TOL_A,
            CURRENT_TOL_A,
            RELATIVE_TOL,
        ];
        let ok = errors.iter().zip(tol).all(|(e, t)| e.abs() <= t);
        Self {
            truth,
            fit,
            errors,
            ok,
            run_s,
        }
    }
}

/// The identification run of `actuator` through the daemon's loop, logged
/// in `dir` (as `identify-001.mcap`); the log's path.
pub fn log_run(actuator: ActuatorParams, dir: &std::path::Path) -> Result<std::path::PathBuf> {
    let mut sc = vplant::Scenario::builtin("identify")?;
    sc.actuator = actuator;
    let cfg = crate::lab_config(&sc, dir, dir.join("weights.json"));
    let text = toml::to_string(&cfg).context("the configuration as TOML")?;
    let bus = felbrake::run::BusChoice::in_process(vplant::SimBus::new(&sc, 0), false);
    let opts = felbrake::run::RunOptions {
        max_cycles: Some((sc.end.max_s * 10.0).ceil() as u64),
        log_prefix: Some("identify".into()),
        identify: true,
    };
    let r = felbrake::run::run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false)))?;
    r.log
        .iter()
        .flat_map(|l| l.files.iter())
        .next()
        .cloned()
        .context("the run wrote no log")
}

/// The identification run of `actuator`, logged in a temporary directory,
/// read back and fitted.
pub fn trial(actuator: ActuatorParams) -> Result<Trial> {
    let dir = tempfile::tempdir().context("a temporary directory for the log")?;
    let path = log_run(actuator, dir.path())?;
    let run = data::read(&path)?.context("the log has no commands or no pressure")?;
    let run_s = run.input.i_a.len() as f64 * super::model::DT_S;
    let f = fit(std::slice::from_ref(&run))?;
    Ok(Trial::judge(actuator, f, run_s))
}

/// The study: `plants` actuators of `seed`, on all cores; `tick` after each.
pub fn study(plants: u64, seed: u64, tick: impl Fn() + Sync) -> Result<Vec<Trial>> {
    use rayon::prelude::*;
    (0..plants)
        .into_par_iter()
        .map(|k| {
            let t = trial(draw(seed, k));
            tick();
            t
        })
        .collect()
}

/// Writes REPORT.md and summary.json of `trials` into `out`.
pub fn write(trials: &[Trial], seed: u64, out: &std::path::Path, command: &str) -> Result<()> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(out)?;
    let passed = trials.iter().filter(|t| t.ok).count();
    let names = [
        ("dead time", "ms", 1e3, DEAD_TIME_TOL_S * 1e3),
        ("rise time constant", "%", 100.0, RELATIVE_TOL * 100.0),
        ("fall time constant", "%", 100.0, RELATIVE_TOL * 100.0),
        ("dead band's centre", "A", 1.0, CURRENT_TOL_A),
        ("hysteresis", "A", 1.0, CURRENT_TOL_A),
        ("gain", "%", 100.0, RELATIVE_TOL * 100.0),
    ];
    let mut m = String::new();
    let _ = writeln!(
        m,
        "# Brake identification on known plants\n\n`{command}`\n\n\
         {} actuators drawn (seed {seed}) from the ranges: dead time 20-100 ms, \
         rise and fall time constants 50-300 ms, dead band's centre 0.1-0.5 A, \
         hysteresis 0.1-0.5 A, gain 2-4.5 MPa/A. Each runs the identification \
         program (`felbrake run --identify`: the car standing, armed) through the \
         daemon's own loop and logger on the in-process bus against vplant's car, \
         {:.0} s of commands each; the MCAP log is read back and fitted as \
         `felbrake-lab identify` does.\n\n\
         **{passed} of {} within every tolerance.**\n",
        trials.len(),
        trials.first().map_or(0.0, |t| t.run_s),
        trials.len()
    );
    let _ = writeln!(
        m,
        "| parameter | tolerance | largest error | mean abs error | within |\n| --- | --- | --- | --- | --- |"
    );
    let mut worst = [0.0_f64; 6];
    for (k, (name, unit, scale, tol)) in names.iter().enumerate() {
        let errs: Vec<f64> = trials.iter().map(|t| t.errors[k].abs() * scale).collect();
        worst[k] = errs.iter().copied().fold(0.0, f64::max);
        let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
        let within = errs.iter().filter(|e| **e <= *tol).count();
        let _ = writeln!(
            m,
            "| {name} | {tol:.3} {unit} | {:.3} {unit} | {mean:.3} {unit} | {within}/{} |",
            worst[k],
            errs.len()
        );
    }
    let fit_evals = trials.iter().map(|t| t.fit.evaluations).max().unwrap_or(0);
    let _ = writeln!(
        m,
        "\nThe dead time is fitted about 1 to 2 ms long: vplant's brake unit applies a \
         command at its next 1 ms step and its actuator's dead time is whole steps, \
         which the fit (whose delay is continuous) reads as part of the delay. At most \
         {fit_evals} model evaluations per fit.\n"
    );
    std::fs::write(out.join("REPORT.md"), m)?;
    let summary = serde_json::json!({
        "seed": seed, "plants": trials.len(), "passed": passed,
        "largest_errors": {"dead_time_ms": worst[0], "tau_rise_pct": worst[1],
            "tau_fall_pct": worst[2], "centre_a": worst[3], "hysteresis_a": worst[4],
            "gain_pct": worst[5]},
        "trials": trials,
    });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    Ok(())
}
