//! A corpus of broken and hostile files: each gives its typed error, none panics, none allocates
//! from an unchecked header.

use crownsmith_mesh::io::{MeshFormat, read_bytes, read_mesh, write_bytes};
use crownsmith_mesh::{MeshError, ReadLimits, TriMesh};

fn tetra() -> TriMesh {
    TriMesh {
        positions: vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ],
        faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    }
}

fn read(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    read_bytes(bytes, None, "field die", &ReadLimits::default()).map(|d| d.into_mesh())
}

#[test]
fn empty_input() {
    assert!(matches!(read(b""), Err(MeshError::Empty { .. })));
    let e = read(b"").unwrap_err().to_string();
    assert!(e.contains("field die"), "{e}");
}

#[test]
fn truncated_binary_stl() {
    let mut b = write_bytes(&tetra(), None, MeshFormat::StlBinary);
    b.truncate(b.len() - 30);
    assert!(
        matches!(read(&b), Err(MeshError::Truncated { .. })),
        "{:?}",
        read(&b)
    );
}

#[test]
fn stl_header_claiming_1e8_triangles_is_refused_before_allocation() {
    let mut b = vec![0u8; 84 + 50];
    b[80..84].copy_from_slice(&100_000_000u32.to_le_bytes());
    assert!(
        matches!(
            read(&b),
            Err(MeshError::TooLarge {
                count: 100_000_000,
                ..
            })
        ),
        "{:?}",
        read(&b)
    );
    let lim = ReadLimits {
        max_faces: u64::MAX,
        ..ReadLimits::default()
    };
    let r = read_bytes(&b, None, "x", &lim);
    assert!(matches!(r, Err(MeshError::Truncated { .. })), "{r:?}");
}

#[test]
fn stl_with_zero_triangles() {
    let b = vec![0u8; 84];
    assert!(matches!(
        read_bytes(&b, Some(MeshFormat::StlBinary), "x", &ReadLimits::default()),
        Err(MeshError::Empty { .. })
    ));
}

#[test]
fn ply_header_lying_about_faces() {
    let mut b = write_bytes(&tetra(), None, MeshFormat::PlyBinary);
    let text = String::from_utf8_lossy(&b).to_string();
    let pos = text.find("element face 4").unwrap();
    let fake = b"element face 100000000";
    b.splice(pos..pos + "element face 4".len(), fake.iter().copied());
    assert!(
        matches!(
            read(&b),
            Err(MeshError::TooLarge {
                count: 100_000_000,
                ..
            })
        ),
        "{:?}",
        read(&b)
    );
    // Within the limits but beyond the bytes present: truncated.
    let mut b = write_bytes(&tetra(), None, MeshFormat::PlyBinary);
    let pos = String::from_utf8_lossy(&b).find("element face 4").unwrap();
    b.splice(pos..pos + 14, b"element face 9000000".iter().copied());
    assert!(
        matches!(read(&b), Err(MeshError::Truncated { .. })),
        "{:?}",
        read(&b)
    );
}

#[test]
fn truncated_ply_payload() {
    let mut b = write_bytes(&tetra(), None, MeshFormat::PlyBinary);
    b.truncate(b.len() - 7);
    assert!(
        matches!(read(&b), Err(MeshError::Truncated { .. })),
        "{:?}",
        read(&b)
    );
    let mut a = write_bytes(&tetra(), None, MeshFormat::PlyAscii);
    a.truncate(a.len() - 12);
    let r = read(&a);
    assert!(
        matches!(
            r,
            Err(MeshError::Truncated { .. }) | Err(MeshError::Parse { .. })
        ),
        "{r:?}"
    );
}

