//! The control loop: one cycle per period on absolute deadlines. Each cycle
//! drains the bus without blocking, runs the controller node, sends
//! BRAKE_CMD and BRAKE_CTRL_STATUS, and hands a record of everything to the
//! logger through a preallocated ring; nothing here allocates, blocks on
//! anything but the non-blocking socket, or takes a lock.
//!
//! A frame that meets a full transmit queue (ENOBUFS from the interface's
//! queue, EAGAIN from the socket's) is sent again within its cycle: a CAN
//! frame takes about 0.25 ms at 500 kbit/s, so a queue full of other
//! nodes' traffic clears within a few. [`SEND_RETRIES`] times at most,
//! [`SEND_RETRY_PAUSE_NS`] apart, never past the first half of the period:
//! at most 2 ms per frame, and the deadline is kept.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use can_defs::{CtrlState, FaultCode, Frame};
use controller::network::N_PARAMS;
use controller::{ControlNode, RxCounters, Verdict};

use crate::bus::{CanBus, RX_IDS, Recv};
use crate::clock::Clock;
use crate::record::{CycleLog, CycleTiming, Event, Record, WeightsReason};
use crate::stats::{Histogram, Percentiles};
use crate::weights::SaverHandle;

/// The control thread's end of the logger queue: pushes never wait; when
/// the queue is full the record is dropped and counted.
#[derive(Debug)]
pub struct LogSink {
    tx: Option<rtrb::Producer<Record>>,
    dropped: Arc<AtomicU64>,
    lossless: bool,
}

impl LogSink {
    /// A sink into `tx` (None: logging off).
    pub fn new(tx: Option<rtrb::Producer<Record>>) -> Self {
        Self {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
            lossless: false,
        }
    }

    /// A sink that waits for the logger instead of dropping: for simulated
    /// time, where the loop runs as fast as the CPU allows and no deadline
    /// is at stake, so that the log is complete and deterministic.
    pub fn lossless(tx: rtrb::Producer<Record>) -> Self {
        Self {
            lossless: true,
            ..Self::new(Some(tx))
        }
    }

    /// Queues a record, or counts it as dropped.
    pub fn push(&mut self, r: Record) {
        let Some(tx) = self.tx.as_mut() else { return };
        let mut r = r;
        loop {
            match tx.push(r) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(back)) if self.lossless && !tx.is_abandoned() => {
                    r = back;
                    std::thread::yield_now();
                }
                Err(_) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                    return;
                }
            }
        }
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The shared drop counter.
    pub fn dropped_counter(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.dropped)
    }
}

/// Parameters of the loop.
#[derive(Debug, Clone, Copy)]
pub struct LoopOptions {
    /// Control period, ns.
    pub period_ns: u64,
    /// Frames read per cycle at most.
    pub max_frames_per_cycle: usize,
    /// Log (and save) the weights when they moved this far.
    pub weights_change: f64,
    /// Stop after this many cycles (tests and benchmarks).
    pub max_cycles: Option<u64>,
}

/// Flags shared with the other threads.
#[derive(Debug, Clone, Default)]
pub struct LoopShared {
    /// Set by the signal handler: finish the cycle and stop.
    pub stop: Arc<AtomicBool>,
    /// Cycles completed, for the watchdog.
    pub progress: Arc<AtomicU64>,
}

/// What the loop did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LoopReport {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that ended past the next deadline.
    pub overruns: u64,
    /// Deadlines skipped after overruns.
    pub missed_deadlines: u64,
    /// Wake-up latency (actual wake minus deadline).
    pub wake_latency: Percentiles,
    /// Compute time per cycle (wake-up to frames sent).
    pub compute: Percentiles,
    /// Period between wake-ups.
    pub period: Percentiles,
    /// Log records dropped because the logger fell behind.
    pub log_dropped: u64,
    /// Weight snapshots the saver had no room for (a newer one followed).
    pub weights_dropped: u64,
    /// Frames that could not be sent, after their retries.
    pub send_failures: u64,
    /// Sends repeated because the transmit queue was full.
    pub send_retries: u64,
    /// Receive counts per message.
    pub rx: RxCounters,
    /// CAN error frames received.
    pub error_frames: u64,
    /// State at the end.
    pub final_state: CtrlState,
    /// Why it stopped.
    pub stopped_by_signal: bool,
}

/// Sends of one frame after the first, when the transmit queue is full.
pub const SEND_RETRIES: u32 = 4;
/// Pause before each of them, ns.
pub const SEND_RETRY_PAUSE_NS: u64 = 500_000;

/// A full queue, which drains by itself; anything else is not retried.
fn is_congestion(errno: i32) -> bool {
    errno == libc::ENOBUFS || errno == libc::EAGAIN
}

