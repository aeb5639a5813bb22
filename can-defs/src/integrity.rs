//! How a message protects itself on the wire, whatever the car: a checksum
//! scheme and an alive counter, each optional. felbrake's own messages
//! carry AUTOSAR E2E profile 1 (a CRC-8 over a data ID and the payload in
//! byte 0, a counter 0..14, see [`crate::e2e`]); Toyota's carry a sum in
//! their last byte ([`toyota_checksum`]); some cars count without a
//! checksum; some send neither.
//!
//! A receiver checks a frame's checksum first, then its counter against the
//! last one it accepted ([`CounterState`]): the same check for felbrake's
//! typed messages ([`crate::e2e::Receiver`]) and for a profile's messages
//! decoded from their DBC.

use crate::error::Error;
use crate::layout::Layout;

// `i < 256`, so the cast to u8 is exact.
#[allow(clippy::cast_possible_truncation)]
const fn crc_table() -> [u8; 256] {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x1D
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

static CRC_TABLE: [u8; 256] = crc_table();

/// Feeds `data` into a CRC-8 register with polynomial 0x1D, unreflected.
pub fn crc8_update(mut crc: u8, data: &[u8]) -> u8 {
    for &b in data {
        crc = CRC_TABLE[usize::from(crc ^ b)];
    }
    crc
}

/// Why a counter was refused (the receive error of [`crate::e2e::RxError`]
/// converts from it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CounterError {
    /// The same counter as the last accepted frame.
    #[error("counter {counter} repeated")]
    Repeated {
        /// The repeated counter.
        counter: u8,
    },
    /// The counter advanced by more than allowed, or is not a valid value.
    #[error("counter jumped from {last} to {counter}")]
    Jumped {
        /// Counter of the last accepted frame.
        last: u8,
        /// Counter received.
        counter: u8,
    },
}

/// A checksum scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checksum {
    /// No checksum.
    None,
    /// AUTOSAR E2E profile 1: CRC-8 SAE J1850 in byte 0 over the data ID
    /// (low byte, then high byte) and every byte after it.
    E2eP01 {
        /// The message's data ID.
        data_id: u16,
    },
    /// Toyota's: the last byte is the sum of the frame's length, the
    /// identifier's two bytes and every other data byte, mod 256.
    Toyota,
}

/// Toyota's checksum of a frame: the sum of its length, its 11-bit
/// identifier's two bytes (`id >> 8`, `id & 0xFF`) and every data byte but
/// the last, modulo 256.
pub fn toyota_checksum(id: u32, payload: &[u8]) -> u8 {
    let body = &payload[..payload.len().saturating_sub(1)];
    let sum = body
        .iter()
        .fold(payload.len() as u32 + (id >> 8) + (id & 0xFF), |s, &b| {
            s + u32::from(b)
        });
    (sum & 0xFF) as u8
}

/// The E2E profile 1 checksum of a payload of any length: over the data ID
/// and every byte but byte 0.
pub fn e2e_p01(data_id: u16, payload: &[u8]) -> u8 {
    let [lo, hi] = data_id.to_le_bytes();
    let crc = crc8_update(0x00, &[lo, hi]);
    crc8_update(crc, payload.get(1..).unwrap_or(&[]))
}

impl Checksum {
    /// The byte that holds the checksum in a payload of `len` bytes.
    pub fn byte(&self, len: usize) -> Option<usize> {
        match self {
            Self::None => None,
            Self::E2eP01 { .. } => Some(0),
            Self::Toyota => len.checked_sub(1),
        }
    }

    /// The checksum `payload` should carry (None: the scheme has none, or
    /// the payload is empty).
    pub fn compute(&self, id: u32, payload: &[u8]) -> Option<u8> {
        if payload.is_empty() {
            return None;
        }
        match *self {
            Self::None => None,
            Self::E2eP01 { data_id } => Some(e2e_p01(data_id, payload)),
            Self::Toyota => Some(toyota_checksum(id, payload)),
        }
    }

    /// Checks `payload`; an empty one fails every scheme but `None`.
    pub fn verify(&self, id: u32, payload: &[u8]) -> Result<(), Error> {
        if *self == Self::None {
            return Ok(());
        }
        let computed = self.compute(id, payload).unwrap_or(0);
        let received = self
            .byte(payload.len())
            .and_then(|at| payload.get(at).copied());
        match received {
            Some(r) if r == computed => Ok(()),
            r => Err(Error::BadChecksum {
                id,
                computed,
                received: r.unwrap_or(0),
            }),
        }
    }

    /// Writes the checksum into `payload` (after everything else is in it).
    pub fn stamp(&self, id: u32, payload: &mut [u8]) {
        if let (Some(at), Some(c)) = (self.byte(payload.len()), self.compute(id, payload))
            && let Some(b) = payload.get_mut(at)
        {
            *b = c;
        }
    }
}

/// An alive counter: its field and how many values it counts through
/// before it wraps to 0 (15 for felbrake's 0..14; 2^bits for most).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Counter {
    /// Where it sits (unsigned, at most 8 bits).
    pub layout: Layout,
    /// Values it takes, 2..=256; a value at or above it is never valid.
    pub modulus: u16,
}

