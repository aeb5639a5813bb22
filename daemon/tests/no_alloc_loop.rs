//! The control loop allocates nothing once started: a counting allocator
//! counts the control thread's allocations (only that thread's) over two
//! runs of different lengths from the same start; the difference is what
//! the extra cycles allocated, and must be 0. The in-process bus (the
//! virtual car) runs in the same thread and is counted too.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use controller::{ControlNode, Controller};
use felbrake::clock::SimClock;
use felbrake::control::{LoopOptions, LoopShared, run_loop};
use felbrake::weights::Saver;
use vplant::Scenario;
use vplant::SimBus;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static ALLOCS: AtomicU64 = AtomicU64::new(0);

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations in the control thread over a run of `cycles`, the logger
/// queue drained by another thread as in the daemon.
fn allocations(cycles: u64) -> u64 {
    let sc = Scenario::builtin("step2").unwrap();
    let mut bus = SimBus::new(&sc, vplant::lockstep::CONTROL_PERIOD_NS);
    let mut clock = SimClock::new();
    let mut node = ControlNode::new(Controller::new(sc.controller), sc.node);
    let (mut sink, mut rx) = felbrake::queue::channel(1 << 16, true);
    let drain = std::thread::spawn(move || {
        let mut n = 0u64;
        loop {
            match rx.pop() {
                Some(_) => n += 1,
                None if rx.is_abandoned() && rx.is_empty() => return n,
                None => std::thread::yield_now(),
            }
        }
    });
    let opts = LoopOptions {
        period_ns: 100_000_000,
        max_frames_per_cycle: 512,
        weights_change: 0.05,
        max_cycles: Some(cycles),
    };
    let shared = LoopShared::default();
    // The weights' saver on its own thread, offered snapshots as they move.
    let dir = tempfile::tempdir().unwrap();
    let (saver, mut weights) = Saver::spawn(dir.path().join("w.json")).unwrap();
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    let report = run_loop(
        &mut bus,
        &mut clock,
        &mut node,
        &mut sink,
        Some(&mut weights),
        &opts,
        &shared,
    );
    COUNTING.with(|c| c.set(false));
    let n = ALLOCS.load(Ordering::SeqCst);
    drop(sink);
    let _ = saver.finish();
    assert!(drain.join().unwrap() > cycles);
    assert_eq!(report.cycles, cycles);
    n
}

#[test]
fn the_loop_allocates_nothing_per_cycle() {
    let short = allocations(20);
    let long = allocations(220);
    let per_cycle = (long as f64 - short as f64) / 200.0;
    println!(
        "allocations in the control thread: {short} over 20 cycles (start-up), {long} over 220; per cycle after start-up: {per_cycle}"
    );
    assert!(
        short > 0,
        "the counter counts (the histograms are allocated at start)"
    );
    assert_eq!(long, short, "cycles 21..220 allocated");
}
