//! `felbrake run`'s arguments and what happens around the loop: the
//! configuration with the command line's overrides, checked with the
//! machine before work; the signals; the report at exit. Shared by
//! `felbrake` (SocketCAN) and `felbrake-lab run --sim` (the in-process
//! car), which includes this file.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};
use felbrake::bus::InProcessBus;
use felbrake::config::Config;
use felbrake::run::{BusChoice, RunOptions, RunReport, run};

/// Arguments of `felbrake run` (and of `felbrake-lab run`, which adds
/// the in-process car).
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The configuration file (see systemd/felbrake.toml for every key).
    #[arg(long, short, default_value = "/etc/felbrake/felbrake.toml")]
    pub config: PathBuf,
    /// Use this CAN interface instead of the configured one.
    #[arg(long)]
    pub interface: Option<String>,
    /// Write the MCAP files here instead of the configured directory.
    #[arg(long)]
    pub log_dir: Option<PathBuf>,
    /// Keep the weights in this file instead of the configured one.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Run without SCHED_FIFO and locked memory where they are not permitted,
    /// with one warning (as `loop.allow_non_realtime = true`).
    #[arg(long)]
    pub allow_non_realtime: bool,
    /// Take the controller settings ([controller]) from this scenario file
    /// (vplant/scenarios/NAME.toml, or your own) instead of the
    /// configuration file: on a bench, to drive vplant's car with exactly
    /// the control law of the lockstep run of the same scenario. Receive
    /// timeouts ([can_rx]) stay the configuration's.
    #[arg(long, value_name = "SCENARIO.toml")]
    pub controller_from: Option<PathBuf>,
    /// Stop after this many cycles (with `felbrake-lab run --sim` the
    /// default is the scenario's length).
    #[arg(long)]
    pub max_cycles: Option<u64>,
    /// Name the MCAP files PREFIX-001.mcap, PREFIX-002.mcap, ... instead of
    /// felbrake-<UTC time>-001.mcap, ...
    #[arg(long, value_name = "PREFIX")]
    pub log_prefix: Option<String>,
    /// Also write the run's report (loop timing, counters, log) as JSON here.
    #[arg(long, value_name = "FILE")]
    pub report_json: Option<PathBuf>,
    /// Run the brake identification program instead of the control law:
    /// 74 s of solenoid currents (steps, ramps, a staircase) with the car
    /// standing, only while armed, released at once on the pedal, the
    /// accelerator or the car moving, resumed where it stopped; then exit.
    /// Fit the log with `felbrake-lab identify LOG.mcap --out DIR`.
    #[arg(long)]
    pub identify: bool,
}

pub fn load(path: &Path) -> Result<(Config, String)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg = Config::from_toml(&text, path)?;
    Ok((cfg, text))
}

/// What the configuration asks of this machine, checked before any work:
/// the CPU to pin the loop to exists and may be used, the log directory is
/// not a file, the weights file is not a directory.
pub fn check_host(cfg: &Config) -> Result<()> {
    let mut errors = Vec::new();
    if let Some(cpu) = cfg.control_loop.cpu
        && felbrake::rt::cpu_allowed(cpu) == Some(false)
    {
        let n = std::thread::available_parallelism().map_or(0, usize::from);
        errors.push(format!(
            "loop.cpu = {cpu}: this process may not run there (it may use {n} CPUs; CPUs count from 0)"
        ));
    }
    if cfg.log.enabled && cfg.log.dir.exists() && !cfg.log.dir.is_dir() {
        errors.push(format!(
            "log.dir = {}: is not a directory",
            cfg.log.dir.display()
        ));
    }
    if cfg.paths.weights.is_dir() {
        errors.push(format!(
            "paths.weights = {}: is a directory, must name a file",
            cfg.paths.weights.display()
        ));
    }
    if errors.is_empty() {
        Ok(())
    } else {
        Err(anyhow::anyhow!("{}", errors.join("; ")))
    }
}

/// The controller settings of a scenario file (its `[controller]` table,
/// checked as the configuration's are), without the rest of the scenario:
/// the program for the car has no virtual vehicle to read it into.
pub fn controller_from(path: &Path) -> Result<controller::ControllerConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("scenario {}", path.display()))?;
    let c: controller::ControllerConfig = match table.get("controller") {
        Some(v) => v
            .clone()
            .try_into()
            .with_context(|| format!("scenario {}: [controller]", path.display()))?,
        None => controller::ControllerConfig::default(),
    };
    c.validate("controller.").map_err(|e| {
        anyhow::anyhow!(
            "scenario {}: {}",
            path.display(),
            e.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join("; ")
        )
    })?;
    Ok(c)
}

