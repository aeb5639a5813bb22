//! The paper's experiments (section 3) in the lockstep simulation, beside
//! baselines, with metrics per trial, a report and figures; and a sweep
//! over the car and the road beyond the paper's conditions.
//!
//! - [`paper`]: step 1 (20 trials, eta 0.001), step 2 (eta 0.005), the
//!   generalisation tests with learning off, and the adaptation tests
//!   (+200 kg, 3 % downgrade) with learning on against off;
//! - baselines on the same scenarios: feedback only (`K_p` alone) and a PID
//!   tuned once on the nominal car (step 2) and then left alone;
//! - [`sweep`]: grade, added mass, pad friction, initial speed and A_max
//!   drawn at random (seeded), all cores, every law on every car;
//! - [`radar`]: the lead among a radar's tracks over drawn scenes (next
//!   lanes, parked cars, ghosts, slot changes, cut-ins) on a real car's
//!   vehicle profile;
//! - [`report`] writes `summary.json` and `REPORT.md`, [`plot`] the figures.

pub mod faults;
pub mod plants;
pub mod plot;
pub mod radar;
pub mod report;

use controller::plan::Shape;
use controller::{ControlLaw, Controller, G_MPS2, Network, Pattern};
use serde::Serialize;
use vplant::{CycleRecord, Lockstep, Observer, Scenario, ScenarioError, Summary};

/// Whose controller: the paper's, or felbrake's.
///
/// The wheel speed sensors read 0 below 3 km/h. The paper's controller takes
/// the reading as it is: below the cut-off the feedback sees the car as
/// stopped and learning goes on, which is what makes its car creep at about
/// 3 km/h on the downgrade with learning off; it plans once and never looks
/// at the radar again (`gap_feedback = false`). felbrake's closes the loop
/// on the radar every cycle, down to rest (see the controller crate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// As in the paper: the wheel reading at face value, no gap feedback.
    Paper,
    /// felbrake's controller.
    Felbrake,
}

impl Mode {
    /// The scenario's controller in this mode.
    pub fn apply(self, mut sc: Scenario) -> Scenario {
        if self == Self::Paper {
            sc.controller.v_sensor_min_mps = 0.0;
            sc.controller.gap_feedback = false;
            // The paper's controller has no Holding.
            sc.controller.hold_enabled = false;
        }
        sc
    }
    /// Name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Felbrake => "felbrake",
        }
    }
}

/// The time series of a trial, one point per control cycle.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Series {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Actual speed (ground truth), m/s.
    pub v_mps: Vec<f64>,
    /// Desired speed V_d, m/s (NaN before braking).
    pub v_des_mps: Vec<f64>,
    /// Brake pressure (ground truth), MPa.
    pub p_mpa: Vec<f64>,
    /// Commanded current, A.
    pub i_cmd_a: Vec<f64>,
    /// Feedforward current, A.
    pub i_ff_a: Vec<f64>,
    /// Feedback current, A.
    pub i_fb_a: Vec<f64>,
}

impl Series {
    /// Velocity error V_v - V_d while the pattern is followed.
    pub fn v_error(&self) -> Vec<(f64, f64)> {
        self.t_s
            .iter()
            .zip(self.v_mps.iter().zip(&self.v_des_mps))
            .filter(|(_, (_, d))| d.is_finite())
            .map(|(&t, (&v, &d))| (t, v - d))
            .collect()
    }
}

struct Recorder<'a>(&'a mut Series);
impl Observer for Recorder<'_> {
    fn on_cycle(&mut self, r: &CycleRecord<'_>) {
        let o = &r.out.outputs;
        let s = &mut *self.0;
        s.t_s.push(r.truth.t_s);
        s.v_mps.push(r.truth.v_mps);
        let following = matches!(o.state, controller::CtrlState::Braking);
        s.v_des_mps
            .push(if following { o.v_des_mps } else { f64::NAN });
        s.p_mpa.push(r.truth.p_brake_pa * 1e-6);
        s.i_cmd_a.push(o.i_cmd_a);
        s.i_ff_a.push(o.i_ff_a);
        s.i_fb_a.push(o.i_fb_a);
    }
}

/// The metrics of one trial (the list).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// RMS of V_v - V_d while following the pattern, m/s.
    pub rms_v_error_mps: f64,
    /// Largest |V_v - V_d|, m/s.
    pub max_v_error_mps: f64,
    /// Final gap minus the target gap, m (positive: short of the target).
    pub stop_error_m: f64,
    /// Speed at the end, m/s.
    pub final_speed_mps: f64,
    /// Peak deceleration, m/s^2.
    pub peak_decel_mps2: f64,
    /// Peak jerk, m/s^3.
    pub peak_jerk_mps3: f64,
    /// From the start of braking to rest, s (None: did not stop).
    pub time_to_stop_s: Option<f64>,
    /// Share of |I_fb| in the command.
    pub feedback_share: f64,
    /// Came to rest.
    pub stopped: bool,
    /// Smallest gap to the lead vehicle, m (negative: collision).
    pub min_gap_m: f64,
}

