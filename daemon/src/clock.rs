//! Clocks for the control loop: the real CLOCK_MONOTONIC with absolute
//! `clock_nanosleep`, and a simulated one that jumps to each deadline.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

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

fn gettime(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write to.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64).saturating_mul(1_000_000_000) + ts.tv_nsec as u64
}

/// CLOCK_MONOTONIC, sleeping on absolute deadlines (TIMER_ABSTIME), so that
/// the period does not drift with the time the cycle takes.
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        gettime(libc::CLOCK_MONOTONIC)
    }
    fn wall_ns(&self) -> u64 {
        gettime(libc::CLOCK_REALTIME)
    }
    fn sleep_until(&mut self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: `ts` is a valid timespec; a null remainder is allowed
            // with TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            // Interrupted by a signal: sleep again towards the same deadline.
            if rc != libc::EINTR {
                break;
            }
        }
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
