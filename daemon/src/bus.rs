//! The control loop's CAN bus: a SocketCAN raw socket, or the in-process
//! bus of the lockstep simulation (the virtual vehicle stepped on the
//! loop's own clock).
//!
//! Neither allocates once running. The socket bus reopens the interface
//! after it went away through a helper thread, so that the control thread
//! never blocks on it.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use can_defs::socket::{from_socketcan, to_socketcan};
use can_defs::{
    BrakeCmd, BrakeCtrlStatus, BrakePressure, DriverInput, FaultCode, Frame, LeadObject, Message,
    WheelSpeeds,
};
use socketcan::{CanFilter, CanFrame, CanSocket, Socket, SocketOptions};
use vplant::rng::Rng;
use vplant::wire::{WIRE_NS, Wire, WireFaults};
use vplant::{Scenario, Truth, VehicleEcu};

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

/// What the control loop needs of a bus.
pub trait CanBus {
    /// Takes the next waiting frame without blocking. `now_ns` and
    /// `wall_ns` are the loop's clocks, to convert receive timestamps.
    fn recv(&mut self, now_ns: u64, wall_ns: u64) -> Recv;
    /// Sends a frame without blocking; the errno on failure.
    fn send(&mut self, f: &Frame) -> Result<(), i32>;
    /// A fault of the bus itself, if any (bus-off, interface down).
    fn fault(&self) -> Option<FaultCode>;
    /// Housekeeping once per cycle (reopening).
    fn maintain(&mut self, _now_ns: u64) {}
}

// Error classes of linux/can/error.h.
const CAN_ERR_CRTL: u32 = 0x0000_0004;
const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
const CAN_ERR_RESTARTED: u32 = 0x0000_0100;

/// The IDs felbrake reads, for the kernel filter.
pub const RX_IDS: [u32; 4] = [
    WheelSpeeds::ID,
    LeadObject::ID,
    BrakePressure::ID,
    DriverInput::ID,
];

/// Opens a raw CAN socket for felbrake: non-blocking, kernel filters for
/// the IDs it reads, error frames on (bus-off, controller problems,
/// restarts), receive timestamps.
pub fn open_socket(iface: &str) -> std::io::Result<CanSocket> {
    let s = CanSocket::open(iface)?;
    s.set_nonblocking(true)?;
    let filters: Vec<CanFilter> = RX_IDS.iter().map(|&id| CanFilter::new(id, 0x7FF)).collect();
    s.set_filters(&filters)?;
    s.set_error_filter(CAN_ERR_CRTL | CAN_ERR_BUSOFF | CAN_ERR_RESTARTED)?;
    s.set_recv_timestamp(true)?;
    Ok(s)
}

struct Reopener {
    wanted: Arc<AtomicBool>,
    ready: rtrb::Consumer<CanSocket>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Reopener {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A SocketCAN raw socket.
pub struct SocketBus {
    sock: Option<CanSocket>,
    down: bool,
    bus_off: bool,
    reopen: Reopener,
    /// Frames that could not be sent, by errno, for the summary.
    pub send_errors: u64,
}

impl std::fmt::Debug for SocketBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketBus")
            .field("open", &self.sock.is_some())
            .field("down", &self.down)
            .field("bus_off", &self.bus_off)
            .finish()
    }
}

impl SocketBus {
    /// The bus on `iface`, opened now; a helper thread reopens it every
    /// `reopen_every` while the control thread asks for it.
    pub fn open(iface: &str, reopen_every: Duration) -> std::io::Result<Self> {
        let sock = open_socket(iface)?;
        let wanted = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let (mut tx, rx) = rtrb::RingBuffer::new(1);
        let (w, s, name) = (Arc::clone(&wanted), Arc::clone(&stop), iface.to_string());
        let thread = std::thread::Builder::new()
            .name("felbrake-reopen".into())
            .stack_size(128 * 1024)
            .spawn(move || {
                while !s.load(Ordering::Acquire) {
                    std::thread::sleep(reopen_every);
                    if w.load(Ordering::Acquire)
                        && tx.slots() > 0
                        && let Ok(sock) = open_socket(&name)
                    {
                        w.store(false, Ordering::Release);
                        let _ = tx.push(sock);
                    }
                }
            })?;
        Ok(Self {
            sock: Some(sock),
            down: false,
            bus_off: false,
            reopen: Reopener {
                wanted,
                ready: rx,
                stop,
                thread: Some(thread),
            },
            send_errors: 0,
        })
    }

    fn lost(&mut self) {
        self.down = true;
        self.reopen.wanted.store(true, Ordering::Release);
    }
}

fn errno_of(e: &std::io::Error) -> i32 {
    e.raw_os_error().unwrap_or(libc::EIO)
}

