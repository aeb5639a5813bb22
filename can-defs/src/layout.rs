//! Where a signal's bits sit in a payload of up to 8 bytes, in either byte
//! order, and how raw maps to physical: the one place that knows the DBC's
//! bit numbering.
//!
//! Both orders number bits as the DBC does: bit `k` of byte `b` is
//! `8 b + k`, `k = 0` the least significant. An Intel (`@1`) signal's start
//! bit is its least significant bit and it runs upwards through the bytes
//! as a little-endian word; a Motorola (`@0`) signal's start bit is its
//! most significant bit and it runs downwards through the bit and on into
//! the next byte, as a big-endian word. Seen as one 64-bit word in the
//! matching byte order, either is a contiguous field: a shift and a mask,
//! computed once when the layout is built.

/// The byte order of a signal: the DBC's `@1` and `@0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ByteOrder {
    /// Intel, little-endian (`@1`).
    Intel,
    /// Motorola, big-endian (`@0`).
    Motorola,
}

/// Why a signal's bits do not fit a payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LayoutError {
    /// A length of 0 or more than 64 bits.
    #[error("a signal of {0} bits (1 to 64 can be read)")]
    Length(u32),
    /// The bits run past the end of 8 bytes.
    #[error("start bit {start} with {len} bits runs past the end of 8 bytes")]
    PastEnd {
        /// Start bit, DBC numbering.
        start: u32,
        /// Length, bits.
        len: u32,
    },
}

/// A signal's bits and scaling: `physical = raw * factor + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    /// Right shift of the payload read as one word in `order`.
    shift: u8,
    len: u8,
    order: ByteOrder,
    signed: bool,
    /// physical = raw * factor + offset.
    pub factor: f64,
    /// physical = raw * factor + offset.
    pub offset: f64,
}

/// Mask of the low `len` bits, for `len` in 1..=64.
const fn mask(len: u32) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1u64 << len) - 1
    }
}

impl Layout {
    /// An Intel signal; `start + len` must be at most 64 (the caller's
    /// constant: felbrake's own message set).
    pub const fn intel(start: u32, len: u32, signed: bool, factor: f64, offset: f64) -> Self {
        Self {
            shift: start as u8,
            len: len as u8,
            order: ByteOrder::Intel,
            signed,
            factor,
            offset,
        }
    }

    /// A signal as a DBC states it, checked to fit 8 bytes.
    pub fn new(
        start: u32,
        len: u32,
        order: ByteOrder,
        signed: bool,
        factor: f64,
        offset: f64,
    ) -> Result<Self, LayoutError> {
        if len == 0 || len > 64 {
            return Err(LayoutError::Length(len));
        }
        let past = LayoutError::PastEnd { start, len };
        let shift = match order {
            ByteOrder::Intel => {
                if start + len > 64 {
                    return Err(past);
                }
                start
            }
            ByteOrder::Motorola => {
                if start >= 64 {
                    return Err(past);
                }
                // The most significant bit's place in the big-endian word,
                // counted from its top.
                let msb = 8 * (start / 8) + (7 - start % 8);
                if msb + len > 64 {
                    return Err(past);
                }
                64 - (msb + len)
            }
        };
        Ok(Self {
            shift: shift as u8,
            len: len as u8,
            order,
            signed,
            factor,
            offset,
        })
    }

    /// Length, bits.
    pub fn len(&self) -> u32 {
        u32::from(self.len)
    }

    /// Never: a layout has at least one bit (for clippy's `len` rule).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Two's complement rather than unsigned.
    pub fn signed(&self) -> bool {
        self.signed
    }

    /// Byte order.
    pub fn order(&self) -> ByteOrder {
        self.order
    }

    fn word(&self, bytes: &[u8; 8]) -> u64 {
        match self.order {
            ByteOrder::Intel => u64::from_le_bytes(*bytes),
            ByteOrder::Motorola => u64::from_be_bytes(*bytes),
        }
    }

