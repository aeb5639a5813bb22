//! The identification's report: REPORT.md (the figures with their 95 %
//! intervals, how they were found), summary.json, `brake.toml` (the
//! configuration snippet `check-config` accepts), and the figures of the
//! measured against the fitted response, in time and as the
//! current-to-pressure loop with its two branches.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;

use super::decel::DecelFit;
use super::fit::{Fit, Run, predict};
use super::{NOMINAL_LAG_S, SHIPPED_PREVIEW_S};
use crate::experiment::plot::{Line, Panel, figure};

/// What the controller's configuration gets from a fit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Snippet {
    /// `[controller.brake] mpa_per_a`.
    pub mpa_per_a: f64,
    /// `[controller.brake] i_threshold_a`: the rising branch's threshold.
    pub i_threshold_a: f64,
    /// `[controller.brake] hysteresis_a`.
    pub hysteresis_a: f64,
    /// `[controller] ff_preview_s`.
    pub ff_preview_s: f64,
    /// `[controller.brake] decel_per_mpa` and `decel_off_mps2`, when the
    /// logs had stops to fit them from.
    pub decel: Option<(f64, f64)>,
}

/// The shipped prior of the deceleration per MPa against the nominal car's
/// (0.6 against 0.98): the prior is the weakest brake expected, so that
/// before the estimator has data the feedforward errs on the firm side.
/// A fitted car's prior keeps that share of what was measured.
pub const PRIOR_SHARE: f64 = 0.6 / 0.98;

impl Snippet {
    /// From a fit (and the car side's, if any), within the ranges the
    /// configuration allows.
    pub fn of(f: &Fit, car: Option<&DecelFit>) -> Self {
        let s = &f.shape;
        let lag = s.dead_time_s + s.tau_rise_s;
        Self {
            mpa_per_a: (f.gain_pa_per_a * 1e-6).clamp(0.1, 100.0),
            i_threshold_a: (s.centre_a + s.width_a / 2.0).clamp(0.0, 2.0),
            hysteresis_a: s.width_a.clamp(0.0, 1.0),
            ff_preview_s: (SHIPPED_PREVIEW_S + lag - NOMINAL_LAG_S).clamp(0.0, 1.0),
            decel: car.map(|c| {
                (
                    (c.decel_per_mpa * PRIOR_SHARE).clamp(0.01, 20.0),
                    c.decel_off_mps2.clamp(-3.0, 3.0),
                )
            }),
        }
    }

    /// `cfg` with this snippet merged in, as felbrake.toml would have it.
    pub fn apply(&self, cfg: &mut controller::ControllerConfig) {
        cfg.brake.mpa_per_a = self.mpa_per_a;
        cfg.brake.i_threshold_a = self.i_threshold_a;
        cfg.brake.hysteresis_a = self.hysteresis_a;
        cfg.ff_preview_s = self.ff_preview_s;
        if let Some((b, c)) = self.decel {
            cfg.brake.decel_per_mpa = b;
            cfg.brake.decel_off_mps2 = c;
        }
    }

    /// As TOML for felbrake.toml.
    pub fn toml(&self, about: &str) -> String {
        format!(
            "# From felbrake-lab identify: {about}.\n\
             # Merge into felbrake.toml ([controller] and [controller.brake]).\n\
             [controller]\n\
             # The shipped 0.2 s plus this actuator's dead time and rise time\n\
             # constant beyond those of the actuator it was tuned on (0.11 s).\n\
             ff_preview_s = {:.3}\n\n\
             [controller.brake]\n\
             mpa_per_a = {:.3}\n\
             i_threshold_a = {:.3}\n\
             hysteresis_a = {:.3}\n{}",
            self.ff_preview_s,
            self.mpa_per_a,
            self.i_threshold_a,
            self.hysteresis_a,
            match self.decel {
                Some((b, c)) => format!(
                    "# The prior: 0.61 of the measured deceleration per MPa, the\n\
                     # shipped prior's share of the nominal car's (the estimator\n\
                     # finds the day's value within a few cycles of braking).\n\
                     decel_per_mpa = {b:.3}\n\
                     decel_off_mps2 = {c:.3}\n"
                ),
                None => String::new(),
            }
        )
    }
}

