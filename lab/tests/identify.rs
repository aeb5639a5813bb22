//! Brake identification end to end on known plants: the identification
//! program through the daemon's loop against vplant with a drawn actuator,
//! the log read back and fitted; the fit must land within the tolerances
//! (docs/experiments/identify has the 50-plant study).

use felbrake_lab::identify::proof::{self, CURRENT_TOL_A, DEAD_TIME_TOL_S, RELATIVE_TOL};
use felbrake_lab::identify::report::Snippet;

#[test]
fn two_drawn_actuators_are_recovered_within_the_tolerances() {
    for k in [3, 11] {
        let t = proof::trial(proof::draw(1, k)).unwrap();
        let e = t.errors;
        assert!(e[0].abs() <= DEAD_TIME_TOL_S, "dead time {t:?}");
        assert!(
            e[1].abs() <= RELATIVE_TOL && e[2].abs() <= RELATIVE_TOL,
            "lags {t:?}"
        );
        assert!(
            e[3].abs() <= CURRENT_TOL_A && e[4].abs() <= CURRENT_TOL_A,
            "loop {t:?}"
        );
        assert!(e[5].abs() <= RELATIVE_TOL, "gain {t:?}");
        assert!(t.ok);
        // The snippet is a configuration felbrake accepts.
        let snippet = Snippet::of(&t.fit, None);
        let text = snippet.toml("a test");
        let cfg =
            felbrake::config::Config::from_toml(&text, std::path::Path::new("brake.toml")).unwrap();
        // The snippet applied is the snippet read back (to the TOML's
        // three decimals).
        let mut applied = felbrake::config::Config::default().controller;
        snippet.apply(&mut applied);
        let c = &cfg.controller;
        assert!((applied.brake.mpa_per_a - c.brake.mpa_per_a).abs() < 1e-3);
        assert!((applied.brake.i_threshold_a - c.brake.i_threshold_a).abs() < 1e-3);
        assert!((applied.brake.hysteresis_a - c.brake.hysteresis_a).abs() < 1e-3);
        assert!((applied.ff_preview_s - c.ff_preview_s).abs() < 1e-3);
        let b = cfg.controller.brake;
        let truth = t.truth;
        assert!((b.i_threshold_a - (truth.i_dead_a + truth.hysteresis_a / 2.0)).abs() < 0.03);
        assert!((b.mpa_per_a - truth.gain_pa_per_a * 1e-6).abs() < 0.1 * b.mpa_per_a);
        // Judged against another actuator, the same fit fails: the
        // judgement can fail.
        let other = proof::draw(1, k + 1);
        assert!(!proof::Trial::judge(other, t.fit.clone(), t.run_s).ok);
    }
}

#[test]
fn an_identification_run_replays_byte_for_byte() {
    use felbrake::logread::LogFile;
    use felbrake::replay::{Recording, WhatIf, replay};
    let dir = tempfile::tempdir().unwrap();
    let path = proof::log_run(proof::draw(1, 5), dir.path()).unwrap();
    let log = LogFile::read_path(&path).unwrap();
    let rec = Recording::from_files(std::slice::from_ref(&log)).unwrap();
    assert!(rec.identify);
    let mut braking = 0;
    let d = replay(&rec, &WhatIf::default(), |c| {
        braking += usize::from(c.json.brake_request);
    });
    assert!(d.is_none(), "{d:?}");
    assert!(braking > 500, "{braking} cycles with a request");
}

#[test]
fn one_ordinary_stop_gives_the_cars_deceleration_per_mpa() {
    for k in [0, 5] {
        let c = proof::car_trial(1, k).unwrap();
        let f = c.fit.as_ref().expect("the stop gives a fit");
        assert!(c.error.abs() <= RELATIVE_TOL, "{c:?}");
        assert!(f.samples >= 40, "{c:?}");
        // The brake-off deceleration: rolling resistance and the grade.
        let grade_mps2 = 9.8 * c.grade_pct / 100.0;
        assert!(
            (f.decel_off_mps2 - (0.147 + grade_mps2)).abs() < 0.15,
            "{c:?}"
        );
    }
}
