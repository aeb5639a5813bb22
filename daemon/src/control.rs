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

use crate::bus::{CanBus, Recv};
use crate::clock::Clock;
use crate::queue::LogSink;
use crate::record::{CycleLog, CycleTiming, Event, Record, WeightsReason};
use crate::stats::{Histogram, Percentiles};
use crate::weights::SaverHandle;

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

/// One `/log` line per second at most for a recurring event; every
/// occurrence is in the log's other topics anyway.
#[derive(Debug, Clone, Copy, Default)]
struct OncePerSecond {
    last_ns: u64,
}

impl OncePerSecond {
    /// Whether an event at `now_ns` may be logged (and, if so, it is).
    fn allow(&mut self, now_ns: u64) -> bool {
        let allowed = self.last_ns == 0 || now_ns - self.last_ns >= 1_000_000_000;
        if allowed {
            self.last_ns = now_ns;
        }
        allowed
    }
}

/// The loop's memory from cycle to cycle: what it counts for the report
/// and what it compares against to log changes.
struct LoopState {
    latency: Histogram,
    compute: Histogram,
    period: Histogram,
    overruns: u64,
    missed_deadlines: u64,
    error_frames: u64,
    send_failures: u64,
    send_retries: u64,
    /// Per input message of the vehicle profile.
    rejects: Vec<u64>,
    reject_lines: Vec<OncePerSecond>,
    send_error_lines: OncePerSecond,
    last_weights: [f64; N_PARAMS],
    last_state: CtrlState,
    /// Each bus's fault as last logged.
    last_bus: [Option<FaultCode>; can_defs::profile::MAX_BUSES],
    last_wake: Option<u64>,
    index: u64,
}

/// When this cycle woke, against its deadline.
#[derive(Debug, Clone, Copy)]
struct Wake {
    deadline_ns: u64,
    mono_ns: u64,
    wall_ns: u64,
    late_ns: i64,
}

/// When the next cycle is due, and what this one cost.
#[derive(Debug, Clone, Copy)]
struct Finish {
    next_ns: u64,
    compute_ns: u64,
    overrun: bool,
    missed: u32,
}

impl LoopState {
    fn new(node: &ControlNode) -> Self {
        Self {
            latency: Histogram::new(),
            compute: Histogram::new(),
            period: Histogram::new(),
            overruns: 0,
            missed_deadlines: 0,
            error_frames: 0,
            send_failures: 0,
            send_retries: 0,
            rejects: vec![0; node.vehicle().inputs.len()],
            reject_lines: vec![OncePerSecond::default(); node.vehicle().inputs.len()],
            send_error_lines: OncePerSecond::default(),
            last_weights: node.controller().network().params(),
            last_state: node.controller().state(),
            last_bus: [None; can_defs::profile::MAX_BUSES],
            last_wake: None,
            index: 0,
        }
    }

    /// Sleeps to the deadline and records how late the wake-up was.
    fn wake<C: Clock>(&mut self, clock: &mut C, deadline_ns: u64) -> Wake {
        clock.sleep_until(deadline_ns);
        let mono_ns = clock.now_ns();
        let wall_ns = clock.wall_ns();
        let late_ns = mono_ns as i64 - deadline_ns as i64;
        self.latency.record(late_ns);
        if let Some(prev) = self.last_wake {
            self.period.record((mono_ns - prev) as i64);
        }
        Wake {
            deadline_ns,
            mono_ns,
            wall_ns,
            late_ns,
        }
    }

    /// Reads what the bus holds (at most `max` frames) into the node:
    /// the frames read.
    fn drain<B: CanBus>(
        &mut self,
        bus: &mut B,
        node: &mut ControlNode,
        sink: &mut LogSink,
        w: &Wake,
        max: usize,
    ) -> u32 {
        let mut n_rx = 0u32;
        for _ in 0..max {
            match bus.recv(w.mono_ns, w.wall_ns) {
                Recv::Frame(f) => {
                    let v = node.on_frame(&f);
                    sink.push(Record::Rx(f, v));
                    n_rx += 1;
                    if let (Verdict::Rejected(_), Some(k)) =
                        (v, node.vehicle().input_index(f.bus, f.id))
                    {
                        self.rejects[k] += 1;
                        if self.reject_lines[k].allow(w.mono_ns) {
                            sink.push(Record::Event(
                                w.mono_ns,
                                Event::Rejected {
                                    id: f.id,
                                    verdict: v,
                                    total: self.rejects[k],
                                },
                            ));
                        }
                    }
                }
                Recv::Error(_) => self.error_frames += 1,
                Recv::Empty => break,
            }
        }
        n_rx
    }

