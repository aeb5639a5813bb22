//! Any bytes as any felbrake frame: every message's decoder, the E2E
//! receive path and the controller node that judges frames.
#![no_main]

use can_defs::{BrakeCmd, BrakeCtrlStatus, BrakePressure, DriverInput, Frame, LeadObject, Message, WheelSpeeds};
use controller::{ControlNode, Controller, ControllerConfig, NodeConfig};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = WheelSpeeds::try_from(data);
    let _ = BrakePressure::try_from(data);
    let _ = LeadObject::try_from(data);
    let _ = DriverInput::try_from(data);
    let _ = BrakeCmd::try_from(data);
    let _ = BrakeCtrlStatus::try_from(data);
    // A stream of frames: 1 byte picks the ID, 1 the length, then payload.
    let mut node = ControlNode::new(Controller::new(ControllerConfig::default()), NodeConfig::default());
    let ids = [WheelSpeeds::ID, LeadObject::ID, BrakePressure::ID, DriverInput::ID, 0x123];
    let mut t = 0u64;
    let mut rest = data;
    while rest.len() >= 2 {
        let id = ids[usize::from(rest[0]) % ids.len()];
        let len = usize::from(rest[1] % 9).min(rest.len() - 2);
        let f = Frame::new(id, &rest[2..2 + len], t);
        let _ = node.on_frame(&f);
        t += 10_000_000;
        if rest[0] & 0x80 != 0 {
            let out = node.cycle(t, 0.1, None);
            assert!(out.outputs.i_cmd_a.is_finite());
        }
        rest = &rest[2 + len..];
    }
});
