//! Any text as the daemon's configuration file.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(cfg) = felbrake::config::Config::from_toml(text, std::path::Path::new("fuzz.toml")) {
            // A configuration that validates gives a usable loop period.
            assert!(cfg.period_ns() >= 1_000_000);
        }
    }
});
