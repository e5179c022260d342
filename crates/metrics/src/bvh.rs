//! A bounding-volume hierarchy of triangles for closest-point and ray queries (mm, f64).
//!
//! Why not parry's BVH, which [`crate::SurfaceIndex`] used before: finishing, adaptation and QA
//! ask millions of closest-point queries per crown, nearly all within a millimetre of the
//! surface, and parry's generic best-first descent (a binary heap per query, composite-shape
//! callbacks) cost about 2.5 µs a query on a 40k-face die, with pseudo-normals kept in hash
//! maps that made the build cost about 1 µs a face. This tree is specialised for that work: a
//! flat array of nodes in depth-first order split at the median of the longest axis of the
//! face centroids, leaves of up to [`LEAF`] faces whose corners are stored next to each other,
//! and a depth-first descent with a fixed stack that visits the nearer child first and prunes
//! every box farther than the best answer so far. Answers are exact: the same point–triangle
//! projection ([`crate::distance::project_on_triangle`]) and the same ray–triangle test as
//! before, so only ties between equally near faces may resolve to another face.

use crate::distance::{At, cross, dot, project_on_triangle, sub};

/// Faces per leaf at most.
const LEAF: usize = 4;
/// Depth of the descent stack; a median split of up to 2³² faces is at most 32 deep.
const STACK: usize = 64;

/// One node: its box, and either its faces (`count > 0`: `slots[start..start + count]`) or,
/// for an inner node (`count == 0`), its second child at `start` (the first is the next node).
#[derive(Debug, Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    start: u32,
    count: u32,
}

/// Triangles (corners in mm) in a BVH; faces are named by their index in the slice given to
/// [`FaceBvh::new`].
#[derive(Debug, Clone, Default)]
pub(crate) struct FaceBvh {
    nodes: Vec<Node>,
    /// Face index of each leaf slot.
    ids: Vec<u32>,
    /// Corners of each leaf slot's face.
    tris: Vec<[[f64; 3]; 3]>,
}

/// Squared distance from `p` to the box `lo`–`hi` (0 inside).
fn box_d2(p: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> f64 {
    let mut d2 = 0.0;
    for k in 0..3 {
        let d = (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0);
        d2 += d * d;
    }
    d2
}

/// The entry and exit times of the ray `o + t·d` (`inv` = 1/d per axis) through the box, or
/// `None` when it misses it within `[0, t_max]`.
fn box_ray(o: [f64; 3], inv: [f64; 3], lo: [f64; 3], hi: [f64; 3], t_max: f64) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, t_max);
    for k in 0..3 {
        if !inv[k].is_finite() {
            // Parallel to this slab: inside it for all times, or never.
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o[k]) * inv[k], (hi[k] - o[k]) * inv[k]);
        let (a, b) = if a <= b { (a, b) } else { (b, a) };
        t0 = t0.max(a);
        t1 = t1.min(b);
        if t0 > t1 {
            return None;
        }
    }
    Some(t0)
}

/// Where the ray `o + t·d` meets triangle `t` (either side): the time and whether it meets the
/// back (the side against the counter-clockwise normal). `None` when it misses, runs parallel
/// to the plane or meets it behind the origin.
pub(crate) fn ray_triangle(o: [f64; 3], d: [f64; 3], t: &[[f64; 3]; 3]) -> Option<(f64, bool)> {
    let ab = sub(t[1], t[0]);
    let ac = sub(t[2], t[0]);
    let n = cross(ab, ac);
    let dn = dot(n, d);
    if dn == 0.0 {
        return None;
    }
    let ap = sub(o, t[0]);
    let h = dot(ap, n);
    // The origin on the side the ray leaves: it cannot reach the plane.
    if (h < 0.0 && dn < 0.0) || (h > 0.0 && dn > 0.0) {
        return None;
    }
    let back = dn > 0.0;
    let s = dn.abs();
    let e = cross(ap, d);
    // Barycentric coordinates (scaled by s) of the crossing, on the side the ray comes from.
    let (v, w) = if h < 0.0 {
        (-dot(ac, e), dot(ab, e))
    } else {
        (dot(ac, e), -dot(ab, e))
    };
    if v < 0.0 || v > s || w < 0.0 || v + w > s {
        return None;
    }
    Some((h.abs() / s, back))
}

