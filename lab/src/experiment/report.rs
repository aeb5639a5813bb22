//! `summary.json`, `REPORT.md` and the figures of the experiments, and the
//! paper's qualitative claims checked against our results.

use std::fmt::Write as _;
use std::path::Path;

use controller::ControlLaw;
use serde::Serialize;

use super::plot::{Line, Panel, PlotError, figure};
use super::{
    LEAD_BRAKE_AT_S, LEAD_HEADWAY_S, LEAD_REACTION_S, Mode, PaperResults, SweepResult, Trial,
    quantiles,
};

/// A claim of the paper, and whether our run bears it out.
#[derive(Debug, Clone, Serialize)]
pub struct Claim {
    /// What the paper says.
    pub paper: String,
    /// What we measured.
    pub ours: String,
    /// Our result agrees.
    pub holds: bool,
}

fn fel<'a>(
    r: &'a PaperResults,
    mode: Mode,
    exp: &'a str,
    scenario: &'a str,
    learning: bool,
) -> Option<&'a Trial> {
    r.find(mode, exp, "FEL")
        .find(|t| t.scenario == scenario && t.learning == learning)
}

/// The paper's qualitative claims (section 3), each with our figures, for
/// FEL as the paper has it (the sensor reading at face value).
pub fn claims(r: &PaperResults) -> Vec<Claim> {
    let p = Mode::Paper;
    let mut out = Vec::new();
    let step1: Vec<&Trial> = r.find(p, "step1", "FEL").collect();
    if let (Some(first), Some(last)) = (step1.first(), step1.last()) {
        let tail: Vec<f64> = step1
            .iter()
            .rev()
            .take(5)
            .map(|t| t.metrics.rms_v_error_mps)
            .collect();
        let spread = tail.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - tail.iter().cloned().fold(f64::INFINITY, f64::min);
        let (e1, en) = (first.metrics.rms_v_error_mps, last.metrics.rms_v_error_mps);
        out.push(Claim {
            paper: format!("Step 1: the velocity error converges over {} trials", step1.len()),
            ours: format!(
                "RMS velocity error {e1:.3} m/s in trial 1, {en:.3} m/s in trial {}; the last 5 trials within {spread:.3} m/s",
                step1.len()
            ),
            holds: en < 0.5 * e1 && spread < 0.1 * e1.max(en) + 0.01,
        });
        let (f1, fnn) = (first.metrics.feedback_share, last.metrics.feedback_share);
        out.push(Claim {
            paper: "Step 1: the feedback share of the command falls towards zero".into(),
            ours: format!(
                "feedback share {f1:.3} in trial 1, {fnn:.3} in trial {}",
                step1.len()
            ),
            holds: fnn < 0.6 * f1,
        });
    }
    if let Some(t) = fel(r, p, "step2", "step2", true) {
        let m = &t.metrics;
        out.push(Claim {
            paper: "Step 2 (full stop, eta 0.005): the first trial completes correctly".into(),
            ours: format!(
                "trial 1: {}, stop error {:+.3} m, closest gap {:.2} m, RMS velocity error {:.3} m/s",
                if m.stopped { "stopped" } else { "did not stop" },
                m.stop_error_m,
                m.min_gap_m,
                m.rms_v_error_mps
            ),
            holds: m.stopped && m.stop_error_m.abs() < 1.5 && m.min_gap_m > 0.0,
        });
    }
    for sc in ["gen_20kph_0.2g", "gen_30kph_0.15g"] {
        if let Some(t) = fel(r, p, "generalisation", sc, false) {
            let m = &t.metrics;
            out.push(Claim {
                paper: format!(
                    "Generalisation, learning off ({sc}): good control without further learning"
                ),
                ours: format!(
                    "{}, stop error {:+.3} m, RMS velocity error {:.3} m/s",
                    if m.stopped { "stopped" } else { "did not stop" },
                    m.stop_error_m,
                    m.rms_v_error_mps
                ),
                holds: m.stopped
                    && m.min_gap_m > 0.0
                    && m.stop_error_m.abs() < 1.5
                    && m.rms_v_error_mps < 0.5,
            });
        }
    }
    if let (Some(on), Some(off)) = (
        fel(r, p, "adaptation", "mass_plus200", true),
        fel(r, p, "adaptation", "mass_plus200", false),
    ) {
        out.push(Claim {
            paper: "+200 kg: with learning on the controller adapts to the heavier car (stops closer to the target than with learning off)".into(),
            ours: format!(
                "learning on: stop error {:+.3} m, RMS {:.3} m/s; off: {:+.3} m, RMS {:.3} m/s",
                on.metrics.stop_error_m, on.metrics.rms_v_error_mps, off.metrics.stop_error_m, off.metrics.rms_v_error_mps
            ),
            holds: on.metrics.stopped
                && on.metrics.min_gap_m > 0.0
                && on.metrics.stop_error_m.abs() <= off.metrics.stop_error_m.abs() + 0.05,
        });
    }
    if let Some(off) = fel(r, p, "adaptation", "downgrade3", false) {
        let v = off.metrics.final_speed_mps * 3.6;
        out.push(Claim {
            paper: "3 % downgrade, learning off: the car never stops and creeps at about 3 km/h"
                .into(),
            ours: format!(
                "{} at the end, final speed {v:.2} km/h",
                if off.metrics.stopped {
                    "stopped"
                } else {
                    "moving"
                }
            ),
            holds: !off.metrics.stopped && (1.0..6.0).contains(&v),
        });
    }
    if let Some(on) = fel(r, p, "adaptation", "downgrade3", true) {
        out.push(Claim {
            paper: "3 % downgrade, learning on: the car stops".into(),
            ours: format!(
                "{}, stop error {:+.3} m",
                if on.metrics.stopped {
                    "stopped"
                } else {
                    "did not stop"
                },
                on.metrics.stop_error_m
            ),
            holds: on.metrics.stopped && on.metrics.min_gap_m > 0.0,
        });
    }
    out
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:.2}"))
}

fn trial_row(t: &Trial) -> String {
    let m = &t.metrics;
    format!(
        "| {} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {:+.3} | {:.2} | {:.2} | {:.2} | {} | {:.3} |",
        t.mode.name(),
        t.experiment,
        t.scenario,
        t.law.name(),
        if t.learning { "on" } else { "off" },
        t.trial,
        m.rms_v_error_mps,
        m.max_v_error_mps,
        m.stop_error_m,
        m.final_speed_mps * 3.6,
        m.peak_decel_mps2,
        m.peak_jerk_mps3,
        opt(m.time_to_stop_s),
        m.feedback_share
    )
}

const TRIAL_HEADER: &str = "| mode | experiment | scenario | law | learning | trial | RMS v error, m/s | max v error, m/s | stop error, m | final speed, km/h | peak decel, m/s² | peak jerk, m/s³ | time to stop, s | feedback share |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";

fn series_line(
    t: &Trial,
    f: impl Fn(&super::Series) -> Vec<(f64, f64)>,
    label: &str,
    color: usize,
    dashed: bool,
) -> Line {
    Line {
        label: label.to_string(),
        points: f(&t.series),
        color,
        dashed,
    }
}

fn v_kph(s: &super::Series) -> Vec<(f64, f64)> {
    s.t_s
        .iter()
        .zip(&s.v_mps)
        .map(|(&t, &v)| (t, v * 3.6))
        .collect()
}

fn v_des_kph(s: &super::Series) -> Vec<(f64, f64)> {
    s.t_s
        .iter()
        .zip(&s.v_des_mps)
        .map(|(&t, &v)| (t, v * 3.6))
        .collect()
}

fn zip(t: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    t.iter().copied().zip(y.iter().copied()).collect()
}

/// The paper-like figures; returns their base names.
/// A figure written: its file name (no extension) and its caption.
type Fig = Option<(String, String)>;

/// The paper report's figures, written to `dir`: their names and captions.
fn paper_figures(r: &PaperResults, dir: &Path) -> Result<Vec<(String, String)>, PlotError> {
    let figs = [
        fig_step1(r, dir)?,
        fig_step2(r, dir)?,
        fig_generalisation(r, dir)?,
        fig_adaptation(r, dir)?,
        fig_learning_curve(r, dir)?,
        fig_learned_f(r, dir)?,
    ];
    Ok(figs.into_iter().flatten().collect())
}

/// The FEL trials of step 1 in the paper's controller.
fn step1_trials(r: &PaperResults) -> Vec<&Trial> {
    r.find(Mode::Paper, "step1", "FEL").collect()
}

