//! The margin line as a frame field: for any point, its foot on the margin line, the arc-length
//! parameter there, and its height above the margin measured along the local "up" direction.
//!
//! "Up" at a margin point is the insertion axis made orthogonal to the line's tangent; the
//! height `h(p) = (p − foot(p)) · up(foot)` is positive above the margin. Its zero set on a
//! surface is the surface's intersection with the ruled band swept by the margin line's
//! outward normals — the "margin cylinder" the outer surface and the die are cut along.

use crownsmith_mesh::spatial::PointIndex;

use crate::linalg::{V3, dot, norm, scale, sub};

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn unit(a: V3) -> V3 {
    let l = norm(a);
    if l > 0.0 { scale(a, 1.0 / l) } else { a }
}

/// Where a point lies relative to the margin line.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Foot {
    /// Arc-length parameter of `point`, mm in `[0, length)`.
    pub s: f64,
    /// Height of the query above the margin along the local up direction, mm.
    pub h: f64,
}

/// A closed margin polyline with a per-vertex up direction and a search index.
pub(crate) struct MarginFrame {
    pts: Vec<V3>,
    cum: Vec<f64>,
    up: Vec<V3>,
    length: f64,
    index: PointIndex,
    seg_of: Vec<u32>,
    /// The insertion axis (unit).
    pub axis: V3,
}

const SAMPLE_MM: f64 = 0.05;

impl MarginFrame {
    /// `margin`: closed polyline, mm (≥ 3 distinct points); `axis`: insertion direction (unit).
    pub(crate) fn new(margin: &[V3], axis: V3) -> Option<MarginFrame> {
        let mut pts: Vec<V3> = Vec::with_capacity(margin.len());
        for p in margin {
            if pts.last().is_none_or(|q| norm(sub(*p, *q)) > 1e-9) {
                pts.push(*p);
            }
        }
        while pts.len() > 1 && norm(sub(pts[0], pts[pts.len() - 1])) <= 1e-9 {
            pts.pop();
        }
        let n = pts.len();
        if n < 3 {
            return None;
        }
        let mut cum = vec![0.0; n + 1];
        for i in 0..n {
            cum[i + 1] = cum[i] + norm(sub(pts[(i + 1) % n], pts[i]));
        }
        let length = cum[n];
        let up = (0..n)
            .map(|i| {
                let t = unit(sub(pts[(i + 1) % n], pts[(i + n - 1) % n]));
                let u = sub(axis, scale(t, dot(axis, t)));
                if norm(u) < 1e-6 { axis } else { unit(u) }
            })
            .collect();
        // Dense samples (≤ 0.05 mm apart) so the nearest sample lies on or next to the
        // nearest segment.
        let mut samples = Vec::new();
        let mut seg_of = Vec::new();
        for i in 0..n {
            let a = pts[i];
            let b = pts[(i + 1) % n];
            let k = ((cum[i + 1] - cum[i]) / SAMPLE_MM).ceil().max(1.0) as usize;
            for j in 0..k {
                let t = j as f64 / k as f64;
                samples.push(add(a, scale(sub(b, a), t)).map(|v| v as f32));
                seg_of.push(i as u32);
            }
        }
        let index = PointIndex::new(&samples);
        Some(MarginFrame {
            pts,
            cum,
            up,
            length,
            index,
            seg_of,
            axis,
        })
    }

    /// Mean of the margin polyline's vertices, mm.
    pub(crate) fn centroid(&self) -> V3 {
        crate::linalg::mean(&self.pts)
    }

    /// Total arc length, mm.
    pub(crate) fn length(&self) -> f64 {
        self.length
    }

    /// The up direction at arc length `s` (unit).
    pub(crate) fn up_at(&self, s: f64) -> V3 {
        let n = self.pts.len();
        let s = s.rem_euclid(self.length);
        let i = self.cum.partition_point(|&c| c <= s).clamp(1, n) - 1;
        let seg = self.cum[i + 1] - self.cum[i];
        let t = if seg > 0.0 {
            ((s - self.cum[i]) / seg).clamp(0.0, 1.0)
        } else {
            0.0
        };
        unit(add(
            scale(self.up[i], 1.0 - t),
            scale(self.up[(i + 1) % n], t),
        ))
    }

