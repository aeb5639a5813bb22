//! Intel (little-endian) bit fields in an 8-byte payload, in DBC numbering:
//! bit `start` is bit `start % 8` of byte `start / 8`.

/// Mask of the low `len` bits, for `len` in 1..=64.
const fn mask(len: u32) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1u64 << len) - 1
    }
}

/// Reads the unsigned field at `start`, `len` bits long.
pub(crate) fn get(bytes: &[u8; 8], start: u32, len: u32) -> u64 {
    (u64::from_le_bytes(*bytes) >> start) & mask(len)
}

/// Writes the low `len` bits of `raw` at `start`, leaving the other bits alone.
pub(crate) fn set(bytes: &mut [u8; 8], start: u32, len: u32, raw: u64) {
    let m = mask(len) << start;
    let word = (u64::from_le_bytes(*bytes) & !m) | ((raw << start) & m);
    *bytes = word.to_le_bytes();
}

/// Interprets the low `len` bits of `raw` as two's complement.
pub(crate) fn sign_extend(raw: u64, len: u32) -> i64 {
    let shift = 64 - len;
    ((raw << shift) as i64) >> shift
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_do_not_touch_their_neighbours() {
        let mut b = [0xFFu8; 8];
        set(&mut b, 12, 13, 0);
        assert_eq!(b[1], 0x0F);
        assert_eq!(b[2], 0x00);
        assert_eq!(b[3], 0xFE);
        set(&mut b, 12, 13, 0x1FFF);
        assert_eq!(b, [0xFF; 8]);
        assert_eq!(get(&b, 12, 13), 0x1FFF);
    }

    #[test]
    fn sign_extension() {
        assert_eq!(sign_extend(0xFFF, 12), -1);
        assert_eq!(sign_extend(0x800, 12), -2048);
        assert_eq!(sign_extend(0x7FF, 12), 2047);
        assert_eq!(sign_extend(0xFFFF, 16), -1);
    }
}
