//! Surface roughness (metrics-v1 §9): how far each face's normal turns from the mean normal of
//! the surface around it, in degrees.
//!
//! A smooth anatomical surface turns slowly — its faces agree with their neighbourhood to a
//! few degrees — while a surface crumpled into facets (a fold pushed out, a thickening that
//! moved vertices by different amounts) turns at every face. The measure is read on area
//! samples, not on vertices, so it does not depend on the triangle density: a surface split
//! finer at the same shape gives about the same value.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::sample::dense_samples;
use crownsmith_mesh::spatial::PointIndex;
use rayon::prelude::*;

/// Spacing of the area samples, mm.
pub const ROUGHNESS_SPACING_MM: f64 = 0.1;

/// Area samples making a face's neighbourhood (about 0.3 mm across at the spacing).
pub const ROUGHNESS_NEIGHBOURS: usize = 40;

/// The cross product of a triangle's edges (its normal, twice its area long).
fn area_normal(t: [[f64; 3]; 3]) -> [f64; 3] {
    let (u, v) = (
        [t[1][0] - t[0][0], t[1][1] - t[0][1], t[1][2] - t[0][2]],
        [t[2][0] - t[0][0], t[2][1] - t[0][1], t[2][2] - t[0][2]],
    );
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

fn length(n: [f64; 3]) -> f64 {
    (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
}

fn unit_normal(t: [[f64; 3]; 3]) -> Option<[f64; 3]> {
    let n = area_normal(t);
    let l = length(n);
    (l > 1e-12).then(|| n.map(|x| x / l))
}

/// The area-weighted mean, over the faces `keep` selects, of the angle (degrees) between a
/// face's unit normal and the area-weighted mean normal of the [`ROUGHNESS_NEIGHBOURS`] area
/// samples ([`ROUGHNESS_SPACING_MM`] lattice, each carrying its face's normal) nearest to the
/// face's centroid. `None` when fewer faces than that are kept or none has area.
pub fn roughness_deg(mesh: &TriMesh, keep: impl Fn(usize) -> bool + Sync) -> Option<f64> {
    let normals: Vec<Option<[f64; 3]>> = (0..mesh.faces.len())
        .map(|f| unit_normal(mesh.triangle(f)))
        .collect();
    let samples: Vec<_> = dense_samples(mesh, ROUGHNESS_SPACING_MM, 64, &keep)
        .into_iter()
        .filter(|s| s.area > 0.0 && normals[s.face as usize].is_some())
        .collect();
    if samples.len() < ROUGHNESS_NEIGHBOURS {
        return None;
    }
    let index = PointIndex::new(
        &samples
            .iter()
            .map(|s| s.point.map(|x| x as f32))
            .collect::<Vec<_>>(),
    );
    // Per face in parallel, summed in face order: the same surface gives the same bits.
    let per_face: Vec<(f64, f64)> = (0..mesh.faces.len())
        .into_par_iter()
        .filter(|&f| keep(f))
        .filter_map(|f| {
            let n = normals[f]?;
            let t = mesh.triangle(f);
            let c = [0, 1, 2].map(|k| ((t[0][k] + t[1][k] + t[2][k]) / 3.0) as f32);
            let mut m = [0.0f64; 3];
            for (i, _) in index.knn(c, ROUGHNESS_NEIGHBOURS) {
                let s = &samples[i];
                let sn = normals[s.face as usize]?;
                for k in 0..3 {
                    m[k] += s.area * sn[k];
                }
            }
            let l = length(m);
            if l <= 0.0 {
                return None;
            }
            let cos = ((n[0] * m[0] + n[1] * m[1] + n[2] * m[2]) / l).clamp(-1.0, 1.0);
            let a = 0.5 * length(area_normal(t));
            Some((a * cos.acos().to_degrees(), a))
        })
        .collect();
    let (sum, area) = per_face
        .iter()
        .fold((0.0, 0.0), |x, y| (x.0 + y.0, x.1 + y.1));
    (area > 0.0).then(|| sum / area)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(r: f64, levels: usize) -> TriMesh {
        crate::test_shapes::octahedron_sphere(levels, |_| r)
    }

    #[test]
    fn a_smooth_sphere_is_smooth_at_any_density_and_a_crumpled_one_is_not() {
        // A 5 mm sphere at two densities: the neighbourhood's curvature alone turns the normals
        // by a few degrees, the same for both.
        let coarse = roughness_deg(&sphere(5.0, 5), |_| true).expect("coarse");
        let fine = roughness_deg(&sphere(5.0, 6), |_| true).expect("fine");
        assert!(
            coarse < 3.0 && fine < 3.0,
            "coarse {coarse:.2}°, fine {fine:.2}°"
        );
        assert!(
            (coarse - fine).abs() < 1.0,
            "coarse {coarse:.2}°, fine {fine:.2}°"
        );
        // The fine sphere crumpled: every vertex moved along its radius by ±0.05 mm.
        let mut rough = sphere(5.0, 6);
        for (i, p) in rough.positions.iter_mut().enumerate() {
            let s = if (i * 2_654_435_761) % 7 < 3 {
                1.01
            } else {
                0.99
            };
            *p = p.map(|x| x * s);
        }
        let crumpled = roughness_deg(&rough, |_| true).expect("crumpled");
        assert!(
            crumpled > 3.0 * fine,
            "crumpled {crumpled:.2}° vs smooth {fine:.2}°"
        );
    }
}
