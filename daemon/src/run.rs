//! `felbrake run`: configuration, weights, logger, real-time set-up, the
//! control thread, systemd notification and watchdog, and an orderly
//! shutdown (finish the cycle, command a safe state, finish the MCAP file,
//! save the weights).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use can_defs::CtrlState;
use controller::{ControlNode, Controller};

use crate::bus::{CanBus, InProcessBus, MultiBus, NoBus, SocketBus};
use crate::clock::{Clock, MonotonicClock, SimClock};
use crate::config::Config;
use crate::control::{LoopOptions, LoopReport, LoopShared, run_loop};
use crate::logger::{Logger, LoggerOptions, LoggerReport, TextLog, level};
use crate::queue::LogSink;
use crate::record::{Record, WeightsReason};
use crate::rt;
use crate::vehicle::{self, Car, VehicleError};
use crate::weights::{self, Loaded, Saver, SaverHandle};

/// The bus to run on.
#[derive(Debug)]
pub enum BusChoice<B = NoBus> {
    /// The configured SocketCAN interfaces (one per bus of the vehicle
    /// profile).
    Socket,
    /// A bus the caller brings, in this process (the lab's virtual car).
    InProcess(InProcess<B>),
}

/// A bus in this process: `realtime` runs the loop on the monotonic clock,
/// otherwise on simulated time as fast as the CPU allows.
#[derive(Debug)]
pub struct InProcess<B> {
    /// The bus.
    pub bus: B,
    /// Real time or simulated time.
    pub realtime: bool,
}

impl<B: InProcessBus> BusChoice<B> {
    /// `bus`, in this process, on real or simulated time.
    pub fn in_process(bus: B, realtime: bool) -> Self {
        Self::InProcess(InProcess { bus, realtime })
    }
}

/// Options that are not in the configuration file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this many cycles.
    pub max_cycles: Option<u64>,
    /// Prefix of the MCAP file names (default: felbrake-<UTC time>).
    pub log_prefix: Option<String>,
    /// Run the identification program (`controller::excite`) instead of
    /// the control law, until it ends.
    pub identify: bool,
}

/// Why the daemon could not run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Real time refused and not allowed to go without.
    #[error(transparent)]
    Realtime(#[from] rt::RtError),
    /// The CAN interface could not be opened.
    #[error(
        "opening CAN interface {iface}: {source} (does it exist and is it up? `ip link show {iface}`)"
    )]
    Can {
        /// The interface.
        iface: String,
        /// Why.
        source: std::io::Error,
    },
    /// The vehicle profile is wrong, or does not fit the configuration.
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
    /// The log could not be started.
    #[error("starting the MCAP log in {dir}: {source}")]
    Log {
        /// The directory.
        dir: String,
        /// Why.
        source: std::io::Error,
    },
    /// The control thread could not be started or died.
    #[error("control thread: {0}")]
    Thread(String),
}

/// What a run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunReport {
    /// The control loop.
    pub control: LoopReport,
    /// The logger (None when logging is off).
    pub log: Option<LoggerReport>,
    /// The control thread ran under SCHED_FIFO.
    pub fifo: bool,
    /// Memory was locked.
    pub memory_locked: bool,
    /// Where the weights came from.
    pub weights_source: String,
    /// The weights were saved at the end.
    pub weights_saved: bool,
    /// Peak resident memory of the process, KiB (getrusage ru_maxrss).
    pub peak_rss_kib: u64,
}

/// Peak resident memory of this process so far, KiB.
pub fn peak_rss_kib() -> u64 {
    use nix::sys::resource::{UsageWho, getrusage};
    getrusage(UsageWho::RUSAGE_SELF).map_or(0, |u| u.max_rss().max(0) as u64)
}

