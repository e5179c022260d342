//! Stage 2, context: the model frame and the model input of a case, exactly as
//! `models-spec/crown-completion-v1.md` §1–2 state (float64 throughout, float32 at the end).
//! `tests/context_fixture.rs` proves it reproduces the Python builder.

use crownsmith_model::{LingualReference, Manifest};
use rayon::prelude::*;

use crate::linalg::{V3, covariance, cross, dist2, dot, mean, norm, scale, sub, sym_eigen};
use crate::{Case, PipelineError};

/// The model frame: `q = s · R (p − c)`; rows of `R` are the model axes x, y, z in scanner
/// coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Origin `c`: the margin centroid, mm, scanner frame.
    pub origin: V3,
    /// Rotation rows x, y, z (unit, right-handed), scanner frame.
    pub rotation: [V3; 3],
    /// `s`, model units per mm.
    pub scale: f64,
}

impl Frame {
    /// Scanner mm → model units.
    pub fn to_model(&self, p: V3) -> V3 {
        let d = sub(p, self.origin);
        [
            self.scale * dot(self.rotation[0], d),
            self.scale * dot(self.rotation[1], d),
            self.scale * dot(self.rotation[2], d),
        ]
    }
    /// Scanner mm → model-frame mm (rotated and translated, not scaled).
    pub fn to_local_mm(&self, p: V3) -> V3 {
        let d = sub(p, self.origin);
        [
            dot(self.rotation[0], d),
            dot(self.rotation[1], d),
            dot(self.rotation[2], d),
        ]
    }
    /// Model-frame mm → scanner mm.
    pub fn local_mm_to_scanner(&self, m: V3) -> V3 {
        let r = &self.rotation;
        [
            self.origin[0] + r[0][0] * m[0] + r[1][0] * m[1] + r[2][0] * m[2],
            self.origin[1] + r[0][1] * m[0] + r[1][1] * m[1] + r[2][1] * m[2],
            self.origin[2] + r[0][2] * m[0] + r[1][2] * m[1] + r[2][2] * m[2],
        ]
    }
    /// Model-frame direction → scanner direction (rotation only).
    pub fn dir_to_scanner(&self, d: V3) -> V3 {
        let r = &self.rotation;
        [
            r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
            r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
            r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
        ]
    }
}

/// The model input of one case.
#[derive(Debug, Clone)]
pub struct Context {
    /// The model frame.
    pub frame: Frame,
    /// `N × 6` f32 row-major: model-frame xyz then one-hot (master, die, antagonist).
    pub context: Vec<f32>,
    /// `M × 3` f32, the resampled margin in model units, counter-clockwise seen from +z.
    pub margin: Vec<f32>,
    /// The resampled, oriented margin, mm, scanner frame (same order as `margin`).
    pub margin_mm: Vec<V3>,
    /// Chosen vertex indices per block (master, die, antagonist) into the original meshes.
    pub indices: [Vec<usize>; 3],
}

/// Resamples a closed polyline at equal arc-length spacing (§1.1); output 0 is `points[0]`.
///
/// # Errors
/// Fewer than 2 points or zero length.
pub fn resample_closed_polyline(points: &[V3], count: usize) -> Result<Vec<V3>, String> {
    let n = points.len();
    if n < 2 {
        return Err("need at least 2 points".into());
    }
    let seg: Vec<f64> = (0..n)
        .map(|i| dist2(points[(i + 1) % n], points[i]).sqrt())
        .collect();
    let mut starts = vec![0.0; n];
    for i in 1..n {
        starts[i] = starts[i - 1] + seg[i - 1];
    }
    let total = starts[n - 1] + seg[n - 1];
    if total.is_nan() || total <= 0.0 {
        return Err("the polyline has zero length".into());
    }
    let valid: Vec<usize> = (0..n).filter(|&i| seg[i] > 0.0).collect();
    let mut out = Vec::with_capacity(count);
    for k in 0..count {
        let t = k as f64 * total / count as f64;
        // Largest valid segment index with starts <= t (searchsorted right − 1, clipped).
        let pos = valid.partition_point(|&i| starts[i] <= t);
        let pos = pos.saturating_sub(1).min(valid.len() - 1);
        let i = valid[pos];
        let frac = (t - starts[i]) / seg[i];
        let a = points[i];
        let b = points[(i + 1) % n];
        out.push([
            a[0] + frac * (b[0] - a[0]),
            a[1] + frac * (b[1] - a[1]),
            a[2] + frac * (b[2] - a[2]),
        ]);
    }
    if let Some(first) = out.first_mut() {
        *first = points[0];
    }
    Ok(out)
}

