//! PLY reading through `ply-rs-bw` (ascii and binary), and a direct binary/ascii writer.
//!
//! The writer is a few lines of direct serialisation: `ply-rs-bw`'s writer needs a hash map per
//! element, which is slow for the 10⁵–10⁶ elements of a dental scan.

use std::io::{BufReader, Cursor};

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    Encoding, Property, PropertyAccess, PropertyAccessResult, PropertyType, ScalarType,
};

use super::{MeshData, ReadLimits, fan};
use crate::{MeshError, TriMesh};

const FORMAT: &str = "PLY";

#[derive(Default)]
struct Vertex {
    p: [f32; 3],
    n: [f32; 3],
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }
    fn set_property(&mut self, key: &str, property: Property) -> PropertyAccessResult {
        let slot = match key {
            "x" => &mut self.p[0],
            "y" => &mut self.p[1],
            "z" => &mut self.p[2],
            "nx" => &mut self.n[0],
            "ny" => &mut self.n[1],
            "nz" => &mut self.n[2],
            _ => return PropertyAccessResult::Ignored,
        };
        *slot = match property {
            Property::Float(v) => v,
            Property::Double(v) => v as f32,
            Property::Char(v) => f32::from(v),
            Property::UChar(v) => f32::from(v),
            Property::Short(v) => f32::from(v),
            Property::UShort(v) => f32::from(v),
            Property::Int(v) => v as f32,
            Property::UInt(v) => v as f32,
            _ => return PropertyAccessResult::UnsupportedType,
        };
        PropertyAccessResult::Set
    }
}

#[derive(Default)]
struct Face {
    idx: Vec<i64>,
}

impl PropertyAccess for Face {
    fn new() -> Self {
        Face::default()
    }
    fn set_property(&mut self, key: &str, property: Property) -> PropertyAccessResult {
        if key != "vertex_indices" && key != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        self.idx = match property {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => return PropertyAccessResult::UnsupportedType,
        };
        PropertyAccessResult::Set
    }
}

/// Any other element: everything ignored.
struct Skip;

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
}

fn scalar_size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

fn header_end(bytes: &[u8]) -> Option<usize> {
    let pat = b"end_header";
    let pos = bytes.windows(pat.len()).position(|w| w == pat)?;
    let mut end = pos + pat.len();
    while end < bytes.len() && (bytes[end] == b'\r' || bytes[end] == b' ') {
        end += 1;
    }
    if end < bytes.len() && bytes[end] == b'\n' {
        end += 1;
    }
    Some(end)
}

/// `what`, prefixed by the line number when the parser's message `msg` starts with `Line N:`.
/// The parser quotes the offending line; that text is file content (it may be another
/// patient's data, or escape codes aimed at a terminal) and never goes into a message.
fn without_content(msg: &str, what: &str) -> String {
    msg.strip_prefix("Line ")
        .and_then(|rest| rest.split_once(':'))
        .and_then(|(n, _)| n.trim().parse::<usize>().ok())
        .map_or_else(|| what.to_string(), |n| format!("line {n}: {what}"))
}