impl From<&Summary> for Metrics {
    fn from(s: &Summary) -> Self {
        Self {
            rms_v_error_mps: s.rms_v_error_mps,
            max_v_error_mps: s.max_v_error_mps,
            stop_error_m: s.stop_error_m,
            final_speed_mps: s.final_speed_mps,
            peak_decel_mps2: s.peak_decel_mps2,
            peak_jerk_mps3: s.peak_jerk_mps3,
            time_to_stop_s: s.time_to_stop_s,
            feedback_share: s.feedback_share,
            stopped: s.stopped,
            min_gap_m: s.min_gap_m,
        }
    }
}

/// One trial.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    /// Experiment (step1, step2, generalisation, adaptation, ...).
    pub experiment: String,
    /// How the controller read the sensor cut-off.
    pub mode: Mode,
    /// Scenario name.
    pub scenario: String,
    /// Control law.
    pub law: ControlLaw,
    /// Learning on.
    pub learning: bool,
    /// Trial number within its experiment, from 1.
    pub trial: u32,
    /// Metrics.
    pub metrics: Metrics,
    /// Learning updates in the trial.
    pub learning_updates: u64,
    /// Time series (not in summary.json; drawn in the figures).
    #[serde(skip)]
    pub series: Series,
}

/// Runs `sc` once with `ctrl`; returns the trial and the controller with
/// what it learned.
pub fn run_trial(
    experiment: &str,
    mode: Mode,
    sc: &Scenario,
    ctrl: Controller,
    law: ControlLaw,
    trial: u32,
) -> (Trial, Controller) {
    let learning = ctrl.config().learning;
    let mut sim = Lockstep::new(sc, ctrl);
    let mut series = Series::default();
    let s = sim.run(&mut Recorder(&mut series));
    let t = Trial {
        experiment: experiment.to_string(),
        mode,
        scenario: sc.name.clone(),
        law,
        learning,
        trial,
        metrics: Metrics::from(&s),
        learning_updates: s.learning_updates,
        series,
    };
    (t, sim.into_controller())
}

/// `sc` with its controller set to `law`, learning as given.
pub fn with_law(sc: &Scenario, law: ControlLaw, learning: bool) -> Scenario {
    let mut sc = sc.clone();
    sc.controller.law = law;
    // Only the paper's law has a network to learn.
    sc.controller.learning = learning && law == ControlLaw::Fel;
    sc
}

/// How long the experiments are.
#[derive(Debug, Clone, Copy)]
pub struct PaperOptions {
    /// Step-1 trials (paper: 20).
    pub step1_trials: u32,
    /// Seed of the initial weights (uniform in [-1, 1]; felbrake's output
    /// layer zero).
    pub seed: u64,
}

impl Default for PaperOptions {
    fn default() -> Self {
        Self {
            step1_trials: 20,
            seed: 1,
        }
    }
}

/// The gains of the PID baseline and how they were found.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PidTuning {
    /// K_p, A per m/s.
    pub kp: f64,
    /// K_i, A per m.
    pub ki: f64,
    /// K_d, A per m/s^2.
    pub kd: f64,
    /// The cost at the chosen gains (RMS velocity error + 0.5 |stop error|).
    pub cost: f64,
    /// Gain sets tried.
    pub tried: usize,
}

impl PidTuning {
    /// The baseline law with these gains.
    pub fn law(&self) -> ControlLaw {
        pid(self.kp, self.ki, self.kd)
    }
}

/// The PID baseline with gains `kp` (A per m/s), `ki` (A per m), `kd` (A
/// per m/s^2).
pub fn pid(kp: f64, ki: f64, kd: f64) -> ControlLaw {
    ControlLaw::Pid {
        kp_a_per_mps: kp,
        ki_a_per_m: ki,
        kd_a_per_mps2: kd,
    }
}

fn cost(m: &Metrics) -> f64 {
    if m.min_gap_m < 0.0 || !m.stopped {
        return 1e3 + m.final_speed_mps - m.min_gap_m.min(0.0);
    }
    m.rms_v_error_mps + 0.5 * m.stop_error_m.abs()
}

/// Tunes the PID once, on the nominal car of step 2, by a grid search;
/// the gains are then used unchanged on every other car and road.
pub fn tune_pid(step2: &Scenario) -> PidTuning {
    let mut best = PidTuning {
        kp: 1.0,
        ki: 0.0,
        kd: 0.0,
        cost: f64::INFINITY,
        tried: 0,
    };
    let grid: Vec<(f64, f64, f64)> = [0.5, 1.0, 2.0, 3.0, 4.0]
        .iter()
        .flat_map(|&kp| {
            [0.0, 0.25, 0.5, 1.0, 2.0, 4.0]
                .iter()
                .flat_map(move |&ki| [0.0, 0.1, 0.3].iter().map(move |&kd| (kp, ki, kd)))
        })
        .collect();
    use rayon::prelude::*;
    let results: Vec<((f64, f64, f64), f64)> = grid
        .par_iter()
        .map(|&(kp, ki, kd)| {
            let law = pid(kp, ki, kd);
            let sc = with_law(step2, law, false);
            let (t, _) = run_trial(
                "tuning",
                Mode::Felbrake,
                &sc,
                Controller::new(sc.controller),
                law,
                1,
            );
            ((kp, ki, kd), cost(&t.metrics))
        })
        .collect();
    best.tried = results.len();
    for ((kp, ki, kd), c) in results {
        if c < best.cost {
            best = PidTuning {
                kp,
                ki,
                kd,
                cost: c,
                tried: best.tried,
            };
        }
    }
    best
}