/// Deterministic farthest point sampling (§2.2) in float64 squared distances: first index 0,
/// then the arg-max of the running minimum (ties: lowest index; chosen points never win again);
/// fewer points than `count` repeat the FPS order cyclically. Empty input gives an empty result.
pub fn farthest_point_sampling(points: &[V3], count: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 || count == 0 {
        return Vec::new();
    }
    let k = n.min(count);
    let mut order = Vec::with_capacity(count);
    // Coordinates in three arrays and the running minimum updated in its own pass (no branch
    // on the index), so the distance loop vectorises; the arg-max is a second pass in index
    // order. Same float64 arithmetic as `dist2`, so the same order as the plain loop.
    let xs: Vec<f64> = points.iter().map(|p| p[0]).collect();
    let ys: Vec<f64> = points.iter().map(|p| p[1]).collect();
    let zs: Vec<f64> = points.iter().map(|p| p[2]).collect();
    let mut running = vec![f64::INFINITY; n];
    let mut current = 0usize;
    for i in 0..k {
        order.push(current);
        if i + 1 == k {
            break;
        }
        // A chosen point never wins again (its distance to itself, 0, keeps −1).
        running[current] = -1.0;
        let (cx, cy, cz) = (xs[current], ys[current], zs[current]);
        // The maximum in LANES independent accumulators (no dependency chain), then the
        // first index holding it: the lowest-index arg-max, as the plain loop's strict `>`.
        const LANES: usize = 4;
        let mut top = [f64::NEG_INFINITY; LANES];
        let step = |r: &mut f64, x: f64, y: f64, z: f64, t: &mut f64| {
            let (dx, dy, dz) = (x - cx, y - cy, z - cz);
            let d = dx * dx + dy * dy + dz * dz;
            let v = if d < *r { d } else { *r };
            *r = v;
            *t = if v > *t { v } else { *t };
        };
        let whole = n / LANES * LANES;
        let (head, tail) = running.split_at_mut(whole);
        for (((r, x), y), z) in head
            .chunks_exact_mut(LANES)
            .zip(xs.chunks_exact(LANES))
            .zip(ys.chunks_exact(LANES))
            .zip(zs.chunks_exact(LANES))
        {
            for l in 0..LANES {
                step(&mut r[l], x[l], y[l], z[l], &mut top[l]);
            }
        }
        for (l, r) in tail.iter_mut().enumerate() {
            let j = whole + l;
            step(r, xs[j], ys[j], zs[j], &mut top[0]);
        }
        let best = top
            .iter()
            .fold(f64::NEG_INFINITY, |m, &v| if v > m { v } else { m });
        current = running.iter().position(|&r| r == best).unwrap_or(0);
    }
    let k = order.len();
    while order.len() < count {
        order.push(order[order.len() % k]);
    }
    order
}

fn signed_area_xy(points: &[V3]) -> f64 {
    let n = points.len();
    let mut s = 0.0;
    for i in 0..n {
        let a = points[i];
        let b = points[(i + 1) % n];
        s += a[0] * b[1] - b[0] * a[1];
    }
    0.5 * s
}

fn positive_first_component(v: V3) -> V3 {
    for c in v {
        if c.abs() > 1e-6 {
            return if c > 0.0 { v } else { scale(v, -1.0) };
        }
    }
    v
}

fn vertices_f64(p: &[[f32; 3]]) -> Vec<V3> {
    p.iter().map(|v| v.map(f64::from)).collect()
}

/// Indices of `points` within `radius` mm of `centre` (ascending).
pub fn crop_indices(points: &[V3], centre: V3, radius: f64) -> Vec<usize> {
    let r2 = radius * radius;
    (0..points.len())
        .filter(|&i| dist2(points[i], centre) <= r2)
        .collect()
}

/// Below this many mm between the margin centroid and the master arch's centroid along the
/// frame's lingual axis the scan is taken for a crop (a whole arch puts the centroid 10–25 mm
/// lingual of every tooth), and the lingual side may have come out mirrored.
pub const CROPPED_ARCH_WARN_MM: f64 = 5.0;

/// How far (mm) the whole master arch's vertex centroid lies on the lingual side (`+y`) of the
/// frame's origin, in the occlusal plane: the evidence the frame's lingual axis rests on. Negative
/// when the fallback rule chose the other side.
pub fn lingual_evidence_mm(case: &Case, frame: &Frame) -> f64 {
    let master = vertices_f64(&case.master.positions);
    if master.is_empty() {
        return 0.0;
    }
    dot(sub(mean(&master), frame.origin), frame.rotation[1])
}

/// The warning for a master arch whose centroid does not tell the lingual side
/// ([`lingual_evidence_mm`] below [`CROPPED_ARCH_WARN_MM`]), if any.
pub fn cropped_arch_warning(case: &Case, frame: &Frame) -> Option<String> {
    let e = lingual_evidence_mm(case, frame);
    (e < CROPPED_ARCH_WARN_MM).then(|| {
        format!(
            "master arch: its centroid lies only {e:.1} mm lingual of the margin (a whole arch puts it 10 mm or more away); \
             the scan looks cropped, so the crown's buccal and lingual sides may be swapped: send the whole master arch"
        )
    })
}