    /// Distance from `p` to the margin polyline, mm (the nearest of the five segments around
    /// the nearest dense sample, as [`MarginFrame::locate`]).
    pub(crate) fn distance(&self, p: V3) -> f64 {
        let n = self.pts.len();
        let near = self
            .index
            .nearest(p.map(|v| v as f32))
            .map_or(0, |(k, _)| self.seg_of[k] as usize);
        (0..5)
            .map(|d| {
                let i = (near + n + d - 2) % n;
                let a = self.pts[i];
                let ab = sub(self.pts[(i + 1) % n], a);
                let l2 = dot(ab, ab);
                let t = if l2 > 0.0 {
                    (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                norm(sub(p, add(a, scale(ab, t))))
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The foot of `p` on the margin line and its height above it.
    pub(crate) fn locate(&self, p: V3) -> Foot {
        let n = self.pts.len();
        let near = self
            .index
            .nearest(p.map(|v| v as f32))
            .map_or(0, |(k, _)| self.seg_of[k] as usize);
        let mut best = (f64::INFINITY, 0usize, 0.0f64);
        for d in 0..5 {
            let i = (near + n + d - 2) % n;
            let a = self.pts[i];
            let ab = sub(self.pts[(i + 1) % n], a);
            let l2 = dot(ab, ab);
            let t = if l2 > 0.0 {
                (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = add(a, scale(ab, t));
            let d2 = dot(sub(p, q), sub(p, q));
            if d2 < best.0 {
                best = (d2, i, t);
            }
        }
        let (_, i, t) = best;
        let s = self.cum[i] + t * (self.cum[i + 1] - self.cum[i]);
        let point = add(
            self.pts[i],
            scale(sub(self.pts[(i + 1) % n], self.pts[i]), t),
        );
        let h = dot(sub(p, point), self.up_at(s));
        Foot { s, h }
    }

    /// Targets on the margin line for the vertices of a closed rim loop: spread by the rim's own
    /// arc length (each step at least a quarter of the mean step), starting at the foot of the first vertex and running the way the feet run,
    /// so the rim covers the whole line once, in order, without two vertices on one spot.
    pub(crate) fn rim_targets(&self, rim: &[V3]) -> Vec<V3> {
        let n = rim.len();
        if n == 0 {
            return Vec::new();
        }
        let feet: Vec<f64> = rim.iter().map(|p| self.locate(*p).s).collect();
        let len = self.length;
        let wrapped = |d: f64| (d + 0.5 * len).rem_euclid(len) - 0.5 * len;
        let drift: f64 = (0..n).map(|k| wrapped(feet[(k + 1) % n] - feet[k])).sum();
        let sign = if drift < 0.0 { -1.0 } else { 1.0 };
        // Each step counts at least a quarter of the mean step: a cut can leave two rim
        // vertices a fraction of a micrometre apart, and spreading them by their own distance
        // would keep them together (a sliver in the margin strip).
        let step = |k: usize| norm(sub(rim[(k + 1) % n], rim[k]));
        let floor = 0.25 * (0..n).map(step).sum::<f64>() / n as f64;
        let mut cum = vec![0.0; n + 1];
        for k in 0..n {
            cum[k + 1] = cum[k] + step(k).max(floor);
        }
        let total = cum[n].max(1e-12);
        // Start where the feet say on average (least-squares offset of the spread).
        let offset = {
            let (mut sx, mut sy) = (0.0, 0.0);
            for k in 0..n {
                let a = (feet[k] - sign * len * cum[k] / total) / len * std::f64::consts::TAU;
                sx += a.cos();
                sy += a.sin();
            }
            sy.atan2(sx) / std::f64::consts::TAU * len
        };
        (0..n)
            .map(|k| self.at(offset + sign * len * cum[k] / total))
            .collect()
    }

    /// The margin point at arc length `s` (any real; taken modulo the length), mm.
    pub(crate) fn at(&self, s: f64) -> V3 {
        let n = self.pts.len();
        let s = s.rem_euclid(self.length);
        let i = self.cum.partition_point(|&c| c <= s).clamp(1, n) - 1;
        let seg = self.cum[i + 1] - self.cum[i];
        let t = if seg > 0.0 {
            ((s - self.cum[i]) / seg).clamp(0.0, 1.0)
        } else {
            0.0
        };
        add(
            self.pts[i],
            scale(sub(self.pts[(i + 1) % n], self.pts[i]), t),
        )
    }
}