/// Everything the paper experiments produce.
#[derive(Debug, Clone, Serialize)]
pub struct PaperResults {
    /// Every trial of every experiment and law.
    pub trials: Vec<Trial>,
    /// The PID baseline's gains.
    pub pid: PidTuning,
    /// The weights after step 1 (felbrake's controller).
    #[serde(skip)]
    pub weights_step1: Option<Network>,
    /// The weights after step 2 (the start of generalisation and adaptation).
    #[serde(skip)]
    pub weights_step2: Option<Network>,
    /// The weights after step 2 of FEL as in the paper.
    #[serde(skip)]
    pub paper_weights_step2: Option<Network>,
}

impl PaperResults {
    /// The trials of an experiment and law, in a mode.
    pub fn find<'a>(
        &'a self,
        mode: Mode,
        experiment: &'a str,
        law: &'a str,
    ) -> impl Iterator<Item = &'a Trial> + 'a {
        self.trials
            .iter()
            .filter(move |t| t.mode == mode && t.experiment == experiment && t.law.name() == law)
    }
}

fn builtin(name: &str) -> Result<Scenario, ScenarioError> {
    Scenario::builtin(name)
}

/// FEL through the paper's sequence in `mode`: step 1, step 2 from its
/// weights, then generalisation and adaptation from the step-2 weights.
fn fel_sequence(
    mode: Mode,
    o: &PaperOptions,
    trials: &mut Vec<Trial>,
    progress: &mut impl FnMut(&str),
) -> Result<(Network, Network), ScenarioError> {
    let net = step1_sequence(mode, o, trials, progress)?;
    fel_after_step1(mode, net, trials, progress)
}

/// The paper's step 1 in a mode: eta 0.001, `step1_trials` trials, from
/// the mode's initial weights drawn from the seed
/// (`controller::law::initial_network`: uniform in [-1, 1] as in the
/// paper, felbrake's with the output layer zero); returns the weights
/// after the last.
fn step1_sequence(
    mode: Mode,
    o: &PaperOptions,
    trials: &mut Vec<Trial>,
    progress: &mut impl FnMut(&str),
) -> Result<Network, ScenarioError> {
    let m = mode.name();
    let step1 = mode.apply(builtin("step1")?);
    let mut net = controller::law::initial_network(&step1.controller, o.seed);
    for k in 1..=o.step1_trials {
        let (t, c) = run_trial(
            "step1",
            mode,
            &step1,
            Controller::with_network(step1.controller, net),
            ControlLaw::Fel,
            k,
        );
        progress(&format!(
            "[{m}] step 1 trial {k:2}: RMS velocity error {:.3} m/s, feedback share {:.3}",
            t.metrics.rms_v_error_mps, t.metrics.feedback_share
        ));
        trials.push(t);
        net = *c.network();
    }
    Ok(net)
}

/// The weights felbrake ships (`daemon/weights/shipped.json`): felbrake's
/// controller after the paper's step 1 (20 trials, seed 1). Deterministic:
/// a test regenerates them and compares.
pub fn shipped_weights() -> Result<Network, ScenarioError> {
    step1_sequence(
        Mode::Felbrake,
        &PaperOptions::default(),
        &mut Vec::new(),
        &mut |_| {},
    )
}

/// Step 2, generalisation and adaptation from the step-1 weights `net`;
/// returns the step-1 and step-2 weights.
fn fel_after_step1(
    mode: Mode,
    net: Network,
    trials: &mut Vec<Trial>,
    progress: &mut impl FnMut(&str),
) -> Result<(Network, Network), ScenarioError> {
    let m = mode.name();
    let w1 = net;
    // 2. Step 2: from the step-1 weights, eta 0.005, the first trial.
    let step2 = mode.apply(builtin("step2")?);
    let (t, c) = run_trial(
        "step2",
        mode,
        &step2,
        Controller::with_network(step2.controller, net),
        ControlLaw::Fel,
        1,
    );
    progress(&format!(
        "[{m}] step 2 trial 1: stop error {:+.3} m",
        t.metrics.stop_error_m
    ));
    trials.push(t);
    let w2 = *c.network();

    // 3. Generalisation (learning off) and 4. adaptation (on against off).
    let cases: [(&str, &str, bool); 6] = [
        ("generalisation", "gen_20kph_0.2g", false),
        ("generalisation", "gen_30kph_0.15g", false),
        ("adaptation", "mass_plus200", true),
        ("adaptation", "mass_plus200", false),
        ("adaptation", "downgrade3", true),
        ("adaptation", "downgrade3", false),
    ];
    for (exp, name, learning) in cases {
        let t = fel_trial(exp, mode, name, w2, learning)?;
        progress(&format!(
            "[{m}] {name} learning {}: {}, stop error {:+.3} m, final speed {:.2} km/h",
            if learning { "on" } else { "off" },
            if t.metrics.stopped {
                "stopped"
            } else {
                "did not stop"
            },
            t.metrics.stop_error_m,
            t.metrics.final_speed_mps * 3.6
        ));
        trials.push(t);
    }
    Ok((w1, w2))
}

/// One FEL trial of the built-in scenario `name` from the weights `net`.
fn fel_trial(
    exp: &str,
    mode: Mode,
    name: &str,
    net: Network,
    learning: bool,
) -> Result<Trial, ScenarioError> {
    let sc = with_law(&mode.apply(builtin(name)?), ControlLaw::Fel, learning);
    let ctrl = Controller::with_network(sc.controller, net);
    Ok(run_trial(exp, mode, &sc, ctrl, ControlLaw::Fel, 1).0)
}