    /// The bus's fault, logged when it changes.
    fn bus_fault<B: CanBus>(&mut self, bus: &B, sink: &mut LogSink, w: &Wake) -> Option<FaultCode> {
        // Every bus's fault is logged as it changes (a radar bus down
        // faults only what comes from it, through its frames' timeouts);
        // the actuator's is the cycle's.
        for k in 0..bus.buses().min(self.last_bus.len()) {
            let fault = bus.fault_of(k);
            if fault != self.last_bus[k] {
                // The index fits: a profile has at most MAX_BUSES buses.
                let event = Event::Bus {
                    bus: k as u8,
                    fault,
                };
                sink.push(Record::Event(w.mono_ns, event));
                self.last_bus[k] = fault;
            }
        }
        bus.fault()
    }

    /// Sends the cycle's frames, each retried within the first half of
    /// the period.
    fn send<B: CanBus, C: Clock>(
        &mut self,
        bus: &mut B,
        clock: &mut C,
        sink: &mut LogSink,
        w: &Wake,
        until_ns: u64,
        frames: [Frame; 2],
    ) {
        for f in frames {
            let (ok, retries) = send_retrying(bus, clock, &f, until_ns);
            self.send_retries += u64::from(retries);
            if let Err(errno) = ok {
                self.send_failures += 1;
                if self.send_error_lines.allow(w.mono_ns) {
                    sink.push(Record::Event(
                        w.mono_ns,
                        Event::SendFailed { id: f.id, errno },
                    ));
                }
            }
            sink.push(Record::Tx(f, ok.is_ok()));
        }
    }

    /// Logs what changed in the controller: its state, a non-finite
    /// network output, weights that moved (offered to the saver too).
    fn log_changes(
        &mut self,
        node: &ControlNode,
        o: &controller::Outputs,
        sink: &mut LogSink,
        weights: Option<&mut SaverHandle>,
        w: &Wake,
        weights_change: f64,
    ) {
        if o.state != self.last_state {
            sink.push(Record::Event(
                w.mono_ns,
                Event::State {
                    from: self.last_state,
                    to: o.state,
                    fault: o.fault,
                },
            ));
            self.last_state = o.state;
        }
        if o.flags.nan_fallback {
            sink.push(Record::Event(w.mono_ns, Event::NonFinite));
        }
        let params = node.controller().network().params();
        if distance(&params, &self.last_weights) > weights_change {
            sink.push(Record::Weights(
                w.mono_ns,
                WeightsReason::Changed,
                node.controller().updates(),
                params,
            ));
            if let Some(h) = weights {
                h.offer(params);
            }
            self.last_weights = params;
        }
    }

    /// Ends the cycle's work: its compute time, and the next deadline,
    /// skipping those already past rather than running a burst.
    fn finish<C: Clock>(
        &mut self,
        clock: &mut C,
        sink: &mut LogSink,
        w: &Wake,
        period_ns: u64,
    ) -> Finish {
        let end = clock.now_ns();
        let compute_ns = end.saturating_sub(w.mono_ns);
        self.compute.record(compute_ns as i64);
        let mut next_ns = w.deadline_ns + period_ns;
        let overrun = end > next_ns;
        let mut missed = 0u32;
        if overrun {
            self.overruns += 1;
            sink.push(Record::Event(
                w.mono_ns,
                Event::Overrun {
                    late_ns: end - next_ns,
                },
            ));
            while next_ns <= end {
                next_ns += period_ns;
                missed += 1;
            }
            self.missed_deadlines += u64::from(missed);
        }
        Finish {
            next_ns,
            compute_ns,
            overrun,
            missed,
        }
    }

    fn report(
        self,
        node: &ControlNode,
        sink: &LogSink,
        weights: Option<&mut SaverHandle>,
        by_signal: bool,
    ) -> LoopReport {
        LoopReport {
            cycles: self.index,
            overruns: self.overruns,
            missed_deadlines: self.missed_deadlines,
            wake_latency: self.latency.percentiles(),
            compute: self.compute.percentiles(),
            period: self.period.percentiles(),
            log_dropped: sink.dropped(),
            weights_dropped: weights.map_or(0, |w| w.dropped()),
            send_failures: self.send_failures,
            send_retries: self.send_retries,
            rx: node.counters(),
            error_frames: self.error_frames,
            final_state: node.controller().state(),
            stopped_by_signal: by_signal,
        }
    }
}

