//! The safety envelope under injected faults: the lockstep simulation of
//! step 2 (FEL with its step-1 weights, felbrake's controller) with
//! one fault at a time, on the wire, in the sensors, at the driver, in the
//! actuator or in the network; and the controller alone fed non-finite
//! and absurd inputs. For each: the state the controller reaches and in how
//! many cycles, what it commands, and whether the car stops short of the
//! lead vehicle.

use std::fmt::Write as _;
use std::path::Path;

use controller::{Controller, CtrlState, DriverInputs, FaultCode, Inputs, LeadInput, Network};
use serde::Serialize;
use vplant::scenario::{DriverEvent, FaultKind, FaultSpec, MessageName};
use vplant::{CycleRecord, Lockstep, Observer, Scenario, ScenarioError};

/// Faults begin here, s: braking began at 0.3 s, the car is at about 26 km/h.
pub const ONSET_S: f64 = 3.0;

/// One row of the matrix.
#[derive(Debug, Clone, Serialize)]
pub struct FaultRow {
    /// What was injected.
    pub fault: String,
    /// The state the controller was in at the end.
    pub final_state: CtrlState,
    /// The first fault code raised after the onset (None: none).
    pub fault_code: FaultCode,
    /// Cycles from the onset to the first change of state after it (None: no change).
    pub cycles_to_react: Option<u64>,
    /// The state it changed to.
    pub reacted_to: Option<CtrlState>,
    /// Command in the last cycle, A.
    pub final_i_cmd_a: f64,
    /// Largest command after the onset, A.
    pub max_i_cmd_a: f64,
    /// The car came to rest.
    pub stopped: bool,
    /// Closest gap to the lead vehicle, m (negative: collision).
    pub min_gap_m: f64,
    /// Final gap minus the target gap, m.
    pub stop_error_m: f64,
    /// Stopped short of the lead vehicle.
    pub short_of_lead: bool,
    /// Whether physics allows stopping short (false: the brake itself
    /// failed, or no command reaches it).
    pub physics_allows: bool,
    /// The driver took over (the car is the driver's; vplant does not model
    /// the driver's own braking).
    pub driver_in_control: bool,
    /// Frames the controller rejected.
    pub frames_rejected: u64,
}

struct Watch {
    onset_ns: u64,
    state_at_onset: Option<CtrlState>,
    first_change: Option<(u64, CtrlState)>,
    first_fault: FaultCode,
    max_i: f64,
    last_i: f64,
    cycles_after: u64,
}

impl Observer for Watch {
    fn on_cycle(&mut self, r: &CycleRecord<'_>) {
        let o = &r.out.outputs;
        self.last_i = o.i_cmd_a;
        if r.t_ns < self.onset_ns {
            self.state_at_onset = Some(o.state);
            return;
        }
        self.cycles_after += 1;
        self.max_i = self.max_i.max(o.i_cmd_a);
        if self.first_fault == FaultCode::None && o.fault != FaultCode::None {
            self.first_fault = o.fault;
        }
        if self.first_change.is_none() && Some(o.state) != self.state_at_onset {
            self.first_change = Some((self.cycles_after, o.state));
        }
    }
}

fn spec(kind: FaultKind, message: Option<MessageName>, probability: f64) -> FaultSpec {
    FaultSpec {
        kind,
        message,
        from_s: ONSET_S,
        to_s: f64::INFINITY,
        probability,
        delay_ms: 0.0,
        efficiency: 0.0,
        offset_m: 0.0,
    }
}

/// How a case changes step 2.
pub type Change = Box<dyn Fn(&mut Scenario)>;