/// The experiment name of [`learning_counterparts`]'s trials.
pub const COUNTERPART: &str = "learning on against off";

/// With felbrake's controller, the trials the paper's sequence runs with
/// learning on or off only, run the other way too (step 2 off from the
/// step-1 weights, the generalisation cases on from the step-2 weights), so
/// that every scenario has learning on against off: whether learning makes
/// the stop rougher (issue 13's check, the 10 ms peak jerk within 1.5 times
/// of learning off).
fn learning_counterparts(
    w1: Network,
    w2: Network,
    trials: &mut Vec<Trial>,
    progress: &mut impl FnMut(&str),
) -> Result<(), ScenarioError> {
    for (name, net, learning) in [
        ("step2", w1, false),
        ("gen_20kph_0.2g", w2, true),
        ("gen_30kph_0.15g", w2, true),
    ] {
        let t = fel_trial(COUNTERPART, Mode::Felbrake, name, net, learning)?;
        progress(&format!(
            "[felbrake] {name} learning {}: stop error {:+.3} m, peak jerk {:.2} m/s^3",
            if learning { "on" } else { "off" },
            t.metrics.stop_error_m,
            t.metrics.peak_jerk_mps3
        ));
        trials.push(t);
    }
    Ok(())
}

/// Runs the paper's experiments (FEL as in the paper, and with felbrake's
/// cut-off handling) and the baselines. `progress` is called with a line
/// for each finished trial.
pub fn paper(
    o: &PaperOptions,
    mut progress: impl FnMut(&str),
) -> Result<PaperResults, ScenarioError> {
    let mut trials = Vec::new();
    let (_, paper_w2) = fel_sequence(Mode::Paper, o, &mut trials, &mut progress)?;
    let (w1, w2) = fel_sequence(Mode::Felbrake, o, &mut trials, &mut progress)?;
    learning_counterparts(w1, w2, &mut trials, &mut progress)?;

    // The PID baseline, tuned once on the nominal car (step 2).
    let step2 = builtin("step2")?;
    let pid = tune_pid(&step2);
    progress(&format!(
        "PID tuned on step 2 ({} gain sets): K_p {} K_i {} K_d {}",
        pid.tried, pid.kp, pid.ki, pid.kd
    ));
    let pid_law = pid.law();
    // Baselines on every scenario, with felbrake's controller.
    for law in [ControlLaw::FeedbackOnly, pid_law] {
        for (exp, name) in [
            ("step1", "step1"),
            ("step2", "step2"),
            ("generalisation", "gen_20kph_0.2g"),
            ("generalisation", "gen_30kph_0.15g"),
            ("adaptation", "mass_plus200"),
            ("adaptation", "downgrade3"),
        ] {
            let sc = with_law(&builtin(name)?, law, false);
            let (t, _) = run_trial(
                exp,
                Mode::Felbrake,
                &sc,
                Controller::new(sc.controller),
                law,
                1,
            );
            progress(&format!(
                "{} on {name}: stop error {:+.3} m, RMS velocity error {:.3} m/s",
                law.name(),
                t.metrics.stop_error_m,
                t.metrics.rms_v_error_mps
            ));
            trials.push(t);
        }
    }
    Ok(PaperResults {
        trials,
        pid,
        weights_step1: Some(w1),
        weights_step2: Some(w2),
        paper_weights_step2: Some(paper_w2),
    })
}

/// One car, road and lead of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SweepPoint {
    /// Road grade, % (negative: downhill).
    pub grade_pct: f64,
    /// Added mass, kg.
    pub added_mass_kg: f64,
    /// Pad friction against nominal (1 = nominal).
    pub pad_mu_scale: f64,
    /// Tyre-road friction coefficient.
    pub tyre_mu: f64,
    /// Initial speed, km/h.
    pub v0_kph: f64,
    /// A_max of the pattern, G.
    pub a_max_g: f64,
    /// The engine torque for the initial speed is held (false: clutch out).
    pub torque_held: bool,
    /// The lead drives at our speed and brakes to a stop at this rate,
    /// m/s^2 (None: it stands from the start).
    pub lead_decel_mps2: Option<f64>,
    /// The stop can be made: coasting alone does not stop short of the
    /// target, and the brake at i_max from the reaction allowed
    /// (`LEAD_REACTION_S` behind a braking lead) stops at or short of it
    /// (see [`feasible`]).
    pub feasible: bool,
}

/// When a braking lead starts to brake, s.
pub const LEAD_BRAKE_AT_S: f64 = 1.0;
/// Reaction allowed for a braking lead in the feasibility check, s.
pub const LEAD_REACTION_S: f64 = 0.5;
/// Time gap to a moving lead at the start, s.
pub const LEAD_HEADWAY_S: f64 = 2.0;