fn utc_stamp(wall_ns: u64) -> String {
    // Days since the epoch to a civil date (H. Hinnant's algorithm).
    let secs = wall_ns / 1_000_000_000;
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Runs the daemon until `stop` is set (or `max_cycles`): the weights, the
/// log, the process's real-time set-up, the loop in its thread, and what is
/// left to do at the end, each a step below.
pub fn run<B: InProcessBus + Send + 'static>(
    cfg: &Config,
    config_text: &str,
    bus: BusChoice<B>,
    opts: &RunOptions,
    stop: Arc<AtomicBool>,
) -> Result<RunReport, RunError> {
    let car = vehicle::load(cfg)?;
    let (loaded, weights_source) = load_weights(cfg);
    let node = ControlNode::on(
        Controller::with_network(cfg.controller, loaded.network()),
        cfg.can_rx,
        Arc::clone(&car.vehicle),
    );
    let node = if opts.identify {
        node.identifying()
    } else {
        node
    };
    // The log, before anything that could need reporting.
    let (sink, logger, text) = start_log(cfg, config_text, &car, &bus, opts, &weights_source)?;
    let say = |lvl: u8, msg: &str| {
        if let Some(t) = &text {
            t.line(lvl, MonotonicClock.wall_ns(), msg);
        }
    };
    if let Loaded::Replaced(_, why) = &loaded {
        say(
            level::ERROR,
            &format!("weights file unusable, replaced by a fresh initialisation: {why}"),
        );
    }
    let memory_locked = match lock_memory(cfg, &say) {
        Ok(locked) => locked,
        Err(e) => {
            finish_logger(logger);
            return Err(e);
        }
    };
    let _dma = (!bus.simulated_time())
        .then(|| hold_dma_latency(cfg, &say))
        .flatten();
    let simulated = matches!(bus, BusChoice::InProcess(_));
    let (saver, weights) = match Saver::spawn(cfg.paths.weights.clone()) {
        Ok((s, h)) => (Some(s), Some(h)),
        Err(e) => {
            let msg =
                format!("cannot start the weights' saver ({e}): they are saved at the end only");
            tracing::error!("{msg}");
            say(level::ERROR, &msg);
            (None, None)
        }
    };
    let parts = LoopParts {
        node,
        sink,
        weights,
    };
    let (control, node, fifo) = match run_control(cfg, &car, opts, bus, parts, &stop, text.as_ref())
    {
        Ok(r) => r,
        Err(e) => {
            say(level::ERROR, &e.to_string());
            finish_logger(logger);
            let _ = saver.map(Saver::finish);
            return Err(e);
        }
    };
    // A warning for a real brake unit; the simulated one is gone with us.
    if let Some(note) = shutdown_note(control.final_state) {
        if simulated {
            tracing::info!("{note}");
            say(level::INFO, &note);
        } else {
            tracing::warn!("{note}");
            say(level::WARNING, &note);
        }
    }
    say(
        level::INFO,
        &format!(
            "stopped after {} cycles; wake-up latency {}; overruns {}",
            control.cycles, control.wake_latency, control.overruns
        ),
    );
    drop(text);
    let log = logger.map(Logger::finish);
    // The saver first: an older snapshot of its must not land after the
    // final one.
    let _ = saver.map(Saver::finish);
    let weights_saved = match weights::save(&cfg.paths.weights, node.controller().network()) {
        Ok(()) => true,
        Err(e) => {
            tracing::error!("saving the weights to {}: {e}", cfg.paths.weights.display());
            false
        }
    };
    Ok(RunReport {
        control,
        log,
        fifo,
        memory_locked,
        weights_source,
        weights_saved,
        peak_rss_kib: peak_rss_kib(),
    })
}

impl<B> BusChoice<B> {
    /// The loop runs on simulated time (an in-process bus, not real time).
    fn simulated_time(&self) -> bool {
        matches!(
            self,
            BusChoice::InProcess(InProcess {
                realtime: false,
                ..
            })
        )
    }
}

