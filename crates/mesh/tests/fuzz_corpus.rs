//! Replays the checked-in fuzz corpus (`fuzz/corpus/read_{stl,ply,obj}`, seeds plus every input
//! that once crashed or hung a reader) through the readers on stable, as CI does: each input
//! gives a mesh or a typed error, within a bounded time, never a panic.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::{MeshFormat, read_bytes};

fn corpus(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{} is empty", dir.display());
    files
}

const LIMITS: ReadLimits = ReadLimits {
    max_vertices: 200_000,
    max_faces: 400_000,
    max_bytes: 1 << 22,
};

fn replay(target: &str, hints: &[MeshFormat], prefix_ply: bool) {
    for path in corpus(target) {
        let mut bytes = std::fs::read(&path).expect("read");
        if prefix_ply && !bytes.starts_with(b"ply") {
            bytes.splice(0..0, b"ply\n".iter().copied());
        }
        let hints = hints.to_vec();
        let name = path.display().to_string();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for h in hints {
                if let Ok(m) = read_bytes(&bytes, Some(h), "corpus", &LIMITS) {
                    let n = m.positions.len();
                    assert!(m.faces.iter().flatten().all(|&i| (i as usize) < n));
                    assert!(m.faces.len() as u64 <= LIMITS.max_faces);
                }
            }
            let _ = tx.send(());
        });
        rx.recv_timeout(Duration::from_secs(20))
            .unwrap_or_else(|_| panic!("{name}: the reader panicked or did not return"));
    }
}

#[test]
fn stl_corpus() {
    replay(
        "read_stl",
        &[MeshFormat::StlBinary, MeshFormat::StlAscii],
        false,
    );
}

#[test]
fn ply_corpus() {
    replay("read_ply", &[MeshFormat::PlyBinary], true);
}

#[test]
fn obj_corpus() {
    replay("read_obj", &[MeshFormat::Obj], false);
}
