//! `vplant`: the virtual vehicle on a SocketCAN interface, in real time.
#![forbid(unsafe_code)]

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use std::sync::Arc;

use can_defs::profile::Vehicle;
use can_defs::socket::{from_socketcan, to_socketcan};
use clap::Parser;
use serde::Serialize;
use tokio::signal::unix::{SignalKind, signal};
use vplant::ecu::BrakeUnitStats;
use vplant::metrics::{MotionMetrics, MotionSummary};
use vplant::{Scenario, Truth, VehicleEcu};

/// The virtual vehicle of felbrake's tests, on a CAN interface.
///
/// Runs the scenario's car in real time: sends WHEEL_SPEEDS, BRAKE_PRESSURE,
/// LEAD_OBJECT and DRIVER_INPUT at their DBC periods with E2E counters and
/// checksums, and applies each valid BRAKE_CMD like a real brake unit
/// (commands with a bad checksum or a stale counter are ignored and counted;
/// the last one is held for `ecu.cmd_hold_ms`, then the brake releases).
/// Ends when the car has been at rest for `end.after_stop_s` after it braked,
/// at `end.max_s`, or on SIGINT/SIGTERM, and prints a summary.
///
/// With --profile the car is that vehicle profile's instead: its messages
/// on its buses (a Toyota's wheel speeds and driver's controls on its
/// powertrain bus, its radar's 16 track slots on the radar bus), the
/// scenario's [radar] scene in the track slots.
#[derive(Parser, Debug)]
#[command(name = "vplant", version)]
struct Args {
    /// CAN interface, e.g. vcan0 (create one with `ip link add dev vcan0
    /// type vcan && ip link set vcan0 up`); for a profile's several buses
    /// one per bus as BUS=IFACE (`--iface pt=vcan0 --iface radar=vcan1`),
    /// the profile's own interface for a bus not named.
    #[arg(long, required = true)]
    iface: Vec<String>,
    /// A vehicle profile (profile.toml, its DBC files beside it); default
    /// felbrake's own message set.
    #[arg(long, value_name = "PROFILE")]
    profile: Option<PathBuf>,
    /// A built-in scenario (step1, step2, gen_20kph_0.2g, gen_30kph_0.15g,
    /// mass_plus200, downgrade3) or a scenario TOML file.
    #[arg(long, default_value = "step2")]
    scenario: String,
    /// Write the ground truth of every plant step as CSV.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Write the summary as JSON.
    #[arg(long)]
    summary_json: Option<PathBuf>,
    /// The gap felbrake aims for, m (default: the scenario's controller.stop_gap_m).
    #[arg(long)]
    target_gap_m: Option<f64>,
}

#[derive(Debug, Serialize)]
struct PlantSummary {
    scenario: String,
    /// CLOCK_MONOTONIC at the scenario's time 0, ns: to line the car's time
    /// up with felbrake's cycles on the same machine.
    t0_monotonic_ns: u64,
    duration_s: f64,
    stopped: bool,
    final_speed_mps: f64,
    final_gap_m: f64,
    target_gap_m: f64,
    stop_error_m: f64,
    motion: MotionSummary,
    brake_unit: BrakeUnitStats,
    commands_rejected: u64,
    /// Peak resident memory of vplant, KiB.
    peak_rss_kib: u64,
    frames_sent: u64,
    send_errors: u64,
    receive_errors: u64,
    /// How far the plant fell behind real time at worst when it woke, ms:
    /// its own stall (an emulated VM's host busy elsewhere shows here), in
    /// which it sent no frame.
    max_lag_ms: f64,
    /// The car's time when it was, s.
    max_lag_at_s: f64,
}

fn load_scenario(s: &str) -> Result<Scenario> {
    if std::path::Path::new(s).exists() {
        let text = std::fs::read_to_string(s).with_context(|| format!("reading {s}"))?;
        return Scenario::from_toml(&text).with_context(|| format!("scenario {s}"));
    }
    Ok(Scenario::builtin(s)?)
}

fn peak_rss_kib() -> u64 {
    use nix::sys::resource::{UsageWho, getrusage};
    getrusage(UsageWho::RUSAGE_SELF).map_or(0, |u| u.max_rss().max(0) as u64)
}

