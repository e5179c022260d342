//! The margin line as a frame field: for any point, its foot on the margin line, the arc-length
//! parameter there, and its height above the margin measured along the local "up" direction.
//!
//! "Up" at a margin point is the insertion axis made orthogonal to the line's tangent; the
//! height `h(p) = (p − foot(p)) · up(foot)` is positive above the margin. Its zero set on a
//! surface is the surface's intersection with the ruled band swept by the margin line's
//! outward normals — the "margin cylinder" the outer surface and the die are cut along.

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

/// A closed margin polyline with a per-vertex up direction and its segments in groups with
/// bounding spheres (the nearest-segment search).
pub(crate) struct MarginFrame {
    pts: Vec<V3>,
    cum: Vec<f64>,
    up: Vec<V3>,
    length: f64,
    /// Segment `i` runs from `pts[i]` along `seg_dir[i]` (to `pts[i + 1]`, wrapping).
    seg_dir: Vec<V3>,
    /// `|seg_dir[i]|²`, mm².
    seg_l2: Vec<f64>,
    /// Bounding sphere (centre, radius) of each run of [`GROUP`] consecutive segments.
    groups: Vec<(V3, f64)>,
    /// The insertion axis (unit).
    pub axis: V3,
    /// +1 where the line runs counter-clockwise seen from above along the axis, else −1.
    winding: f64,
}