/// Sends `f`, retrying a full queue while the clock is before `until_ns`:
/// the result, and the retries it took.
fn send_retrying<B: CanBus, C: Clock>(
    bus: &mut B,
    clock: &mut C,
    f: &Frame,
    until_ns: u64,
) -> (Result<(), i32>, u32) {
    let mut retries = 0;
    loop {
        match bus.send(f) {
            Err(errno) if is_congestion(errno) && retries < SEND_RETRIES => {
                let at = clock.now_ns() + SEND_RETRY_PAUSE_NS;
                if at > until_ns {
                    return (Err(errno), retries);
                }
                clock.sleep_until(at);
                retries += 1;
            }
            r => return (r, retries),
        }
    }
}

fn rx_slot(id: u32) -> Option<usize> {
    RX_IDS.iter().position(|&i| i == id)
}

/// Runs the loop until `shared.stop` is set or `max_cycles` have run.
pub fn run_loop<B: CanBus, C: Clock>(
    bus: &mut B,
    clock: &mut C,
    node: &mut ControlNode,
    sink: &mut LogSink,
    mut weights: Option<&mut SaverHandle>,
    opts: &LoopOptions,
    shared: &LoopShared,
) -> LoopReport {
    let period = opts.period_ns.max(1);
    let mut latency = Histogram::new();
    let mut compute = Histogram::new();
    let mut period_h = Histogram::new();
    let (mut overruns, mut missed_total, mut error_frames) = (0u64, 0u64, 0u64);
    let (mut send_failures, mut send_retries) = (0u64, 0u64);
    let mut last_reject_ns = [0u64; RX_IDS.len()];
    let mut rejects = [0u64; RX_IDS.len()];
    let mut last_send_err_ns = 0u64;
    let mut last_weights: [f64; N_PARAMS] = node.controller().network().params();
    let mut last_state = node.controller().state();
    let mut last_bus: Option<FaultCode> = None;
    let mut last_wake: Option<u64> = None;
    let mut deadline = clock.now_ns();
    let mut index = 0u64;
    let mut by_signal = false;

    loop {
        clock.sleep_until(deadline);
        let wake = clock.now_ns();
        let wall = clock.wall_ns();
        let late = wake as i64 - deadline as i64;
        latency.record(late);
        if let Some(prev) = last_wake {
            period_h.record((wake - prev) as i64);
        }
        bus.maintain(wake);

        // Drain the bus.
        let mut n_rx = 0u32;
        for _ in 0..opts.max_frames_per_cycle {
            match bus.recv(wake, wall) {
                Recv::Frame(f) => {
                    let v = node.on_frame(&f);
                    sink.push(Record::Rx(f, v));
                    n_rx += 1;
                    if let (Verdict::Rejected(_), Some(k)) = (v, rx_slot(f.id)) {
                        rejects[k] += 1;
                        // One /log line per message and second at most; every
                        // frame is in /can/rx with its verdict anyway.
                        if last_reject_ns[k] == 0 || wake - last_reject_ns[k] >= 1_000_000_000 {
                            last_reject_ns[k] = wake;
                            sink.push(Record::Event(
                                wake,
                                Event::Rejected {
                                    id: f.id,
                                    verdict: v,
                                    total: rejects[k],
                                },
                            ));
                        }
                    }
                }
                Recv::Error(_) => error_frames += 1,
                Recv::Empty => break,
            }
        }
        let io_fault = bus.fault();
        if io_fault != last_bus {
            sink.push(Record::Event(wake, Event::Bus { fault: io_fault }));
            last_bus = io_fault;
        }

        let dt_s = last_wake.map_or(period as f64 * 1e-9, |p| (wake - p) as f64 * 1e-9);
        let out = node.cycle(wake, dt_s, io_fault);
        for f in [out.cmd, out.status] {
            let (ok, retries) = send_retrying(bus, clock, &f, deadline + period / 2);
            send_retries += u64::from(retries);
            if let Err(errno) = ok {
                send_failures += 1;
                if last_send_err_ns == 0 || wake - last_send_err_ns >= 1_000_000_000 {
                    last_send_err_ns = wake;
                    sink.push(Record::Event(wake, Event::SendFailed { id: f.id, errno }));
                }
            }
            sink.push(Record::Tx(f, ok.is_ok()));
        }
        let o = &out.outputs;
        if o.state != last_state {
            sink.push(Record::Event(
                wake,
                Event::State {
                    from: last_state,
                    to: o.state,
                    fault: o.fault,
                },
            ));
            last_state = o.state;
        }
        if o.flags.nan_fallback {
            sink.push(Record::Event(wake, Event::NonFinite));
        }
        let params = node.controller().network().params();
        if distance(&params, &last_weights) > opts.weights_change {
            sink.push(Record::Weights(
                wake,
                WeightsReason::Changed,
                node.controller().updates(),
                params,
            ));
            if let Some(w) = weights.as_deref_mut() {
                w.offer(params);
            }
            last_weights = params;
        }

        let end = clock.now_ns();
        let compute_ns = end.saturating_sub(wake);
        compute.record(compute_ns as i64);
        let mut next = deadline + period;
        let overrun = end > next;
        let mut missed = 0u32;
        if overrun {
            overruns += 1;
            sink.push(Record::Event(
                wake,
                Event::Overrun {
                    late_ns: end - next,
                },
            ));
            // Skip the deadlines already past rather than running a burst.
            while next <= end {
                next += period;
                missed += 1;
            }
            missed_total += u64::from(missed);
        }
        sink.push(Record::Cycle(CycleLog {
            timing: CycleTiming {
                index,
                t_mono_ns: wake,
                t_wall_ns: wall,
                dt_s,
                io_fault,
                wake_latency_ns: late,
                compute_ns,
                overrun,
                missed_deadlines: missed,
                log_dropped: sink.dropped(),
            },
            out,
            learning_enabled: node.controller().config().learning,
            rx_frames: n_rx,
        }));
        index += 1;
        last_wake = Some(wake);
        shared.progress.store(index, Ordering::Release);
        if shared.stop.load(Ordering::Acquire) {
            by_signal = true;
            break;
        }
        if opts.max_cycles.is_some_and(|m| index >= m) {
            break;
        }
        deadline = next;
    }
    LoopReport {
        cycles: index,
        overruns,
        missed_deadlines: missed_total,
        wake_latency: latency.percentiles(),
        compute: compute.percentiles(),
        period: period_h.percentiles(),
        log_dropped: sink.dropped(),
        weights_dropped: weights.map_or(0, |w| w.dropped()),
        send_failures,
        send_retries,
        rx: node.counters(),
        error_frames,
        final_state: node.controller().state(),
        stopped_by_signal: by_signal,
    }
}

