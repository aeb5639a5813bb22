//! Brake identification: the actuator's parameters fitted from the logs of
//! a drive (`felbrake-lab identify LOG.mcap… --out DIR`), with their
//! uncertainty, and the configuration they give the controller.
//!
//! What is fitted (see [`model`]): the dead time, the time constants of
//! building and releasing pressure, the dead band's centre and the
//! hysteresis loop's width (so the rising branch's threshold, the
//! controller's `i_threshold_a`), and the static gain, MPa per A. From
//! the measured brake pressure against the current felbrake commanded
//! ([`data`]); the best data is an identification run
//! (`felbrake run --identify`, [`controller::excite`]), but any log with
//! commands and pressure fits (ordinary stops excite less of the loop, and
//! the intervals say so). [`fit`] says how; [`proof`] shows it on known
//! plants. The car's side, the deceleration per MPa and with the brake
//! off, comes from the logs' ordinary stops ([`decel`]).

pub mod data;
pub mod decel;
pub mod fit;
pub mod model;
pub mod proof;
pub mod report;

use std::path::PathBuf;

/// Arguments of `felbrake-lab identify`.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// The logs to fit (MCAP, as felbrake writes them; an identification
    /// run's `felbrake run --identify`, or ordinary stops). All are fitted
    /// together.
    #[arg(required = true, value_name = "LOG.mcap")]
    pub logs: Vec<PathBuf>,
    /// Where to write REPORT.md, summary.json, brake.toml (the
    /// configuration snippet) and the figures.
    #[arg(long, default_value = "identify")]
    pub out: PathBuf,
}

/// The preview the shipped configuration gives the feedforward, s, and the
/// dead time plus rise time constant of the actuator it was tuned on
/// (vplant's nominal, 0.03 + 0.08 s): the preview keeps the same margin
/// over the actuator's lag, the rest of the loop's delay (the command's
/// ramp over a period, the measurement).
pub const SHIPPED_PREVIEW_S: f64 = 0.2;
/// See [`SHIPPED_PREVIEW_S`].
pub const NOMINAL_LAG_S: f64 = 0.11;

/// `felbrake-lab identify`.
pub fn run(a: &IdentifyArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut runs = Vec::new();
    let mut samples: Vec<decel::Sample> = Vec::new();
    for p in &a.logs {
        let logged = data::read_log(p)?;
        let first = samples.last().map_or(0, |s| s.stretch + 1);
        samples.extend(decel::samples_of(&logged.cycles, first));
        match logged.run {
            Some(r) => {
                eprintln!(
                    "  {}: {:.1} s of commands, {} pressure samples",
                    p.display(),
                    r.input.i_a.len() as f64 * model::DT_S,
                    r.samples.len()
                );
                runs.push(r);
            }
            None => eprintln!(
                "  {}: no brake commands or no pressure signal: left out",
                p.display()
            ),
        }
    }
    anyhow::ensure!(
        !runs.is_empty(),
        "none of the logs has brake commands and a pressure signal to fit \
         (a car without a calibrated pressure signal cannot be identified this way yet)"
    );
    let t0 = std::time::Instant::now();
    let f = fit::fit(&runs)?;
    let took_s = t0.elapsed().as_secs_f64();
    let car = decel::fit(&samples);
    report::write(&f, car.as_ref(), &runs, &a.logs, &a.out, took_s)
        .with_context(|| format!("writing {}", a.out.display()))?;
    eprintln!("{}", report::one_line(&f));
    match &car {
        Some(c) => eprintln!(
            "  deceleration per MPa {:.3} +- {:.3} m/s^2 from {} samples of {} stop(s), brake off {:.3} m/s^2",
            c.decel_per_mpa,
            c.decel_per_mpa_ci95,
            c.samples,
            c.offsets_mps2.len(),
            c.decel_off_mps2
        ),
        None => eprintln!(
            "  no stops in the logs to fit the deceleration per MPa from (an identification run stands still)"
        ),
    }
    eprintln!(
        "report: {}; configuration: {}",
        a.out.join("REPORT.md").display(),
        a.out.join("brake.toml").display()
    );
    Ok(())
}
