//! `felbrake run` and `felbrake check-config`: the daemon's command line,
//! signals and diagnostics set-up around [`felbrake::run::run`].

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};
use felbrake::config::Config;
use felbrake::run::{BusChoice, RunOptions, RunReport, run};

/// Arguments of `felbrake run`.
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
    /// Instead of SocketCAN, run against this scenario's virtual vehicle on
    /// the in-process bus (a builtin name such as step2, or a TOML file),
    /// on simulated time as fast as the CPU allows unless --realtime. The
    /// controller settings come from the configuration file, not the
    /// scenario (unless --controller-from).
    #[arg(long, value_name = "SCENARIO")]
    pub sim: Option<String>,
    /// With --sim: run on the real monotonic clock, one cycle per period.
    #[arg(long, requires = "sim")]
    pub realtime: bool,
    /// Take the controller settings ([controller]) from this scenario
    /// instead of the configuration file: on a bench, to drive vplant's car
    /// with exactly the control law of the lockstep run of the same
    /// scenario. Receive timeouts ([can_rx]) stay the configuration's.
    #[arg(long, value_name = "SCENARIO")]
    pub controller_from: Option<String>,
    /// Stop after this many cycles (with --sim the default is the
    /// scenario's length).
    #[arg(long)]
    pub max_cycles: Option<u64>,
    /// Name the MCAP files PREFIX-001.mcap, PREFIX-002.mcap, ... instead of
    /// felbrake-<UTC time>-001.mcap, ...
    #[arg(long, value_name = "PREFIX")]
    pub log_prefix: Option<String>,
    /// Also write the run's report (loop timing, counters, log) as JSON here.
    #[arg(long, value_name = "FILE")]
    pub report_json: Option<PathBuf>,
}

fn load(path: &Path) -> Result<(Config, String)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg = Config::from_toml(&text, path)?;
    Ok((cfg, text))
}

/// What the configuration asks of this machine, checked before any work:
/// the CPU to pin the loop to exists and may be used, the log directory is
/// not a file, the weights file is not a directory.
fn check_host(cfg: &Config) -> Result<()> {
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

/// `felbrake check-config FILE`: parse and validate, print the effective
/// configuration.
pub fn check_config(path: &Path, quiet: bool) -> Result<()> {
    let (cfg, _) = load(path)?;
    check_host(&cfg)?;
    if !quiet {
        print!(
            "{}",
            toml::to_string(&cfg).context("printing the configuration")?
        );
    }
    eprintln!("{}: ok", path.display());
    Ok(())
}

/// `felbrake run`.
pub fn run_daemon(a: &RunArgs) -> Result<()> {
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
    if let Some(name) = &a.controller_from {
        let sc = crate::cli::load_scenario(name)?;
        cfg.controller = sc.controller;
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
    let mut max_cycles = a.max_cycles;
    let bus = match &a.sim {
        None => BusChoice::Socket,
        Some(name) => {
            let sc = crate::cli::load_scenario(name)?;
            if max_cycles.is_none() {
                max_cycles = Some((sc.end.max_s * 1e9 / cfg.period_ns() as f64).ceil() as u64);
            }
            BusChoice::Sim {
                scenario: Box::new(sc),
                realtime: a.realtime,
            }
        }
    };
    if max_cycles == Some(0) {
        bail!("--max-cycles must be at least 1");
    }

    // SIGTERM (systemd stop) and SIGINT end the loop after its cycle.
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handlers")?;
    }
    let where_ = match &bus {
        BusChoice::Socket => format!("CAN interface {}", cfg.can.interface),
        BusChoice::Sim { scenario, realtime } => format!(
            "the in-process bus with scenario {} ({})",
            scenario.name,
            if *realtime {
                "real time"
            } else {
                "simulated time"
            }
        ),
    };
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
    };
    let report = run(&cfg, &text, bus, &opts, stop)?;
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
        "  weights: {}; {}",
        r.weights_source,
        if r.weights_saved {
            "saved"
        } else {
            "NOT saved"
        }
    );
}