fn distance(a: &[f64; N_PARAMS], b: &[f64; N_PARAMS]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::clock::SimClock;

    /// A bus whose queue is full for the next `full` sends.
    struct FullQueue {
        full: u32,
        errno: i32,
        sent: u32,
    }

    impl CanBus for FullQueue {
        fn recv(&mut self, _now_ns: u64, _wall_ns: u64) -> Recv {
            Recv::Empty
        }
        fn send(&mut self, _f: &Frame) -> Result<(), i32> {
            if self.full > 0 {
                self.full -= 1;
                Err(self.errno)
            } else {
                self.sent += 1;
                Ok(())
            }
        }
        fn fault(&self) -> Option<FaultCode> {
            None
        }
    }

    fn frame() -> Frame {
        Frame::new(0x220, &[0; 8], 0)
    }

    #[test]
    fn a_full_queue_is_retried_within_the_cycle() {
        let mut clock = SimClock::new();
        let mut bus = FullQueue {
            full: 2,
            errno: libc::ENOBUFS,
            sent: 0,
        };
        let t0 = clock.now_ns();
        let (r, retries) = send_retrying(&mut bus, &mut clock, &frame(), t0 + 50_000_000);
        assert_eq!((r, retries, bus.sent), (Ok(()), 2, 1));
        assert_eq!(clock.now_ns() - t0, 2 * SEND_RETRY_PAUSE_NS);
    }

    #[test]
    fn a_queue_that_stays_full_fails_after_the_last_retry() {
        let mut clock = SimClock::new();
        let mut bus = FullQueue {
            full: u32::MAX,
            errno: libc::EAGAIN,
            sent: 0,
        };
        let t0 = clock.now_ns();
        let (r, retries) = send_retrying(&mut bus, &mut clock, &frame(), t0 + 50_000_000);
        assert_eq!((r, retries), (Err(libc::EAGAIN), SEND_RETRIES));
        assert_eq!(
            bus.full,
            u32::MAX - SEND_RETRIES - 1,
            "one send and the retries"
        );
    }

    #[test]
    fn retries_stop_before_the_time_they_may_take() {
        let mut clock = SimClock::new();
        let mut bus = FullQueue {
            full: u32::MAX,
            errno: libc::ENOBUFS,
            sent: 0,
        };
        let t0 = clock.now_ns();
        let until = t0 + SEND_RETRY_PAUSE_NS + SEND_RETRY_PAUSE_NS / 2;
        let (r, retries) = send_retrying(&mut bus, &mut clock, &frame(), until);
        assert_eq!((r, retries), (Err(libc::ENOBUFS), 1));
        assert!(clock.now_ns() <= until);
    }

    #[test]
    fn other_errors_are_not_retried() {
        let mut clock = SimClock::new();
        let mut bus = FullQueue {
            full: 1,
            errno: libc::ENETDOWN,
            sent: 0,
        };
        let (r, retries) = send_retrying(&mut bus, &mut clock, &frame(), u64::MAX);
        assert_eq!((r, retries, bus.sent), (Err(libc::ENETDOWN), 0, 0));
    }
}
