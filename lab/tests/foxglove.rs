//! Looking at a drive: every topic and field the Foxglove layout
//! (`docs/foxglove/felbrake-layout.json`) names is in a log felbrake
//! writes, and `felbrake-lab plot` draws that log.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use felbrake::config::Config;
use felbrake::logread::LogFile;
use felbrake::run::{BusChoice, RunOptions, run};
use vplant::Scenario;

const LAYOUT: &str = include_str!("../../docs/foxglove/felbrake-layout.json");

/// A step-2 log on the in-process bus, through Braking into Holding.
fn write_log(dir: &Path) -> std::path::PathBuf {
    let text = format!(
        "[loop]\nallow_non_realtime = true\nlock_memory = false\n[log]\ndir = {:?}\n[paths]\nweights = {:?}\n",
        dir.join("log"),
        dir.join("weights.json")
    );
    let cfg = Config::from_toml(&text, Path::new("test.toml")).unwrap();
    let bus = BusChoice::in_process(
        vplant::SimBus::new(&Scenario::builtin("step2").unwrap(), cfg.period_ns()),
        false,
    );
    let opts = RunOptions {
        max_cycles: Some(120),
        log_prefix: Some("drive".into()),
        identify: false,
    };
    let r = run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false))).unwrap();
    r.log.unwrap().files[0].clone()
}

/// Every `"value"` and `"topicPath"` string of the layout.
fn paths(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                match (k.as_str(), x) {
                    ("value" | "topicPath", serde_json::Value::String(s)) => out.push(s.clone()),
                    _ => paths(x, out),
                }
            }
        }
        serde_json::Value::Array(a) => a.iter().for_each(|x| paths(x, out)),
        _ => {}
    }
}

#[test]
fn every_topic_and_field_of_the_layout_is_in_a_log_felbrake_writes() {
    let dir = tempfile::tempdir().unwrap();
    let log = LogFile::read_path(&write_log(dir.path())).unwrap();
    let layout: serde_json::Value = serde_json::from_str(LAYOUT).unwrap();
    let mut refs = Vec::new();
    paths(&layout, &mut refs);
    assert!(refs.len() >= 10, "{refs:?}");
    for r in &refs {
        // "/topic.field.sub": the topic up to the first dot.
        let (topic, fields) = r.split_once('.').unwrap_or((r.as_str(), ""));
        let msg = log
            .topic(topic)
            .next()
            .unwrap_or_else(|| panic!("{r}: no messages on {topic}"));
        let mut v: serde_json::Value = serde_json::from_slice(&msg.data).unwrap();
        for f in fields.split('.').filter(|f| !f.is_empty()) {
            v = v
                .get(f)
                .unwrap_or_else(|| panic!("{r}: no field {f} in {topic}"))
                .clone();
        }
    }
}

#[test]
fn felbrake_plot_draws_a_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = write_log(dir.path());
    let out = dir.path().join("plots");
    let o = Command::new(env!("CARGO_BIN_EXE_felbrake-lab"))
        .arg("plot")
        .arg(&log)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["drive.svg", "drive.png"] {
        let n = std::fs::metadata(out.join(f)).unwrap().len();
        assert!(n > 10_000, "{f}: {n} bytes");
    }
    let svg = std::fs::read_to_string(out.join("drive.svg")).unwrap();
    for label in ["V_v", "V_d", "I_ff", "I_fb", "I_cmd", "gap, m", "state"] {
        assert!(svg.contains(label), "{label} not in the figure");
    }
    // Not a log: a clear error, no figure.
    std::fs::write(dir.path().join("x.mcap"), b"not a log").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_felbrake-lab"))
        .args(["plot", "x.mcap", "--out", "p2"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(!dir.path().join("p2/drive.png").exists());
}
