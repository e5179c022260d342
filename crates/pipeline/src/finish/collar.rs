//! A collar of vertices just above the outer rim.
//!
//! The trimmed outer surface keeps the reconstruction's edge length (about 0.3 mm), and the
//! cut along the margin leaves fans of slivers: a short rim edge and a vertex up to 1 mm up the
//! emergence. Nothing can then be moved between the rim and that vertex, while the intaglio
//! rises from its own rim, one margin gap away, with the die's shape; where the die runs out
//! over the line as steeply as the emergence (a lip at a shoulder's edge, a few tens of µm), the
//! sliver and the intaglio cross within 0.05 mm of the margin and no later move can separate
//! them. Splitting every edge from a rim vertex to an interior vertex at [`COLLAR_MM`] from the
//! rim gives thickening and separation a ring of vertices there.

use crownsmith_mesh::TriMesh;
use std::collections::HashMap;

/// Distance of the collar from the rim along each split edge, mm.
pub(crate) const COLLAR_MM: f64 = 0.1;

/// Splits each edge of `mesh` from a `rim` vertex to a non-rim vertex longer than
/// 2 × `at` mm at `at` mm from the rim (both faces of the edge split in two, orientation kept).
/// Returns the vertices added (appended after the existing ones; rim indices stay valid).
pub(crate) fn refine(mesh: &mut TriMesh, rim: &[u32], at: f64) -> usize {
    let n0 = mesh.positions.len();
    let mut on_rim = vec![false; n0];
    for &v in rim {
        on_rim[v as usize] = true;
    }
    let key = |a: u32, b: u32| if a < b { (a, b) } else { (b, a) };
    let mut edge_faces: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (f, t) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            edge_faces
                .entry(key(t[k], t[(k + 1) % 3]))
                .or_default()
                .push(f);
        }
    }
    let pos = |m: &TriMesh, v: u32| m.positions[v as usize].map(f64::from);
    let mut candidates: Vec<(u32, u32)> = edge_faces
        .keys()
        .filter_map(|&(a, b)| match (on_rim[a as usize], on_rim[b as usize]) {
            (true, false) => Some((a, b)),
            (false, true) => Some((b, a)),
            _ => None,
        })
        .filter(|&(r, c)| {
            let (p, q) = (pos(mesh, r), pos(mesh, c));
            let l = ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt();
            l > 2.0 * at
        })
        .collect();
    candidates.sort_unstable();
    let mut added = 0;
    for (r, c) in candidates {
        let Some(faces) = edge_faces.get(&key(r, c)).cloned() else {
            continue;
        };
        if faces.len() != 2 {
            continue;
        }
        let (p, q) = (pos(mesh, r), pos(mesh, c));
        let d = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let s = at / l;
        mesh.positions
            .push([0, 1, 2].map(|k| (p[k] + s * d[k]) as f32));
        let m = (mesh.positions.len() - 1) as u32;
        added += 1;
        edge_faces.remove(&key(r, c));
        for f in faces {
            let t = mesh.faces[f];
            let w = t
                .iter()
                .copied()
                .find(|&v| v != r && v != c)
                .unwrap_or(t[0]);
            // The face with c → m stays at `f`, the one with r → m is appended.
            let near = t.map(|v| if v == c { m } else { v });
            let far = t.map(|v| if v == r { m } else { v });
            mesh.faces[f] = near;
            mesh.faces.push(far);
            let g = mesh.faces.len() - 1;
            if let Some(list) = edge_faces.get_mut(&key(c, w)) {
                for x in list.iter_mut() {
                    if *x == f {
                        *x = g;
                    }
                }
            }
            edge_faces.entry(key(r, m)).or_default().push(f);
            edge_faces.entry(key(m, c)).or_default().push(g);
            let e = edge_faces.entry(key(m, w)).or_default();
            e.push(f);
            e.push(g);
        }
    }
    added
}

#[cfg(test)]
mod tests {
    use super::*;
    use crownsmith_mesh::topology::MeshReport;

    /// A fan of slivers: a rim along x on z = 0 and one apex 1 mm up.
    fn fan() -> (TriMesh, Vec<u32>) {
        let mut positions: Vec<[f32; 3]> = (0..5).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        positions.push([0.2, 0.0, 1.0]);
        let faces = (0..4).map(|i| [i, i + 1, 5]).collect();
        (TriMesh { positions, faces }, (0..5).collect())
    }

    #[test]
    fn splits_long_rim_edges_near_the_rim_and_keeps_the_surface() {
        let (mut m, rim) = fan();
        let area = |m: &TriMesh| -> f64 {
            m.faces
                .iter()
                .map(|f| {
                    let [a, b, c] = f.map(|i| m.positions[i as usize].map(f64::from));
                    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                    let n = [
                        u[1] * v[2] - u[2] * v[1],
                        u[2] * v[0] - u[0] * v[2],
                        u[0] * v[1] - u[1] * v[0],
                    ];
                    // Signed along +y (all faces of the fan face one way).
                    0.5 * n[1]
                })
                .sum()
        };
        let before = area(&m);
        // Edges 1–5, 2–5, 3–5 are interior (two faces); 0–5 and 4–5 are on the boundary.
        let added = refine(&mut m, &rim, 0.1);
        assert_eq!(added, 3);
        assert!((area(&m) - before).abs() < 1e-9, "{} vs {before}", area(&m));
        for v in 6..m.positions.len() {
            let p = m.positions[v].map(f64::from);
            let d = rim
                .iter()
                .map(|&r| {
                    let q = m.positions[r as usize].map(f64::from);
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                (d - 0.1).abs() < 1e-6,
                "collar vertex {v} at {d} mm from the rim"
            );
        }
        let r = MeshReport::of(&m);
        assert_eq!(r.components, 1);
        assert_eq!(m.faces.len(), 4 + 2 * 3);
    }

    #[test]
    fn short_rim_edges_stay() {
        let (mut m, rim) = fan();
        assert_eq!(refine(&mut m, &rim, 0.6), 0);
        assert_eq!(m.faces.len(), 4);
    }
}
