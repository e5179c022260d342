//! Surface sampling and vertex normals.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::types::v3;
use crate::{PointCloud, TriMesh};

/// Area of every triangle, mm².
pub fn face_areas(mesh: &TriMesh) -> Vec<f64> {
    (0..mesh.faces.len())
        .map(|f| {
            let [a, b, c] = mesh.triangle(f);
            0.5 * v3::norm(v3::cross(v3::sub(b, a), v3::sub(c, a)))
        })
        .collect()
}

/// Unit face normals (counter-clockwise winding is the outside); `None` for zero-area faces.
pub fn face_normals(mesh: &TriMesh) -> Vec<Option<[f32; 3]>> {
    (0..mesh.faces.len())
        .map(|f| {
            let [a, b, c] = mesh.triangle(f);
            unit(v3::cross(v3::sub(b, a), v3::sub(c, a)))
        })
        .collect()
}

fn unit(n: [f64; 3]) -> Option<[f32; 3]> {
    let l = v3::norm(n);
    (l > 0.0 && l.is_finite()).then(|| [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32])
}

/// Area-weighted vertex normals: the normalised sum of the (area-scaled) normals of the faces
/// around each vertex. `None` for a vertex used by no face of non-zero area.
pub fn vertex_normals(mesh: &TriMesh) -> Vec<Option<[f32; 3]>> {
    let mut acc = vec![[0f64; 3]; mesh.positions.len()];
    for (f, tri) in mesh.faces.iter().enumerate() {
        let [a, b, c] = mesh.triangle(f);
        let n = v3::cross(v3::sub(b, a), v3::sub(c, a)); // |n| = 2·area
        for &i in tri {
            let s = &mut acc[i as usize];
            s[0] += n[0];
            s[1] += n[1];
            s[2] += n[2];
        }
    }
    acc.into_iter().map(unit).collect()
}

/// `n` points sampled uniformly on the surface (probability proportional to area), with the
/// normal of the face each lies on. Deterministic for a given `seed` (ChaCha8).
///
/// # Behaviour
/// Returns an empty cloud when the mesh has no face of non-zero area. Points keep the mesh frame
/// and unit (mm).
pub fn sample_surface(mesh: &TriMesh, n: usize, seed: u64) -> PointCloud {
    let areas = face_areas(mesh);
    let mut cdf = Vec::with_capacity(areas.len());
    let mut total = 0.0;
    for a in &areas {
        total += a;
        cdf.push(total);
    }
    if total.is_nan() || total <= 0.0 || n == 0 {
        return PointCloud {
            positions: Vec::new(),
            normals: Some(Vec::new()),
        };
    }
    let normals = face_normals(mesh);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pos = Vec::with_capacity(n);
    let mut nrm = Vec::with_capacity(n);
    for _ in 0..n {
        let u: f64 = rng.random::<f64>() * total;
        let f = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
        let [a, b, c] = mesh.triangle(f);
        let (r1, r2): (f64, f64) = (rng.random(), rng.random());
        let s = r1.sqrt();
        let (wa, wb, wc) = (1.0 - s, s * (1.0 - r2), s * r2);
        pos.push([
            (wa * a[0] + wb * b[0] + wc * c[0]) as f32,
            (wa * a[1] + wb * b[1] + wc * c[1]) as f32,
            (wa * a[2] + wb * b[2] + wc * c[2]) as f32,
        ]);
        nrm.push(normals[f].unwrap_or([0.0; 3]));
    }
    PointCloud {
        positions: pos,
        normals: Some(nrm),
    }
}

/// A point on a face of a mesh: where, and on which face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceSample {
    /// Position, mesh frame and unit (mm).
    pub point: [f64; 3],
    /// Index of the face it lies on.
    pub face: u32,
    /// Area it stands for, mm² (the face's area shared among its samples).
    pub area: f64,
}