/// Fig. 8: step 1, trials 1, 10 and 20.
fn fig_step1(r: &PaperResults, dir: &Path) -> Result<Fig, PlotError> {
    let step1 = step1_trials(r);
    let n = step1.len();
    let picks: Vec<&Trial> = [1, 10, 20]
        .iter()
        .filter_map(|&k| step1.iter().find(|t| t.trial == k.min(n as u32)).copied())
        .collect();
    let mut pressure = Vec::new();
    let mut velocity = Vec::new();
    let mut error = Vec::new();
    for (c, t) in picks.iter().enumerate() {
        let lab = format!("trial {}", t.trial);
        pressure.push(series_line(t, |s| zip(&s.t_s, &s.p_mpa), &lab, c, false));
        velocity.push(series_line(t, v_kph, &lab, c, false));
        error.push(series_line(
            t,
            |s| s.v_error().into_iter().map(|(t, e)| (t, e * 3.6)).collect(),
            &lab,
            c,
            false,
        ));
    }
    if let Some(t) = picks.last() {
        velocity.push(series_line(t, v_des_kph, "desired", 5, true));
    }
    let name = "fig8_step1";
    figure(
        &dir.join(name),
        "Step 1 (cf. paper Fig. 8): 30 to 5 km/h, torque held, learning over trials",
        "time, s",
        &[
            Panel {
                y_label: "brake pressure, MPa".into(),
                lines: pressure,
            },
            Panel {
                y_label: "velocity, km/h".into(),
                lines: velocity,
            },
            Panel {
                y_label: "velocity error, km/h".into(),
                lines: error,
            },
        ],
    )?;
    Ok(Some((name.into(), "Step 1, trials 1, 10 and 20: brake pressure, velocity against the desired pattern, velocity error".into())))
}

/// Fig. 9: step 2 in both controllers and the baselines.
fn fig_step2(r: &PaperResults, dir: &Path) -> Result<Fig, PlotError> {
    if let Some(t) = fel(r, Mode::Paper, "step2", "step2", true) {
        let name = "fig9_step2";
        let v =
            |s: &super::Series| zip(&s.t_s, &s.v_mps.iter().map(|v| v * 3.6).collect::<Vec<_>>());
        let vd = v_des_kph;
        let mut baselines = vec![
            series_line(t, v, "FEL (paper)", 0, false),
            series_line(t, vd, "desired", 5, true),
        ];
        if let Some(f) = fel(r, Mode::Felbrake, "step2", "step2", true) {
            baselines.push(series_line(f, v, "FEL (felbrake)", 3, false));
        }
        for (c, law) in [(1, "feedback only"), (2, "PID")] {
            if let Some(b) = r.find(Mode::Felbrake, "step2", law).next() {
                baselines.push(series_line(b, v, law, c, false));
            }
        }
        figure(
            &dir.join(name),
            "Step 2 (cf. paper Fig. 9): full stop, clutch out, first trial",
            "time, s",
            &[
                Panel {
                    y_label: "brake pressure, MPa".into(),
                    lines: vec![series_line(t, |s| zip(&s.t_s, &s.p_mpa), "FEL", 0, false)],
                },
                Panel {
                    y_label: "velocity, km/h".into(),
                    lines: baselines,
                },
                Panel {
                    y_label: "current, A".into(),
                    lines: vec![
                        series_line(t, |s| zip(&s.t_s, &s.i_ff_a), "I_ff (network)", 2, false),
                        series_line(t, |s| zip(&s.t_s, &s.i_fb_a), "I_fb (feedback)", 1, false),
                        series_line(t, |s| zip(&s.t_s, &s.i_cmd_a), "I_cmd", 0, false),
                    ],
                },
            ],
        )?;
        return Ok(Some((name.into(), "Step 2: brake pressure; velocity of FEL and the baselines against the pattern; feedforward and feedback currents".into())));
    }
    Ok(None)
}

/// Fig. 10: generalisation with learning off.
fn fig_generalisation(r: &PaperResults, dir: &Path) -> Result<Fig, PlotError> {
    let mut panels = Vec::new();
    for sc in ["gen_20kph_0.2g", "gen_30kph_0.15g"] {
        if let Some(t) = fel(r, Mode::Paper, "generalisation", sc, false) {
            panels.push(Panel {
                y_label: format!("{sc}, km/h"),
                lines: vec![
                    series_line(t, v_kph, "velocity", 0, false),
                    series_line(t, v_des_kph, "desired", 5, true),
                ],
            });
        }
    }
    if !panels.is_empty() {
        let name = "fig10_generalisation";
        figure(
            &dir.join(name),
            "Generalisation, learning off (cf. paper Fig. 10)",
            "time, s",
            &panels,
        )?;
        return Ok(Some((
            name.into(),
            "Generalisation with learning off: 20 km/h at 0.2 G and 30 km/h at 0.15 G".into(),
        )));
    }
    Ok(None)
}

/// Fig. 11: adaptation, learning on against off.
fn fig_adaptation(r: &PaperResults, dir: &Path) -> Result<Fig, PlotError> {
    let mut panels = Vec::new();
    for sc in ["downgrade3", "mass_plus200"] {
        let mut lines = Vec::new();
        for (c, learning) in [(0, true), (1, false)] {
            if let Some(t) = fel(r, Mode::Paper, "adaptation", sc, learning) {
                let lab = format!("learning {}", if learning { "on" } else { "off" });
                lines.push(series_line(t, v_kph, &lab, c, false));
            }
        }
        if let Some(t) = fel(r, Mode::Paper, "adaptation", sc, true) {
            lines.push(series_line(t, v_des_kph, "desired", 5, true));
        }
        panels.push(Panel {
            y_label: format!("{sc}, km/h"),
            lines,
        });
    }
    let name = "fig11_adaptation";
    figure(
        &dir.join(name),
        "Adaptation (cf. paper Fig. 11): learning on against off",
        "time, s",
        &panels,
    )?;
    Ok(Some((
        name.into(),
        "Adaptation: 3 % downgrade and +200 kg, learning on against off".into(),
    )))
}

/// Step 1's learning curve: RMS error and feedback share by trial.
fn fig_learning_curve(r: &PaperResults, dir: &Path) -> Result<Fig, PlotError> {
    let step1 = step1_trials(r);
    let rms: Vec<(f64, f64)> = step1
        .iter()
        .map(|t| (f64::from(t.trial), t.metrics.rms_v_error_mps))
        .collect();
    let fb: Vec<(f64, f64)> = step1
        .iter()
        .map(|t| (f64::from(t.trial), t.metrics.feedback_share))
        .collect();
    let name = "fig_learning_curve";
    figure(
        &dir.join(name),
        "Step 1: learning over the trials",
        "trial",
        &[
            Panel {
                y_label: "RMS velocity error, m/s".into(),
                lines: vec![Line {
                    label: "FEL".into(),
                    points: rms,
                    color: 0,
                    dashed: false,
                }],
            },
            Panel {
                y_label: "feedback share".into(),
                lines: vec![Line {
                    label: "FEL".into(),
                    points: fb,
                    color: 1,
                    dashed: false,
                }],
            },
        ],
    )?;
    Ok(Some((
        name.into(),
        "Step 1: RMS velocity error and feedback share of the command by trial".into(),
    )))
}

/// What the network learned after step 2, in both controllers.
fn fig_learned_f(r: &PaperResults, dir: &Path) -> Result<Fig, PlotError> {
    if let (Some(w), Some(wp)) = (r.weights_step2, r.paper_weights_step2) {
        let name = "fig_learned_f";
        figure(
            &dir.join(name),
            "What the network learned, after step 2",
            "V_d, km/h",
            &[
                Panel {
                    y_label: "felbrake: sigma F, A".into(),
                    lines: learned_f_lines(Mode::Felbrake, w),
                },
                Panel {
                    y_label: "as in the paper: F, A".into(),
                    lines: learned_f_lines(Mode::Paper, wp),
                },
            ],
        )?;
        return Ok(Some((
            name.into(),
            "The network's part of the command after step 2, against V_d, one line per G_d: in felbrake's \
             controller (on top of the brake model's inverse, scaled by sigma = G_d / g_norm) and as in the paper \
             (the whole feedforward)"
                .into(),
        )));
    }
    Ok(None)
}

/// G_d of the learned-F figure's lines, m/s^2.
const LEARNED_F_G_MPS2: [f64; 5] = [0.5, 1.0, 1.5, 2.0, 2.5];