/// The fit in one line.
pub fn one_line(f: &Fit) -> String {
    let s = &f.shape;
    let c = &f.ci95;
    format!(
        "  dead time {:.1} +- {:.1} ms, rise {:.0} +- {:.0} ms, fall {:.0} +- {:.0} ms, \
         threshold {:.3} A, hysteresis {:.3} +- {:.3} A, gain {:.3} +- {:.3} MPa/A; RMS {:.1} kPa",
        s.dead_time_s * 1e3,
        c[3] * 1e3,
        s.tau_rise_s * 1e3,
        c[4] * 1e3,
        s.tau_fall_s * 1e3,
        c[5] * 1e3,
        s.centre_a + s.width_a / 2.0,
        s.width_a,
        c[1],
        f.gain_pa_per_a * 1e-6,
        c[2] * 1e-6,
        f.rms_pa * 1e-3
    )
}

/// Writes the report of `f` on `runs` (from `logs`) into `out`.
pub fn write(
    f: &Fit,
    car: Option<&DecelFit>,
    runs: &[Run],
    logs: &[PathBuf],
    out: &Path,
    took_s: f64,
) -> Result<()> {
    std::fs::create_dir_all(out)?;
    let snip = Snippet::of(f, car);
    let about = format!(
        "{} samples from {} log(s), RMS {:.1} kPa",
        f.samples,
        logs.len(),
        f.rms_pa * 1e-3
    );
    std::fs::write(out.join("brake.toml"), snip.toml(&about))?;
    let summary = serde_json::json!({ "fit": f, "car": car, "snippet": snip, "fit_s": took_s,
        "logs": logs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>() });
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    figures(f, runs, out)?;
    std::fs::write(out.join("REPORT.md"), markdown(f, car, &snip, logs, took_s))?;
    Ok(())
}

fn markdown(
    f: &Fit,
    car: Option<&DecelFit>,
    snip: &Snippet,
    logs: &[PathBuf],
    took_s: f64,
) -> String {
    let s = &f.shape;
    let c = &f.ci95;
    let mut m = String::new();
    let _ = writeln!(m, "# Brake identification\n");
    let _ = writeln!(
        m,
        "Fitted from {} pressure samples of {} log(s) in {:.1} s ({} evaluations of the model):\n",
        f.samples,
        logs.len(),
        took_s,
        f.evaluations
    );
    for l in logs {
        let _ = writeln!(m, "- `{}`", l.display());
    }
    let _ = writeln!(
        m,
        "\n| parameter | value | 95 % interval |\n| --- | --- | --- |"
    );
    let rows = [
        ("dead time, ms", s.dead_time_s * 1e3, c[3] * 1e3),
        (
            "time constant building pressure, ms",
            s.tau_rise_s * 1e3,
            c[4] * 1e3,
        ),
        (
            "time constant releasing pressure, ms",
            s.tau_fall_s * 1e3,
            c[5] * 1e3,
        ),
        ("dead band's centre, A", s.centre_a, c[0]),
        ("hysteresis (the loop's width), A", s.width_a, c[1]),
        ("static gain, MPa/A", f.gain_pa_per_a * 1e-6, c[2] * 1e-6),
    ];
    for (name, v, ci) in rows {
        let _ = writeln!(m, "| {name} | {v:.3} | +- {ci:.3} |");
    }
    let _ = writeln!(
        m,
        "| threshold on the rising branch (centre + width/2), A | {:.3} | |",
        s.centre_a + s.width_a / 2.0
    );
    let _ = writeln!(
        m,
        "\nResiduals: RMS {:.1} kPa, lag-1 autocorrelation {:.2} (the intervals are \
         widened by it: `sqrt((1 + rho) / (1 - rho))`).\n",
        f.rms_pa * 1e-3,
        f.rho
    );
    car_markdown(&mut m, car);
    let _ = writeln!(
        m,
        "## The configuration\n\n`brake.toml` beside this report (merge it into \
         felbrake.toml; `felbrake check-config` accepts it):\n\n```toml\n{}```\n",
        snip.toml("this fit")
    );
    let _ = writeln!(
        m,
        "## How\n\nThe model: the applied current (reconstructed from the commands \
         sent, with their ramps) delayed by the dead time, through a play operator of \
         the loop's width and the dead band, times the gain, through a first-order lag \
         with one time constant for building and one for releasing pressure. Least \
         squares on every pressure sample: the gain in closed form for each shape, the \
         five shape parameters by Nelder-Mead from four starts, restarted from the best. \
         The intervals come from the Jacobian at the optimum (`sigma^2 (J^T J)^-1`, \
         1.96 sigma).\n\n\
         ![response](response.png)\n\n![loop](loop.png)\n"
    );
    m
}

