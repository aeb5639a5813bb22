//! Receiving a car's frames: the controller node's `on_frame` (look-up by
//! bus and identifier, length, checksum, ranges, counter, fault flags,
//! plausibility, decode) per frame, on one second of the Toyota's two
//! buses (its wheel speeds at 83 Hz, the driver's controls, the radar's 32
//! track messages at 20 Hz each) and, as the reference of the same run, on
//! one second of felbrake's own message set.

use std::hint::black_box;
use std::sync::Arc;

use can_defs::Frame;
use can_defs::profile::Vehicle;
use controller::{ControlNode, Controller, ControllerConfig, NodeConfig};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use vplant::{CarOnWire, Scenario};

/// One second of what the car sends on `profile`'s buses, busy radar
/// scene and all.
fn second_of(profile: &Arc<Vehicle>) -> Option<Vec<Frame>> {
    let mut sc = Scenario::builtin("step2").ok()?;
    sc.radar = toml::from_str(
        "[[objects]]\nslot = 1\ndist_m = 12.0\nlat_m = 3.4\nv_kph = 25.0\n\
         [[objects]]\nslot = 7\ndist_m = 30.0\nlat_m = -3.0\n\
         [[objects]]\nslot = 9\ndist_m = 20.0\nlat_m = 0.3\nscore = 5.0\n",
    )
    .ok()?;
    let mut car = CarOnWire::on(&sc, profile);
    let mut out = Vec::new();
    while car.t_ns() < 1_000_000_000 {
        car.step();
    }
    car.deliver_to_ctrl(u64::MAX, &mut out);
    Some(out)
}

fn bench_on(c: &mut Criterion, name: &str, profile: Arc<Vehicle>) {
    let Some(frames) = second_of(&profile) else {
        return;
    };
    let node = ControlNode::on(
        Controller::new(ControllerConfig::default()),
        NodeConfig::default(),
        profile,
    );
    let mut g = c.benchmark_group(name);
    g.throughput(Throughput::Elements(frames.len() as u64));
    g.bench_function("one_second_of_frames", |b| {
        b.iter_batched_ref(
            || node.clone(),
            |n| {
                for f in &frames {
                    black_box(n.on_frame(f));
                }
            },
            criterion::BatchSize::SmallInput,
        );
    });
    g.finish();
    println!("{name}: {} frames per second of driving", frames.len());
}

fn bench(c: &mut Criterion) {
    let toyota = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../profiles/toyota-rav4-2018/profile.toml");
    if let Ok(v) = Vehicle::load(&toyota) {
        bench_on(c, "decode_toyota", Arc::new(v));
    }
    bench_on(c, "decode_felbrake", Vehicle::felbrake());
}

criterion_group!(benches, bench);
criterion_main!(benches);
