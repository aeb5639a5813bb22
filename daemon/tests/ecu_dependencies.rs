//! The program for the car links only what it runs: its dependency tree
//! (`cargo tree -e normal`, what the ECU build links) holds no plotting,
//! fonts or image codecs, no thread pool, no progress bars, no virtual
//! vehicle, no async runtime and no regex engine (issue 14); those are the
//! lab's (`felbrake-lab`) and the bench's (`vplant`). Under mlockall all of
//! the program's text is resident.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

/// Crates that must not be in the ECU program, and why.
const NOT_ON_THE_CAR: &[(&str, &str)] = &[
    ("plotters", "plotting"),
    ("plotters-backend", "plotting"),
    ("plotters-bitmap", "plotting"),
    ("plotters-svg", "plotting"),
    ("ab_glyph", "font rendering"),
    ("ttf-parser", "font parsing"),
    ("image", "image codecs"),
    ("png", "image codecs"),
    ("rayon", "a thread pool"),
    ("rayon-core", "a thread pool"),
    ("indicatif", "progress bars"),
    ("felbrake-lab", "the lab"),
    ("vplant", "the virtual vehicle"),
    (
        "tokio",
        "an async runtime (socketcan's tokio feature is vplant's)",
    ),
    ("futures", "an async runtime"),
    (
        "regex-automata",
        "a regex engine (tracing-subscriber's env-filter; RUST_LOG is read by its Targets filter)",
    ),
];

/// The names of the crates in `felbrake`'s normal dependency tree (not
/// `--offline`: on a new machine the build has fetched only what this
/// platform compiles, and cargo may want the other manifests of the lock).
fn ecu_tree() -> Vec<String> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::process::Command::new(env!("CARGO"))
        .current_dir(&root)
        .args([
            "tree", "-e", "normal", "-p", "felbrake", "--prefix", "none", "--format", "{p}",
        ])
        .output()
        .expect("cargo tree");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect();
    names.sort();
    names.dedup();
    names
}

#[test]
fn the_ecu_program_links_no_plotting_no_thread_pool_no_progress_bars_and_no_plant() {
    let tree = ecu_tree();
    // The tree is read: the crates the car does run are in it.
    for needed in ["felbrake", "controller", "can-defs", "socketcan", "mcap"] {
        assert!(
            tree.iter().any(|n| n == needed),
            "{needed} missing: {tree:?}"
        );
    }
    let found: Vec<String> = NOT_ON_THE_CAR
        .iter()
        .filter(|(name, _)| tree.iter().any(|n| n == name))
        .map(|(name, why)| format!("{name} ({why})"))
        .collect();
    assert!(
        found.is_empty(),
        "the ECU program links {}: move what uses them to felbrake-lab",
        found.join(", ")
    );
}
