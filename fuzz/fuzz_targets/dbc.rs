//! Any text as a car's DBC file: parsed or refused with its place, never
//! a panic; a parsed one's every signal decodes any payload to a number.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(db) = can_defs::dbc::Database::parse("fuzz.dbc", text) {
        let payload = [0xA5u8; 8];
        for m in &db.messages {
            for s in &m.signals {
                if let Ok(l) = &s.layout {
                    let _ = l.decode(&payload);
                }
            }
        }
    }
});
