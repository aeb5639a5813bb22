//! AUTOSAR E2E profile 1 protection: CRC-8 SAE J1850 and the alive counter.
//!
//! Layout used by every felbrake message: the checksum is byte 0, the counter
//! the low nibble of byte 1 (profile 1 with `CRCOffset` 0, `CounterOffset` 8)
//! and the data ID is included as both bytes (`E2E_P01_DATAID_BOTH`, low byte
//! first).
//!
//! The CRC is SAE J1850's polynomial 0x1D, but E2E_P01 chains the library's
//! `Crc_CalculateCRC8` (start 0xFF, final XOR 0xFF) with a start value of
//! 0xFF and XORs the result once more, so the register starts at 0x00 and
//! there is no final XOR.
//!
//! The counter counts 0..14 and wraps to 0; 15 never appears on a valid frame.

use core::marker::PhantomData;

use crate::error::Error;
use crate::integrity::{CounterError, CounterState};
use crate::{DLC, Message};

/// Largest valid counter value.
pub const COUNTER_MAX: u8 = 14;
const COUNTER_MODULUS: u8 = COUNTER_MAX + 1;

pub use crate::integrity::crc8_update;

/// The E2E profile 1 checksum of a payload: over the data ID (low byte, then
/// high byte) and every byte but the checksum byte 0.
pub fn crc8_p01(data_id: u16, payload: &[u8; DLC]) -> u8 {
    crate::integrity::e2e_p01(data_id, payload)
}

/// Stamps counter and checksum on outgoing messages of one type.
#[derive(Debug, Clone)]
pub struct Sender<M> {
    counter: u8,
    _msg: PhantomData<M>,
}

impl<M: Message> Default for Sender<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<M: Message> Sender<M> {
    /// A sender whose first frame carries counter 0.
    pub fn new() -> Self {
        Self::starting_at(0)
    }

    /// A sender whose first frame carries `counter` (taken modulo 15).
    pub fn starting_at(counter: u8) -> Self {
        Self {
            counter: counter % COUNTER_MODULUS,
            _msg: PhantomData,
        }
    }

    /// The counter the next frame will carry.
    pub fn next_counter(&self) -> u8 {
        self.counter
    }

    /// Writes the next counter and the checksum into `msg` and advances.
    pub fn protect(&mut self, msg: M) -> M {
        let out = stamp(msg, self.counter);
        self.counter = (self.counter + 1) % COUNTER_MODULUS;
        out
    }
}

/// Writes `counter` (low nibble of byte 1) and the matching checksum.
/// Exposed for fault injection (stuck counters) and for tests; ordinary
/// senders use [`Sender`].
pub fn stamp<M: Message>(msg: M, counter: u8) -> M {
    let mut bytes = msg.into_bytes();
    bytes[1] = (bytes[1] & 0xF0) | (counter & 0x0F);
    bytes[0] = crc8_p01(M::DATA_ID, &bytes);
    M::from_bytes_unchecked(bytes)
}

/// Why a received frame was rejected.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RxError {
    /// Wrong length, bad checksum or a value out of range.
    #[error(transparent)]
    Frame(#[from] Error),
    /// The same counter as the last accepted frame: a stale or repeated frame.
    #[error("counter {counter} repeated")]
    CounterRepeated {
        /// The repeated counter.
        counter: u8,
    },
    /// The counter advanced by more than the allowed delta, or is 15.
    #[error("counter jumped from {last} to {counter}")]
    CounterJumped {
        /// Counter of the last accepted frame.
        last: u8,
        /// Counter received.
        counter: u8,
    },
}

/// The class of a receive outcome, for counting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RxKind {
    /// Accepted.
    Ok,
    /// Wrong data length.
    WrongLength,
    /// Checksum mismatch.
    BadChecksum,
    /// Counter repeated.
    CounterRepeated,
    /// Counter jumped.
    CounterJumped,
    /// A signal outside its range.
    OutOfRange,
    /// Valid on the wire, but its values contradict each other or what the
    /// receiver accepted before (found by the receiver's user, see
    /// [`Receiver::reject_implausible`]).
    Implausible,
    /// Valid on the wire, but the frame marks its own value unusable: a
    /// fault or "not available" flag of the sender's (a wheel speed
    /// sensor's fault bit).
    Faulted,
}