/// §1: the model frame and the resampled, oriented margin (mm, scanner frame).
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming `margin_line` (degenerate) or `master_arch` (empty crop
/// in the fallback branch).
pub fn compute_frame(case: &Case, manifest: &Manifest) -> Result<(Frame, Vec<V3>), PipelineError> {
    let fp = &manifest.frame;
    let mut margin = resample_closed_polyline(&case.margin, fp.margin_points)
        .map_err(|e| PipelineError::invalid("margin_line", e))?;
    let c = mean(&margin);
    let (_, vecs) = sym_eigen(covariance(&margin));
    let mut z = vecs[0];
    z = scale(z, 1.0 / norm(z));
    let ant = vertices_f64(&case.antagonist.positions);
    let a = nearest_k_mean(&ant, c, fp.antagonist_nearest_k);
    if dot(z, sub(a, c)) < 0.0 {
        z = scale(z, -1.0);
    }
    let master = vertices_f64(&case.master.positions);
    let g = mean(&master);
    let gc = sub(g, c);
    let h = sub(gc, scale(z, dot(gc, z)));
    let hn = norm(h);
    let crop_major_axis = || -> Result<V3, PipelineError> {
        let idx = crop_indices(&master, c, manifest.context.crop_radius_mm);
        if idx.is_empty() {
            return Err(PipelineError::invalid(
                "master_arch",
                "no vertex within crop_radius_mm of the margin centroid; check that the master arch and the margin line are in the same frame",
            ));
        }
        let crop: Vec<V3> = idx.iter().map(|&i| master[i]).collect();
        let (_, mvecs) = sym_eigen(covariance(&crop));
        let major = mvecs[2];
        let xp = sub(major, scale(z, dot(major, z)));
        Ok(scale(xp, 1.0 / norm(xp)))
    };
    let (mut x, y) = if fp.lingual_reference == LingualReference::CropTangent {
        // §1.4 crop_tangent: y ⊥ the crop's arch tangent, on the whole-master centroid's side.
        let xp = crop_major_axis()?;
        let u = cross(z, xp);
        let u = scale(u, 1.0 / norm(u));
        let side = dot(gc, u);
        let y = if side.abs() >= fp.min_lingual_projection_mm {
            if side > 0.0 { u } else { scale(u, -1.0) }
        } else {
            let y = cross(z, positive_first_component(xp));
            scale(y, 1.0 / norm(y))
        };
        (cross(y, z), y)
    } else if hn >= fp.min_lingual_projection_mm {
        let y = scale(h, 1.0 / hn);
        (cross(y, z), y)
    } else {
        let xp = positive_first_component(crop_major_axis()?);
        let mut y = cross(z, xp);
        y = scale(y, 1.0 / norm(y));
        (cross(y, z), y)
    };
    x = scale(x, 1.0 / norm(x));
    let frame = Frame {
        origin: c,
        rotation: [x, y, z],
        scale: fp.scale_per_mm,
    };
    let local: Vec<V3> = margin.iter().map(|p| frame.to_model(*p)).collect();
    if signed_area_xy(&local) < 0.0 {
        margin[1..].reverse();
    }
    Ok((frame, margin))
}

fn nearest_k_mean(points: &[V3], c: V3, k: usize) -> V3 {
    let d2: Vec<f64> = points.iter().map(|p| dist2(*p, c)).collect();
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&i, &j| d2[i].total_cmp(&d2[j]).then(i.cmp(&j)));
    let chosen: Vec<V3> = order
        .iter()
        .take(k.min(order.len()))
        .map(|&i| points[i])
        .collect();
    mean(&chosen)
}

