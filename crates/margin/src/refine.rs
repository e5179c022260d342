//! Refinement of the loop onto the margin, resampling and projection on the die.
//!
//! The cost map places each loop point at the sharpest vertex of its cell. The margin is where the
//! unprepared tooth ends, the *lower* edge of the convex crest: on a chamfer the curvature starts
//! at the margin and fades upward, so the sharpest point sits above it. Per loop point, the
//! smoothed sharpness is binned along the profile across the loop (the direction `n × tangent`,
//! pointing occlusally, plus the depth behind the tangent plane) within a window, keeping per bin the sharpest vertex; from the peak the
//! profile is walked down to where the sharpness falls under `tol::ONSET_FRACTION` of the peak, and
//! the point moves there.

use crownsmith_mesh::spatial::PointIndex;

use crate::geom::{V3, add, closest_on_triangle, cross, dot, norm, normalized, scale, sub};
use crate::sharpness::profile_dir;
use crate::surface::Surface;
use crate::tol::ONSET_FRACTION;

/// One refined loop point.
pub(crate) struct Refined {
    pub point: V3,
    /// Peak smoothed sharpness across the loop here, 1/mm.
    pub peak: f64,
    /// Whether the sharpness fell under `ONSET_FRACTION` of the peak below it (else the point is
    /// the peak itself).
    pub found: bool,
}

/// Refine each loop vertex `loop_v[k]` (see the module doc).
pub(crate) fn refine(
    s: &Surface,
    sharp: &[f64],
    loop_v: &[u32],
    axis: V3,
    window: f64,
) -> Vec<Refined> {
    let _span = tracing::debug_span!("margin.refine", points = loop_v.len()).entered();
    let n = loop_v.len();
    let bin = (0.5 * s.median_edge).max(0.02);
    let half_width = (1.5 * s.median_edge).max(0.08);
    let nb = (2.0 * window / bin).ceil() as usize + 1;
    let mut mark = vec![0u32; s.pos.len()];
    let mut ball = Vec::new();
    let mut sum = vec![0.0; nb];
    let mut cnt = vec![0.0; nb];
    let mut psum = vec![[0.0; 3]; nb];
    (0..n)
        .map(|k| {
            let v = loop_v[k] as usize;
            let p = s.pos[v];
            let nrm = s.normals[v];
            let prev = s.pos[loop_v[(k + n - 1) % n] as usize];
            let next = s.pos[loop_v[(k + 1) % n] as usize];
            let fallback = Refined {
                point: p,
                peak: sharp[v],
                found: false,
            };
            let tan = sub(next, prev);
            let Some(b) = normalized(sub(tan, scale(nrm, dot(tan, nrm)))) else {
                return fallback;
            };
            let mut t = match normalized(cross(nrm, b)) {
                Some(t) => t,
                None => match profile_dir(nrm, axis) {
                    Some(t) => t,
                    None => return fallback,
                },
            };
            if dot(t, axis) < 0.0 {
                t = scale(t, -1.0);
            }
            s.ball(v, window, &mut mark, k as u32 + 1, &mut ball);
            sum.iter_mut().for_each(|x| *x = 0.0);
            cnt.iter_mut().for_each(|x| *x = 0.0);
            psum.iter_mut().for_each(|x| *x = [0.0; 3]);
            for &j in &ball {
                let j = j as usize;
                let d = sub(s.pos[j], p);
                if dot(d, b).abs() > half_width {
                    continue;
                }
                // across-loop coordinate along the profile: the offset along `t` plus, for
                // points that fall behind the tangent plane (a convex crest's far sides: a
                // shoulder's shelf, the root below a 45° corner), that depth, so that a shelf at
                // the corner's height still lies beyond the corner
                let along = dot(d, t);
                let st = along + along.signum() * (-dot(d, nrm)).max(0.0);
                let bi = ((st + window) / bin).floor();
                if bi < 0.0 || bi as usize >= nb {
                    continue;
                }
                let bi = bi as usize;
                // per bin the sharpest vertex: a shoulder's shelf shares the corner's height
                // and would dilute a mean
                if cnt[bi] == 0.0 || sharp[j] > sum[bi] {
                    sum[bi] = sharp[j];
                    // keep the across-loop coordinate, drop the along-loop offset
                    psum[bi] = sub(s.pos[j], scale(b, dot(d, b)));
                }
                cnt[bi] = 1.0;
            }
            let mean = |i: usize| sum[i];
            let centre = nb / 2;
            let reach = (0.5 * window / bin).ceil() as usize;
            let lo = centre.saturating_sub(reach);
            let hi = (centre + reach).min(nb - 1);
            let Some(peak_i) = (lo..=hi)
                .filter(|&i| cnt[i] > 0.0)
                .max_by(|&a, &b| mean(a).total_cmp(&mean(b)))
            else {
                return fallback;
            };
            let peak = mean(peak_i);
            if peak <= 0.0 {
                return fallback;
            }
            let mut upper = peak_i;
            let mut i = peak_i;
            while i > 0 {
                i -= 1;
                if cnt[i] == 0.0 {
                    continue;
                }
                let m = mean(i);
                if m < ONSET_FRACTION * peak {
                    let mu = mean(upper);
                    let f = ((mu - ONSET_FRACTION * peak) / (mu - m).max(1e-12)).clamp(0.0, 1.0);
                    let pu = scale(psum[upper], 1.0 / cnt[upper]);
                    let pl = scale(psum[i], 1.0 / cnt[i]);
                    return Refined {
                        point: add(pu, scale(sub(pl, pu), f)),
                        peak,
                        found: true,
                    };
                }
                upper = i;
            }
            Refined {
                point: scale(psum[peak_i], 1.0 / cnt[peak_i]),
                peak,
                found: false,
            }
        })
        .collect()
}