impl From<CounterError> for RxError {
    fn from(e: CounterError) -> Self {
        match e {
            CounterError::Repeated { counter } => Self::CounterRepeated { counter },
            CounterError::Jumped { last, counter } => Self::CounterJumped { last, counter },
        }
    }
}

impl RxError {
    /// The class of this error.
    pub fn kind(&self) -> RxKind {
        match self {
            RxError::Frame(Error::WrongLength { .. }) => RxKind::WrongLength,
            RxError::Frame(Error::BadChecksum { .. }) => RxKind::BadChecksum,
            RxError::Frame(Error::OutOfRange { .. } | Error::ValueOutOfRange { .. }) => {
                RxKind::OutOfRange
            }
            RxError::CounterRepeated { .. } => RxKind::CounterRepeated,
            RxError::CounterJumped { .. } => RxKind::CounterJumped,
        }
    }
}

/// Counts of receive outcomes for one message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RxStats {
    /// Frames accepted.
    pub ok: u64,
    /// Frames missed between accepted frames, from counter gaps.
    pub lost: u64,
    /// Frames of the wrong length.
    pub wrong_length: u64,
    /// Frames with a bad checksum.
    pub bad_checksum: u64,
    /// Frames whose counter repeated the last one.
    pub counter_repeated: u64,
    /// Frames whose counter jumped.
    pub counter_jumped: u64,
    /// Frames with a signal out of range.
    pub out_of_range: u64,
    /// Frames valid on the wire whose values were implausible.
    pub implausible: u64,
    /// Frames whose own fault flags marked their values unusable.
    pub faulted: u64,
}

impl RxStats {
    /// All rejected frames.
    pub fn rejected(&self) -> u64 {
        self.wrong_length
            + self.bad_checksum
            + self.counter_repeated
            + self.counter_jumped
            + self.out_of_range
            + self.implausible
            + self.faulted
    }

    /// Adds another message's counts (an input carried by several).
    pub fn add(&mut self, o: &RxStats) {
        self.ok = self.ok.saturating_add(o.ok);
        self.lost = self.lost.saturating_add(o.lost);
        self.wrong_length = self.wrong_length.saturating_add(o.wrong_length);
        self.bad_checksum = self.bad_checksum.saturating_add(o.bad_checksum);
        self.counter_repeated = self.counter_repeated.saturating_add(o.counter_repeated);
        self.counter_jumped = self.counter_jumped.saturating_add(o.counter_jumped);
        self.out_of_range = self.out_of_range.saturating_add(o.out_of_range);
        self.implausible = self.implausible.saturating_add(o.implausible);
        self.faulted = self.faulted.saturating_add(o.faulted);
    }

    /// Counts one receive outcome: accepted with the frames lost before
    /// it, or refused.
    pub fn record(&mut self, outcome: Result<u8, &RxError>) {
        match outcome {
            Ok(lost) => {
                self.count(RxKind::Ok);
                self.lost = self.lost.saturating_add(u64::from(lost));
            }
            Err(e) => self.count(e.kind()),
        }
    }

    /// Counts a frame that was accepted as refused after all, for `kind`
    /// (its values were found implausible or unusable afterwards).
    pub fn reject_accepted(&mut self, kind: RxKind) {
        self.ok = self.ok.saturating_sub(1);
        self.count(kind);
    }

    fn count(&mut self, kind: RxKind) {
        let slot = match kind {
            RxKind::Ok => &mut self.ok,
            RxKind::WrongLength => &mut self.wrong_length,
            RxKind::BadChecksum => &mut self.bad_checksum,
            RxKind::CounterRepeated => &mut self.counter_repeated,
            RxKind::CounterJumped => &mut self.counter_jumped,
            RxKind::OutOfRange => &mut self.out_of_range,
            RxKind::Implausible => &mut self.implausible,
            RxKind::Faulted => &mut self.faulted,
        };
        *slot = slot.saturating_add(1);
    }
}

/// A frame the receiver accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accepted<M> {
    /// The decoded message.
    pub message: M,
    /// Frames lost since the previous accepted one (counter delta minus 1).
    pub lost: u8,
}

/// Checks incoming frames of one message type, keeping the counter state.
#[derive(Debug, Clone)]
pub struct Receiver<M> {
    counter: CounterState,
    stats: RxStats,
    _msg: PhantomData<M>,
}