pub(super) fn read(bytes: &[u8], name: &str, limits: &ReadLimits) -> Result<MeshData, MeshError> {
    let parse_err = |detail: String| MeshError::Parse {
        source_name: name.to_string(),
        format: FORMAT,
        detail,
    };
    let payload_start =
        header_end(bytes).ok_or_else(|| parse_err("no `end_header` line".into()))?;
    let mut reader = Reader::new(BufReader::new(Cursor::new(bytes)));
    let header = Parser::<Skip>::new()
        .read_header(&mut reader)
        .map_err(|e| {
            parse_err(without_content(
                &e.to_string(),
                "bad header (a line that is not a PLY header line)",
            ))
        })?;

    // Check declared counts before reading anything: limits, then what the bytes can hold.
    let remaining = (bytes.len() - payload_start.min(bytes.len())) as u64;
    let ascii = matches!(header.encoding, Encoding::Ascii);
    let lines_left = if ascii {
        bytes[payload_start.min(bytes.len())..]
            .iter()
            .filter(|&&b| b == b'\n')
            .count() as u64
            + 1
    } else {
        0
    };
    let mut min_needed: u64 = 0;
    let mut lines_needed: u64 = 0;
    let mut has_vertex = false;
    for (_, el) in &header.elements {
        let count = el.count as u64;
        match el.name.as_str() {
            "vertex" => {
                has_vertex = true;
                if count > limits.max_vertices {
                    return Err(MeshError::TooLarge {
                        source_name: name.to_string(),
                        what: "declared vertex count",
                        count,
                        limit: limits.max_vertices,
                    });
                }
                for c in ["x", "y", "z"] {
                    if !el.properties.contains_key(c) {
                        return Err(MeshError::Unsupported {
                            source_name: name.to_string(),
                            format: FORMAT,
                            detail: format!("the vertex element has no `{c}` property"),
                        });
                    }
                }
            }
            "face" if count > limits.max_faces => {
                return Err(MeshError::TooLarge {
                    source_name: name.to_string(),
                    what: "declared face count",
                    count,
                    limit: limits.max_faces,
                });
            }
            _ => {}
        }
        let per_element: u64 = el
            .properties
            .iter()
            .map(|(_, p)| match &p.data_type {
                PropertyType::Scalar(t) => scalar_size(t) as u64,
                PropertyType::List(t, _) => scalar_size(t) as u64,
            })
            .sum();
        if count > 0 && el.properties.is_empty() {
            // Such an element needs no payload bytes, so no size check bounds it: a header
            // declaring 10¹⁸ of them would keep the parser looping. Real files never have one.
            return Err(MeshError::Unsupported {
                source_name: name.to_string(),
                format: FORMAT,
                detail: format!(
                    "the element `{}` declares {count} entries but has no properties; remove it from the header",
                    super::quote(&el.name)
                ),
            });
        }
        min_needed = min_needed.saturating_add(count.saturating_mul(per_element));
        lines_needed = lines_needed.saturating_add(count);
        if ascii && lines_needed > lines_left {
            return Err(MeshError::Truncated {
                source_name: name.to_string(),
                format: FORMAT,
                detail: format!(
                    "the header declares {lines_needed} elements (up to `{}`) but only {lines_left} lines follow",
                    super::quote(&el.name)
                ),
            });
        }
    }
    if !ascii && min_needed > remaining {
        return Err(MeshError::Truncated {
            source_name: name.to_string(),
            format: FORMAT,
            detail: format!(
                "the header needs at least {min_needed} payload bytes, the file has {remaining}"
            ),
        });
    }
    if !has_vertex {
        return Err(MeshError::Empty {
            source_name: name.to_string(),
            detail: "the PLY file has no vertex element".into(),
        });
    }

    let mut out = MeshData::default();
    let payload_err = |e: std::io::Error| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            MeshError::Truncated {
                source_name: name.to_string(),
                format: FORMAT,
                detail: e.to_string(),
            }
        } else {
            parse_err(without_content(
                &e.to_string(),
                "bad payload (a value that does not match the header)",
            ))
        }
    };
    for (_, el) in &header.elements {
        match el.name.as_str() {
            "vertex" => {
                let has_normals = ["nx", "ny", "nz"]
                    .iter()
                    .all(|k| el.properties.contains_key(*k));
                let verts = Parser::<Vertex>::new()
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(|e| payload_err(e.into()))?;
                out.positions = verts.iter().map(|v| v.p).collect();
                if has_normals {
                    out.normals = Some(verts.iter().map(|v| v.n).collect());
                }
            }
            "face" => {
                let faces = Parser::<Face>::new()
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(|e| payload_err(e.into()))?;
                let n = out.positions.len() as i64;
                let mut poly = Vec::new();
                for f in &faces {
                    if f.idx.len() < 3 {
                        continue; // degenerate polygon: nothing to triangulate
                    }
                    super::check_polygon(out.faces.len(), f.idx.len(), name, limits)?;
                    poly.clear();
                    for &i in &f.idx {
                        if i < 0 || i >= n {
                            return Err(MeshError::IndexOutOfRange {
                                source_name: name.to_string(),
                                face: out.faces.len(),
                                index: i,
                                vertex_count: n as usize,
                            });
                        }
                        poly.push(i as u32);
                    }
                    fan(&poly, &mut out.faces);
                }
            }
            _ => {
                Parser::<Skip>::new()
                    .read_payload_for_element(&mut reader, el, &header)
                    .map_err(|e| payload_err(e.into()))?;
            }
        }
    }
    Ok(out)
}

pub(super) fn write(mesh: &TriMesh, normals: Option<&[[f32; 3]]>, binary: bool) -> Vec<u8> {
    let normals = normals.filter(|n| n.len() == mesh.positions.len());
    let mut out = Vec::with_capacity(64 + mesh.positions.len() * 24 + mesh.faces.len() * 13);
    let mut header = String::from("ply\n");
    header += if binary {
        "format binary_little_endian 1.0\n"
    } else {
        "format ascii 1.0\n"
    };
    header += "comment crownsmith, units mm\n";
    header += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        mesh.positions.len()
    );
    if normals.is_some() {
        header += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    if !mesh.faces.is_empty() {
        header += &format!(
            "element face {}\nproperty list uchar int vertex_indices\n",
            mesh.faces.len()
        );
    }
    header += "end_header\n";
    out.extend_from_slice(header.as_bytes());
    for (i, p) in mesh.positions.iter().enumerate() {
        let n = normals.map(|ns| ns[i]);
        if binary {
            for v in p.iter().chain(n.iter().flatten()) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        } else {
            let mut line = format!("{} {} {}", p[0], p[1], p[2]);
            if let Some(n) = n {
                line += &format!(" {} {} {}", n[0], n[1], n[2]);
            }
            line.push('\n');
            out.extend_from_slice(line.as_bytes());
        }
    }
    for f in &mesh.faces {
        if binary {
            out.push(3);
            for &i in f {
                out.extend_from_slice(&(i as i32).to_le_bytes());
            }
        } else {
            out.extend_from_slice(format!("3 {} {} {}\n", f[0], f[1], f[2]).as_bytes());
        }
    }
    out
}
