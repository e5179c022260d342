//! Request → pipeline validation on arbitrary meshes, packed arrays and margins (see
//! `targets::request_validation`).
#![no_main]

// Each target uses one of the shared bodies.
#[allow(dead_code)]
#[path = "../targets.rs"]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::request_validation(data));
