//! The daemon's loop, logger, config and weights against the in-process bus
//! of the lockstep simulation, on simulated time: the MCAP output is read
//! back and checked channel by channel.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use can_defs::{BrakeCmd, LeadObject, Message};
use felbrake::config::Config;
use felbrake::logread::LogFile;
use felbrake::record::{CycleJson, FrameJson, LogJson, WeightsJson, WeightsReason, topic};
use felbrake::run::{BusChoice, RunOptions, RunReport, run};
use vplant::Scenario;

fn config(dir: &Path, extra: &str) -> (Config, String) {
    let text = format!(
        "[controller]\neta = 0.005\nhold_enabled = false\n[loop]\nallow_non_realtime = true\n\
         lock_memory = false\n[log]\ndir = {:?}\n[paths]\nweights = {:?}\n{extra}",
        dir.join("log"),
        dir.join("weights.json")
    );
    (
        Config::from_toml(&text, Path::new("test.toml")).unwrap(),
        text,
    )
}

fn run_sim(cfg: &Config, text: &str, scenario: &str, cycles: u64) -> RunReport {
    let bus = BusChoice::in_process(
        vplant::SimBus::new(&Scenario::builtin(scenario).unwrap(), cfg.period_ns()),
        false,
    );
    let opts = RunOptions {
        max_cycles: Some(cycles),
        log_prefix: Some("run".into()),
        identify: false,
    };
    run(cfg, text, bus, &opts, Arc::new(AtomicBool::new(false))).unwrap()
}

fn only_file(r: &RunReport) -> LogFile {
    let log = r.log.as_ref().unwrap();
    assert_eq!(log.files.len(), 1, "{:?}", log.files);
    LogFile::read_path(&log.files[0]).unwrap()
}

/// Every key of the message is a property of its schema, and every
/// required property is there.
fn matches_schema(schema: &[u8], msg: &[u8]) {
    let s: serde_json::Value = serde_json::from_slice(schema).unwrap();
    let m: serde_json::Value = serde_json::from_slice(msg).unwrap();
    let props = s["properties"].as_object().unwrap();
    let obj = m.as_object().unwrap();
    for k in obj.keys() {
        assert!(props.contains_key(k), "{k} is not in the schema");
    }
    for r in s["required"].as_array().unwrap() {
        assert!(
            obj.contains_key(r.as_str().unwrap()),
            "required {r} missing"
        );
    }
}

