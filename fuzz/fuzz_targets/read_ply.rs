//! Any bytes after a `ply` magic through the PLY reader (ascii, binary le/be).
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
    let mut bytes = Vec::with_capacity(data.len() + 4);
    if !data.starts_with(b"ply") {
        bytes.extend_from_slice(b"ply\n");
    }
    bytes.extend_from_slice(data);
    if let Ok(m) = read_bytes(&bytes, Some(MeshFormat::PlyBinary), "fuzz", &LIMITS) {
        let n = m.positions.len();
        assert!(m.faces.iter().flatten().all(|&i| (i as usize) < n));
        assert!(m.faces.len() as u64 <= LIMITS.max_faces);
        assert!(m.normals.as_ref().is_none_or(|ns| ns.len() == n));
    }
});