/// The car's side of the report: what the stops gave, or that there were
/// none.
fn car_markdown(m: &mut String, car: Option<&DecelFit>) {
    match car {
        Some(c) => {
            let _ = writeln!(
                m,
                "## The car\n\nFrom {} samples of {} stop(s) in the logs: deceleration per \
                 MPa **{:.3} +- {:.3} m/s^2**, with the brake off {:.3} m/s^2 (the median of \
                 the stops' offsets; each stop's road and load its own), RMS {:.3} m/s^2.\n",
                c.samples,
                c.offsets_mps2.len(),
                c.decel_per_mpa,
                c.decel_per_mpa_ci95,
                c.decel_off_mps2,
                c.rms_mps2
            );
        }
        None => {
            let _ = writeln!(
                m,
                "## The car\n\nThe logs have no stop to fit the deceleration per MPa from (an \
                 identification run stands still): `decel_per_mpa` and `decel_off_mps2` stay as \
                 configured; add the logs of a few ordinary stops.\n"
            );
        }
    }
}

fn figures(f: &Fit, runs: &[Run], out: &Path) -> Result<()> {
    crate::experiment::plot::init_font()?;
    let fitted = predict(f, runs);
    let mut k = 0;
    let (mut meas, mut model, mut resid, mut cur) = (vec![], vec![], vec![], vec![]);
    let (mut loop_meas, mut loop_fit) = (vec![], vec![]);
    let mut t_off = 0.0;
    for r in runs {
        let t0 = r.input.t0_s;
        for (t, p) in &r.samples {
            let x = t - t0 + t_off;
            let i = r
                .input
                .i_a
                .get(((t - t0) / super::model::DT_S) as usize)
                .copied()
                .unwrap_or(0.0);
            meas.push((x, p * 1e-6));
            model.push((x, fitted[k] * 1e-6));
            resid.push((x, (p - fitted[k]) * 1e-3));
            cur.push((x, i));
            loop_meas.push((i, p * 1e-6));
            loop_fit.push((i, fitted[k] * 1e-6));
            k += 1;
        }
        t_off += r.input.i_a.len() as f64 * super::model::DT_S;
    }
    let line = |label: &str, points: Vec<(f64, f64)>, color, dashed| Line {
        label: label.into(),
        points,
        color,
        dashed,
    };
    figure(
        &out.join("response"),
        "Brake pressure: measured against the fitted model",
        "time, s",
        &[
            Panel {
                y_label: "pressure, MPa".into(),
                lines: vec![
                    line("measured", meas, 0, false),
                    line("fitted", model, 1, false),
                ],
            },
            Panel {
                y_label: "applied current, A".into(),
                lines: vec![line("current", cur, 2, false)],
            },
            Panel {
                y_label: "residual, kPa".into(),
                lines: vec![line("measured - fitted", resid, 5, false)],
            },
        ],
    )?;
    figure(
        &out.join("loop"),
        "The current-to-pressure loop: rising and falling branches",
        "applied current, A",
        &[Panel {
            y_label: "pressure, MPa".into(),
            lines: vec![
                line("measured", loop_meas, 0, true),
                line("fitted", loop_fit, 1, true),
            ],
        }],
    )?;
    Ok(())
}