/// A sweep run's metrics (the names), from the ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SweepMetrics {
    /// Final gap minus the target gap, m (positive: short of it).
    pub stop_error_m: f64,
    /// Smallest gap to the lead, m (negative: collision).
    pub min_gap_m: f64,
    /// Peak rate of change of the acceleration averaged over 1 s,
    /// `|a(t) - a(t - 1 s)| / 1 s` on 10 ms averages, while moving, m/s^3
    /// (as ISO 15622 states its limit).
    pub jerk_1s_peak_mps3: f64,
    /// Peak jerk of the minimum-jerk pattern as first planned,
    /// `1.5 A_max^2 / V_in`, m/s^3.
    pub pattern_jerk_mps3: f64,
    /// Peak jerk of the first plan itself, what following it exactly
    /// costs, m/s^3: `pattern_jerk_mps3` where it is the paper's pattern;
    /// where the paper's pattern cannot stop within the limits (mostly
    /// behind a lead braking, seen close), the ramp's jerk of the least-jerk
    /// stop within them, or the peak of the minimum-jerk stop from the
    /// car's state.
    pub first_plan_jerk_mps3: f64,
    /// Behind a braking lead, what the stop itself needs: the peak 1 s
    /// jerk (as `jerk_1s_peak_mps3`) of the minimum-jerk stop from the
    /// reaction the feasibility check allows (`LEAD_REACTION_S` after the
    /// lead begins to brake, the car as it has coasted until then, with
    /// its speed and acceleration) to the target, with where the lead
    /// comes to rest known exactly then; m/s^3. Not a bound: felbrake
    /// first plans about 0.2 s after a firm lead's onset, and the
    /// least-jerk stop needs less (`least_jerk_mps3`). None behind a
    /// standing lead (the pattern is that stop).
    pub needed_jerk_mps3: Option<f64>,
    /// Behind a braking lead, the least 1 s jerk any stop to the target
    /// needs, begun at each of [`LEAST_JERK_REACTIONS_S`] after the lead
    /// begins to brake: the stop of least peak jerk within the emergency
    /// limit, the tyres' and the brake's ([`least_jerk_mps3`]), with where
    /// the lead comes to rest known exactly then; m/s^3. A bound on every
    /// controller that reacts no sooner, where `needed_jerk_mps3` is the
    /// paper's shape of stop (whose jerk is greatest at its start). None
    /// behind a standing lead.
    pub least_jerk_mps3: Option<[f64; 3]>,
    /// Peak rate of change over 1 s of the deceleration the controller
    /// asked for (`G_d` as it followed its plans: re-plans, re-anchoring
    /// and the speed scale included), on its own cycles while braking,
    /// m/s^3: the jerk of what the car was made to follow.
    /// `jerk_1s_peak_mps3` minus this is what following it added (the
    /// brake's lag, the model's errors, the feedback).
    pub plan_jerk_1s_mps3: f64,
    /// Peak deceleration averaged over 2 s, m/s^2.
    pub decel_2s_peak_mps2: f64,
    /// How far the car moved after first coming to rest, m.
    pub rolled_after_stop_m: f64,
    /// Came to rest and stayed.
    pub stopped: bool,
    /// Peak jerk of the 10 ms averages, m/s^3.
    pub peak_jerk_mps3: f64,
    /// Learning updates.
    pub learning_updates: u64,
    /// Cycles with the safety floor engaged.
    pub floor_cycles: u32,
}

/// A sweep point's result for one law, hold on or off.
#[derive(Debug, Clone, Serialize)]
pub struct SweepResult {
    /// The car, road and lead.
    pub point: SweepPoint,
    /// The law.
    pub law: ControlLaw,
    /// Holding enabled.
    pub hold: bool,
    /// Metrics.
    pub metrics: SweepMetrics,
}

/// The sweep's points: `n` draws, uniform in each range, seeded; a third
/// of them with a lead braking to a stop.
pub fn sweep_points(n: usize, seed: u64) -> Vec<SweepPoint> {
    let base = Scenario::builtin("step2").ok();
    let mut rng = vplant::rng::Rng::new(seed, 77);
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
    (0..n)
        .map(|k| {
            let mut p = SweepPoint {
                grade_pct: u(-6.0, 6.0),
                added_mass_kg: u(0.0, 400.0),
                pad_mu_scale: u(0.7, 1.3),
                tyre_mu: u(0.5, 1.0),
                v0_kph: u(10.0, 60.0),
                a_max_g: u(0.15, 0.3),
                torque_held: u(0.0, 1.0) < 0.5,
                lead_decel_mps2: None,
                feasible: false,
            };
            let decel = u(1.0, 5.0);
            if k % 3 == 2 {
                p.lead_decel_mps2 = Some(decel);
            }
            if let Some(b) = &base {
                p.feasible = feasible(&sweep_scenario(b, &p));
            }
            p
        })
        .collect()
}

/// Where the target is, from our start, m: `stop_gap` behind where the
/// lead comes to rest.
fn target_x_m(sc: &Scenario) -> f64 {
    let v = sc.lead.v_kph / 3.6;
    let lead_stop = if v > 0.0 {
        sc.lead.distance_m + v * sc.lead.brake_at_s + v * v / (2.0 * sc.lead.decel_mps2)
    } else {
        sc.lead.distance_m
    };
    lead_stop - sc.controller.stop_gap_m
}