impl CanBus for SocketBus {
    fn recv(&mut self, now_ns: u64, wall_ns: u64) -> Recv {
        let Some(sock) = self.sock.as_ref() else {
            return Recv::Empty;
        };
        match sock.read_frame_with_timestamp() {
            Ok((cf, ts)) => {
                // The kernel stamps with the wall clock; move it onto the
                // monotonic clock by the age it gives.
                let ts_ns = ts
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(wall_ns, |d| d.as_nanos() as u64);
                let t = now_ns.saturating_sub(wall_ns.saturating_sub(ts_ns));
                match cf {
                    CanFrame::Error(e) => {
                        let bits = e.error_bits();
                        if bits & CAN_ERR_BUSOFF != 0 {
                            self.bus_off = true;
                        }
                        if bits & CAN_ERR_RESTARTED != 0 {
                            self.bus_off = false;
                        }
                        Recv::Error(bits)
                    }
                    other => match from_socketcan(&other, t) {
                        Some(f) => {
                            self.bus_off = false;
                            Recv::Frame(f)
                        }
                        None => Recv::Empty,
                    },
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Recv::Empty,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Recv::Empty,
            Err(_) => {
                self.lost();
                Recv::Empty
            }
        }
    }

    fn send(&mut self, f: &Frame) -> Result<(), i32> {
        let Some(sock) = self.sock.as_ref() else {
            return Err(libc::ENODEV);
        };
        let Some(cf) = to_socketcan(f) else {
            return Err(libc::EINVAL);
        };
        match sock.write_frame(&cf) {
            Ok(()) => {
                self.down = false;
                Ok(())
            }
            Err(e) => {
                self.send_errors += 1;
                let errno = errno_of(&e);
                // A full queue is congestion, not a lost interface.
                if errno != libc::ENOBUFS && errno != libc::EAGAIN {
                    self.lost();
                }
                Err(errno)
            }
        }
    }

    fn fault(&self) -> Option<FaultCode> {
        if self.down {
            Some(FaultCode::InterfaceDown)
        } else if self.bus_off {
            Some(FaultCode::BusOff)
        } else {
            None
        }
    }

    fn maintain(&mut self, _now_ns: u64) {
        if let Ok(s) = self.reopen.ready.pop() {
            self.sock = Some(s);
        }
    }
}

/// The in-process bus: the scenario's virtual vehicle, stepped up to the
/// loop's clock whenever the loop reads, with the scenario's wire faults.
/// The vehicle's time 0 is the loop's time at the first read.
#[derive(Debug)]
pub struct SimBus {
    ecu: VehicleEcu,
    origin: Option<u64>,
    last_now: u64,
    to_ctrl: Wire,
    to_plant: Wire,
    faults: WireFaults,
    inbox: VecDeque<Frame>,
    scratch: Vec<Frame>,
    truth: Arc<TruthCell>,
}

/// The latest ground truth of the in-process bus, readable from another
/// thread without locks.
#[derive(Debug, Default)]
pub struct TruthCell {
    v_mps: AtomicU64,
    gap_m: AtomicU64,
    t_ns: AtomicU64,
}

impl TruthCell {
    fn store(&self, t: &Truth, t_ns: u64) {
        self.v_mps.store(t.v_mps.to_bits(), Ordering::Relaxed);
        self.gap_m.store(t.gap_m.to_bits(), Ordering::Relaxed);
        self.t_ns.store(t_ns, Ordering::Release);
    }
    /// Speed, m/s.
    pub fn v_mps(&self) -> f64 {
        f64::from_bits(self.v_mps.load(Ordering::Relaxed))
    }
    /// Gap to the lead vehicle, m.
    pub fn gap_m(&self) -> f64 {
        f64::from_bits(self.gap_m.load(Ordering::Relaxed))
    }
    /// Simulated time, ns.
    pub fn t_ns(&self) -> u64 {
        self.t_ns.load(Ordering::Acquire)
    }
}

impl SimBus {
    /// The scenario's car on a bus that follows the loop's clock.
    pub fn new(sc: &Scenario) -> Self {
        Self {
            ecu: VehicleEcu::new(sc),
            origin: None,
            last_now: 0,
            to_ctrl: Wire::with_capacity(256),
            to_plant: Wire::with_capacity(16),
            faults: WireFaults::new(&sc.faults, Rng::new(sc.seed, 2)),
            inbox: VecDeque::with_capacity(256),
            scratch: Vec::with_capacity(256),
            truth: Arc::new(TruthCell::default()),
        }
    }

    /// The latest ground truth, shared.
    pub fn truth(&self) -> Arc<TruthCell> {
        Arc::clone(&self.truth)
    }

    /// Steps the car up to the loop's time `now_ns`.
    fn advance(&mut self, now_ns: u64) {
        let origin = *self.origin.get_or_insert(now_ns);
        self.last_now = now_ns;
        let target = now_ns.saturating_sub(origin);
        while self.ecu.t_ns() + self.ecu.step_ns() <= target {
            self.scratch.clear();
            self.to_plant.deliver(self.ecu.t_ns(), &mut self.scratch);
            for f in &self.scratch {
                self.ecu.on_frame(f);
            }
            let (faults, wire) = (&mut self.faults, &mut self.to_ctrl);
            self.ecu.step(|f| {
                if let Some((f, delay)) = faults.apply(f.t_ns as f64 * 1e-9, f) {
                    wire.send(f, f.t_ns + WIRE_NS + delay);
                }
            });
        }
        self.truth.store(&self.ecu.truth(), self.ecu.t_ns());
        self.scratch.clear();
        self.to_ctrl.deliver(target, &mut self.scratch);
        self.inbox.extend(self.scratch.drain(..).map(|mut f| {
            f.t_ns += origin;
            f
        }));
    }
}

impl CanBus for SimBus {
    fn recv(&mut self, now_ns: u64, _wall_ns: u64) -> Recv {
        if self.inbox.is_empty() {
            self.advance(now_ns);
        }
        self.inbox.pop_front().map_or(Recv::Empty, Recv::Frame)
    }

    fn send(&mut self, f: &Frame) -> Result<(), i32> {
        if f.id == BrakeCmd::ID || f.id == BrakeCtrlStatus::ID {
            let t = self
                .last_now
                .saturating_sub(self.origin.unwrap_or(self.last_now));
            if let Some((f, delay)) = self.faults.apply(t as f64 * 1e-9, *f) {
                self.to_plant.send(f, t + WIRE_NS + delay);
            }
        }
        Ok(())
    }

    fn fault(&self) -> Option<FaultCode> {
        None
    }
}
