//! Replay: a recording equals its replay byte for byte; divergences are
//! found and named; truncated and foreign files; candump conversion.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use felbrake::candump;
use felbrake::config::Config;
use felbrake::logread::LogFile;
use felbrake::record::{FrameJson, topic};
use felbrake::replay::{
    CycleStream, LoggedCycle, Recording, ReplayError, RunHead, RunSummary, WhatIf, replay,
};
use felbrake::run::{BusChoice, RunOptions, run};
use vplant::Scenario;

fn record(dir: &Path, cycles: u64) -> PathBuf {
    record_with(dir, cycles, |_| {})[0].clone()
}

/// A recorded run of step 2, its configuration changed by `change`: the
/// files of its log.
fn record_with(dir: &Path, cycles: u64, change: impl FnOnce(&mut Config)) -> Vec<PathBuf> {
    let text = format!(
        "[controller]\neta = 0.005\nhold_enabled = false\n[loop]\nallow_non_realtime = true\nlock_memory = false\n\
         [log]\ndir = {:?}\nflush_interval_ms = 10\n[paths]\nweights = {:?}\n",
        dir.join("log"),
        dir.join("w.json")
    );
    let mut cfg = Config::from_toml(&text, Path::new("t.toml")).unwrap();
    change(&mut cfg);
    let car = felbrake::vehicle::load(&cfg).unwrap();
    let bus = BusChoice::in_process(
        vplant::SimBus::on(
            &Scenario::builtin("step2").unwrap(),
            cfg.period_ns(),
            &car.vehicle,
        ),
        false,
    );
    let opts = RunOptions {
        max_cycles: Some(cycles),
        log_prefix: Some("rec".into()),
        identify: false,
    };
    let r = run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false))).unwrap();
    r.log.unwrap().files
}

/// `felbrake replay LOGS...` reproduces the log, `cycles` cycles of it.
fn replays_exactly(logs: &[PathBuf], cycles: usize) {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .arg("replay")
        .args(logs)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && err.contains(&format!("replay matches the log: {cycles} cycles")),
        "{err}"
    );
}

/// The parts of a cycle compared between a streamed and a whole reading.
fn cycle_facts(c: &LoggedCycle) -> String {
    format!(
        "{:?} {:?} {:?} {:?} {:?}",
        c.rx,
        c.rx_status,
        c.cmd,
        c.timing,
        c.logged.as_ref().map(|l| &l.1)
    )
}

#[test]
fn a_rotated_run_streams_cycle_by_cycle_as_it_reads_whole() {
    let dir = tempfile::tempdir().unwrap();
    let parts = record_with(dir.path(), 100, |c| {
        c.log.max_file_mib = 0; // a new part at every maintenance pass
        c.log.flush_interval_ms = 0;
    });
    assert!(parts.len() > 2, "{parts:?}");
    let files: Vec<LogFile> = parts
        .iter()
        .map(|p| LogFile::read_path(p).unwrap())
        .collect();
    let whole = Recording::from_files(&files).unwrap();
    let mut s = CycleStream::open(&parts, || unreachable!("not a bus log")).unwrap();
    assert!(!s.bus_log);
    assert_eq!(s.head.initial.params(), whole.initial.params());
    assert_eq!(s.head.config, whole.config);
    let mut n = 0;
    while let Some(c) = s.next_cycle().unwrap() {
        assert_eq!(cycle_facts(&c), cycle_facts(&whole.cycles[n]), "cycle {n}");
        n += 1;
    }
    assert_eq!((n, whole.cycles.len()), (100, 100));
    assert_eq!(s.truncated(), None);
    // And the command line replays the parts, streamed, byte for byte.
    replays_exactly(&parts, 100);
    // From the second part on, it is refused: not the start of a run.
    match CycleStream::open(&parts[1..], || unreachable!()) {
        Err(ReplayError::NotFelbrake(why)) => assert!(why.contains("first part"), "{why}"),
        other => panic!("{other:?}"),
    }
}

