//! Any bytes as a margin-line file, then the margin check: errors never quote content.
#![no_main]

use std::path::Path;

use crownsmith_pipeline::case::parse_margin;
use crownsmith_pipeline::validate::check_margin;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match parse_margin(data, Path::new("m.xyz")) {
        Ok(m) => {
            let _ = check_margin(&m);
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
});
