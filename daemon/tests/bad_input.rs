//! Bad input to every decoder of the daemon, as properties: arbitrary and
//! mutated bytes into the MCAP reader and the replay, arbitrary text into
//! the candump parser, the configuration and the weights file. No panic,
//! no unbounded allocation (the reader bounds every length), and what
//! parses is usable. The inputs that the fuzzer (fuzz/run) found are kept
//! here as regression cases.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use felbrake::candump;
use felbrake::config::Config;
use felbrake::logread::LogFile;
use felbrake::replay::{Recording, WhatIf, replay};
use felbrake::run::{BusChoice, RunOptions, run};
use proptest::prelude::*;

fn read_and_replay(bytes: &[u8]) {
    if let Ok(log) = LogFile::read(bytes)
        && let Ok(rec) = Recording::from_files(&[log])
    {
        let _ = replay(&rec, &WhatIf::default(), |c| {
            assert!(c.json.i_cmd_a.is_finite())
        });
    }
}

fn a_real_log() -> Vec<u8> {
    static LOG: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    LOG.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            "[loop]\nallow_non_realtime = true\nlock_memory = false\n[log]\ndir = {:?}\n[paths]\nweights = {:?}\n",
            dir.path().join("log"),
            dir.path().join("w.json")
        );
        let cfg = Config::from_toml(&text, Path::new("t.toml")).unwrap();
        let bus = BusChoice::in_process(vplant::SimBus::new(&vplant::Scenario::builtin("step2").unwrap(), cfg.period_ns()), false);
        let opts = RunOptions {
            max_cycles: Some(15),
            log_prefix: Some("p".into()),
            identify: false,
        };
        let r = run(&cfg, &text, bus, &opts, Arc::new(AtomicBool::new(false))).unwrap();
        std::fs::read(&r.log.unwrap().files[0]).unwrap()
    })
    .clone()
}

/// The offsets of the top-level chunk records of an MCAP file.
fn chunk_offsets(bytes: &[u8]) -> Vec<(usize, usize)> {
    let (mut at, mut out) = (8usize, Vec::new());
    while at + 9 <= bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x06 {
            out.push((at, len));
        }
        at += 9 + len;
    }
    out
}

