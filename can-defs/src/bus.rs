//! What a control loop needs of a CAN bus, whatever carries the frames: a
//! SocketCAN socket on the car (felbrake's `SocketBus`), or the virtual
//! vehicle in the same process (vplant's `SimBus`, in the lab).

use crate::{FaultCode, Frame};

/// One receive attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recv {
    /// A data frame, stamped on the loop's monotonic clock.
    Frame(Frame),
    /// A CAN error frame (class bits of the CAN ID).
    Error(u32),
    /// Nothing waiting.
    Empty,
}

/// What the control loop needs of a bus. Implementations never block and,
/// once running, never allocate.
pub trait CanBus {
    /// Takes the next waiting frame without blocking. `now_ns` and
    /// `wall_ns` are the loop's clocks, to convert receive timestamps.
    fn recv(&mut self, now_ns: u64, wall_ns: u64) -> Recv;
    /// Sends a frame without blocking; the errno on failure.
    fn send(&mut self, f: &Frame) -> Result<(), i32>;
    /// A fault of the bus itself, if any (bus-off, interface down): of the
    /// actuator's bus, where felbrake sends its command.
    fn fault(&self) -> Option<FaultCode>;
    /// The buses it carries (the vehicle profile's), at least one.
    fn buses(&self) -> usize {
        1
    }
    /// A fault of bus `bus` itself (the profile's numbering), if any.
    fn fault_of(&self, bus: usize) -> Option<FaultCode> {
        if bus == 0 { self.fault() } else { None }
    }
    /// Housekeeping once per cycle (reopening).
    fn maintain(&mut self, _now_ns: u64) {}
}

/// A bus in the control loop's own process (the lab's virtual car), and
/// what the run's log says of it.
pub trait InProcessBus: CanBus {
    /// Its name in the log's `bus` metadata (`sim:step2`).
    fn log_name(&self) -> String;
    /// More metadata for the run's log (the scenario, as TOML).
    fn log_metadata(&self) -> Vec<(String, String)> {
        Vec::new()
    }
    /// On simulated time, where the loop's clock starts: the bus's own
    /// time of the first cycle, so that the two clocks agree.
    fn sim_start_ns(&self) -> u64 {
        0
    }
}

/// No bus at all: the type of a choice that cannot be made (the ECU
/// program has SocketCAN only, and no in-process car).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoBus {}

impl CanBus for NoBus {
    fn recv(&mut self, _now_ns: u64, _wall_ns: u64) -> Recv {
        match *self {}
    }
    fn send(&mut self, _f: &Frame) -> Result<(), i32> {
        match *self {}
    }
    fn fault(&self) -> Option<FaultCode> {
        match *self {}
    }
}

impl InProcessBus for NoBus {
    fn log_name(&self) -> String {
        match *self {}
    }
}
