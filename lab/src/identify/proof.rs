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
    run_logged(&sc, dir, "identify", true)?
        .into_iter()
        .next()
        .context("the run wrote no log")
}

/// `sc` through the daemon's loop on the in-process bus, its own car's
/// controller settings and the shipped weights, logged in `dir` as
/// `PREFIX-001.mcap`, ...; the log's files.
fn run_logged(
    sc: &vplant::Scenario,
    dir: &std::path::Path,
    prefix: &str,
    identify: bool,
) -> Result<Vec<std::path::PathBuf>> {
    let cfg = crate::lab_config(sc, dir, dir.join("weights.json"));
    let text = toml::to_string(&cfg).context("the configuration as TOML")?;
    let bus = felbrake::run::BusChoice::in_process(vplant::SimBus::new(sc, 0), false);
    let opts = felbrake::run::RunOptions {
        max_cycles: Some((sc.end.max_s * 10.0).ceil() as u64),
        log_prefix: Some(prefix.into()),
        identify,
    };
    let r = felbrake::run::run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false)))?;
    Ok(r.log.map(|l| l.files).unwrap_or_default())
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

/// Writes REPORT.md and summary.json of `trials` and `cars` into `out`.
pub fn write(
    trials: &[Trial],
    cars: &[CarTrial],
    seed: u64,
    out: &std::path::Path,
    command: &str,
) -> Result<()> {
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
    car_section(&mut m, cars);
    std::fs::write(out.join("REPORT.md"), m)?;
    let summary = serde_json::json!({
        "cars": cars,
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

/// The car side on known cars: one ordinary stop (step 2, felbrake's
/// shipped weights) of a car drawn with 0 to 300 kg added, pads 0.75 to
/// 1.25 of nominal, a grade of -4 to +4 % and 20 to 50 km/h, logged by the
/// daemon's loop and fitted as `felbrake-lab identify` fits a user's logs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CarTrial {
    /// Added mass, kg.
    pub added_kg: f64,
    /// Pad friction relative to nominal.
    pub pad_mu: f64,
    /// Grade, %.
    pub grade_pct: f64,
    /// Speed at the start, km/h.
    pub v0_kph: f64,
    /// The car's deceleration per MPa, m/s^2.
    pub truth_decel_per_mpa: f64,
    /// The fit, if the stop gave one.
    pub fit: Option<super::decel::DecelFit>,
    /// Relative error of the fitted deceleration per MPa.
    pub error: f64,
}

/// The `k`-th car of `seed`, stopped once and fitted.
pub fn car_trial(seed: u64, k: u64) -> Result<CarTrial> {
    let mut r = Rng::new(seed, 37_000 + k);
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * r.uniform();
    let (added_kg, pad_mu, grade_pct, v0_kph) =
        (u(0.0, 300.0), u(0.75, 1.25), u(-4.0, 4.0), u(20.0, 50.0));
    let mut sc = vplant::Scenario::builtin("step2")?;
    sc.vehicle.added_mass_kg = added_kg;
    sc.vehicle.pad_mu_scale = pad_mu;
    sc.vehicle.v0_kph = v0_kph;
    sc.road.grade_pct = grade_pct;
    // A stop from 50 km/h needs more room than step 2's 45 m.
    sc.lead.distance_m = 45.0 * (v0_kph / 30.0).powi(2).max(1.0);
    sc.controller.plan_range_m = sc.lead.distance_m;
    sc.end.max_s = 40.0;
    let dir = tempfile::tempdir().context("a temporary directory for the log")?;
    let mut samples = Vec::new();
    for f in &run_logged(&sc, dir.path(), "stop", false)? {
        let first = samples
            .last()
            .map_or(0, |s: &super::decel::Sample| s.stretch + 1);
        let cycles = data::read_log(f)?.cycles;
        samples.extend(super::decel::samples_of(&cycles, first));
    }
    let v = &sc.vehicle;
    let truth = v.brake_gain_n_per_pa * v.pad_mu_scale * 1e6 / v.total_mass_kg();
    let fit = super::decel::fit(&samples);
    let error = fit
        .as_ref()
        .map_or(f64::INFINITY, |f| f.decel_per_mpa / truth - 1.0);
    Ok(CarTrial {
        added_kg,
        pad_mu,
        grade_pct,
        v0_kph,
        truth_decel_per_mpa: truth,
        fit,
        error,
    })
}

/// `cars` cars of `seed`, on all cores.
pub fn car_study(cars: u64, seed: u64, tick: impl Fn() + Sync) -> Result<Vec<CarTrial>> {
    use rayon::prelude::*;
    (0..cars)
        .into_par_iter()
        .map(|k| {
            let t = car_trial(seed, k);
            tick();
            t
        })
        .collect()
}

fn car_section(m: &mut String, cars: &[CarTrial]) {
    use std::fmt::Write as _;
    let fitted: Vec<&CarTrial> = cars.iter().filter(|c| c.fit.is_some()).collect();
    let within = fitted
        .iter()
        .filter(|c| c.error.abs() <= RELATIVE_TOL)
        .count();
    let worst = fitted.iter().map(|c| c.error.abs()).fold(0.0, f64::max);
    let mean = fitted.iter().map(|c| c.error.abs()).sum::<f64>() / fitted.len().max(1) as f64;
    let _ = writeln!(
        m,
        "## The car side: deceleration per MPa from ordinary stops\n\n\
         {} cars drawn (0-300 kg added, pads 0.75-1.25 of nominal, grade -4 to +4 %, \
         20-50 km/h), each stopped once behind a standing lead with the shipped weights \
         through the daemon's loop; the log's cycles fitted as `felbrake-lab identify` \
         does (`decel = b p + c` per stop; samples above 2 m/s, no pedal, jerk at most \
         3 m/s^3). {} stops gave a fit; the deceleration per MPa within 10 % on **{within} \
         of them**, the largest error {:.1} %, the mean {:.1} %. The interval is the \
         noise's; what the model leaves out (drag that changes with speed within a \
         stop, the wheels' lag) biases the fit by up to a few per cent beyond it.\n",
        cars.len(),
        fitted.len(),
        worst * 100.0,
        mean * 100.0
    );
    let _ = writeln!(
        m,
        "| added, kg | pads | grade, % | from, km/h | true b | fitted b | +- 95 % | error | samples |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for c in cars {
        match &c.fit {
            Some(f) => {
                let _ = writeln!(
                    m,
                    "| {:.0} | {:.2} | {:+.1} | {:.0} | {:.3} | {:.3} | {:.3} | {:+.1} % | {} |",
                    c.added_kg,
                    c.pad_mu,
                    c.grade_pct,
                    c.v0_kph,
                    c.truth_decel_per_mpa,
                    f.decel_per_mpa,
                    f.decel_per_mpa_ci95,
                    c.error * 100.0,
                    f.samples
                );
            }
            None => {
                let _ = writeln!(
                    m,
                    "| {:.0} | {:.2} | {:+.1} | {:.0} | {:.3} | no fit | | | |",
                    c.added_kg, c.pad_mu, c.grade_pct, c.v0_kph, c.truth_decel_per_mpa
                );
            }
        }
    }
}
