//! The daemon's TOML configuration: every parameter of the controller, the
//! loop, the CAN interface, logging and paths, validated at start with
//! errors that name the bad key and value.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use controller::{ConfigError, ControllerConfig, NodeConfig};
use serde::{Deserialize, Serialize};

/// The real-time control loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Control period, ms (the paper's 100 ms; 1 ms at the least).
    pub period_ms: f64,
    /// SCHED_FIFO priority of the control thread, 1..99.
    pub priority: u8,
    /// Lock all memory, current and future (mlockall).
    pub lock_memory: bool,
    /// Run on, and only warn once, where SCHED_FIFO or mlockall are not
    /// permitted. Off: refuse to start without real time.
    pub allow_non_realtime: bool,
    /// Pin the control thread to this CPU.
    pub cpu: Option<usize>,
    /// Frames read per cycle at most, so that a flood cannot stall the loop.
    pub max_frames_per_cycle: usize,
    /// Hold the CPUs' wake-up latency at or below this, µs, through
    /// /dev/cpu_dma_latency while running (-1: leave the idle states alone).
    /// Deep idle states cost the loop's wake-up up to milliseconds.
    pub cpu_dma_latency_us: i32,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            period_ms: 100.0,
            priority: 80,
            lock_memory: true,
            allow_non_realtime: false,
            cpu: None,
            max_frames_per_cycle: 512,
            cpu_dma_latency_us: 0,
        }
    }
}

/// The CAN interfaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CanConfig {
    /// Interface name (`can0`, `vcan0`) of felbrake's own message set (the
    /// built-in profile's one bus).
    pub interface: String,
    /// A vehicle profile's buses: bus name = interface, for those not on
    /// the interface the profile names (`pt = "can0"`, `radar = "can1"`).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub interfaces: BTreeMap<String, String>,
    /// After a bus-off or with the interface down, try to reopen this often, ms.
    pub reopen_interval_ms: u64,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self {
            interface: "can0".into(),
            interfaces: BTreeMap::new(),
            reopen_interval_ms: 500,
        }
    }
}

/// The car felbrake runs on.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleConfig {
    /// The vehicle profile (`profile.toml`: which of the car's messages,
    /// from its DBC files beside it, give felbrake its inputs and take its
    /// command). None: felbrake's own message set (`felbrake.dbc`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile: Option<PathBuf>,
}

/// MCAP compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd.
    Zstd,
    /// LZ4.
    Lz4,
    /// None.
    None,
}

/// The MCAP log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Log on or off.
    pub enabled: bool,
    /// Directory for the MCAP files (one per run, and per size and time
    /// limit).
    pub dir: PathBuf,
    /// Start a new file past this size, MiB.
    pub max_file_mib: u64,
    /// Start a new file after this long, minutes. The writer keeps an
    /// index entry for every chunk of the open file until it finishes it
    /// (about 350 B, one to two chunks a second here): locked memory that
    /// only a new file gives back (0.6 MiB over the first ten minutes on
    /// vcan0, BENCHMARKS.md).
    pub max_file_minutes: u64,
    /// Chunk compression.
    pub compression: Compression,
    /// Finish a chunk at least this often, ms: what a kill -9 can lose.
    pub flush_interval_ms: u64,
    /// fsync the file this often, ms: what a power loss can lose.
    pub sync_interval_ms: u64,
    /// Frames and events the control thread can queue for the logger (about
    /// 8 s of them at the default); cycles and weights queue in a ring a
    /// sixteenth as long (13 s). Past that they are dropped and counted.
    pub queue_capacity: usize,
    /// Log the weights, and save them (logging on or off), when they moved
    /// this far (Euclidean) since last logged.
    pub weights_change: f64,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: PathBuf::from("/var/log/felbrake"),
            max_file_mib: 256,
            max_file_minutes: 5,
            compression: Compression::Zstd,
            flush_interval_ms: 1000,
            sync_interval_ms: 5000,
            queue_capacity: 2048,
            weights_change: 0.05,
        }
    }
}

/// Files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PathsConfig {
    /// The learned weights: loaded at start, saved atomically at shutdown.
    pub weights: PathBuf,
}

impl Default for PathsConfig {
    fn default() -> Self {
        Self {
            weights: PathBuf::from("/var/lib/felbrake/weights.json"),
        }
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The control law and supervisor.
    pub controller: ControllerConfig,
    /// Receive timeouts and counter tolerance.
    pub can_rx: NodeConfig,
    /// The control loop.
    #[serde(rename = "loop")]
    pub control_loop: LoopConfig,
    /// The car: its vehicle profile.
    pub vehicle: VehicleConfig,
    /// The CAN interfaces.
    pub can: CanConfig,
    /// The MCAP log.
    pub log: LogConfig,
    /// Files.
    pub paths: PathsConfig,
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigLoadError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or a key that does not exist, or a value of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What toml said (it names the key and the line).
        message: String,
    },
    /// Values out of range, each with its key.
    #[error("{path}: {}", .errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "))]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Every bad value.
        errors: Vec<ConfigError>,
    },
}