/// Whether the stop can be made at all, by the plant model itself (1 ms
/// steps): (1) the car coasting with the brake off (grade, rolling
/// resistance, drag, the engine if held) does not come to rest short of the
/// target, and (2) the brake commanded to `i_max` from the reaction
/// allowed, through the actuator's dead time, lag and hysteresis and
/// limited by the tyres, brings the car to rest at or short of it. The
/// reaction is the start for a standing lead and `LEAD_REACTION_S` after a
/// braking lead begins to brake (nothing can know of its braking before it
/// begins, and the radar needs a few cycles to see it): an allowance, not
/// the earliest moment (felbrake first plans about 0.2 s after a firm
/// lead's onset): every point called feasible can be stopped even by a
/// controller that reacts that late.
pub fn feasible(sc: &Scenario) -> bool {
    let x_t = target_x_m(sc);
    let dt = 1e-3;
    let rest_x = |t_brake_s: Option<f64>| {
        let mut car = vplant::vehicle::Vehicle::new(sc.vehicle, sc.road, sc.drive);
        let mut act = vplant::actuator::Actuator::new(sc.actuator, dt);
        let mut t = 0.0;
        while car.motion().v_mps > 0.0 && car.motion().x_m <= x_t && t < 600.0 {
            let i = match t_brake_s {
                Some(tb) if t >= tb => sc.controller.i_max_a,
                _ => 0.0,
            };
            let p = act.step(i, dt);
            car.step(p, dt);
            t += dt;
        }
        car.motion().x_m
    };
    let t_react = if sc.lead.v_kph > 0.0 {
        sc.lead.brake_at_s + LEAD_REACTION_S
    } else {
        0.0
    };
    rest_x(None) > x_t && rest_x(Some(t_react)) <= x_t
}

/// The scenario of a sweep point: `base` (step 2) with the car, road and
/// lead changed. A standing lead is placed so that the pattern at the
/// point's A_max is feasible with 30 % to spare; a braking lead drives at
/// our speed `LEAD_HEADWAY_S` ahead and brakes at `LEAD_BRAKE_AT_S`.
pub fn sweep_scenario(base: &Scenario, p: &SweepPoint) -> Scenario {
    let mut sc = base.clone();
    sc.name = format!(
        "sweep g{:+.1}% m+{:.0} mu{:.2} tyre{:.2} v{:.0} a{:.3} {}{}",
        p.grade_pct,
        p.added_mass_kg,
        p.pad_mu_scale,
        p.tyre_mu,
        p.v0_kph,
        p.a_max_g,
        if p.torque_held { "held" } else { "cut" },
        p.lead_decel_mps2
            .map_or(String::new(), |d| format!(" lead-brakes{d:.1}")),
    );
    sc.road.grade_pct = p.grade_pct;
    sc.vehicle.added_mass_kg = p.added_mass_kg;
    sc.vehicle.pad_mu_scale = p.pad_mu_scale;
    sc.vehicle.tyre_mu = p.tyre_mu;
    sc.vehicle.v0_kph = p.v0_kph;
    if p.torque_held {
        sc.drive = vplant::vehicle::Drive::Held {
            v_ref_kph: p.v0_kph,
        };
    }
    let a = p.a_max_g * G_MPS2;
    sc.controller.a_max_mps2 = a;
    let v = p.v0_kph / 3.6;
    let duration = match p.lead_decel_mps2 {
        None => {
            // The shortest L_s with a feasible pattern, with 30 % to spare.
            let mut l_s = v * v / (2.0 * a);
            while Pattern::new(v, a, l_s).is_err() && l_s < 500.0 {
                l_s *= 1.05;
            }
            l_s *= 1.3;
            sc.controller.plan_range_m = l_s;
            sc.lead.distance_m = sc.controller.stop_gap_m + l_s + 0.5;
            Pattern::new(v, a, l_s).map_or(30.0, |pt| pt.duration_s())
        }
        Some(d) => {
            sc.lead.v_kph = p.v0_kph;
            sc.lead.brake_at_s = LEAD_BRAKE_AT_S;
            sc.lead.decel_mps2 = d;
            sc.lead.distance_m = sc.controller.stop_gap_m + LEAD_HEADWAY_S * v;
            sc.controller.plan_range_m = target_x_m(&sc) + 5.0;
            LEAD_BRAKE_AT_S + 2.0 * v / a + v / d
        }
    };
    sc.end.max_s = duration + 15.0;
    sc
}

/// [`SweepMetrics::needed_jerk_mps3`] of a scenario (None behind a
/// standing lead, or when no such stop exists). Until the reaction the car
/// coasts as the plant moves it (brake off: downhill with the clutch out
/// it gathers speed, on the flat it slows a little), and the stop begins
/// from that speed and acceleration, continuous with it: the 1 s jerk is
/// measured from the acceleration the car really had, so a stop that
/// begins accelerating at 0.3 m/s^2 needs about 0.3 m/s^3 more than one that
/// begins at constant speed.
pub fn needed_jerk_mps3(sc: &Scenario) -> Option<f64> {
    stop_jerk_1s_mps3(sc, LEAD_REACTION_S, |v, d, l, _| {
        controller::segment::Segment::new(v, d, l).map(Shape::FromState)
    })
}

/// Reactions after a braking lead begins to brake at which
/// [`SweepMetrics::least_jerk_mps3`] is measured, s: at its onset (no
/// controller can begin sooner), at 0.2 s (the second cycle after it, when
/// felbrake first plans behind a lead braking firmly) and at
/// `LEAD_REACTION_S`.
pub const LEAST_JERK_REACTIONS_S: [f64; 3] = [0.0, 0.2, LEAD_REACTION_S];

