//! `felbrake-lab plot`: the plots of the Foxglove layout
//! (`docs/foxglove/felbrake-layout.json`) drawn from a log as SVG and PNG,
//! for those without Foxglove.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use felbrake::logread::LogFile;
use felbrake::record::{CycleJson, topic};
use felbrake_lab::experiment::plot::{Line, Panel, figure};

/// Arguments of `felbrake-lab plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A felbrake MCAP log.
    pub log: PathBuf,
    /// Where the figures go (made if missing): drive.svg and drive.png.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// The drive's four panels from its `/control/cycle` messages; x is the
/// time from the first cycle, s.
pub fn panels(cycles: &[CycleJson]) -> Vec<Panel> {
    let t0 = cycles.first().map_or(0, |c| c.t_mono_ns);
    let t = |c: &CycleJson| c.t_mono_ns.saturating_sub(t0) as f64 * 1e-9;
    let series = |f: &dyn Fn(&CycleJson) -> Option<f64>| -> Vec<(f64, f64)> {
        cycles
            .iter()
            .map(|c| (t(c), f(c).unwrap_or(f64::NAN)))
            .collect()
    };
    let line = |label: &str, color: usize, f: &dyn Fn(&CycleJson) -> Option<f64>| Line {
        label: label.into(),
        points: series(f),
        color,
        dashed: false,
    };
    // V_d is 0 outside Braking; drawn only where it means something.
    let braking = |c: &CycleJson| c.state == controller::CtrlState::Braking;
    vec![
        Panel {
            y_label: "speed, m/s".into(),
            lines: vec![
                line("V_v", 0, &|c| c.v_actual_mps),
                line("V_d", 1, &|c| braking(c).then_some(c.v_desired_mps)),
                line("estimate", 2, &|c| c.gap.v_est_mps),
            ],
        },
        Panel {
            y_label: "current, A".into(),
            lines: vec![
                line("I_ff", 0, &|c| Some(c.i_ff_a)),
                line("I_fb", 1, &|c| Some(c.i_fb_a)),
                line("I_cmd", 2, &|c| Some(c.i_cmd_a)),
            ],
        },
        Panel {
            y_label: "gap, m".into(),
            lines: vec![
                line("radar", 0, &|c| c.lead_dist_m),
                line("estimate", 1, &|c| c.gap.gap_m),
                line("to the stop point", 2, &|c| c.gap.r_stop_m),
            ],
        },
        Panel {
            y_label: "state (0 Standby .. 4 Fault)".into(),
            lines: vec![line("state", 0, &|c| Some(f64::from(c.state as u8)))],
        },
    ]
}

/// Runs `felbrake-lab plot`.
pub fn run(a: &PlotArgs) -> Result<()> {
    let log = LogFile::read_path(&a.log).with_context(|| format!("reading {}", a.log.display()))?;
    let cycles: Vec<CycleJson> = log
        .parsed(topic::CYCLE)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("{}: {}", a.log.display(), topic::CYCLE))?;
    anyhow::ensure!(
        !cycles.is_empty(),
        "{} has no {} messages to plot",
        a.log.display(),
        topic::CYCLE
    );
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let base = a.out.join("drive");
    let title = format!(
        "{}: {} cycles",
        a.log.file_name().map_or_else(
            || a.log.display().to_string(),
            |n| n.to_string_lossy().into_owned()
        ),
        cycles.len()
    );
    figure(&base, &title, "time, s", &panels(&cycles))?;
    for ext in ["svg", "png"] {
        println!("{}", Path::new(&base).with_extension(ext).display());
    }
    Ok(())
}