/// The network's part of the command over V_d from 1 to 60 km/h, one line
/// per `LEARNED_F_G_MPS2`, for a mode's controller with weights `w`.
fn learned_f_lines(mode: Mode, w: controller::Network) -> Vec<Line> {
    let cfg = match mode {
        Mode::Paper => controller::ControllerConfig {
            gap_feedback: false,
            ..controller::ControllerConfig::default()
        },
        Mode::Felbrake => controller::ControllerConfig::default(),
    };
    let c = controller::Controller::with_network(cfg, w);
    LEARNED_F_G_MPS2
        .iter()
        .enumerate()
        .map(|(k, &g)| Line {
            label: format!("G_d {g} m/s²"),
            points: (1..=60)
                .map(|kph| {
                    let p = controller::pattern::PatternPoint {
                        v_mps: f64::from(kph) / 3.6,
                        a_mps2: g,
                        s_m: 0.0,
                    };
                    let share = if cfg.gap_feedback {
                        controller::law::feedforward_share(&cfg, &p)
                    } else {
                        1.0
                    };
                    (f64::from(kph), share * c.feedforward_a(&p))
                })
                .collect(),
            color: k,
            dashed: false,
        })
        .collect()
}

/// Writes `summary.json`, `REPORT.md` and the figures of the paper run.
pub fn write_paper(
    r: &PaperResults,
    dir: &Path,
    command: &str,
) -> Result<Vec<Claim>, std::io::Error> {
    std::fs::create_dir_all(dir)?;
    let claims = claims(r);
    let targets = learning_targets(r);
    let summary = serde_json::json!({ "felbrake_version": env!("CARGO_PKG_VERSION"), "pid_tuning": r.pid, "claims": claims, "learning_targets": targets, "trials": r.trials });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&summary).map_err(std::io::Error::other)?,
    )?;
    let figs = paper_figures(r, dir).map_err(std::io::Error::other)?;

    let mut md = String::new();
    md_intro(&mut md, command);
    md_claims(&mut md, &claims);
    md_step1(&mut md, r);
    md_baselines(&mut md, r);
    md_downgrade(&mut md, r);
    md_learning_targets(&mut md, &targets);
    md_trials(&mut md, r);
    md_figures(&mut md, &figs);
    md_differences(&mut md);
    std::fs::write(dir.join("REPORT.md"), md)?;
    Ok(claims)
}

/// The report's title and what made it.
fn md_intro(md: &mut String, command: &str) {
    let _ = writeln!(md, "# felbrake: the paper's experiments in simulation\n");
    let _ = writeln!(
        md,
        "Ohno et al., *Neural network control for automatic braking control system*, Neural Networks 7(8), 1994, section 3, \
         reproduced in felbrake's lockstep simulation (the vplant car, the controller every 100 ms, frames as bytes). \
         Generated by `{command}` (felbrake {}); every number below is in `summary.json`.\n",
        env!("CARGO_PKG_VERSION")
    );
}

/// The paper's claims against ours.
fn md_claims(md: &mut String, claims: &[Claim]) {
    let _ = writeln!(
        md,
        "## The paper's claims and ours\n\n| the paper | ours | agrees |\n|---|---|---|"
    );
    for c in claims {
        let _ = writeln!(
            md,
            "| {} | {} | {} |",
            c.paper,
            c.ours,
            if c.holds { "yes" } else { "**no**" }
        );
    }
}

/// Step 1's table, trial by trial.
fn md_step1(md: &mut String, r: &PaperResults) {
    let _ = writeln!(
        md,
        "\n## Step 1: learning over the trials (FEL, eta 0.001, weights uniform in [-1, 1])\n"
    );
    let _ = writeln!(
        md,
        "| trial | RMS v error, m/s | max v error, m/s | feedback share |\n|---|---|---|---|"
    );
    for t in r.find(Mode::Paper, "step1", "FEL") {
        let _ = writeln!(
            md,
            "| {} | {:.3} | {:.3} | {:.3} |",
            t.trial, t.metrics.rms_v_error_mps, t.metrics.max_v_error_mps, t.metrics.feedback_share
        );
    }
}

/// The last trial of `law` on `scenario` in `mode`, with learning as given
/// (any if `None`): the last of step 1's trials, the only one elsewhere.
fn last_trial<'a>(
    r: &'a PaperResults,
    mode: Mode,
    scenario: &str,
    law: &str,
    learning: Option<bool>,
) -> Option<&'a Trial> {
    r.trials
        .iter()
        .filter(|t| t.mode == mode && t.scenario == scenario && t.law.name() == law)
        .rfind(|t| learning.is_none_or(|l| t.learning == l))
}

/// FEL in both controllers against the baselines, scenario by scenario.
fn md_baselines(md: &mut String, r: &PaperResults) {
    let _ = writeln!(md, "\n## FEL against the baselines\n");
    let _ = writeln!(
        md,
        "Two versions of FEL run the paper's whole sequence: *as in the paper*, the wheel speed taken at face value (it reads 0 below \
         3 km/h) and the pattern planned once, and *felbrake's* controller (closed on the radar every cycle: the speed below the \
         cut-off from the closing speed, the pattern re-anchored to the measured distance, the feedforward the learned brake model's \
         inverse plus the network, a safety floor and Holding on evidence; `controller/src/plan.rs` and its neighbours). The claims \
         above are for the paper's version. \
         Feedback only is `K_p (V_v - V_d)` with the paper's K_p = 1 A/(m/s). The PID was tuned once, on the nominal car of step 2, \
         by a grid search over {} gain sets (cost: RMS velocity error + 0.5 |stop error|): K_p = {} A/(m/s), K_i = {} A/m, K_d = {} A/(m/s²); \
         then left alone on every other car and road. FEL starts generalisation and adaptation from its step-2 weights.\n",
        r.pid.tried, r.pid.kp, r.pid.ki, r.pid.kd
    );
    let _ = writeln!(
        md,
        "| scenario | FEL as in the paper: stop error, m \\| RMS, m/s | FEL, felbrake's controller | feedback only | PID |\n|---|---|---|---|---|"
    );
    for sc in [
        "step1",
        "step2",
        "gen_20kph_0.2g",
        "gen_30kph_0.15g",
        "mass_plus200",
        "downgrade3",
    ] {
        let pick = |mode, law, learning| last_trial(r, mode, sc, law, learning);
        let cell = |t: Option<&Trial>| match t {
            Some(t) if sc == "step1" => format!("(to 5 km/h) \\| {:.3}", t.metrics.rms_v_error_mps),
            Some(t) => format!(
                "{:+.3}{} \\| {:.3}",
                t.metrics.stop_error_m,
                if t.metrics.stopped { "" } else { " (moving)" },
                t.metrics.rms_v_error_mps
            ),
            None => "-".into(),
        };
        // FEL learns in step 1, 2 and adaptation; generalisation is with learning off.
        let fel_learning = if sc.starts_with("gen_") {
            Some(false)
        } else {
            Some(true)
        };
        let _ = writeln!(
            md,
            "| {sc} | {} | {} | {} | {} |",
            cell(pick(Mode::Paper, "FEL", fel_learning)),
            cell(pick(Mode::Felbrake, "FEL", fel_learning)),
            cell(pick(Mode::Felbrake, "feedback only", None)),
            cell(pick(Mode::Felbrake, "PID", None))
        );
    }
}

/// Why the two controllers differ on the downgrade with learning off.
fn md_downgrade(md: &mut String, r: &PaperResults) {
    if let (Some(pp), Some(fb)) = (
        fel(r, Mode::Paper, "adaptation", "downgrade3", false),
        fel(r, Mode::Felbrake, "adaptation", "downgrade3", false),
    ) {
        let _ = writeln!(
            md,
            "\nOn the 3 % downgrade with learning off, FEL as in the paper {} (final speed {:.2} km/h); with felbrake's controller it {} \
             (stop error {:+.3} m): below 3 km/h the paper's controller reads the car as stopped, so its feedback releases the brake and \
             learning lowers the feedforward there; felbrake measures the speed there by the radar's closing speed and keeps the loop \
             closed to rest.",
            if pp.metrics.stopped {
                "stops"
            } else {
                "does not stop"
            },
            pp.metrics.final_speed_mps * 3.6,
            if fb.metrics.stopped {
                "stops"
            } else {
                "does not stop"
            },
            fb.metrics.stop_error_m
        );
    }
}

