//! Any text as a vplant scenario; what validates runs a short simulation.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(mut sc) = vplant::Scenario::from_toml(text) {
            sc.end.max_s = sc.end.max_s.min(0.5);
            let mut sim = vplant::Lockstep::new(&sc, controller::Controller::new(sc.controller));
            let _ = sim.run(&mut vplant::NoObserver);
        }
    }
});
