//! Request → pipeline validation: the bytes are split into three meshes (with a declared format
//! each), packed arrays and a margin, decoded as the server decodes a request and run through
//! stage 1 (every check, plausibility included). An error names a field; nothing panics.
#![no_main]

use crownsmith_mesh::{MeshFormat, ReadLimits};
use crownsmith_pipeline::validate::validate_case_with;
use crownsmith_pipeline::{Case, Options, decode_mesh, packed_mesh};
use libfuzzer_sys::fuzz_target;

const LIMITS: ReadLimits = ReadLimits {
    max_vertices: 100_000,
    max_faces: 200_000,
    max_bytes: 1 << 20,
};

fn format(b: u8) -> Option<MeshFormat> {
    match b % 6 {
        1 => Some(MeshFormat::StlBinary),
        2 => Some(MeshFormat::StlAscii),
        3 => Some(MeshFormat::PlyBinary),
        4 => Some(MeshFormat::PlyAscii),
        5 => Some(MeshFormat::Obj),
        _ => None,
    }
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let (head, rest) = data.split_at(8);
    let parts: Vec<&[u8]> = rest.splitn(5, |&b| b == 0xFF).collect();
    let part = |i: usize| parts.get(i).copied().unwrap_or(&[]);
    let mesh = |field: &str, i: usize| {
        if head[i] & 0x80 != 0 {
            let p = part(i);
            let split = p.len() / 2 / 12 * 12;
            let idx: Vec<u32> = p[split..]
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            packed_mesh(field, &f32s(&p[..split]), &idx[..idx.len() / 3 * 3], &LIMITS)
        } else {
            decode_mesh(field, part(i), format(head[i]), &LIMITS)
        }
    };
    let (Ok(master), Ok(antagonist), Ok(die)) = (
        mesh("master_arch", 0),
        mesh("antagonist_arch", 1),
        mesh("die", 2),
    ) else {
        return;
    };
    let margin: Vec<[f64; 3]> = f32s(part(3))
        .chunks_exact(3)
        .map(|c| [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])])
        .collect();
    let case = Case {
        case_id: "fuzz".into(),
        tooth_fdi: u32::from(head[3]),
        master,
        antagonist,
        die,
        margin,
        crown_gt: None,
    };
    if let Err(e) = validate_case_with(&case, &Options::default()) {
        assert!(e.field().is_some(), "{e}");
    }
});
