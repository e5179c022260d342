//! Rims that follow the margin polyline exactly: the corners of the line between two
//! consecutive rim vertices are inserted into the rim (splitting the one face on that rim edge
//! into a fan), so no rim chord cuts a corner of the line. Without this the outer rim's chords
//! (edges of about the outer surface's resolution) cut across the line's corners over the die,
//! inside the intaglio's finer rim, and the faces above them cross the intaglio near the margin.

use std::collections::HashMap;

use crownsmith_mesh::TriMesh;

use super::margin::MarginFrame;

/// A corner nearer than this to a rim vertex (along the line) is not inserted, mm: the chord
/// already follows the line there within `MIN_STEP_MM² / (8 R)`.
const MIN_STEP_MM: f64 = 0.01;

/// Inserts the margin polyline's corners into the closed `rim` loop of `mesh` (rim vertices on
/// the line, the loop in the direction its faces traverse it): each inserted vertex is at the
/// corner, and the face on the rim edge it falls on is split into a fan from that face's third
/// vertex. Returns the number of vertices inserted; `rim` is updated in place.
pub(crate) fn insert_corners(mesh: &mut TriMesh, rim: &mut Vec<u32>, frame: &MarginFrame) -> usize {
    let n = rim.len();
    if n < 3 {
        return 0;
    }
    let len = frame.length();
    let wrapped = |d: f64| (d + 0.5 * len).rem_euclid(len) - 0.5 * len;
    let s: Vec<f64> = rim
        .iter()
        .map(|&v| frame.locate(mesh.positions[v as usize].map(f64::from)).s)
        .collect();
    // The face on each rim edge, by its unordered vertex pair.
    let mut on_rim = vec![false; mesh.positions.len()];
    for &v in rim.iter() {
        on_rim[v as usize] = true;
    }
    let key = |a: u32, b: u32| (a.min(b), a.max(b));
    let mut edge_face: HashMap<(u32, u32), usize> = HashMap::new();
    for (fi, f) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if on_rim[a as usize] && on_rim[b as usize] {
                edge_face.insert(key(a, b), fi);
            }
        }
    }
    let mut out = Vec::with_capacity(2 * n);
    let mut inserted = 0;
    for k in 0..n {
        let (a, b) = (rim[k], rim[(k + 1) % n]);
        out.push(a);
        let d = wrapped(s[(k + 1) % n] - s[k]);
        if d.abs() <= 2.0 * MIN_STEP_MM {
            continue;
        }
        let (lo, hi) = if d > 0.0 {
            (s[k] + MIN_STEP_MM, s[k] + d - MIN_STEP_MM)
        } else {
            (s[k] + d + MIN_STEP_MM, s[k] - MIN_STEP_MM)
        };
        let mut corners = frame.corners_between(lo, hi);
        if corners.is_empty() {
            continue;
        }
        let Some(&fi) = edge_face.get(&key(a, b)) else {
            continue;
        };
        if d < 0.0 {
            corners.reverse();
        }
        // The new vertices, in the order from a to b.
        let mid: Vec<u32> = corners
            .iter()
            .map(|&c| {
                mesh.positions.push(frame.at(c).map(|x| x as f32));
                (mesh.positions.len() - 1) as u32
            })
            .collect();
        let f = mesh.faces[fi];
        let Some(r) = (0..3).find(|&r| {
            let g = [f[r], f[(r + 1) % 3]];
            g == [a, b] || g == [b, a]
        }) else {
            continue;
        };
        let (x, y, c) = (f[r], f[(r + 1) % 3], f[(r + 2) % 3]);
        // The chain from x to y along the rim edge, whichever way the face runs it.
        let mut chain = vec![x];
        if x == a {
            chain.extend(&mid);
        } else {
            chain.extend(mid.iter().rev());
        }
        chain.push(y);
        mesh.faces[fi] = [chain[0], chain[1], c];
        for w in chain[1..].windows(2) {
            mesh.faces.push([w[0], w[1], c]);
        }
        out.extend(&mid);
        inserted += mid.len();
    }
    *rim = out;
    inserted
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{V3, cross, norm, sub};

    /// A closed polygon of `n` corners on the unit circle (z = 0), mm.
    fn circle(n: usize) -> Vec<V3> {
        (0..n)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / n as f64;
                [t.cos(), t.sin(), 0.0]
            })
            .collect()
    }

    /// A fan facing +z from an apex 0.3 mm above the centre to every `step`-th point of `line`
    /// (the rim: vertices 1…, in the faces' direction).
    fn fan(line: &[V3], step: usize) -> (TriMesh, Vec<u32>) {
        let n = line.len().div_ceil(step) as u32;
        let mesh = TriMesh {
            positions: std::iter::once([0.0f32, 0.0, 0.3])
                .chain(line.iter().step_by(step).map(|p| p.map(|x| x as f32)))
                .collect(),
            faces: (0..n).map(|k| [0, 1 + k, 1 + (k + 1) % n]).collect(),
        };
        (mesh, (1..=n).collect())
    }

    #[test]
    fn coarse_rim_gains_every_corner_of_a_finer_line() {
        // A 12-gon fan (rim on every 4th corner of a 48-gon margin), with the line's parameter
        // running the rim's way and the other way.
        let line = circle(48);
        let reversed: Vec<V3> = line.iter().rev().copied().collect();
        coarse_rim_on(
            &line,
            &MarginFrame::new(&line, [0.0, 0.0, 1.0]).expect("frame"),
        );
        coarse_rim_on(
            &line,
            &MarginFrame::new(&reversed, [0.0, 0.0, 1.0]).expect("frame"),
        );
    }

    /// A fan on every 4th point of `line` (48 points, counter-clockwise) gains the other 36 as
    /// rim vertices, in order, against the margin `frame` of the same points.
    fn coarse_rim_on(line: &[V3], frame: &MarginFrame) {
        let (mut mesh, mut rim) = fan(line, 4);
        let inserted = insert_corners(&mut mesh, &mut rim, frame);
        assert_eq!(inserted, 36);
        assert_eq!(rim.len(), 48);
        // The rim is the line itself, corner by corner and in order.
        let start = line
            .iter()
            .position(|p| norm(sub(*p, mesh.positions[rim[0] as usize].map(f64::from))) < 1e-6)
            .expect("the first rim vertex is a corner");
        for (k, &v) in rim.iter().enumerate() {
            let p = mesh.positions[v as usize].map(f64::from);
            let d = norm(sub(p, line[(start + k) % 48]));
            assert!(
                d < 1e-6,
                "rim vertex {k} is {d} mm from corner {}",
                (start + k) % 48
            );
        }
        // Still one closed fan: every rim edge in one face, all faces toward +z, the rim the only
        // boundary.
        assert_eq!(mesh.faces.len(), 48);
        for f in &mesh.faces {
            let t = f.map(|i| mesh.positions[i as usize].map(f64::from));
            let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
            assert!(n[2] > 0.0, "face {f:?} turned");
        }
        let loops = crownsmith_mesh::topology::boundary_loops(&mesh);
        assert_eq!(loops.len(), 1);
        assert_eq!(loops[0].len(), 48);
    }

    #[test]
    fn a_rim_already_on_every_corner_is_left_alone() {
        let line = circle(24);
        let frame = MarginFrame::new(&line, [0.0, 0.0, 1.0]).expect("frame");
        let (mut mesh, mut rim) = fan(&line, 1);
        let before = mesh.clone();
        assert_eq!(insert_corners(&mut mesh, &mut rim, &frame), 0);
        assert_eq!(mesh.faces, before.faces);
        assert_eq!(rim, (1..=24).collect::<Vec<u32>>());
    }
}
