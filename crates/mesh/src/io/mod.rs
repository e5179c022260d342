//! Mesh readers and writers: PLY (ascii, binary little/big endian), STL (binary, ascii), OBJ.
//!
//! Every reader works from bytes in memory (the gRPC server receives bytes; files are read whole
//! first, after a size check), validates what it reads and never sizes an allocation from an
//! unchecked header: declared counts are checked against [`ReadLimits`] and against the number
//! of bytes actually present before anything is reserved.
//!
//! # Behaviour
//! - Polygons (PLY faces, OBJ `f`) are triangulated as fans.
//! - STL files are welded: vertices with bit-identical coordinates become one vertex.
//! - PLY properties other than `x y z`, `nx ny nz` and the face index list are ignored.
//! - OBJ `vt`, `vn`, groups, materials are ignored; negative (relative) indices are supported.

mod obj;
mod ply;
mod stl;

use std::path::Path;

use crate::{MeshError, PointCloud, TriMesh};

/// File formats crownsmith reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// PLY, binary little endian (written by default).
    PlyBinary,
    /// PLY, ascii.
    PlyAscii,
    /// STL, binary (the dental exchange format).
    StlBinary,
    /// STL, ascii.
    StlAscii,
    /// Wavefront OBJ.
    Obj,
}

impl MeshFormat {
    /// Format from a file extension (`ply` → binary PLY, `stl` → binary STL, `obj`).
    pub fn from_extension(path: &Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "ply" => Some(MeshFormat::PlyBinary),
            "stl" => Some(MeshFormat::StlBinary),
            "obj" => Some(MeshFormat::Obj),
            _ => None,
        }
    }

    /// Name used in messages.
    pub fn name(self) -> &'static str {
        match self {
            MeshFormat::PlyBinary | MeshFormat::PlyAscii => "PLY",
            MeshFormat::StlBinary | MeshFormat::StlAscii => "STL",
            MeshFormat::Obj => "OBJ",
        }
    }

    /// Guess the format from the first bytes of the content.
    pub fn sniff(bytes: &[u8]) -> Option<MeshFormat> {
        if bytes.starts_with(b"ply") {
            return Some(MeshFormat::PlyBinary); // the header says ascii or binary
        }
        if stl::looks_binary(bytes) {
            return Some(MeshFormat::StlBinary);
        }
        let head = &bytes[..bytes.len().min(1024)];
        let text = String::from_utf8_lossy(head);
        let trimmed = text.trim_start();
        if trimmed.starts_with("solid") {
            return Some(MeshFormat::StlAscii);
        }
        if text
            .lines()
            .any(|l| l.starts_with("v ") || l.starts_with("f ") || l.starts_with("vn "))
        {
            return Some(MeshFormat::Obj);
        }
        if bytes.len() >= 84 {
            // A binary STL whose header happens to start with "solid": checked by size above.
            return None;
        }
        None
    }
}

/// Limits applied while reading. Defaults suit dental scans (a full-arch intraoral scan is
/// typically 100k–500k triangles).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadLimits {
    /// Maximum number of vertices (default 5,000,000).
    pub max_vertices: u64,
    /// Maximum number of triangles after triangulation (default 10,000,000).
    pub max_faces: u64,
    /// Maximum input size in bytes (default 1 GiB).
    pub max_bytes: u64,
}

impl Default for ReadLimits {
    fn default() -> Self {
        ReadLimits {
            max_vertices: 5_000_000,
            max_faces: 10_000_000,
            max_bytes: 1 << 30,
        }
    }
}

/// What a reader produces: vertices, optional per-vertex normals, triangles.
#[derive(Debug, Clone, Default)]
pub struct MeshData {
    /// Vertex positions, mm.
    pub positions: Vec<[f32; 3]>,
    /// Per-vertex normals when the file has them (PLY `nx ny nz`), not normalised.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Triangles.
    pub faces: Vec<[u32; 3]>,
}

impl MeshData {
    /// The triangle mesh (normals dropped).
    pub fn into_mesh(self) -> TriMesh {
        TriMesh {
            positions: self.positions,
            faces: self.faces,
        }
    }

    /// The point cloud (faces dropped, normals normalised; zero normals stay zero).
    pub fn into_point_cloud(self) -> PointCloud {
        let normals = self
            .normals
            .map(|ns| ns.into_iter().map(normalize_or_zero).collect());
        PointCloud {
            positions: self.positions,
            normals,
        }
    }
}

fn normalize_or_zero(n: [f32; 3]) -> [f32; 3] {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 && l.is_finite() {
        [n[0] / l, n[1] / l, n[2] / l]
    } else {
        [0.0; 3]
    }
}

