//! Replaying felbrake's MCAP logs: the logged received frames, cycle by
//! cycle and with their logged timestamps, through the same decode,
//! controller and encode path as the daemon ([`ControlNode`]), starting from
//! the logged configuration and initial weights.
//!
//! Replayed as logged, a log reproduces every `/control/cycle` record and
//! every `BRAKE_CMD` byte for byte; the first difference is reported with
//! its cycle, field and both values. With another configuration, other
//! weights or learning switched, the same inputs show what the controller
//! would have commanded (open loop: the car's motion is the logged one).

use can_defs::{BrakeCmd, Frame, Message};
use controller::{ControlNode, Controller, ControllerConfig, Network, NodeConfig};

use crate::config::Config;
use crate::logread::LogFile;
use crate::record::{CycleJson, CycleLog, FrameJson, WeightsJson, WeightsReason, topic};

/// Why a log cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Not a felbrake log.
    #[error("not a felbrake log: {0}")]
    NotFelbrake(String),
    /// A record that does not parse.
    #[error("malformed record: {0}")]
    Malformed(String),
    /// No cycle to replay.
    #[error("the log holds no control cycle{0}")]
    Empty(String),
}

/// When a cycle ran and what the loop around the controller saw: what the
/// replay takes from the log rather than recomputing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleTiming {
    /// Cycle number.
    pub index: u64,
    /// CLOCK_MONOTONIC at wake-up, ns.
    pub t_mono_ns: u64,
    /// Wall-clock time at wake-up, ns.
    pub t_wall_ns: u64,
    /// Time given to the controller, s.
    pub dt_s: f64,
    /// A fault of the bus itself.
    pub io_fault: Option<can_defs::FaultCode>,
    /// Wake-up latency, ns.
    pub wake_latency_ns: i64,
    /// Compute time, ns.
    pub compute_ns: u64,
    /// Overran.
    pub overrun: bool,
    /// Deadlines skipped.
    pub missed_deadlines: u32,
    /// Records dropped so far.
    pub log_dropped: u64,
}

impl CycleTiming {
    fn of(c: &CycleJson) -> Self {
        Self {
            index: c.cycle,
            t_mono_ns: c.t_mono_ns,
            t_wall_ns: c.t_wall_ns,
            dt_s: c.dt_s,
            io_fault: c.io_fault,
            wake_latency_ns: c.wake_latency_ns,
            compute_ns: c.compute_ns,
            overrun: c.overrun,
            missed_deadlines: c.missed_deadlines,
            log_dropped: c.log_dropped,
        }
    }
}

/// One control cycle of a recording with the frames it read and sent.
#[derive(Debug, Clone)]
pub struct LoggedCycle {
    /// Frames read in this cycle, in order.
    pub rx: Vec<Frame>,
    /// How the daemon judged each (`accepted`, `bad_checksum`, ...; empty
    /// for a bus log).
    pub rx_status: Vec<String>,
    /// The BRAKE_CMD sent (data bytes), if logged.
    pub cmd: Option<Vec<u8>>,
    /// Timing and bus state.
    pub timing: CycleTiming,
    /// The cycle record as logged, parsed and as bytes (None for a bus log
    /// converted from candump, which has frames only).
    pub logged: Option<(CycleJson, Vec<u8>)>,
}

/// A felbrake recording, ready to replay.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The effective configuration of the run.
    pub config: Config,
    /// The weights at the start of the run.
    pub initial: Network,
    /// Every cycle, in order.
    pub cycles: Vec<LoggedCycle>,
    /// Where the log ended early, if it did.
    pub truncated: Option<String>,
    /// Records the daemon dropped because its logger fell behind: a log
    /// with drops cannot replay exactly.
    pub dropped: u64,
    /// The run's configuration text, as given.
    pub config_toml: String,
}