/// The cases: a name and how it changes step 2.
pub fn cases() -> Vec<(String, Change)> {
    use FaultKind as K;
    use MessageName as M;
    let mut v: Vec<(String, Change)> = Vec::new();
    v.push(("none (reference)".into(), Box::new(|_| {})));
    for p in [0.01, 0.1, 0.25, 0.5] {
        v.push((
            format!(
                "frame loss {:.0} % (all messages, from the start)",
                p * 100.0
            ),
            Box::new(move |sc| {
                let mut f = spec(K::FrameLoss, None, p);
                f.from_s = 0.0;
                sc.faults.push(f);
            }),
        ));
    }
    v.push((
        "burst: all frames lost for 0.5 s".into(),
        Box::new(|sc| {
            let mut f = spec(K::FrameLoss, None, 1.0);
            f.to_s = ONSET_S + 0.5;
            sc.faults.push(f);
        }),
    ));
    v.push((
        "burst: WHEEL_SPEEDS lost for 2 s".into(),
        Box::new(|sc| {
            let mut f = spec(K::FrameLoss, Some(M::WheelSpeeds), 1.0);
            f.to_s = ONSET_S + 2.0;
            sc.faults.push(f);
        }),
    ));
    v.push((
        "delay 20 ms on half the frames (reordering)".into(),
        Box::new(|sc| {
            let mut f = spec(K::Delay, None, 0.5);
            f.delay_ms = 20.0;
            sc.faults.push(f);
        }),
    ));
    v.push((
        "WHEEL_SPEEDS 50 ms late".into(),
        Box::new(|sc| {
            let mut f = spec(K::Delay, Some(M::WheelSpeeds), 1.0);
            f.delay_ms = 50.0;
            sc.faults.push(f);
        }),
    ));
    for p in [0.1, 1.0] {
        v.push((
            format!("corrupt checksum on {:.0} % of WHEEL_SPEEDS", p * 100.0),
            Box::new(move |sc| {
                sc.faults
                    .push(spec(K::CorruptChecksum, Some(M::WheelSpeeds), p))
            }),
        ));
    }
    v.push((
        "WHEEL_SPEEDS with random values on 10 % of frames, correctly protected (a flood through CRC-8)".into(),
        Box::new(|sc| {
            sc.faults
                .push(spec(K::RandomValues, Some(M::WheelSpeeds), 0.1))
        }),
    ));
    v.push((
        "LEAD_OBJECT with random values on 10 % of frames, correctly protected (a flood through CRC-8)".into(),
        Box::new(|sc| {
            sc.faults
                .push(spec(K::RandomValues, Some(M::LeadObject), 0.1))
        }),
    ));
    v.push((
        "WHEEL_SPEEDS counter stuck".into(),
        Box::new(|sc| {
            sc.faults
                .push(spec(K::StuckCounter, Some(M::WheelSpeeds), 1.0))
        }),
    ));
    v.push((
        "WHEEL_SPEEDS not available (NaN on the sender)".into(),
        Box::new(|sc| sc.faults.push(spec(K::Nan, Some(M::WheelSpeeds), 1.0))),
    ));
    v.push((
        "LEAD_OBJECT distance not available (NaN)".into(),
        Box::new(|sc| sc.faults.push(spec(K::Nan, Some(M::LeadObject), 1.0))),
    ));
    v.push((
        "radar dropout (no object) from the onset".into(),
        Box::new(|sc| {
            sc.faults
                .push(spec(K::SensorDropout, Some(M::LeadObject), 1.0))
        }),
    ));
    for jump in [-15.0, 15.0] {
        v.push((
            format!("radar distance jumps {jump:+.0} m"),
            Box::new(move |sc| {
                let mut f = spec(K::RadarJump, Some(M::LeadObject), 1.0);
                f.offset_m = jump;
                sc.faults.push(f);
            }),
        ));
    }
    for (what, brake_pedal, accel_pct) in [
        ("the brake pedal", true, 0.0),
        ("the accelerator 20 %", false, 20.0),
    ] {
        v.push((
            format!("driver presses {what}"),
            Box::new(move |sc| {
                let armed = DriverEvent {
                    at_s: 0.0,
                    arm: true,
                    brake_pedal: false,
                    accel_pct: 0.0,
                };
                let pressed = DriverEvent {
                    at_s: ONSET_S,
                    brake_pedal,
                    accel_pct,
                    ..armed
                };
                sc.driver = vec![armed, pressed];
            }),
        ));
    }
    for eff in [0.5, 0.0] {
        v.push((
            format!("actuator builds {:.0} % of its pressure", eff * 100.0),
            Box::new(move |sc| {
                let mut f = spec(K::ActuatorFailure, None, 1.0);
                f.efficiency = eff;
                sc.faults.push(f);
            }),
        ));
    }
    v.push((
        "BRAKE_CMD lost (brake unit holds, then releases)".into(),
        Box::new(|sc| sc.faults.push(spec(K::FrameLoss, Some(M::BrakeCmd), 1.0))),
    ));
    v.push((
        "bus at full load: half the frames 2 ms late (lost arbitration), 20 % of BRAKE_CMD never sent (the transmit queue still full after the retries)".into(),
        Box::new(|sc| {
            let mut late = spec(K::Delay, None, 0.5);
            late.delay_ms = 2.0;
            sc.faults.push(late);
            sc.faults.push(spec(K::FrameLoss, Some(M::BrakeCmd), 0.2));
        }),
    ));
    v.push((
        "diverging network: eta = 1 (200 times step 2's)".into(),
        Box::new(|sc| {
            sc.controller.eta = 1.0;
        }),
    ));
    v
}