/// §1–2: the model input of `case`.
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming the block (`master_arch`, `die`, `antagonist_arch`)
/// whose crop around the margin centroid is empty, or `margin_line` when it is degenerate.
pub fn build_context(case: &Case, manifest: &Manifest) -> Result<Context, PipelineError> {
    let (frame, margin_mm) = compute_frame(case, manifest)?;
    let cp = &manifest.context;
    let blocks: [(&str, &[[f32; 3]], usize); 3] = [
        ("master_arch", &case.master.positions, cp.master_points),
        ("die", &case.die.positions, cp.die_points),
        (
            "antagonist_arch",
            &case.antagonist.positions,
            cp.antagonist_points,
        ),
    ];
    let total = cp.total_points();
    // The three blocks' samplings are independent (each a serial FPS): one task each.
    let sampled: Vec<Result<Vec<usize>, PipelineError>> = blocks
        .par_iter()
        .map(|(field, verts, count)| {
            let v = vertices_f64(verts);
            let crop = crop_indices(&v, frame.origin, cp.crop_radius_mm);
            if crop.is_empty() {
                return Err(PipelineError::invalid(
                    *field,
                    format!(
                        "no vertex within {} mm of the margin centroid ({} vertices in total); check that it is in the same frame as the margin line (mm)",
                        cp.crop_radius_mm,
                        v.len()
                    ),
                ));
            }
            let cropped: Vec<V3> = crop.iter().map(|&i| v[i]).collect();
            Ok(farthest_point_sampling(&cropped, *count)
                .into_iter()
                .map(|i| crop[i])
                .collect())
        })
        .collect();
    let mut context = Vec::with_capacity(total * 6);
    let mut indices: [Vec<usize>; 3] = Default::default();
    for (b, ((_, verts, _), chosen)) in blocks.iter().zip(sampled).enumerate() {
        let chosen = chosen?;
        for &i in &chosen {
            let p = verts[i];
            let q = frame.to_model([f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]);
            let mut row = [q[0] as f32, q[1] as f32, q[2] as f32, 0.0, 0.0, 0.0];
            row[3 + b] = 1.0;
            context.extend_from_slice(&row);
        }
        indices[b] = chosen;
    }
    let margin: Vec<f32> = margin_mm
        .iter()
        .flat_map(|p| frame.to_model(*p).map(|v| v as f32))
        .collect();
    Ok(Context {
        frame,
        context,
        margin,
        margin_mm,
        indices,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_square_by_hand() {
        let sq = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let r = resample_closed_polyline(&sq, 8).expect("ok");
        let want = [
            [0.0, 0.0],
            [0.5, 0.0],
            [1.0, 0.0],
            [1.0, 0.5],
            [1.0, 1.0],
            [0.5, 1.0],
            [0.0, 1.0],
            [0.0, 0.5],
        ];
        for (p, w) in r.iter().zip(want) {
            assert!(
                (p[0] - w[0]).abs() < 1e-12 && (p[1] - w[1]).abs() < 1e-12,
                "{r:?}"
            );
        }
        assert!(resample_closed_polyline(&[[1.0; 3], [1.0; 3]], 4).is_err());
    }

    #[test]
    fn fps_on_a_line_and_cyclic_repeat() {
        let pts: Vec<V3> = (0..5).map(|i| [i as f64, 0.0, 0.0]).collect();
        assert_eq!(farthest_point_sampling(&pts, 3), vec![0, 4, 2]);
        assert_eq!(farthest_point_sampling(&pts[..2], 5), vec![0, 1, 0, 1, 0]);
        // Duplicates: a chosen point never wins again.
        let dup = [[0.0; 3], [0.0; 3], [1.0, 0.0, 0.0]];
        assert_eq!(farthest_point_sampling(&dup, 3), vec![0, 2, 1]);
    }

    /// The plain one-loop FPS of §2.2 (update, mark the current point, arg-max in one pass).
    fn fps_plain(points: &[V3], count: usize) -> Vec<usize> {
        let n = points.len();
        let k = n.min(count);
        let mut order = Vec::new();
        let mut running = vec![f64::INFINITY; n];
        let mut current = 0usize;
        for i in 0..k {
            order.push(current);
            if i + 1 == k {
                break;
            }
            let (mut best, mut best_i) = (f64::NEG_INFINITY, 0usize);
            for (j, p) in points.iter().enumerate() {
                let d = dist2(*p, points[current]);
                if d < running[j] {
                    running[j] = d;
                }
                if j == current {
                    running[j] = -1.0;
                }
                if running[j] > best {
                    best = running[j];
                    best_i = j;
                }
            }
            current = best_i;
        }
        let k = order.len();
        while order.len() < count {
            order.push(order[order.len() % k]);
        }
        order
    }

    /// The vectorised FPS picks exactly the plain loop's order, ties included: a lattice (many
    /// equal distances), duplicated points, and a scattered cloud.
    #[test]
    fn fps_matches_the_plain_loop_with_ties() {
        let mut pts: Vec<V3> = Vec::new();
        for i in 0..12 {
            for j in 0..10 {
                for k in 0..6 {
                    pts.push([i as f64 * 0.5, j as f64 * 0.5, k as f64 * 0.5]);
                }
            }
        }
        pts.extend_from_within(..40);
        let mut s: u64 = 7;
        for _ in 0..500 {
            s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let u = |s: u64, sh: u32| ((s >> sh) & 0xffff) as f64 / 6553.6;
            pts.push([u(s, 0), u(s, 16), u(s, 32)]);
        }
        for count in [1, 7, 256, 1259, 1300] {
            assert_eq!(
                farthest_point_sampling(&pts, count),
                fps_plain(&pts, count),
                "{count} points"
            );
        }
    }
}