impl Recording {
    /// The recording in one or more consecutive files of a run (the parts
    /// of a rotated log, first part first).
    pub fn from_files(files: &[LogFile]) -> Result<Self, ReplayError> {
        let first = files
            .first()
            .ok_or_else(|| ReplayError::Empty(" (no file)".into()))?;
        if !first.library.starts_with("felbrake") {
            return Err(ReplayError::NotFelbrake(format!(
                "written by {:?}, not felbrake",
                if first.library.is_empty() {
                    "an unnamed program"
                } else {
                    first.library.as_str()
                }
            )));
        }
        let meta = first
            .metadata_of("felbrake.config")
            .ok_or_else(|| ReplayError::NotFelbrake("no felbrake.config metadata".into()))?;
        if meta.get("file_part").is_some_and(|p| p != "1") {
            return Err(ReplayError::NotFelbrake(
                "this is not the first part of its run; replay from the first part (…-001.mcap) on"
                    .into(),
            ));
        }
        let config: Config = meta
            .get("effective")
            .ok_or_else(|| {
                ReplayError::NotFelbrake("no effective configuration in the metadata".into())
            })
            .and_then(|e| {
                serde_json::from_str(e)
                    .map_err(|e| ReplayError::Malformed(format!("the logged configuration: {e}")))
            })?;
        let config_toml = meta.get("toml").cloned().unwrap_or_default();

        let mut initial = None;
        let mut cycles = Vec::new();
        let mut rx = Vec::new();
        let mut rx_status = Vec::new();
        let mut cmd = None;
        let mut truncated = None;
        for f in files {
            let id = |t| f.channel_of(t);
            let (c_cycle, c_rx, c_tx, c_w) = (
                id(topic::CYCLE),
                id(topic::CAN_RX),
                id(topic::CAN_TX),
                id(topic::WEIGHTS),
            );
            if c_cycle.is_none() {
                return Err(ReplayError::NotFelbrake(format!(
                    "no {} channel",
                    topic::CYCLE
                )));
            }
            for m in &f.messages {
                let ch = Some(m.channel_id);
                let bad = |what: &str, e: serde_json::Error| {
                    ReplayError::Malformed(format!("{what} after cycle {}: {e}", cycles.len()))
                };
                if ch == c_rx {
                    let j: FrameJson =
                        serde_json::from_slice(&m.data).map_err(|e| bad("a /can/rx frame", e))?;
                    rx.push(j.frame(j.t_mono_ns).map_err(ReplayError::Malformed)?);
                    rx_status.push(j.status);
                } else if ch == c_tx {
                    let j: FrameJson =
                        serde_json::from_slice(&m.data).map_err(|e| bad("a /can/tx frame", e))?;
                    if j.id == BrakeCmd::ID {
                        cmd = Some(j.data);
                    }
                } else if ch == c_w && initial.is_none() {
                    let w: WeightsJson =
                        serde_json::from_slice(&m.data).map_err(|e| bad("the weights", e))?;
                    if w.reason == WeightsReason::Start {
                        initial = Some(w.network().map_err(|e| {
                            ReplayError::Malformed(format!("the initial weights: {e}"))
                        })?);
                    }
                } else if ch == c_cycle {
                    let cycle: CycleJson = serde_json::from_slice(&m.data)
                        .map_err(|e| bad("a /control/cycle record", e))?;
                    cycles.push(LoggedCycle {
                        rx: std::mem::take(&mut rx),
                        rx_status: std::mem::take(&mut rx_status),
                        cmd: cmd.take(),
                        timing: CycleTiming::of(&cycle),
                        logged: Some((cycle, m.data.clone())),
                    });
                }
            }
            if let Some(t) = &f.truncated {
                truncated = Some(t.clone());
                break;
            }
        }
        let initial = initial.ok_or_else(|| {
            ReplayError::NotFelbrake("no initial weights on /controller/weights".into())
        })?;
        if cycles.is_empty() {
            return Err(ReplayError::Empty(
                truncated
                    .as_ref()
                    .map(|t| format!(" ({t})"))
                    .unwrap_or_default(),
            ));
        }
        let dropped = cycles.last().map_or(0, |c| c.timing.log_dropped);
        Ok(Self {
            config,
            initial,
            cycles,
            truncated,
            dropped,
            config_toml,
        })
    }
}

impl Recording {
    /// A recording made of bus frames alone (a candump log converted to
    /// MCAP): the frames felbrake reads are grouped into cycles of the
    /// configured period from the first frame on, each cycle taking the
    /// frames received up to its time; nothing to compare against.
    pub fn from_bus_frames(
        frames: &[Frame],
        config: Config,
        initial: Network,
    ) -> Result<Self, ReplayError> {
        let period = config.period_ns();
        let rx: Vec<Frame> = frames
            .iter()
            .copied()
            .filter(|f| crate::bus::RX_IDS.contains(&f.id))
            .collect();
        let (Some(first), Some(last)) = (rx.first(), rx.last()) else {
            return Err(ReplayError::Empty(" (no frame that felbrake reads)".into()));
        };
        let (t0, t_end) = (first.t_ns, last.t_ns);
        let mut cycles = Vec::new();
        let mut k = 0usize;
        let mut t = t0 + period;
        let mut index = 0u64;
        while t <= t_end + period {
            let start = k;
            while k < rx.len() && rx[k].t_ns <= t {
                k += 1;
            }
            cycles.push(LoggedCycle {
                rx: rx[start..k].to_vec(),
                rx_status: Vec::new(),
                cmd: None,
                timing: CycleTiming {
                    index,
                    t_mono_ns: t,
                    t_wall_ns: t,
                    dt_s: period as f64 * 1e-9,
                    io_fault: None,
                    wake_latency_ns: 0,
                    compute_ns: 0,
                    overrun: false,
                    missed_deadlines: 0,
                    log_dropped: 0,
                },
                logged: None,
            });
            index += 1;
            t += period;
        }
        Ok(Self {
            config,
            initial,
            cycles,
            truncated: None,
            dropped: 0,
            config_toml: String::new(),
        })
    }