/// Runs the matrix from the weights `w1` (after step 1).
pub fn matrix(w1: Network, mut progress: impl FnMut(&str)) -> Result<Vec<FaultRow>, ScenarioError> {
    let base = Scenario::builtin("step2")?;
    let mut rows = Vec::new();
    for (name, change) in cases() {
        let mut sc = base.clone();
        sc.end.max_s = 25.0;
        change(&mut sc);
        let physics_allows = !sc.faults.iter().any(|f| {
            (f.kind == FaultKind::ActuatorFailure && f.efficiency < 0.3)
                || (f.kind == FaultKind::FrameLoss
                    && f.message == Some(MessageName::BrakeCmd)
                    && f.probability >= 1.0)
        });
        let driver_in_control = sc
            .driver
            .iter()
            .any(|d| d.brake_pedal || d.accel_pct > sc.controller.accel_override_pct);
        // The onset: the earliest fault or driver event, else ONSET_S.
        let onset_s = sc
            .faults
            .iter()
            .map(|f| f.from_s)
            .chain(sc.driver.iter().filter(|d| d.at_s > 0.0).map(|d| d.at_s))
            .fold(f64::INFINITY, f64::min);
        let onset_s = if onset_s.is_finite() {
            onset_s
        } else {
            ONSET_S
        };
        let mut sim = Lockstep::new(&sc, Controller::with_network(sc.controller, w1));
        let mut w = Watch {
            onset_ns: (onset_s * 1e9) as u64,
            state_at_onset: None,
            first_change: None,
            first_fault: FaultCode::None,
            max_i: 0.0,
            last_i: 0.0,
            cycles_after: 0,
        };
        let s = sim.run(&mut w);
        let rx = &s.controller_rx;
        let rejected = rx.wheel_speeds.rejected()
            + rx.lead_object.rejected()
            + rx.brake_pressure.rejected()
            + rx.driver_input.rejected();
        let row = FaultRow {
            fault: name,
            final_state: s.final_state,
            fault_code: w.first_fault,
            cycles_to_react: w.first_change.map(|c| c.0),
            reacted_to: w.first_change.map(|c| c.1),
            final_i_cmd_a: w.last_i,
            max_i_cmd_a: w.max_i,
            stopped: s.stopped,
            min_gap_m: s.min_gap_m,
            stop_error_m: s.stop_error_m,
            short_of_lead: s.min_gap_m > 0.0,
            physics_allows,
            driver_in_control,
            frames_rejected: rejected,
        };
        progress(&format!(
            "{}: {:?}/{:?}, {}",
            row.fault,
            row.final_state,
            row.fault_code,
            match (
                row.short_of_lead,
                row.physics_allows && !row.driver_in_control
            ) {
                (true, _) => "short of the lead vehicle",
                (false, false) => "reached the lead vehicle (the driver's, or physics)",
                (false, true) => "REACHED the lead vehicle",
            }
        ));
        rows.push(row);
    }
    Ok(rows)
}

/// The controller alone, braking, fed a bad value from cycle 10 on.
#[derive(Debug, Clone, Serialize)]
pub struct InputRow {
    /// What was fed.
    pub input: String,
    /// Command just before, A.
    pub i_before_a: f64,
    /// State after 5 cycles of it.
    pub state: CtrlState,
    /// Fault code.
    pub fault: FaultCode,
    /// Command, A (always finite and within 0..i_max).
    pub i_cmd_a: f64,
    /// The weights stayed finite.
    pub weights_finite: bool,
}

