//! Coarsening a surface to a target edge length by edge collapses (boundary kept fixed), so the
//! intaglio has about the outer surface's resolution and no needle triangles from a dense scan.
//!
//! Hand-written because the collapse needs this project's guards (link condition, no normal
//! flip, no edge longer than 4/3 of the target, boundary untouched) on plain index buffers.

use std::collections::{HashMap, HashSet};

use crownsmith_mesh::TriMesh;

use crate::linalg::{V3, cross, dot, norm, sub};

fn face_normal(p: [V3; 3]) -> V3 {
    cross(sub(p[1], p[0]), sub(p[2], p[0]))
}

/// Collapses interior edges shorter than `0.6 · target` mm, and the shortest edge of every face
/// under 10 µm², at their midpoints while the result stays manifold and no face flips; faces
/// and vertices are compacted afterwards.
pub(crate) fn remesh(mesh: &TriMesh, target: f64) -> TriMesh {
    if target.is_nan() || target <= 0.0 || mesh.faces.is_empty() {
        return mesh.clone();
    }
    let short = 0.6 * target;
    let long = 4.0 / 3.0 * target;
    let mut pos: Vec<V3> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
    let mut faces: Vec<Option<[u32; 3]>> = mesh.faces.iter().map(|f| Some(*f)).collect();
    let mut vf: Vec<Vec<u32>> = vec![Vec::new(); pos.len()];
    for (fi, f) in mesh.faces.iter().enumerate() {
        for &v in f {
            vf[v as usize].push(fi as u32);
        }
    }
    // Boundary vertices stay.
    let mut edge_count: HashMap<(u32, u32), u32> = HashMap::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *edge_count.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    let mut fixed = vec![false; pos.len()];
    for (&(a, b), &c) in &edge_count {
        if c != 2 {
            fixed[a as usize] = true;
            fixed[b as usize] = true;
        }
    }
    let mut edges: Vec<(f64, u32, u32)> = edge_count
        .keys()
        .map(|&(a, b)| (norm(sub(pos[a as usize], pos[b as usize])), a, b))
        .filter(|e| e.0 < short)
        .collect();
    let mut tiny = tiny_edges(
        &mesh.faces.iter().map(|f| Some(*f)).collect::<Vec<_>>(),
        &pos,
    );
    edges.extend(
        tiny.iter()
            .map(|&(a, b)| (norm(sub(pos[a as usize], pos[b as usize])) - 1e3, a, b)),
    );
    // Ties broken by the vertex ids: the hash maps above iterate in a random order, and the
    // result must not depend on it (the pipeline is deterministic).
    edges.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut dead = vec![false; pos.len()];
    for _pass in 0..6 {
        let mut any = false;
        for &(_, a, b) in &edges {
            let (a, b) = (a as usize, b as usize);
            if dead[a] || dead[b] || fixed[a] || fixed[b] {
                continue;
            }
            let forced = tiny.contains(&(a.min(b) as u32, a.max(b) as u32));
            if !forced && norm(sub(pos[a], pos[b])) >= short {
                continue;
            }
            let fa: Vec<u32> = vf[a]
                .iter()
                .copied()
                .filter(|&f| faces[f as usize].is_some())
                .collect();
            let fb: Vec<u32> = vf[b]
                .iter()
                .copied()
                .filter(|&f| faces[f as usize].is_some())
                .collect();
            let shared: Vec<u32> = fa.iter().copied().filter(|f| fb.contains(f)).collect();
            if shared.len() != 2 {
                continue;
            }
            // Link condition: the one-rings of a and b share exactly the two opposite vertices.
            // (Sorted small vectors: a hash set per candidate edge was most of the time.)
            let ring = |fs: &[u32], me: usize| -> Vec<u32> {
                let mut r: Vec<u32> = fs
                    .iter()
                    .flat_map(|&f| faces[f as usize].unwrap_or([0; 3]))
                    .filter(|&v| v as usize != me)
                    .collect();
                r.sort_unstable();
                r.dedup();
                r
            };
            let (ra, rb) = (ring(&fa, a), ring(&fb, b));
            if ra.iter().filter(|v| rb.binary_search(v).is_ok()).count() != 2 {
                continue;
            }
            let mid = [
                0.5 * (pos[a][0] + pos[b][0]),
                0.5 * (pos[a][1] + pos[b][1]),
                0.5 * (pos[a][2] + pos[b][2]),
            ];
            // No flip, no long edge, no near-degenerate face.
            let acceptable = |m: V3| {
                for &f in fa.iter().chain(fb.iter()) {
                    if shared.contains(&f) {
                        continue;
                    }
                    let Some(tri) = faces[f as usize] else {
                        continue;
                    };
                    let old = tri.map(|v| pos[v as usize]);
                    let new = tri.map(|v| {
                        if v as usize == a || v as usize == b {
                            m
                        } else {
                            pos[v as usize]
                        }
                    });
                    let (n0, n1) = (face_normal(old), face_normal(new));
                    // A forced collapse may leave a new sliver (a neighbour of a tiny face
                    // keeps one tiny edge): that one is forced in the next pass.
                    let cos_min = if forced { 0.0 } else { 0.5 };
                    let min_n = if forced {
                        1e-12
                    } else {
                        1e-4 * target * target
                    };
                    if dot(n0, n1) <= cos_min * norm(n0) * norm(n1) || norm(n1) < min_n {
                        return false;
                    }
                    if !forced && (0..3).any(|k| norm(sub(new[k], new[(k + 1) % 3])) > long) {
                        return false;
                    }
                }
                true
            };
            // A forced collapse (an edge of a near-zero face) may also go to either end.
            let candidates: &[V3] = if forced {
                &[mid, pos[a], pos[b]]
            } else {
                &[mid]
            };
            let chosen = candidates.iter().copied().find(|&m| acceptable(m));
            let ok = chosen.is_some();
            let m = chosen.unwrap_or(mid);
            if !ok {
                continue;
            }
            for &f in &shared {
                faces[f as usize] = None;
            }
            for &f in &fb {
                if let Some(t) = faces[f as usize].as_mut() {
                    for v in t.iter_mut() {
                        if *v as usize == b {
                            *v = a as u32;
                        }
                    }
                    vf[a].push(f);
                }
            }
            pos[a] = m;
            dead[b] = true;
            any = true;
        }
        if !any {
            break;
        }
        tiny = tiny_edges(&faces, &pos);
        edges = faces
            .iter()
            .flatten()
            .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
            .filter(|&(a, b)| a < b)
            .map(|(a, b)| (norm(sub(pos[a as usize], pos[b as usize])), a, b))
            .filter(|e| e.0 < short)
            .collect();
        edges.extend(
            tiny.iter()
                .map(|&(a, b)| (norm(sub(pos[a as usize], pos[b as usize])) - 1e3, a, b)),
        );
        // Ties broken by the vertex ids: the hash maps above iterate in a random order, and the
        // result must not depend on it (the pipeline is deterministic).
        edges.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    }
    let mut out = TriMesh {
        positions: pos.iter().map(|p| p.map(|v| v as f32)).collect(),
        faces: faces.into_iter().flatten().collect(),
    };
    out.remove_unreferenced_vertices();
    out
}

/// The edges of every live face under 10 µm² (near-degenerate), as sorted pairs, shortest
/// first within a face.
fn tiny_edges(faces: &[Option<[u32; 3]>], pos: &[V3]) -> HashSet<(u32, u32)> {
    faces
        .iter()
        .flatten()
        .filter(|f| {
            let p = f.map(|v| pos[v as usize]);
            0.5 * norm(face_normal(p)) < 1e-5
        })
        .flat_map(|f| {
            (0..3).map(move |k| {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                (a.min(b), a.max(b))
            })
        })
        .collect()
}
