//! Errors of encoding and decoding.

/// Why a message could not be built or a payload not accepted.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Error {
    /// The payload does not have the message's length.
    #[error("frame 0x{id:03X}: {actual} bytes, expected {expected}")]
    WrongLength {
        /// CAN ID of the message.
        id: u32,
        /// Length the DBC defines.
        expected: usize,
        /// Length received.
        actual: usize,
    },
    /// The E2E checksum does not match the payload.
    #[error("frame 0x{id:03X}: checksum 0x{received:02X}, computed 0x{computed:02X}")]
    BadChecksum {
        /// CAN ID of the message.
        id: u32,
        /// Checksum computed over the payload.
        computed: u8,
        /// Checksum found in byte 0.
        received: u8,
    },
    /// A received raw value decodes outside the DBC's physical range.
    #[error("signal {signal}: raw {raw} is outside its range")]
    OutOfRange {
        /// Signal name as in the DBC.
        signal: &'static str,
        /// Raw value received.
        raw: u64,
    },
    /// A physical value given to a constructor is NaN, infinite or outside
    /// the DBC's range.
    #[error("signal {signal}: {value} is outside [{min}, {max}]")]
    ValueOutOfRange {
        /// Signal name as in the DBC.
        signal: &'static str,
        /// The rejected physical value.
        value: f64,
        /// Lower bound, from the DBC.
        min: f64,
        /// Upper bound, from the DBC.
        max: f64,
    },
}

/// Result with this crate's [`Error`].
pub type Result<T> = core::result::Result<T, Error>;
