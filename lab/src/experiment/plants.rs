//! A sweep that varies the plant: the sweep's cars, roads and leads
//! ([`super::sweep_points`]), each with a brake actuator, wheel sensors and
//! a pressure signal drawn as a user's car may have them (issue 36): dead
//! time 0.02-0.10 s, rise and fall time constants 0.05-0.30 s, dead band
//! 0.1-0.5 A, hysteresis 0.1-0.5 A, gain 2-4.5 MPa/A, each wheel's scale
//! within +-5 %, and no pressure signal in a fifth of the points (the
//! vehicle profile then has none, as the Toyota's calibrated one is
//! missing). FEL with Holding on, felbrake's shipped weights, and two
//! configurations of the brake model:
//!
//! - `shipped`: the shipped `[controller.brake]` and preview, whatever the
//!   actuator;
//! - `identified`: what `felbrake-lab identify` gives from the plant's own
//!   identification run (`felbrake run --identify` against that plant
//!   through the daemon's loop, fitted from its log); a point without a
//!   pressure signal cannot be identified this way and keeps the shipped
//!   configuration.

use std::sync::Arc;

use anyhow::Result;
use can_defs::profile::{FELBRAKE_DBC, FELBRAKE_PROFILE, Sources, Vehicle};
use controller::{ControlLaw, ControllerConfig, Network};
use serde::Serialize;
use vplant::Scenario;
use vplant::actuator::ActuatorParams;

use super::{SweepPoint, SweepResult, feasible, sweep_points, sweep_run, sweep_scenario};

/// A point of the plant sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantPoint {
    /// The car, road and lead (its `feasible` judged with this actuator).
    pub base: SweepPoint,
    /// The brake actuator.
    pub actuator: ActuatorParams,
    /// Each wheel's scale (tyre radius against the nominal).
    pub wheel_scale: [f64; 4],
    /// The car has a calibrated brake pressure signal.
    pub pressure: bool,
}

/// The brake model's configuration a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BrakeConfig {
    /// The shipped configuration.
    Shipped,
    /// From the plant's identification run.
    Identified,
}

/// `n` points of `seed`: the sweep's `n` cars, roads and leads, each with
/// a plant drawn.
pub fn plant_points(n: usize, seed: u64) -> Vec<PlantPoint> {
    let mut rng = vplant::rng::Rng::new(seed, 78);
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
    let base_sc = Scenario::builtin("step2").ok();
    sweep_points(n, seed)
        .into_iter()
        .map(|base| {
            let actuator = ActuatorParams {
                dead_time_s: u(0.02, 0.10),
                tau_rise_s: u(0.05, 0.30),
                tau_fall_s: u(0.05, 0.30),
                i_dead_a: u(0.1, 0.5),
                hysteresis_a: u(0.1, 0.5),
                gain_pa_per_a: u(2.0e6, 4.5e6),
                ..ActuatorParams::default()
            };
            let wheel_scale = [u(0.95, 1.05), u(0.95, 1.05), u(0.95, 1.05), u(0.95, 1.05)];
            let pressure = u(0.0, 1.0) >= 0.2;
            let mut p = PlantPoint {
                base,
                actuator,
                wheel_scale,
                pressure,
            };
            if let Some(b) = &base_sc {
                p.base.feasible = feasible(&plant_scenario(b, &p));
            }
            p
        })
        .collect()
}

/// The scenario of a point: the sweep's, with the plant's actuator and
/// wheels.
pub fn plant_scenario(base: &Scenario, p: &PlantPoint) -> Scenario {
    let mut sc = sweep_scenario(base, &p.base);
    sc.actuator = p.actuator;
    sc.sensors.wheel_scale = p.wheel_scale;
    sc
}

/// felbrake's own message set without its brake pressure signal.
pub fn without_pressure() -> Result<Arc<Vehicle>> {
    let start = FELBRAKE_PROFILE
        .find("[brake_pressure]")
        .ok_or_else(|| anyhow::anyhow!("the built-in profile has no [brake_pressure]"))?;
    let end = FELBRAKE_PROFILE[start..]
        .find("\n[")
        .map_or(FELBRAKE_PROFILE.len(), |e| start + e + 1);
    let text = format!("{}{}", &FELBRAKE_PROFILE[..start], &FELBRAKE_PROFILE[end..]);
    Ok(Arc::new(Vehicle::from_sources(Sources {
        profile_name: "felbrake without brake pressure".into(),
        profile: text,
        dbcs: vec![("felbrake.dbc".into(), FELBRAKE_DBC.into())],
    })?))
}