/// Laplacian smoothing of a closed polyline (`iterations` passes of ¼–½–¼).
pub(crate) fn smooth_loop(points: &mut [V3], iterations: usize) {
    let n = points.len();
    if n < 3 {
        return;
    }
    for _ in 0..iterations {
        let old = points.to_vec();
        for k in 0..n {
            let a = old[(k + n - 1) % n];
            let c = old[(k + 1) % n];
            points[k] = add(scale(old[k], 0.5), scale(add(a, c), 0.25));
        }
    }
}

/// Closed polyline resampled at equal arc length with `count` points.
pub(crate) fn resample(points: &[V3], count: usize) -> Vec<V3> {
    let n = points.len();
    let mut cum = Vec::with_capacity(n + 1);
    cum.push(0.0);
    for k in 0..n {
        let l = norm(sub(points[(k + 1) % n], points[k]));
        cum.push(cum[k] + l);
    }
    let total = cum[n];
    let mut out = Vec::with_capacity(count);
    let mut seg = 0;
    for i in 0..count {
        let target = total * i as f64 / count as f64;
        while seg + 1 < n && cum[seg + 1] < target {
            seg += 1;
        }
        let l = cum[seg + 1] - cum[seg];
        let f = if l > 0.0 {
            (target - cum[seg]) / l
        } else {
            0.0
        };
        let a = points[seg];
        let b = points[(seg + 1) % n];
        out.push(add(a, scale(sub(b, a), f)));
    }
    out
}

/// Length of a closed polyline, mm.
pub(crate) fn loop_length(points: &[V3]) -> f64 {
    let n = points.len();
    (0..n)
        .map(|k| norm(sub(points[(k + 1) % n], points[k])))
        .sum()
}

/// Closest points on the die: the faces around the nearest vertex and its 1-ring.
pub(crate) struct Projector<'a> {
    s: &'a Surface,
    index: PointIndex,
}

