//! What a user sees when the configuration does not fit the machine or is
//! absurd: one line naming the key and the value, before any work, with no
//! backtrace and no colour codes, even with RUST_BACKTRACE set; never
//! more than about 2 kB.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Command, Output};

fn felbrake(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_felbrake"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .env_remove("FELBRAKE_BACKTRACE")
        .output()
        .unwrap()
}

fn example_config() -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../systemd/felbrake.toml");
    std::fs::read_to_string(p).unwrap()
}

fn one_clean_line(o: &Output) -> String {
    assert!(!o.status.success());
    let err = String::from_utf8(o.stderr.clone()).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!err.contains("backtrace") && !err.contains('\x1b'), "{err}");
    err
}

#[test]
fn a_cpu_the_machine_does_not_have_is_refused_by_check_config() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("felbrake.toml");
    let text = example_config().replacen("[loop]\n", "[loop]\ncpu = 100000\n", 1);
    std::fs::write(&path, text).unwrap();
    let o = felbrake(&["check-config", "-q", path.to_str().unwrap()]);
    let err = one_clean_line(&o);
    assert!(err.contains("loop.cpu = 100000"), "{err}");
}

#[test]
fn a_log_dir_that_is_a_file_and_a_weights_path_that_is_a_dir_are_refused_before_work() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "").unwrap();
    let o = felbrake(&[
        "run",
        "--config",
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../systemd/felbrake.toml")
            .to_str()
            .unwrap(),
        "--allow-non-realtime",
        "--max-cycles",
        "3",
        "--log-dir",
        file.to_str().unwrap(),
        "--weights",
        dir.path().to_str().unwrap(),
    ]);
    let err = one_clean_line(&o);
    assert!(
        err.contains("log.dir") && err.contains("paths.weights"),
        "{err}"
    );
    // Nothing was written next to them.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn a_value_of_megabytes_is_named_not_repeated() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("felbrake.toml");
    std::fs::write(
        &path,
        format!("[loop]\nperiod_ms = {}\n", "9".repeat(1_000_000)),
    )
    .unwrap();
    let o = felbrake(&["check-config", path.to_str().unwrap()]);
    // (A parse error keeps the TOML parser's snippet with its caret.)
    assert!(!o.status.success());
    let err = String::from_utf8(o.stderr).unwrap();
    assert!(err.len() < 2100, "{} bytes", err.len());
    assert!(
        err.contains("bytes more") && !err.contains("backtrace"),
        "{err}"
    );
}

#[test]
fn controller_from_reads_a_scenario_files_controller_table_and_names_what_is_wrong() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cfg = root.join("systemd/felbrake.toml");
    let dir = tempfile::tempdir().unwrap();
    let not_a_dir = dir.path().join("a-file");
    std::fs::write(&not_a_dir, "").unwrap();
    let run = |scenario: &Path| {
        felbrake(&[
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--controller-from",
            scenario.to_str().unwrap(),
            "--log-dir",
            not_a_dir.to_str().unwrap(),
        ])
    };
    // A built-in scenario's file: its [controller] is read and valid, so
    // what stops the run is the next check, before any work.
    let err = one_clean_line(&run(&root.join("vplant/scenarios/step2.toml")));
    assert!(err.contains("log.dir"), "{err}");
    // A [controller] out of range, or a name that is not a file: named.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "name = \"bad\"\n[controller]\neta = -1.0\n").unwrap();
    let err = one_clean_line(&run(&bad));
    assert!(
        err.contains("controller.eta") && err.contains("bad.toml"),
        "{err}"
    );
    let err = one_clean_line(&run(Path::new("step2")));
    assert!(err.contains("reading step2"), "{err}");
}