#[test]
fn a_device_or_a_file_larger_than_memory_allows_is_refused_before_it_is_read() {
    use felbrake::logread::LogReadError;
    // /dev/zero (or a fifo fed from it) would be read until memory ran out.
    let e = LogFile::read_path(Path::new("/dev/zero")).unwrap_err();
    assert!(matches!(e, LogReadError::NotAFile), "{e}");
    // A sparse file of 1 TiB that starts like MCAP: refused at once, not
    // read for minutes into more memory than the machine has.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("huge.mcap");
    let f = std::fs::File::create(&p).unwrap();
    std::io::Write::write_all(&mut &f, felbrake::logread::MAGIC).unwrap();
    f.set_len(1 << 40).unwrap();
    let e = LogFile::read_path(&p).unwrap_err();
    assert!(
        matches!(
            e,
            LogReadError::TooLarge {
                size_mib: 1_048_576,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("needs about 16777216 MiB"), "{e}");
    // Not MCAP: refused at its first 8 bytes, whatever its size.
    let q = dir.path().join("zeros.mcap");
    std::fs::File::create(&q).unwrap().set_len(1 << 40).unwrap();
    assert!(matches!(
        LogFile::read_path(&q).unwrap_err(),
        LogReadError::NotMcap
    ));
}

#[test]
fn replay_and_convert_stream_so_a_huge_file_is_refused_at_its_first_bad_record() {
    use felbrake::logread::{LogReadError, LogReader, MAX_RECORD_BYTES};
    let dir = tempfile::tempdir().unwrap();
    // 1 TiB of zeros after the magic: not walked nine bytes at a time, nor
    // read whole: its first record is not an MCAP record.
    let p = dir.path().join("huge.mcap");
    let f = std::fs::File::create(&p).unwrap();
    std::io::Write::write_all(&mut &f, felbrake::logread::MAGIC).unwrap();
    f.set_len(1 << 40).unwrap();
    for args in [vec!["replay"], vec!["convert"]] {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"));
        cmd.args(&args).arg(&p);
        if args[0] == "convert" {
            cmd.arg(dir.path().join("out.log"));
        }
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?}");
        assert!(
            err.contains("damaged MCAP file at byte 8: opcode 0x00 is not an MCAP record"),
            "{args:?}: {err}"
        );
    }
    // A chunk that claims a gigabyte, and the file has it (sparse): refused
    // before anything is allocated for it.
    let q = dir.path().join("big-record.mcap");
    let mut head = felbrake::logread::MAGIC.to_vec();
    head.push(0x06);
    head.extend_from_slice(&(1u64 << 30).to_le_bytes());
    std::fs::write(&q, &head).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&q)
        .unwrap()
        .set_len(2 << 30)
        .unwrap();
    let mut r = LogReader::open(&q).unwrap();
    match r.next_message() {
        Err(LogReadError::Damaged { offset: 8, reason }) => {
            assert!(
                reason.contains(&format!("at most {MAX_RECORD_BYTES}")),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_damaged_chunk_is_an_error_with_its_offset_not_a_short_log() {
    let good = a_real_log();
    let chunks = chunk_offsets(&good);
    assert!(!chunks.is_empty());
    // One bit flipped in the middle of the first chunk's data, with more
    // records after it.
    let (at, len) = chunks[0];
    let mut bad = good.clone();
    bad[at + 9 + len / 2] ^= 0x10;
    match LogFile::read(&bad) {
        Err(felbrake::logread::LogReadError::Damaged { offset, .. }) => assert_eq!(offset, at),
        other => panic!("{other:?}"),
    }
    // Streamed, the same error once, then the end: never the same record
    // again and again.
    let mut r = felbrake::logread::LogReader::from_bytes(&bad).unwrap();
    let mut errors = 0;
    for _ in 0..100_000 {
        match r.next_message() {
            Ok(Some(_)) => {}
            Ok(None) => break,
            Err(_) => errors += 1,
        }
    }
    assert_eq!(errors, 1);
    assert!(matches!(r.next_message(), Ok(None)));
    // A chunk that checks (no CRC, no compression) around a message record
    // too short to parse: damage inside the chunk, reported once.
    let mut inner = vec![0x05];
    inner.extend(3u64.to_le_bytes());
    inner.extend([0u8; 3]);
    let mut body = Vec::new();
    body.extend(0u64.to_le_bytes());
    body.extend(0u64.to_le_bytes());
    body.extend((inner.len() as u64).to_le_bytes());
    body.extend(0u32.to_le_bytes());
    body.extend(0u32.to_le_bytes());
    body.extend((inner.len() as u64).to_le_bytes());
    body.extend(&inner);
    let mut file = felbrake::logread::MAGIC.to_vec();
    file.push(0x06);
    file.extend((body.len() as u64).to_le_bytes());
    file.extend(&body);
    let mut r = felbrake::logread::LogReader::from_bytes(&file).unwrap();
    match r.next_message() {
        Err(felbrake::logread::LogReadError::Damaged { offset: 8, reason }) => {
            assert!(reason.contains("inside a chunk"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(r.next_message(), Ok(None)));
    // Its length field hit: the finished file no longer adds up.
    let mut bad = good.clone();
    bad[at + 1] ^= 0x01;
    assert!(matches!(
        LogFile::read(&bad),
        Err(felbrake::logread::LogReadError::Damaged { .. })
    ));
    // Cut short in a chunk, as a crash leaves it: not damage; read up to
    // the last whole chunk, or broken before the first message.
    let (last_at, last_len) = *chunks.last().unwrap();
    match LogFile::read(&good[..last_at + 9 + last_len / 2]) {
        Ok(log) => assert!(log.truncated.is_some() && chunks.len() > 1),
        Err(e) => assert!(
            matches!(e, felbrake::logread::LogReadError::Broken(_)) && chunks.len() == 1,
            "{e:?}"
        ),
    }
    // And the replay says so and fails.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.mcap");
    let mut bad = good.clone();
    bad[at + 9 + len / 2] ^= 0x10;
    std::fs::write(&path, &bad).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(["replay", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("damaged MCAP file at byte {at}")),
        "{err}"
    );
}

#[test]
fn inputs_the_fuzzer_found_are_read_without_panic_or_huge_allocations() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz");
    for e in std::fs::read_dir(dir).unwrap() {
        let bytes = std::fs::read(e.unwrap().path()).unwrap();
        read_and_replay(&bytes);
    }
    // A chunk that claims to decompress to 2^60 bytes.
    let mut b = felbrake::logread::MAGIC.to_vec();
    let mut body = Vec::new();
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&(1u64 << 60).to_le_bytes());
    body.extend_from_slice(&0u32.to_le_bytes());
    body.extend_from_slice(&4u32.to_le_bytes());
    body.extend_from_slice(b"zstd");
    body.extend_from_slice(&0u64.to_le_bytes());
    b.push(0x06);
    b.extend_from_slice(&(body.len() as u64).to_le_bytes());
    b.extend_from_slice(&body);
    assert!(LogFile::read(&b).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn arbitrary_bytes_after_the_magic_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..2000)) {
        let mut b = felbrake::logread::MAGIC.to_vec();
        b.extend_from_slice(&tail);
        read_and_replay(&b);
    }

    #[test]
    fn a_real_log_mutated_or_cut_never_panics(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut b = a_real_log();
        for (at, x) in flips {
            let i = at.index(b.len());
            b[i] ^= x | 1;
        }
        let n = cut.index(b.len() + 1);
        read_and_replay(&b[..n]);
    }

    #[test]
    fn candump_lines_never_panic_and_what_parses_round_trips(line in "\\PC{0,60}") {
        if let Ok(Some(f)) = candump::parse_line(&line, 1) {
            let again = candump::parse_line(&candump::format_line(f.t_ns / 1000 * 1000, &f.iface, &f.frame), 1).unwrap().unwrap();
            prop_assert_eq!((again.frame.id, again.frame.len, again.frame.data), (f.frame.id, f.frame.len, f.frame.data));
        }
    }

    #[test]
    fn candump_shaped_lines_never_panic(
        ts in "\\([0-9]{0,12}\\.[0-9]{0,10}\\)",
        id in "[0-9A-Fa-fxX]{0,9}",
        data in "[0-9A-Fa-f#R]{0,20}",
    ) {
        let _ = candump::parse_line(&format!("{ts} can0 {id}#{data}"), 1);
    }

    #[test]
    fn configuration_text_never_panics(text in "\\PC{0,200}") {
        if let Ok(cfg) = Config::from_toml(&text, Path::new("p.toml")) {
            prop_assert!(cfg.period_ns() >= 1_000_000);
        }
    }

    #[test]
    fn configuration_values_out_of_range_are_refused_by_key(period in any::<f64>(), prio in any::<i64>()) {
        let text = format!("[loop]\nperiod_ms = {period:?}\npriority = {prio}\n");
        match Config::from_toml(&text, Path::new("p.toml")) {
            Ok(cfg) => prop_assert!((1.0..=1000.0).contains(&cfg.control_loop.period_ms) || cfg.period_ns() >= 1_000_000),
            Err(e) => prop_assert!(e.to_string().contains("loop.") || e.to_string().contains("p.toml")),
        }
    }

    #[test]
    fn weights_text_never_panics_and_what_loads_is_finite(text in "\\PC{0,300}") {
        if let Ok(n) = controller::Network::from_json(&text) {
            prop_assert!(n.params().iter().all(|p| p.is_finite()));
        }
    }
}