/// The scenarios of issue 13's check on the paper's runs.
const TARGET_SCENARIOS: [&str; 5] = [
    "step2",
    "gen_20kph_0.2g",
    "gen_30kph_0.15g",
    "mass_plus200",
    "downgrade3",
];

/// Largest ratio of the 10 ms peak jerk, learning on against off, that
/// issue 13 allows.
const JERK_RATIO_MAX: f64 = 1.5;

/// One scenario of issue 13's check on the paper's runs, with felbrake's
/// controller: FEL learning on against off, and against the tuned PID.
#[derive(Debug, Clone, Serialize)]
pub struct LearningTarget {
    /// The scenario.
    pub scenario: String,
    /// 10 ms peak jerk with learning on, m/s^3.
    pub peak_jerk_on_mps3: f64,
    /// The same with learning off, m/s^3.
    pub peak_jerk_off_mps3: f64,
    /// RMS velocity error with learning on, m/s.
    pub rms_v_error_on_mps: f64,
    /// The same with learning off, m/s.
    pub rms_v_error_off_mps: f64,
    /// The tuned PID's RMS velocity error, m/s.
    pub rms_v_error_pid_mps: f64,
    /// The peak jerk with learning on is within [`JERK_RATIO_MAX`] times
    /// of learning off.
    pub jerk_holds: bool,
    /// The RMS velocity error with learning on is below the PID's.
    pub rms_holds: bool,
}

/// Issue 13's check for each of [`TARGET_SCENARIOS`] that has all three
/// runs.
pub fn learning_targets(r: &PaperResults) -> Vec<LearningTarget> {
    TARGET_SCENARIOS
        .iter()
        .filter_map(|&sc| {
            let pick = |law, learning| last_trial(r, Mode::Felbrake, sc, law, Some(learning));
            let (on, off, pid) = (pick("FEL", true)?, pick("FEL", false)?, pick("PID", false)?);
            let (on, off, pid) = (&on.metrics, &off.metrics, &pid.metrics);
            Some(LearningTarget {
                scenario: sc.into(),
                peak_jerk_on_mps3: on.peak_jerk_mps3,
                peak_jerk_off_mps3: off.peak_jerk_mps3,
                rms_v_error_on_mps: on.rms_v_error_mps,
                rms_v_error_off_mps: off.rms_v_error_mps,
                rms_v_error_pid_mps: pid.rms_v_error_mps,
                jerk_holds: on.peak_jerk_mps3 <= JERK_RATIO_MAX * off.peak_jerk_mps3,
                rms_holds: on.rms_v_error_mps < pid.rms_v_error_mps,
            })
        })
        .collect()
}

/// Issue 13's targets on the paper's scenarios: learning must not make the
/// stop rougher, and FEL must track better than the tuned PID.
fn md_learning_targets(md: &mut String, targets: &[LearningTarget]) {
    let _ = writeln!(
        md,
        "\n## Targets on the paper's scenarios (felbrake's controller)\n\n\
         Learning on against off, each from the same weights (step 2 from step 1's, the rest from step 2's; the runs the \
         paper's sequence has only one way are run the other way too, experiment \"{}\" in `summary.json`): the 10 ms peak \
         jerk with learning on within {JERK_RATIO_MAX} times of learning off, and the RMS velocity error with learning on below \
         the tuned PID's.\n\n\
         | scenario | 10 ms peak jerk, learning on, m/s³ | off | on / off | within {JERK_RATIO_MAX}x | RMS v error, learning on, m/s | off | PID | below the PID's |\n\
         |---|---|---|---|---|---|---|---|---|",
        super::COUNTERPART
    );
    let yes = |b: bool| if b { "met" } else { "**not met**" };
    for t in targets {
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} | {} | {:.3} | {:.3} | {:.3} | {} |",
            t.scenario,
            t.peak_jerk_on_mps3,
            t.peak_jerk_off_mps3,
            t.peak_jerk_on_mps3 / t.peak_jerk_off_mps3,
            yes(t.jerk_holds),
            t.rms_v_error_on_mps,
            t.rms_v_error_off_mps,
            t.rms_v_error_pid_mps,
            yes(t.rms_holds)
        );
    }
}

/// Every trial's row.
fn md_trials(md: &mut String, r: &PaperResults) {
    let _ = writeln!(
        md,
        "\n## Every trial\n\n{TRIAL_HEADER}{}",
        r.trials
            .iter()
            .map(trial_row)
            .collect::<Vec<_>>()
            .join("\n")
    );
}

/// The figures with their captions.
fn md_figures(md: &mut String, figs: &[(String, String)]) {
    let _ = writeln!(md, "\n## Figures\n");
    for (name, caption) in figs {
        let _ = writeln!(
            md,
            "**{caption}** ([SVG]({name}.svg))\n\n![{caption}]({name}.png)\n"
        );
    }
}

/// What differs from the paper's set-up.
fn md_differences(md: &mut String) {
    let _ = writeln!(
        md,
        "## How this differs from the paper\n\n\
         The car is vplant's model, not the paper's test vehicle: its brake actuator (hysteresis, dead band, 30 ms dead time, lag) \
         and its mass, drag and rolling resistance are plausible values, not the paper's measurements, so the figures compare in \
         shape, not in absolute value. The paper shows its results as plots; the \"paper\" column states what its text claims."
    );
}

/// A p50 / p95 / max triple as the report's tables write it.
fn p50_p95_max(q: (f64, f64, f64)) -> String {
    format!("{:.2} / {:.2} / {:.2}", q.0, q.1, q.2)
}

/// The jerk beyond the pattern's, behind standing and braking leads apart,
/// and behind braking leads against what the stop itself needs.
fn md_jerk_by_lead(md: &mut String, stats: &[SweepStats]) {
    let _ = writeln!(
        md,
        "## The jerk behind standing and behind braking leads (hold on)\n\n\
         Behind a braking lead the pattern as first planned is not the stop that has to be made: the lead's stop point comes \
         closer as it brakes. *What the stop needs* is the peak 1 s jerk of the minimum-jerk stop from the reaction the \
         feasibility check allows (0.5 s after the lead begins to brake, from the speed and acceleration the car has coasted to by \
         then: downhill with the clutch out it is gathering speed, which the 1 s jerk counts) to the target, as if where \
         the lead comes to rest were known exactly then (`needed_jerk_mps3` in summary.json): the paper's shape of stop. It is \
         not a bound: felbrake first plans about 0.2 s after a firm lead's onset, and the least-jerk stop of the next section \
         needs less. All figures m/s³, p50 / p95 / max over the feasible points.\n\n\
         | law | standing: beyond the pattern | braking: beyond the pattern | braking: what the stop needs beyond the pattern | \
         braking: beyond the larger of the two |\n|---|---|---|---|---|"
    );
    for s in stats.iter().filter(|s| s.hold) {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            s.law,
            p50_p95_max(s.jerk_beyond_pattern_standing_mps3),
            p50_p95_max(s.jerk_beyond_pattern_braking_mps3),
            p50_p95_max(s.needed_beyond_pattern_braking_mps3),
            p50_p95_max(s.jerk_beyond_needed_braking_mps3)
        );
    }
    let _ = writeln!(md);
}

/// Issue 13's target for the jerk beyond the pattern's own: p95 and max
/// over the feasible runs, m/s^3.
const JERK_BEYOND_P95_MPS3: f64 = 0.3;
const JERK_BEYOND_MAX_MPS3: f64 = 1.0;

/// The reaction whose least jerk the sweep's jerk figure shows, s.
const FIGURE_REACTION_S: f64 = 0.2;

/// Behind braking leads, how many runs the least jerk alone puts beyond
/// the target, for one reaction of [`super::LEAST_JERK_REACTIONS_S`].
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LeastJerkBound {
    /// Reaction after the lead begins to brake, s.
    pub reaction_s: f64,
    /// least_jerk - pattern_jerk, p50, p95, max, m/s^3.
    pub beyond_pattern_mps3: (f64, f64, f64),
    /// Runs with least_jerk - pattern_jerk above the target's p95 figure.
    pub over_p95_target: usize,
    /// Runs with least_jerk - pattern_jerk above the target's max figure.
    pub over_max_target: usize,
    /// The same figure over every feasible run, those behind standing
    /// leads at 0 (following the pattern exactly costs its own jerk): what
    /// the braking leads alone leave for the target's figures, p50, p95,
    /// max, m/s^3.
    pub all_runs_beyond_pattern_mps3: (f64, f64, f64),
    /// This law's jerk beyond the larger of the pattern's own and, behind a
    /// braking lead, this least jerk, over every feasible run: the target's
    /// figure with the stop's least jerk as a floor under its reference
    /// (no stop to the target needs less), p50, p95, max, m/s^3. Where no
    /// least-jerk stop reaches the target, the pattern's alone.
    pub jerk_beyond_mps3: (f64, f64, f64),
    /// Feasible runs more than the target's p95 and max figures beyond it.
    pub jerk_beyond_over_targets: (usize, usize),
}

