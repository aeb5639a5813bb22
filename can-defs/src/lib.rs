//! felbrake's CAN message set, encoded and decoded with typed physical values.
//!
//! `felbrake.dbc` beside this crate is the single source of truth; this crate
//! mirrors it by hand, one struct per message, and the tests under `tests/`
//! compare every signal against golden vectors that cantools produced from
//! the same DBC (`tests/gen_vectors.py`), so the two cannot drift apart.
//!
//! Every message is 8 bytes, Intel byte order, and protected as in AUTOSAR
//! E2E profile 1 (see [`e2e`]): byte 0 is a CRC-8 SAE J1850 over the
//! message's data ID and bytes 1..7, the low nibble of byte 1 an alive
//! counter 0..14.
//!
//! Sending: build a message with its range-checked constructor, then let a
//! [`e2e::Sender`] stamp counter and checksum:
//!
//! ```
//! use can_defs::{BrakeCmd, Message, e2e::Sender};
//! let mut tx = Sender::<BrakeCmd>::new();
//! let cmd = BrakeCmd::new(true, 0.75, 100)?;
//! let bytes: [u8; 8] = tx.protect(cmd).into_bytes();
//! assert_eq!(BrakeCmd::ID, 0x220);
//! # Ok::<(), can_defs::Error>(())
//! ```
//!
//! Receiving: a [`e2e::Receiver`] tells apart a good frame, a wrong length, a
//! bad checksum, a repeated or jumped counter and a value out of range, and
//! counts each. Decoding never allocates and never panics, whatever the bytes.
//!
//! ```
//! use can_defs::{BrakeCmd, Message, e2e::{Receiver, Sender}};
//! let mut tx = Sender::<BrakeCmd>::new();
//! let mut rx = Receiver::<BrakeCmd>::new(2);
//! let frame = tx.protect(BrakeCmd::new(true, 0.5, 0)?).into_bytes();
//! let got = rx.receive(&frame).expect("fresh frame");
//! assert!((got.message.solenoid_current_a() - 0.5).abs() < 1e-9);
//! assert!(rx.receive(&frame).is_err()); // the same counter again
//! # Ok::<(), can_defs::Error>(())
//! ```
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod bus;
pub mod dbc;
pub mod e2e;
mod error;
mod frame;
pub mod integrity;
pub mod layout;
mod messages;
pub mod profile;
mod signal;
#[cfg(feature = "socketcan")]
pub mod socket;

pub use error::{Error, Result};
pub use frame::Frame;
pub use messages::{
    ALL_IDS, BrakeCmd, BrakeCtrlStatus, BrakePressure, CtrlState, DriverInput, FaultCode,
    LeadObject, WheelSpeeds,
};
pub use signal::Signal;

/// Data length of every felbrake message, in bytes.
pub const DLC: usize = 8;

/// What every felbrake message has in common.
pub trait Message: Sized + Copy + core::fmt::Debug {
    /// CAN identifier (11-bit standard frame).
    const ID: u32;
    /// Message name as in the DBC.
    const NAME: &'static str;
    /// E2E profile 1 data ID (the DBC attribute `E2E_DataID`).
    const DATA_ID: u16;
    /// Nominal send period in milliseconds (the DBC attribute `GenMsgCycleTime`).
    const PERIOD_MS: u32;
    /// The payload signals, without `CHECKSUM` and `COUNTER`.
    const SIGNALS: &'static [Signal];

    /// The raw payload.
    fn as_bytes(&self) -> &[u8; DLC];
    /// The raw payload, by value.
    fn into_bytes(self) -> [u8; DLC] {
        *self.as_bytes()
    }
    /// Wraps a payload without any check; only for the crate's own use after
    /// validation, and for the E2E layer that rewrites counter and checksum.
    #[doc(hidden)]
    fn from_bytes_unchecked(bytes: [u8; DLC]) -> Self;

    /// The E2E alive counter, 0..14 on a valid frame.
    fn counter(&self) -> u8 {
        self.as_bytes()[1] & 0x0F
    }
    /// The E2E checksum byte.
    fn checksum(&self) -> u8 {
        self.as_bytes()[0]
    }

    /// Decodes and validates a received payload: length, checksum, then the
    /// range of every signal. The counter is checked by [`e2e::Receiver`],
    /// which keeps the state this needs.
    fn decode(data: &[u8]) -> Result<Self> {
        let bytes: [u8; DLC] = data.try_into().map_err(|_| Error::WrongLength {
            id: Self::ID,
            expected: DLC,
            actual: data.len(),
        })?;
        let computed = e2e::crc8_p01(Self::DATA_ID, &bytes);
        if computed != bytes[0] {
            return Err(Error::BadChecksum {
                id: Self::ID,
                computed,
                received: bytes[0],
            });
        }
        for sig in Self::SIGNALS {
            sig.check(&bytes)?;
        }
        Ok(Self::from_bytes_unchecked(bytes))
    }
}
