//! Coarsening a surface to a target edge length by edge collapses (boundary kept fixed), so the
//! intaglio has about the outer surface's resolution and no needle triangles from a dense scan.
//!
//! Hand-written because the collapse needs this project's guards (link condition, no normal
//! flip, no edge longer than 4/3 of the target, boundary untouched) on plain index buffers.

use crownsmith_mesh::TriMesh;

use crate::linalg::{V3, cross, dot, norm, sub};

fn face_normal(p: [V3; 3]) -> V3 {
    cross(sub(p[1], p[0]), sub(p[2], p[0]))
}

/// An undirected edge as one sortable word: `(min << 32) | max`.
fn key(a: u32, b: u32) -> u64 {
    (u64::from(a.min(b)) << 32) | u64::from(a.max(b))
}

fn ends(k: u64) -> (u32, u32) {
    ((k >> 32) as u32, k as u32)
}

/// Collapses interior edges shorter than `0.6 · target` mm, and the shortest edge of every face
/// under 10 µm², at their midpoints while the result stays manifold and no face flips; faces
/// and vertices are compacted afterwards.
pub(crate) fn remesh(mesh: &TriMesh, target: f64) -> TriMesh {
    collapse(mesh, target, None)
}

/// Collapses every interior edge shorter than `max_len` mm with both ends in `focus` (shortest
/// first, at the midpoint) while the result stays manifold (the link condition), without the
/// flip and length guards of [`remesh`]: for a crumpled cluster of slivers (a scan's pole of
/// hundreds of faces, offset past itself) that smoothing cannot untangle and whose normals mean
/// nothing. Faces and vertices are compacted afterwards (indices change; the boundary stays).
pub(crate) fn collapse_within(mesh: &TriMesh, focus: &[bool], max_len: f64) -> TriMesh {
    collapse(mesh, max_len / 0.6, Some(focus))
}

