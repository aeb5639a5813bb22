//! Feedback-error learning against a toy plant, before the real one exists:
//! repeated trials of the same stop must shrink the velocity error and hand
//! the command over from feedback to feedforward (paper, section 3.1).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use controller::{Controller, ControllerConfig, CtrlState, DriverInputs, Inputs, LeadInput};

/// Deceleration 1.2 m/s^2 per A above a 0.2 A dead band, plus 0.15 m/s^2 of
/// resistance, integrated at 1 ms.
fn plant_step(v: f64, i_a: f64) -> f64 {
    let mut v = v;
    for _ in 0..100 {
        let a = 1.2 * (i_a - 0.2).max(0.0) + 0.15;
        v = (v - a * 0.001).max(0.0);
    }
    v
}

struct Trial {
    rms_error_mps: f64,
    feedback_share: f64,
}

fn trial(c: &mut Controller) -> Trial {
    c.reset();
    let mut v = 30.0 / 3.6;
    let mut pos = 0.0;
    let (mut se, mut n, mut fb, mut tot) = (0.0, 0u32, 0.0, 0.0);
    for _ in 0..120 {
        let inp = Inputs {
            wheel_speeds_mps: Some([v; 4]),
            lead: Some(LeadInput {
                valid: true,
                dist_m: 43.0 - pos,
                v_rel_mps: -v,
                wheel_mps: None,
                age_s: 0.0,
            }),
            driver: Some(DriverInputs {
                armed: true,
                ..Default::default()
            }),
            ..Default::default()
        };
        let o = c.step(&inp, 0.1);
        if o.state == CtrlState::Braking && o.v_des_mps > 5.0 / 3.6 {
            se += (v - o.v_des_mps).powi(2);
            n += 1;
            fb += o.i_fb_a.abs();
            tot += o.i_fb_a.abs() + o.i_ff_a.abs();
        }
        let v_next = plant_step(v, if o.request { o.i_cmd_a } else { 0.0 });
        pos += 0.5 * (v + v_next) * 0.1;
        v = v_next;
    }
    Trial {
        rms_error_mps: (se / f64::from(n.max(1))).sqrt(),
        feedback_share: fb / tot.max(1e-12),
    }
}

#[test]
fn repeated_trials_converge() {
    // The paper's step-1 learning coefficient.
    // The law's learning alone: the toy plant has no radar worth closing on.
    let mut c = Controller::new(ControllerConfig {
        eta: 0.001,
        gap_feedback: false,
        ..Default::default()
    });
    let trials: Vec<Trial> = (0..20).map(|_| trial(&mut c)).collect();
    for (k, t) in trials.iter().enumerate() {
        eprintln!(
            "trial {:2}: rms {:.3} m/s, feedback share {:.3}",
            k + 1,
            t.rms_error_mps,
            t.feedback_share
        );
    }
    let (first, last) = (&trials[0], &trials[19]);
    assert!(
        last.rms_error_mps < 0.5 * first.rms_error_mps,
        "rms {} -> {}",
        first.rms_error_mps,
        last.rms_error_mps
    );
    assert!(
        last.feedback_share < 0.5 * first.feedback_share,
        "share {} -> {}",
        first.feedback_share,
        last.feedback_share
    );
}