#[test]
fn every_cycle_is_logged_on_its_channels_with_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, text) = config(dir.path(), "");
    let r = run_sim(&cfg, &text, "step2", 150);
    assert_eq!(r.control.cycles, 150);
    assert_eq!(r.control.log_dropped, 0);
    let log = r.log.as_ref().unwrap();
    assert_eq!((log.lost, log.errors), (0, 0));
    let f = only_file(&r);
    assert!(f.truncated.is_none(), "{:?}", f.truncated);
    assert!(f.library.starts_with("felbrake "));

    let mut topics: Vec<_> = f.channels.values().map(|c| c.topic.as_str()).collect();
    topics.sort_unstable();
    assert_eq!(
        topics,
        [
            "/can/rx",
            "/can/tx",
            "/control/cycle",
            "/controller/weights",
            "/log"
        ]
    );
    for c in f.channels.values() {
        assert_eq!(
            (c.message_encoding.as_str(), c.schema_encoding.as_str()),
            ("json", "jsonschema")
        );
        let first = f
            .topic(&c.topic)
            .next()
            .unwrap_or_else(|| panic!("no message on {}", c.topic));
        matches_schema(&c.schema, &first.data);
    }

    // One cycle record per cycle, in order, every one parseable.
    let cycles: Vec<CycleJson> = f.parsed(topic::CYCLE).unwrap();
    assert_eq!(cycles.len(), 150);
    assert!(cycles.iter().enumerate().all(|(k, c)| c.cycle == k as u64));
    assert!(
        cycles
            .windows(2)
            .all(|w| w[1].t_mono_ns - w[0].t_mono_ns == 100_000_000)
    );
    // The car was braked: the controller engaged, learned and commanded.
    assert!(cycles.iter().any(|c| c.i_cmd_a > 0.3 && c.brake_request));
    assert!(cycles.iter().any(|c| c.learning_applied));
    let v0 = cycles.iter().find_map(|c| c.v_actual_mps).unwrap();
    assert!(v0 > 8.0, "{v0}");

    // Every received frame is in /can/rx; two frames sent per cycle.
    let rx: Vec<FrameJson> = f.parsed(topic::CAN_RX).unwrap();
    let rx_total: u64 = cycles.iter().map(|c| u64::from(c.rx_frames)).sum();
    assert_eq!(rx.len() as u64, rx_total);
    // All accepted but the radar's first report of the stopped car: a new
    // object is believed at its second report.
    let not_accepted: Vec<_> = rx.iter().filter(|f| f.status != "accepted").collect();
    let first_lead = rx.iter().position(|f| f.id == LeadObject::ID).unwrap();
    assert_eq!(not_accepted.len(), 1, "{not_accepted:?}");
    assert_eq!(not_accepted[0], &rx[first_lead]);
    assert_eq!(rx[first_lead].status, "implausible");
    let tx: Vec<FrameJson> = f.parsed(topic::CAN_TX).unwrap();
    assert_eq!(tx.len(), 300);
    let cmds: Vec<_> = tx.iter().filter(|f| f.id == BrakeCmd::ID).collect();
    assert_eq!(cmds.len(), 150);
    for (c, frame) in cycles.iter().zip(&cmds) {
        let m = BrakeCmd::try_from(frame.data.as_slice()).unwrap();
        assert!(
            (m.solenoid_current_a() - c.i_cmd_a).abs() < 1e-4,
            "{} vs {}",
            m.solenoid_current_a(),
            c.i_cmd_a
        );
    }

    // Weights at start and at shutdown; the shutdown ones are the saved file.
    let w: Vec<WeightsJson> = f.parsed(topic::WEIGHTS).unwrap();
    assert_eq!(w.first().unwrap().reason, WeightsReason::Start);
    assert_eq!(w.last().unwrap().reason, WeightsReason::Shutdown);
    assert!(w.last().unwrap().updates > 0);
    let saved = controller::Network::from_json(
        &std::fs::read_to_string(dir.path().join("weights.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        w.last().unwrap().network().unwrap().params(),
        saved.params()
    );
    assert!(r.weights_saved);

    // The configuration as metadata; state changes in /log.
    let meta = f.metadata_of("felbrake.config").unwrap();
    assert_eq!(meta["toml"], text);
    assert_eq!(meta["bus"], "sim:step2");
    let effective: Config = serde_json::from_str(&meta["effective"]).unwrap();
    assert_eq!(effective, cfg);
    let lines: Vec<LogJson> = f.parsed(topic::LOG).unwrap();
    assert!(
        lines.iter().any(|l| l.message.contains("-> Braking")),
        "{lines:?}"
    );
}

#[test]
fn a_run_on_simulated_time_is_reproducible_and_resumes_from_its_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, text) = config(dir.path(), "");
    let a = run_sim(&cfg, &text, "step2", 120);
    assert!(a.weights_source.starts_with("the shipped weights"));
    let log_a = only_file(&a);
    std::fs::remove_file(dir.path().join("weights.json")).unwrap();
    std::fs::remove_dir_all(dir.path().join("log")).unwrap();
    let b = run_sim(&cfg, &text, "step2", 120);
    let log_b = only_file(&b);
    let data = |f: &LogFile, t| f.topic(t).map(|m| m.data.clone()).collect::<Vec<_>>();
    assert_eq!(data(&log_a, topic::CYCLE), data(&log_b, topic::CYCLE));
    assert_eq!(data(&log_a, topic::CAN_TX), data(&log_b, topic::CAN_TX));
    assert_eq!(data(&log_a, topic::CAN_RX), data(&log_b, topic::CAN_RX));

    // A third run starts from the second's saved weights.
    std::fs::remove_dir_all(dir.path().join("log")).unwrap();
    let c = run_sim(&cfg, &text, "step2", 10);
    assert!(
        c.weights_source.starts_with("loaded from"),
        "{}",
        c.weights_source
    );
    let w: Vec<WeightsJson> = only_file(&c).parsed(topic::WEIGHTS).unwrap();
    let wb: Vec<WeightsJson> = log_b.parsed(topic::WEIGHTS).unwrap();
    assert_eq!(
        w[0].network().unwrap().params(),
        wb.last().unwrap().network().unwrap().params()
    );
}

#[test]
fn a_corrupt_weights_file_is_reported_and_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, text) = config(dir.path(), "");
    std::fs::write(
        dir.path().join("weights.json"),
        b"{\"format\": \"felbrake-weights\", \"w1\": [[1e999",
    )
    .unwrap();
    let r = run_sim(&cfg, &text, "step2", 20);
    assert!(
        r.weights_source.contains("unusable"),
        "{}",
        r.weights_source
    );
    let lines: Vec<LogJson> = only_file(&r).parsed(topic::LOG).unwrap();
    assert!(
        lines
            .iter()
            .any(|l| l.level == 4 && l.message.contains("weights file unusable")),
        "{lines:?}"
    );
    // Replaced by a good file at shutdown.
    let t = std::fs::read_to_string(dir.path().join("weights.json")).unwrap();
    controller::Network::from_json(&t).unwrap();
}