/// The starting weights, and where they came from (for the log and the
/// report).
fn load_weights(cfg: &Config) -> (Loaded, String) {
    let loaded = weights::load(&cfg.paths.weights, cfg.controller.network.seed);
    let source = match &loaded {
        Loaded::FromFile(_) => format!("loaded from {}", cfg.paths.weights.display()),
        Loaded::Shipped(_) => format!(
            "the shipped weights (no {} yet; learning is saved there)",
            cfg.paths.weights.display()
        ),
        Loaded::Replaced(_, why) => {
            tracing::error!("weights file unusable, replaced by the shipped weights: {why}");
            format!("the shipped weights: the file was unusable: {why}")
        }
    };
    tracing::info!("weights: {source}");
    (loaded, source)
}

/// The logger thread with the run's metadata, and the sink the loop pushes
/// to (lossless on simulated time, where nothing waits for the loop); or
/// no log.
fn start_log<B: InProcessBus>(
    cfg: &Config,
    config_text: &str,
    car: &Car,
    bus: &BusChoice<B>,
    opts: &RunOptions,
    weights_source: &str,
) -> Result<(LogSink, Option<Logger>, Option<TextLog>), RunError> {
    if !cfg.log.enabled {
        return Ok((LogSink::off(), None, None));
    }
    let sim_time = bus.simulated_time();
    let (wall_ns, mono_ns) = if sim_time {
        let c = SimClock::new();
        (c.wall_ns(), c.now_ns())
    } else {
        (MonotonicClock.wall_ns(), MonotonicClock.now_ns())
    };
    let (sink, rx) = crate::queue::channel(cfg.log.queue_capacity, sim_time);
    let mut meta = BTreeMap::new();
    meta.insert("toml".to_string(), config_text.to_string());
    meta.insert(
        "effective".to_string(),
        serde_json::to_string(cfg).unwrap_or_default(),
    );
    meta.insert(
        "felbrake_version".to_string(),
        env!("CARGO_PKG_VERSION").to_string(),
    );
    meta.insert("weights_source".to_string(), weights_source.to_string());
    meta.insert("period_ns".to_string(), cfg.period_ns().to_string());
    if opts.identify {
        meta.insert(
            crate::replay::MODE_KEY.to_string(),
            crate::replay::MODE_IDENTIFY.to_string(),
        );
    }
    let bus_name = match bus {
        BusChoice::Socket if car.interfaces.len() == 1 => {
            format!("socketcan:{}", car.interfaces[0])
        }
        BusChoice::Socket => format!("socketcan:{}", car.describe()),
        BusChoice::InProcess(p) => {
            meta.extend(p.bus.log_metadata());
            format!(
                "{}{}",
                p.bus.log_name(),
                if p.realtime { ":realtime" } else { "" }
            )
        }
    };
    meta.insert("bus".to_string(), bus_name);
    let prefix = opts
        .log_prefix
        .clone()
        .unwrap_or_else(|| format!("felbrake-{}", utc_stamp(wall_ns)));
    let lo = LoggerOptions {
        dir: cfg.log.dir.clone(),
        prefix,
        max_file_bytes: cfg.log.max_file_mib.saturating_mul(1 << 20),
        max_file_age: Duration::from_secs(cfg.log.max_file_minutes.saturating_mul(60)),
        compression: cfg.log.compression,
        flush_interval: Duration::from_millis(cfg.log.flush_interval_ms),
        sync_interval: Duration::from_millis(cfg.log.sync_interval_ms),
        metadata: std::iter::once(("felbrake.config".to_string(), meta))
            .chain(vehicle::metadata(car).map(|m| (vehicle::METADATA.to_string(), m)))
            .collect(),
        wall_minus_mono_ns: i128::from(wall_ns) - i128::from(mono_ns),
        single_file: false,
    };
    let (logger, text) = Logger::spawn(lo, rx).map_err(|source| RunError::Log {
        dir: cfg.log.dir.display().to_string(),
        source,
    })?;
    Ok((sink, Some(logger), Some(text)))
}