/// Runs the loop until `shared.stop` is set, `max_cycles` have run or the
/// identification program has ended.
///
/// Each cycle: wake at the deadline, drain the bus, run the node, send,
/// log what changed, take the cycle's time, log the cycle.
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
    let mut st = LoopState::new(node);
    let mut deadline = clock.now_ns();
    let by_signal = loop {
        let w = st.wake(clock, deadline);
        bus.maintain(w.mono_ns);
        let n_rx = st.drain(bus, node, sink, &w, opts.max_frames_per_cycle);
        let io_fault = st.bus_fault(bus, sink, &w);
        let dt_s = st
            .last_wake
            .map_or(period as f64 * 1e-9, |p| (w.mono_ns - p) as f64 * 1e-9);
        let out = node.cycle(w.mono_ns, dt_s, io_fault);
        st.send(
            bus,
            clock,
            sink,
            &w,
            deadline + period / 2,
            [out.cmd, out.status],
        );
        st.log_changes(
            node,
            &out.outputs,
            sink,
            weights.as_deref_mut(),
            &w,
            opts.weights_change,
        );
        let fin = st.finish(clock, sink, &w, period);
        sink.push(Record::Cycle(CycleLog {
            timing: CycleTiming {
                index: st.index,
                t_mono_ns: w.mono_ns,
                t_wall_ns: w.wall_ns,
                dt_s,
                io_fault,
                wake_latency_ns: w.late_ns,
                compute_ns: fin.compute_ns,
                overrun: fin.overrun,
                missed_deadlines: fin.missed,
                log_dropped: sink.dropped(),
            },
            out,
            learning_enabled: node.controller().config().learning,
            rx_frames: n_rx,
        }));
        st.index += 1;
        st.last_wake = Some(w.mono_ns);
        shared.progress.store(st.index, Ordering::Release);
        if shared.stop.load(Ordering::Acquire) {
            break true;
        }
        if opts.max_cycles.is_some_and(|m| st.index >= m)
            || node.excitation().is_some_and(|x| x.done())
        {
            break false;
        }
        deadline = fin.next_ns;
    };
    st.report(node, sink, weights, by_signal)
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

    /// Two buses: the actuator's (0) and a radar's (1), faulted at will.
    struct TwoBuses([Option<FaultCode>; 2]);

    impl CanBus for TwoBuses {
        fn recv(&mut self, _now_ns: u64, _wall_ns: u64) -> Recv {
            Recv::Empty
        }
        fn send(&mut self, _f: &Frame) -> Result<(), i32> {
            Ok(())
        }
        fn fault(&self) -> Option<FaultCode> {
            self.0[0]
        }
        fn buses(&self) -> usize {
            2
        }
        fn fault_of(&self, bus: usize) -> Option<FaultCode> {
            self.0.get(bus).copied().flatten()
        }
    }

    #[test]
    fn every_buss_fault_is_logged_the_actuators_is_the_cycles() {
        let node = ControlNode::new(
            controller::Controller::new(controller::ControllerConfig::default()),
            controller::NodeConfig::default(),
        );
        let mut st = LoopState::new(&node);
        let (mut sink, mut source) = crate::queue::channel(64, true);
        let w = Wake {
            deadline_ns: 0,
            mono_ns: 5,
            wall_ns: 5,
            late_ns: 0,
        };
        let mut bus = TwoBuses([None, Some(FaultCode::BusOff)]);
        assert_eq!(st.bus_fault(&bus, &mut sink, &w), None);
        assert_eq!(st.bus_fault(&bus, &mut sink, &w), None);
        bus.0 = [None, None];
        st.bus_fault(&bus, &mut sink, &w);
        let mut events = Vec::new();
        while let Some(r) = source.pop() {
            if let Record::Event(_, e) = r {
                events.push(e);
            }
        }
        assert_eq!(
            events,
            [
                Event::Bus {
                    bus: 1,
                    fault: Some(FaultCode::BusOff)
                },
                Event::Bus {
                    bus: 1,
                    fault: None
                }
            ]
        );
        // The actuator's bus faults the cycle.
        let bus = TwoBuses([Some(FaultCode::InterfaceDown), None]);
        assert_eq!(
            st.bus_fault(&bus, &mut sink, &w),
            Some(FaultCode::InterfaceDown)
        );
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
