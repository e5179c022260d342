//! Any bytes through the STL readers (binary and ascii): an error or a valid mesh, never a
//! panic, a hang or an allocation the bytes do not justify.
#![no_main]

use crownsmith_mesh::io::{MeshFormat, read_bytes};
use crownsmith_mesh::ReadLimits;
use libfuzzer_sys::fuzz_target;

const LIMITS: ReadLimits = ReadLimits {
    max_vertices: 200_000,
    max_faces: 400_000,
    max_bytes: 1 << 22,
};

fuzz_target!(|data: &[u8]| {
    for hint in [MeshFormat::StlBinary, MeshFormat::StlAscii] {
        if let Ok(m) = read_bytes(data, Some(hint), "fuzz", &LIMITS) {
            let n = m.positions.len();
            assert!(m.faces.iter().flatten().all(|&i| (i as usize) < n));
            assert!(m.faces.len() as u64 <= LIMITS.max_faces);
        }
    }
});