#[test]
fn non_finite_coordinates() {
    let ply = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 nan 0\n0 1 0\n";
    // ply-rs-bw's ascii grammar has no `nan`: a parse error naming the line.
    assert!(
        matches!(read(ply), Err(MeshError::Parse { .. })),
        "{:?}",
        read(ply)
    );
    let mut bin = write_bytes(&tetra(), None, MeshFormat::PlyBinary);
    let start = String::from_utf8_lossy(&bin).find("end_header\n").unwrap() + 11;
    bin[start + 12 + 4..start + 12 + 8].copy_from_slice(&f32::INFINITY.to_le_bytes());
    assert!(
        matches!(read(&bin), Err(MeshError::NonFinite { vertex: 1, .. })),
        "{:?}",
        read(&bin)
    );
    let obj = b"v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n";
    assert!(
        matches!(read(obj), Err(MeshError::NonFinite { vertex: 1, .. })),
        "{:?}",
        read(obj)
    );
    let mut stl = write_bytes(&tetra(), None, MeshFormat::StlBinary);
    stl[84 + 12..84 + 16].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(
        matches!(read(&stl), Err(MeshError::NonFinite { .. })),
        "{:?}",
        read(&stl)
    );
}

#[test]
fn face_index_out_of_range() {
    let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n";
    assert!(
        matches!(read(obj), Err(MeshError::IndexOutOfRange { index: 4, .. })),
        "{:?}",
        read(obj)
    );
    let ply = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n";
    assert!(
        matches!(read(ply), Err(MeshError::IndexOutOfRange { index: 7, .. })),
        "{:?}",
        read(ply)
    );
    let neg = b"v 0 0 0\nf -1 -2 -3\n";
    assert!(matches!(read(neg), Err(MeshError::IndexOutOfRange { .. })));
}

