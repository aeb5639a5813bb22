//! One DBC signal: where it sits, how raw maps to physical, and its range.

use crate::error::{Error, Result};
use crate::layout::Layout;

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

    /// Where its bits sit and how they scale.
    pub const fn layout(&self) -> Layout {
        Layout::intel(self.start, self.len, self.signed, self.factor, self.offset)
    }

    /// The raw value stored in `bytes`, sign-extended when signed.
    pub fn raw(&self, bytes: &[u8; 8]) -> i64 {
        self.layout().raw(bytes)
    }

    /// The physical value stored in `bytes`.
    pub fn decode(&self, bytes: &[u8; 8]) -> f64 {
        self.layout().decode(bytes)
    }

    /// Checks that the stored value lies in the DBC range.
    pub fn check(&self, bytes: &[u8; 8]) -> Result<()> {
        let v = self.decode(bytes);
        if v < self.min - self.half_lsb() || v > self.max + self.half_lsb() {
            return Err(Error::OutOfRange {
                signal: self.name,
                raw: self.layout().raw_bits(bytes),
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
        // The DBC ranges lie inside the raw ranges (checked by a test), so
        // the layout's clamp only absorbs rounding at the bounds.
        self.layout().encode(bytes, value);
        Ok(())
    }

    /// Stores a raw value without any check: for fault injection (an ECU
    /// sending "not available" or garbage) and tests, never for normal sending.
    pub fn encode_raw(&self, bytes: &mut [u8; 8], raw: u64) {
        self.layout().set_raw(bytes, raw);
    }

    /// Stores a flag (a one-bit signal).
    pub fn encode_bool(&self, bytes: &mut [u8; 8], value: bool) {
        self.layout().set_raw(bytes, u64::from(value));
    }

    /// Reads a flag (a one-bit signal): any non-zero raw value is true.
    pub fn decode_bool(&self, bytes: &[u8; 8]) -> bool {
        self.layout().decode_bool(bytes)
    }

    /// Smallest and largest raw values the bit field can hold.
    pub fn raw_bounds(&self) -> (i64, i64) {
        self.layout().raw_bounds()
    }
}
