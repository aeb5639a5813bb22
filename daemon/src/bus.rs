//! The control loop's CAN buses on the car: a SocketCAN raw socket per
//! interface ([`SocketBus`]), and the vehicle profile's buses together
//! ([`MultiBus`]: each frame stamped with its bus, each command sent on
//! its own). The trait they implement, [`CanBus`], is can-defs'; the lab's
//! in-process car (vplant's `SimBus`) implements it too.
//!
//! It does not allocate once running. It reopens the interface after it
//! went away through a helper thread, so that the control thread never
//! blocks on it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use can_defs::socket::{from_socketcan, to_socketcan};
use can_defs::{FaultCode, Frame};
use socketcan::{CanFilter, CanFrame, CanSocket, Socket, SocketOptions};

pub use can_defs::bus::{CanBus, InProcessBus, NoBus, Recv};

// Error classes of linux/can/error.h.
const CAN_ERR_CRTL: u32 = 0x0000_0004;
const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
const CAN_ERR_RESTARTED: u32 = 0x0000_0100;

// Flags and masks of linux/can.h.
const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_SFF_MASK: u32 = 0x0000_07FF;
const CAN_EFF_MASK: u32 = 0x1FFF_FFFF;

/// The kernel filter that passes frames of identifier `id` (standard up
/// to 0x7FF, extended above).
fn filter_of(id: u32) -> CanFilter {
    if id <= CAN_SFF_MASK {
        CanFilter::new(id, CAN_SFF_MASK)
    } else {
        CanFilter::new(id | CAN_EFF_FLAG, CAN_EFF_MASK | CAN_EFF_FLAG)
    }
}

/// Opens a raw CAN socket for felbrake: non-blocking, kernel filters for
/// the IDs it reads there (`ids`), error frames on (bus-off, controller
/// problems, restarts), receive timestamps.
pub fn open_socket(iface: &str, ids: &[u32]) -> std::io::Result<CanSocket> {
    let s = CanSocket::open(iface)?;
    s.set_nonblocking(true)?;
    let filters: Vec<CanFilter> = ids.iter().map(|&id| filter_of(id)).collect();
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
    /// The bus on `iface`, reading frames of `ids`, opened now; a helper
    /// thread reopens it every `reopen_every` while the control thread
    /// asks for it.
    pub fn open(iface: &str, ids: &[u32], reopen_every: Duration) -> std::io::Result<Self> {
        let sock = open_socket(iface, ids)?;
        let ids = ids.to_vec();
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
                        && let Ok(sock) = open_socket(&name, &ids)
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

/// The buses of a vehicle profile, each on its own socket: a frame read is
/// stamped with its bus's index, a frame sent goes out on the bus it names.
/// The buses are read in turn, one frame each, so that a busy one cannot
/// starve the others within a cycle's frame budget.
#[derive(Debug)]
pub struct MultiBus {
    buses: Vec<SocketBus>,
    next: usize,
    actuator: usize,
}

impl MultiBus {
    /// `buses` in the profile's order; `actuator` the index of the one
    /// felbrake sends its command on, whose faults are the loop's.
    pub fn new(buses: Vec<SocketBus>, actuator: u8) -> Self {
        Self {
            buses,
            next: 0,
            actuator: usize::from(actuator),
        }
    }
}

impl CanBus for MultiBus {
    fn recv(&mut self, now_ns: u64, wall_ns: u64) -> Recv {
        let n = self.buses.len();
        for _ in 0..n {
            let k = self.next;
            self.next = (k + 1) % n;
            match self.buses[k].recv(now_ns, wall_ns) {
                // The index fits: a profile has at most MAX_BUSES buses.
                Recv::Frame(f) => return Recv::Frame(f.on_bus(k as u8)),
                Recv::Empty => {}
                other => return other,
            }
        }
        Recv::Empty
    }

    fn send(&mut self, f: &Frame) -> Result<(), i32> {
        match self.buses.get_mut(usize::from(f.bus)) {
            Some(b) => b.send(f),
            None => Err(libc::ENODEV),
        }
    }

    fn fault(&self) -> Option<FaultCode> {
        self.buses.get(self.actuator).and_then(CanBus::fault)
    }

    fn buses(&self) -> usize {
        self.buses.len()
    }

    fn fault_of(&self, bus: usize) -> Option<FaultCode> {
        self.buses.get(bus).and_then(CanBus::fault)
    }

    fn maintain(&mut self, now_ns: u64) {
        for b in &mut self.buses {
            b.maintain(now_ns);
        }
    }
}
