//! Any text as a vehicle profile over the Toyota's DBC files: built or
//! refused with its places, never a panic; a built one's node takes any
//! frame on any of its buses.
#![no_main]

use can_defs::profile::{Sources, Vehicle};
use libfuzzer_sys::fuzz_target;

const PT: &str = include_str!("../../profiles/toyota-rav4-2018/toyota_nodsu_pt_generated.dbc");
const ACT: &str = include_str!("../../profiles/toyota-rav4-2018/felbrake_actuator.dbc");
const ADAS: &str = include_str!("../../profiles/toyota-rav4-2018/toyota_adas.dbc");

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let sources = Sources {
        profile_name: "fuzz.toml".into(),
        profile: text.into(),
        dbcs: vec![
            ("toyota_nodsu_pt_generated.dbc".into(), PT.into()),
            ("felbrake_actuator.dbc".into(), ACT.into()),
            ("toyota_adas.dbc".into(), ADAS.into()),
        ],
    };
    let Ok(v) = Vehicle::from_sources(sources) else {
        return;
    };
    let v = std::sync::Arc::new(v);
    let mut node = controller::ControlNode::on(
        controller::Controller::new(controller::ControllerConfig::default()),
        controller::NodeConfig::default(),
        std::sync::Arc::clone(&v),
    );
    for (k, i) in v.inputs.iter().enumerate() {
        let f = can_defs::Frame::new(i.id, &[k as u8; 8][..usize::from(i.len).min(8)], k as u64)
            .on_bus(i.bus);
        let _ = node.on_frame(&f);
    }
    let _ = node.cycle(1_000_000_000, 0.1, None);
});
