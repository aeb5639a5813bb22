//! Conversion between [`Frame`] and the socketcan crate's classic frames
//! (feature `socketcan`).

use socketcan::{CanFrame, EmbeddedFrame, Frame as _};

use crate::Frame;

/// The socketcan data frame for `f`, if its ID fits 11 bits.
pub fn to_socketcan(f: &Frame) -> Option<CanFrame> {
    CanFrame::from_raw_id(f.id, f.payload()).filter(|c| !c.is_extended())
}

/// Our frame for a received socketcan data frame, stamped `t_ns`; `None` for
/// remote and error frames, which carry no signals.
pub fn from_socketcan(c: &CanFrame, t_ns: u64) -> Option<Frame> {
    match c {
        CanFrame::Data(d) => Some(Frame::new(d.raw_id(), d.data(), t_ns)),
        CanFrame::Remote(_) | CanFrame::Error(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let f = Frame::new(0x220, &[1, 2, 3, 4, 5, 6, 7, 8], 42);
        let c = to_socketcan(&f).unwrap();
        assert_eq!(from_socketcan(&c, 42), Some(f));
        assert!(
            to_socketcan(&Frame::new(0x1FFF_FFFF, &[1], 0)).is_none(),
            "no extended IDs"
        );
    }
}
