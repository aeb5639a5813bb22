//! A log to a run the fit can use: the brake commands felbrake sent
//! (`/can/tx`, decoded by the log's own vehicle profile) turned into the
//! current the brake unit applied, and the brake pressure it measured
//! (`/can/rx`, the frames accepted); and its control cycles, for the car's
//! side, in the same pass.
//!
//! The applied current is reconstructed as the brake unit makes it: a new
//! command is reached in a straight line over its RAMP_TIME from the
//! current applied when it arrived, at once for 0, nothing without a
//! request.

use std::path::Path;

use anyhow::{Context, Result, bail};
use can_defs::profile::Role;
use felbrake::logread::LogReader;
use felbrake::record::{CycleJson, FrameJson, topic};

use super::fit::Run;
use super::model::{CurrentTrace, DT_S};

/// One command as sent: time, s; request; current, A; ramp, s.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    t_s: f64,
    request: bool,
    i_a: f64,
    ramp_s: f64,
}

/// What identification reads of a log, in one pass.
#[derive(Debug, Clone)]
pub struct Logged {
    /// The commands and the pressure; `None` when the log has no pressure
    /// signal or no commands (a car without a calibrated pressure sensor).
    pub run: Option<Run>,
    /// The control cycles (the car's side, [`super::decel`]).
    pub cycles: Vec<CycleJson>,
}

/// Reads `path` into a run; see [`Logged::run`].
pub fn read(path: &Path) -> Result<Option<Run>> {
    Ok(read_log(path)?.run)
}

/// Reads `path` once: its frames into a run, its cycles as they are.
pub fn read_log(path: &Path) -> Result<Logged> {
    let mut r = LogReader::open(path).with_context(|| format!("reading {}", path.display()))?;
    // Frames first: channels and metadata are known once they are met.
    let mut frames = Vec::new();
    let mut cycles = Vec::new();
    while let Some(m) = r.next_message()? {
        let tx = match r.topic_of(&m) {
            Some(topic::CAN_TX) => true,
            Some(topic::CAN_RX) => false,
            Some(topic::CYCLE) => {
                let c: CycleJson = serde_json::from_slice(&m.data)
                    .with_context(|| format!("{}: a cycle record", path.display()))?;
                cycles.push(c);
                continue;
            }
            _ => continue,
        };
        let f: FrameJson = serde_json::from_slice(&m.data)
            .with_context(|| format!("{}: a frame record", path.display()))?;
        frames.push((tx, f));
    }
    let car = felbrake::vehicle::from_metadata(r.metadata_of(felbrake::vehicle::METADATA))
        .with_context(|| format!("{}: the vehicle profile", path.display()))?;
    let v = &car.vehicle;
    let out = &v.output;
    let mut commands = Vec::new();
    let mut samples = Vec::new();
    for (tx, f) in frames {
        let mut bytes = [0u8; 8];
        let n = f.data.len().min(8);
        bytes[..n].copy_from_slice(&f.data[..n]);
        let t_s = f.t_mono_ns as f64 * 1e-9;
        if tx && f.id == out.cmd.id && f.bus == out.bus && f.status == "sent" {
            let s = &out.cmd_signals;
            commands.push(Command {
                t_s,
                request: s.request.read(&bytes),
                i_a: s.current.1.to_si(s.current.0.layout.decode(&bytes)),
                ramp_s: s.ramp.1.to_si(s.ramp.0.layout.decode(&bytes)) * 1e-3,
            });
        } else if !tx && f.status == "accepted" {
            let role = v.input_index(f.bus, f.id).map(|k| &v.inputs[k].role);
            if let Some(Role::Pressure(sig)) = role {
                samples.push((t_s, sig.read_si(&bytes)));
            }
        }
    }
    if commands.is_empty() || samples.is_empty() {
        return Ok(Logged { run: None, cycles });
    }
    if commands
        .iter()
        .any(|c| !c.i_a.is_finite() || !c.ramp_s.is_finite())
    {
        bail!("{}: a brake command that does not decode", path.display());
    }
    Ok(Logged {
        run: Some(run_of(&commands, samples)),
        cycles,
    })
}

/// The applied current on the model's grid from the first command to the
/// last sample, and the samples within it.
fn run_of(commands: &[Command], mut samples: Vec<(f64, f64)>) -> Run {
    let t0 = commands[0].t_s;
    let t_end = samples.last().map_or(t0, |s| s.0).max(t0);
    samples.retain(|(t, p)| *t >= t0 && p.is_finite());
    let n = ((t_end - t0) / DT_S).ceil() as usize + 1;
    let mut i_a = Vec::with_capacity(n);
    let (mut k, mut applied, mut from, mut cur) = (0, 0.0, 0.0, None::<Command>);
    for step in 0..n {
        let t = t0 + step as f64 * DT_S;
        while k < commands.len() && commands[k].t_s <= t {
            from = applied;
            cur = Some(commands[k]);
            k += 1;
        }
        applied = match cur {
            Some(c) if c.request => {
                let u = if c.ramp_s > 0.0 {
                    ((t - c.t_s) / c.ramp_s).min(1.0)
                } else {
                    1.0
                };
                from + u * (c.i_a - from)
            }
            _ => 0.0,
        };
        i_a.push(applied);
    }
    Run {
        input: CurrentTrace { t0_s: t0, i_a },
        samples,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_from_where_the_current_is_and_releases_at_once() {
        let c = |t_s, request, i_a, ramp_s| Command {
            t_s,
            request,
            i_a,
            ramp_s,
        };
        let cmds = [
            c(0.0, true, 1.0, 0.0),
            c(0.1, true, 0.0, 0.1),
            c(0.15, true, 1.0, 0.0),
            c(0.2, false, 1.0, 0.0),
        ];
        let run = run_of(&cmds, vec![(0.0, 0.0), (0.3, 0.0)]);
        let at = |t: f64| run.input.i_a[(t / DT_S).round() as usize];
        assert_eq!(at(0.05), 1.0);
        assert!((at(0.125) - 0.75).abs() < 1e-9);
        assert!((at(0.149) - 0.51).abs() < 1e-9);
        assert_eq!(at(0.18), 1.0);
        assert_eq!(at(0.25), 0.0);
    }
}
