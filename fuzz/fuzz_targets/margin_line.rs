//! Any bytes as a margin-line file, then the margin check (see `targets::margin_line`).
#![no_main]

// Each target uses one of the shared bodies.
#[allow(dead_code)]
#[path = "../targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::margin_line(data));
