//! Crest sharpness: the signed normal curvature of the die across the margin, per vertex.
//!
//! For vertex `i` with unit normal `nᵢ`, the profile direction `tᵢ` is the insertion axis projected
//! on the tangent plane (it crosses the margin). For each neighbour `j` the normal curvature along
//! the edge is estimated by `(nᵢ − nⱼ)·(pᵢ − pⱼ) / |pᵢ − pⱼ|²` (exact on a sphere: `1/r`, positive
//! where the surface is convex), and the edges are weighted by how well they follow `tᵢ`. The
//! field is then smoothed over a small ball (Gaussian, σ = radius / 2).

use crate::geom::{V3, dot, normalized, scale, sub};
use crate::surface::Surface;

/// Profile direction at a vertex: the axis projected on the tangent plane, `None` where the
/// surface faces along the axis (|n·a| > 0.97: occlusal table, flat base).
pub(crate) fn profile_dir(n: V3, axis: V3) -> Option<V3> {
    let na = dot(n, axis);
    if na.abs() > 0.97 {
        return None;
    }
    normalized(sub(axis, scale(n, na)))
}

/// Raw directional curvature per vertex, 1/mm (convex positive), 0 where undefined and on or next
/// to an open boundary.
pub(crate) fn raw_curvature(s: &Surface, axis: V3) -> Vec<f64> {
    let _span = tracing::debug_span!("margin.sharpness.raw").entered();
    (0..s.pos.len())
        .map(|i| {
            // one-sided normals on an open boundary make a false crest; leave it out
            if s.boundary[i] || s.neighbours(i).iter().any(|&j| s.boundary[j as usize]) {
                return 0.0;
            }
            let n = s.normals[i];
            let Some(t) = profile_dir(n, axis) else {
                return 0.0;
            };
            let p = s.pos[i];
            let mut acc = 0.0;
            let mut wsum = 0.0;
            for &j in s.neighbours(i) {
                let j = j as usize;
                let d = sub(p, s.pos[j]);
                let d2 = dot(d, d);
                if d2 <= 1e-18 {
                    continue;
                }
                let dt = sub(d, scale(n, dot(d, n)));
                let Some(dt) = normalized(dt) else { continue };
                let w = dot(dt, t).powi(2);
                acc += w * dot(sub(n, s.normals[j]), d) / d2;
                wsum += w;
            }
            if wsum > 1e-9 { acc / wsum } else { 0.0 }
        })
        .collect()
}

/// Gaussian smoothing over balls of `radius` mm (weight `exp(−d²/(radius/2)²)`). The cost grows
/// with the square of the density; at the default 0.15 mm it is ≈ 40 vertices a ball at 0.05 mm
/// edges.
pub(crate) fn smooth(s: &Surface, field: &[f64], radius: f64) -> Vec<f64> {
    let _span = tracing::debug_span!("margin.sharpness.smooth").entered();
    let n = s.pos.len();
    let mut mark = vec![0u32; n];
    let mut ball = Vec::new();
    let inv = 1.0 / (0.5 * radius).powi(2);
    (0..n)
        .map(|i| {
            s.ball(i, radius, &mut mark, i as u32 + 1, &mut ball);
            let mut acc = 0.0;
            let mut wsum = 0.0;
            for &j in &ball {
                let d = sub(s.pos[j as usize], s.pos[i]);
                let w = (-dot(d, d) * inv).exp();
                acc += w * field[j as usize];
                wsum += w;
            }
            acc / wsum
        })
        .collect()
}
