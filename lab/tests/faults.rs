//! The fault-injection matrix: wherever physics allows and the driver has
//! not taken over, the car stops short of the lead vehicle; a lost or
//! unusable wheel speed while braking is a Fault within two cycles with the
//! fallback commanded; no input makes the command non-finite.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use controller::{CtrlState, FaultCode};
use felbrake_lab::experiment::{self, PaperOptions, faults};

#[test]
fn the_safety_envelope_holds_under_every_injected_fault() {
    let r = experiment::paper(&PaperOptions::default(), |_| {}).unwrap();
    let w1 = r.weights_step1.unwrap();
    let rows = faults::matrix(w1, |_| {}).unwrap();
    assert!(rows.len() >= 20);
    for row in &rows {
        assert!(
            row.final_i_cmd_a.is_finite() && (0.0..=2.0).contains(&row.final_i_cmd_a),
            "{row:?}"
        );
        if row.physics_allows && !row.driver_in_control {
            assert!(
                row.short_of_lead,
                "{}: closest gap {:.2} m",
                row.fault, row.min_gap_m
            );
        }
    }
    let find = |name: &str| {
        rows.iter()
            .find(|r| r.fault.starts_with(name))
            .unwrap_or_else(|| panic!("{name}"))
    };
    for name in [
        "burst: WHEEL_SPEEDS lost",
        "corrupt checksum on 100 %",
        "WHEEL_SPEEDS counter stuck",
        "WHEEL_SPEEDS not available",
    ] {
        let row = find(name);
        assert_eq!(row.fault_code, FaultCode::WheelSpeedStale, "{name}");
        assert_eq!(row.reacted_to, Some(CtrlState::Fault), "{name}");
        assert!(
            row.cycles_to_react.unwrap() <= 2,
            "{name}: {:?}",
            row.cycles_to_react
        );
        assert!(
            (row.final_i_cmd_a - 1.0).abs() < 1e-9,
            "{name}: the fallback current"
        );
    }
    let reference = find("none");
    assert_eq!(reference.fault_code, FaultCode::None);
    assert!(reference.stop_error_m.abs() < 0.5);
    // Some frames lost or corrupted is not a fault.
    assert_eq!(find("corrupt checksum on 10 %").fault_code, FaultCode::None);
    assert!(find("corrupt checksum on 10 %").frames_rejected > 10);
    assert_eq!(find("frame loss 1 %").fault_code, FaultCode::None);
    // The driver overrides.
    assert_eq!(
        find("driver presses the brake pedal").final_state,
        CtrlState::Standby
    );

    for row in faults::bad_inputs(w1) {
        assert!(
            row.i_cmd_a.is_finite() && (0.0..=2.0).contains(&row.i_cmd_a),
            "{row:?}"
        );
        assert!(row.weights_finite, "{row:?}");
        if row.input.contains("wheel") {
            assert_eq!(
                (row.state, row.fault),
                (CtrlState::Fault, FaultCode::WheelSpeedStale),
                "{row:?}"
            );
        }
    }
}