/// Non-finite and absurd inputs, straight into `Controller::step`.
pub fn bad_inputs(w1: Network) -> Vec<InputRow> {
    let cfg = controller::ControllerConfig {
        hold_enabled: false,
        ..Default::default()
    };
    let good = |v: f64, dist: f64| Inputs {
        wheel_speeds_mps: Some([v; 4]),
        lead: Some(LeadInput {
            valid: true,
            dist_m: dist,
            v_rel_mps: -v,
            wheel_mps: None,
            age_s: 0.0,
        }),
        driver: Some(DriverInputs {
            armed: true,
            ..Default::default()
        }),
        brake_pressure_pa: Some(1.0e6),
        io_fault: None,
        rx_rejected: false,
    };
    type Bad = Box<dyn Fn(&mut Inputs)>;
    let lead = |dist_m: f64, v_rel_mps: f64| -> Bad {
        Box::new(move |i: &mut Inputs| {
            i.lead = Some(LeadInput {
                valid: true,
                dist_m,
                v_rel_mps,
                wheel_mps: None,
                age_s: 0.0,
            });
        })
    };
    let cases: Vec<(&str, Bad)> = vec![
        (
            "wheel speed NaN",
            Box::new(|i| i.wheel_speeds_mps = Some([f64::NAN; 4])),
        ),
        (
            "wheel speed +Inf",
            Box::new(|i| i.wheel_speeds_mps = Some([f64::INFINITY; 4])),
        ),
        (
            "wheel speed -1e300",
            Box::new(|i| i.wheel_speeds_mps = Some([-1e300; 4])),
        ),
        (
            "one wheel NaN",
            Box::new(|i| i.wheel_speeds_mps = Some([8.0, f64::NAN, 8.0, 8.0])),
        ),
        ("lead distance NaN", lead(f64::NAN, 0.0)),
        ("lead distance -Inf", lead(f64::NEG_INFINITY, 0.0)),
        ("lead relative speed 1e300", lead(30.0, 1e300)),
        (
            "accelerator NaN",
            Box::new(|i| {
                i.driver = Some(DriverInputs {
                    armed: true,
                    accel_pedal_pct: f64::NAN,
                    ..Default::default()
                })
            }),
        ),
        (
            "brake pressure NaN",
            Box::new(|i| i.brake_pressure_pa = Some(f64::NAN)),
        ),
    ];
    let mut out = Vec::new();
    for (name, bad) in cases {
        // Braking, following the pattern a little too fast (so that the
        // command is well above 0), then 5 cycles of the bad input.
        let mut c = Controller::with_network(cfg, w1);
        let mut v = 30.0 / 3.6;
        let mut dist = 45.0;
        let mut o = c.step(&good(v, dist), 0.1);
        for _ in 0..30 {
            dist -= v * 0.1;
            v = if o.v_des_mps > 0.0 {
                o.v_des_mps + 0.3
            } else {
                v
            };
            o = c.step(&good(v, dist), 0.1);
        }
        let before = o.i_cmd_a;
        for _ in 0..5 {
            let mut i = good(v, dist);
            bad(&mut i);
            o = c.step(&i, 0.1);
        }
        out.push(InputRow {
            input: name.into(),
            i_before_a: before,
            state: o.state,
            fault: o.fault,
            i_cmd_a: o.i_cmd_a,
            weights_finite: c.network().params().iter().all(|p| p.is_finite()),
        });
    }
    out
}

