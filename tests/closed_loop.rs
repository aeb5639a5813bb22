//! The controller against the virtual vehicle, through the bus encoding, in
//! the paper's order: learn on step 1, then stop in step 2, then the other
//! conditions with the learned weights.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use controller::Controller;
use vplant::{EndReason, Lockstep, NoObserver, Scenario, Summary};

fn run(name: &str, ctrl: Controller) -> (Summary, Controller) {
    let sc = Scenario::builtin(name).unwrap();
    // Each scenario brings its own controller parameters; keep the weights.
    let ctrl = Controller::with_network(sc.controller, *ctrl.network());
    let mut sim = Lockstep::new(&sc, ctrl);
    let s = sim.run(&mut NoObserver);
    (s, sim.into_controller())
}

#[test]
fn every_paper_condition_stops_short_of_the_lead_with_learned_weights() {
    let mut ctrl = Controller::new(Scenario::builtin("step1").unwrap().controller);
    let mut first = None;
    for _ in 0..5 {
        let (s, c) = run("step1", ctrl);
        assert_eq!(s.end, EndReason::DesiredSpeedReached, "{s:?}");
        first.get_or_insert(s.rms_v_error_mps);
        ctrl = c;
    }
    let (s2, learned) = run("step2", ctrl);
    assert!(s2.stopped && s2.min_gap_m > 0.0, "{s2:?}");
    for name in [
        "gen_20kph_0.2g",
        "gen_30kph_0.15g",
        "mass_plus200",
        "downgrade3",
    ] {
        let (s, _) = run(name, learned.clone());
        assert!(s.min_gap_m > 0.0, "{name} collided: {s:?}");
        assert!(s.braking_started_s.is_some(), "{name}: {s:?}");
    }
}

/// The weights step 1 teaches in five runs, as above.
fn learned() -> Controller {
    let mut ctrl = Controller::new(Scenario::builtin("step1").unwrap().controller);
    for _ in 0..5 {
        ctrl = run("step1", ctrl).1;
    }
    ctrl
}

fn toyota() -> std::sync::Arc<can_defs::profile::Vehicle> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../profiles/toyota-rav4-2018/profile.toml");
    std::sync::Arc::new(can_defs::profile::Vehicle::load(&p).unwrap())
}

fn run_on(sc: &Scenario, ctrl: &Controller) -> Summary {
    let ctrl = Controller::with_network(sc.controller, *ctrl.network());
    Lockstep::new(sc, ctrl)
        .on_vehicle(toyota())
        .run(&mut NoObserver)
}

#[test]
fn on_a_toyota_s_two_buses_step_2_stops_as_on_felbrake_s_own_messages() {
    let ctrl = learned();
    let sc = Scenario::builtin("step2").unwrap();
    let own = run("step2", ctrl.clone()).0;
    let car = run_on(&sc, &ctrl);
    assert!(car.stopped && car.min_gap_m > 0.0, "{car:?}");
    // Wheel speeds every 12 ms in Toyota's 0.01 km/h, the lead from the
    // radar's tracks: the same stop within a few centimetres.
    assert!(
        (car.stop_error_m - own.stop_error_m).abs() < 0.1,
        "toyota {} m, felbrake {} m",
        car.stop_error_m,
        own.stop_error_m
    );
}

#[test]
fn next_lane_cars_a_parked_car_a_ghost_and_a_slot_swap_do_not_move_the_stop() {
    let ctrl = learned();
    let base = Scenario::builtin("step2").unwrap();
    let clean = run_on(&base, &ctrl);
    let mut sc = base.clone();
    sc.radar = toml::from_str(
        r#"
        lead_slot = 3
        lead_slot_changes = [{ at_s = 2.0, slot = 11 }, { at_s = 4.5, slot = 0 }]
        # A slower car in the next lane, nearer than the lead.
        [[objects]]
        slot = 1
        dist_m = 12.0
        lat_m = 3.4
        v_kph = 25.0
        # A car parked at the roadside on the other side.
        [[objects]]
        slot = 7
        dist_m = 30.0
        lat_m = -3.0
        # A ghost in our path, scored low.
        [[objects]]
        slot = 9
        dist_m = 20.0
        lat_m = 0.3
        score = 5.0
        "#,
    )
    .unwrap();
    let busy = run_on(&sc, &ctrl);
    assert!(busy.stopped && busy.min_gap_m > 0.0, "{busy:?}");
    assert!(
        (busy.stop_error_m - clean.stop_error_m).abs() < 0.1,
        "with the scene {} m, without {} m",
        busy.stop_error_m,
        clean.stop_error_m
    );
}
