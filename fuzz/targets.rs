//! The bodies of the fuzz targets that go beyond one reader, shared by `fuzz_targets/*.rs`
//! (cargo-fuzz, nightly) and the stable corpus replay `crates/pipeline/tests/fuzz_corpus.rs`
//! (`#[path]` modules), so what CI replays is exactly what the fuzzer checks. Each function
//! panics when an invariant breaks; that is the finding.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crownsmith_mesh::{MeshFormat, ReadLimits};
use crownsmith_pipeline::case::parse_margin;
use crownsmith_pipeline::validate::{check_margin, validate_case_with};
use crownsmith_pipeline::{Case, Options, decode_mesh, load_case, packed_mesh};

/// Any bytes as a margin-line file, then the margin check: errors never quote content (they
/// stay on one line).
pub fn margin_line(data: &[u8]) {
    match parse_margin(data, Path::new("m.xyz")) {
        Ok(m) => {
            let _ = check_margin(&m);
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}

const TETRA: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";
const POISON: &str = "v 999 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

/// A folder of tiny valid meshes and, beside it, a poisoned mesh (a vertex at 999 mm).
fn folder() -> &'static (tempfile::TempDir, PathBuf) {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    DIR.get_or_init(|| {
        let t = tempfile::tempdir().expect("tempdir");
        let case = t.path().join("case");
        std::fs::create_dir(&case).expect("mkdir");
        for n in ["a.obj", "b.obj", "c.obj"] {
            std::fs::write(case.join(n), TETRA).expect("write");
        }
        std::fs::write(case.join("m.xyz"), "0 0 0\n1 0 0\n0 1 0\n").expect("write");
        std::fs::write(t.path().join("outside.obj"), POISON).expect("write");
        (t, case)
    })
}

/// Any bytes as `case.json` in the folder of [`folder`]: `load_case` errors (in one line) or
/// loads, and never opens anything outside the folder (reading the poisoned file would load a
/// vertex at 999 mm). Not reentrant: one call at a time (it rewrites the folder's case.json).
pub fn case_json(data: &[u8]) {
    let (_t, case) = folder();
    std::fs::write(case.join("case.json"), data).expect("write case.json");
    let lim = ReadLimits {
        max_vertices: 1000,
        max_faces: 1000,
        max_bytes: 1 << 16,
    };
    match load_case(case, &lim) {
        Ok(c) => {
            for m in [&c.master, &c.antagonist, &c.die] {
                assert!(
                    m.positions.iter().all(|p| p[0] < 500.0),
                    "read outside the folder"
                );
            }
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}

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

/// Request → pipeline validation: the bytes are split into three meshes (with a declared format
/// each, or packed arrays) and a margin, decoded as the server decodes a request and run through
/// stage 1 (every check, plausibility included). An error names a field; nothing panics.
pub fn request_validation(data: &[u8]) {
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
            packed_mesh(
                field,
                &f32s(&p[..split]),
                &idx[..idx.len() / 3 * 3],
                &LIMITS,
            )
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
        margin_source: Default::default(),
        crown_gt: None,
    };
    if let Err(e) = validate_case_with(&case, &Options::default()) {
        assert!(e.field().is_some(), "{e}");
    }
}
