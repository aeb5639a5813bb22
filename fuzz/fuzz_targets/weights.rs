//! Any text as a weights file: loads or is refused, and what loads is finite.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(net) = controller::Network::from_json(text) {
            assert!(net.params().iter().all(|p| p.is_finite()));
        }
    }
});
