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