/// Samples every face of `mesh` on a regular barycentric lattice with points at most about
/// `spacing` mm apart (a face whose longest edge is `L` is split into `n² `, `n = ⌈L /
/// spacing⌉`, sub-triangles and sampled at their centroids), plus every corner of every face
/// (so no vertex is missed and a point lies within `spacing` of every point of the surface).
/// Deterministic; used where a check must hold everywhere on the surface and not only at the
/// vertices (QA: penetration, wall thickness, intaglio gap). Zero-area faces give their corners
/// only. `max_per_face` caps `n²` for one face (a sliver many times `spacing` long keeps its
/// corners and a coarser lattice). Only faces for which `keep(face)` is true are sampled (their
/// corners included).
///
/// The corners come first (one sample per vertex of a kept face, with area 0), then the face
/// samples in face order.
pub fn dense_samples(
    mesh: &TriMesh,
    spacing: f64,
    max_per_face: usize,
    keep: impl Fn(usize) -> bool,
) -> Vec<FaceSample> {
    let spacing = if spacing.is_finite() && spacing > 0.0 {
        spacing
    } else {
        f64::INFINITY
    };
    let mut out = Vec::new();
    let mut seen = vec![false; mesh.positions.len()];
    let kept: Vec<usize> = (0..mesh.faces.len()).filter(|&f| keep(f)).collect();
    for &f in &kept {
        for &v in &mesh.faces[f] {
            if let Some(s) = seen.get_mut(v as usize)
                && !*s
            {
                *s = true;
                out.push(FaceSample {
                    point: mesh.positions[v as usize].map(f64::from),
                    face: f as u32,
                    area: 0.0,
                });
            }
        }
    }
    let cap = max_per_face.max(1);
    for f in kept {
        let [a, b, c] = mesh.triangle(f);
        let area = 0.5 * v3::norm(v3::cross(v3::sub(b, a), v3::sub(c, a)));
        if !(area > 0.0 && area.is_finite()) {
            continue;
        }
        let longest = v3::norm(v3::sub(b, a))
            .max(v3::norm(v3::sub(c, b)))
            .max(v3::norm(v3::sub(a, c)));
        let mut n = ((longest / spacing).ceil() as usize).max(1);
        while n > 1 && n * n > cap {
            n -= 1;
        }
        let share = area / (n * n) as f64;
        let nf = n as f64;
        let mut push = |i: f64, j: f64| {
            let (u, w) = (i / nf, j / nf);
            let t = 1.0 - u - w;
            out.push(FaceSample {
                point: [0, 1, 2].map(|k| t * a[k] + u * b[k] + w * c[k]),
                face: f as u32,
                area: share,
            });
        };
        // Upward sub-triangles (i, j), (i+1, j), (i, j+1): centroid (i + 1/3, j + 1/3); downward
        // ones (i+1, j), (i+1, j+1), (i, j+1): centroid (i + 2/3, j + 2/3).
        for i in 0..n {
            for j in 0..n - i {
                push(i as f64 + 1.0 / 3.0, j as f64 + 1.0 / 3.0);
                if i + j + 1 < n {
                    push(i as f64 + 2.0 / 3.0, j as f64 + 2.0 / 3.0);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> TriMesh {
        TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [2.0, 0.0, 0.0],
                [2.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn sampling_is_deterministic_and_on_the_surface() {
        let m = square();
        let a = sample_surface(&m, 500, 3);
        let b = sample_surface(&m, 500, 3);
        let c = sample_surface(&m, 500, 4);
        assert_eq!(a, b);
        assert_ne!(a, c);
        for (p, n) in a.positions.iter().zip(a.normals.unwrap()) {
            assert!(p[0] >= 0.0 && p[0] <= 2.0 && p[1] >= 0.0 && p[1] <= 1.0 && p[2] == 0.0);
            assert_eq!(n, [0.0, 0.0, 1.0]);
        }
    }

    #[test]
    fn sampling_follows_area() {
        // Two triangles of area 1 and 3: about a quarter of the points on the first.
        let m = TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [10.0, 0.0, 0.0],
                [13.0, 0.0, 0.0],
                [10.0, 2.0, 0.0],
            ],
            faces: vec![[0, 1, 2], [3, 4, 5]],
        };
        let s = sample_surface(&m, 20_000, 1);
        let first = s.positions.iter().filter(|p| p[0] < 5.0).count() as f64 / 20_000.0;
        assert!((first - 0.25).abs() < 0.02, "{first}");
    }

    #[test]
    fn vertex_normals_of_a_flat_mesh_point_up() {
        let n = vertex_normals(&square());
        assert!(n.iter().all(|v| v.unwrap() == [0.0, 0.0, 1.0]));
        let mut m = square();
        m.positions.push([5.0, 5.0, 5.0]); // unused vertex
        assert!(vertex_normals(&m)[4].is_none());
    }

    #[test]
    fn dense_samples_cover_the_faces_with_their_area() {
        let m = square();
        let s = dense_samples(&m, 0.1, 10_000, |_| true);
        // Corners first: the 4 vertices.
        assert!(s[..4].iter().all(|x| x.area == 0.0));
        let total: f64 = s.iter().map(|x| x.area).sum();
        assert!((total - 2.0).abs() < 1e-12, "{total}");
        // Every point of the square is within the spacing of a sample.
        for i in 0..=20 {
            for j in 0..=10 {
                let q = [i as f64 * 0.1, j as f64 * 0.1, 0.0];
                let d = s
                    .iter()
                    .map(|x| v3::norm(v3::sub(x.point, q)))
                    .fold(f64::INFINITY, f64::min);
                assert!(d <= 0.1, "{q:?}: {d}");
            }
        }
        // Samples lie on their face (z = 0, inside the square).
        assert!(s.iter().all(|x| x.point[2] == 0.0
            && (0.0..=2.0).contains(&x.point[0])
            && (0.0..=1.0).contains(&x.point[1])));
        // The cap bounds the count per face; zero or bad spacing gives one sample per face.
        let coarse = dense_samples(&m, 0.1, 16, |_| true);
        assert_eq!(coarse.len(), 4 + 2 * 16);
        assert_eq!(dense_samples(&m, 0.0, 100, |_| true).len(), 4 + 2);
        // One face kept: its three corners and its lattice.
        assert_eq!(dense_samples(&m, 0.0, 100, |f| f == 1).len(), 3 + 1);
    }
}