#[test]
fn garbage_and_unknown_format() {
    assert!(matches!(
        read(b"hello world, not a mesh"),
        Err(MeshError::UnknownFormat { .. })
    ));
    let r = read(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n");
    assert!(matches!(r, Err(MeshError::Unsupported { .. })), "{r:?}");
    assert!(matches!(
        read(b"ply\nthis is no header"),
        Err(MeshError::Parse { .. })
    ));
    assert!(matches!(
        read(b"solid x\nfacet normal 0 0 1\n outer loop\n vertex 0 0\n"),
        Err(MeshError::Parse { .. })
    ));
}

#[test]
fn vertex_limit_is_configurable() {
    let b = write_bytes(&tetra(), None, MeshFormat::PlyBinary);
    let lim = ReadLimits {
        max_vertices: 3,
        ..ReadLimits::default()
    };
    assert!(matches!(
        read_bytes(&b, None, "x", &lim),
        Err(MeshError::TooLarge {
            what: "declared vertex count",
            ..
        })
    ));
    let obj = write_bytes(&tetra(), None, MeshFormat::Obj);
    assert!(matches!(
        read_bytes(&obj, None, "x", &lim),
        Err(MeshError::TooLarge { .. })
    ));
}

#[test]
fn missing_file_names_the_path() {
    let e = read_mesh(
        std::path::Path::new("/nonexistent/die.stl"),
        &ReadLimits::default(),
    )
    .unwrap_err();
    assert!(matches!(e, MeshError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/die.stl"));
}

#[test]
fn stl_welds_and_files_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    for ext in ["stl", "ply", "obj"] {
        let p = dir.path().join(format!("m.{ext}"));
        crownsmith_mesh::io::write_mesh(&p, &tetra()).unwrap();
        let back = read_mesh(&p, &ReadLimits::default()).unwrap();
        assert_eq!(back.positions.len(), 4, "{ext}: welded to 4 vertices");
        assert_eq!(back.faces.len(), 4);
        assert!(
            crownsmith_mesh::topology::MeshReport::of(&back).closed_oriented,
            "{ext}"
        );
    }
}

/// Runs `f` on a thread and fails the test when it has not returned after `secs` (a reader that
/// loops on a declared count never returns).
fn within<T: Send + 'static>(secs: u64, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(std::time::Duration::from_secs(secs))
        .expect("the reader did not return: unbounded work from a tiny file")
}

#[test]
fn ply_element_without_properties_cannot_loop_on_its_declared_count() {
    for encoding in ["binary_little_endian", "binary_big_endian", "ascii"] {
        let mut b = format!(
            "ply\nformat {encoding} 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nelement junk 9223372036854775807\nend_header\n"
        )
        .into_bytes();
        b.extend_from_slice(b"\n");
        let r = within(20, move || read(&b).map(|m| m.positions.len()));
        let e = r.expect_err("a property-less element with a huge count is refused");
        let msg = e.to_string();
        assert!(msg.contains("junk"), "{encoding}: {msg}");
    }
}

#[test]
fn polygon_triangle_count_is_checked_before_triangulating() {
    let lim = ReadLimits {
        max_faces: 10,
        ..ReadLimits::default()
    };
    // One 12-gon = 10 triangles fits; one 13-gon (11 triangles) does not.
    let obj = |n: usize| {
        let mut s = String::new();
        for i in 0..n {
            let a = i as f32 / n as f32 * std::f32::consts::TAU;
            s += &format!("v {} {} 0\n", a.cos(), a.sin());
        }
        s += "f";
        for i in 1..=n {
            s += &format!(" {i}");
        }
        s += "\n";
        s.into_bytes()
    };
    assert_eq!(
        read_bytes(&obj(12), None, "x", &lim)
            .expect("fits")
            .faces
            .len(),
        10
    );
    let e = read_bytes(&obj(13), None, "x", &lim).unwrap_err();
    assert!(matches!(e, MeshError::TooLarge { count: 11, .. }), "{e:?}");
}

/// `read_path` (the CLI's `generate --master/--die`, `reconstruct --points`) reads regular files
/// only: `/dev/zero` (size 0, endless content) and a FIFO with no writer would otherwise grow
/// memory without bound or block forever; a folder is refused too. Each answer names the path.
#[cfg(unix)]
#[test]
fn devices_fifos_and_folders_are_refused_without_reading_or_blocking() {
    use crownsmith_mesh::io::read_path;
    let limits = ReadLimits::default();
    let dir = tempfile::tempdir().expect("tempdir");
    let fifo = dir.path().join("die.stl");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo");
    assert!(made.success());
    let zero = std::path::Path::new("/dev/zero");
    for path in [zero, fifo.as_path(), dir.path()] {
        let t = std::time::Instant::now();
        let e = read_path(path, &limits).unwrap_err().to_string();
        assert!(
            t.elapsed() < std::time::Duration::from_secs(5),
            "{}: took {:?}",
            path.display(),
            t.elapsed()
        );
        assert!(e.contains(&path.display().to_string()), "{e}");
        assert!(e.contains("not a regular file"), "{e}");
    }
}

/// A file larger than `max_bytes` is refused with the limit named, before it is parsed.
#[test]
fn a_file_over_the_byte_limit_is_refused_with_the_limit() {
    use crownsmith_mesh::io::{read_path, write_mesh};
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("die.stl");
    write_mesh(&path, &tetra()).expect("write");
    let limits = ReadLimits {
        max_bytes: 100,
        ..ReadLimits::default()
    };
    let e = read_path(&path, &limits).unwrap_err();
    assert!(matches!(e, MeshError::TooLarge { limit: 100, .. }), "{e}");
    assert!(read_path(&path, &ReadLimits::default()).is_ok());
}

/// A PLY parser error names the line but never quotes it: the text is file content (possibly
/// another patient's data, or terminal escape codes) and would reach logs and batch reports.
#[test]
fn ply_errors_name_the_line_without_quoting_it() {
    let header = b"ply\nformat ascii 1.0\nSECRET-PATIENT \x1b[31m red\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
    let payload = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 SECRET-PATIENT\x1b[31m 0\n0 1 0\n";
    for bytes in [&header[..], &payload[..]] {
        let e = read_bytes(bytes, None, "field die", &ReadLimits::default())
            .map(|d| d.into_mesh())
            .unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, MeshError::Parse { .. }), "{msg}");
        assert!(!msg.contains("SECRET"), "{msg}");
        assert!(!msg.contains('\x1b'), "{msg}");
        assert!(msg.contains("field die"), "{msg}");
    }
}