/// Memory locked for the whole process, as configured: whether it is.
fn lock_memory(cfg: &Config, say: &dyn Fn(u8, &str)) -> Result<bool, RunError> {
    if !cfg.control_loop.lock_memory {
        return Ok(false);
    }
    match rt::lock_memory() {
        Ok(()) => Ok(true),
        Err(e) if cfg.control_loop.allow_non_realtime => {
            tracing::warn!("{e}; running on without locked memory (loop.allow_non_realtime)");
            say(
                level::WARNING,
                &format!("running without locked memory: {e}"),
            );
            Ok(false)
        }
        Err(e) => Err(e.into()),
    }
}

/// Shallow CPU idle states while the loop runs (real time only): the
/// handle that holds them, if it could be had.
fn hold_dma_latency(cfg: &Config, say: &dyn Fn(u8, &str)) -> Option<rt::DmaLatency> {
    let us = cfg.control_loop.cpu_dma_latency_us;
    if us < 0 {
        return None;
    }
    match rt::hold_cpu_dma_latency(us.unsigned_abs()) {
        Ok(h) => Some(h),
        Err(e) => {
            let msg = format!(
                "cannot hold /dev/cpu_dma_latency at {us} µs ({e}): wake-ups from deep idle states will be late; {}",
                rt::HOW_TO_GRANT_DMA_LATENCY
            );
            tracing::warn!("{msg}");
            say(level::WARNING, &msg);
            None
        }
    }
}

/// The loop in its thread on the chosen bus and clock: SocketCAN on the
/// monotonic clock, or the caller's bus on the monotonic or simulated one.
fn run_control<B: InProcessBus + Send + 'static>(
    cfg: &Config,
    car: &Car,
    opts: &RunOptions,
    bus: BusChoice<B>,
    parts: LoopParts,
    stop: &Arc<AtomicBool>,
    text: Option<&TextLog>,
) -> Result<(LoopReport, ControlNode, bool), RunError> {
    let sim_time = bus.simulated_time();
    match bus {
        BusChoice::Socket => {
            let every = Duration::from_millis(cfg.can.reopen_interval_ms);
            let mut buses = Vec::with_capacity(car.interfaces.len());
            for (k, iface) in car.interfaces.iter().enumerate() {
                // The index fits: a profile has at most MAX_BUSES buses.
                let ids = car.vehicle.input_ids(k as u8);
                buses.push(SocketBus::open(iface, &ids, every).map_err(|source| {
                    RunError::Can {
                        iface: iface.clone(),
                        source,
                    }
                })?);
            }
            let b = MultiBus::new(buses, car.vehicle.output.bus);
            control_thread(cfg, opts, b, MonotonicClock, parts, stop, text)
        }
        BusChoice::InProcess(InProcess { bus: b, .. }) if sim_time => {
            let clock = SimClock::at(b.sim_start_ns());
            control_thread(cfg, opts, b, clock, parts, stop, text)
        }
        BusChoice::InProcess(InProcess { bus: b, .. }) => {
            control_thread(cfg, opts, b, MonotonicClock, parts, stop, text)
        }
    }
}

fn finish_logger(logger: Option<Logger>) {
    if let Some(l) = logger {
        let _ = l.finish();
    }
}

/// What the control thread takes with it.
struct LoopParts {
    /// The controller node.
    node: ControlNode,
    /// The log's side of the ring.
    sink: LogSink,
    /// The weights' saver's side of its ring.
    weights: Option<SaverHandle>,
}

