//! The learned weights on disk: loaded at start (a missing file means the
//! weights felbrake ships, a corrupt one is reported and replaced by them,
//! never a crash), saved atomically (temporary file, fsync, rename, fsync of
//! the directory), so that the file is always the old or the new one.
//!
//! While the loop runs, [`Saver`] keeps the file: the loop offers a
//! snapshot when the weights have moved (`log.weights_change`) through a
//! wait-free ring it never blocks on, and the saver's own thread saves the
//! newest; with logging on or off.
//!
//! The shipped weights (`daemon/weights/shipped.json`, compiled in) are
//! felbrake's controller after the paper's step 1, made by `felbrake
//! experiment weights --out daemon/weights/shipped.json`; a test
//! regenerates them and compares.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use controller::network::N_PARAMS;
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

/// The loop's side of the [`Saver`]: offering never blocks nor allocates.
#[derive(Debug)]
pub struct SaverHandle {
    tx: rtrb::Producer<[f64; N_PARAMS]>,
    dropped: u64,
}

impl SaverHandle {
    /// Offers a snapshot to be saved; when the saver is behind (the ring
    /// full) it is dropped and counted: a newer one follows.
    pub fn offer(&mut self, params: [f64; N_PARAMS]) {
        if self.tx.push(params).is_err() {
            self.dropped += 1;
        }
    }

    /// Snapshots dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// What the saver did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SaverReport {
    /// Snapshots saved.
    pub saved: u64,
    /// Saves that failed (each reported as it happened).
    pub failed: u64,
}

/// The weights' keeper while the loop runs: its own thread, saving the
/// newest snapshot the loop offered, every [`SAVER_POLL`] at most.
#[derive(Debug)]
pub struct Saver {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<SaverReport>,
}

/// How often the saver looks for a snapshot.
pub const SAVER_POLL: Duration = Duration::from_millis(200);

impl Saver {
    /// Starts the saver for `path`; the loop gets the handle.
    pub fn spawn(path: PathBuf) -> std::io::Result<(Self, SaverHandle)> {
        let (tx, mut rx) = rtrb::RingBuffer::<[f64; N_PARAMS]>::new(4);
        let stop = Arc::new(AtomicBool::new(false));
        let st = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("felbrake-weights".into())
            // Locked under mlockall, as the logger's: the default 2 MiB
            // would all be resident for a thread that writes a small file.
            .stack_size(256 * 1024)
            .spawn(move || {
                let mut r = SaverReport::default();
                loop {
                    let ending = st.load(Ordering::Acquire);
                    let mut newest = None;
                    while let Ok(p) = rx.pop() {
                        newest = Some(p);
                    }
                    if let Some(p) = newest {
                        match save(&path, &Network::from_params(&p)) {
                            Ok(()) => r.saved += 1,
                            Err(e) => {
                                r.failed += 1;
                                tracing::error!(file = %path.display(), error = %e, "saving the weights failed");
                            }
                        }
                    }
                    if ending {
                        return r;
                    }
                    std::thread::park_timeout(SAVER_POLL);
                }
            })?;
        Ok((Self { stop, handle }, SaverHandle { tx, dropped: 0 }))
    }

    /// Saves what is still waiting and stops; after this nothing of the
    /// saver's lands on the file, so a final save is the last word.
    pub fn finish(self) -> SaverReport {
        self.stop.store(true, Ordering::Release);
        self.handle.thread().unpark();
        self.handle.join().unwrap_or_default()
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
mod saver_tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_saver_saves_the_newest_snapshot_and_nothing_after_finish() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("w.json");
        let (saver, mut h) = Saver::spawn(p.clone()).unwrap();
        let mut a = Network::random(1).params();
        h.offer(a);
        a[0] += 1.0;
        h.offer(a);
        let r = saver.finish();
        assert!(r.saved >= 1 && r.failed == 0, "{r:?}");
        let on_disk = Network::from_json(&std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(on_disk.params(), a, "the newest");
        // A full ring drops and counts, never blocks.
        let (saver, mut h) = Saver::spawn(d.path().join("v.json")).unwrap();
        for _ in 0..1000 {
            h.offer(a);
        }
        let _ = saver.finish();
        assert!(h.dropped() > 0);
    }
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
