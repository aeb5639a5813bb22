//! The sweep over plants: points run with both brake configurations, and
//! the failure the first plant sweep found stays fixed.

use felbrake_lab::experiment::plants::{self, BrakeConfig};
use felbrake_lab::experiment::{shipped_weights, sweep_run, with_law};

#[test]
fn a_standing_car_seen_on_fast_wheels_is_braked_for() {
    // Point 16 of seed 1: 50 km/h towards a standing car, the wheels 4 %
    // fast. The car ahead read 0.6 m/s, "moving", and felbrake drove into
    // it without braking (stop error -298 m).
    let p = plants::plant_points(17, 1)[16];
    assert!(p.base.feasible && p.base.lead_decel_mps2.is_none());
    assert!(p.wheel_scale.iter().sum::<f64>() / 4.0 > 1.03);
    let base = vplant::Scenario::builtin("step2").unwrap();
    let mut sc = with_law(
        &plants::plant_scenario(&base, &p),
        controller::ControlLaw::Fel,
        true,
    );
    sc.controller.hold_enabled = true;
    let r = sweep_run(&sc, p.base, shipped_weights().unwrap(), None);
    assert!(r.metrics.stopped, "{:?}", r.metrics);
    assert!(r.metrics.min_gap_m > 0.0, "{:?}", r.metrics);
    assert!(r.metrics.stop_error_m.abs() < 1.0, "{:?}", r.metrics);
}

#[test]
fn both_configurations_run_and_identification_changes_the_brake_model() {
    let pts = plants::plant_points(3, 2);
    let with_pressure: Vec<_> = pts.iter().copied().filter(|p| p.pressure).take(1).collect();
    assert_eq!(with_pressure.len(), 1);
    let results = plants::study(
        &with_pressure,
        &[BrakeConfig::Shipped, BrakeConfig::Identified],
        shipped_weights().unwrap(),
        || {},
    )
    .unwrap();
    assert_eq!(results.len(), 2);
    let a = with_pressure[0].actuator;
    let shipped = controller::ControllerConfig::default();
    let id = plants::identified_config(shipped, a).unwrap();
    assert!((id.brake.mpa_per_a - a.gain_pa_per_a * 1e-6).abs() < 0.05 * id.brake.mpa_per_a);
    assert!((id.brake.i_threshold_a - (a.i_dead_a + a.hysteresis_a / 2.0)).abs() < 0.03);
    assert!(id.brake != shipped.brake);
    let dir = tempfile::tempdir().unwrap();
    plants::write(&results, dir.path(), "test").unwrap();
    let report = std::fs::read_to_string(dir.path().join("REPORT.md")).unwrap();
    assert!(report.contains("Identified, all"), "{report}");
}