impl FaceBvh {
    /// The tree of `tris` (corners, mm). Empty input gives an empty tree.
    pub(crate) fn new(tris: &[[[f64; 3]; 3]]) -> FaceBvh {
        let n = tris.len();
        if n == 0 {
            return FaceBvh::default();
        }
        let centroid: Vec<[f64; 3]> = tris
            .iter()
            .map(|t| [0, 1, 2].map(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0))
            .collect();
        let mut ids: Vec<u32> = (0..n as u32).collect();
        let mut nodes: Vec<Node> = Vec::with_capacity(2 * n / LEAF + 1);
        Self::build(&mut nodes, &mut ids, &centroid, tris, 0, n);
        let tris_in_order = ids.iter().map(|&f| tris[f as usize]).collect();
        FaceBvh {
            nodes,
            ids,
            tris: tris_in_order,
        }
    }

    /// Appends the subtree over `ids[s..e]` in depth-first order (its first child right
    /// after it) and returns its node index. Median splits keep the depth at ⌈log₂ n⌉.
    fn build(
        nodes: &mut Vec<Node>,
        ids: &mut [u32],
        centroid: &[[f64; 3]],
        tris: &[[[f64; 3]; 3]],
        s: usize,
        e: usize,
    ) -> usize {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        let (mut clo, mut chi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for &f in &ids[s..e] {
            for c in &tris[f as usize] {
                for k in 0..3 {
                    lo[k] = lo[k].min(c[k]);
                    hi[k] = hi[k].max(c[k]);
                }
            }
            let c = centroid[f as usize];
            for k in 0..3 {
                clo[k] = clo[k].min(c[k]);
                chi[k] = chi[k].max(c[k]);
            }
        }
        let at = nodes.len();
        nodes.push(Node {
            lo,
            hi,
            start: s as u32,
            count: (e - s) as u32,
        });
        if e - s <= LEAF {
            return at;
        }
        let axis = (0..3)
            .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
            .unwrap_or(0);
        let mid = s + (e - s) / 2;
        ids[s..e].select_nth_unstable_by(mid - s, |&a, &b| {
            centroid[a as usize][axis].total_cmp(&centroid[b as usize][axis])
        });
        Self::build(nodes, ids, centroid, tris, s, mid);
        let second = Self::build(nodes, ids, centroid, tris, mid, e);
        nodes[at].start = second as u32;
        nodes[at].count = 0;
        at
    }

    /// The face nearest to `p` within `max_distance` mm (inclusive): its index, the closest
    /// point on it, where on it that point lies, and the squared distance. `None` when every
    /// face is farther (or the tree is empty).
    pub(crate) fn closest_within(
        &self,
        p: [f64; 3],
        max_distance: f64,
    ) -> Option<(u32, [f64; 3], At, f64)> {
        if self.nodes.is_empty() || max_distance.is_nan() || max_distance < 0.0 {
            return None;
        }
        let mut best: Option<(u32, [f64; 3], At, f64)> = None;
        let mut best_d2 = max_distance * max_distance;
        let mut stack = [0u32; STACK];
        let mut top = 0usize;
        let mut node = 0usize;
        loop {
            let nd = &self.nodes[node];
            if nd.count > 0 {
                let s = nd.start as usize;
                for slot in s..s + nd.count as usize {
                    let t = &self.tris[slot];
                    let (q, at) = project_on_triangle(p, t[0], t[1], t[2]);
                    let d = sub(p, q);
                    let d2 = dot(d, d);
                    if d2 < best_d2 || (best.is_none() && d2 <= best_d2) {
                        best_d2 = d2;
                        best = Some((self.ids[slot], q, at, d2));
                    }
                }
            } else {
                let (a, b) = (node + 1, nd.start as usize);
                let da = box_d2(p, self.nodes[a].lo, self.nodes[a].hi);
                let db = box_d2(p, self.nodes[b].lo, self.nodes[b].hi);
                let (near, dn, far, df) = if da <= db {
                    (a, da, b, db)
                } else {
                    (b, db, a, da)
                };
                if dn <= best_d2 {
                    if df <= best_d2 && top < STACK {
                        stack[top] = far as u32;
                        top += 1;
                    }
                    node = near;
                    continue;
                }
            }
            // Next pending node still within reach.
            loop {
                if top == 0 {
                    return best;
                }
                top -= 1;
                let n = stack[top] as usize;
                if box_d2(p, self.nodes[n].lo, self.nodes[n].hi) <= best_d2 {
                    node = n;
                    break;
                }
            }
        }
    }

    /// The first face the ray from `origin` along `dir` meets within `max_distance` (times
    /// in units of `|dir|`): its index, the time and whether the ray meets its back.
    pub(crate) fn first_hit(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        max_distance: f64,
    ) -> Option<(u32, f64, bool)> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv = dir.map(|v| 1.0 / v);
        let mut best: Option<(u32, f64, bool)> = None;
        let mut t_max = max_distance;
        let mut stack = [0u32; STACK];
        let mut top = 0usize;
        box_ray(origin, inv, self.nodes[0].lo, self.nodes[0].hi, t_max)?;
        let mut node = 0usize;
        loop {
            let nd = &self.nodes[node];
            if nd.count > 0 {
                let s = nd.start as usize;
                for slot in s..s + nd.count as usize {
                    if let Some((t, back)) = ray_triangle(origin, dir, &self.tris[slot])
                        && t <= t_max
                        && best.is_none_or(|b| t < b.1)
                    {
                        t_max = t;
                        best = Some((self.ids[slot], t, back));
                    }
                }
            } else {
                let (a, b) = (node + 1, nd.start as usize);
                let ta = box_ray(origin, inv, self.nodes[a].lo, self.nodes[a].hi, t_max);
                let tb = box_ray(origin, inv, self.nodes[b].lo, self.nodes[b].hi, t_max);
                let next = match (ta, tb) {
                    (Some(x), Some(y)) => {
                        let (near, far) = if x <= y { (a, b) } else { (b, a) };
                        if top < STACK {
                            stack[top] = far as u32;
                            top += 1;
                        }
                        Some(near)
                    }
                    (Some(_), None) => Some(a),
                    (None, Some(_)) => Some(b),
                    (None, None) => None,
                };
                if let Some(n) = next {
                    node = n;
                    continue;
                }
            }
            loop {
                if top == 0 {
                    return best;
                }
                top -= 1;
                let n = stack[top] as usize;
                if box_ray(origin, inv, self.nodes[n].lo, self.nodes[n].hi, t_max).is_some() {
                    node = n;
                    break;
                }
            }
        }
    }
}

