//! Any bytes as an MCAP log, through the reader and the replay.
#![no_main]

use felbrake::logread::LogFile;
use felbrake::replay::{Recording, WhatIf, replay};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(log) = LogFile::read(data) {
        if let Ok(rec) = Recording::from_files(&[log]) {
            let _ = replay(&rec, &WhatIf::default(), |_| {});
        }
    }
});
