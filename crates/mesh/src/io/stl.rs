//! STL reading (binary and ascii, welding identical vertices) and writing.

use std::collections::HashMap;

use super::{MeshData, ReadLimits};
use crate::{MeshError, TriMesh};

const FORMAT: &str = "STL";

/// A binary STL has exactly 84 + 50·n bytes where n is the count at byte 80.
pub(super) fn looks_binary(bytes: &[u8]) -> bool {
    if bytes.len() < 84 {
        return false;
    }
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
    let expected = 84 + 50 * n;
    // Exact size, or (a truncated or padded binary file) control bytes where text would be.
    let control = bytes[..bytes.len().min(512)]
        .iter()
        .any(|&b| b == 0 || (b < 32 && !matches!(b, b'\t' | b'\n' | b'\r')) || b == 127);
    bytes.len() as u64 == expected || control
}

struct Welder {
    map: HashMap<[u32; 3], u32>,
    data: MeshData,
}

impl Welder {
    fn new() -> Self {
        Welder {
            map: HashMap::new(),
            data: MeshData::default(),
        }
    }
    fn vertex(&mut self, p: [f32; 3]) -> u32 {
        // +0.0 and -0.0 are the same point.
        let key = p.map(|v| if v == 0.0 { 0 } else { v.to_bits() });
        let next = self.data.positions.len() as u32;
        *self.map.entry(key).or_insert_with(|| {
            self.data.positions.push(p);
            next
        })
    }
}

pub(super) fn read_binary(
    bytes: &[u8],
    name: &str,
    limits: &ReadLimits,
) -> Result<MeshData, MeshError> {
    if bytes.len() < 84 {
        return Err(MeshError::Truncated {
            source_name: name.to_string(),
            format: FORMAT,
            detail: format!("{} bytes, a binary STL has at least 84", bytes.len()),
        });
    }
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
    if n > limits.max_faces {
        return Err(MeshError::TooLarge {
            source_name: name.to_string(),
            what: "declared triangle count",
            count: n,
            limit: limits.max_faces,
        });
    }
    let needed = 84 + 50 * n;
    if (bytes.len() as u64) < needed {
        return Err(MeshError::Truncated {
            source_name: name.to_string(),
            format: FORMAT,
            detail: format!(
                "the header declares {n} triangles ({needed} bytes) but the file has {} bytes",
                bytes.len()
            ),
        });
    }
    if n == 0 {
        return Err(MeshError::Empty {
            source_name: name.to_string(),
            detail: "the STL file declares 0 triangles".into(),
        });
    }
    let mut w = Welder::new();
    w.data.faces.reserve(n as usize);
    for t in 0..n as usize {
        let rec = &bytes[84 + 50 * t..84 + 50 * (t + 1)];
        let mut f = [0u32; 3];
        for (c, slot) in f.iter_mut().enumerate() {
            let o = 12 + 12 * c;
            let mut p = [0f32; 3];
            for (d, v) in p.iter_mut().enumerate() {
                let b = &rec[o + 4 * d..o + 4 * d + 4];
                *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
            if let Some(v) = p.iter().find(|v| !v.is_finite()) {
                return Err(MeshError::NonFinite {
                    source_name: name.to_string(),
                    vertex: 3 * t + c,
                    value: v.to_string(),
                });
            }
            *slot = w.vertex(p);
        }
        w.data.faces.push(f);
    }
    check_vertex_limit(&w.data, name, limits)?;
    Ok(w.data)
}

fn check_vertex_limit(data: &MeshData, name: &str, limits: &ReadLimits) -> Result<(), MeshError> {
    if data.positions.len() as u64 > limits.max_vertices {
        return Err(MeshError::TooLarge {
            source_name: name.to_string(),
            what: "vertex count",
            count: data.positions.len() as u64,
            limit: limits.max_vertices,
        });
    }
    Ok(())
}

pub(super) fn read_ascii(
    bytes: &[u8],
    name: &str,
    limits: &ReadLimits,
) -> Result<MeshData, MeshError> {
    let text = std::str::from_utf8(bytes).map_err(|e| MeshError::Parse {
        source_name: name.to_string(),
        format: FORMAT,
        detail: format!("ascii STL is not valid UTF-8 ({e})"),
    })?;
    let mut w = Welder::new();
    let mut corner: Vec<u32> = Vec::with_capacity(3);
    let mut in_loop = false;
    for (lineno, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("outer") => {
                in_loop = true;
                corner.clear();
            }
            Some("vertex") => {
                let mut p = [0f32; 3];
                for v in &mut p {
                    *v =
                        it.next()
                            .and_then(|s| s.parse().ok())
                            .ok_or_else(|| MeshError::Parse {
                                source_name: name.to_string(),
                                format: FORMAT,
                                detail: format!(
                                    "line {}: `vertex` needs three numbers",
                                    lineno + 1
                                ),
                            })?;
                }
                if let Some(v) = p.iter().find(|v| !v.is_finite()) {
                    return Err(MeshError::NonFinite {
                        source_name: name.to_string(),
                        vertex: w.data.positions.len(),
                        value: v.to_string(),
                    });
                }
                corner.push(w.vertex(p));
                super::check_polygon(w.data.faces.len(), corner.len(), name, limits)?;
            }
            Some("endloop") => {
                if !in_loop || corner.len() < 3 {
                    return Err(MeshError::Parse {
                        source_name: name.to_string(),
                        format: FORMAT,
                        detail: format!(
                            "line {}: a facet loop needs 3 vertices, found {}",
                            lineno + 1,
                            corner.len()
                        ),
                    });
                }
                super::fan(&corner, &mut w.data.faces);
                in_loop = false;
            }
            _ => {}
        }
    }
    if in_loop {
        return Err(MeshError::Truncated {
            source_name: name.to_string(),
            format: FORMAT,
            detail: "the last facet has no `endloop`".into(),
        });
    }
    if w.data.faces.is_empty() {
        return Err(MeshError::Empty {
            source_name: name.to_string(),
            detail: "the ascii STL file has no facet".into(),
        });
    }
    check_vertex_limit(&w.data, name, limits)?;
    Ok(w.data)
}

fn face_normal(m: &TriMesh, f: usize) -> [f32; 3] {
    let [a, b, c] = m.triangle(f);
    let n = crate::types::v3::cross(crate::types::v3::sub(b, a), crate::types::v3::sub(c, a));
    let l = crate::types::v3::norm(n);
    if l > 0.0 {
        [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
    } else {
        [0.0; 3]
    }
}

pub(super) fn write_binary(mesh: &TriMesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * mesh.faces.len());
    let mut header = [0u8; 80];
    let text = b"crownsmith binary STL, units mm";
    header[..text.len()].copy_from_slice(text);
    out.extend_from_slice(&header);
    out.extend_from_slice(&(mesh.faces.len() as u32).to_le_bytes());
    for (fi, f) in mesh.faces.iter().enumerate() {
        for v in face_normal(mesh, fi) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for &i in f {
            for v in mesh.positions[i as usize] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}

pub(super) fn write_ascii(mesh: &TriMesh) -> Vec<u8> {
    let mut s = String::from("solid crownsmith\n");
    for (fi, f) in mesh.faces.iter().enumerate() {
        let n = face_normal(mesh, fi);
        s += &format!("facet normal {} {} {}\n outer loop\n", n[0], n[1], n[2]);
        for &i in f {
            let p = mesh.positions[i as usize];
            s += &format!("  vertex {} {} {}\n", p[0], p[1], p[2]);
        }
        s += " endloop\nendfacet\n";
    }
    s += "endsolid crownsmith\n";
    s.into_bytes()
}