/// The run's configuration: the file, the command line's overrides, valid,
/// and what it asks of this machine checked.
pub fn configure(a: &RunArgs) -> Result<(Config, String)> {
    let (mut cfg, text) = load(&a.config)?;
    if let Some(i) = &a.interface {
        cfg.can.interface.clone_from(i);
    }
    if let Some(d) = &a.log_dir {
        cfg.log.dir.clone_from(d);
    }
    if let Some(w) = &a.weights {
        cfg.paths.weights.clone_from(w);
    }
    if a.allow_non_realtime {
        cfg.control_loop.allow_non_realtime = true;
    }
    if let Some(p) = &a.controller_from {
        cfg.controller = controller_from(p)?;
    }
    cfg.validate().map_err(|e| {
        anyhow::anyhow!(
            "{}",
            e.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join("; ")
        )
    })?;
    check_host(&cfg)?;
    Ok((cfg, text))
}

/// Runs the loop on `bus` until a signal or `max_cycles`, then prints the
/// report (and writes it as JSON if asked). `where_` names the bus for
/// the start-up line.
pub fn run_on<B: InProcessBus + Send + 'static>(
    a: &RunArgs,
    cfg: &Config,
    text: &str,
    bus: BusChoice<B>,
    where_: &str,
    max_cycles: Option<u64>,
) -> Result<()> {
    if max_cycles == Some(0) {
        bail!("--max-cycles must be at least 1");
    }
    // SIGTERM (systemd stop) and SIGINT end the loop after its cycle.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handlers")?;
    }
    tracing::info!(
        "felbrake {} on {where_}, period {} ms, log {}",
        env!("CARGO_PKG_VERSION"),
        cfg.control_loop.period_ms,
        if cfg.log.enabled {
            cfg.log.dir.display().to_string()
        } else {
            "off".into()
        }
    );
    let opts = RunOptions {
        max_cycles,
        log_prefix: a.log_prefix.clone(),
        identify: a.identify,
    };
    let report = run(cfg, text, bus, &opts, stop)?;
    print_report(&report);
    if let Some(p) = &a.report_json {
        let json = serde_json::to_string_pretty(&report).context("report as JSON")?;
        std::fs::write(p, json).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn print_report(r: &RunReport) {
    let c = &r.control;
    eprintln!(
        "felbrake: {} cycles, final state {:?}{}",
        c.cycles,
        c.final_state,
        if c.stopped_by_signal {
            ", stopped by signal"
        } else {
            ""
        }
    );
    eprintln!(
        "  real time: SCHED_FIFO {}, memory locked {}; peak RSS {:.1} MiB",
        if r.fifo { "yes" } else { "NO" },
        if r.memory_locked { "yes" } else { "NO" },
        r.peak_rss_kib as f64 / 1024.0
    );
    eprintln!("  wake-up latency: {}", c.wake_latency);
    eprintln!("  compute time:    {}", c.compute);
    eprintln!("  period:          {}", c.period);
    eprintln!(
        "  overruns {} (deadlines skipped {}), send failures {} (retries of a full queue {}), CAN error frames {}",
        c.overruns, c.missed_deadlines, c.send_failures, c.send_retries, c.error_frames
    );
    for (name, s) in [
        ("WHEEL_SPEEDS", &c.rx.wheel_speeds),
        ("LEAD_OBJECT", &c.rx.lead_object),
        ("BRAKE_PRESSURE", &c.rx.brake_pressure),
        ("DRIVER_INPUT", &c.rx.driver_input),
    ] {
        eprintln!(
            "  rx {name:<15} ok {} lost {} | rejected: length {} checksum {} counter repeated {} jumped {} range {}",
            s.ok,
            s.lost,
            s.wrong_length,
            s.bad_checksum,
            s.counter_repeated,
            s.counter_jumped,
            s.out_of_range
        );
    }
    match &r.log {
        Some(l) => eprintln!(
            "  log: {} messages, {} bytes, {} dropped by the loop, {} lost to write errors, files: {}",
            l.messages,
            l.bytes,
            c.log_dropped,
            l.lost,
            l.files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        None => eprintln!("  log: off"),
    }
    eprintln!(
        "  weights: {}; {}{}",
        r.weights_source,
        if r.weights_saved {
            "saved"
        } else {
            "NOT saved"
        },
        match c.weights_dropped {
            0 => String::new(),
            n => format!(" ({n} snapshots the saver had no room for, a newer one saved)"),
        }
    );
}