/// Read a regular file whole (at most `limits.max_bytes`; devices, FIFOs, sockets and folders
/// are refused without blocking) and parse it; the format comes from the content when it is
/// recognisable, else from the extension.
///
/// # Errors
/// Any [`MeshError`]; the message names `path`.
pub fn read_path(path: &Path, limits: &ReadLimits) -> Result<MeshData, MeshError> {
    let name = path.display().to_string();
    let io_err = |error| MeshError::Io {
        source_name: name.clone(),
        error,
    };
    let bytes = read_regular_file(path, limits.max_bytes).map_err(|e| match e {
        ReadFileError::Io(error) => io_err(error),
        ReadFileError::NotRegular => MeshError::Io {
            source_name: name.clone(),
            error: std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "not a regular file (a device, FIFO, socket or folder); name a mesh file",
            ),
        },
        ReadFileError::TooLarge(count) => MeshError::TooLarge {
            source_name: name.clone(),
            what: "file size in bytes",
            count,
            limit: limits.max_bytes,
        },
    })?;
    let hint = MeshFormat::from_extension(path);
    read_bytes(&bytes, hint, &name, limits)
}

/// Why [`read_regular_file`] refused or failed.
#[derive(Debug)]
enum ReadFileError {
    /// Opening, stat or reading failed.
    Io(std::io::Error),
    /// A device, FIFO, socket or folder.
    NotRegular,
    /// More bytes than the cap (the size found, or cap + 1 when it grew while being read).
    TooLarge(u64),
}