impl<M: Message> Receiver<M> {
    /// A receiver that accepts counter steps of 1..=`max_delta` (at least 1,
    /// at most 14); the first frame after start or [`Receiver::resync`] may
    /// carry any valid counter.
    pub fn new(max_delta: u8) -> Self {
        Self {
            counter: CounterState::new(max_delta, u16::from(COUNTER_MODULUS)),
            stats: RxStats::default(),
            _msg: PhantomData,
        }
    }

    /// Forgets the last counter, so that the next valid frame is accepted
    /// whatever its counter: used after a timeout or a bus restart.
    pub fn resync(&mut self) {
        self.counter.resync();
    }

    /// Outcome counts so far.
    pub fn stats(&self) -> &RxStats {
        &self.stats
    }

    /// Counts the frame [`Receiver::receive`] last accepted as implausible
    /// instead: its checksum and counter were right (about 1 in 256 random
    /// payloads pass CRC-8), its values were not. The counter state stays
    /// where the frame put it.
    pub fn reject_implausible(&mut self) {
        self.stats.reject_accepted(RxKind::Implausible);
    }

    /// Checks one payload: length, checksum, ranges, then the counter.
    pub fn receive(&mut self, data: &[u8]) -> Result<Accepted<M>, RxError> {
        let result = M::decode(data).map_err(RxError::from).and_then(|message| {
            let lost = self.counter.check(u16::from(message.counter()))?;
            Ok(Accepted { message, lost })
        });
        self.stats.record(result.as_ref().map(|a| a.lost));
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BrakeCmd;

    #[test]
    fn crc_register_matches_known_check_values() {
        // CRC-8/SAE-J1850 (init 0xFF, xorout 0xFF) has check 0x4B over
        // "123456789"; the bare register with init 0 has check 0x37
        // (CRC-8/SAE-J1850-ZERO in the CRC catalogue).
        assert_eq!(crc8_update(0xFF, b"123456789") ^ 0xFF, 0x4B);
        assert_eq!(crc8_update(0x00, b"123456789"), 0x37);
    }

    #[test]
    fn counter_wraps_after_14() {
        let mut tx = Sender::<BrakeCmd>::starting_at(13);
        let msg = BrakeCmd::new(false, 0.0, 0).unwrap();
        let c: Vec<u8> = (0..4).map(|_| tx.protect(msg).counter()).collect();
        assert_eq!(c, vec![13, 14, 0, 1]);
    }

    #[test]
    fn receiver_classifies_counters() {
        let msg = BrakeCmd::new(true, 1.0, 0).unwrap();
        let mut rx = Receiver::<BrakeCmd>::new(2);
        let f = |c| stamp(msg, c).into_bytes();
        assert_eq!(rx.receive(&f(14)).unwrap().lost, 0);
        assert_eq!(rx.receive(&f(0)).unwrap().lost, 0);
        assert_eq!(
            rx.receive(&f(0)),
            Err(RxError::CounterRepeated { counter: 0 })
        );
        assert_eq!(rx.receive(&f(2)).unwrap().lost, 1);
        assert_eq!(
            rx.receive(&f(9)),
            Err(RxError::CounterJumped {
                last: 2,
                counter: 9
            })
        );
        // resynchronised on 9
        assert_eq!(rx.receive(&f(10)).unwrap().lost, 0);
        assert!(matches!(
            rx.receive(&f(15)),
            Err(RxError::CounterJumped { counter: 15, .. })
        ));
        let s = rx.stats();
        assert_eq!(
            (s.ok, s.lost, s.counter_repeated, s.counter_jumped),
            (4, 1, 1, 2)
        );
    }

    #[test]
    fn receiver_tells_apart_length_and_checksum() {
        let mut rx = Receiver::<BrakeCmd>::new(2);
        let mut b = stamp(BrakeCmd::new(true, 1.0, 0).unwrap(), 3).into_bytes();
        assert_eq!(rx.receive(&b[..7]).unwrap_err().kind(), RxKind::WrongLength);
        b[4] ^= 0x01;
        assert_eq!(rx.receive(&b).unwrap_err().kind(), RxKind::BadChecksum);
        assert_eq!(rx.stats().rejected(), 2);
    }
}
