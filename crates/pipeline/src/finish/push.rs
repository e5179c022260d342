//! Smooth outward displacement of the outer surface: how thickening moves it (model-frame mm).
//!
//! Moving every vertex to its own target (its closest intaglio point plus the wall) and
//! tapering the moves ring by ring crumpled the occlusal anatomy: neighbouring vertices got
//! targets from different intaglio faces and moves that differ by tenths of a millimetre, each
//! ring of the taper a kink, and every move that turned a face was halved or taken back, which
//! turned the next face, and so on. On held-out set v2 the finished outer surface came out a
//! median 1.8× as rough as the model's shell (metrics-v1 §9), up to 3.1× on molars.
//!
//! Here a vertex's need (how far it must go out) only sources a displacement field: each need
//! spreads as a smooth bump `need · (1 − (g/R)²)²` (`g` the distance along the surface's edges,
//! `R` growing with the need, [`envelope`]); the field is the upper envelope of the bumps,
//! smoothed where they meet. Vertices move along directions smoothed over 2 mm of surface
//! ([`smooth_directions`]). A displacement that is smooth along the surface, applied along a
//! smooth direction, moves neighbouring vertices alike: fissures, cusp ridges and marginal
//! ridges keep their shape and the faces their normals — the anatomy is lifted, not rebuilt.
//! Where a face would still flip, the moves around it are evened out ([`settle`]) rather than
//! cut back.
//!
//! The smoothing is weighted by area and runs over geodesic balls (bounded Dijkstra on the
//! edges), not one-ring averages: marching cubes leaves sliver triangles with edges of a
//! micrometre, across which a one-ring mean tears a field apart. Hand-written: a search bounded
//! to a few millimetres is a few lines on the plain index buffers the finish stage works on,
//! where a general geodesic solver would solve over the whole surface.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::linalg::{V3, norm, scale, sub};

/// A bump's radius along the surface per mm of need, mm/mm.
const RADIUS_PER_NEED: f64 = 3.0;
/// The smallest bump radius, mm (a need of a few hundredths still spreads over about a cusp
/// slope's width, so it does not make a dimple).
const RADIUS_MIN_MM: f64 = 1.0;
/// The largest bump radius, mm.
const RADIUS_MAX_MM: f64 = 4.0;
/// Radius of the kernel that smooths the envelope where bumps meet, mm.
const SMOOTH_RADIUS_MM: f64 = 0.5;
/// Radius of the kernel that smooths the ways out of the intaglio into the directions of the
/// moves, mm.
pub(crate) const NORMAL_RADIUS_MM: f64 = 2.0;
/// Radius over which the directions are smoothed again once levelled near the rim, mm.
pub(crate) const LEVEL_RADIUS_MM: f64 = 1.0;
/// Height above the margin below which moves turn level (across the margin line), mm.
pub(crate) const RIM_DIRECTION_MM: f64 = 0.5;
/// Height above the margin below which a vertex whose smooth direction is oblique to the
/// intaglio turns toward its own way out, mm.
pub(crate) const RIM_OWN_MM: f64 = 0.3;
/// The share of a move along the smooth direction that must gain on the wall there before the
/// vertex's own way out takes over (fully at 0.4 below it).
pub(crate) const OBLIQUE_GAIN: f64 = 0.7;
/// Height above the margin over which the displacement fades in, mm: below it a vertex moves
/// by little more than its own need (the narrow bumps, [`RIM_BUMP_MM`]), so the field of the
/// wall above does not bulge the emergence profile.
const RIM_FADE_MM: f64 = 0.5;

/// Radius of the narrow bumps that keep the needs where the field fades near the rim, mm.
const RIM_BUMP_MM: f64 = 0.3;

/// The smooth bump of the fields here: 1 at 0, 0 with zero slope at `t = 1`.
fn bump(t: f64) -> f64 {
    let u = (1.0 - t * t).max(0.0);
    u * u
}

/// A frontier entry of the bounded Dijkstra (smallest distance first).
#[derive(PartialEq)]
struct Front(f64, u32);

impl Eq for Front {}

