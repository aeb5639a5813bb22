//! Crash safety and a full disk, with the real binary on the real clock:
//! felbrake killed with SIGKILL at random moments leaves an MCAP log that
//! reads up to its last finished chunk and a weights file that is the old
//! or the new one, never corrupt, and a restart resumes from it; a disk
//! that fills up degrades logging, not the loop, and logging recovers.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use felbrake::logread::LogFile;
use felbrake::record::{CycleJson, WeightsJson, WeightsReason, topic};

const FELBRAKE: &str = env!("CARGO_BIN_EXE_felbrake-lab");

fn config(dir: &Path) -> std::path::PathBuf {
    // 10 ms cycles, chunks finished every 10 ms, weights saved on every
    // small change: many writes to be killed in the middle of.
    let text = format!(
        "[controller]\neta = 0.05\nhold_enabled = false\n[loop]\nperiod_ms = 10.0\nallow_non_realtime = true\n\
         [log]\ndir = {:?}\nflush_interval_ms = 10\nsync_interval_ms = 50\nweights_change = 0.0005\n\
         [paths]\nweights = {:?}\n",
        dir.join("log"),
        dir.join("weights.json")
    );
    let p = dir.join("felbrake.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// `felbrake-lab run --sim step2 --realtime` with `cfg`, its log files named
/// after `prefix`; stdout dropped, stderr piped.
fn realtime_step2(cfg: &Path, prefix: &str) -> Command {
    let mut c = Command::new(FELBRAKE);
    c.args([
        "run",
        "-c",
        cfg.to_str().unwrap(),
        "--sim",
        "step2",
        "--realtime",
    ])
    .args(["--log-prefix", prefix])
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

#[test]
fn kill_9_at_random_moments_leaves_readable_logs_and_whole_weights() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let weights = dir.path().join("weights.json");
    // Deterministic "random" kill times between 0.3 and 3 s (learning,
    // and so saving, begins with the pattern's ramp, about 1 s in).
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut saw_weights = false;
    for run in 0..8 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let ms = 300 + x % 2700;
        let prefix = format!("run{run}");
        let mut child = realtime_step2(&cfg, &prefix).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        child.kill().unwrap(); // SIGKILL
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        // Never a corrupt weights file at start-up.
        assert!(!stderr.contains("unusable"), "run {run}: {stderr}");
        if saw_weights {
            assert!(
                stderr.contains("loaded from") || !stderr.contains("the shipped weights"),
                "run {run}: {stderr}"
            );
        }

        // The log reads up to its last whole chunk: cycles 0..n in order.
        let path = dir.path().join("log").join(format!("{prefix}-001.mcap"));
        let log = LogFile::read_path(&path)
            .unwrap_or_else(|e| panic!("run {run} killed at {ms} ms: {e}"));
        let cycles: Vec<CycleJson> = log.parsed(topic::CYCLE).unwrap();
        assert!(
            cycles.iter().enumerate().all(|(k, c)| c.cycle == k as u64),
            "run {run}"
        );
        assert!(log.metadata_of("felbrake.config").is_some());
        if ms > 600 {
            assert!(
                !cycles.is_empty(),
                "run {run}: nothing readable after {ms} ms"
            );
        }

        // The weights file is whole or absent, never corrupt.
        if weights.exists() {
            let text = std::fs::read_to_string(&weights).unwrap();
            controller::Network::from_json(&text).unwrap_or_else(|e| {
                panic!("run {run} killed at {ms} ms left a corrupt weights file: {e}")
            });
            saw_weights = true;
        }
    }
    assert!(saw_weights, "no run got as far as saving its weights");

    // A restart resumes from the weights on disk, and finishes cleanly.
    let out = Command::new(FELBRAKE)
        .args([
            "run",
            "-c",
            cfg.to_str().unwrap(),
            "--sim",
            "step2",
            "--max-cycles",
            "20",
            "--log-prefix",
            "resume",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("weights: loaded from {}", weights.display())),
        "{stderr}"
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp."))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn a_full_disk_degrades_logging_not_the_loop_and_logging_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let log_dir = dir.path().join("log");
    std::fs::create_dir_all(&log_dir).unwrap();
    // The first file lands on /dev/full: every write fails with ENOSPC.
    std::os::unix::fs::symlink("/dev/full", log_dir.join("full-001.mcap")).unwrap();
    let report = dir.path().join("report.json");
    let out = realtime_step2(&cfg, "full")
        .args([
            "--max-cycles",
            "300",
            "--report-json",
            report.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("No space left on device"), "{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(r["control"]["cycles"], 300, "the loop ran every cycle");
    assert!(r["log"]["errors"].as_u64().unwrap() >= 1);
    // Recovered: the next part holds the later cycles, readable.
    let files = r["log"]["files"].as_array().unwrap();
    let last = files
        .last()
        .expect("a file after recovery")
        .as_str()
        .unwrap();
    assert!(last.ends_with("full-002.mcap"), "{files:?}");
    let log = LogFile::read_path(Path::new(last)).unwrap();
    assert!(log.truncated.is_none());
    let cycles: Vec<CycleJson> = log.parsed(topic::CYCLE).unwrap();
    assert!(
        !cycles.is_empty() && cycles.last().unwrap().cycle == 299,
        "{}",
        cycles.len()
    );
}

#[test]
fn a_kill_before_the_first_flush_leaves_a_felbrake_log_with_its_starting_weights() {
    // The watchdog on a loop stopped right after start: killed long before
    // the first flush interval ends. What the cycles were is lost (at most
    // log.flush_interval_ms of them, as documented), but the file is a
    // felbrake log: its configuration and the weights it started from.
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "[loop]\nallow_non_realtime = true\n[log]\ndir = {:?}\nflush_interval_ms = 600000\n\
         sync_interval_ms = 600000\n[paths]\nweights = {:?}\n",
        dir.path().join("log"),
        dir.path().join("weights.json")
    );
    let cfg = dir.path().join("felbrake.toml");
    std::fs::write(&cfg, text).unwrap();
    let mut child = realtime_step2(&cfg, "early").spawn().unwrap();
    std::thread::sleep(Duration::from_millis(800));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let logs: Vec<_> = std::fs::read_dir(dir.path().join("log"))
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .collect();
    assert_eq!(logs.len(), 1, "{logs:?}");
    let log = LogFile::read_path(&logs[0]).unwrap();
    assert!(log.truncated.is_some(), "killed, so unfinished");
    assert!(log.metadata_of("felbrake.config").is_some());
    let weights: Vec<WeightsJson> = log.parsed(topic::WEIGHTS).unwrap();
    assert!(
        weights
            .first()
            .is_some_and(|w| w.reason == WeightsReason::Start),
        "the starting weights are in the file at once: {} weights records",
        weights.len()
    );
}

/// The weights have their own keeper, not the logger: with logging off, a
/// run killed mid-braking has saved what it learned so far.
#[test]
fn with_logging_off_a_killed_run_has_saved_its_weights_as_they_moved() {
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "[controller]\neta = 0.05\nhold_enabled = false\n[loop]\nperiod_ms = 10.0\nallow_non_realtime = true\n\
         [log]\nenabled = false\nweights_change = 0.0005\n[paths]\nweights = {:?}\n",
        dir.path().join("weights.json")
    );
    let cfg = dir.path().join("felbrake.toml");
    std::fs::write(&cfg, text).unwrap();
    let mut child = realtime_step2(&cfg, "off").spawn().unwrap();
    // Learning, and so saving, begins with the pattern's ramp, about 1 s in.
    std::thread::sleep(Duration::from_millis(3000));
    child.kill().unwrap(); // SIGKILL: no final save
    let _ = child.wait_with_output().unwrap();
    let saved = std::fs::read_to_string(dir.path().join("weights.json"))
        .expect("the saver wrote the weights while the loop ran");
    let saved = controller::Network::from_json(&saved).unwrap();
    let shipped = felbrake::weights::shipped(0);
    assert_ne!(saved.params(), shipped.params(), "what was learned");
}
