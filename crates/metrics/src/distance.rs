//! Point-to-triangle and point-to-polyline distances, and a signed distance to a surface.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn add_scaled(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + t * b[0], a[1] + t * b[1], a[2] + t * b[2]]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// The closest point to `p` on triangle `(a, b, c)` (Ericson, *Real-Time Collision Detection*,
/// §5.1.5). Degenerate triangles give a point on their longest edge or a vertex.
pub fn closest_point_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 && d1 - d3 != 0.0 {
        return add_scaled(a, ab, d1 / (d1 - d3));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 && d2 - d6 != 0.0 {
        return add_scaled(a, ac, d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    let e = (d4 - d3) + (d5 - d6);
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 && e != 0.0 {
        return add_scaled(b, sub(c, b), (d4 - d3) / e);
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // Degenerate: best of the three edges' endpoints.
        let mut best = a;
        for q in [b, c] {
            if norm(sub(p, q)) < norm(sub(p, best)) {
                best = q;
            }
        }
        return best;
    }
    let v = vb / denom;
    let w = vc / denom;
    add_scaled(add_scaled(a, ab, v), ac, w)
}

/// Distance from `p` to the closed polyline `line` (`#N × 3`, the last point joins the first), mm.
/// `+∞` for an empty line.
pub fn point_polyline_distance(p: [f64; 3], line: &[[f64; 3]]) -> f64 {
    let n = line.len();
    let mut best = f64::INFINITY;
    for i in 0..n {
        let a = line[i];
        let b = line[(i + 1) % n];
        let ab = sub(b, a);
        let len2 = dot(ab, ab);
        let t = if len2 > 0.0 {
            (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        best = best.min(norm(sub(p, add_scaled(a, ab, t))));
    }
    best
}

/// A triangle surface prepared for distance queries: triangles, unit face normals and a k-d tree
/// over the triangle centroids.
///
/// # Limitations
/// The nearest triangle is searched among the `k` (16) triangles with the nearest centroids,
/// which is exact for the fine, roughly uniform triangles of dental scans and an approximation
/// for long slivers. The sign is that of the face normal of the nearest triangle (outward
/// normals assumed): negative = behind the surface, i.e. inside the scanned tooth.
pub struct SurfaceIndex {
    tris: Vec<[[f64; 3]; 3]>,
    normals: Vec<[f64; 3]>,
    centroids: PointIndex,
}

const CANDIDATES: usize = 16;

impl SurfaceIndex {
    /// Indexes the faces of `mesh` for which `keep(face)` is true (coordinates in the caller's
    /// frame, mm). Degenerate faces are skipped.
    pub fn new(mesh: &TriMesh, keep: impl Fn(usize) -> bool) -> SurfaceIndex {
        let mut tris = Vec::new();
        let mut normals = Vec::new();
        let mut cents = Vec::new();
        for (fi, f) in mesh.faces.iter().enumerate() {
            if !keep(fi) {
                continue;
            }
            let t = f.map(|i| mesh.positions[i as usize].map(f64::from));
            let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
            let l = norm(n);
            if l.is_nan() || l <= 1e-12 {
                continue;
            }
            tris.push(t);
            normals.push([n[0] / l, n[1] / l, n[2] / l]);
            cents.push([
                ((t[0][0] + t[1][0] + t[2][0]) / 3.0) as f32,
                ((t[0][1] + t[1][1] + t[2][1]) / 3.0) as f32,
                ((t[0][2] + t[1][2] + t[2][2]) / 3.0) as f32,
            ]);
        }
        SurfaceIndex {
            tris,
            normals,
            centroids: PointIndex::new(&cents),
        }
    }

    /// True when no triangle is indexed.
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    /// Number of indexed triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// Signed distance from `p` to the surface, mm: `+` in front of the nearest face (the side
    /// its normal points to), `−` behind it within [`crate::tol::SIGN_TRUST_MM`] (farther
    /// points count as outside). `+∞` for an empty surface.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        let q = p.map(|v| v as f32);
        let mut best = f64::INFINITY;
        let mut sign = 1.0;
        for (fi, _) in self.centroids.knn(q, CANDIDATES) {
            let [a, b, c] = self.tris[fi];
            let cp = closest_point_on_triangle(p, a, b, c);
            let d = norm(sub(p, cp));
            if d < best {
                best = d;
                sign = if dot(sub(p, cp), self.normals[fi]) < 0.0 {
                    -1.0
                } else {
                    1.0
                };
            }
        }
        if best > crate::tol::SIGN_TRUST_MM {
            sign = 1.0;
        }
        sign * best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_point_regions() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let i = closest_point_on_triangle([0.2, 0.2, 5.0], a, b, c);
        assert!(
            (i[0] - 0.2).abs() < 1e-12 && (i[1] - 0.2).abs() < 1e-12 && i[2].abs() < 1e-12,
            "{i:?}"
        );
        assert_eq!(closest_point_on_triangle([-1.0, -1.0, 0.0], a, b, c), a);
        assert_eq!(closest_point_on_triangle([2.0, -0.5, 0.0], a, b, c), b);
        let e = closest_point_on_triangle([1.0, 1.0, 0.0], a, b, c);
        assert!((e[0] - 0.5).abs() < 1e-12 && (e[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn signed_distance_to_a_plane_patch() {
        // A 10 × 10 mm grid in z = 0 with normals +z.
        let n = 20;
        let mut positions = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                positions.push([i as f32 * 0.5 - 5.0, j as f32 * 0.5 - 5.0, 0.0]);
            }
        }
        let mut faces = Vec::new();
        let id = |i: u32, j: u32| i * (n + 1) + j;
        for i in 0..n {
            for j in 0..n {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let mesh = TriMesh { positions, faces };
        let s = SurfaceIndex::new(&mesh, |_| true);
        assert!((s.signed_distance([0.3, 0.1, 0.25]) - 0.25).abs() < 1e-6);
        assert!((s.signed_distance([0.3, 0.1, -0.04]) + 0.04).abs() < 1e-6);
    }
}
