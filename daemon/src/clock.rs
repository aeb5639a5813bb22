//! Clocks for the control loop: the real CLOCK_MONOTONIC with absolute
//! `clock_nanosleep`, and a simulated one that jumps to each deadline.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

/// Where the control loop gets its time and its sleep.
pub trait Clock {
    /// Monotonic time, ns.
    fn now_ns(&self) -> u64;
    /// Wall-clock time, ns since the Unix epoch.
    fn wall_ns(&self) -> u64;
    /// Sleeps until the monotonic time `deadline_ns` (returns at once if
    /// it has passed).
    fn sleep_until(&mut self, deadline_ns: u64);
}

fn gettime(clock: ClockId) -> u64 {
    match clock_gettime(clock) {
        Ok(ts) => (ts.tv_sec() as u64)
            .saturating_mul(1_000_000_000)
            .saturating_add(ts.tv_nsec() as u64),
        Err(_) => 0,
    }
}

/// CLOCK_MONOTONIC, sleeping on absolute deadlines (TIMER_ABSTIME), so that
/// the period does not drift with the time the cycle takes.
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        gettime(ClockId::CLOCK_MONOTONIC)
    }
    fn wall_ns(&self) -> u64 {
        gettime(ClockId::CLOCK_REALTIME)
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        let ts = TimeSpec::new(
            (deadline_ns / 1_000_000_000) as libc::time_t,
            (deadline_ns % 1_000_000_000) as libc::c_long,
        );
        // Interrupted by a signal: sleep again towards the same deadline.
        while let Err(nix::errno::Errno::EINTR) = clock_nanosleep(
            ClockId::CLOCK_MONOTONIC,
            ClockNanosleepFlags::TIMER_ABSTIME,
            &ts,
        ) {}
    }
}

/// Simulated time shared with the in-process bus: sleeping jumps to the
/// deadline at once.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    now: Arc<AtomicU64>,
}

/// Wall time of the simulation's monotonic 0: 2026-01-01T00:00:00Z.
pub const SIM_EPOCH_WALL_NS: u64 = 1_767_225_600_000_000_000;

impl SimClock {
    /// A clock at 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// A clock at `ns`.
    pub fn at(ns: u64) -> Self {
        Self {
            now: Arc::new(AtomicU64::new(ns)),
        }
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now.load(Ordering::Acquire)
    }
    fn wall_ns(&self) -> u64 {
        SIM_EPOCH_WALL_NS + self.now_ns()
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        self.now.fetch_max(deadline_ns, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_sleeps_to_an_absolute_deadline() {
        let mut c = MonotonicClock;
        let t0 = c.now_ns();
        c.sleep_until(t0 + 2_000_000);
        assert!(c.now_ns() >= t0 + 2_000_000);
        assert!(c.wall_ns() > 1_600_000_000_000_000_000);
        // A deadline in the past returns at once.
        let t1 = c.now_ns();
        c.sleep_until(t1.saturating_sub(1_000_000));
    }

    #[test]
    fn sim_clock_jumps() {
        let mut c = SimClock::new();
        c.sleep_until(100);
        assert_eq!(c.now_ns(), 100);
        c.sleep_until(50);
        assert_eq!(c.now_ns(), 100, "never backwards");
    }
}
