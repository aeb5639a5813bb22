//! The lockstep simulation end to end: determinism and the closed loop.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use controller::{Controller, CtrlState};
use vplant::{CycleRecord, EndReason, Lockstep, Observer, Scenario, Truth};

/// Every bit of a run: truth of each plant step, frames and outputs of each cycle.
#[derive(Default)]
struct Bytes(Vec<u8>);

impl Observer for Bytes {
    fn on_step(&mut self, t: &Truth) {
        for x in [
            t.t_s,
            t.x_m,
            t.v_mps,
            t.a_mps2,
            t.p_brake_pa,
            t.f_brake_n,
            t.i_applied_a,
            t.gap_m,
        ] {
            self.0.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    }
    fn on_cycle(&mut self, r: &CycleRecord<'_>) {
        for f in r.rx {
            self.0.extend_from_slice(&f.id.to_le_bytes());
            self.0.extend_from_slice(f.payload());
            self.0.extend_from_slice(&f.t_ns.to_le_bytes());
        }
        self.0.extend_from_slice(r.out.cmd.payload());
        self.0.extend_from_slice(r.out.status.payload());
        self.0
            .extend_from_slice(format!("{:?}", r.out.outputs).as_bytes());
    }
}

fn run(sc: &Scenario) -> (Vec<u8>, vplant::Summary) {
    let mut sim = Lockstep::new(sc, Controller::new(sc.controller));
    let mut obs = Bytes::default();
    let s = sim.run(&mut obs);
    (obs.0, s)
}

#[test]
fn same_seed_same_run_byte_for_byte() {
    // Noise, radar dropouts and frame loss all draw on the seed.
    let mut sc = Scenario::builtin("step2").unwrap();
    sc.sensors.radar_dropout = 0.1;
    sc.faults
        .push(toml::from_str("kind = \"frame_loss\"\nprobability = 0.05\n").unwrap());
    let (a, sa) = run(&sc);
    let (b, sb) = run(&sc);
    assert!(a.len() > 100_000, "{}", a.len());
    assert!(a == b, "two runs of one seed differ");
    assert_eq!(format!("{sa:?}"), format!("{sb:?}"));
    sc.seed += 1;
    let (c, _) = run(&sc);
    assert!(a != c, "another seed, another run");
}

#[test]
fn step2_brakes_to_rest_near_the_gap() {
    let sc = Scenario::builtin("step2").unwrap();
    let (_, s) = run(&sc);
    assert_eq!(s.end, EndReason::Stopped, "{s:?}");
    assert!(s.min_gap_m > 0.0, "no collision: {s:?}");
    assert!(s.stop_error_m.abs() < 4.0, "{s:?}");
    assert!(s.peak_decel_mps2 < 0.5 * controller::G_MPS2, "{s:?}");
    assert_eq!(s.brake_unit.rx.rejected(), 0);
    assert!(s.learning_updates > 0);
    assert_eq!(s.controller_rx.wheel_speeds.rejected(), 0);
    // 100 ms cycles over the whole run.
    assert_eq!(s.cycles, (s.duration_s * 10.0).floor() as u64);
}

#[test]
fn holding_keeps_the_car_still_on_a_downgrade() {
    let mut sc = Scenario::builtin("downgrade3").unwrap();
    sc.controller.hold_enabled = true;
    sc.end.after_stop_s = 5.0;
    let (_, s) = run(&sc);
    assert_eq!(s.end, EndReason::Stopped, "{s:?}");
    assert_eq!(s.final_state, CtrlState::Holding);
    assert_eq!(s.final_speed_mps, 0.0);
}

#[test]
fn wheel_speed_loss_mid_braking_faults_and_stops_on_the_fallback() {
    let mut sc = Scenario::builtin("step2").unwrap();
    sc.faults.push(
        toml::from_str("kind = \"sensor_dropout\"\nmessage = \"WHEEL_SPEEDS\"\nfrom_s = 3.0\n")
            .unwrap(),
    );
    let (_, s) = run(&sc);
    assert_eq!(s.final_state, CtrlState::Fault);
    assert_eq!(
        s.end,
        EndReason::Stopped,
        "the fallback stops the car: {s:?}"
    );
    assert!(s.min_gap_m > 0.0, "{s:?}");
}

#[derive(Default)]
struct CycleTimes(Vec<u64>);
impl Observer for CycleTimes {
    fn on_cycle(&mut self, r: &CycleRecord<'_>) {
        self.0.push(r.t_ns);
    }
}

#[test]
fn the_first_cycle_falls_where_asked_and_the_phase_moves_the_stop() {
    let sc = Scenario::builtin("step2").unwrap();
    let mut gaps = Vec::new();
    for first_ms in [37u64, 80] {
        let mut sim = Lockstep::with_timing(
            &sc,
            Controller::new(sc.controller),
            100_000_000,
            first_ms * 1_000_000,
        );
        let mut obs = CycleTimes::default();
        let s = sim.run(&mut obs);
        assert_eq!(obs.0[0], first_ms * 1_000_000);
        assert!(obs.0.windows(2).all(|w| w[1] - w[0] == 100_000_000));
        gaps.push(s.final_gap_m);
    }
    // Same scenario, another phase: another (slightly) different stop.
    assert_ne!(gaps[0], gaps[1]);
}
