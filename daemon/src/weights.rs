//! The learned weights on disk: loaded at start (a missing file means the
//! weights felbrake ships, a corrupt one is reported and replaced by them,
//! never a crash), saved atomically (temporary file, fsync, rename, fsync of
//! the directory), so that the file is always the old or the new one.
//!
//! The shipped weights (`daemon/weights/shipped.json`, compiled in) are
//! felbrake's controller after the paper's step 1, made by `felbrake
//! experiment weights --out daemon/weights/shipped.json`; a test
//! regenerates them and compares.

use std::io::Write;
use std::path::Path;

use controller::{Network, WeightsError};

/// The shipped weights' file, as compiled in.
pub const SHIPPED_JSON: &str = include_str!("../weights/shipped.json");

/// The shipped weights; a fresh initialisation from `seed` should the
/// compiled-in file ever not parse (a test makes sure it does).
pub fn shipped(seed: u64) -> Network {
    Network::from_json(SHIPPED_JSON).unwrap_or_else(|_| Network::random(seed))
}

/// How the weights were obtained at start.
#[derive(Debug)]
pub enum Loaded {
    /// Read from the file.
    FromFile(Network),
    /// No file yet: the shipped weights.
    Shipped(Network),
    /// The file was unreadable or invalid: the shipped weights, and why.
    Replaced(Network, String),
}

impl Loaded {
    /// The network, however obtained.
    pub fn network(&self) -> Network {
        match self {
            Self::FromFile(n) | Self::Shipped(n) | Self::Replaced(n, _) => *n,
        }
    }
}

/// Loads the weights file, or the shipped weights (`seed`: see
/// [`shipped`]).
pub fn load(path: &Path, seed: u64) -> Loaded {
    remove_stale_temporaries(path);
    match std::fs::read(path) {
        Ok(bytes) => {
            let parsed = std::str::from_utf8(&bytes)
                .map_err(|e| WeightsError::Parse(e.to_string()))
                .and_then(Network::from_json);
            match parsed {
                Ok(n) => Loaded::FromFile(n),
                Err(e) => Loaded::Replaced(shipped(seed), format!("{}: {e}", path.display())),
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Loaded::Shipped(shipped(seed)),
        Err(e) => Loaded::Replaced(shipped(seed), format!("{}: {e}", path.display())),
    }
}

/// Temporary files of saves that a crash cut short (`.NAME.tmp.PID`): never
/// the valid copy, which is `path` itself, so they go at start-up.
fn remove_stale_temporaries(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!(".{}.tmp.", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        if e.file_name().to_string_lossy().starts_with(&prefix) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Saves the weights atomically.
pub fn save(path: &Path, net: &Network) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // Unique per save: the logger thread saves as the weights change while
    // the main thread saves at shutdown.
    static SAVES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = SAVES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp.{}.{n}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(net.to_json().as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        // The rename itself must survive a power loss.
        std::fs::File::open(dir)?.sync_all()
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn save_load_round_trip_and_corrupt_files_are_replaced() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("sub/weights.json");
        match load(&p, 3) {
            Loaded::Shipped(m) => assert_eq!(m, shipped(3)),
            other => panic!("{other:?}"),
        }
        let n = Network::random(9);
        save(&p, &n).unwrap();
        match load(&p, 3) {
            Loaded::FromFile(m) => assert_eq!(m, n),
            other => panic!("{other:?}"),
        }
        std::fs::write(
            &p,
            b"{\"format\": \"felbrake-weights\", \"version\": 1, \"hid",
        )
        .unwrap();
        match load(&p, 3) {
            Loaded::Replaced(m, why) => {
                assert_eq!(m, shipped(3));
                assert!(why.contains("weights.json"), "{why}");
            }
            other => panic!("{other:?}"),
        }
        std::fs::write(&p, [0xFFu8, 0xFE, 0x00]).unwrap();
        assert!(matches!(load(&p, 3), Loaded::Replaced(..)));
        // Well-formed but absurd (weights of 1e308): replaced, and said why.
        let mut f = Network::random(9).to_file();
        f.w2[0] = 1e308;
        std::fs::write(&p, serde_json::to_string(&f).unwrap()).unwrap();
        match load(&p, 3) {
            Loaded::Replaced(m, why) => {
                assert_eq!(m, shipped(3));
                assert!(why.contains("beyond"), "{why}");
            }
            other => panic!("{other:?}"),
        }
        // No temporary files left behind.
        let left: Vec<_> = std::fs::read_dir(p.parent().unwrap()).unwrap().collect();
        assert_eq!(left.len(), 1);
    }

    #[test]
    fn the_shipped_weights_parse_and_are_not_the_fresh_ones() {
        let n = Network::from_json(SHIPPED_JSON).unwrap();
        assert_eq!(shipped(1), n);
        assert_ne!(n, Network::random(1));
    }
}