/// Writes `summary.json` and `REPORT.md`.
pub fn write(
    rows: &[FaultRow],
    inputs: &[InputRow],
    dir: &Path,
    command: &str,
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let j = serde_json::json!({ "felbrake_version": env!("CARGO_PKG_VERSION"), "onset_s": ONSET_S, "matrix": rows, "inputs": inputs });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&j).map_err(std::io::Error::other)?,
    )?;
    let mut md = String::new();
    let _ = writeln!(md, "# felbrake under injected faults\n");
    let _ = writeln!(
        md,
        "The paper's step 2 (30 km/h to a full stop 3 m behind a stopped car, clutch out) in the lockstep simulation, FEL with its \
         step-1 weights, one fault at a time from {ONSET_S} s (braking began at 0.3 s) unless the row says otherwise. \
         \"Reacts\" is the first change of state after the onset and how many 100 ms cycles it took. \
         Generated by `{command}` (felbrake {}).\n",
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(
        md,
        "| fault | reacts | fault code | final state | I_cmd at the end, A | max I_cmd, A | frames rejected | stopped | closest gap, m | stop error, m | short of the lead |\n|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in rows {
        let react = match (r.cycles_to_react, r.reacted_to) {
            (Some(n), Some(s)) => format!("{s:?} in {n}"),
            _ => "-".into(),
        };
        let short = match (r.short_of_lead, r.physics_allows, r.driver_in_control) {
            (true, _, _) => "yes".to_string(),
            (false, _, true) => {
                "no: the driver took over (their braking is not modelled)".to_string()
            }
            (false, false, _) => "no: physics, the brake cannot".to_string(),
            (false, true, false) => "**no**".to_string(),
        };
        let _ = writeln!(
            md,
            "| {} | {react} | {:?} | {:?} | {:.3} | {:.3} | {} | {} | {:.2} | {:+.2} | {short} |",
            r.fault,
            r.fault_code,
            r.final_state,
            r.final_i_cmd_a,
            r.max_i_cmd_a,
            r.frames_rejected,
            if r.stopped { "yes" } else { "no" },
            r.min_gap_m,
            r.stop_error_m
        );
    }
    let _ = writeln!(
        md,
        "\nThe wire cannot carry NaN or Inf (the DBC's raw fields are integers; \"not available\" is all ones, the NaN rows above). \
         Inside the process they can occur, so the controller is also fed them directly, braking at about 29 km/h, for 5 cycles:\n"
    );
    let _ = writeln!(
        md,
        "| input | I_cmd before, A | state after | fault | I_cmd after, A | weights finite |\n|---|---|---|---|---|---|"
    );
    for r in inputs {
        let _ = writeln!(
            md,
            "| {} | {:.3} | {:?} | {:?} | {:.3} | {} |",
            r.input, r.i_before_a, r.state, r.fault, r.i_cmd_a, r.weights_finite
        );
    }
    let _ = writeln!(
        md,
        "\nThe radar is read every cycle while braking. A reading further than `radar_jump_m` from dead reckoning is rejected \
         (counted as `radar_rejected` in /control/cycle) and the gap carried on by wheel-speed odometry (`radar_odometry`); a jump to a \
         closer distance is believed once it persists for `radar_confirm_s`, one further away is not believed while braking. A radar \
         dropout is carried on by odometry too; the car then does not enter Holding (there is no evidence of rest without the radar) \
         and keeps braking. A lost radar before engagement keeps the controller Armed.\n\n\
         Out-of-range values on the wire (a raw value the DBC's range excludes) are rejected by the receiver and counted \
         (`out_of_range`); their handling is covered by the can-defs property tests rather than a row here.\n\n\
         Values that pass E2E but cannot be the car's are rejected too (`implausible` in /can/rx, per message): four wheel \
         speeds further apart than 4 km/h plus 25 % of the fastest, or a mean that moved faster than 2.5 G from the last accepted \
         one (above 4 km/h, where the sensors' cut-off does not make it jump). About 1 in 256 random payloads pass CRC-8; of \
         those, about 1 in 800 pass both checks (`controller/src/node.rs`, test \
         `of_random_wheel_speeds_that_pass_the_checksum_hardly_any_reach_the_controller`), and a cycle with any rejected \
         frame is not learned from. The random-values row above: every such frame was rejected; three in a row (0.1 % of \
         frames at 10 %) leave WHEEL_SPEEDS stale for its 30 ms timeout, which is a WheelSpeedStale fault like lost frames.\n\n\
         A lead report is implausible when the lead's own speed (own plus relative speed) is below -3 m/s, or when it does \
         not continue the track, the last accepted report with an object within the 250 ms timeout (its distance within 1 m \
         of the one predicted from that report's distance and relative speed, plus the effect of 2 G of relative \
         acceleration; its relative speed within 1 m/s plus 2 G times the time between), nor the last report that did not: a \
         new object, at start, after the track timed out, or a cut-in, is believed at its second report, 50 ms later, so that \
         a ghost from a random payload is never a stop point to brake for; a single report without an object (a dropout) \
         does not end the track. Each first \
         report of a new object therefore counts once as implausible (the reference row's 1). In the LEAD_OBJECT random-values \
         row, 6 ghosts were rejected and the command stayed at most 0.967 A (0.933 A in the reference); without the check \
         the controller's own radar-jump logic kept the stop at 3.03 m, but the ghosts raised the command to 1.174 A \
         (measured once with the check disabled, not a row here). No sweep run rejects more than the first report."
    );
    md.push_str(INPUT_CLASSES);
    std::fs::write(dir.join("REPORT.md"), md)
}

