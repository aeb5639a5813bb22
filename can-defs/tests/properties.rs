//! Round-trip and robustness properties of the message set.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use can_defs::e2e::{Receiver, Sender};
use can_defs::{
    BrakeCmd, BrakeCtrlStatus, BrakePressure, DriverInput, LeadObject, Message, WheelSpeeds,
};
use proptest::prelude::*;

fn close(a: f64, b: f64, lsb: f64) -> bool {
    (a - b).abs() <= lsb / 2.0 + 1e-9
}

proptest! {
    #[test]
    fn wheel_speeds_round_trip(v in prop::array::uniform4(0.0f64..=81.9), c in 0u8..15) {
        let m = WheelSpeeds::new(v[0], v[1], v[2], v[3]).unwrap();
        let bytes = Sender::starting_at(c).protect(m).into_bytes();
        let d = WheelSpeeds::try_from(&bytes[..]).unwrap();
        prop_assert_eq!(d.counter(), c);
        for (got, want) in d.all_kph().iter().zip(v) {
            prop_assert!(close(*got, want, 0.01));
        }
    }

    #[test]
    fn lead_object_round_trip(valid: bool, dist in 0.0f64..=250.0, rel in -100.0f64..=100.0) {
        let m = LeadObject::new(valid, dist, rel).unwrap();
        let bytes = Sender::new().protect(m).into_bytes();
        let d = LeadObject::try_from(&bytes[..]).unwrap();
        prop_assert_eq!(d.valid(), valid);
        prop_assert!(close(d.distance_m(), dist, 0.01));
        prop_assert!(close(d.rel_speed_mps(), rel, 0.01));
    }

    #[test]
    fn other_messages_round_trip(
        p in 0.0f64..=25.0,
        arm: bool, brake: bool, acc in 0.0f64..=100.0,
        req: bool, i in 0.0f64..=5.0,
        st in 0u8..=4, f in 0u8..=10, iff in -2.048f64..=2.047, ifb in -2.048f64..=2.047,
        vd in 0.0f64..=655.35,
    ) {
        let b = Sender::new().protect(BrakePressure::new(p).unwrap()).into_bytes();
        prop_assert!(close(BrakePressure::try_from(&b[..]).unwrap().pressure_mpa(), p, 0.001));

        let b = Sender::new().protect(DriverInput::new(arm, brake, acc).unwrap()).into_bytes();
        let d = DriverInput::try_from(&b[..]).unwrap();
        prop_assert_eq!((d.arm_switch(), d.brake_pedal()), (arm, brake));
        prop_assert!(close(d.accel_pedal_pct(), acc, 0.4));

        let b = Sender::new().protect(BrakeCmd::new(req, i, 0).unwrap()).into_bytes();
        let d = BrakeCmd::try_from(&b[..]).unwrap();
        prop_assert_eq!(d.request(), req);
        prop_assert!(close(d.solenoid_current_a(), i, 0.0001));

        let m = BrakeCtrlStatus::new(st, f, req, iff, ifb, vd).unwrap();
        let b = Sender::new().protect(m).into_bytes();
        let d = BrakeCtrlStatus::try_from(&b[..]).unwrap();
        prop_assert_eq!((d.state(), d.fault_code(), d.safety_floor()), (st, f, req));
        prop_assert!(close(d.i_ff_a(), iff, 0.001) && close(d.i_fb_a(), ifb, 0.001));
        prop_assert!(close(d.v_desired_kph(), vd, 0.01));
    }

    /// Whatever the bytes and however many, decoding and the receiver's
    /// counter logic return a verdict and never panic.
    #[test]
    fn arbitrary_frames_never_panic(frames in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..12), 0..40)) {
        let mut rx_w = Receiver::<WheelSpeeds>::new(2);
        let mut rx_c = Receiver::<BrakeCmd>::new(3);
        let mut rx_s = Receiver::<BrakeCtrlStatus>::new(1);
        for f in &frames {
            let _ = rx_w.receive(f);
            let _ = rx_c.receive(f);
            let _ = rx_s.receive(f);
        }
        let total = rx_w.stats().ok + rx_w.stats().rejected();
        prop_assert_eq!(total, frames.len() as u64);
    }

    /// A single flipped bit anywhere in a protected frame is always caught.
    #[test]
    fn single_bit_flips_are_detected(i in 0.0f64..=5.0, c in 0u8..15, bit in 0usize..64) {
        let mut b = Sender::starting_at(c).protect(BrakeCmd::new(true, i, 0).unwrap()).into_bytes();
        b[bit / 8] ^= 1 << (bit % 8);
        prop_assert!(BrakeCmd::try_from(&b[..]).is_err());
    }
}
