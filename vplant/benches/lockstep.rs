//! Lockstep simulation throughput: one complete step-2 braking scenario
//! (about 10 s of driving, 1 ms plant steps, a control cycle every 100 ms)
//! per iteration, single-threaded.

use std::hint::black_box;

use controller::Controller;
use criterion::{Criterion, criterion_group, criterion_main};
use vplant::{Lockstep, NoObserver, Scenario};

fn bench(c: &mut Criterion) {
    let Ok(sc) = Scenario::builtin("step2") else {
        return;
    };
    let ctrl = Controller::new(sc.controller);
    c.bench_function("lockstep_step2_scenario", |b| {
        b.iter(|| {
            let mut sim = Lockstep::new(&sc, ctrl.clone());
            black_box(sim.run(&mut NoObserver))
        });
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
