//! Stage 6, finish (model-frame mm: origin at the margin centroid, z toward the antagonist):
//! keep the crown component, remove what lies below the margin, close the opening, orient
//! outward.
//!
//! # Limitations
//! The opening at the margin is closed by a fan to each rim loop's centroid (a flat-ish base),
//! not yet by an intaglio offset from the die by the cement gap; the result is a closed,
//! outward, manifold solid whose outer anatomy ends at the margin.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::topology::{boundary_loops, largest_component, signed_volume, submesh};

use crate::linalg::V3;

/// The finished crown and what QA needs from finishing.
#[derive(Debug, Clone)]
pub struct Finished {
    /// Closed crown, model-frame mm.
    pub mesh: TriMesh,
    /// The rim (longest boundary loop before closing), model-frame mm, ordered.
    pub rim: Vec<V3>,
    /// Vertices of the outer surface (before closing), model-frame mm.
    pub outer: Vec<V3>,
    /// Findings for the user.
    pub warnings: Vec<String>,
}

/// The margin height as a function of the angle around the z axis: margin points sorted by
/// angle, linear in angle between neighbours (periodic).
struct MarginFloor {
    angles: Vec<f64>,
    heights: Vec<f64>,
}

impl MarginFloor {
    fn new(margin: &[V3]) -> MarginFloor {
        let mut pts: Vec<(f64, f64)> = margin.iter().map(|p| (p[1].atan2(p[0]), p[2])).collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        MarginFloor {
            angles: pts.iter().map(|p| p.0).collect(),
            heights: pts.iter().map(|p| p.1).collect(),
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let n = self.angles.len();
        if n == 0 {
            return f64::NEG_INFINITY;
        }
        let t = y.atan2(x);
        let i = self.angles.partition_point(|&a| a <= t);
        let (i0, i1) = if i == 0 || i == n {
            (n - 1, 0)
        } else {
            (i - 1, i)
        };
        let (a0, a1) = (self.angles[i0], self.angles[i1]);
        let span = (a1 - a0).rem_euclid(std::f64::consts::TAU);
        let off = (t - a0).rem_euclid(std::f64::consts::TAU);
        let w = if span > 0.0 {
            (off / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.heights[i0] * (1.0 - w) + self.heights[i1] * w
    }
}

fn to_v3(p: [f32; 3]) -> V3 {
    p.map(f64::from)
}

/// Finishes the marching-cubes surface `mesh` (model-frame mm) against the margin `margin`
/// (model-frame mm, the resampled margin).
pub fn finish(mesh: &TriMesh, margin: &[V3]) -> Finished {
    let mut warnings = Vec::new();
    let crown = largest_component(mesh);
    let floor = MarginFloor::new(margin);
    let above: Vec<bool> = crown
        .positions
        .iter()
        .map(|p| f64::from(p[2]) >= floor.at(f64::from(p[0]), f64::from(p[1])))
        .collect();
    let keep: Vec<bool> = crown
        .faces
        .iter()
        .map(|f| f.iter().all(|&i| above[i as usize]))
        .collect();
    let mut outer = largest_component(&submesh(&crown, &keep));
    if outer.faces.is_empty() {
        warnings.push(
            "the reconstructed surface lies entirely below the margin; returned untrimmed (check the model and the margin line)"
                .to_string(),
        );
        outer = crown;
    }
    let loops = boundary_loops(&outer);
    let rim: Vec<V3> = loops
        .first()
        .map(|l| {
            l.iter()
                .map(|&i| to_v3(outer.positions[i as usize]))
                .collect()
        })
        .unwrap_or_default();
    if loops.len() > 1 {
        warnings.push(format!(
            "the trimmed crown has {} openings (expected 1 at the margin); each was closed",
            loops.len()
        ));
    }
    let outer_pts: Vec<V3> = outer.positions.iter().map(|p| to_v3(*p)).collect();
    let mut closed = outer;
    for l in &loops {
        if l.len() < 3 {
            continue;
        }
        let mut c = [0.0f64; 3];
        for &i in l {
            let p = to_v3(closed.positions[i as usize]);
            c = [c[0] + p[0], c[1] + p[1], c[2] + p[2]];
        }
        let n = l.len() as f64;
        let ci = closed.positions.len() as u32;
        closed
            .positions
            .push([(c[0] / n) as f32, (c[1] / n) as f32, (c[2] / n) as f32]);
        for k in 0..l.len() {
            let a = l[k];
            let b = l[(k + 1) % l.len()];
            // The boundary edge a→b belongs to a face; the cap uses it reversed.
            closed.faces.push([b, a, ci]);
        }
    }
    if signed_volume(&closed) < 0.0 {
        closed.flip();
    }
    Finished {
        mesh: closed,
        rim,
        outer: outer_pts,
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crownsmith_mesh::topology::MeshReport;

    fn uv_sphere(r: f32, cz: f32, n: u32) -> TriMesh {
        let mut positions = vec![[0.0, 0.0, cz + r], [0.0, 0.0, cz - r]];
        for i in 1..n {
            let t = std::f32::consts::PI * i as f32 / n as f32;
            for j in 0..2 * n {
                let p = std::f32::consts::PI * j as f32 / n as f32;
                positions.push([
                    r * t.sin() * p.cos(),
                    r * t.sin() * p.sin(),
                    cz + r * t.cos(),
                ]);
            }
        }
        let ring = |i: u32, j: u32| 2 + (i - 1) * 2 * n + (j % (2 * n));
        let mut faces = Vec::new();
        for j in 0..2 * n {
            faces.push([0, ring(1, j), ring(1, j + 1)]);
            faces.push([1, ring(n - 1, j + 1), ring(n - 1, j)]);
        }
        for i in 1..n - 1 {
            for j in 0..2 * n {
                faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
                faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
            }
        }
        TriMesh { positions, faces }
    }

    #[test]
    fn sphere_cut_at_a_flat_margin_is_closed_outward_with_a_rim_on_the_margin() {
        let s = uv_sphere(4.0, 1.0, 32);
        assert!(signed_volume(&s) > 0.0);
        let margin: Vec<V3> = (0..64)
            .map(|k| {
                let t = k as f64 / 64.0 * std::f64::consts::TAU;
                [3.87 * t.cos(), 3.87 * t.sin(), 0.0]
            })
            .collect();
        let f = finish(&s, &margin);
        let r = MeshReport::of(&f.mesh);
        assert!(r.watertight && r.closed_oriented, "{r:?}");
        assert!(r.signed_volume > 0.0);
        assert!(f.rim.len() > 16);
        assert!(
            f.rim.iter().all(|p| p[2] >= 0.0 && p[2] < 0.5),
            "rim just above the margin"
        );
        assert!(
            f.mesh.positions.iter().all(|p| p[2] >= -1e-6),
            "nothing below the margin"
        );
        // A reversed input comes back outward too.
        let mut inv = s.clone();
        inv.flip();
        assert!(signed_volume(&finish(&inv, &margin).mesh) > 0.0);
    }
}
