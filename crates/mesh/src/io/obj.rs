//! Wavefront OBJ: `v` and `f` records (polygons fan-triangulated); everything else ignored.

use super::{MeshData, ReadLimits, fan};
use crate::{MeshError, TriMesh};

const FORMAT: &str = "OBJ";

pub(super) fn read(bytes: &[u8], name: &str, limits: &ReadLimits) -> Result<MeshData, MeshError> {
    let text = String::from_utf8_lossy(bytes);
    let mut out = MeshData::default();
    let mut poly: Vec<u32> = Vec::new();
    let perr = |lineno: usize, detail: &str| MeshError::Parse {
        source_name: name.to_string(),
        format: FORMAT,
        detail: format!("line {}: {detail}", lineno + 1),
    };
    for (lineno, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let mut p = [0f32; 3];
                for v in &mut p {
                    *v = it
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| perr(lineno, "`v` needs three numbers"))?;
                }
                out.positions.push(p);
                if out.positions.len() as u64 > limits.max_vertices {
                    return Err(MeshError::TooLarge {
                        source_name: name.to_string(),
                        what: "vertex count",
                        count: out.positions.len() as u64,
                        limit: limits.max_vertices,
                    });
                }
            }
            Some("f") => {
                poly.clear();
                let n = out.positions.len() as i64;
                for tok in it {
                    let first = tok.split('/').next().unwrap_or("");
                    let raw: i64 = first.parse().map_err(|_| {
                        perr(lineno, &format!("bad face index `{}`", super::quote(tok)))
                    })?;
                    // 1-based; negative counts back from the last vertex read so far.
                    let idx = if raw > 0 { raw - 1 } else { n + raw };
                    if raw == 0 || idx < 0 || idx >= n {
                        return Err(MeshError::IndexOutOfRange {
                            source_name: name.to_string(),
                            face: out.faces.len(),
                            index: raw,
                            vertex_count: n as usize,
                        });
                    }
                    poly.push(idx as u32);
                    // The limit is checked before the polygon is triangulated (and while its
                    // indices are gathered), so a huge polygon costs no memory beyond the limit.
                    super::check_polygon(out.faces.len(), poly.len(), name, limits)?;
                }
                if poly.len() < 3 {
                    return Err(perr(lineno, "a face needs at least 3 vertices"));
                }
                fan(&poly, &mut out.faces);
            }
            _ => {}
        }
    }
    Ok(out)
}

pub(super) fn write(mesh: &TriMesh) -> Vec<u8> {
    let mut s = String::with_capacity(mesh.positions.len() * 30 + mesh.faces.len() * 20);
    s += "# crownsmith OBJ, units mm\n";
    for p in &mesh.positions {
        s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
    }
    for f in &mesh.faces {
        s += &format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    s.into_bytes()
}
