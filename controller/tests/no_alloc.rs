//! `Controller::step` never allocates, in any state or path: a counting
//! global allocator watches a run through every state. Only this test's
//! thread is counted: the test harness's own thread allocates when it likes
//! (seen once in CI: 4 allocations, none of them the controller's).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use controller::{
    Controller, ControllerConfig, CtrlState, DriverInputs, FaultCode, Inputs, LeadInput, Network,
};

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

fn armed() -> bool {
    ARMED.try_with(Cell::get).unwrap_or(false)
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if armed() {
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
        if armed() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn inputs(v: f64, dist: f64) -> Inputs {
    Inputs {
        wheel_speeds_mps: Some([v; 4]),
        lead: Some(LeadInput {
            valid: true,
            dist_m: dist,
            v_rel_mps: -v,
            wheel_mps: None,
            age_s: 0.0,
        }),
        driver: Some(DriverInputs {
            armed: true,
            ..Default::default()
        }),
        ..Default::default()
    }
}

#[test]
fn step_never_allocates() {
    let v0 = 30.0 / 3.6;
    let mut c = Controller::new(ControllerConfig::default());
    let mut nan_net = Network::random(2);
    nan_net.w2[0] = f64::NAN;
    let mut c_nan = Controller::with_network(ControllerConfig::default(), nan_net);
    let mut states = [false; 5];
    let mut stale = inputs(v0, 43.0);
    stale.wheel_speeds_mps = None;
    let mut bus_off = inputs(v0, 43.0);
    bus_off.io_fault = Some(FaultCode::BusOff);
    let mut weird = inputs(f64::NAN, f64::INFINITY);
    weird.driver = Some(DriverInputs {
        armed: true,
        brake_pedal: false,
        accel_pedal_pct: f64::NAN,
    });
    let updates_before = c.updates();

    ARMED.set(true);
    let mut t = 0.0;
    let mut pos = 0.0;
    for _ in 0..200 {
        // Track the pattern with a lag so that feedback and learning are
        // busy; the radar sees the gap close as the car moves.
        let v = c.pattern().map_or(v0, |p| p.at(t - 0.3).v_mps);
        let o = c.step(&inputs(v, 43.0 - pos), 0.1);
        pos += v * 0.1;
        if o.state == CtrlState::Braking {
            t += 0.1;
        }
        states[o.state as usize] = true;
        let _ = c_nan.step(&inputs(v0 + 0.5, 43.0), 0.1);
    }
    for inp in [&stale, &bus_off, &weird] {
        let o = c.step(inp, 0.1);
        states[o.state as usize] = true;
    }
    let updates_after = c.updates();
    c.reset();
    c.step(&inputs(v0, 8.0), 0.1);
    c.step(&inputs(v0, 8.0), 0.1); // infeasible
    ARMED.set(false);

    assert_eq!(ALLOCS.load(Ordering::SeqCst), 0, "allocations inside step");
    assert_eq!(
        states,
        [false, true, true, true, true],
        "Armed, Braking, Holding, Fault visited"
    );
    assert!(updates_after > updates_before, "learning ran");
}