/// The least jerk at reaction `k` of [`super::LEAST_JERK_REACTIONS_S`]
/// beyond the pattern's own: 0 behind a standing lead, NaN behind a braking
/// lead with no stop to the target, m/s^3.
fn least_beyond_pattern_mps3(r: &SweepResult, k: usize) -> f64 {
    if r.point.lead_decel_mps2.is_none() {
        return 0.0;
    }
    r.metrics
        .least_jerk_mps3
        .map_or(f64::NAN, |l| l[k] - r.metrics.pattern_jerk_mps3)
}

/// A run's jerk beyond the pattern in three parts that add up to it, m/s^3:
/// what the stop itself needs beyond the pattern (behind a braking lead,
/// its least jerk at the reaction [`FIGURE_REACTION_S`], if more; 0 behind
/// a standing lead), what the controller's plan asks beyond that
/// (`plan_jerk_1s_mps3` against the larger of the two), and what the car
/// adds in following the plan. NaN behind a braking lead with no stop to
/// the target.
fn jerk_parts_mps3(r: &SweepResult) -> (f64, f64, f64) {
    let m = &r.metrics;
    let k = super::LEAST_JERK_REACTIONS_S
        .iter()
        .position(|&t| t == FIGURE_REACTION_S)
        .unwrap_or(0);
    // f64::max would take a NaN (no stop to the target) for 0.
    let least = least_beyond_pattern_mps3(r, k);
    let stop = if least.is_nan() {
        least
    } else {
        least.max(0.0)
    };
    let needs = m.pattern_jerk_mps3 + stop;
    (
        stop,
        m.plan_jerk_1s_mps3 - needs,
        m.jerk_1s_peak_mps3 - m.plan_jerk_1s_mps3,
    )
}

/// The jerk beyond the pattern, split as [`jerk_parts_mps3`] does.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct JerkParts {
    /// What the stop itself needs beyond the pattern, p50, p95, max, m/s^3.
    pub stop_mps3: (f64, f64, f64),
    /// What the plan asks beyond what the stop needs, p50, p95, max, m/s^3.
    pub plan_mps3: (f64, f64, f64),
    /// What the car adds to its plan, p50, p95, max, m/s^3.
    pub car_mps3: (f64, f64, f64),
    /// Runs more than the target's p95 figure beyond the pattern.
    pub over_p95_target: usize,
    /// Their means of the three parts and of the whole, which the parts add
    /// up to: stop, plan, car, total, m/s^3.
    pub over_p95_target_means_mps3: (f64, f64, f64, f64),
}

impl JerkParts {
    fn of(fe: &[&&SweepResult]) -> Self {
        let parts: Vec<(f64, f64, f64)> = fe
            .iter()
            .map(|r| jerk_parts_mps3(r))
            .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
            .collect();
        let over: Vec<&(f64, f64, f64)> = parts
            .iter()
            .filter(|p| p.0 + p.1 + p.2 > JERK_BEYOND_P95_MPS3)
            .collect();
        let n = over.len().max(1) as f64;
        let mean = |f: &dyn Fn(&(f64, f64, f64)) -> f64| over.iter().map(|p| f(p)).sum::<f64>() / n;
        Self {
            stop_mps3: quantiles(parts.iter().map(|p| p.0).collect()),
            plan_mps3: quantiles(parts.iter().map(|p| p.1).collect()),
            car_mps3: quantiles(parts.iter().map(|p| p.2).collect()),
            over_p95_target: over.len(),
            over_p95_target_means_mps3: (
                mean(&|p| p.0),
                mean(&|p| p.1),
                mean(&|p| p.2),
                mean(&|p| p.0 + p.1 + p.2),
            ),
        }
    }
}

/// Where each law's jerk beyond the pattern comes from: the stop, the plan,
/// the car.
fn md_jerk_parts(md: &mut String, stats: &[SweepStats]) {
    let _ = writeln!(
        md,
        "## Where the jerk beyond the pattern comes from (hold on)\n\n\
         Each run's jerk beyond the pattern is split into three parts that add up to it. *The stop*: what the stop \
         itself needs beyond the pattern as first planned, behind a braking lead its least jerk reacting \
         {FIGURE_REACTION_S} s after the lead brakes (the table above), if more, and 0 behind a standing lead. \
         *The plan*: how much more the controller's own plan asks, as the 1 s jerk of the deceleration it asked \
         for on its 100 ms cycles, re-plans, re-anchoring and the speed scale included (`plan_jerk_1s_mps3` in \
         summary.json); this part is below 0 where the plan asks less than the stop's least, which a plan made \
         before the lead's stop point is known can. *The car*: how much more the car's own 1 s jerk is than its \
         plan's, which the brake's lag, the brake model's errors and the feedback add, or take off where the \
         brake's lag smooths the plan's steps. The last columns are the runs the target's p95 counts, more than \
         {JERK_BEYOND_P95_MPS3} m/s³ beyond the pattern, and the mean of each part over them, which add up to \
         their mean.\n\n\
         | law | the stop, p50 / p95 / max | the plan, p50 / p95 / max | the car, p50 / p95 / max | runs over \
         {JERK_BEYOND_P95_MPS3} | their means: the stop, the plan, the car: all |\n\
         |---|---|---|---|---|---|"
    );
    for s in stats.iter().filter(|s| s.hold) {
        let p = &s.jerk_parts;
        let m = p.over_p95_target_means_mps3;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.2}, {:.2}, {:.2}: {:.2} |",
            s.law,
            p50_p95_max(p.stop_mps3),
            p50_p95_max(p.plan_mps3),
            p50_p95_max(p.car_mps3),
            p.over_p95_target,
            m.0,
            m.1,
            m.2,
            m.3
        );
    }
    let _ = writeln!(md);
}

/// Each law's jerk against its first plan's own, where that plan is not the
/// paper's pattern.
fn md_first_plan(md: &mut String, stats: &[SweepStats]) {
    let Some(first) = stats.iter().find(|s| s.hold) else {
        return;
    };
    let _ = writeln!(
        md,
        "## Against the first plan's own jerk (hold on)\n\n\
         The target's reference is the pattern's own jerk as first planned, `1.5 A_max^2 / V_in` (`pattern_jerk_mps3`): \
         the peak jerk of the paper's pattern, what following it exactly costs. Where the paper's pattern cannot stop within \
         the limits (mostly behind a lead braking, seen close), the first plan is the least-jerk stop within them instead \
         (`controller::trapezoid`), or the minimum-jerk stop from the car's state, and following *it* exactly costs its own \
         peak jerk (`first_plan_jerk_mps3`), which here is more: in {} of the {} feasible runs, by {} m/s³ (p50 / p95 / max). \
         Against the first plan's own peak jerk, over every feasible run (the targets table above keeps the issue's formula):\n\n\
         | law | jerk beyond the first plan's own, p50 / p95 / max | runs over {JERK_BEYOND_P95_MPS3} (the p95 lets {}) | runs over {JERK_BEYOND_MAX_MPS3} |\n\
         |---|---|---|---|",
        first.first_plan_not_pattern,
        first.feasible,
        p50_p95_max(first.first_plan_beyond_pattern_mps3),
        first.p95_target_allows
    );
    for s in stats.iter().filter(|s| s.hold) {
        let (p95, max) = s.beyond_first_plan_over_targets;
        let _ = writeln!(
            md,
            "| {} | {} | {p95} | {max} |",
            s.law,
            p50_p95_max(s.jerk_beyond_first_plan_mps3)
        );
    }
    let _ = writeln!(md);
}