#[test]
fn an_unwritable_log_directory_does_not_stop_the_loop() {
    let dir = tempfile::tempdir().unwrap();
    // A regular file where the directory should be: even root cannot write there.
    std::fs::write(dir.path().join("log"), b"not a directory").unwrap();
    let (cfg, text) = config(dir.path(), "");
    let r = run_sim(&cfg, &text, "step2", 50);
    assert_eq!(r.control.cycles, 50);
    let log = r.log.unwrap();
    assert!(log.files.is_empty());
    assert!(log.errors >= 1 && log.lost > 0, "{log:?}");
    assert!(r.weights_saved);
}

#[test]
fn logging_off_writes_nothing_and_files_rotate_at_the_size_and_time_limits() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, text) = config(dir.path(), "");
    let mut off = cfg.clone();
    off.log.enabled = false;
    let r = run_sim(&off, &text, "step2", 20);
    assert!(r.log.is_none());
    assert!(!dir.path().join("log").exists());

    // Every maintenance pass starts a new file: past the size limit, and
    // (the other case) past the time limit; none loses a cycle.
    let mut small = cfg.clone();
    small.log.max_file_mib = 0;
    small.log.flush_interval_ms = 0;
    let mut short = cfg;
    short.log.max_file_minutes = 0;
    short.log.flush_interval_ms = 0;
    for limited in [small, short] {
        let r = run_sim(&limited, &text, "step2", 100);
        let files = r.log.unwrap().files;
        assert!(files.len() > 1, "{files:?}");
        let mut n = 0;
        for p in &files {
            let f = LogFile::read_path(p).unwrap();
            assert!(f.truncated.is_none());
            assert!(f.metadata_of("felbrake.config").is_some());
            n += f.topic(topic::CYCLE).count();
        }
        assert_eq!(n, 100);
        std::fs::remove_dir_all(dir.path().join("log")).unwrap();
    }
}

#[test]
fn a_truncated_log_reads_up_to_its_last_whole_chunk_and_garbage_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (mut cfg, text) = config(dir.path(), "");
    cfg.log.flush_interval_ms = 0;
    let r = run_sim(&cfg, &text, "step2", 100);
    let path = &r.log.as_ref().unwrap().files[0];
    let bytes = std::fs::read(path).unwrap();
    let whole = LogFile::read(&bytes).unwrap().topic(topic::CYCLE).count();
    // Cut within the data section: a cut in the summary after it (a
    // chunk index per record here, a tenth of the file or more) leaves
    // every message whole. The footer (opcode, length, summary start,
    // summary offset start, CRC) precedes the closing magic.
    let footer = bytes.len() - 8 - 29;
    let data_end = usize::try_from(u64::from_le_bytes(
        bytes[footer + 9..footer + 17].try_into().unwrap(),
    ))
    .unwrap();
    assert!(data_end > 0 && data_end < bytes.len(), "{data_end}");
    for cut in [data_end * 9 / 10, data_end / 2, data_end / 5] {
        let f = LogFile::read(&bytes[..cut]).unwrap();
        assert!(f.truncated.is_some(), "cut at {cut} of {}", bytes.len());
        let n = f.topic(topic::CYCLE).count();
        assert!(n < whole);
        if cut > data_end / 2 {
            assert!(n > whole / 3, "{n} of {whole}");
        }
        // What was read is a prefix of the whole run.
        let c: Vec<CycleJson> = f.parsed(topic::CYCLE).unwrap();
        assert!(c.iter().enumerate().all(|(k, c)| c.cycle == k as u64));
    }
    assert!(matches!(
        LogFile::read(b"hello world"),
        Err(felbrake::logread::LogReadError::NotMcap)
    ));
    assert!(LogFile::read(&bytes[..12]).is_err());
}

#[test]
fn a_second_run_with_the_same_name_never_replaces_the_first_runs_log() {
    // Two starts within the same second (systemd's Restart=, two sims)
    // give the same prefix: the second takes PREFIX-2, the first is kept.
    let dir = tempfile::tempdir().unwrap();
    let (cfg, text) = config(dir.path(), "");
    let a = run_sim(&cfg, &text, "step2", 30);
    let first = a.log.as_ref().unwrap().files[0].clone();
    let before = std::fs::read(&first).unwrap();
    let b = run_sim(&cfg, &text, "step2", 20);
    let second = b.log.as_ref().unwrap().files[0].clone();
    assert_ne!(first, second);
    assert!(
        second.to_string_lossy().ends_with("run-2-001.mcap"),
        "{}",
        second.display()
    );
    assert_eq!(
        std::fs::read(&first).unwrap(),
        before,
        "the first log changed"
    );
    let c = run_sim(&cfg, &text, "step2", 10);
    assert!(
        c.log.unwrap().files[0]
            .to_string_lossy()
            .ends_with("run-3-001.mcap")
    );
    assert_eq!(
        only_file(&b)
            .parsed::<CycleJson>(topic::CYCLE)
            .unwrap()
            .len(),
        20
    );
}