/// The controller configuration identification gives for `actuator`: its
/// identification run through the daemon's loop, fitted from the log.
pub fn identified_config(
    shipped: ControllerConfig,
    actuator: ActuatorParams,
) -> Result<ControllerConfig> {
    let dir = tempfile::tempdir()?;
    let path = crate::identify::proof::log_run(actuator, dir.path())?;
    let run = crate::identify::data::read(&path)?
        .ok_or_else(|| anyhow::anyhow!("the identification run logged no pressure"))?;
    let fit = crate::identify::fit::fit(std::slice::from_ref(&run))?;
    let mut c = shipped;
    crate::identify::report::Snippet::of(&fit, None).apply(&mut c);
    Ok(c)
}

/// One run's result.
#[derive(Debug, Clone, Serialize)]
pub struct PlantResult {
    /// The plant.
    pub plant: PlantPoint,
    /// The brake configuration.
    pub config: BrakeConfig,
    /// The run.
    pub result: SweepResult,
}

/// Every point with every configuration in `configs`, FEL with Holding
/// on, in parallel; `tick` after each run.
pub fn study(
    points: &[PlantPoint],
    configs: &[BrakeConfig],
    w_fel: Network,
    tick: impl Fn() + Sync,
) -> Result<Vec<PlantResult>> {
    use rayon::prelude::*;
    let base = Scenario::builtin("step2")?;
    let no_pressure = without_pressure()?;
    let jobs: Vec<(PlantPoint, BrakeConfig)> = points
        .iter()
        .flat_map(|p| configs.iter().map(move |c| (*p, *c)))
        .collect();
    jobs.par_iter()
        .map(|&(plant, config)| {
            let mut sc = super::with_law(&plant_scenario(&base, &plant), ControlLaw::Fel, true);
            sc.controller.hold_enabled = true;
            if config == BrakeConfig::Identified && plant.pressure {
                sc.controller = identified_config(sc.controller, plant.actuator)?;
            }
            let vehicle = (!plant.pressure).then(|| Arc::clone(&no_pressure));
            let result = sweep_run(&sc, plant.base, w_fel, vehicle);
            tick();
            Ok(PlantResult {
                plant,
                config,
                result,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_profile_without_pressure_reads_none() {
        let v = without_pressure().unwrap();
        assert!(
            v.inputs_of(can_defs::profile::InputKind::BrakePressure)
                .next()
                .is_none()
        );
        assert!(
            v.inputs_of(can_defs::profile::InputKind::WheelSpeeds)
                .next()
                .is_some()
        );
    }

    #[test]
    fn the_draws_cover_the_ranges() {
        let pts = plant_points(200, 1);
        let no_p = pts.iter().filter(|p| !p.pressure).count();
        assert!((25..=55).contains(&no_p), "{no_p} of 200 without pressure");
        assert!(pts.iter().all(|p| {
            let a = p.actuator;
            (0.02..=0.10).contains(&a.dead_time_s)
                && (0.1..=0.5).contains(&a.i_dead_a)
                && (2.0e6..=4.5e6).contains(&a.gain_pa_per_a)
                && p.wheel_scale.iter().all(|s| (0.95..=1.05).contains(s))
        }));
    }
}

/// The figures of one configuration, over a subset of the runs.
#[derive(Debug, Clone, Serialize)]
pub struct PlantStats {
    /// The configuration.
    pub config: BrakeConfig,
    /// Which runs: "all", "with pressure", "without pressure".
    pub subset: String,
    /// The sweep's figures of those runs.
    pub stats: super::report::SweepStats,
}

/// The stats of every configuration, over all runs and by pressure signal.
pub fn stats(results: &[PlantResult]) -> Vec<PlantStats> {
    let mut out = Vec::new();
    for config in [BrakeConfig::Shipped, BrakeConfig::Identified] {
        for (subset, keep) in [
            ("all", None),
            ("with pressure", Some(true)),
            ("without pressure", Some(false)),
        ] {
            let rs: Vec<SweepResult> = results
                .iter()
                .filter(|r| r.config == config && keep.is_none_or(|k| r.plant.pressure == k))
                .map(|r| r.result.clone())
                .collect();
            if rs.is_empty() {
                continue;
            }
            if let Some(s) = super::report::sweep_stats(&rs, &[ControlLaw::Fel])
                .into_iter()
                .find(|s| s.hold)
            {
                out.push(PlantStats {
                    config,
                    subset: subset.into(),
                    stats: s,
                });
            }
        }
    }
    out
}

/// Writes REPORT.md and summary.json of the plant sweep into `dir`.
pub fn write(results: &[PlantResult], dir: &std::path::Path, command: &str) -> Result<()> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(dir)?;
    let st = stats(results);
    let points = results
        .iter()
        .filter(|r| r.config == BrakeConfig::Shipped)
        .count();
    let feasible = results
        .iter()
        .filter(|r| r.config == BrakeConfig::Shipped && r.plant.base.feasible)
        .count();
    let mut m = String::new();
    let _ = writeln!(
        m,
        "# The sweep over plants\n\n`{command}`\n\n\
         {points} points ({feasible} feasible): the sweep's cars, roads and leads, each with \
         a brake actuator drawn (dead time 20-100 ms, rise and fall time constants \
         50-300 ms, dead band 0.1-0.5 A, hysteresis 0.1-0.5 A, gain 2-4.5 MPa/A), each \
         wheel's scale within +-5 %, and no pressure signal in a fifth of them. FEL, \
         Holding on, the shipped weights. `shipped`: the shipped brake model and preview; \
         `identified`: what `felbrake-lab identify` fits from the plant's own \
         identification run (points without a pressure signal keep the shipped).\n\n\
         Figures over the feasible points; the jerk beyond the sweep's reference (the \
         larger of the pattern's and, behind a braking lead, the least jerk at 0.2 s).\n"
    );
    let _ = writeln!(
        m,
        "| configuration | runs | collisions | rolled max, m | \\|stop error\\| p50 / p95 / max, m | jerk beyond reference p95 / max, m/s^3 | 10 ms peak jerk p95, m/s^3 | not stopped |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for p in &st {
        let s = &p.stats;
        let e = s.stop_error_abs_m;
        let j = s
            .least_jerk_braking
            .iter()
            .find(|b| (b.reaction_s - 0.2).abs() < 1e-9)
            .map_or((f64::NAN, f64::NAN, f64::NAN), |b| b.jerk_beyond_mps3);
        let _ = writeln!(
            m,
            "| {:?}, {} | {} ({} feasible) | {} ({} feasible) | {:.3} | {:.3} / {:.3} / {:.3} | {:.2} / {:.2} | {:.2} | {} |",
            p.config,
            p.subset,
            s.runs,
            s.feasible,
            s.collisions,
            s.collisions_feasible,
            s.rolled_after_stop_max_m,
            e.0,
            e.1,
            e.2,
            j.1,
            j.2,
            s.peak_jerk_10ms_mps3.1,
            s.not_stopped_feasible
        );
    }
    let _ = writeln!(
        m,
        "\nTargets (issue 36), feasible points: shipped, 0 collisions, roll <= 0.05 m, \
         |stop error| p95 <= 0.10 m and max <= 0.25 m; identified, |stop error| p95 <= \
         0.05 m, jerk beyond the reference p95 <= 0.3 and max <= 1.0 m/s^3, 10 ms peak \
         jerk p95 <= 6 m/s^3.\n"
    );
    worst_runs(&mut m, results);
    std::fs::write(dir.join("REPORT.md"), m)?;
    let summary = serde_json::json!({ "stats": st, "runs": results.len() });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    Ok(())
}

/// The ten feasible runs with the largest stop errors, as a table, for a
/// reader to rerun.
fn worst_runs(m: &mut String, results: &[PlantResult]) {
    use std::fmt::Write as _;
    let mut worst: Vec<&PlantResult> = results.iter().filter(|r| r.plant.base.feasible).collect();
    worst.sort_by(|a, b| {
        b.result
            .metrics
            .stop_error_m
            .abs()
            .total_cmp(&a.result.metrics.stop_error_m.abs())
    });
    let _ = writeln!(
        m,
        "## The ten largest stop errors\n\n| config | stop error, m | dead time, ms | rise, ms | fall, ms | dead band, A | hysteresis, A | gain, MPa/A | pressure | grade, % | from, km/h | lead |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for r in worst.iter().take(10) {
        let a = &r.plant.actuator;
        let b = &r.plant.base;
        let _ = writeln!(
            m,
            "| {:?} | {:+.3} | {:.0} | {:.0} | {:.0} | {:.2} | {:.2} | {:.2} | {} | {:+.1} | {:.0} | {} |",
            r.config,
            r.result.metrics.stop_error_m,
            a.dead_time_s * 1e3,
            a.tau_rise_s * 1e3,
            a.tau_fall_s * 1e3,
            a.i_dead_a,
            a.hysteresis_a,
            a.gain_pa_per_a * 1e-6,
            if r.plant.pressure { "yes" } else { "no" },
            b.grade_pct,
            b.v0_kph,
            b.lead_decel_mps2
                .map_or("standing".to_string(), |d| format!("brakes {d:.1} m/s^2"))
        );
    }
}
