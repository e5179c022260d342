//! Any bytes as `case.json` in a folder of tiny valid meshes; nothing outside the folder is read
//! (see `targets::case_json`).
#![no_main]

// Each target uses one of the shared bodies.
#[allow(dead_code)]
#[path = "../targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::case_json(data));