fn err(key: &str, value: impl ToString, reason: &'static str) -> ConfigError {
    ConfigError {
        range: None,
        key: key.to_string(),
        value: value.to_string(),
        reason,
    }
}

/// Whether `s` can be a Linux network interface's name.
pub fn is_interface_name(s: &str) -> bool {
    !s.is_empty() && s.len() <= 15 && !s.contains(['/', ' ', '\0'])
}

impl Config {
    /// Parses and validates a configuration's text; `path` is for messages.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigLoadError> {
        let mut cfg: Self = toml::from_str(text).map_err(|e| ConfigLoadError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        // A profile named relative to the configuration file lives beside it.
        if let (Some(p), Some(dir)) = (cfg.vehicle.profile.as_mut(), path.parent())
            && p.is_relative()
            && !p.as_os_str().is_empty()
        {
            *p = dir.join(&*p);
        }
        cfg.validate().map_err(|errors| ConfigLoadError::Invalid {
            path: path.to_path_buf(),
            errors,
        })?;
        Ok(cfg)
    }

    /// Reads, parses and validates a configuration file.
    pub fn load(path: &Path) -> Result<Self, ConfigLoadError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigLoadError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// Checks every value; all errors at once.
    pub fn validate(&self) -> Result<(), Vec<ConfigError>> {
        let mut errors = self
            .controller
            .validate("controller.")
            .err()
            .unwrap_or_default();
        if !self.controller.gap_feedback {
            // The paper's controller runs open loop below the wheels'
            // cut-off and never looks at the radar after planning: the lab
            // reproduces it in simulation, the daemon never drives a car
            // with it.
            errors.push(err(
                "controller.gap_feedback",
                false,
                "must be true: the paper's open-loop controller is for `felbrake-lab experiment` only",
            ));
        }
        let l = &self.control_loop;
        if !(l.period_ms.is_finite() && (1.0..=1000.0).contains(&l.period_ms)) {
            errors.push(err(
                "loop.period_ms",
                l.period_ms,
                "must be within 1..1000 ms",
            ));
        }
        if !(1..=99).contains(&l.priority) {
            errors.push(err(
                "loop.priority",
                l.priority,
                "must be a SCHED_FIFO priority, 1..99",
            ));
        }
        if l.cpu_dma_latency_us < -1 {
            errors.push(err(
                "loop.cpu_dma_latency_us",
                l.cpu_dma_latency_us,
                "must be -1 (leave alone) or 0 and above",
            ));
        }
        if !(1..=65_536).contains(&l.max_frames_per_cycle) {
            errors.push(err(
                "loop.max_frames_per_cycle",
                l.max_frames_per_cycle,
                "must be within 1..65536",
            ));
        }
        let n = &self.can_rx;
        for (key, v) in [
            ("can_rx.timeout_wheel_speeds_ms", n.timeout_wheel_speeds_ms),
            (
                "can_rx.timeout_brake_pressure_ms",
                n.timeout_brake_pressure_ms,
            ),
            ("can_rx.timeout_lead_object_ms", n.timeout_lead_object_ms),
            ("can_rx.timeout_driver_input_ms", n.timeout_driver_input_ms),
        ] {
            if !(1..=60_000).contains(&v) {
                errors.push(err(key, v, "must be within 1..60000 ms"));
            }
        }
        if !(1..=14).contains(&n.max_delta_counter) {
            errors.push(err(
                "can_rx.max_delta_counter",
                n.max_delta_counter,
                "must be within 1..14",
            ));
        }
        let ifaces = std::iter::once(("can.interface".to_string(), &self.can.interface)).chain(
            self.can
                .interfaces
                .iter()
                .map(|(bus, i)| (format!("can.interfaces.{bus}"), i)),
        );
        for (key, iface) in ifaces {
            if !is_interface_name(iface) {
                errors.push(err(
                    &key,
                    iface,
                    "must be a network interface name (1..15 characters)",
                ));
            }
        }
        if self
            .vehicle
            .profile
            .as_ref()
            .is_some_and(|p| p.as_os_str().is_empty())
        {
            errors.push(err(
                "vehicle.profile",
                "\"\"",
                "must name a profile.toml (or leave it out for felbrake's own messages)",
            ));
        }
        if !(10..=600_000).contains(&self.can.reopen_interval_ms) {
            errors.push(err(
                "can.reopen_interval_ms",
                self.can.reopen_interval_ms,
                "must be within 10..600000",
            ));
        }
        let g = &self.log;
        // A part of more than 1 TiB is no part at all (2^63 - 1 was taken).
        if !(1..=1_048_576).contains(&g.max_file_mib) {
            errors.push(err(
                "log.max_file_mib",
                g.max_file_mib,
                "must be within 1..1048576 (1 MiB to 1 TiB)",
            ));
        }
        if !(1..=1440).contains(&g.max_file_minutes) {
            errors.push(err(
                "log.max_file_minutes",
                g.max_file_minutes,
                "must be within 1..1440 (a minute to a day)",
            ));
        }
        if !(10..=600_000).contains(&g.flush_interval_ms) {
            errors.push(err(
                "log.flush_interval_ms",
                g.flush_interval_ms,
                "must be within 10..600000",
            ));
        }
        if !(10..=3_600_000).contains(&g.sync_interval_ms) {
            errors.push(err(
                "log.sync_interval_ms",
                g.sync_interval_ms,
                "must be within 10..3600000",
            ));
        }
        if !(16..=1 << 20).contains(&g.queue_capacity) {
            errors.push(err(
                "log.queue_capacity",
                g.queue_capacity,
                "must be within 16..1048576",
            ));
        }
        if !(g.weights_change.is_finite() && g.weights_change >= 0.0) {
            errors.push(err(
                "log.weights_change",
                g.weights_change,
                "must be a finite number, 0 or above",
            ));
        }
        if g.enabled && g.dir.as_os_str().is_empty() {
            errors.push(err("log.dir", "\"\"", "must name a directory"));
        }
        if self.paths.weights.as_os_str().is_empty() {
            errors.push(err("paths.weights", "\"\"", "must name a file"));
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors)
        }
    }

    /// The control period, ns.
    pub fn period_ns(&self) -> u64 {
        (self.control_loop.period_ms * 1e6).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../systemd/felbrake.toml");

    #[test]
    fn the_shipped_example_is_valid_and_complete() {
        let cfg = Config::from_toml(EXAMPLE, Path::new("felbrake.toml")).unwrap();
        // Every key the example sets is the default or a deliberate choice;
        // the round trip through serde keeps them all.
        let again: Config = toml::from_str(&toml::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(cfg, again);
        assert!((cfg.control_loop.period_ms - 100.0).abs() < 1e-12);
        assert_eq!(cfg.control_loop.priority, 80);
        // It documents the defaults exactly, to the last bit: a log of the
        // defaults replays with the documented file (1.96 against 0.2 G's
        // 1.9600000000000002 diverged at cycle 2).
        assert_eq!(
            toml::to_string(&cfg).unwrap(),
            toml::to_string(&Config::default()).unwrap()
        );
    }

    #[test]
    fn a_log_part_has_a_finite_size_and_lengths_a_finite_range() {
        for (text, key) in [
            (
                "[log]\nmax_file_mib = 9223372036854775807\n",
                "log.max_file_mib",
            ),
            ("[log]\nmax_file_minutes = 0\n", "log.max_file_minutes"),
            ("[log]\nmax_file_minutes = 1441\n", "log.max_file_minutes"),
            (
                "[controller]\nplan_range_m = 1e308\n",
                "controller.plan_range_m",
            ),
        ] {
            let e = Config::from_toml(text, Path::new("t.toml")).unwrap_err();
            assert!(e.to_string().contains(key), "{e}");
        }
    }

    #[test]
    fn errors_name_key_and_value() {
        let e = Config::from_toml(
            "[loop]\nperiod_ms = 0.5\npriority = 120\n",
            Path::new("x.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("loop.period_ms = 0.5: must be within 1..1000 ms"),
            "{e}"
        );
        assert!(e.contains("loop.priority = 120"), "{e}");
        let e = Config::from_toml("[controller]\nkp = 1\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `kp`"), "{e}");
        let e = Config::from_toml("[can]\ninterface = \"a/b\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("can.interface"), "{e}");
        let e = Config::from_toml("[controller]\ni_max_a = \"big\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("i_max_a"), "{e}");
        // Keys that would make the law unsafe on a car.
        for (toml, key) in [
            (
                "[controller]\ngap_feedback = false\n",
                "controller.gap_feedback",
            ),
            (
                "[controller]\nstop_confirm_s = 0.0\n",
                "controller.stop_confirm_s = 0: must be within 0.2 to 5",
            ),
            (
                "[controller]\nslew_a_per_s = 1e-9\n",
                "controller.slew_a_per_s",
            ),
        ] {
            let e = Config::from_toml(toml, Path::new("x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{toml}: {e}");
        }
    }
}