/// [`SweepMetrics::least_jerk_mps3`] of a scenario at reaction
/// `t_react_s`: the stop of least peak jerk to the target within the
/// deceleration the car may use at all (the emergency limit, or if less the
/// tyres' or the brake's at the controller's full current, as the car is
/// then), begun from the car as it has coasted until then. None behind a
/// standing lead, or where no such stop reaches the target.
pub fn least_jerk_mps3(sc: &Scenario, t_react_s: f64) -> Option<f64> {
    let limit = sc
        .controller
        .a_emergency_mps2
        .min(sc.vehicle.tyre_mu * G_MPS2);
    let p_full_pa = sc.actuator.rising_pressure_pa(sc.controller.i_max_a);
    stop_jerk_1s_mps3(sc, t_react_s, |v, d, l, car| {
        // The brake at full pressure, one plant step on from the car as it
        // is (its drive, grade, drag and tyres included).
        let mut braked = car.clone();
        braked.step(p_full_pa, 1e-3);
        let full = -braked.motion().a_mps2;
        controller::trapezoid::Trapezoid::new(v, d, l, limit.min(full)).map(Shape::Bounded)
    })
}

/// The peak 1 s jerk (as [`SweepMetrics::jerk_1s_peak_mps3`]) of the stop
/// `plan(v, decel, distance, car)` gives behind a braking lead, begun
/// `t_react_s` after the lead brakes from the car as it has coasted until
/// then, to the target. None behind a standing lead.
fn stop_jerk_1s_mps3(
    sc: &Scenario,
    t_react_s: f64,
    plan: impl Fn(f64, f64, f64, &vplant::vehicle::Vehicle) -> Option<Shape>,
) -> Option<f64> {
    if sc.lead.v_kph <= 0.0 {
        return None;
    }
    let t_react = sc.lead.brake_at_s + t_react_s;
    // The coast on the metric's grid: 10 ms averages of 1 ms steps, the
    // last second of them kept for the first second of the stop.
    let mut car = vplant::vehicle::Vehicle::new(sc.vehicle, sc.road, sc.drive);
    let steps = (t_react / 0.01).round() as usize;
    let mut coast = vec![0.0; steps];
    for a10 in &mut coast {
        let mut sum = 0.0;
        for _ in 0..10 {
            car.step(0.0, 1e-3);
            sum += car.motion().a_mps2;
        }
        *a10 = sum / 10.0;
    }
    let m = car.motion();
    let stop = plan(m.v_mps, -m.a_mps2, target_x_m(sc) - m.x_m, &car)?;
    // The acceleration on the grid (the stop's after the reaction, the
    // coast's before it) against its value 1 s earlier, while moving
    // faster than 0.1 m/s.
    let n = (stop.duration_s() / 0.01).ceil() as usize;
    let a = |k: usize| -stop.at(k as f64 * 0.01).a_mps2;
    let first = coast.first().copied().unwrap_or(0.0);
    let before = |k: usize| match k.checked_sub(100) {
        Some(j) => a(j),
        None => (coast.len() + k)
            .checked_sub(100)
            .and_then(|j| coast.get(j).copied())
            .unwrap_or(first),
    };
    let peak = (0..=n)
        .filter(|&k| stop.at(k as f64 * 0.01).v_mps > 0.1)
        .map(|k| (a(k) - before(k)).abs())
        .fold(0.0, f64::max);
    Some(peak)
}

/// Watches a sweep run for its metrics.
struct SweepObserver {
    acc_sum: f64,
    acc_n: u32,
    /// 10 ms averages of the last 2 s (ring).
    ring: [f64; 200],
    filled: usize,
    head: usize,
    braking: bool,
    rest_x: Option<f64>,
    /// The deceleration asked for in the last cycles and their times, ns
    /// (ring; 0 asked outside Braking).
    asked: [(u64, f64); ASKED_CYCLES],
    asked_head: usize,
    m: SweepMetrics,
}

/// Cycles of asked deceleration kept: over a second of 100 ms cycles, with
/// room for a late one.
const ASKED_CYCLES: usize = 16;

impl SweepObserver {
    fn new() -> Self {
        Self {
            acc_sum: 0.0,
            acc_n: 0,
            ring: [0.0; 200],
            filled: 0,
            head: 0,
            braking: false,
            rest_x: None,
            asked: [(0, 0.0); ASKED_CYCLES],
            asked_head: 0,
            m: SweepMetrics {
                stop_error_m: f64::NAN,
                min_gap_m: f64::INFINITY,
                jerk_1s_peak_mps3: 0.0,
                pattern_jerk_mps3: f64::NAN,
                first_plan_jerk_mps3: f64::NAN,
                needed_jerk_mps3: None,
                least_jerk_mps3: None,
                plan_jerk_1s_mps3: 0.0,
                decel_2s_peak_mps2: 0.0,
                rolled_after_stop_m: 0.0,
                stopped: false,
                peak_jerk_mps3: 0.0,
                learning_updates: 0,
                floor_cycles: 0,
            },
        }
    }
}

