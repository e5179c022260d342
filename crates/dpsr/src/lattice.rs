//! Marching cubes on a coarser lattice of a fine ψ grid, with every vertex snapped onto the
//! fine grid's level set.
//!
//! The surface stage solves DPSR at the manifest's resolution (128³ over a 22 mm cube: 0.17 mm
//! voxels) because the solve needs that grid to keep the predicted points' detail, but a
//! mesh with one vertex per crossed voxel edge (≈ 20,000 triangles for a molar) is denser than
//! anything downstream needs: every later stage (finishing, adaptation, QA) runs closest-point
//! queries per vertex. Extracting on every `step`-th node and then moving each vertex along the
//! fine field's gradient until ψ = level (Newton steps on the trilinear fine field) keeps the
//! vertices on the same iso-surface as a full-resolution extraction, with `step²` fewer
//! triangles; what is lost is only the chord between vertices (for a 0.34 mm edge over a
//! 1 mm radius of curvature, ≈ 0.015 mm) and features narrower than the coarse cell.
//!
//! Written here because no marching-cubes crate offers a snapped, decimated extraction; the
//! Newton projection is a few lines on the grid's own trilinear interpolant.

use crate::{DpsrError, Grid3, marching_cubes_with};
use crownsmith_mesh::TriMesh;

/// Largest coarsening step accepted by [`marching_cubes_coarse`].
pub const MAX_STEP: usize = 4;

/// Extracts the `level` iso-surface of `grid` on the lattice of every `step`-th node (`step`
/// = 1 is plain [`marching_cubes_with`]), each vertex then moved onto the fine grid's level set
/// along its gradient (at most half a coarse cell; a vertex whose projection does not
/// converge within that stays where the coarse extraction put it). `to_world` maps fractional
/// **fine** node coordinates (`0..r−1`) to the caller's frame.
///
/// # Errors
/// [`DpsrError::MeshStep`] for `step` outside `1..=MAX_STEP` or leaving fewer than 2 coarse
/// nodes per axis; [`DpsrError::NonFiniteGrid`] for a NaN or infinite value.
pub fn marching_cubes_coarse(
    grid: &Grid3,
    level: f32,
    step: usize,
    to_world: impl Fn([f64; 3]) -> [f64; 3],
) -> Result<TriMesh, DpsrError> {
    let r = grid.res();
    if !(1..=MAX_STEP).contains(&step) || r < 2 || (r - 1) / step < 1 {
        return Err(DpsrError::MeshStep { step, res: r });
    }
    if step == 1 {
        return marching_cubes_with(grid, level, to_world);
    }
    if let Some(index) = grid.data().iter().position(|v| !v.is_finite()) {
        return Err(DpsrError::NonFiniteGrid { index });
    }
    let _span = tracing::debug_span!("marching_cubes_coarse", res = r, step).entered();
    let m = (r - 1) / step + 1;
    let mut data = Vec::with_capacity(m * m * m);
    for i in 0..m {
        for j in 0..m {
            for k in 0..m {
                data.push(grid.at(i * step, j * step, k * step));
            }
        }
    }
    let coarse = Grid3::from_vec(m, data).ok_or(DpsrError::MeshStep { step, res: r })?;
    let s = step as f64;
    let max_move = 0.5 * s;
    marching_cubes_with(&coarse, level, |c| {
        let x0 = c.map(|v| v * s);
        to_world(snap(grid, f64::from(level), x0, max_move))
    })
}

/// Trilinear value and gradient of `grid` at fine node coordinates `x` (clamped into the grid;
/// not periodic: the extraction never wraps).
fn value_and_gradient(grid: &Grid3, x: [f64; 3]) -> (f64, [f64; 3]) {
    let r = grid.res();
    let hi = (r - 1) as f64;
    let mut i0 = [0usize; 3];
    let mut f = [0f64; 3];
    for d in 0..3 {
        let v = x[d].clamp(0.0, hi);
        let i = (v.floor() as usize).min(r - 2);
        i0[d] = i;
        f[d] = v - i as f64;
    }
    let at = |a: usize, b: usize, c: usize| f64::from(grid.at(i0[0] + a, i0[1] + b, i0[2] + c));
    let (c000, c001, c010, c011) = (at(0, 0, 0), at(0, 0, 1), at(0, 1, 0), at(0, 1, 1));
    let (c100, c101, c110, c111) = (at(1, 0, 0), at(1, 0, 1), at(1, 1, 0), at(1, 1, 1));
    let [fx, fy, fz] = f;
    // Along z first, then y, then x.
    let c00 = c000 + fz * (c001 - c000);
    let c01 = c010 + fz * (c011 - c010);
    let c10 = c100 + fz * (c101 - c100);
    let c11 = c110 + fz * (c111 - c110);
    let c0 = c00 + fy * (c01 - c00);
    let c1 = c10 + fy * (c11 - c10);
    let value = c0 + fx * (c1 - c0);
    let gx = c1 - c0;
    let gy = (1.0 - fx) * (c01 - c00) + fx * (c11 - c10);
    let dz = |a: f64, b: f64| b - a;
    let gz = (1.0 - fx) * ((1.0 - fy) * dz(c000, c001) + fy * dz(c010, c011))
        + fx * ((1.0 - fy) * dz(c100, c101) + fy * dz(c110, c111));
    (value, [gx, gy, gz])
}