    fn word_bytes(&self, word: u64) -> [u8; 8] {
        match self.order {
            ByteOrder::Intel => word.to_le_bytes(),
            ByteOrder::Motorola => word.to_be_bytes(),
        }
    }

    /// The first and last byte the signal touches (0-based): whether it
    /// fits a shorter message, where a checksum sits.
    pub fn byte_span(&self) -> (usize, usize) {
        let lo = u32::from(self.shift);
        let hi = lo + u32::from(self.len) - 1;
        match self.order {
            ByteOrder::Intel => ((lo / 8) as usize, (hi / 8) as usize),
            // Big-endian word bit i (from the bottom) is in byte 7 - i / 8.
            ByteOrder::Motorola => ((7 - hi / 8) as usize, (7 - lo / 8) as usize),
        }
    }

    /// The bit field as stored, unsigned.
    pub fn raw_bits(&self, bytes: &[u8; 8]) -> u64 {
        (self.word(bytes) >> self.shift) & mask(u32::from(self.len))
    }

    /// The raw value stored, sign-extended when signed.
    pub fn raw(&self, bytes: &[u8; 8]) -> i64 {
        let bits = self.raw_bits(bytes);
        if self.signed {
            let shift = 64 - u32::from(self.len);
            ((bits << shift) as i64) >> shift
        } else {
            // A 64-bit unsigned field above i64::MAX reads as negative:
            // no DBC signal felbrake reads is that wide (profiles refuse
            // them).
            bits as i64
        }
    }

    /// The physical value stored.
    pub fn decode(&self, bytes: &[u8; 8]) -> f64 {
        self.raw(bytes) as f64 * self.factor + self.offset
    }

    /// Reads a flag: any non-zero raw value is true.
    pub fn decode_bool(&self, bytes: &[u8; 8]) -> bool {
        self.raw_bits(bytes) != 0
    }

    /// Writes the low `len` bits of `raw`, leaving the other bits alone.
    pub fn set_raw(&self, bytes: &mut [u8; 8], raw: u64) {
        let m = mask(u32::from(self.len)) << self.shift;
        let word = (self.word(bytes) & !m) | ((raw << self.shift) & m);
        *bytes = self.word_bytes(word);
    }

    /// Smallest and largest raw values the field can hold.
    pub fn raw_bounds(&self) -> (i64, i64) {
        let len = u32::from(self.len).min(63);
        if self.signed {
            (-(1i64 << (len - 1)), (1i64 << (len - 1)) - 1)
        } else {
            (0, (1i64 << len) - 1)
        }
    }

    /// The physical values at the raw bounds, lowest first (a negative
    /// factor turns them round).
    pub fn physical_bounds(&self) -> (f64, f64) {
        let (lo, hi) = self.raw_bounds();
        let a = lo as f64 * self.factor + self.offset;
        let b = hi as f64 * self.factor + self.offset;
        (a.min(b), a.max(b))
    }