impl Counter {
    /// The counter a payload carries.
    pub fn read(&self, bytes: &[u8; 8]) -> u16 {
        (self.layout.raw_bits(bytes) & 0xFFFF) as u16
    }

    /// Writes `value` (taken modulo the counter's modulus).
    pub fn write(&self, bytes: &mut [u8; 8], value: u16) {
        self.layout
            .set_raw(bytes, u64::from(value % self.modulus.max(1)));
    }
}

/// The receiver's side of an alive counter: the last value it accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CounterState {
    last: Option<u16>,
    max_delta: u16,
    modulus: u16,
}

impl CounterState {
    /// A counter of `modulus` values (2..=256) whose steps of
    /// 1..=`max_delta` are accepted (at least 1, at most `modulus - 1`);
    /// the first value after start or [`CounterState::resync`] may be any.
    pub fn new(max_delta: u8, modulus: u16) -> Self {
        let modulus = modulus.clamp(2, 256);
        Self {
            last: None,
            max_delta: u16::from(max_delta).clamp(1, modulus - 1),
            modulus,
        }
    }

    /// Forgets the last value (after a timeout or a bus restart).
    pub fn resync(&mut self) {
        self.last = None;
    }

    /// Checks the next value: the frames lost since the last one, or why
    /// it was refused. On a jump it resynchronises, as E2E profile 1's
    /// check does, so that one burst of lost frames costs one rejected
    /// frame, not all that follow.
    pub fn check(&mut self, counter: u16) -> Result<u8, CounterError> {
        let narrow = |v: u16| u8::try_from(v).unwrap_or(u8::MAX);
        let Some(last) = self.last else {
            if counter >= self.modulus {
                return Err(CounterError::Jumped {
                    last: narrow(counter),
                    counter: narrow(counter),
                });
            }
            self.last = Some(counter);
            return Ok(0);
        };
        if counter >= self.modulus {
            return Err(CounterError::Jumped {
                last: narrow(last),
                counter: narrow(counter),
            });
        }
        let delta = (counter + self.modulus - last) % self.modulus;
        if delta == 0 {
            return Err(CounterError::Repeated {
                counter: narrow(counter),
            });
        }
        self.last = Some(counter);
        if delta > self.max_delta {
            return Err(CounterError::Jumped {
                last: narrow(last),
                counter: narrow(counter),
            });
        }
        Ok(narrow(delta - 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toyota_checksum_by_its_formula() {
        // PCM_CRUISE_2 (0x1D3), 8 bytes: 8 + 0x01 + 0xD3 + the first 7.
        let mut p = [0x00, 0x80, 0x1E, 0x00, 0x00, 0x00, 0x00, 0x00];
        let want = (8 + 0x01 + 0xD3 + 0x80 + 0x1E) & 0xFF;
        assert_eq!(toyota_checksum(0x1D3, &p), want as u8);
        Checksum::Toyota.stamp(0x1D3, &mut p);
        assert_eq!(p[7], want as u8);
        assert!(Checksum::Toyota.verify(0x1D3, &p).is_ok());
        p[2] ^= 1;
        assert!(matches!(
            Checksum::Toyota.verify(0x1D3, &p),
            Err(Error::BadChecksum { id: 0x1D3, .. })
        ));
        // A 6-byte TRACK_B frame: the sixth byte.
        let mut b = [1, 2, 3, 4, 5, 0];
        Checksum::Toyota.stamp(0x220, &mut b);
        assert_eq!(b[5], ((6 + 0x02 + 0x20 + 15) & 0xFF) as u8);
        assert!(Checksum::Toyota.verify(0x220, &[]).is_err());
        assert!(Checksum::None.verify(0x220, &[]).is_ok());
    }

    #[test]
    fn e2e_skips_its_own_byte_and_covers_the_data_id() {
        let p = [0u8, 1, 2, 3, 4, 5, 6, 7];
        let mut q = p;
        q[0] = 0xEE;
        assert_eq!(e2e_p01(0x0201, &p), e2e_p01(0x0201, &q));
        assert_ne!(e2e_p01(0x0201, &p), e2e_p01(0x0202, &p));
        assert_eq!(e2e_p01(0x0201, &[]), e2e_p01(0x0201, &[9]));
    }

    #[test]
    fn counters_of_any_modulus() {
        let mut c = CounterState::new(2, 256);
        assert_eq!(c.check(255), Ok(0));
        assert_eq!(c.check(0), Ok(0), "255 wraps to 0");
        assert_eq!(c.check(2), Ok(1));
        assert!(matches!(c.check(2), Err(CounterError::Repeated { .. })));
        assert!(matches!(c.check(9), Err(CounterError::Jumped { .. })));
        assert_eq!(c.check(10), Ok(0), "resynchronised on the jump");
        let mut e = CounterState::new(2, 15);
        assert!(matches!(e.check(15), Err(CounterError::Jumped { .. })));
        assert_eq!(e.check(14), Ok(0));
        assert_eq!(e.check(0), Ok(0));
    }
}
