//! Any text as a candump -l log.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok((frames, _)) = felbrake::candump::parse_log(text, true) {
            for f in frames {
                let line = felbrake::candump::format_line(f.t_ns, &f.iface, &f.frame);
                // What parses prints back to a line that parses to the same frame.
                let again = felbrake::candump::parse_line(&line, 1).ok().flatten();
                assert_eq!(again.map(|b| (b.frame.id, b.frame.len, b.frame.data)), Some((f.frame.id, f.frame.len, f.frame.data)));
            }
        }
    }
});