impl<'a> Projector<'a> {
    pub fn new(s: &'a Surface) -> Projector<'a> {
        let pts: Vec<[f32; 3]> = s
            .pos
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect();
        Projector {
            s,
            index: PointIndex::new(&pts),
        }
    }

    pub fn project(&self, p: V3) -> V3 {
        let Some((v, _)) = self.index.nearest([p[0] as f32, p[1] as f32, p[2] as f32]) else {
            return p;
        };
        let mut best = self.s.pos[v];
        let mut best_d = norm(sub(best, p));
        let mut visit = |f: u32| {
            let [a, b, c] = self.s.faces[f as usize];
            let q = closest_on_triangle(
                p,
                self.s.pos[a as usize],
                self.s.pos[b as usize],
                self.s.pos[c as usize],
            );
            let d = norm(sub(q, p));
            if d < best_d {
                best_d = d;
                best = q;
            }
        };
        for &f in self.s.vertex_faces(v) {
            visit(f);
        }
        for &w in self.s.neighbours(v) {
            for &f in self.s.vertex_faces(w as usize) {
                visit(f);
            }
        }
        best
    }
}

/// Drop the points of a closed loop that step backward (or not forward) in angle around the line
/// through `centre` along `axis`, so that its projection on the plane across the axis is simple.
/// The loop must run counter-clockwise seen from `+axis`, as the cost map's does.
pub(crate) fn drop_backward(points: &[V3], centre: V3, axis: V3) -> Vec<V3> {
    let (e1, e2) = crate::geom::frame(axis);
    let ang = |p: V3| {
        let q = sub(p, centre);
        dot(q, e2).atan2(dot(q, e1))
    };
    let n = points.len();
    if n < 3 {
        return points.to_vec();
    }
    // unwrapped angles; keep a point only when it is ahead of the last kept one
    let mut out: Vec<V3> = Vec::with_capacity(n);
    let start = ang(points[0]);
    let mut last = 0.0;
    out.push(points[0]);
    let mut prev_raw = start;
    let mut unwrapped = 0.0;
    for &p in &points[1..] {
        let a = ang(p);
        let mut d = a - prev_raw;
        if d > std::f64::consts::PI {
            d -= std::f64::consts::TAU;
        } else if d < -std::f64::consts::PI {
            d += std::f64::consts::TAU;
        }
        unwrapped += d;
        prev_raw = a;
        if unwrapped > last && unwrapped < std::f64::consts::TAU {
            out.push(p);
            last = unwrapped;
        }
    }
    out
}

/// Split every gap longer than `spacing` mm with points projected on the die. Returns whether
/// any gap was split.
fn split_gaps(proj: &Projector<'_>, out: &mut Vec<V3>, spacing: f64) -> bool {
    let n = out.len();
    let mut gaps = false;
    let mut next = Vec::with_capacity(n + n / 8);
    for k in 0..n {
        let a = out[k];
        let b = out[(k + 1) % n];
        next.push(a);
        let d = norm(sub(b, a));
        if d > spacing {
            gaps = true;
            let m = (d / (0.8 * spacing)).ceil() as usize;
            for i in 1..m {
                let f = i as f64 / m as f64;
                next.push(proj.project(add(a, scale(sub(b, a), f))));
            }
        }
    }
    *out = next;
    gaps
}

/// Resample at ≤ `spacing` mm and project on the die, keeping the angle around the axis strictly
/// increasing ([`drop_backward`]); gaps that projection or dropping open are split.
pub(crate) fn resample_on_surface(
    proj: &Projector<'_>,
    points: &[V3],
    spacing: f64,
    centre: V3,
    axis: V3,
) -> Vec<V3> {
    let len = loop_length(points);
    let count = ((len / (0.8 * spacing)).ceil() as usize).max(16);
    let mut out: Vec<V3> = resample(points, count)
        .into_iter()
        .map(|p| proj.project(p))
        .collect();
    for _ in 0..6 {
        let before = out.len();
        out = drop_backward(&out, centre, axis);
        let dropped = out.len() != before;
        let split = split_gaps(proj, &mut out, spacing);
        if !dropped && !split {
            break;
        }
    }
    out
}