impl FaceBvh {
    /// How many faces the ray from `origin` along `dir` crosses within `max_distance` (times in
    /// units of `|dir|`, the origin itself excluded). Its parity tells inside from outside of a
    /// closed surface unless the ray grazes an edge or a vertex.
    pub(crate) fn count_hits(&self, origin: [f64; 3], dir: [f64; 3], max_distance: f64) -> usize {
        if self.nodes.is_empty() {
            return 0;
        }
        let inv = dir.map(|v| 1.0 / v);
        let mut stack = [0u32; STACK];
        let mut top = 0usize;
        let mut hits = 0usize;
        let mut next = Some(0usize);
        while let Some(node) = next {
            let nd = &self.nodes[node];
            if box_ray(origin, inv, nd.lo, nd.hi, max_distance).is_some() {
                if nd.count > 0 {
                    let s = nd.start as usize;
                    hits += (s..s + nd.count as usize)
                        .filter(|&slot| {
                            ray_triangle(origin, dir, &self.tris[slot])
                                .is_some_and(|(t, _)| t > 0.0 && t <= max_distance)
                        })
                        .count();
                } else {
                    if top < STACK {
                        stack[top] = nd.start;
                        top += 1;
                    }
                    next = Some(node + 1);
                    continue;
                }
            }
            next = (top > 0).then(|| {
                top -= 1;
                stack[top] as usize
            });
        }
        hits
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distance::norm;

    fn shape() -> Vec<[[f64; 3]; 3]> {
        let mesh = crate::test_shapes::octahedron_sphere(4, |u| {
            3.0 * (1.0 - 0.4 * (u[2] - 0.7).max(0.0) / 0.3) + 0.3 * (5.0 * u[0]).sin()
        });
        mesh.faces
            .iter()
            .map(|f| f.map(|i| mesh.positions[i as usize].map(f64::from)))
            .collect()
    }

    fn probe(i: usize) -> [f64; 3] {
        // A deterministic scatter over [-5, 5]³.
        let h = |k: usize| ((i * 2_654_435_761 + k * 40_503) % 10_007) as f64 / 10_007.0;
        [10.0 * h(1) - 5.0, 10.0 * h(2) - 5.0, 10.0 * h(3) - 5.0]
    }

    #[test]
    fn closest_point_is_the_brute_force_one() {
        let tris = shape();
        let bvh = FaceBvh::new(&tris);
        for i in 0..3000 {
            let p = probe(i);
            let brute = tris
                .iter()
                .map(|t| {
                    let (q, _) = project_on_triangle(p, t[0], t[1], t[2]);
                    norm(sub(p, q))
                })
                .fold(f64::INFINITY, f64::min);
            let (f, q, _, d2) = bvh.closest_within(p, f64::INFINITY).expect("some face");
            assert!(
                (d2.sqrt() - brute).abs() < 1e-12,
                "{p:?}: {} vs {brute}",
                d2.sqrt()
            );
            let t = tris[f as usize];
            assert!(
                (norm(sub(p, project_on_triangle(p, t[0], t[1], t[2]).0)) - brute).abs() < 1e-12
            );
            assert!((norm(sub(p, q)) - brute).abs() < 1e-12);
            // Bounded: found exactly when within the bound.
            for r in [0.05, 0.3, 1.0] {
                let got = bvh.closest_within(p, r);
                assert_eq!(got.is_some(), brute <= r, "{p:?} r {r}: brute {brute}");
            }
        }
    }

    #[test]
    fn first_hit_is_the_brute_force_one() {
        let tris = shape();
        let bvh = FaceBvh::new(&tris);
        let mut hits = 0;
        for i in 0..3000 {
            let o = probe(i);
            let d = {
                let v = sub(probe(i + 7919), o);
                let l = norm(v).max(1e-9);
                v.map(|x| x / l)
            };
            let brute = tris
                .iter()
                .enumerate()
                .filter_map(|(f, t)| ray_triangle(o, d, t).map(|(t, b)| (f as u32, t, b)))
                .filter(|x| x.1 <= 4.0)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let got = bvh.first_hit(o, d, 4.0);
            match (got, brute) {
                (Some(g), Some(b)) => {
                    assert!((g.1 - b.1).abs() < 1e-12, "{o:?}: {g:?} vs {b:?}");
                    if g.0 == b.0 {
                        assert_eq!(g.2, b.2);
                    }
                    hits += 1;
                }
                (None, None) => {}
                other => panic!("{o:?} {d:?}: {other:?}"),
            }
        }
        assert!(hits > 500, "{hits}");
    }

    #[test]
    fn a_ray_from_inside_meets_the_back_and_from_outside_the_front() {
        let tris = shape();
        let bvh = FaceBvh::new(&tris);
        let (_, t, back) = bvh.first_hit([0.0; 3], [1.0, 0.0, 0.0], 10.0).expect("hit");
        assert!(back && t > 2.0 && t < 4.0, "{t} {back}");
        let (_, t, back) = bvh
            .first_hit([6.0, 0.0, 0.0], [-1.0, 0.0, 0.0], 10.0)
            .expect("hit");
        assert!(!back && t > 2.0 && t < 4.0, "{t} {back}");
        assert!(
            bvh.first_hit([6.0, 0.0, 0.0], [1.0, 0.0, 0.0], 10.0)
                .is_none()
        );
        assert!(
            FaceBvh::new(&[])
                .first_hit([0.0; 3], [1.0, 0.0, 0.0], 1.0)
                .is_none()
        );
        assert!(FaceBvh::new(&[]).closest_within([0.0; 3], 1.0).is_none());
        // Parity: odd from inside, even from outside (the dented, wavy sphere is closed).
        let odd = |o: [f64; 3], d: [f64; 3]| bvh.count_hits(o, d, 100.0) % 2 == 1;
        assert!(odd([0.1, 0.2, 0.05], [0.36, 0.48, 0.8]));
        assert!(!odd([5.0, 0.2, 0.05], [-0.6, 0.0, 0.8]));
        assert_eq!(
            bvh.count_hits([5.0, 0.21, 0.07], [-1.0, 0.0, 0.0], 100.0) % 2,
            0
        );
    }
}
