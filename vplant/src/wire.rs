//! The wire between the nodes of the lockstep simulation: frames in flight,
//! delivered in time order, with loss, delay and corruption injected as the
//! scenario says.

use can_defs::Frame;

use crate::rng::Rng;
use crate::scenario::{FaultKind, FaultSpec};

/// Time a frame takes on the wire (8 bytes at 500 kbit/s with stuffing), ns.
pub const WIRE_NS: u64 = 250_000;

/// Frames in flight towards one node.
#[derive(Debug, Clone, Default)]
pub struct Wire {
    in_flight: Vec<(u64, u64, Frame)>,
    seq: u64,
}

impl Wire {
    /// An empty wire with room for `capacity` frames before it grows.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            in_flight: Vec::with_capacity(capacity),
            seq: 0,
        }
    }

    /// Puts a frame on the wire, to arrive at `deliver_ns`.
    pub fn send(&mut self, frame: Frame, deliver_ns: u64) {
        self.in_flight.push((deliver_ns, self.seq, frame));
        self.seq += 1;
    }

    /// Moves every frame due by `now_ns` into `out`, in arrival order, each
    /// stamped with its arrival time.
    pub fn deliver(&mut self, now_ns: u64, out: &mut Vec<Frame>) {
        self.in_flight.sort_by_key(|(t, s, _)| (*t, *s));
        let due = self.in_flight.partition_point(|(t, _, _)| *t <= now_ns);
        out.extend(self.in_flight.drain(..due).map(|(t, _, mut f)| {
            f.t_ns = t;
            f
        }));
    }

    /// Frames still in flight.
    pub fn len(&self) -> usize {
        self.in_flight.len()
    }

    /// Nothing in flight.
    pub fn is_empty(&self) -> bool {
        self.in_flight.is_empty()
    }
}

/// Counts of what the wire did to frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WireStats {
    /// Frames lost.
    pub lost: u64,
    /// Frames delayed.
    pub delayed: u64,
    /// Frames whose checksum was corrupted.
    pub corrupted: u64,
}

/// Loss, delay and checksum corruption on the wire.
#[derive(Debug, Clone)]
pub struct WireFaults {
    specs: Vec<FaultSpec>,
    rng: Rng,
    stats: WireStats,
}

impl WireFaults {
    /// The wire-level faults of a scenario.
    pub fn new(specs: &[FaultSpec], rng: Rng) -> Self {
        Self {
            specs: specs
                .iter()
                .filter(|f| {
                    matches!(
                        f.kind,
                        FaultKind::FrameLoss | FaultKind::Delay | FaultKind::CorruptChecksum
                    )
                })
                .copied()
                .collect(),
            rng,
            stats: WireStats::default(),
        }
    }

    /// What happened so far.
    pub fn stats(&self) -> WireStats {
        self.stats
    }

    /// Applies the faults active at `t_s` to `frame`: `None` if lost, else
    /// the frame (perhaps corrupted) and its extra delay, ns.
    pub fn apply(&mut self, t_s: f64, mut frame: Frame) -> Option<(Frame, u64)> {
        let mut delay_ns = 0u64;
        for f in &self.specs {
            if !f.active(t_s) || !f.hits(frame.id) || !self.rng.chance(f.probability) {
                continue;
            }
            match f.kind {
                FaultKind::FrameLoss => {
                    self.stats.lost += 1;
                    return None;
                }
                FaultKind::Delay => {
                    self.stats.delayed += 1;
                    delay_ns = delay_ns.saturating_add((f.delay_ms * 1e6) as u64);
                }
                FaultKind::CorruptChecksum => {
                    self.stats.corrupted += 1;
                    frame.data[0] ^= 0x5A;
                }
                _ => {}
            }
        }
        Some((frame, delay_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delivers_in_time_order_and_keeps_send_order_on_ties() {
        let mut w = Wire::default();
        w.send(Frame::new(1, &[1], 0), 30);
        w.send(Frame::new(2, &[2], 0), 10);
        w.send(Frame::new(3, &[3], 0), 10);
        let mut out = Vec::new();
        w.deliver(5, &mut out);
        assert!(out.is_empty());
        w.deliver(10, &mut out);
        assert_eq!(out.iter().map(|f| f.id).collect::<Vec<_>>(), vec![2, 3]);
        assert_eq!(out[0].t_ns, 10);
        w.deliver(100, &mut out);
        assert_eq!(out.len(), 3);
        assert!(w.is_empty());
    }

    #[test]
    fn loss_delay_and_corruption() {
        let spec = |kind, p| FaultSpec {
            kind,
            message: None,
            from_s: 1.0,
            to_s: 2.0,
            probability: p,
            delay_ms: 20.0,
            efficiency: 0.0,
            offset_m: 0.0,
        };
        let mut all = WireFaults::new(&[spec(FaultKind::FrameLoss, 1.0)], Rng::new(1, 9));
        let f = Frame::new(0x1A0, &[0; 8], 0);
        assert!(all.apply(0.5, f).is_some(), "not yet active");
        assert!(all.apply(1.5, f).is_none());
        let mut half = WireFaults::new(&[spec(FaultKind::FrameLoss, 0.3)], Rng::new(1, 9));
        let kept = (0..1000).filter(|_| half.apply(1.5, f).is_some()).count();
        assert!((620..780).contains(&kept), "{kept}");
        let mut d = WireFaults::new(
            &[
                spec(FaultKind::Delay, 1.0),
                spec(FaultKind::CorruptChecksum, 1.0),
            ],
            Rng::new(1, 9),
        );
        let (g, delay) = d.apply(1.5, f).unwrap();
        assert_eq!(delay, 20_000_000);
        assert_ne!(g.data[0], f.data[0]);
        assert_eq!(
            d.stats(),
            WireStats {
                lost: 0,
                delayed: 1,
                corrupted: 1
            }
        );
    }
}