fn monotonic_ns() -> u64 {
    use nix::time::{ClockId, clock_gettime};
    clock_gettime(ClockId::CLOCK_MONOTONIC).map_or(0, |ts| {
        (ts.tv_sec() as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(ts.tv_nsec() as u64)
    })
}

/// Each bus of the profile and its interface, from `--iface`.
fn interfaces(profile: &Vehicle, given: &[String]) -> Result<Vec<String>> {
    if let [one] = given
        && !one.contains('=')
    {
        if profile.buses.len() != 1 {
            anyhow::bail!(
                "the profile has {} buses ({}): name each as --iface BUS=IFACE",
                profile.buses.len(),
                profile
                    .buses
                    .iter()
                    .map(|b| b.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        return Ok(vec![one.clone()]);
    }
    let mut named = std::collections::BTreeMap::new();
    for g in given {
        let (bus, iface) = g.split_once('=').with_context(|| {
            format!("--iface {g}: give BUS=IFACE for a profile's several buses")
        })?;
        if profile.bus_index(bus).is_none() {
            anyhow::bail!("--iface {g}: the profile has no bus {bus:?}");
        }
        named.insert(bus.to_string(), iface.to_string());
    }
    Ok(profile
        .buses
        .iter()
        .map(|b| {
            named
                .get(&b.name)
                .cloned()
                .unwrap_or_else(|| b.interface.clone())
        })
        .collect())
}

fn open(iface: &str) -> Result<socketcan::tokio::CanSocket> {
    socketcan::tokio::CanSocket::open(iface).with_context(|| {
        format!(
            "opening CAN interface {iface}: does it exist and is it up? (`ip link add dev {iface} type vcan; ip link set {iface} up`)"
        )
    })
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> Result<()> {
    let args = Args::parse();
    let sc = load_scenario(&args.scenario)?;
    let profile = match &args.profile {
        Some(p) => Arc::new(Vehicle::load(p).with_context(|| p.display().to_string())?),
        None => Vehicle::felbrake(),
    };
    let ifaces = interfaces(&profile, &args.iface)?;
    let socks = ifaces.iter().map(|i| open(i)).collect::<Result<Vec<_>>>()?;
    // The brake command comes on the actuator's bus.
    let cmd_bus = usize::from(profile.output.bus);
    let cmd_id = profile.output.cmd.id;
    let sock = socks
        .get(cmd_bus)
        .context("the profile's actuator bus has no interface")?;
    let mut ecu = VehicleEcu::on(&sc, &profile);
    let mut metrics = MotionMetrics::new(ecu.step_ns());
    // The ground truth streams to its file (memory stays at the buffer's
    // 64 KiB however long the run); created now, so that a bad path fails
    // before the car starts.
    let mut truth = match &args.truth {
        Some(p) => {
            let f =
                std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
            let mut w = std::io::BufWriter::with_capacity(64 * 1024, f);
            writeln!(w, "{}", Truth::CSV_HEADER)
                .with_context(|| format!("writing {}", p.display()))?;
            Some(w)
        }
        None => None,
    };
    let mut truth_error: Option<std::io::Error> = None;
    let mut outbox = Vec::with_capacity(8);
    let (mut sent, mut send_errors, mut receive_errors) = (0u64, 0u64, 0u64);
    let mut braked = false;
    let mut max_lag_ns = 0u64;
    let mut max_lag_at_s = 0.0;
    let mut sigterm = signal(SignalKind::terminate())?;
    let mut tick = tokio::time::interval(Duration::from_nanos(ecu.step_ns()));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let start = Instant::now();
    let t0_monotonic_ns = monotonic_ns();
    let max_ns = (sc.end.max_s * 1e9) as u64;
    eprintln!(
        "vplant: scenario {} as {} on {}",
        sc.name,
        profile.name,
        profile
            .buses
            .iter()
            .zip(&ifaces)
            .map(|(b, i)| format!("{}={i}", b.name))
            .collect::<Vec<_>>()
            .join(",")
    );
    loop {
        tokio::select! {
            _ = tick.tick() => {
                // Keep the plant on real time, catching up after a late tick.
                let target = start.elapsed().as_nanos() as u64;
                // From the first step on: the wait for the first tick is
                // start-up, before any frame is due.
                let lag = target.saturating_sub(ecu.t_ns());
                if ecu.t_ns() > 0 && lag > max_lag_ns {
                    max_lag_ns = lag;
                    max_lag_at_s = ecu.truth().t_s;
                }
                let mut steps = 0;
                while ecu.t_ns() + ecu.step_ns() <= target && steps < 200 {
                    ecu.step(|f| outbox.push(f));
                    let t = ecu.truth();
                    braked |= t.i_applied_a > 0.0;
                    metrics.observe(&t, braked);
                    if let Some(w) = truth.as_mut()
                        && truth_error.is_none()
                        && let Err(e) = writeln!(w, "{}", t.csv_row())
                    {
                        truth_error = Some(e);
                    }
                    steps += 1;
                }
                for f in outbox.drain(..) {
                    let Some(cf) = to_socketcan(&f) else { continue };
                    let Some(out) = socks.get(usize::from(f.bus)) else { continue };
                    match out.write_frame(cf).await {
                        Ok(()) => sent += 1,
                        Err(e) => {
                            send_errors += 1;
                            if send_errors.is_power_of_two() {
                                eprintln!("vplant: send failed ({send_errors} so far): {e}");
                            }
                        }
                    }
                }
                let t_s = ecu.truth().t_s;
                if ecu.t_ns() >= max_ns || (braked && metrics.at_rest_for(t_s, sc.end.after_stop_s)) {
                    break;
                }
            }
            r = sock.read_frame() => match r {
                Ok(cf) => {
                    if let Some(f) = from_socketcan(&cf, ecu.t_ns()).filter(|f| f.id == cmd_id) {
                        // The bus it came on: the actuator's.
                        ecu.on_frame(&f.on_bus(profile.output.bus));
                    }
                }
                Err(e) => {
                    receive_errors += 1;
                    if receive_errors.is_power_of_two() {
                        eprintln!("vplant: receive failed ({receive_errors} so far): {e}");
                    }
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            },
            _ = tokio::signal::ctrl_c() => break,
            _ = sigterm.recv() => break,
        }
    }
    let t = ecu.truth();
    let target = args.target_gap_m.unwrap_or(sc.controller.stop_gap_m);
    let bu = ecu.brake_unit_stats();
    let s = PlantSummary {
        scenario: sc.name.clone(),
        t0_monotonic_ns,
        duration_s: t.t_s,
        stopped: t.v_mps == 0.0 && metrics.moved,
        final_speed_mps: t.v_mps,
        final_gap_m: t.gap_m,
        target_gap_m: target,
        stop_error_m: t.gap_m - target,
        motion: metrics.summary(),
        brake_unit: bu,
        commands_rejected: bu.rx.rejected(),
        peak_rss_kib: peak_rss_kib(),
        frames_sent: sent,
        send_errors,
        receive_errors,
        max_lag_ms: max_lag_ns as f64 * 1e-6,
        max_lag_at_s,
    };
    println!(
        "vplant: {} after {:.2} s: {} at {:.3} m/s; gap {:.2} m for a target of {:.2} m (error {:+.2} m); \
         closest {:.2} m; peak deceleration {:.2} m/s^2, peak jerk {:.2} m/s^3; \
         commands accepted {}, rejected {} ({} bad checksum, {} repeated counter, {} jumped counter), {} timeouts; \
         frames sent {}, send errors {}",
        s.scenario,
        s.duration_s,
        if s.stopped { "stopped" } else { "moving" },
        s.final_speed_mps,
        s.final_gap_m,
        s.target_gap_m,
        s.stop_error_m,
        s.motion.min_gap_m,
        s.motion.peak_decel_mps2,
        s.motion.peak_jerk_mps3,
        bu.rx.ok,
        s.commands_rejected,
        bu.rx.bad_checksum,
        bu.rx.counter_repeated,
        bu.rx.counter_jumped,
        bu.timeouts,
        s.frames_sent,
        s.send_errors
    );
    if let Some(p) = &args.summary_json {
        std::fs::write(p, serde_json::to_string_pretty(&s)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let (Some(p), Some(mut w)) = (&args.truth, truth) {
        let r = match truth_error {
            Some(e) => Err(e),
            None => w.flush(),
        };
        r.with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