    /// Stores `value`, rounded to the nearest raw step and clamped to the
    /// field (the caller checks the range it must be in).
    pub fn encode(&self, bytes: &mut [u8; 8], value: f64) {
        let scaled = ((value - self.offset) / self.factor).round();
        let (lo, hi) = self.raw_bounds();
        // Clamped to the field's raw bounds first, so the cast is exact.
        #[allow(clippy::cast_possible_truncation)]
        let raw = scaled.clamp(lo as f64, hi as f64) as i64;
        self.set_raw(bytes, raw as u64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intel_fields_do_not_touch_their_neighbours() {
        let l = Layout::intel(12, 13, false, 1.0, 0.0);
        let mut b = [0xFFu8; 8];
        l.set_raw(&mut b, 0);
        assert_eq!((b[1], b[2], b[3]), (0x0F, 0x00, 0xFE));
        l.set_raw(&mut b, 0x1FFF);
        assert_eq!(b, [0xFF; 8]);
        assert_eq!(l.raw_bits(&b), 0x1FFF);
        assert_eq!(l.byte_span(), (1, 3));
    }

    #[test]
    fn motorola_fields_run_down_through_the_bytes() {
        // Toyota's WHEEL_SPEED_FR: 6|15@0+, byte 0 bits 6..0 then byte 1.
        let fr = Layout::new(6, 15, ByteOrder::Motorola, false, 0.01, -67.67).unwrap();
        let mut b = [0u8; 8];
        fr.set_raw(&mut b, 0x7FFF);
        assert_eq!(&b[..3], &[0x7F, 0xFF, 0x00]);
        assert_eq!(fr.byte_span(), (0, 1));
        // Its fault bit, 7|1@0+, is byte 0's top bit.
        let fault = Layout::new(7, 1, ByteOrder::Motorola, false, 1.0, 0.0).unwrap();
        fault.set_raw(&mut b, 1);
        assert_eq!(b[0], 0xFF);
        assert_eq!(fr.raw_bits(&b), 0x7FFF, "the neighbour is untouched");
        // The checksum in the last byte, 63|8@0+.
        let ck = Layout::new(63, 8, ByteOrder::Motorola, false, 1.0, 0.0).unwrap();
        ck.set_raw(&mut b, 0xA5);
        assert_eq!((b[7], ck.byte_span()), (0xA5, (7, 7)));
        // A 12-bit signed field across two bytes: REL_SPEED, 47|12@0-.
        let rel = Layout::new(47, 12, ByteOrder::Motorola, true, 0.025, 0.0).unwrap();
        let mut b = [0u8; 8];
        rel.set_raw(&mut b, 0xFFF);
        assert_eq!((b[5], b[6]), (0xFF, 0xF0));
        assert_eq!(rel.raw(&b), -1);
    }

    #[test]
    fn signed_fields_are_sign_extended() {
        let raw = |len, bits| {
            let l = Layout::new(0, len, ByteOrder::Intel, true, 1.0, 0.0).unwrap();
            let mut b = [0u8; 8];
            l.set_raw(&mut b, bits);
            l.raw(&b)
        };
        assert_eq!(raw(12, 0xFFF), -1);
        assert_eq!(raw(12, 0x800), -2048);
        assert_eq!(raw(12, 0x7FF), 2047);
        assert_eq!(raw(16, 0xFFFF), -1);
    }

    #[test]
    fn fields_past_the_end_are_refused() {
        assert!(Layout::new(60, 8, ByteOrder::Intel, false, 1.0, 0.0).is_err());
        assert!(Layout::new(0, 0, ByteOrder::Intel, false, 1.0, 0.0).is_err());
        // Motorola 56|9: byte 7's top bit down, then past the end.
        assert!(Layout::new(56, 9, ByteOrder::Motorola, false, 1.0, 0.0).is_err());
        assert!(Layout::new(64, 1, ByteOrder::Motorola, false, 1.0, 0.0).is_err());
        assert!(Layout::new(0, 64, ByteOrder::Intel, false, 1.0, 0.0).is_ok());
        assert!(Layout::new(7, 64, ByteOrder::Motorola, false, 1.0, 0.0).is_ok());
    }

    #[test]
    fn encode_rounds_to_the_grid_and_decode_reads_it_back() {
        let l = Layout::new(22, 15, ByteOrder::Motorola, false, 0.01, -67.67).unwrap();
        let mut b = [0u8; 8];
        l.encode(&mut b, 30.004);
        assert!((l.decode(&b) - 30.0).abs() < 1e-9);
        assert_eq!(l.physical_bounds(), (-67.67, 32767.0 * 0.01 - 67.67));
        l.encode(&mut b, 1e9);
        assert_eq!(l.raw_bits(&b), 0x7FFF, "clamped to the field");
    }
}