/// Whether the jerk target can be met behind braking leads at all: the
/// least jerk any stop needs against the pattern's, by reaction, and each
/// law against it.
fn md_least_jerk(md: &mut String, stats: &[SweepStats]) {
    let Some(first) = stats.iter().find(|s| s.hold) else {
        return;
    };
    let _ = writeln!(
        md,
        "## The least jerk a stop behind a braking lead needs (hold on)\n\n\
         *The least jerk* is the 1 s jerk of the stop of least peak jerk to the target within the deceleration the car may \
         use at all (the emergency limit, or if less the tyres' or the brake's at full current): the deceleration ramped at a constant jerk, held and \
         released (`controller::trapezoid`), begun from the car as it has coasted until the reaction, with where the lead comes \
         to rest known exactly then (`least_jerk_mps3` in summary.json). No controller that reacts no sooner stops with less \
         jerk, unless its deceleration rises in bursts between flat stretches (the 1 s average counts any rise of J within a \
         second as J, however fast). The minimum-jerk stop of the \
         table above needs more, its jerk greatest at its start. Against the target for the jerk beyond the pattern \
         (p95 <= {JERK_BEYOND_P95_MPS3} m/s³, max <= {JERK_BEYOND_MAX_MPS3} m/s³): the p95 lets {} of the {} feasible runs \
         exceed {JERK_BEYOND_P95_MPS3} m/s³, the max none exceed {JERK_BEYOND_MAX_MPS3} m/s³.\n\n\
         The last column is every feasible run as a controller would make it that follows the pattern exactly behind \
         standing leads (its own jerk, 0 beyond it) and makes the least-jerk stop behind braking leads, reacting then: \
         the figures of the target that the braking leads alone leave no controller below (dashed in the jerk figure \
         below, at {FIGURE_REACTION_S} s).\n\n\
         | reaction after the lead brakes | braking: least jerk beyond the pattern, p50 / p95 / max | braking runs over \
         {JERK_BEYOND_P95_MPS3} | braking runs over {JERK_BEYOND_MAX_MPS3} | all runs, braking leads at their least, p50 / p95 / max |\n\
         |---|---|---|---|---|",
        first.p95_target_allows, first.feasible
    );
    for b in &first.least_jerk_braking {
        let _ = writeln!(
            md,
            "| {:.1} s | {} | {} | {} | {} |",
            b.reaction_s,
            p50_p95_max(b.beyond_pattern_mps3),
            b.over_p95_target,
            b.over_max_target,
            p50_p95_max(b.all_runs_beyond_pattern_mps3)
        );
    }
    let _ = writeln!(
        md,
        "\nEach law behind braking leads, beyond the larger of the pattern's jerk and the least jerk begun at the lead's \
         onset, m/s³, p50 / p95 / max:\n\n| law | beyond the least jerk |\n|---|---|"
    );
    for s in stats.iter().filter(|s| s.hold) {
        let _ = writeln!(
            md,
            "| {} | {} |",
            s.law,
            p50_p95_max(s.jerk_beyond_least_braking_mps3)
        );
    }
    let _ = write!(
        md,
        "\nEach law over every feasible run, beyond the larger of the pattern's jerk and, behind a braking lead, the least \
         jerk at each reaction: the target's figure with the stop's least jerk as a floor under its reference, since no stop \
         to the target needs less (where no least-jerk stop reaches it, the pattern's alone), m/s³, p50 / p95 / max (runs \
         over {JERK_BEYOND_P95_MPS3}, the p95 letting {}; runs over {JERK_BEYOND_MAX_MPS3}):\n\n| law |",
        first.p95_target_allows
    );
    for b in &first.least_jerk_braking {
        let _ = write!(md, " reacting at {:.1} s |", b.reaction_s);
    }
    let _ = writeln!(
        md,
        "\n|---|{}",
        "---|".repeat(first.least_jerk_braking.len())
    );
    for s in stats.iter().filter(|s| s.hold) {
        let _ = write!(md, "| {} |", s.law);
        for b in &s.least_jerk_braking {
            let (p95, max) = b.jerk_beyond_over_targets;
            let _ = write!(md, " {} ({p95}; {max}) |", p50_p95_max(b.jerk_beyond_mps3));
        }
        let _ = writeln!(md);
    }
    let _ = writeln!(md);
}

/// The paragraph under the targets table: the jerk target with the stop's
/// least jerk as a floor under its reference, at the lead's onset and at
/// felbrake's first plan, for `s` (FEL, hold on).
fn md_floored_target(md: &mut String, s: &SweepStats) {
    let figure = |b: &LeastJerkBound| {
        let ok = b.jerk_beyond_mps3.1 <= JERK_BEYOND_P95_MPS3
            && b.jerk_beyond_mps3.2 <= JERK_BEYOND_MAX_MPS3;
        format!(
            "{:.2} / {:.2} m/s³ ({} runs over {JERK_BEYOND_P95_MPS3}), {}",
            b.jerk_beyond_mps3.1,
            b.jerk_beyond_mps3.2,
            b.jerk_beyond_over_targets.0,
            if ok {
                "within the target's figures"
            } else {
                "**not within** the target's figures"
            }
        )
    };
    let at = |t: f64| s.least_jerk_braking.iter().find(|b| b.reaction_s == t);
    if let (Some(onset), Some(first)) = (at(0.0), at(FIGURE_REACTION_S)) {
        let _ = writeln!(
            md,
            "The targets table keeps the issue's reference. With the stop's least jerk as a floor under it (behind a braking \
             lead: no stop to the target needs less; the section on the least jerk), FEL's jerk beyond it, p95 / max, is:\n\n\
             - the least jerk begun at the lead's onset, before which no controller can know of it: {};\n\
             - begun {FIGURE_REACTION_S} s after it, when felbrake first plans behind a firm lead: {}.\n\n\
             The p95 lets {} runs exceed {JERK_BEYOND_P95_MPS3} m/s³.\n",
            figure(onset),
            figure(first),
            s.p95_target_allows
        );
    }
}

/// The sweep's figures for one law and one hold setting.
#[derive(Debug, Clone, Serialize)]
pub struct SweepStats {
    /// Control law, by name.
    pub law: String,
    /// Holding enabled.
    pub hold: bool,
    /// Runs, and of them feasible.
    pub runs: usize,
    /// Feasible runs.
    pub feasible: usize,
    /// Collisions (closest gap below 0), over every run.
    pub collisions: usize,
    /// Collisions on feasible points.
    pub collisions_feasible: usize,
    /// Largest distance rolled after first coming to rest, m (every run).
    pub rolled_after_stop_max_m: f64,
    /// |stop error| p50, p95, max over the feasible runs, m.
    pub stop_error_abs_m: (f64, f64, f64),
    /// Overshoot past the target gap, p50, p95, max over the feasible runs, m.
    pub overshoot_m: (f64, f64, f64),
    /// jerk_1s_peak - pattern_jerk, p50, p95, max over the feasible runs, m/s^3.
    pub jerk_beyond_pattern_mps3: (f64, f64, f64),
    /// The same behind standing leads only.
    pub jerk_beyond_pattern_standing_mps3: (f64, f64, f64),
    /// The same behind braking leads only.
    pub jerk_beyond_pattern_braking_mps3: (f64, f64, f64),
    /// Behind braking leads, what the stop itself needs beyond the
    /// pattern's jerk: needed_jerk - pattern_jerk (see
    /// [`super::SweepMetrics::needed_jerk_mps3`]), m/s^3.
    pub needed_beyond_pattern_braking_mps3: (f64, f64, f64),
    /// Behind braking leads, the jerk beyond the larger of the pattern's and
    /// what the stop needs: jerk_1s_peak - max(pattern_jerk, needed_jerk).
    pub jerk_beyond_needed_braking_mps3: (f64, f64, f64),
    /// Behind braking leads, the least jerk any stop needs against the
    /// pattern's, at each reaction (see
    /// [`super::SweepMetrics::least_jerk_mps3`]).
    pub least_jerk_braking: Vec<LeastJerkBound>,
    /// How many feasible runs the p95 target lets exceed its figure.
    pub p95_target_allows: usize,
    /// Behind braking leads, jerk_1s_peak - max(pattern_jerk, least jerk
    /// begun at the lead's onset), m/s^3.
    pub jerk_beyond_least_braking_mps3: (f64, f64, f64),
    /// The jerk beyond the pattern in its parts: the stop, the plan, the
    /// car.
    pub jerk_parts: JerkParts,
    /// jerk_1s_peak - first_plan_jerk, p50, p95, max over the feasible
    /// runs, m/s^3: against what following the first plan exactly costs.
    pub jerk_beyond_first_plan_mps3: (f64, f64, f64),
    /// Feasible runs more than the target's p95 and max figures beyond the
    /// first plan's own jerk.
    pub beyond_first_plan_over_targets: (usize, usize),
    /// Feasible runs whose first plan is not the paper's pattern (its own
    /// jerk more than 1 % from the formula's).
    pub first_plan_not_pattern: usize,
    /// Over those, first_plan_jerk - pattern_jerk, p50, p95, max, m/s^3.
    pub first_plan_beyond_pattern_mps3: (f64, f64, f64),
    /// decel_2s_peak p50, p95, max over the feasible runs, m/s^2.
    pub decel_2s_peak_mps2: (f64, f64, f64),
    /// Peak jerk of 10 ms averages (the command's steps show here, not in
    /// the 1 s figure), p50, p95, max over the feasible runs, m/s^3.
    pub peak_jerk_10ms_mps3: (f64, f64, f64),
    /// Feasible runs that did not come to rest.
    pub not_stopped_feasible: usize,
}