fn collapse(mesh: &TriMesh, target: f64, focus: Option<&[bool]>) -> TriMesh {
    if target.is_nan() || target <= 0.0 || mesh.faces.is_empty() {
        return mesh.clone();
    }
    let in_focus = |v: usize| focus.is_none_or(|f| f.get(v).copied().unwrap_or(false));
    let short = 0.6 * target;
    let long = 4.0 / 3.0 * target;
    let mut pos: Vec<V3> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
    let mut faces: Vec<Option<[u32; 3]>> = mesh.faces.iter().map(|f| Some(*f)).collect();
    // Room for a typical valence up front (one allocation per vertex, not three).
    let mut vf: Vec<Vec<u32>> = (0..pos.len()).map(|_| Vec::with_capacity(8)).collect();
    for (fi, f) in mesh.faces.iter().enumerate() {
        for &v in f {
            vf[v as usize].push(fi as u32);
        }
    }
    // Every edge with its face count (sorted keys, counted by runs): boundary and
    // non-manifold edges (count ≠ 2) fix their vertices.
    let mut all: Vec<u64> = mesh
        .faces
        .iter()
        .flat_map(|f| [key(f[0], f[1]), key(f[1], f[2]), key(f[2], f[0])])
        .collect();
    all.sort_unstable();
    let mut fixed = vec![false; pos.len()];
    let mut unique: Vec<u64> = Vec::with_capacity(all.len() / 2 + 1);
    let mut i = 0;
    while i < all.len() {
        let mut j = i + 1;
        while j < all.len() && all[j] == all[i] {
            j += 1;
        }
        if j - i != 2 {
            let (a, b) = ends(all[i]);
            fixed[a as usize] = true;
            fixed[b as usize] = true;
        }
        unique.push(all[i]);
        i = j;
    }
    drop(all);
    let length = |pos: &[V3], k: u64| {
        let (a, b) = ends(k);
        norm(sub(pos[a as usize], pos[b as usize]))
    };
    let mut tiny = tiny_edges(&faces, &pos);
    // Candidates: short edges by length, tiny faces' edges first (length − 1000); ties broken
    // by the vertex ids, so the result is deterministic.
    let candidates = |pos: &[V3], edges: &mut dyn Iterator<Item = u64>, tiny: &[u64]| {
        let mut c: Vec<(f64, u32, u32)> = edges
            .map(|k| (length(pos, k), k))
            .filter(|e| e.0 < short)
            .map(|(l, k)| {
                let (a, b) = ends(k);
                (l, a, b)
            })
            .collect();
        c.extend(tiny.iter().map(|&k| {
            let (a, b) = ends(k);
            (length(pos, k) - 1e3, a, b)
        }));
        // (length, a, b) is unique per edge: an unstable sort gives the same order.
        c.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        c
    };
    let mut edges = candidates(&pos, &mut unique.iter().copied(), &tiny);
    drop(unique);
    let mut dead = vec![false; pos.len()];
    // Scratch buffers reused by every candidate.
    let (mut fa, mut fb, mut shared) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ra, mut rb) = (Vec::new(), Vec::new());
    for _pass in 0..6 {
        let mut any = false;
        for &(_, a, b) in &edges {
            let (a, b) = (a as usize, b as usize);
            if dead[a] || dead[b] || fixed[a] || fixed[b] || !(in_focus(a) && in_focus(b)) {
                continue;
            }
            let forced = tiny.binary_search(&key(a as u32, b as u32)).is_ok();
            if !forced && norm(sub(pos[a], pos[b])) >= short {
                continue;
            }
            fa.clear();
            fa.extend(
                vf[a]
                    .iter()
                    .copied()
                    .filter(|&f| faces[f as usize].is_some()),
            );
            fb.clear();
            fb.extend(
                vf[b]
                    .iter()
                    .copied()
                    .filter(|&f| faces[f as usize].is_some()),
            );
            shared.clear();
            shared.extend(fa.iter().copied().filter(|f| fb.contains(f)));
            if shared.len() != 2 {
                continue;
            }
            // Link condition: the one-rings of a and b share exactly the two opposite vertices.
            let ring = |fs: &[u32], me: usize, r: &mut Vec<u32>| {
                r.clear();
                r.extend(
                    fs.iter()
                        .flat_map(|&f| faces[f as usize].unwrap_or([0; 3]))
                        .filter(|&v| v as usize != me),
                );
                r.sort_unstable();
                r.dedup();
            };
            ring(&fa, a, &mut ra);
            ring(&fb, b, &mut rb);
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
                    if focus.is_some() {
                        // Only no zero-area face (the cluster's normals mean nothing).
                        if norm(n1) < 1e-12 {
                            return false;
                        }
                        continue;
                    }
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
            let chosen = if forced {
                [mid, pos[a], pos[b]].into_iter().find(|&m| acceptable(m))
            } else {
                Some(mid).filter(|&m| acceptable(m))
            };
            let Some(m) = chosen else {
                continue;
            };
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
        edges = candidates(
            &pos,
            &mut faces
                .iter()
                .flatten()
                .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
                .filter(|&(a, b)| a < b)
                .map(|(a, b)| key(a, b)),
            &tiny,
        );
    }
    let mut out = TriMesh {
        positions: pos.iter().map(|p| p.map(|v| v as f32)).collect(),
        faces: faces.into_iter().flatten().collect(),
    };
    out.remove_unreferenced_vertices();
    out
}

/// The edges of every live face under 10 µm² (near-degenerate) as sorted, deduplicated
/// [`key`]s.
fn tiny_edges(faces: &[Option<[u32; 3]>], pos: &[V3]) -> Vec<u64> {
    let mut t: Vec<u64> = faces
        .iter()
        .flatten()
        .filter(|f| {
            let p = f.map(|v| pos[v as usize]);
            0.5 * norm(face_normal(p)) < 1e-5
        })
        .flat_map(|f| (0..3).map(move |k| key(f[k], f[(k + 1) % 3])))
        .collect();
    t.sort_unstable();
    t.dedup();
    t
}