impl Observer for SweepObserver {
    fn on_cycle(&mut self, r: &CycleRecord<'_>) {
        let o = &r.out.outputs;
        if o.state == controller::CtrlState::Braking && !self.braking {
            self.braking = true;
            if o.v_des_mps > 0.0 {
                self.m.pattern_jerk_mps3 = 1.5 * o.a_max_mps2 * o.a_max_mps2 / o.v_des_mps;
            }
            if let Some(p) = r.pattern {
                self.m.first_plan_jerk_mps3 = p.peak_jerk_mps3();
            }
        }
        self.m.floor_cycles += u32::from(o.flags.floor_active);
        let braking_now = o.state == controller::CtrlState::Braking;
        let g = if braking_now { o.a_des_mps2 } else { 0.0 };
        // The newest cycle at least a second old (to within a millisecond
        // of the cycle's jitter).
        let then = r.t_ns.checked_sub(999_000_000).and_then(|t_then| {
            self.asked
                .iter()
                .filter(|(t, _)| *t > 0 && *t <= t_then)
                .max_by_key(|(t, _)| *t)
                .map(|&(_, g)| g)
        });
        if braking_now && let Some(g_then) = then {
            self.m.plan_jerk_1s_mps3 = self.m.plan_jerk_1s_mps3.max((g - g_then).abs());
        }
        self.asked[self.asked_head] = (r.t_ns.max(1), g);
        self.asked_head = (self.asked_head + 1) % ASKED_CYCLES;
    }
    fn on_step(&mut self, t: &vplant::Truth) {
        if self.braking {
            if t.v_mps == 0.0 && self.rest_x.is_none() {
                self.rest_x = Some(t.x_m);
            }
            if let Some(x0) = self.rest_x {
                self.m.rolled_after_stop_m = self.m.rolled_after_stop_m.max((t.x_m - x0).abs());
            }
        }
        self.acc_sum += t.a_mps2;
        self.acc_n += 1;
        if self.acc_n < 10 {
            return;
        }
        let a10 = self.acc_sum / f64::from(self.acc_n);
        self.acc_sum = 0.0;
        self.acc_n = 0;
        self.ring[self.head] = a10;
        self.head = (self.head + 1) % self.ring.len();
        self.filled = (self.filled + 1).min(self.ring.len());
        if !self.braking {
            return;
        }
        if self.filled > 100 && t.v_mps.abs() > 0.1 {
            let back = (self.head + self.ring.len() - 101) % self.ring.len();
            let j = (a10 - self.ring[back]).abs();
            self.m.jerk_1s_peak_mps3 = self.m.jerk_1s_peak_mps3.max(j);
        }
        if self.filled == self.ring.len() {
            let mean = self.ring.iter().sum::<f64>() / self.ring.len() as f64;
            self.m.decel_2s_peak_mps2 = self.m.decel_2s_peak_mps2.max(-mean);
        }
    }
}

/// Runs every law on every point, with Holding on and off, in parallel;
/// `tick` after each run.
pub fn sweep(
    base: &Scenario,
    points: &[SweepPoint],
    laws: &[ControlLaw],
    w_fel: Network,
    tick: impl Fn() + Sync,
) -> Vec<SweepResult> {
    use rayon::prelude::*;
    let jobs: Vec<(SweepPoint, ControlLaw, bool)> = [true, false]
        .iter()
        .flat_map(|&hold| {
            points
                .iter()
                .flat_map(move |p| laws.iter().map(move |l| (*p, *l, hold)))
        })
        .collect();
    jobs.par_iter()
        .map(|&(point, law, hold)| {
            let mut sc = with_law(&sweep_scenario(base, &point), law, law == ControlLaw::Fel);
            sc.controller.hold_enabled = hold;
            let r = sweep_run(&sc, point, w_fel, None);
            tick();
            r
        })
        .collect()
}

/// One sweep run of `sc` (its law and hold setting as configured) at
/// `point`, on felbrake's own message set or on `vehicle`'s.
pub fn sweep_run(
    sc: &Scenario,
    point: SweepPoint,
    w_fel: Network,
    vehicle: Option<std::sync::Arc<can_defs::profile::Vehicle>>,
) -> SweepResult {
    let law = sc.controller.law;
    let ctrl = match law {
        ControlLaw::Fel => Controller::with_network(sc.controller, w_fel),
        _ => Controller::new(sc.controller),
    };
    let mut sim = Lockstep::new(sc, ctrl);
    if let Some(v) = vehicle {
        sim = sim.on_vehicle(v);
    }
    let mut obs = SweepObserver::new();
    let s = sim.run(&mut obs);
    let mut m = obs.m;
    m.stop_error_m = s.stop_error_m;
    m.min_gap_m = s.min_gap_m;
    m.stopped = s.stopped;
    m.peak_jerk_mps3 = s.peak_jerk_mps3;
    m.learning_updates = s.learning_updates;
    m.needed_jerk_mps3 = needed_jerk_mps3(sc);
    let least = LEAST_JERK_REACTIONS_S.map(|t| least_jerk_mps3(sc, t));
    m.least_jerk_mps3 = match least {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        _ => None,
    };
    SweepResult {
        point,
        law,
        hold: sc.controller.hold_enabled,
        metrics: m,
    }
}

/// p50, p95 and max of a sample (NaN when empty).
pub fn quantiles(mut xs: Vec<f64>) -> (f64, f64, f64) {
    xs.retain(|x| x.is_finite());
    if xs.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    xs.sort_by(f64::total_cmp);
    let q = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.95), xs[xs.len() - 1])
}