/// The figures of every law and hold setting.
pub fn sweep_stats(results: &[SweepResult], laws: &[ControlLaw]) -> Vec<SweepStats> {
    let mut out = Vec::new();
    for hold in [true, false] {
        for l in laws {
            let rs: Vec<&SweepResult> = results
                .iter()
                .filter(|r| r.law.name() == l.name() && r.hold == hold)
                .collect();
            let fe: Vec<&&SweepResult> = rs.iter().filter(|r| r.point.feasible).collect();
            let q = |f: &dyn Fn(&SweepResult) -> f64| quantiles(fe.iter().map(|r| f(r)).collect());
            let beyond =
                |r: &SweepResult| r.metrics.jerk_1s_peak_mps3 - r.metrics.pattern_jerk_mps3;
            let beyond_first =
                |r: &SweepResult| r.metrics.jerk_1s_peak_mps3 - r.metrics.first_plan_jerk_mps3;
            let not_pattern = |r: &SweepResult| {
                let m = &r.metrics;
                (m.first_plan_jerk_mps3 - m.pattern_jerk_mps3).abs() > 0.01 * m.pattern_jerk_mps3
            };
            out.push(SweepStats {
                law: l.name().into(),
                hold,
                runs: rs.len(),
                feasible: fe.len(),
                collisions: rs.iter().filter(|r| r.metrics.min_gap_m < 0.0).count(),
                collisions_feasible: fe.iter().filter(|r| r.metrics.min_gap_m < 0.0).count(),
                rolled_after_stop_max_m: rs
                    .iter()
                    .map(|r| r.metrics.rolled_after_stop_m)
                    .fold(0.0, f64::max),
                stop_error_abs_m: q(&|r| r.metrics.stop_error_m.abs()),
                overshoot_m: q(&|r| (-r.metrics.stop_error_m).max(0.0)),
                jerk_beyond_pattern_mps3: q(&beyond),
                jerk_beyond_pattern_standing_mps3: q(&|r| match r.metrics.needed_jerk_mps3 {
                    None => beyond(r),
                    Some(_) => f64::NAN,
                }),
                jerk_beyond_pattern_braking_mps3: q(&|r| match r.metrics.needed_jerk_mps3 {
                    Some(_) => beyond(r),
                    None => f64::NAN,
                }),
                needed_beyond_pattern_braking_mps3: q(&|r| {
                    r.metrics
                        .needed_jerk_mps3
                        .map_or(f64::NAN, |n| n - r.metrics.pattern_jerk_mps3)
                }),
                jerk_beyond_needed_braking_mps3: q(&|r| {
                    r.metrics.needed_jerk_mps3.map_or(f64::NAN, |n| {
                        r.metrics.jerk_1s_peak_mps3 - n.max(r.metrics.pattern_jerk_mps3)
                    })
                }),
                least_jerk_braking: super::LEAST_JERK_REACTIONS_S
                    .iter()
                    .enumerate()
                    .map(|(k, &reaction_s)| {
                        let over: Vec<f64> = fe
                            .iter()
                            .filter(|r| r.point.lead_decel_mps2.is_some())
                            .map(|r| least_beyond_pattern_mps3(r, k))
                            .collect();
                        let least: Vec<f64> =
                            fe.iter().map(|r| least_beyond_pattern_mps3(r, k)).collect();
                        // NaN (no least-jerk stop) compares false: the
                        // pattern's jerk alone is the reference there.
                        let floored: Vec<f64> = fe
                            .iter()
                            .zip(&least)
                            .map(|(r, &l)| beyond(r) - if l > 0.0 { l } else { 0.0 })
                            .collect();
                        let runs_over =
                            |xs: &[f64], limit: f64| xs.iter().filter(|&&x| x > limit).count();
                        LeastJerkBound {
                            reaction_s,
                            over_p95_target: runs_over(&over, JERK_BEYOND_P95_MPS3),
                            over_max_target: runs_over(&over, JERK_BEYOND_MAX_MPS3),
                            jerk_beyond_over_targets: (
                                runs_over(&floored, JERK_BEYOND_P95_MPS3),
                                runs_over(&floored, JERK_BEYOND_MAX_MPS3),
                            ),
                            beyond_pattern_mps3: quantiles(over),
                            all_runs_beyond_pattern_mps3: quantiles(least),
                            jerk_beyond_mps3: quantiles(floored),
                        }
                    })
                    .collect(),
                // `quantiles` takes the p95 at index round(0.95 (n - 1)).
                p95_target_allows: fe.len().saturating_sub(
                    1 + (0.95 * fe.len().saturating_sub(1) as f64).round() as usize,
                ),
                jerk_beyond_least_braking_mps3: q(&|r| {
                    r.metrics.least_jerk_mps3.map_or(f64::NAN, |l| {
                        r.metrics.jerk_1s_peak_mps3 - l[0].max(r.metrics.pattern_jerk_mps3)
                    })
                }),
                jerk_parts: JerkParts::of(&fe),
                jerk_beyond_first_plan_mps3: q(&beyond_first),
                beyond_first_plan_over_targets: (
                    fe.iter()
                        .filter(|r| beyond_first(r) > JERK_BEYOND_P95_MPS3)
                        .count(),
                    fe.iter()
                        .filter(|r| beyond_first(r) > JERK_BEYOND_MAX_MPS3)
                        .count(),
                ),
                first_plan_not_pattern: fe.iter().filter(|r| not_pattern(r)).count(),
                first_plan_beyond_pattern_mps3: quantiles(
                    fe.iter()
                        .filter(|r| not_pattern(r))
                        .map(|r| r.metrics.first_plan_jerk_mps3 - r.metrics.pattern_jerk_mps3)
                        .collect(),
                ),
                decel_2s_peak_mps2: q(&|r| r.metrics.decel_2s_peak_mps2),
                peak_jerk_10ms_mps3: q(&|r| r.metrics.peak_jerk_mps3),
                not_stopped_feasible: fe.iter().filter(|r| !r.metrics.stopped).count(),
            });
        }
    }
    out
}

