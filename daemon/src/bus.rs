//! The control loop's CAN bus on the car: a SocketCAN raw socket
//! ([`SocketBus`]). The trait it implements, [`CanBus`], is can-defs'; the
//! lab's in-process car (vplant's `SimBus`) implements it too.
//!
//! It does not allocate once running. It reopens the interface after it
//! went away through a helper thread, so that the control thread never
//! blocks on it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use can_defs::socket::{from_socketcan, to_socketcan};
use can_defs::{BrakePressure, DriverInput, FaultCode, Frame, LeadObject, Message, WheelSpeeds};
use socketcan::{CanFilter, CanFrame, CanSocket, Socket, SocketOptions};

pub use can_defs::bus::{CanBus, InProcessBus, NoBus, Recv};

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
