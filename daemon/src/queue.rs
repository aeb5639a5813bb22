//! The queue from the control thread to the logger: two preallocated
//! lock-free rings, one for the frequent small records (frames, events),
//! one for the rare large ones (cycles, weights), merged back into the
//! order they were pushed in.
//!
//! Why two: a ring's slot is as large as its largest element. A cycle
//! record is about 0.5 KiB, a frame 40 B, and a cycle brings some 25
//! frames (WHEEL_SPEEDS and BRAKE_PRESSURE at 100 Hz, the radar at 20 Hz,
//! the driver inputs, the two frames sent). In one ring of 2048 slots the
//! frames took 1.1 MiB, all of it locked under mlockall; in two rings the
//! same backlog (about 8 s of frames, 12.8 s of cycles) takes 0.15 MiB.
//!
//! Order: every record carries a sequence number. The logger takes the
//! earlier of the two rings' heads. When one ring looks empty it looks
//! again after reading the other: the control thread pushed everything
//! numbered before the other ring's head first, and reading that head
//! (an acquire) makes those pushes visible, so a second look that still
//! finds the ring empty proves nothing earlier is on its way.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use can_defs::Frame;
use controller::Verdict;
use controller::network::N_PARAMS;

use crate::record::{CycleLog, Event, Record, WeightsReason};

/// Large records come at most one per cycle; small ones some 25 per
/// cycle: the large ring has this many times fewer slots.
pub const SMALL_PER_LARGE: usize = 16;

/// The frequent records, in small slots.
#[derive(Debug, Clone, Copy)]
enum Small {
    Rx(Frame, Verdict),
    Tx(Frame, bool),
    Event(u64, Event),
}

/// The rare records, in large slots.
#[derive(Debug, Clone, Copy)]
enum Large {
    Cycle(CycleLog),
    Weights(u64, WeightsReason, u64, [f64; N_PARAMS]),
}

impl Small {
    fn record(self) -> Record {
        match self {
            Self::Rx(f, v) => Record::Rx(f, v),
            Self::Tx(f, ok) => Record::Tx(f, ok),
            Self::Event(t, e) => Record::Event(t, e),
        }
    }
}

impl Large {
    fn record(self) -> Record {
        match self {
            Self::Cycle(c) => Record::Cycle(c),
            Self::Weights(t, r, n, p) => Record::Weights(t, r, n, p),
        }
    }
}

/// A queue of `capacity` small records and `capacity / SMALL_PER_LARGE`
/// (at least 4) large ones: the control thread's end and the logger's.
/// A `lossless` sink waits for the logger instead of dropping (simulated
/// time, replays: no deadline at stake, and the log must be complete).
pub fn channel(capacity: usize, lossless: bool) -> (LogSink, LogSource) {
    let (small_tx, small_rx) = rtrb::RingBuffer::new(capacity.max(1));
    let (large_tx, large_rx) = rtrb::RingBuffer::new((capacity / SMALL_PER_LARGE).max(4));
    (
        LogSink {
            tx: Some((small_tx, large_tx)),
            seq: 0,
            dropped: Arc::new(AtomicU64::new(0)),
            lossless,
        },
        LogSource {
            small: small_rx,
            large: large_rx,
        },
    )
}

/// The control thread's end of the logger queue: pushes never wait (unless
/// lossless); when a ring is full the record is dropped and counted.
#[derive(Debug)]
pub struct LogSink {
    #[allow(clippy::type_complexity)]
    tx: Option<(rtrb::Producer<(u64, Small)>, rtrb::Producer<(u64, Large)>)>,
    seq: u64,
    dropped: Arc<AtomicU64>,
    lossless: bool,
}

/// Pushes `x`, waiting while the ring is full if `lossless`; false when
/// it was dropped.
fn push_to<T>(tx: &mut rtrb::Producer<T>, x: T, lossless: bool) -> bool {
    let mut x = x;
    loop {
        match tx.push(x) {
            Ok(()) => return true,
            Err(rtrb::PushError::Full(back)) if lossless && !tx.is_abandoned() => {
                x = back;
                std::thread::yield_now();
            }
            Err(_) => return false,
        }
    }
}

impl LogSink {
    /// A sink that logs nothing (logging off).
    pub fn off() -> Self {
        Self {
            tx: None,
            seq: 0,
            dropped: Arc::new(AtomicU64::new(0)),
            lossless: false,
        }
    }