/// Writes the sweep's `summary.json`, `REPORT.md` and figures.
pub fn write_sweep(
    results: &[SweepResult],
    laws: &[ControlLaw],
    dir: &Path,
    command: &str,
) -> Result<Vec<SweepStats>, std::io::Error> {
    std::fs::create_dir_all(dir)?;
    let stats = sweep_stats(results, laws);
    let json = serde_json::json!({ "felbrake_version": env!("CARGO_PKG_VERSION"), "stats": stats, "results": results });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&json).map_err(std::io::Error::other)?,
    )?;

    let cdf = |mut xs: Vec<f64>| -> Vec<(f64, f64)> {
        xs.sort_by(f64::total_cmp);
        let n = xs.len().max(1) as f64;
        xs.into_iter()
            .enumerate()
            .map(|(k, x)| (x, (k + 1) as f64 / n))
            .collect()
    };
    let mut lines_err = Vec::new();
    let mut lines_jerk = Vec::new();
    for (c, l) in laws.iter().enumerate() {
        let rs = results
            .iter()
            .filter(|r| r.law.name() == l.name() && r.hold && r.point.feasible);
        lines_err.push(Line {
            label: l.name().into(),
            points: cdf(rs
                .clone()
                .map(|r| r.metrics.stop_error_m.abs().min(2.0))
                .collect()),
            color: c,
            dashed: false,
        });
        lines_jerk.push(Line {
            label: l.name().into(),
            points: cdf(rs
                .map(|r| {
                    (r.metrics.jerk_1s_peak_mps3 - r.metrics.pattern_jerk_mps3).clamp(-5.0, 5.0)
                })
                .collect()),
            color: c,
            dashed: false,
        });
    }
    // What the braking leads alone leave (see `md_least_jerk`): the runs
    // of the first law, braking leads at their least jerk at the reaction
    // felbrake has behind a lead braking firmly.
    let k = super::LEAST_JERK_REACTIONS_S
        .iter()
        .position(|&t| t == FIGURE_REACTION_S);
    if let (Some(l), Some(k)) = (laws.first(), k) {
        lines_jerk.push(Line {
            label: format!("least jerk, reacting {FIGURE_REACTION_S} s after the lead brakes"),
            points: cdf(results
                .iter()
                .filter(|r| r.law.name() == l.name() && r.hold && r.point.feasible)
                .map(|r| least_beyond_pattern_mps3(r, k).clamp(-5.0, 5.0))
                .collect()),
            color: laws.len(),
            dashed: true,
        });
    }
    figure(
        &dir.join("fig_sweep_stop_error"),
        "Sweep, feasible points, hold on: share of runs with |stop error| at most x (clipped at 2 m)",
        "|stop error|, m",
        &[Panel {
            y_label: "share of runs".into(),
            lines: lines_err,
        }],
    )
    .map_err(std::io::Error::other)?;
    figure(
        &dir.join("fig_sweep_jerk"),
        "Sweep, feasible points, hold on: 1 s-averaged jerk beyond the pattern's own (clipped at ±5 m/s³)",
        "jerk_1s_peak - pattern_jerk, m/s³",
        &[Panel {
            y_label: "share of runs".into(),
            lines: lines_jerk,
        }],
    )
    .map_err(std::io::Error::other)?;

    let mut md = String::new();
    let n = results.len() / (2 * laws.len()).max(1);
    let fe = results.iter().filter(|r| r.point.feasible).count() / (2 * laws.len()).max(1);
    let moving = results
        .iter()
        .filter(|r| r.point.lead_decel_mps2.is_some())
        .count()
        / (2 * laws.len()).max(1);
    let _ = writeln!(md, "# felbrake: sweep beyond the paper's conditions\n");
    let _ = writeln!(
        md,
        "{n} points drawn uniformly (seeded): grade -6 % to +6 %, added mass 0 to 400 kg, pad friction 0.7 to 1.3 of nominal, \
         tyre mu 0.5 to 1.0, initial speed 10 to 60 km/h, A_max 0.15 to 0.3 G, clutch out or the engine torque held (half each); \
         a lead standing 1.3 times the shortest feasible L_s ahead, or ({moving} points) one driving at our speed {LEAD_HEADWAY_S} s ahead \
         that brakes to a stop at 1 to 5 m/s^2 from {LEAD_BRAKE_AT_S} s. Every law on every point, once with Holding on and once off. \
         FEL starts from its weights after the paper's step 2 (felbrake's controller), learning on (eta 0.005); the baselines \
         as in the paper report. Generated by `{command}` (felbrake {}).\n",
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(
        md,
        "**Feasible** ({fe} of {n} points): coasting alone, brake off (the plant model: grade, rolling resistance, drag, the engine if \
         held), does not come to rest short of the target, *and* the brake commanded to i_max from the reaction allowed \
         (the plant model again: the actuator's dead time, lag and hysteresis, the tyres) brings the car to rest at or \
         short of it: from the start behind a standing lead, from {LEAD_REACTION_S} s after a braking lead begins to brake (nothing \
         can know of it before, and the radar needs a few cycles to see it; an allowance, not the earliest moment). Where coasting alone stops short (steep upgrades with the clutch out), no brake can reach the target; the stop \
         error figures are over the feasible points, collisions and roll over all.\n"
    );
    let _ = writeln!(
        md,
        "| law | hold | runs | feasible | collisions (all) | rolled after stop, max, m | \\|stop error\\| p50, m | p95, m | max, m | overshoot max, m | jerk beyond pattern p50, m/s³ | p95 | max | 10 ms peak jerk p50, m/s³ | p95 | 2 s decel p95, m/s² | feasible, did not stop |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for s in &stats {
        let (a, b, c) = s.stop_error_abs_m;
        let (_, _, oi) = s.overshoot_m;
        let (j1, j2, j3) = s.jerk_beyond_pattern_mps3;
        let (_, d2, _) = s.decel_2s_peak_mps2;
        let (p1, p2, _) = s.peak_jerk_10ms_mps3;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.3} | {a:.3} | {b:.3} | {c:.3} | {oi:.3} | {j1:.2} | {j2:.2} | {j3:.2} | {p1:.1} | {p2:.1} | {d2:.2} | {} |",
            s.law,
            if s.hold { "on" } else { "off" },
            s.runs,
            s.feasible,
            s.collisions,
            s.rolled_after_stop_max_m,
            s.not_stopped_feasible
        );
    }
    let fel = stats.iter().find(|s| s.law == "FEL" && s.hold);
    let pid = stats.iter().find(|s| s.law == "PID" && s.hold);
    if let (Some(f), Some(p)) = (fel, pid) {
        let row = |what: &str, target: &str, got: String, ok: bool| {
            format!(
                "| {what} | {target} | {got} | {} |\n",
                if ok { "met" } else { "**not met**" }
            )
        };
        let _ = writeln!(
            md,
            "\n## Targets (FEL, hold on)\n\n| figure | target | FEL | |\n|---|---|---|---|"
        );
        let fel_off = stats.iter().find(|s| s.law == "FEL" && !s.hold);
        let coll = f.collisions + fel_off.map_or(0, |s| s.collisions);
        md.push_str(&row(
            "collisions, every point, hold on and off",
            "0",
            coll.to_string(),
            coll == 0,
        ));
        md.push_str(&row(
            "rolled after stop, max",
            "<= 0.05 m",
            format!("{:.3} m", f.rolled_after_stop_max_m),
            f.rolled_after_stop_max_m <= 0.05,
        ));
        md.push_str(&row(
            "\\|stop error\\|, feasible: p95 / max",
            "<= 0.10 / 0.25 m",
            format!(
                "{:.3} / {:.3} m",
                f.stop_error_abs_m.1, f.stop_error_abs_m.2
            ),
            f.stop_error_abs_m.1 <= 0.10 && f.stop_error_abs_m.2 <= 0.25,
        ));
        md.push_str(&row(
            "overshoot past the target, max",
            "<= 0.10 m",
            format!("{:.3} m", f.overshoot_m.2),
            f.overshoot_m.2 <= 0.10,
        ));
        md.push_str(&row(
            "p95 \\|stop error\\| against the tuned PID",
            "better",
            format!(
                "{:.3} against {:.3} m",
                f.stop_error_abs_m.1, p.stop_error_abs_m.1
            ),
            f.stop_error_abs_m.1 < p.stop_error_abs_m.1,
        ));
        md.push_str(&row(
            "jerk beyond the pattern's own: p95 / max (part 2)",
            "<= 0.3 / 1.0 m/s³",
            format!(
                "{:.2} / {:.2} m/s³",
                f.jerk_beyond_pattern_mps3.1, f.jerk_beyond_pattern_mps3.2
            ),
            f.jerk_beyond_pattern_mps3.1 <= JERK_BEYOND_P95_MPS3
                && f.jerk_beyond_pattern_mps3.2 <= JERK_BEYOND_MAX_MPS3,
        ));
    }
    let _ = writeln!(
        md,
        "\nA collision is a closest gap below 0. The jerk is the peak of |a(t) - a(t - 1 s)| on 10 ms averages while moving, \
         against the pattern's own 1.5 A_max^2 / V_in as first planned; the 10 ms peak jerk is the largest rate of change of \
         those 10 ms averages themselves, where the steps of the command show; the 2 s deceleration is ISO 15622's average over 2 s.\n"
    );
    if let Some(f) = fel {
        md_floored_target(&mut md, f);
    }
    md_jerk_by_lead(&mut md, &stats);
    md_least_jerk(&mut md, &stats);
    md_jerk_parts(&mut md, &stats);
    md_first_plan(&mut md, &stats);
    for (name, cap) in [
        ("fig_sweep_stop_error", "Distribution of |stop error|"),
        (
            "fig_sweep_jerk",
            "Distribution of the jerk beyond the pattern's",
        ),
    ] {
        let _ = writeln!(
            md,
            "**{cap}** ([SVG]({name}.svg))\n\n![{cap}]({name}.png)\n"
        );
    }
    std::fs::write(dir.join("REPORT.md"), md)?;
    Ok(stats)
}
