#![allow(clippy::expect_used)]
//! What logging costs: the control thread's hand-over of a record to the
//! logger (per push, p50/p99/max, with the logger thread writing MCAP
//! behind it, at the 1 kHz of a 1 ms loop), the logger's sustained write
//! rate with zstd and with lz4, and the bytes of log per hour of driving.
//! Not criterion: per-push percentiles are the figure, so the pushes are
//! timed one by one. Prints one `name value unit` line per figure.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use felbrake::config::{Compression, Config};
use felbrake::logger::{Logger, LoggerOptions};
use felbrake::record::{CycleLog, CycleTiming, Record};
use felbrake::run::{BusChoice, RunOptions, run};
use felbrake::stats::Histogram;
use vplant::Scenario;

fn options(dir: &std::path::Path, compression: Compression, prefix: &str) -> LoggerOptions {
    LoggerOptions {
        dir: dir.to_path_buf(),
        prefix: prefix.into(),
        max_file_bytes: u64::MAX,
        max_file_age: std::time::Duration::MAX,
        compression,
        flush_interval: Duration::from_secs(1),
        sync_interval: Duration::from_secs(5),
        metadata: Vec::new(),
        wall_minus_mono_ns: 0,
        single_file: true,
    }
}

/// Records of a real run: what the loop pushes per cycle.
fn sample_records() -> Vec<Record> {
    // One cycle record and the frames of one cycle of a braking run.
    let sc = Scenario::builtin("step2").expect("builtin");
    let mut node =
        controller::ControlNode::new(controller::Controller::new(sc.controller), sc.node);
    let mut ecu = vplant::VehicleEcu::new(&sc);
    let mut out = Vec::new();
    let mut frames = Vec::new();
    for _ in 0..100 {
        ecu.step(|f| frames.push(f));
    }
    for f in &frames {
        out.push(Record::Rx(*f, node.on_frame(f)));
    }
    let o = node.cycle(100_000_000, 0.1, None);
    out.push(Record::Tx(o.cmd, true));
    out.push(Record::Tx(o.status, true));
    out.push(Record::Cycle(CycleLog {
        timing: CycleTiming::ideal(0, 100_000_000, 0.1),
        out: o,
        learning_enabled: true,
        rx_frames: frames.len() as u32,
    }));
    out
}

fn push_latency(dir: &std::path::Path, records: &[Record], cycles: u32) {
    let (mut sink, rx) = felbrake::queue::channel(2048, false);
    let Ok((logger, _text)) = Logger::spawn(options(dir, Compression::Zstd, "push"), rx) else {
        println!("logging_push_p99 failed -");
        return;
    };
    let mut h = Histogram::new();
    // `cycles` cycles at 1 kHz: each pushes one cycle's records.
    let start = Instant::now();
    for k in 0..cycles {
        for r in records {
            let t0 = Instant::now();
            sink.push(*r);
            h.record(t0.elapsed().as_nanos() as i64);
        }
        let next = start + Duration::from_millis(u64::from(k) + 1);
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    let dropped = sink.dropped();
    drop(sink);
    let _ = logger.finish();
    let p = h.percentiles();
    println!("logging_push_p50 {} ns", p.p50_ns);
    println!("logging_push_p99 {} ns", p.p99_ns);
    println!("logging_push_max {} ns", p.max_ns);
    println!("logging_push_dropped {dropped} records");
}

fn write_rate(
    dir: &std::path::Path,
    records: &[Record],
    compression: Compression,
    name: &str,
    n_cycles: u64,
) {
    let (mut sink, rx) = felbrake::queue::channel(8192, true);
    let Ok((logger, _text)) = Logger::spawn(options(dir, compression, name), rx) else {
        return;
    };
    let t0 = Instant::now();
    for _ in 0..n_cycles {
        for r in records {
            sink.push(*r);
        }
    }
    drop(sink);
    let rep = logger.finish();
    let s = t0.elapsed().as_secs_f64();
    let file = std::fs::metadata(dir.join(format!("{name}.mcap"))).map_or(0, |m| m.len());
    println!(
        "logger_{name}_records_per_s {:.0} records/s",
        rep.messages as f64 / s
    );
    println!(
        "logger_{name}_json_mb_per_s {:.1} MB/s",
        rep.bytes as f64 / s / 1e6
    );
    println!(
        "logger_{name}_file_mb_per_s {:.2} MB/s",
        file as f64 / s / 1e6
    );
}

fn per_hour(dir: &std::path::Path, compression: &str, cycles: u64) {
    // One minute of a braking drive at 100 ms, on simulated time.
    let text = format!(
        "[controller]\nhold_enabled = false\n[loop]\nallow_non_realtime = true\nlock_memory = false\n\
         [log]\ndir = {:?}\ncompression = \"{compression}\"\n[paths]\nweights = {:?}\n",
        dir.join(compression),
        dir.join("w.json")
    );
    let Ok(cfg) = Config::from_toml(&text, std::path::Path::new("bench.toml")) else {
        return;
    };
    let Ok(sc) = Scenario::builtin("step2") else {
        return;
    };
    let mut sc = sc;
    sc.end.max_s = 70.0;
    let opts = RunOptions {
        max_cycles: Some(cycles),
        log_prefix: Some("hour".into()),
        identify: false,
    };
    let bus = BusChoice::in_process(vplant::SimBus::new(&sc, cfg.period_ns()), false);
    let Ok(r) = run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false))) else {
        return;
    };
    let bytes: u64 = r.log.map_or(0, |l| {
        l.files
            .iter()
            .filter_map(|f| std::fs::metadata(f).ok())
            .map(|m| m.len())
            .sum()
    });
    let hours = cycles as f64 * 0.1 / 3600.0;
    println!(
        "log_bytes_per_hour_{compression} {:.1} MB/h",
        bytes as f64 / hours / 1e6
    );
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --all-targets` does not:
    // then a short run only checks that it works.
    let full = std::env::args().any(|a| a == "--bench");
    let k = if full { 1 } else { 20 };
    let Ok(dir) = tempfile::tempdir() else { return };
    let records = sample_records();
    println!("logging_records_per_cycle {} records", records.len());
    push_latency(dir.path(), &records, 3000 / k);
    write_rate(
        dir.path(),
        &records,
        Compression::Zstd,
        "zstd",
        4000 / u64::from(k),
    );
    write_rate(
        dir.path(),
        &records,
        Compression::Lz4,
        "lz4",
        4000 / u64::from(k),
    );
    per_hour(dir.path(), "zstd", 600 / u64::from(k));
    per_hour(dir.path(), "lz4", 600 / u64::from(k));
}