/// Runs the loop in its own thread under SCHED_FIFO, tells systemd when it
/// runs, and feeds the watchdog while it makes progress.
fn control_thread<B, C>(
    cfg: &Config,
    opts: &RunOptions,
    mut bus: B,
    mut clock: C,
    parts: LoopParts,
    stop: &Arc<AtomicBool>,
    text: Option<&TextLog>,
) -> Result<(LoopReport, ControlNode, bool), RunError>
where
    B: CanBus + Send + 'static,
    C: Clock + Send + 'static,
{
    let shared = LoopShared {
        stop: Arc::clone(stop),
        progress: Arc::default(),
    };
    let lo = LoopOptions {
        period_ns: cfg.period_ns(),
        max_frames_per_cycle: cfg.control_loop.max_frames_per_cycle,
        weights_change: cfg.log.weights_change,
        max_cycles: opts.max_cycles,
    };
    let (priority, cpu, allow) = (
        cfg.control_loop.priority,
        cfg.control_loop.cpu,
        cfg.control_loop.allow_non_realtime,
    );
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<bool, String>>();
    let sh = shared.clone();
    let LoopParts {
        mut node,
        mut sink,
        mut weights,
    } = parts;
    let handle = std::thread::Builder::new()
        .name("felbrake-ctl".into())
        // Locked whole under mlockall: twice the 256 KiB pre-faulted below.
        .stack_size(512 * 1024)
        .spawn(move || {
            let fifo = match rt::set_fifo(priority) {
                Ok(()) => true,
                Err(e) if allow => {
                    tracing::warn!("{e}; running on without real time (loop.allow_non_realtime)");
                    false
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e.to_string()));
                    return None;
                }
            };
            if let Some(c) = cpu
                && let Err(e) = rt::pin_to_cpu(c)
            {
                tracing::warn!("{e}");
            }
            rt::prefault_stack(256 * 1024);
            let _ = ready_tx.send(Ok(fifo));
            let t = clock.now_ns();
            let net = node.controller().network().params();
            sink.push(Record::Weights(
                t,
                WeightsReason::Start,
                node.controller().updates(),
                net,
            ));
            let report = run_loop(
                &mut bus,
                &mut clock,
                &mut node,
                &mut sink,
                weights.as_mut(),
                &lo,
                &sh,
            );
            let t = clock.now_ns();
            let net = node.controller().network().params();
            sink.push(Record::Weights(
                t,
                WeightsReason::Shutdown,
                node.controller().updates(),
                net,
            ));
            Some((report, node, fifo))
        })
        .map_err(|e| RunError::Thread(e.to_string()))?;
    let fifo = match ready_rx.recv() {
        Ok(Ok(f)) => f,
        Ok(Err(e)) => {
            let _ = handle.join();
            return Err(RunError::Thread(e));
        }
        Err(_) => {
            let _ = handle.join();
            return Err(RunError::Thread(
                "the control thread ended before it started".into(),
            ));
        }
    };
    if !fifo && let Some(t) = text {
        t.line(
            level::WARNING,
            MonotonicClock.wall_ns(),
            "running without SCHED_FIFO (loop.allow_non_realtime)",
        );
    }

    // READY=1 once the loop runs; WATCHDOG=1 while it makes progress.
    let watchdog = sd_notify::watchdog_enabled();
    let mut ready_sent = false;
    let mut last_progress = 0;
    let mut last_pet = Instant::now();
    while !handle.is_finished() {
        std::thread::sleep(Duration::from_millis(20));
        let p = shared.progress.load(Ordering::Acquire);
        if !ready_sent && p > 0 {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
            ready_sent = true;
        }
        if let Some(wd) = watchdog
            && last_pet.elapsed() >= wd / 2
        {
            if p > last_progress {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
            last_progress = p;
            last_pet = Instant::now();
        }
    }
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    match handle.join() {
        Ok(Some(r)) => Ok(r),
        Ok(None) => Err(RunError::Thread("real-time set-up failed".into())),
        Err(_) => Err(RunError::Thread("the control thread panicked".into())),
    }
}

/// The state felbrake leaves the car in at shutdown. The last cycle has
/// already sent its command: released when the controller was not braking;
/// otherwise the last brake command, which the brake unit holds for its own
/// hold time rather than being released outright by felbrake.
pub fn shutdown_note(state: CtrlState) -> Option<String> {
    (!matches!(state, CtrlState::Standby | CtrlState::Armed)).then(|| {
        format!("stopped while {state:?}: the last brake command stays with the brake unit for its hold time")
    })
}