/// The bytes of the regular file at `path`, at most `cap` of them. Opened without blocking (a
/// FIFO cannot stall the open), checked to be a regular file on the opened handle (so
/// `/dev/zero`, whose size reads as 0, is refused instead of read forever), and read through a
/// `cap + 1` limit (a file that grows after the check cannot exceed it).
fn read_regular_file(path: &Path, cap: u64) -> Result<Vec<u8>, ReadFileError> {
    use std::io::Read;
    let mut open = std::fs::OpenOptions::new();
    open.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // Only FIFOs and devices notice O_NONBLOCK; regular files read normally.
        open.custom_flags(libc::O_NONBLOCK);
    }
    let file = open.open(path).map_err(ReadFileError::Io)?;
    let meta = file.metadata().map_err(ReadFileError::Io)?;
    if !meta.is_file() {
        return Err(ReadFileError::NotRegular);
    }
    if meta.len() > cap {
        return Err(ReadFileError::TooLarge(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(ReadFileError::Io)?;
    if bytes.len() as u64 > cap {
        return Err(ReadFileError::TooLarge(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Parse bytes; `hint` is used when sniffing the content is inconclusive. `source_name` names
/// the input in errors (a path or a request field).
///
/// # Errors
/// Any [`MeshError`].
pub fn read_bytes(
    bytes: &[u8],
    hint: Option<MeshFormat>,
    source_name: &str,
    limits: &ReadLimits,
) -> Result<MeshData, MeshError> {
    if bytes.len() as u64 > limits.max_bytes {
        return Err(MeshError::TooLarge {
            source_name: source_name.to_string(),
            what: "size in bytes",
            count: bytes.len() as u64,
            limit: limits.max_bytes,
        });
    }
    if bytes.is_empty() {
        return Err(MeshError::Empty {
            source_name: source_name.to_string(),
            detail: "the file is empty (0 bytes)".into(),
        });
    }
    let format = match (MeshFormat::sniff(bytes), hint) {
        (Some(f), _) => f,
        (None, Some(h)) => h,
        (None, None) => {
            return Err(MeshError::UnknownFormat {
                source_name: source_name.to_string(),
                detail: "neither a PLY, STL nor OBJ signature was found".into(),
            });
        }
    };
    let data = match format {
        MeshFormat::PlyBinary | MeshFormat::PlyAscii => ply::read(bytes, source_name, limits)?,
        MeshFormat::StlBinary => stl::read_binary(bytes, source_name, limits)?,
        MeshFormat::StlAscii => stl::read_ascii(bytes, source_name, limits)?,
        MeshFormat::Obj => obj::read(bytes, source_name, limits)?,
    };
    crate::types::check_finite(&data.positions, source_name)?;
    if data.positions.is_empty() {
        return Err(MeshError::Empty {
            source_name: source_name.to_string(),
            detail: "the mesh has no vertices".into(),
        });
    }
    let n = data.positions.len();
    for (fi, f) in data.faces.iter().enumerate() {
        if let Some(&i) = f.iter().find(|&&i| i as usize >= n) {
            return Err(MeshError::IndexOutOfRange {
                source_name: source_name.to_string(),
                face: fi,
                index: i64::from(i),
                vertex_count: n,
            });
        }
    }
    Ok(data)
}

/// Read a triangle mesh (a PLY without faces gives a mesh with no faces).
///
/// # Errors
/// Any [`MeshError`]; the message names `path`.
pub fn read_mesh(path: &Path, limits: &ReadLimits) -> Result<TriMesh, MeshError> {
    Ok(read_path(path, limits)?.into_mesh())
}

/// Read points (and normals, when the file has them) from any supported file.
///
/// # Errors
/// Any [`MeshError`]; the message names `path`.
pub fn read_point_cloud(path: &Path, limits: &ReadLimits) -> Result<PointCloud, MeshError> {
    Ok(read_path(path, limits)?.into_point_cloud())
}

/// Serialise a mesh (and optional per-vertex normals, PLY only) to bytes.
pub fn write_bytes(mesh: &TriMesh, normals: Option<&[[f32; 3]]>, format: MeshFormat) -> Vec<u8> {
    match format {
        MeshFormat::PlyBinary => ply::write(mesh, normals, true),
        MeshFormat::PlyAscii => ply::write(mesh, normals, false),
        MeshFormat::StlBinary => stl::write_binary(mesh),
        MeshFormat::StlAscii => stl::write_ascii(mesh),
        MeshFormat::Obj => obj::write(mesh),
    }
}

/// Write a mesh to `path`; the format comes from the extension (`.ply` binary, `.stl` binary, `.obj`).
///
/// # Errors
/// [`MeshError::UnknownFormat`] for another extension, [`MeshError::Io`] when writing fails.
pub fn write_mesh(path: &Path, mesh: &TriMesh) -> Result<(), MeshError> {
    let name = path.display().to_string();
    let format = MeshFormat::from_extension(path).ok_or_else(|| MeshError::UnknownFormat {
        source_name: name.clone(),
        detail: "the output extension must be .ply, .stl or .obj".into(),
    })?;
    write_with_format(path, mesh, None, format)
}

/// Write points with normals as a vertex-only binary PLY (`x y z nx ny nz`).
///
/// # Errors
/// [`MeshError::Io`] when writing fails.
pub fn write_point_cloud(path: &Path, cloud: &PointCloud) -> Result<(), MeshError> {
    let mesh = TriMesh {
        positions: cloud.positions.clone(),
        faces: Vec::new(),
    };
    write_with_format(path, &mesh, cloud.normals.as_deref(), MeshFormat::PlyBinary)
}

/// Write with an explicit format (atomically: a temporary file renamed into place).
///
/// # Errors
/// [`MeshError::Io`] when writing fails.
pub fn write_with_format(
    path: &Path,
    mesh: &TriMesh,
    normals: Option<&[[f32; 3]]>,
    format: MeshFormat,
) -> Result<(), MeshError> {
    let name = path.display().to_string();
    let bytes = write_bytes(mesh, normals, format);
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("mesh")
    ));
    std::fs::write(&tmp, &bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|error| MeshError::Io {
            source_name: name,
            error,
        })
}

/// Fails when a polygon of `corners` vertices, fan-triangulated after `faces` triangles, would
/// exceed `limits.max_faces`; called as the corners are gathered, before anything is pushed.
pub(crate) fn check_polygon(
    faces: usize,
    corners: usize,
    name: &str,
    limits: &ReadLimits,
) -> Result<(), MeshError> {
    let total = faces as u64 + corners.saturating_sub(2) as u64;
    if total > limits.max_faces {
        return Err(MeshError::TooLarge {
            source_name: name.to_string(),
            what: "triangle count (after triangulating polygons)",
            count: total,
            limit: limits.max_faces,
        });
    }
    Ok(())
}

/// A token from a file, made safe to put in a message: at most 32 characters, control
/// characters escaped (a message must not carry file contents into logs or reports).
pub(crate) fn quote(token: &str) -> String {
    let mut out: String = token
        .chars()
        .take(32)
        .flat_map(|c| {
            if c.is_control() {
                c.escape_default().collect::<Vec<_>>()
            } else {
                vec![c]
            }
        })
        .collect();
    if token.chars().nth(32).is_some() {
        out.push('…');
    }
    out
}

/// Fan-triangulate a polygon given as indices; pushes `n − 2` triangles.
pub(crate) fn fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    for w in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[w], poly[w + 1]]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> TriMesh {
        TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.5, 0.0, 0.0],
                [0.0, 1.25, 0.0],
                [0.0, 0.0, 1.0],
            ],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn round_trip_every_format_exactly() {
        let m = tetra();
        for f in [
            MeshFormat::PlyBinary,
            MeshFormat::PlyAscii,
            MeshFormat::StlBinary,
            MeshFormat::StlAscii,
            MeshFormat::Obj,
        ] {
            let bytes = write_bytes(&m, None, f);
            let back = read_bytes(&bytes, None, "t", &ReadLimits::default())
                .unwrap()
                .into_mesh();
            assert_eq!(back.positions.len(), 4, "{f:?}");
            // Welded STL may reorder vertices: compare triangles as coordinates.
            let tri = |mesh: &TriMesh, i: usize| mesh.faces[i].map(|v| mesh.positions[v as usize]);
            for i in 0..m.faces.len() {
                assert_eq!(tri(&m, i), tri(&back, i), "{f:?} face {i}");
            }
        }
    }

    #[test]
    fn point_cloud_with_normals_round_trips() {
        let cloud = PointCloud {
            positions: vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
            normals: Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
        };
        let mesh = TriMesh {
            positions: cloud.positions.clone(),
            faces: vec![],
        };
        let bytes = write_bytes(&mesh, cloud.normals.as_deref(), MeshFormat::PlyBinary);
        let back = read_bytes(&bytes, None, "t", &ReadLimits::default())
            .unwrap()
            .into_point_cloud();
        assert_eq!(back, cloud);
    }
}
