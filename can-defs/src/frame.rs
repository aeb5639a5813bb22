//! A raw classic CAN frame with its timestamp, as it crosses a bus.

use crate::{DLC, Message};

/// One classic CAN frame: its ID, up to 8 data bytes, the bus it crossed
/// and the time it was sent or received (ns on the clock of whoever
/// recorded it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Frame {
    /// CAN identifier (standard up to 0x7FF, extended above).
    pub id: u32,
    /// The bus, by its index in the vehicle profile (0 for felbrake's own
    /// single-bus message set).
    pub bus: u8,
    /// Number of valid bytes in `data`, 0..=8.
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; DLC],
    /// Timestamp, ns.
    pub t_ns: u64,
}

impl Frame {
    /// A frame from a payload of at most 8 bytes (longer payloads are cut).
    pub fn new(id: u32, payload: &[u8], t_ns: u64) -> Self {
        let len = payload.len().min(DLC);
        let mut data = [0u8; DLC];
        data[..len].copy_from_slice(&payload[..len]);
        Self {
            id,
            bus: 0,
            len: len as u8,
            data,
            t_ns,
        }
    }

    /// The same frame on bus `bus`.
    pub fn on_bus(self, bus: u8) -> Self {
        Self { bus, ..self }
    }

    /// The frame carrying a message.
    pub fn of<M: Message>(msg: &M, t_ns: u64) -> Self {
        Self {
            id: M::ID,
            bus: 0,
            len: DLC as u8,
            data: *msg.as_bytes(),
            t_ns,
        }
    }

    /// The valid bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(DLC as u8))]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_payloads_are_cut_and_short_ones_padded() {
        let f = Frame::new(0x123, &[1, 2, 3, 4, 5, 6, 7, 8, 9, 10], 5);
        assert_eq!(f.payload(), &[1, 2, 3, 4, 5, 6, 7, 8]);
        let f = Frame::new(0x123, &[1, 2], 5);
        assert_eq!(f.payload(), &[1, 2]);
        assert_eq!(f.data, [1, 2, 0, 0, 0, 0, 0, 0]);
        let mut f = f;
        f.len = 200;
        assert_eq!(
            f.payload().len(),
            8,
            "a corrupt length never reads past the array"
        );
    }
}
