//! Cutting a triangle mesh along the zero set of a per-vertex scalar field (marching
//! triangles): every edge whose ends have opposite signs gets one new vertex at the linear
//! zero, shared by both faces of the edge, so a manifold input gives a manifold piece whose
//! boundary is the cut curve. Hand-written because it is 80 lines and no mesh crate here does it
//! on plain index buffers.

use std::collections::HashMap;

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::topology::face_components;

use crate::linalg::V3;

/// The part of `mesh` where `field > 0`, split exactly along `field = 0`. Values within `snap`
/// of zero are first moved to `-snap` (the vertex counts as cut away), which keeps every new
/// vertex at least a fraction of an edge away from the old ones (no sliver triangles).
/// Returns the piece (unreferenced vertices removed) and, per new vertex, whether it lies on
/// the cut.
pub(crate) fn cut_positive(mesh: &TriMesh, field: &[f64], snap: f64) -> (TriMesh, Vec<bool>) {
    let f: Vec<f64> = field
        .iter()
        .map(|&v| if v.abs() <= snap { -snap } else { v })
        .collect();
    let mut positions: Vec<[f32; 3]> = mesh.positions.clone();
    let mut on_cut = vec![false; positions.len()];
    let mut edge_vertex: HashMap<(u32, u32), u32> = HashMap::new();
    let mut split = |a: u32, b: u32, positions: &mut Vec<[f32; 3]>, on_cut: &mut Vec<bool>| {
        let key = (a.min(b), a.max(b));
        *edge_vertex.entry(key).or_insert_with(|| {
            let (fa, fb) = (f[key.0 as usize], f[key.1 as usize]);
            let t = fa / (fa - fb);
            let pa = mesh.positions[key.0 as usize].map(f64::from);
            let pb = mesh.positions[key.1 as usize].map(f64::from);
            let p: V3 = [
                pa[0] + t * (pb[0] - pa[0]),
                pa[1] + t * (pb[1] - pa[1]),
                pa[2] + t * (pb[2] - pa[2]),
            ];
            positions.push(p.map(|v| v as f32));
            on_cut.push(true);
            (positions.len() - 1) as u32
        })
    };
    let mut faces = Vec::with_capacity(mesh.faces.len());
    for face in &mesh.faces {
        let pos = face.map(|i| f[i as usize] > 0.0);
        let count = pos.iter().filter(|&&x| x).count();
        match count {
            3 => faces.push(*face),
            0 => {}
            _ => {
                // Rotate so the lone vertex (positive for 1, negative for 2) comes first.
                let lone = count == 1;
                let r = (0..3).find(|&k| pos[k] == lone).unwrap_or(0);
                let [a, b, c] = [face[r], face[(r + 1) % 3], face[(r + 2) % 3]];
                let pab = split(a, b, &mut positions, &mut on_cut);
                let pca = split(c, a, &mut positions, &mut on_cut);
                if count == 1 {
                    faces.push([a, pab, pca]);
                } else {
                    faces.push([pab, b, c]);
                    faces.push([pab, c, pca]);
                }
            }
        }
    }
    let mut piece = TriMesh { positions, faces };
    let kept = piece.remove_unreferenced_vertices();
    let cut = kept.iter().map(|&old| on_cut[old as usize]).collect();
    (piece, cut)
}

/// The face-connected component of `mesh` with the largest area, with the old index of each
/// kept vertex.
pub(crate) fn largest_by_area(mesh: &TriMesh) -> (TriMesh, Vec<u32>) {
    let (label, n) = face_components(mesh);
    let mut area = vec![0.0f64; n];
    for (fi, &l) in label.iter().enumerate() {
        area[l as usize] += tri_area(mesh.triangle(fi));
    }
    let best = (0..n)
        .max_by(|&a, &b| area[a].total_cmp(&area[b]))
        .unwrap_or(0) as u32;
    let faces = mesh
        .faces
        .iter()
        .zip(&label)
        .filter(|(_, l)| **l == best)
        .map(|(f, _)| *f)
        .collect();
    let mut m = TriMesh {
        positions: mesh.positions.clone(),
        faces,
    };
    let map = m.remove_unreferenced_vertices();
    (m, map)
}

/// Area of a triangle, mm².
pub(crate) fn tri_area(t: [V3; 3]) -> f64 {
    let u = crate::linalg::sub(t[1], t[0]);
    let v = crate::linalg::sub(t[2], t[0]);
    0.5 * crate::linalg::norm(crate::linalg::cross(u, v))
}

/// The boundary loops of `mesh`, each in the direction its faces traverse the edges.
///
/// # Errors
/// A description when a boundary vertex has more than one outgoing boundary edge (a bow-tie
/// vertex), where loops are ambiguous.
pub(crate) fn boundary_loops_strict(mesh: &TriMesh) -> Result<Vec<Vec<u32>>, String> {
    let mut count: HashMap<(u32, u32), i32> = HashMap::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *count.entry((a, b)).or_insert(0) += 1;
        }
    }
    let mut next: HashMap<u32, u32> = HashMap::new();
    for (&(a, b), _) in count.iter() {
        if !count.contains_key(&(b, a)) && next.insert(a, b).is_some() {
            return Err(format!(
                "boundary vertex {a} has two outgoing boundary edges (bow-tie vertex)"
            ));
        }
    }
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    let mut seen: std::collections::HashSet<u32> = std::collections::HashSet::new();
    let mut loops = Vec::new();
    for s in starts {
        if seen.contains(&s) {
            continue;
        }
        let mut l = vec![s];
        seen.insert(s);
        let mut v = s;
        loop {
            let Some(&w) = next.get(&v) else {
                return Err(format!("boundary chain from vertex {s} does not close"));
            };
            if w == s {
                break;
            }
            if !seen.insert(w) {
                return Err(format!(
                    "boundary chain from vertex {s} revisits vertex {w}"
                ));
            }
            l.push(w);
            v = w;
        }
        loops.push(l);
    }
    loops.sort_by_key(|l| std::cmp::Reverse(l.len()));
    Ok(loops)
}
