//! Any bytes through the OBJ reader.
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
    if let Ok(m) = read_bytes(data, Some(MeshFormat::Obj), "fuzz", &LIMITS) {
        let n = m.positions.len();
        assert!(m.faces.iter().flatten().all(|&i| (i as usize) < n));
        assert!(m.faces.len() as u64 <= LIMITS.max_faces);
    }
});