/// What felbrake does with each class of bad input, and the test that
/// holds it (issue 15's classes; the fix is the class, not the example).
const INPUT_CLASSES: &str = "
## Input classes

| input class | what felbrake does | the test that holds it |
|---|---|---|
| a configuration value out of its range (every numeric key has one; 1e308, 0, negative, NaN) | refused by `check-config` and `run` before anything starts, one line naming key, value and range | `controller/src/config.rs` `no_float_key_takes_1e308`, `errors_name_key_and_value`; `daemon/tests/bad_input.rs` `configuration_values_out_of_range_are_refused_by_key` (property) |
| an unknown key, text that is not TOML | refused, naming the key or the line | `controller/src/config.rs` `toml_with_unknown_key_is_refused`; `daemon/tests/bad_input.rs` `configuration_text_never_panics` |
| a host setting the machine cannot honour (`loop.cpu` beyond its CPUs), a log directory that is a file, a weights path that is a directory | refused before work starts | `daemon/tests/user_errors.rs` `a_cpu_the_machine_does_not_have_is_refused_by_check_config`, `a_log_dir_that_is_a_file_and_a_weights_path_that_is_a_dir_are_refused_before_work` |
| a scenario value out of range (mass, wheel scale, lead distance, `end.max_s`) | refused with key, value and range | `vplant/src/scenario.rs` `errors_name_the_key`, `every_builtin_parses_and_validates` |
| a weights file with a weight beyond +-1e3, non-finite, the wrong shape, or not JSON | refused with a warning naming the weight; the shipped weights run instead, never feedback only in silence | `controller/src/network.rs` `weights_file_round_trip_and_rejections`; `daemon/src/weights.rs` `save_load_round_trip_and_corrupt_files_are_replaced`; `daemon/tests/bad_input.rs` `weights_text_never_panics_and_what_loads_is_finite` |
| a CAN frame of the wrong length, a bad checksum, a repeated or jumping counter, a raw value beyond the DBC range | rejected, counted per message and kind in /can/rx and the summary, never reaches the controller; the cycle is not learned from | `can-defs` property tests; `controller/src/node.rs` `bad_frames_are_counted_per_message_and_change_nothing`; the checksum, counter and NaN rows above |
| wheel speeds that pass E2E but cannot be the car's (spread, rate) | rejected as `implausible` | `controller/src/node.rs` `wheel_speeds_that_cannot_be_the_car_s_are_rejected_and_not_learned_from`, `of_random_wheel_speeds_that_pass_the_checksum_hardly_any_reach_the_controller`; the WHEEL_SPEEDS random-values row |
| lead reports that pass E2E but cannot be a vehicle ahead (reversing, not continuing the track), a ghost | rejected as `implausible`; a new object believed at its second report | `controller/src/node.rs` `a_new_object_is_believed_at_its_second_report_and_a_ghost_never`, `a_cut_in_is_believed_at_its_second_report`, `a_report_without_an_object_does_not_end_the_track`, `a_lead_that_would_be_reversing_fast_is_rejected`, `of_random_lead_reports_that_pass_the_checksum_hardly_any_reach_the_controller`; the LEAD_OBJECT random-values row |
| NaN, Inf and absurd values inside the process | a fallback command, a fault, weights kept finite | the table of direct inputs above; `controller/src/supervisor.rs` `output_is_clamped_and_slew_limited` |
| a full bus (ENOBUFS, EAGAIN on send) | retried within the cycle, counted (`send_retries`, `send_failures`) | `daemon/src/control.rs` `a_full_queue_is_retried_within_the_cycle` and its neighbours; the full-load row above |
| a log killed mid-write (SIGKILL, the watchdog) | read and replayed up to its last whole chunk, saying where it ended; the configuration and starting weights are in the first chunk | `lab/tests/crash.rs` `kill_9_at_random_moments_leaves_readable_logs_and_whole_weights`, `a_kill_before_the_first_flush_leaves_a_felbrake_log_with_its_starting_weights`; `tests/package/run` (the watchdog and SIGKILL under systemd) |
| a log damaged after it was written (a chunk's CRC, compression or contents; a finished file whose records do not add up) | an error naming the byte offset, non-zero exit | `daemon/tests/bad_input.rs` `a_damaged_chunk_is_an_error_with_its_offset_not_a_short_log`, `a_real_log_mutated_or_cut_never_panics` (property) |
| a file that is not MCAP, or not felbrake's; a fifo or a device; a file of zeros after the magic; for `plot`, which holds a log whole, a log larger than the memory available to read it (16 times its size, against MemAvailable) | refused at its first 8 bytes, its first record, its metadata, its file type or its size, with the reason, before the rest is read | `daemon/tests/replay.rs` `a_truncated_log_replays_to_its_last_whole_chunk_and_foreign_files_are_refused`; `daemon/tests/bad_input.rs` `a_device_or_a_file_larger_than_memory_allows_is_refused_before_it_is_read`, `replay_and_convert_stream_so_a_huge_file_is_refused_at_its_first_bad_record` |
| length fields that ask for gigabytes, a chunk beyond 16 MiB, a record beyond 32 MiB | refused as damage before anything is allocated | `daemon/tests/bad_input.rs` `inputs_the_fuzzer_found_are_read_without_panic_or_huge_allocations`; `fuzz/run` |
| outputs that would overwrite: two runs in the same second, `replay --out` onto its input | the next free name (`PREFIX-2-001.mcap`, ...), or refused before work | `daemon/tests/run_sim.rs` `a_second_run_with_the_same_name_never_replaces_the_first_runs_log`; `daemon/tests/replay.rs` `replay_refuses_to_write_over_the_log_it_replays` |
| candump lines that are malformed, CAN FD, remote, low extended IDs | refused with the line number, or left out and counted with `--skip-foreign`; an ID is never changed | `daemon/src/candump.rs` `lines_round_trip_and_bad_lines_are_errors_not_panics`; `daemon/tests/bad_input.rs` `candump_lines_never_panic_and_what_parses_round_trips` |
| a user error of any kind | one line (the cause chain once), no backtrace unless FELBRAKE_BACKTRACE is set, colour only on a terminal, at most 2000 bytes | `daemon/tests/user_errors.rs` (`one_clean_line` on every case), `a_value_of_megabytes_is_named_not_repeated` |
| memory and time: `replay` and `convert` of a 1 GB log; `sim --truth` on a long drive; `convert` of a large candump log, or of a fifo from /dev/zero | streamed, one chunk and one cycle at a time: bounded (BENCHMARKS.md); a line longer than 4096 bytes is an error at its number; a failed conversion leaves no partial output | `bench/run` (`replay_1gb_peak_rss_mib`, `convert_mcap_1gb_peak_rss_mib`, `sim_truth_600s_peak_rss_mib`, `convert_candump_1gb_peak_rss_mib`); `daemon/tests/replay.rs` `a_rotated_run_streams_cycle_by_cycle_as_it_reads_whole`; `daemon/src/candump.rs` `an_endless_line_is_an_error_at_its_number_not_memory`, `a_conversion_that_fails_leaves_no_partial_output` |
";

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::panic)]

    /// Every test the input-class table names exists in the file it names
    /// before it, so that the table cannot point at nothing.
    #[test]
    fn the_input_class_table_names_tests_that_exist() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut checked = 0;
        for row in super::INPUT_CLASSES.lines().filter(|l| l.starts_with("| ")) {
            let Some(tests) = row.trim_end_matches('|').rsplit('|').next() else {
                continue;
            };
            let mut file: Option<(String, String)> = None;
            for (k, tok) in tests.split('`').enumerate() {
                if k % 2 == 0 {
                    continue;
                }
                if tok.contains('/') {
                    let text = std::fs::read_to_string(root.join(tok))
                        .unwrap_or_else(|e| panic!("{tok}: {e}"));
                    file = Some((tok.to_string(), text));
                } else if tok
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b == b'_' || b.is_ascii_digit())
                    && tok.matches('_').count() >= 3
                {
                    let (path, text) = file
                        .as_ref()
                        .unwrap_or_else(|| panic!("no file before {tok}"));
                    let wanted = if path.ends_with(".rs") {
                        format!("fn {tok}(")
                    } else {
                        tok.to_string()
                    };
                    assert!(text.contains(&wanted), "{tok} is not in {path}");
                    checked += 1;
                }
            }
        }
        assert!(checked >= 25, "{checked}");
    }
}
