//! Any bytes as `case.json` in a folder of tiny valid meshes: `load_case` errors or loads, and
//! never opens anything outside the folder (a file beside the folder is poisoned: reading it
//! would load a mesh with a vertex at 999 mm, which the assertion catches).
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use crownsmith_mesh::ReadLimits;
use crownsmith_pipeline::load_case;
use libfuzzer_sys::fuzz_target;

const TETRA: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";
const POISON: &str = "v 999 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";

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

fuzz_target!(|data: &[u8]| {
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
                assert!(m.positions.iter().all(|p| p[0] < 500.0), "read outside the folder");
            }
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
});
