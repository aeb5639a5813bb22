//! One DBC signal: where it sits, how raw maps to physical, and its range.

use crate::bits;
use crate::error::{Error, Result};

/// A signal's layout and scaling, as its `SG_` line in the DBC states it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Signal {
    /// Name as in the DBC.
    pub name: &'static str,
    /// Start bit (Intel numbering).
    pub start: u32,
    /// Length in bits.
    pub len: u32,
    /// Two's complement (`@1-`) rather than unsigned (`@1+`).
    pub signed: bool,
    /// physical = raw * factor + offset.
    pub factor: f64,
    /// physical = raw * factor + offset.
    pub offset: f64,
    /// Smallest valid physical value.
    pub min: f64,
    /// Largest valid physical value.
    pub max: f64,
    /// Unit as in the DBC.
    pub unit: &'static str,
}

impl Signal {
    /// Half a least significant bit: the tolerance of a range bound that is
    /// not exactly on the raw grid.
    fn half_lsb(&self) -> f64 {
        self.factor.abs() * 0.5
    }

    /// The raw value stored in `bytes`, sign-extended when signed.
    pub fn raw(&self, bytes: &[u8; 8]) -> i64 {
        let raw = bits::get(bytes, self.start, self.len);
        if self.signed {
            bits::sign_extend(raw, self.len)
        } else {
            // len <= 16 for every felbrake signal, so this cannot wrap.
            raw as i64
        }
    }

    /// The physical value stored in `bytes`.
    pub fn decode(&self, bytes: &[u8; 8]) -> f64 {
        self.raw(bytes) as f64 * self.factor + self.offset
    }

    /// Checks that the stored value lies in the DBC range.
    pub fn check(&self, bytes: &[u8; 8]) -> Result<()> {
        let v = self.decode(bytes);
        if v < self.min - self.half_lsb() || v > self.max + self.half_lsb() {
            return Err(Error::OutOfRange {
                signal: self.name,
                raw: bits::get(bytes, self.start, self.len),
            });
        }
        Ok(())
    }

    /// Range-checks `value` and stores it, rounded to the nearest raw step.
    pub fn encode(&self, bytes: &mut [u8; 8], value: f64) -> Result<()> {
        let in_range = value.is_finite()
            && value >= self.min - self.half_lsb() * 1e-3
            && value <= self.max + self.half_lsb() * 1e-3;
        if !in_range {
            return Err(Error::ValueOutOfRange {
                signal: self.name,
                value,
                min: self.min,
                max: self.max,
            });
        }
        let scaled = ((value - self.offset) / self.factor).round();
        // The DBC ranges lie inside the raw ranges (checked by a test), so
        // the clamp only absorbs rounding at the bounds.
        let (lo, hi) = self.raw_bounds();
        // Clamped to the field's raw bounds first, so the cast is exact.
        #[allow(clippy::cast_possible_truncation)]
        let raw = scaled.clamp(lo as f64, hi as f64) as i64;
        bits::set(bytes, self.start, self.len, raw as u64);
        Ok(())
    }

    /// Stores a raw value without any check: for fault injection (an ECU
    /// sending "not available" or garbage) and tests, never for normal sending.
    pub fn encode_raw(&self, bytes: &mut [u8; 8], raw: u64) {
        bits::set(bytes, self.start, self.len, raw);
    }

    /// Stores a flag (a one-bit signal).
    pub fn encode_bool(&self, bytes: &mut [u8; 8], value: bool) {
        bits::set(bytes, self.start, self.len, u64::from(value));
    }

    /// Reads a flag (a one-bit signal): any non-zero raw value is true.
    pub fn decode_bool(&self, bytes: &[u8; 8]) -> bool {
        bits::get(bytes, self.start, self.len) != 0
    }

    /// Smallest and largest raw values the bit field can hold.
    pub fn raw_bounds(&self) -> (i64, i64) {
        if self.signed {
            (-(1i64 << (self.len - 1)), (1i64 << (self.len - 1)) - 1)
        } else {
            (0, (1i64 << self.len) - 1)
        }
    }
}