/// Newton projection of `x0` (fine node coordinates) onto `ψ = level` along the gradient: at most
/// 6 steps of at most one fine cell each; `x0` itself when the result would be more than
/// `max_move` from it or the field is flat there.
fn snap(grid: &Grid3, level: f64, x0: [f64; 3], max_move: f64) -> [f64; 3] {
    let mut x = x0;
    for _ in 0..6 {
        let (v, g) = value_and_gradient(grid, x);
        let e = v - level;
        let g2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
        if g2 < 1e-20 {
            return x0;
        }
        let mut dx = g.map(|gi| -e * gi / g2);
        let len = (dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]).sqrt();
        if len > 1.0 {
            dx = dx.map(|v| v / len);
        }
        for d in 0..3 {
            x[d] += dx[d];
        }
        let moved =
            ((x[0] - x0[0]).powi(2) + (x[1] - x0[1]).powi(2) + (x[2] - x0[2]).powi(2)).sqrt();
        if moved > max_move {
            return x0;
        }
        if len < 1e-4 {
            break;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crownsmith_mesh::topology::MeshReport;

    /// Signed distance to a sphere of radius `rad` (node units) around the grid centre.
    fn sphere(r: usize, rad: f64) -> Grid3 {
        let c = (r - 1) as f64 / 2.0;
        let mut d = Vec::with_capacity(r * r * r);
        for i in 0..r {
            for j in 0..r {
                for k in 0..r {
                    let p = [i as f64 - c, j as f64 - c, k as f64 - c];
                    d.push(((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - rad) as f32);
                }
            }
        }
        Grid3::from_vec(r, d).expect("r³ values")
    }

    /// On a sphere, a step-2 extraction has about a quarter of the triangles of the full one,
    /// stays closed, and its snapped vertices lie on the fine iso-surface (the radius) to
    /// within the fine trilinear interpolant's own error — closer than the unsnapped lattice.
    #[test]
    fn coarse_extraction_is_closed_with_vertices_on_the_fine_surface() {
        let (r, rad) = (64, 20.3);
        let g = sphere(r, rad);
        let c = (r - 1) as f64 / 2.0;
        let fine = marching_cubes_coarse(&g, 0.0, 1, |p| p).expect("fine");
        let coarse = marching_cubes_coarse(&g, 0.0, 2, |p| p).expect("coarse");
        let report = MeshReport::of(&coarse);
        assert!(report.watertight, "{report:?}");
        let ratio = coarse.faces.len() as f64 / fine.faces.len() as f64;
        assert!((0.2..0.3).contains(&ratio), "triangle ratio {ratio}");
        let err = |m: &TriMesh| {
            m.positions
                .iter()
                .map(|p| {
                    let q = p.map(|v| f64::from(v) - c);
                    ((q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - rad).abs()
                })
                .fold(0.0f64, f64::max)
        };
        let (e_fine, e_coarse) = (err(&fine), err(&coarse));
        assert!(
            e_coarse <= e_fine + 1e-3,
            "snapped {e_coarse} vs fine {e_fine}"
        );
        // Without snapping, linear interpolation across 2-cell edges is visibly worse.
        let sub = {
            let m = (r - 1) / 2 + 1;
            let mut d = Vec::new();
            for i in 0..m {
                for j in 0..m {
                    for k in 0..m {
                        d.push(g.at(2 * i, 2 * j, 2 * k));
                    }
                }
            }
            Grid3::from_vec(m, d).expect("m³")
        };
        let plain = marching_cubes_with(&sub, 0.0, |p| p.map(|v| 2.0 * v)).expect("plain");
        assert!(err(&plain) > e_coarse, "{} vs {e_coarse}", err(&plain));
    }

    #[test]
    fn bad_steps_are_errors() {
        let g = sphere(8, 2.0);
        for step in [0, MAX_STEP + 1] {
            assert!(matches!(
                marching_cubes_coarse(&g, 0.0, step, |p| p),
                Err(DpsrError::MeshStep { .. })
            ));
        }
    }
}