fn cycle_bytes(f: &LogFile) -> Vec<Vec<u8>> {
    f.topic(topic::CYCLE).map(|m| m.data.clone()).collect()
}

#[test]
fn a_recording_replays_byte_for_byte_and_its_replay_log_is_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path(), 120);
    let log = LogFile::read_path(&path).unwrap();
    let rec = Recording::from_files(std::slice::from_ref(&log)).unwrap();
    assert_eq!(rec.cycles.len(), 120);
    let mut replayed = Vec::new();
    let d = replay(&rec, &WhatIf::default(), |c| {
        replayed.push(serde_json::to_vec(&c.json).unwrap())
    });
    assert_eq!(d, None);
    assert_eq!(replayed, cycle_bytes(&log));

    // Through the command line, writing the replayed run: its /control/cycle
    // is the recording's, byte for byte.
    let out = dir.path().join("replayed.mcap");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args([
            "replay",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let again = LogFile::read_path(&out).unwrap();
    assert_eq!(cycle_bytes(&again), cycle_bytes(&log));
    let rx = |f: &LogFile| {
        f.topic(topic::CAN_RX)
            .map(|m| m.data.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(rx(&again), rx(&log));
    // And the replayed log replays too.
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["replay", out.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(st.success());
}

#[test]
fn a_divergence_is_reported_with_cycle_field_and_values() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path(), 80);
    let log = LogFile::read_path(&path).unwrap();
    let mut rec = Recording::from_files(&[log]).unwrap();
    // A wheel-speed frame altered in cycle 40 (its checksum no longer holds).
    let k = rec.cycles[40]
        .rx
        .iter()
        .position(|f| f.id == 0x1A0)
        .unwrap();
    rec.cycles[40].rx[k].data[3] ^= 0x10;
    let d = replay(&rec, &WhatIf::default(), |_| {}).unwrap();
    assert_eq!(d.cycle, 40);
    assert_eq!(d.field, format!("/can/rx[{k}] (0x1A0) status"));
    assert_eq!(
        (d.logged.as_str(), d.replayed.as_str()),
        ("accepted", "bad_checksum")
    );

    // The cycle record itself: the logged desired speed edited in cycle 30.
    let mut rec = Recording::from_files(&[LogFile::read_path(&path).unwrap()]).unwrap();
    let (j, raw) = rec.cycles[30].logged.as_mut().unwrap();
    j.v_desired_mps += 1e-9;
    *raw = serde_json::to_vec(j).unwrap();
    let d = replay(&rec, &WhatIf::default(), |_| {}).unwrap();
    assert_eq!((d.cycle, d.field.as_str()), (30, "v_desired_mps"), "{d}");
    assert_ne!(d.logged, d.replayed);

    // A what-if differs from its first cycle on, and says where.
    let rec = Recording::from_files(&[LogFile::read_path(&path).unwrap()]).unwrap();
    let w = WhatIf {
        learning: Some(false),
        ..WhatIf::default()
    };
    let d = replay(&rec, &w, |_| {}).unwrap();
    assert_eq!((d.cycle, d.field.as_str()), (0, "learning_enabled"));

    let out = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args([
            "replay",
            "--json",
            path.to_str().unwrap(),
            "--learning",
            "off",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "a what-if is not a failure");
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["exact"], false);
    assert_eq!(j["divergence"]["field"], "learning_enabled");

    // A what-if's own log carries what it ran with, and replays exactly.
    let whatif = dir.path().join("whatif.mcap");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args([
            "replay",
            path.to_str().unwrap(),
            "--learning",
            "off",
            "--out",
            whatif.to_str().unwrap(),
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["replay", whatif.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(st.success());
    // Its metadata edited to say learning was on: no longer the same run,
    // and the command line says so with exit code 1.
    let edited = dir.path().join("edited.mcap");
    let mut bytes = std::fs::read(&whatif).unwrap();
    let needle = b"\"learning\":false";
    let pos = bytes
        .windows(needle.len())
        .position(|w| w == needle)
        .expect("learning in the metadata");
    bytes[pos + 11..pos + 16].copy_from_slice(b"true ");
    std::fs::write(&edited, &bytes).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["replay", edited.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("diverges from the log at cycle 0: learning_enabled")
    );
}

#[test]
fn a_truncated_log_replays_to_its_last_whole_chunk_and_foreign_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path(), 100);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let rec = Recording::from_files(&[LogFile::read_path(&cut).unwrap()]).unwrap();
    assert!(rec.truncated.is_some());
    assert!(
        rec.cycles.len() > 20 && rec.cycles.len() < 100,
        "{}",
        rec.cycles.len()
    );
    assert_eq!(replay(&rec, &WhatIf::default(), |_| {}), None);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["replay", cut.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("ends early"));

    // Not MCAP: a clear error, exit code 1, no panic.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"PK\x03\x04 not an mcap file at all").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["replay", junk.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not an MCAP file"));

    // An MCAP from another program.
    let other = dir.path().join("other.mcap");
    {
        let mut w = mcap::WriteOptions::new()
            .library("someone-else 1.0")
            .create(std::io::BufWriter::new(
                std::fs::File::create(&other).unwrap(),
            ))
            .unwrap();
        let ch = w
            .add_channel(0, "/chatter", "json", &Default::default())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 0,
                log_time: 1,
                publish_time: 1,
            },
            b"{}",
        )
        .unwrap();
        w.finish().unwrap();
    }
    match Recording::from_files(&[LogFile::read_path(&other).unwrap()]) {
        Err(ReplayError::NotFelbrake(why)) => assert!(why.contains("someone-else"), "{why}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn candump_logs_convert_both_ways_and_a_bus_log_replays() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path(), 100);
    let log = LogFile::read_path(&path).unwrap();
    let mut dump = Vec::new();
    let written = candump::mcap_to_candump(
        &mut felbrake::logread::LogReader::open(&path).unwrap(),
        "vcan0",
        &mut dump,
    )
    .unwrap();
    assert_eq!(written.out_of_order, 0);
    let text = String::from_utf8(dump).unwrap();
    let frames = candump::parse_log(&text, false).unwrap().0;
    assert_eq!(written.frames, frames.len() as u64);
    // In time order, although the file is so only to within a cycle.
    assert!(frames.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
    let n_rx = log.topic(topic::CAN_RX).count();
    let n_tx = log.topic(topic::CAN_TX).count();
    assert_eq!(frames.len(), n_rx + n_tx);
    // Every logged frame is in the candump log, bytes intact.
    let logged: Vec<FrameJson> = log.parsed(topic::CAN_RX).unwrap();
    let mut from_dump: Vec<(u32, Vec<u8>)> = frames
        .iter()
        .filter(|f| f.frame.id < 0x200)
        .map(|f| (f.frame.id, f.frame.payload().to_vec()))
        .collect();
    let mut want: Vec<(u32, Vec<u8>)> = logged.iter().map(|f| (f.id, f.data.clone())).collect();
    from_dump.sort();
    want.sort();
    assert_eq!(from_dump, want);

    // And back: a bus log, which replays through the controller.
    let bus = dir.path().join("bus.mcap");
    candump::frames_to_mcap(&frames, "test", &bus).unwrap();
    let b = LogFile::read_path(&bus).unwrap();
    assert!(b.metadata_of(candump::BUSLOG_METADATA).is_some());
    assert_eq!(b.topic(topic::CAN_RX).count(), n_rx);
    let rx = candump::rx_frames(&b).unwrap();
    let cfg = Config::default();
    let rec = Recording::from_bus_frames(&rx, cfg, controller::Network::random(1)).unwrap();
    assert!(rec.cycles.len() >= 95, "{}", rec.cycles.len());
    let mut cycles = Vec::new();
    assert_eq!(
        replay(&rec, &WhatIf::default(), |c| cycles.push(c.json.clone())),
        None
    );
    let s = RunSummary::of(cycles.iter());
    assert!(s.braking_cycles > 50, "{s:?}");
    // Streamed from the file, the same cycles.
    let mut st = CycleStream::open(std::slice::from_ref(&bus), || RunHead {
        config: Config::default(),
        initial: controller::Network::random(1),
        config_toml: String::new(),
        car: felbrake::vehicle::Car::felbrake("can0"),
        identify: false,
    })
    .unwrap();
    assert!(st.bus_log);
    let mut n = 0;
    while let Some(c) = st.next_cycle().unwrap() {
        assert_eq!(cycle_facts(&c), cycle_facts(&rec.cycles[n]), "cycle {n}");
        n += 1;
    }
    assert_eq!(n, rec.cycles.len());
}

/// A candump -l log recorded by can-utils' candump on vcan0 in the VM
/// (tests/fixtures/make-candump-fixture), converted and replayed.
#[test]
fn a_real_candump_log_converts_and_replays() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/step2.candump.log");
    let text = std::fs::read_to_string(&fixture).unwrap();
    let frames = candump::parse_log(&text, false).unwrap().0;
    assert!(frames.len() > 1000);
    let dir = tempfile::tempdir().unwrap();
    let bus = dir.path().join("bus.mcap");
    let out = dir.path().join("replayed.mcap");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["convert", fixture.to_str().unwrap(), bus.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(st.success());
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args([
            "replay",
            "--json",
            bus.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        j["replayed"]["braking_cycles"].as_u64().unwrap() > 30,
        "{j}"
    );
    let replayed = LogFile::read_path(&out).unwrap();
    assert!(replayed.topic(topic::CYCLE).count() > 80);
}

#[test]
fn replay_refuses_to_write_over_the_log_it_replays() {
    let dir = tempfile::tempdir().unwrap();
    let path = record(dir.path(), 30);
    let before = std::fs::read(&path).unwrap();
    // Also through another name for the same file.
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&path, &link).unwrap();
    for out in [&path, &link] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
            .arg("replay")
            .arg(&path)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("is the log being replayed"), "{err}");
    }
    assert_eq!(std::fs::read(&path).unwrap(), before);
}

/// A log recorded before the ECU/lab restructuring (issue 14), made by
/// tests/fixtures/make-replay-fixture: it must still replay byte for byte.
#[test]
fn a_log_recorded_before_the_restructuring_replays_byte_for_byte() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/step2.mcap");
    replays_exactly(std::slice::from_ref(&fixture), 150);
    let rec = Recording::from_files(&[LogFile::read_path(&fixture).unwrap()]).unwrap();
    assert_eq!(replay(&rec, &WhatIf::default(), |_| {}), None);
}

#[test]
fn a_drive_on_a_toyota_s_two_buses_replays_byte_for_byte_without_its_profile_files() {
    let dir = tempfile::tempdir().unwrap();
    // The profile and its DBC files, removed once the drive is recorded:
    // the log carries them.
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018");
    let copy = dir.path().join("toyota");
    std::fs::create_dir(&copy).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, copy.join(p.file_name().unwrap())).unwrap();
    }
    let logs = record_with(dir.path(), 120, |c| {
        c.vehicle.profile = Some(copy.join("profile.toml"));
        c.can.interfaces.insert("radar".into(), "vcan1".into());
    });
    // The profile moves away (the log carries it); a configuration naming
    // it where it now is serves the candump round trip below.
    let moved = dir.path().join("car");
    std::fs::rename(&copy, &moved).unwrap();
    replays_exactly(&logs, 120);

    let f = LogFile::read_path(&logs[0]).unwrap();
    let meta = f.metadata_of(felbrake::vehicle::METADATA).unwrap();
    assert_eq!(meta["buses"], "pt=can0,radar=vcan1");
    let rx: Vec<FrameJson> = f.parsed(topic::CAN_RX).unwrap();
    let on_radar = rx.iter().filter(|j| j.bus == 1).count();
    assert!(on_radar > 16 * 2 * 20, "{on_radar} radar frames");
    assert!(
        rx.iter().all(|j| j.status == "accepted"),
        "every frame valid"
    );
    let cycles: Vec<serde_json::Value> = f.parsed(topic::CYCLE).unwrap();
    let chosen = cycles
        .iter()
        .filter(|c| c["radar"]["reason"] == "same_lead")
        .count();
    assert!(chosen > 100, "{chosen} cycles kept the lead");

    // As a candump log, each bus on its interface.
    let out = dir.path().join("drive.log");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .arg("convert")
        .arg(&logs[0])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.lines().any(|l| l.contains(" vcan1 210#")),
        "TRACK_A_0 (0x210) on vcan1"
    );
    assert!(
        text.lines().any(|l| l.contains(" can0 0AA#")),
        "WHEEL_SPEEDS (0xAA) on can0"
    );

    // And back: a candump log of two buses needs the car's configuration,
    // which files each interface under its bus. TRACK_B_0 is 0x220 on the
    // radar bus, felbrake's own BRAKE_CMD on its own message set: here it
    // is the car's, received.
    let felbrake = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
            .args(args)
            .output()
            .unwrap()
    };
    let bus = dir.path().join("bus.mcap");
    let o = felbrake(&["convert".as_ref(), out.as_os_str(), bus.as_os_str()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--config"), "{err}");
    assert!(!bus.exists(), "no partial output");
    let cfg = dir.path().join("car.toml");
    std::fs::write(
        &cfg,
        format!(
            "[vehicle]\nprofile = {:?}\n[can.interfaces]\nradar = \"vcan1\"\n",
            moved.join("profile.toml")
        ),
    )
    .unwrap();
    let o = felbrake(&[
        "convert".as_ref(),
        "--config".as_ref(),
        cfg.as_os_str(),
        out.as_os_str(),
        bus.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b = LogFile::read_path(&bus).unwrap();
    let rx: Vec<FrameJson> = b.parsed(topic::CAN_RX).unwrap();
    let tx: Vec<FrameJson> = b.parsed(topic::CAN_TX).unwrap();
    assert!(
        rx.iter().any(|j| (j.bus, j.id) == (1, 0x220)),
        "TRACK_B_0 received"
    );
    assert!(
        tx.iter()
            .all(|j| j.bus == 0 && (j.id == 0x2F0 || j.id == 0x2F1)),
        "felbrake's own"
    );
    assert_eq!(tx.len(), 2 * 120, "its command and status every cycle");
    // The bus log drives the controller on the car it names.
    let o = felbrake(&[
        "replay".as_ref(),
        "--config".as_ref(),
        cfg.as_os_str(),
        bus.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let frames: Vec<_> = rx.iter().map(|j| j.frame(j.t_mono_ns).unwrap()).collect();
    let replayed = Recording::from_bus_frames(
        &frames,
        Config::load(&cfg).unwrap(),
        controller::Network::random(1),
    )
    .unwrap();
    assert!(
        replayed.cycles.len() >= 119,
        "{} cycles",
        replayed.cycles.len()
    );
    let mut braking = 0;
    replay(&replayed, &WhatIf::default(), |c| {
        braking += usize::from(c.json.state == can_defs::CtrlState::Braking);
        assert!(
            c.verdicts
                .iter()
                .all(|v| *v == controller::Verdict::Accepted)
        );
    });
    assert!(
        braking > 50,
        "{braking} braking cycles from the converted drive"
    );
}
