//! One `Controller::step` with learning on, in Braking, the radar closing
//! as the car moves (estimate, re-anchoring, floor, terminal phase all run);
//! and the network's
//! forward pass alone for reference; and the plan of least jerk
//! ([`controller::trapezoid`]), which a cycle that re-plans behind a lead
//! braking hard adds to the step.

use controller::{Controller, ControllerConfig, DriverInputs, Inputs, LeadInput, PatternPoint};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn inputs(v: f64, dist_m: f64) -> Inputs {
    Inputs {
        wheel_speeds_mps: Some([v; 4]),
        lead: Some(LeadInput {
            valid: true,
            dist_m,
            v_rel_mps: -v,
            wheel_mps: None,
            age_s: 0.0,
        }),
        driver: Some(DriverInputs {
            armed: true,
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// A controller that has just started braking.
fn braking(mut c: Controller) -> Controller {
    c.reset();
    c.step(&inputs(30.0 / 3.6, 43.0), 0.1);
    c.step(&inputs(30.0 / 3.6, 43.0 - 0.83), 0.1);
    c
}

fn bench(c: &mut Criterion) {
    let mut ctrl = braking(Controller::new(ControllerConfig::default()));
    let mut k = 0u32;
    c.bench_function("controller_step_learning", |b| {
        b.iter(|| {
            // Stay inside the pattern (40 cycles of 4 s), and keep a speed
            // error so that every step computes feedback and learns.
            if k.is_multiple_of(40) {
                ctrl = braking(ctrl.clone());
            }
            k += 1;
            let v = 8.0 + f64::from(k % 7) * 0.01;
            // The radar sees the gap close as the car moves, so that the
            // pattern clock is re-anchored (bisected) every cycle.
            let dist = 43.0 - 0.83 - 0.8 * f64::from(k % 40);
            black_box(ctrl.step(black_box(&inputs(v, dist)), 0.1))
        });
    });
    let ctrl = Controller::new(ControllerConfig::default());
    let p = PatternPoint {
        v_mps: 5.0,
        a_mps2: 1.0,
        s_m: 0.0,
    };
    c.bench_function("network_forward", |b| {
        b.iter(|| black_box(ctrl.feedforward_a(black_box(&p))));
    });
    c.bench_function("trapezoid_new", |b| {
        b.iter(|| {
            black_box(controller::trapezoid::Trapezoid::new(
                black_box(16.7),
                0.3,
                black_box(70.0),
                2.3,
            ))
        });
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