impl PartialOrd for Front {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Front {
    fn cmp(&self, other: &Self) -> Ordering {
        other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
    }
}

/// Distances along the edges of a mesh from one vertex, bounded: the scratch of a search kept
/// between searches (no clearing per search).
pub(crate) struct Geodesic {
    dist: Vec<f64>,
    stamp: Vec<u32>,
    round: u32,
    heap: BinaryHeap<Front>,
}

impl Geodesic {
    /// Scratch for a mesh of `n` vertices.
    pub(crate) fn new(n: usize) -> Geodesic {
        Geodesic {
            dist: vec![f64::INFINITY; n],
            stamp: vec![u32::MAX; n],
            round: 0,
            heap: BinaryHeap::new(),
        }
    }

    /// Calls `visit(u, g)` once for every vertex `u` nearer than `r` (mm) to `v` along the
    /// edges (`nbr`: one-rings, `positions`: mm), with that distance `g`, nearest first.
    pub(crate) fn ball(
        &mut self,
        positions: &[V3],
        nbr: &[Vec<u32>],
        v: u32,
        r: f64,
        mut visit: impl FnMut(u32, f64),
    ) {
        self.round = self.round.wrapping_add(1);
        if self.round == u32::MAX {
            self.stamp.fill(u32::MAX);
            self.round = 0;
        }
        let round = self.round;
        self.heap.clear();
        self.dist[v as usize] = 0.0;
        self.stamp[v as usize] = round;
        self.heap.push(Front(0.0, v));
        while let Some(Front(g, u)) = self.heap.pop() {
            if g > self.dist[u as usize] {
                continue;
            }
            visit(u, g);
            for &w in &nbr[u as usize] {
                let gw = g + norm(sub(positions[w as usize], positions[u as usize]));
                if gw >= r {
                    continue;
                }
                if self.stamp[w as usize] != round || gw < self.dist[w as usize] {
                    self.stamp[w as usize] = round;
                    self.dist[w as usize] = gw;
                    self.heap.push(Front(gw, w));
                }
            }
        }
    }
}

/// A third of the area of every face around each vertex, mm².
pub(crate) fn vertex_areas(positions: &[V3], faces: &[[u32; 3]]) -> Vec<f64> {
    let mut a = vec![0.0; positions.len()];
    for f in faces {
        let t = f.map(|i| positions[i as usize]);
        let area = 0.5 * norm(crate::linalg::cross(sub(t[1], t[0]), sub(t[2], t[0])));
        if area.is_finite() {
            for &i in f {
                a[i as usize] += area / 3.0;
            }
        }
    }
    a
}

/// `values` smoothed along the surface: each vertex's the area- and [`bump`]-weighted mean of
/// the values within `radius` (mm) along the edges. Weighted by area, not by neighbour count,
/// so the sliver triangles marching cubes leaves (edges of a micrometre) do not tear the field.
pub(crate) fn smooth_along<T, F>(
    positions: &[V3],
    nbr: &[Vec<u32>],
    area: &[f64],
    radius: f64,
    values: &[T],
    finish: F,
) -> Vec<T>
where
    T: Copy + Send + Sync + Default + std::ops::Add<Output = T> + std::ops::Mul<f64, Output = T>,
    F: Fn(T, T) -> T + Sync,
{
    use rayon::prelude::*;
    (0..positions.len() as u32)
        .into_par_iter()
        .map_init(
            || Geodesic::new(positions.len()),
            |geo, v| {
                let mut sum = T::default();
                let mut w = 0.0;
                geo.ball(positions, nbr, v, radius, |u, g| {
                    let k = area[u as usize] * bump(g / radius);
                    sum = sum + values[u as usize] * k;
                    w += k;
                });
                let mean = if w > 0.0 {
                    sum * (1.0 / w)
                } else {
                    values[v as usize]
                };
                finish(mean, values[v as usize])
            },
        )
        .collect()
}

/// A vector of three for [`smooth_along`].
#[derive(Clone, Copy, Default)]
pub(crate) struct Vec3(pub V3);

impl std::ops::Add for Vec3 {
    type Output = Vec3;
    fn add(self, o: Vec3) -> Vec3 {
        Vec3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}

impl std::ops::Mul<f64> for Vec3 {
    type Output = Vec3;
    fn mul(self, k: f64) -> Vec3 {
        Vec3(scale(self.0, k))
    }
}

/// Unit directions `dirs` (per vertex) smoothed over `radius` mm along the edges of the mesh
/// `positions`/`faces` (area-weighted).
pub(crate) fn smooth_directions(
    positions: &[V3],
    faces: &[[u32; 3]],
    nbr: &[Vec<u32>],
    dirs: &[V3],
    radius: f64,
) -> Vec<V3> {
    let area = vertex_areas(positions, faces);
    let v: Vec<Vec3> = dirs.iter().copied().map(Vec3).collect();
    smooth_along(positions, nbr, &area, radius, &v, |m, own| {
        let l = norm(m.0);
        if l > 1e-12 {
            Vec3(scale(m.0, 1.0 / l))
        } else {
            own
        }
    })
    .into_iter()
    .map(|v| v.0)
    .collect()
}

/// The smooth displacement field (mm, per vertex) that covers `need` (mm, per vertex; 0 = no
/// need): the upper envelope of one bump per vertex with a need (radius
/// [`RADIUS_PER_NEED`] × need, within [`RADIUS_MIN_MM`]–[`RADIUS_MAX_MM`], along the edges of
/// the mesh `positions`/`faces`), smoothed over [`SMOOTH_RADIUS_MM`] where bumps meet (which
/// lowers a lone peak by a few per cent: the next round of thickening makes that up), faded
/// in over [`RIM_FADE_MM`] above the margin (`h`: heights, mm) and zero at `fixed` vertices.
/// Each bump is Lipschitz (slope ≤ 1.54 × need / radius ≤ 0.52), and so is their envelope.
pub(crate) fn envelope(
    positions: &[V3],
    faces: &[[u32; 3]],
    nbr: &[Vec<u32>],
    need: &[f64],
    h: &[f64],
    fixed: &[bool],
) -> Vec<f64> {
    let n = positions.len();
    let mut d = vec![0.0f64; n];
    let mut geo = Geodesic::new(n);
    // The wide bumps (the field) and narrow ones (what the rim keeps where the field fades).
    let mut narrow = vec![0.0f64; n];
    for s in (0..n as u32).filter(|&i| need[i as usize] > 0.0) {
        let m = need[s as usize];
        let r = (RADIUS_PER_NEED * m).clamp(RADIUS_MIN_MM, RADIUS_MAX_MM);
        geo.ball(positions, nbr, s, r, |u, g| {
            let u = u as usize;
            d[u] = d[u].max(m * bump(g / r));
            if g < RIM_BUMP_MM {
                narrow[u] = narrow[u].max(m * bump(g / RIM_BUMP_MM));
            }
        });
    }
    let area = vertex_areas(positions, faces);
    let mut d = smooth_along(positions, nbr, &area, SMOOTH_RADIUS_MM, &d, |m, _| m);
    for i in 0..n {
        if fixed[i] {
            d[i] = 0.0;
            continue;
        }
        if h[i] < RIM_FADE_MM {
            let t = (h[i] / RIM_FADE_MM).clamp(0.0, 1.0);
            d[i] = (d[i] * t * t * (3.0 - 2.0 * t)).max(narrow[i]);
        }
    }
    d
}

/// Rounds of [`settle`].
const SETTLE_ROUNDS: usize = 30;

/// Evens out the moves (`old` → `new`, per vertex) where a face would flip (its normal turned by
/// 90° or more): the displacement of each corner of such a face and of its one-ring becomes the
/// mean of its own and its neighbours' (`nbr`), over up to [`SETTLE_ROUNDS`] rounds. A patch
/// that moves alike only translates, so its faces keep their normals; halving or taking back
/// single moves instead leaves a step that folds the next face. `fixed` vertices keep their
/// moves. Returns the corners of faces still flipped.
pub(crate) fn settle(
    new: &mut [V3],
    old: &[V3],
    nbr: &[Vec<u32>],
    faces: &[[u32; 3]],
    fixed: &[bool],
) -> usize {
    use crate::linalg::{cross, dot};
    let normal = |t: [V3; 3]| cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let turned = |new: &[V3]| -> Vec<u32> {
        let mut bad = Vec::new();
        for f in faces {
            let n0 = normal(f.map(|i| old[i as usize]));
            let n1 = normal(f.map(|i| new[i as usize]));
            let c = dot(n0, n1);
            let bad_face = c <= 0.0 && norm(n0) > 0.0;
            if bad_face {
                bad.extend(f.iter().copied());
            }
        }
        bad.sort_unstable();
        bad.dedup();
        bad
    };
    let mut bad = turned(new);
    for _ in 0..SETTLE_ROUNDS {
        if bad.is_empty() {
            break;
        }
        let mut region: Vec<u32> = bad
            .iter()
            .flat_map(|&v| std::iter::once(v).chain(nbr[v as usize].iter().copied()))
            .filter(|&v| !fixed[v as usize])
            .collect();
        region.sort_unstable();
        region.dedup();
        let disp: Vec<V3> = region
            .iter()
            .map(|&v| {
                let v = v as usize;
                let mut m = sub(new[v], old[v]);
                for &u in &nbr[v] {
                    let du = sub(new[u as usize], old[u as usize]);
                    for k in 0..3 {
                        m[k] += du[k];
                    }
                }
                scale(m, 1.0 / (nbr[v].len() + 1) as f64)
            })
            .collect();
        for (&v, dv) in region.iter().zip(&disp) {
            let v = v as usize;
            new[v] = [0, 1, 2].map(|k| old[v][k] + dv[k]);
        }
        bad = turned(new);
    }
    bad.len()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crownsmith_mesh::TriMesh;

    /// A flat grid `k × k` with spacing `s`, mm, as positions and one-rings.
    fn grid(k: usize, s: f64) -> (Vec<V3>, Vec<[u32; 3]>, Vec<Vec<u32>>) {
        let mut faces = Vec::new();
        let mut pos = Vec::new();
        for y in 0..k {
            for x in 0..k {
                pos.push([x as f32 * s as f32, y as f32 * s as f32, 0.0]);
            }
        }
        for y in 0..k - 1 {
            for x in 0..k - 1 {
                let i = (y * k + x) as u32;
                let k = k as u32;
                faces.push([i, i + 1, i + k + 1]);
                faces.push([i, i + k + 1, i + k]);
            }
        }
        let mesh = TriMesh::new(pos, faces).expect("a valid grid");
        let nbr = super::super::intaglio::vertex_rings(&mesh);
        (
            mesh.positions.iter().map(|p| p.map(f64::from)).collect(),
            mesh.faces,
            nbr,
        )
    }

    #[test]
    fn envelope_covers_every_need_and_fades_smoothly() {
        let (pos, faces, nbr) = grid(41, 0.1);
        let n = pos.len();
        let mut need = vec![0.0; n];
        // Two neighbouring needs of different size, as a sharp edge of the intaglio gives.
        need[20 * 41 + 20] = 0.4;
        need[20 * 41 + 21] = 0.1;
        let d = envelope(&pos, &faces, &nbr, &need, &vec![10.0; n], &vec![false; n]);
        for i in 0..n {
            assert!(
                d[i] >= 0.9 * need[i],
                "vertex {i}: {} < need {}",
                d[i],
                need[i]
            );
        }
        // Along the row through the sources the field falls monotonically and gently: no
        // step between neighbours larger than the bump's steepest slope allows.
        let row: Vec<f64> = (20..41).map(|x| d[20 * 41 + x]).collect();
        for w in row.windows(2) {
            assert!(w[1] <= w[0] + 1e-9, "not monotone: {row:?}");
            assert!(
                w[0] - w[1] < 0.06,
                "step {} between neighbours",
                w[0] - w[1]
            );
        }
        assert!(row[0] >= 0.36 && row[20] < 0.05, "{row:?}");
    }

    #[test]
    fn envelope_keeps_fixed_vertices_and_fades_at_the_rim() {
        let (pos, faces, nbr) = grid(21, 0.1);
        let n = pos.len();
        let mut need = vec![0.0; n];
        need[10 * 21 + 10] = 0.5;
        let mut fixed = vec![false; n];
        fixed[10 * 21 + 11] = true;
        // Height grows with y: row 0 is on the margin.
        let h: Vec<f64> = pos.iter().map(|p| p[1]).collect();
        let d = envelope(&pos, &faces, &nbr, &need, &h, &fixed);
        assert_eq!(d[10 * 21 + 11], 0.0);
        assert!(d[10 * 21 + 10] >= 0.45);
        assert_eq!(d[10], 0.0, "on the margin the field is zero");
        assert!(
            d[21 + 10] < 0.5 * d[5 * 21 + 10],
            "{} vs {}",
            d[21 + 10],
            d[5 * 21 + 10]
        );
    }
}