/// Segments per group of the nearest-segment search.
const GROUP: usize = 8;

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
        let seg_dir: Vec<V3> = (0..n).map(|i| sub(pts[(i + 1) % n], pts[i])).collect();
        let seg_l2 = seg_dir.iter().map(|d| dot(*d, *d)).collect();
        let groups = (0..n)
            .step_by(GROUP)
            .map(|g| {
                let ends: Vec<V3> = (g..=(g + GROUP).min(n)).map(|i| pts[i % n]).collect();
                let c = crate::linalg::mean(&ends);
                let r = ends.iter().map(|q| norm(sub(*q, c))).fold(0.0, f64::max);
                (c, r)
            })
            .collect();
        let c = crate::linalg::mean(&pts);
        let turn: f64 = (0..n)
            .map(|i| {
                let (a, b) = (sub(pts[i], c), sub(pts[(i + 1) % n], c));
                dot(crate::linalg::cross(a, b), axis)
            })
            .sum();
        let winding = if turn >= 0.0 { 1.0 } else { -1.0 };
        Some(MarginFrame {
            pts,
            cum,
            up,
            length,
            seg_dir,
            seg_l2,
            groups,
            axis,
            winding,
        })
    }

    /// The segment nearest to `p`: `(segment, parameter in [0, 1], squared distance mm²)`.
    /// Exact: groups of segments are scanned nearest bounding sphere first and skipped once
    /// their sphere is farther than the best segment so far; ties go to the lower segment.
    fn nearest_segment(&self, p: V3) -> (usize, f64, f64) {
        let n = self.pts.len();
        let mut order: Vec<(f64, usize)> = self
            .groups
            .iter()
            .enumerate()
            .map(|(g, (c, r))| ((norm(sub(p, *c)) - r).max(0.0), g))
            .collect();
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best = (0usize, 0.0f64, f64::INFINITY);
        for (lb, g) in order {
            if lb * lb > best.2 {
                break;
            }
            for i in g * GROUP..((g + 1) * GROUP).min(n) {
                let a = self.pts[i];
                let ab = self.seg_dir[i];
                let ap = sub(p, a);
                let l2 = self.seg_l2[i];
                let t = if l2 > 0.0 {
                    (dot(ap, ab) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let d = sub(ap, scale(ab, t));
                let d2 = dot(d, d);
                if d2 < best.2 || (d2 == best.2 && i < best.0) {
                    best = (i, t, d2);
                }
            }
        }
        best
    }

    /// The foot of `p` and its outward offset from the line, mm: along the horizontal normal
    /// (⟂ the segment and the local up direction) pointing away from the enclosed area.
    pub(crate) fn locate_out(&self, p: V3) -> (Foot, f64, V3) {
        let (i, t, _) = self.nearest_segment(p);
        let s = self.cum[i] + t * (self.cum[i + 1] - self.cum[i]);
        let point = add(self.pts[i], scale(self.seg_dir[i], t));
        let up = self.up_at(s);
        let out = crate::linalg::cross(self.seg_dir[i], up);
        let l = norm(out);
        let out = if l > 1e-12 {
            scale(out, self.winding / l)
        } else {
            [0.0; 3]
        };
        let d = sub(p, point);
        (Foot { s, h: dot(d, up) }, dot(d, out), out)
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

    /// Distance from `p` to the margin polyline, mm.
    pub(crate) fn distance(&self, p: V3) -> f64 {
        self.nearest_segment(p).2.sqrt()
    }

    /// The foot of `p` on the margin line (its nearest point) and its height above it.
    pub(crate) fn locate(&self, p: V3) -> Foot {
        let (i, t, _) = self.nearest_segment(p);
        let s = self.cum[i] + t * (self.cum[i + 1] - self.cum[i]);
        let point = add(self.pts[i], scale(self.seg_dir[i], t));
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

    /// Arc-length parameters of the polyline's corners strictly between `lo` and `hi` (any
    /// reals, `lo < hi`; unwrapped: a corner at `c` appears as `c + k · length` for every `k`
    /// that puts it in the interval), ascending, mm.
    pub(crate) fn corners_between(&self, lo: f64, hi: f64) -> Vec<f64> {
        let n = self.pts.len();
        let mut out = Vec::new();
        if lo.is_nan() || hi.is_nan() || lo >= hi || self.length <= 0.0 {
            return out;
        }
        let first = (lo / self.length).floor() as i64;
        let last = (hi / self.length).floor() as i64;
        for k in first..=last {
            let base = k as f64 * self.length;
            for &c in &self.cum[..n] {
                let s = base + c;
                if s > lo && s < hi {
                    out.push(s);
                }
            }
        }
        out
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A wavy closed margin of `n` points (radius 4–5 mm, ±0.6 mm in height).
    fn wavy(n: usize) -> Vec<V3> {
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                let r = 4.5 + 0.5 * (3.0 * a).sin();
                [r * a.cos(), r * a.sin(), 0.6 * (2.0 * a).cos()]
            })
            .collect()
    }

    /// The nearest segment over all of them, by the same per-segment formula.
    fn brute(pts: &[V3], p: V3) -> (usize, f64, f64) {
        let n = pts.len();
        let mut best = (0, 0.0, f64::INFINITY);
        for i in 0..n {
            let ab = sub(pts[(i + 1) % n], pts[i]);
            let ap = sub(p, pts[i]);
            let l2 = dot(ab, ab);
            let t = if l2 > 0.0 {
                (dot(ap, ab) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = sub(ap, scale(ab, t));
            if dot(d, d) < best.2 {
                best = (i, t, dot(d, d));
            }
        }
        best
    }

    #[test]
    fn the_grouped_search_finds_the_nearest_segment_near_and_far_from_the_line() {
        for n in [5, 37, 102, 1000] {
            let pts = wavy(n);
            let frame = MarginFrame::new(&pts, [0.0, 0.0, 1.0]).expect("frame");
            let mut checked = 0;
            for i in 0..400 {
                let t = i as f64;
                // From on the line out to 12 mm away, around and above it (the axis too,
                // where every segment is about equally far).
                let r = 12.0 * ((t * 0.37).sin() * 0.5 + 0.5);
                let a = t * 0.71;
                let p = [r * a.cos(), r * a.sin(), 8.0 * (t * 0.13).sin()];
                let (i_b, t_b, d2_b) = brute(&pts, p);
                let (i_g, t_g, d2_g) = frame.nearest_segment(p);
                assert!((d2_g - d2_b).abs() <= 1e-12 * d2_b.max(1.0), "n {n} {p:?}");
                // Another foot only at a tie (the distances agree, asserted above).
                if (i_g, t_g) == (i_b, t_b) {
                    checked += 1;
                }
                assert!((frame.distance(p) - d2_b.sqrt()).abs() < 1e-9);
            }
            assert!(checked > 380, "n {n}: {checked}");
        }
    }
}