    /// The logged cycle records (empty for a bus log).
    pub fn logged_cycles(&self) -> impl Iterator<Item = &CycleJson> {
        self.cycles
            .iter()
            .filter_map(|c| c.logged.as_ref().map(|(j, _)| j))
    }
}

/// What to change in a replay (all None: replay as logged).
#[derive(Debug, Clone, Default)]
pub struct WhatIf {
    /// Another controller configuration.
    pub controller: Option<ControllerConfig>,
    /// Other receive settings.
    pub can_rx: Option<NodeConfig>,
    /// Other initial weights.
    pub weights: Option<Network>,
    /// Learning on or off.
    pub learning: Option<bool>,
}

impl WhatIf {
    /// Nothing changed: the replay must reproduce the log.
    pub fn is_exact(&self) -> bool {
        self.controller.is_none()
            && self.can_rx.is_none()
            && self.weights.is_none()
            && self.learning.is_none()
    }
}

/// The first difference between a log and its replay.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Divergence {
    /// Cycle index.
    pub cycle: u64,
    /// The field (of `/control/cycle`, or `BRAKE_CMD.data`).
    pub field: String,
    /// As logged.
    pub logged: String,
    /// As replayed.
    pub replayed: String,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycle {}: {}: logged {}, replayed {}",
            self.cycle, self.field, self.logged, self.replayed
        )
    }
}

/// One replayed cycle.
#[derive(Debug, Clone)]
pub struct ReplayedCycle<'a> {
    /// What was logged.
    pub logged: &'a LoggedCycle,
    /// The replayed record, with the logged timing fields.
    pub log: CycleLog,
    /// Its JSON form.
    pub json: CycleJson,
    /// How each frame was judged.
    pub verdicts: Vec<controller::Verdict>,
    /// The replayed controller's weights after the cycle.
    pub params: [f64; controller::network::N_PARAMS],
    /// Learning updates so far.
    pub updates: u64,
}

/// Replays `rec`, calling `each` after every cycle; returns the first
/// divergence from the log (for a what-if, differences are the point and
/// the first one is only informative).
pub fn replay(
    rec: &Recording,
    w: &WhatIf,
    mut each: impl FnMut(&ReplayedCycle<'_>),
) -> Option<Divergence> {
    let mut ccfg = w.controller.unwrap_or(rec.config.controller);
    if let Some(l) = w.learning {
        ccfg.learning = l;
    }
    let ncfg = w.can_rx.unwrap_or(rec.config.can_rx);
    let net = w.weights.unwrap_or(rec.initial);
    let mut node = ControlNode::new(Controller::with_network(ccfg, net), ncfg);
    let mut first: Option<Divergence> = None;
    for lc in &rec.cycles {
        let c = &lc.timing;
        let verdicts: Vec<_> = lc.rx.iter().map(|f| node.on_frame(f)).collect();
        let out = node.cycle(c.t_mono_ns, c.dt_s, c.io_fault);
        let log = CycleLog {
            index: c.index,
            t_mono_ns: c.t_mono_ns,
            t_wall_ns: c.t_wall_ns,
            dt_s: c.dt_s,
            out,
            learning_enabled: node.controller().config().learning,
            wake_latency_ns: c.wake_latency_ns,
            compute_ns: c.compute_ns,
            overrun: c.overrun,
            missed_deadlines: c.missed_deadlines,
            rx_frames: lc.rx.len() as u32,
            log_dropped: c.log_dropped,
        };
        let json = CycleJson::from_log(&log);
        if first.is_none() {
            first = compare_rx(lc, &verdicts).or_else(|| compare(lc, &json, out.cmd.payload()));
        }
        each(&ReplayedCycle {
            logged: lc,
            log,
            json,
            verdicts,
            params: node.controller().network().params(),
            updates: node.controller().updates(),
        });
    }
    first
}

fn compare_rx(lc: &LoggedCycle, verdicts: &[controller::Verdict]) -> Option<Divergence> {
    lc.rx_status
        .iter()
        .zip(verdicts)
        .enumerate()
        .find_map(|(k, (logged, v))| {
            let replayed = crate::record::verdict_name(*v);
            (logged != replayed).then(|| Divergence {
                cycle: lc.timing.index,
                field: format!("/can/rx[{k}] (0x{:03X}) status", lc.rx[k].id),
                logged: logged.clone(),
                replayed: replayed.to_string(),
            })
        })
}

fn compare(lc: &LoggedCycle, json: &CycleJson, cmd: &[u8]) -> Option<Divergence> {
    let (_, raw) = lc.logged.as_ref()?;
    let bytes = serde_json::to_vec(json).unwrap_or_default();
    if &bytes != raw {
        let a: serde_json::Value = serde_json::from_slice(raw).unwrap_or_default();
        let b = serde_json::to_value(json).unwrap_or_default();
        let field = first_difference("", &a, &b)
            .unwrap_or_else(|| ("(encoding)".into(), a.to_string(), b.to_string()));
        return Some(Divergence {
            cycle: lc.timing.index,
            field: field.0,
            logged: field.1,
            replayed: field.2,
        });
    }
    match &lc.cmd {
        Some(logged) if logged.as_slice() != cmd => Some(Divergence {
            cycle: lc.timing.index,
            field: "BRAKE_CMD.data".into(),
            logged: hex(logged),
            replayed: hex(cmd),
        }),
        _ => None,
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02X}")).collect()
}

/// The path of the first differing leaf, and both values.
fn first_difference(
    path: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = first_difference(&p, va, vb) {
                            return Some(d);
                        }
                    }
                    None => return Some((p, va.to_string(), "(missing)".into())),
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (va, vb))| first_difference(&format!("{path}[{i}]"), va, vb)),
        _ if a == b => None,
        _ => Some((path.to_string(), a.to_string(), b.to_string())),
    }
}