    /// Queues a record, or counts it as dropped.
    pub fn push(&mut self, r: Record) {
        let Some((small, large)) = self.tx.as_mut() else {
            return;
        };
        let seq = self.seq;
        self.seq += 1;
        let ok = match r {
            Record::Rx(f, v) => push_to(small, (seq, Small::Rx(f, v)), self.lossless),
            Record::Tx(f, ok) => push_to(small, (seq, Small::Tx(f, ok)), self.lossless),
            Record::Event(t, e) => push_to(small, (seq, Small::Event(t, e)), self.lossless),
            Record::Cycle(c) => push_to(large, (seq, Large::Cycle(c)), self.lossless),
            Record::Weights(t, why, n, p) => {
                push_to(large, (seq, Large::Weights(t, why, n, p)), self.lossless)
            }
        };
        if !ok {
            self.dropped.fetch_add(1, Ordering::Relaxed);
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

/// The logger's end: the records in the order they were pushed.
#[derive(Debug)]
pub struct LogSource {
    small: rtrb::Consumer<(u64, Small)>,
    large: rtrb::Consumer<(u64, Large)>,
}

impl LogSource {
    /// The next record, if one is queued.
    pub fn pop(&mut self) -> Option<Record> {
        let head = |c: &rtrb::Consumer<(u64, Small)>| c.peek().ok().map(|x| x.0);
        let head_l = |c: &rtrb::Consumer<(u64, Large)>| c.peek().ok().map(|x| x.0);
        let s = head(&self.small);
        let l = head_l(&self.large);
        // See the module doc: a second look at a ring that seemed empty.
        let (s, l) = match (s, l) {
            (None, Some(_)) => (head(&self.small), l),
            (Some(_), None) => (s, head_l(&self.large)),
            x => x,
        };
        let small_first = match (s, l) {
            (Some(a), Some(b)) => a < b,
            (Some(_), None) => true,
            (None, Some(_)) => false,
            (None, None) => return None,
        };
        if small_first {
            self.small.pop().ok().map(|(_, r)| r.record())
        } else {
            self.large.pop().ok().map(|(_, r)| r.record())
        }
    }

    /// Nothing queued.
    pub fn is_empty(&self) -> bool {
        self.small.is_empty() && self.large.is_empty()
    }

    /// The sink was dropped.
    pub fn is_abandoned(&self) -> bool {
        self.small.is_abandoned() && self.large.is_abandoned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::CycleTiming;

    fn cycle(k: u64) -> Record {
        let mut node = controller::ControlNode::new(
            controller::Controller::new(controller::ControllerConfig::default()),
            controller::NodeConfig::default(),
        );
        Record::Cycle(CycleLog {
            timing: CycleTiming::ideal(k, k, 0.1),
            out: node.cycle(k, 0.1, None),
            learning_enabled: false,
            rx_frames: 0,
        })
    }

    fn key(r: &Record) -> (char, u64) {
        match r {
            Record::Cycle(c) => ('c', c.timing.index),
            Record::Rx(f, _) => ('r', f.t_ns),
            Record::Tx(f, _) => ('t', f.t_ns),
            Record::Event(t, _) => ('e', *t),
            Record::Weights(t, ..) => ('w', *t),
        }
    }

    #[test]
    fn records_come_out_in_the_order_they_went_in() {
        let (mut sink, mut src) = channel(64, false);
        let mut want = Vec::new();
        for k in 0..3u64 {
            for j in 0..10 {
                let r = Record::Rx(Frame::new(0x100, &[1], k * 100 + j), Verdict::Accepted);
                want.push(key(&r));
                sink.push(r);
            }
            let r = cycle(k);
            want.push(key(&r));
            sink.push(r);
            let r = Record::Event(k, Event::NonFinite);
            want.push(key(&r));
            sink.push(r);
        }
        let got: Vec<_> = std::iter::from_fn(|| src.pop()).map(|r| key(&r)).collect();
        assert_eq!(got, want);
        assert!(src.is_empty());
        assert_eq!(sink.dropped(), 0);
    }

    #[test]
    fn a_full_ring_drops_and_counts_and_the_other_goes_on() {
        let (mut sink, mut src) = channel(16, false);
        // 16 small slots, 4 large ones.
        for k in 0..6 {
            sink.push(cycle(k));
        }
        for j in 0..20 {
            sink.push(Record::Tx(Frame::new(0x200, &[], j), true));
        }
        assert_eq!(sink.dropped(), 2 + 4);
        let got: Vec<_> = std::iter::from_fn(|| src.pop()).map(|r| key(&r)).collect();
        let cycles: Vec<_> = got.iter().filter(|k| k.0 == 'c').collect();
        assert_eq!(cycles, [&('c', 0), &('c', 1), &('c', 2), &('c', 3)]);
        assert_eq!(got.len(), 4 + 16);
    }

    #[test]
    fn order_holds_across_threads() {
        let (mut sink, mut src) = channel(32, true);
        let n = 20_000u64;
        let producer = std::thread::spawn(move || {
            for k in 0..n {
                // One large record in every 25, as in the loop.
                if k % 25 == 24 {
                    sink.push(Record::Weights(
                        k,
                        WeightsReason::Changed,
                        0,
                        [0.0; N_PARAMS],
                    ));
                } else {
                    sink.push(Record::Event(k, Event::NonFinite));
                }
            }
        });
        let mut next = 0u64;
        while next < n {
            match src.pop() {
                Some(Record::Weights(t, ..) | Record::Event(t, _)) => {
                    assert_eq!(t, next, "out of order");
                    next += 1;
                }
                Some(other) => panic!("unexpected {other:?}"),
                None => std::thread::yield_now(),
            }
        }
        producer.join().unwrap();
        assert!(src.is_abandoned() && src.is_empty());
    }
}