/// What a run did, from its cycle records: for the side-by-side summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RunSummary {
    /// Cycles.
    pub cycles: u64,
    /// Cycles braking (Braking, or a Fault with the fallback requested).
    pub braking_cycles: u64,
    /// Distance to the lead vehicle when the car came to rest after
    /// braking, m (None: it did not, in the log).
    pub stop_gap_m: Option<f64>,
    /// RMS of V_v - V_d while braking, where V_v was measured, m/s.
    pub rms_v_error_mps: f64,
    /// Peak jerk from the wheel speeds at the control period, m/s^3.
    pub peak_jerk_mps3: f64,
    /// RMS of the commanded current while braking, A.
    pub rms_i_cmd_a: f64,
    /// Share of |I_fb| in |I_ff| + |I_fb| while braking.
    pub feedback_share: f64,
    /// Cycles that applied a learning update.
    pub learning_updates: u64,
}

impl RunSummary {
    /// The summary of a sequence of cycle records.
    pub fn of<'a>(cycles: impl IntoIterator<Item = &'a CycleJson>) -> Self {
        let mut s = Self::default();
        let (mut e2, mut ne, mut i2, mut fb, mut ff) = (0.0, 0u64, 0.0, 0.0, 0.0);
        let mut prev: Option<(f64, Option<f64>)> = None; // (v, a)
        let mut braked = false;
        for c in cycles {
            s.cycles += 1;
            let braking = c.brake_request;
            if braking {
                braked = true;
                s.braking_cycles += 1;
                i2 += c.i_cmd_a * c.i_cmd_a;
                fb += c.i_fb_a.abs();
                ff += c.i_ff_a.abs();
                if let Some(v) = c.v_actual_mps {
                    e2 += (v - c.v_desired_mps).powi(2);
                    ne += 1;
                }
            }
            if c.learning_applied {
                s.learning_updates += 1;
            }
            // Below the sensor's cut-off the wheel speed reads as absent.
            let v = c.v_actual_mps.unwrap_or(0.0);
            if braked && v == 0.0 && s.stop_gap_m.is_none() {
                s.stop_gap_m = c.lead_dist_m;
            }
            // Jerk only between measured speeds: the drop to "below the
            // cut-off" is the sensor's, not the car's.
            match (c.v_actual_mps.filter(|&v| v > 0.0), prev) {
                (Some(v), Some((pv, pa))) if c.dt_s > 0.0 => {
                    let a = (pv - v) / c.dt_s;
                    if let Some(pa) = pa {
                        s.peak_jerk_mps3 = s.peak_jerk_mps3.max(((a - pa) / c.dt_s).abs());
                    }
                    prev = Some((v, Some(a)));
                }
                (Some(v), _) => prev = Some((v, None)),
                (None, _) => prev = None,
            }
        }
        let n = s.braking_cycles.max(1) as f64;
        s.rms_v_error_mps = if ne > 0 { (e2 / ne as f64).sqrt() } else { 0.0 };
        s.rms_i_cmd_a = (i2 / n).sqrt();
        s.feedback_share = if fb + ff > 0.0 { fb / (fb + ff) } else { 0.0 };
        s
    }
}
