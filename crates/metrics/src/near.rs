//! Closest points near a surface, on a uniform grid of its faces.
//!
//! [`crate::SurfaceIndex`] answers any query exactly through parry's BVH, but building that
//! BVH (and parry's pseudo-normals, kept in hash maps) costs about 1 µs per face — for a
//! 10–40k-face die crop that is more than all of QA's intaglio-gap queries together, which
//! only ask for the die within a millimetre of each intaglio vertex. [`NearIndex`] bins the
//! faces into cells of about two mean edge lengths (a counting sort: two passes over the
//! faces) and searches rings of cells around a query out to a caller-given distance. Same
//! answers as `SurfaceIndex` for queries within that distance: the exact closest point (the
//! point–triangle projection in f64) and the inside test on the angle-weighted pseudo-normal
//! of the closest feature (face, edge or vertex; Bærentzen & Aanæs 2005), with parry's
//! conventions (a query on the surface counts as inside).

use crownsmith_mesh::TriMesh;

use crate::Closest;
use crate::distance::{
    At, cross, dot, norm, project_on_triangle, sub, usable_face_normal, vertex_faces,
};

/// The largest number of grid cells; a larger box gets coarser cells.
const MAX_CELLS: usize = 1 << 21;

/// A surface's faces on a uniform grid for closest-point queries within a bounded distance
/// ([`NearIndex::closest_within`]); coordinates in the caller's frame, mm. Outward normals are
/// assumed (counter-clockwise faces seen from outside), as for [`crate::SurfaceIndex`].
pub struct NearIndex {
    positions: Vec<[f64; 3]>,
    faces: Vec<[u32; 3]>,
    /// Unit normal of each indexed face.
    face_normals: Vec<[f64; 3]>,
    /// Angle-weighted sum of the unit normals of each vertex's faces (not normalised: only
    /// its direction is read).
    vertex_normals: Vec<[f64; 3]>,
    /// Bounding sphere of each indexed face (centroid, radius), mm.
    spheres: Vec<[f64; 4]>,
    /// Indexed faces of each vertex (CSR: `vf_faces[vf_start[v]..vf_start[v + 1]]`).
    vf_start: Vec<u32>,
    vf_faces: Vec<u32>,
    /// Lower corner of the grid, mm.
    origin: [f64; 3],
    /// Cell edge length, mm.
    cell: f64,
    dims: [usize; 3],
    /// Faces overlapping each cell (by bounding box; CSR over cells, x fastest).
    cell_start: Vec<u32>,
    cell_faces: Vec<u32>,
}

impl std::fmt::Debug for NearIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NearIndex")
            .field("faces", &self.faces.len())
            .field("cell_mm", &self.cell)
            .field("dims", &self.dims)
            .field("entries", &self.cell_faces.len())
            .finish_non_exhaustive()
    }
}

impl NearIndex {
    /// Indexes the faces of `mesh` for which `keep(face)` is true. Degenerate faces (zero
    /// area, repeated or out-of-range indices) are skipped, as by [`crate::SurfaceIndex::new`].
    pub fn new(mesh: &TriMesh, keep: impl Fn(usize) -> bool) -> NearIndex {
        let nv = mesh.positions.len();
        let positions: Vec<[f64; 3]> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
        let mut faces = Vec::new();
        let mut face_normals = Vec::new();
        for (fi, f) in mesh.faces.iter().enumerate() {
            if !keep(fi) {
                continue;
            }
            if let Some(n) = usable_face_normal(f, &mesh.positions) {
                faces.push(*f);
                face_normals.push(n);
            }
        }
        let mut vertex_normals = vec![[0.0f64; 3]; nv];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let mut edge_sum = 0.0;
        for (f, n) in faces.iter().zip(&face_normals) {
            let t = f.map(|i| positions[i as usize]);
            for k in 0..3 {
                let (a, b, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
                let (u, v) = (sub(b, a), sub(c, a));
                let angle = norm(cross(u, v)).atan2(dot(u, v));
                let vn = &mut vertex_normals[f[k] as usize];
                for j in 0..3 {
                    vn[j] += angle * n[j];
                    lo[j] = lo[j].min(a[j]);
                    hi[j] = hi[j].max(a[j]);
                }
                edge_sum += norm(u);
            }
        }
        let (vf_start, vf_faces) = vertex_faces(&faces, nv);
        let spheres = faces
            .iter()
            .map(|f| {
                let t = f.map(|i| positions[i as usize]);
                let c = [0, 1, 2].map(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0);
                let r = t.iter().map(|v| norm(sub(*v, c))).fold(0.0, f64::max);
                [c[0], c[1], c[2], r]
            })
            .collect();
        let mut index = NearIndex {
            positions,
            faces,
            face_normals,
            vertex_normals,
            spheres,
            vf_start,
            vf_faces,
            origin: [0.0; 3],
            cell: 1.0,
            dims: [0; 3],
            cell_start: vec![0],
            cell_faces: Vec::new(),
        };
        if index.faces.is_empty() {
            return index;
        }
        let mean_edge = edge_sum / (3 * index.faces.len()) as f64;
        let extent = [0, 1, 2].map(|k| hi[k] - lo[k]);
        let mut cell = (2.0 * mean_edge).max(1e-3);
        let dims = loop {
            let d = extent.map(|e| (e / cell).floor() as usize + 1);
            if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= MAX_CELLS {
                break d;
            }
            cell *= 1.5;
        };
        index.origin = lo;
        index.cell = cell;
        index.dims = dims;
        let ranges: Vec<[[usize; 2]; 3]> = index
            .faces
            .iter()
            .map(|f| {
                let t = f.map(|i| index.positions[i as usize]);
                [0, 1, 2].map(|k| {
                    let a = t[0][k].min(t[1][k]).min(t[2][k]);
                    let b = t[0][k].max(t[1][k]).max(t[2][k]);
                    [index.axis_cell(a, k), index.axis_cell(b, k)]
                })
            })
            .collect();
        let ncells = dims[0] * dims[1] * dims[2];
        let mut start = vec![0u32; ncells + 1];
        let each = |r: &[[usize; 2]; 3], f: &mut dyn FnMut(usize)| {
            for z in r[2][0]..=r[2][1] {
                for y in r[1][0]..=r[1][1] {
                    for x in r[0][0]..=r[0][1] {
                        f(x + dims[0] * (y + dims[1] * z));
                    }
                }
            }
        };
        for r in &ranges {
            each(r, &mut |c| start[c + 1] += 1);
        }
        for c in 0..ncells {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut cell_faces = vec![0u32; start[ncells] as usize];
        for (fi, r) in ranges.iter().enumerate() {
            each(r, &mut |c| {
                cell_faces[fill[c] as usize] = fi as u32;
                fill[c] += 1;
            });
        }
        index.cell_start = start;
        index.cell_faces = cell_faces;
        index
    }

    /// Number of indexed triangles.
    pub fn len(&self) -> usize {
        self.faces.len()
    }

    /// True when no face is indexed.
    pub fn is_empty(&self) -> bool {
        self.faces.is_empty()
    }

    /// The cell of coordinate `x` along axis `k`, clamped to the grid.
    fn axis_cell(&self, x: f64, k: usize) -> usize {
        let c = ((x - self.origin[k]) / self.cell).floor();
        (c.max(0.0) as usize).min(self.dims[k] - 1)
    }

    /// The closest surface point to `p` (mm) when the surface comes within `max_distance` mm
    /// of it, with the pseudo-normal inside test; `None` otherwise (and for an empty index or
    /// a non-finite query). The answer carries no face feature, so
    /// [`crate::SurfaceIndex::folded`] reads `false` for it.
    pub fn closest_within(&self, p: [f64; 3], max_distance: f64) -> Option<Closest> {
        if self.faces.is_empty()
            || !p.iter().all(|v| v.is_finite())
            || !(max_distance >= 0.0 && max_distance.is_finite())
        {
            return None;
        }
        let cell = self.cell;
        let grid_hi = [0, 1, 2].map(|k| self.origin[k] + self.dims[k] as f64 * cell);
        let outside: f64 = (0..3)
            .map(|k| {
                (self.origin[k] - p[k])
                    .max(p[k] - grid_hi[k])
                    .max(0.0)
                    .powi(2)
            })
            .sum::<f64>()
            .sqrt();
        if outside > max_distance {
            return None;
        }
        // The query's cell, unclamped (it may lie outside the grid; cells there are empty).
        let c = [0, 1, 2].map(|k| ((p[k] - self.origin[k]) / cell).floor() as i64);
        let wall = (0..3)
            .map(|k| {
                let lo = self.origin[k] + c[k] as f64 * cell;
                (p[k] - lo).min(lo + cell - p[k])
            })
            .fold(f64::INFINITY, f64::min)
            .max(0.0);
        let mut best: Option<(u32, [f64; 3], At, f64)> = None;
        let mut best_d2 = max_distance * max_distance;
        let dims = self.dims.map(|d| d as i64);
        let kmax = (max_distance / cell).ceil() as i64 + 1;
        let mut ring: Vec<(f64, usize)> = Vec::with_capacity(32);
        for k in 0..=kmax {
            // The shell's non-empty cells that could hold a nearer point, nearest first.
            ring.clear();
            let range = |a: usize| (c[a] - k).max(0)..=(c[a] + k).min(dims[a] - 1);
            for z in range(2) {
                for y in range(1) {
                    let mut push = |x: i64| {
                        let id = (x + dims[0] * (y + dims[1] * z)) as usize;
                        if self.cell_start[id] == self.cell_start[id + 1] {
                            return;
                        }
                        let lb: f64 = [x, y, z]
                            .iter()
                            .enumerate()
                            .map(|(a, &i)| {
                                let lo = self.origin[a] + i as f64 * cell;
                                (lo - p[a]).max(p[a] - lo - cell).max(0.0).powi(2)
                            })
                            .sum();
                        if lb <= best_d2 {
                            ring.push((lb, id));
                        }
                    };
                    if (z - c[2]).abs() == k || (y - c[1]).abs() == k {
                        range(0).for_each(&mut push);
                    } else {
                        // Inside the shell's y–z extent only its two x faces are on the shell.
                        for x in [c[0] - k, c[0] + k] {
                            if (0..dims[0]).contains(&x) {
                                push(x);
                            }
                        }
                    }
                }
            }
            ring.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            for &(lb, id) in &ring {
                if lb > best_d2 {
                    break;
                }
                let cs = self.cell_start[id] as usize..self.cell_start[id + 1] as usize;
                for &fi in &self.cell_faces[cs] {
                    // The face's bounding sphere first: most faces of a cell are farther
                    // than the best answer so far.
                    let [cx, cy, cz, r] = self.spheres[fi as usize];
                    let gap = (norm(sub(p, [cx, cy, cz])) - r).max(0.0);
                    if gap * gap > best_d2 {
                        continue;
                    }
                    let t = self.faces[fi as usize].map(|i| self.positions[i as usize]);
                    let (q, at) = project_on_triangle(p, t[0], t[1], t[2]);
                    let d = sub(p, q);
                    let d2 = dot(d, d);
                    if d2 < best_d2 || (best.is_none() && d2 <= best_d2) {
                        best_d2 = d2;
                        best = Some((fi, q, at, d2));
                    }
                }
            }
            let covered = k as f64 * cell + wall;
            if best.is_some_and(|b| b.3.sqrt() <= covered) || covered >= max_distance {
                break;
            }
        }
        let (fi, q, at, d2) = best?;
        Some(Closest {
            point: q,
            distance: d2.sqrt(),
            inside: dot(sub(p, q), self.pseudo_normal(fi, at)) <= 0.0,
            feature: None,
        })
    }

    /// The pseudo-normal of face `fi`'s feature `at` (direction only).
    fn pseudo_normal(&self, fi: u32, at: At) -> [f64; 3] {
        let f = self.faces[fi as usize];
        match at {
            At::Face => self.face_normals[fi as usize],
            At::Vertex(i) => self.vertex_normals[f[i as usize % 3] as usize],
            At::Edge(i) => {
                let (a, b) = match i {
                    0 => (f[0], f[1]),
                    1 => (f[1], f[2]),
                    _ => (f[0], f[2]),
                };
                let s = self.vf_start[a as usize] as usize..self.vf_start[a as usize + 1] as usize;
                self.vf_faces[s]
                    .iter()
                    .filter(|&&g| self.faces[g as usize].contains(&b))
                    .fold([0.0; 3], |acc, &g| {
                        let n = self.face_normals[g as usize];
                        [acc[0] + n[0], acc[1] + n[1], acc[2] + n[2]]
                    })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SurfaceIndex;

    /// A closed, outward icosphere-like surface: an octahedron subdivided `n` times and pushed
    /// onto a sphere of radius `r`, with a dent so that it has concave edges and vertices.
    fn dented_sphere(n: usize, r: f64) -> TriMesh {
        // A dent around +z: the surface sinks by up to 40 % of the radius.
        crate::test_shapes::octahedron_sphere(n, |u| r * (1.0 - 0.4 * (u[2] - 0.7).max(0.0) / 0.3))
    }

    fn probes(mesh: &TriMesh, offsets: &[f64]) -> Vec<[f64; 3]> {
        let mut out = Vec::new();
        for (i, p) in mesh.positions.iter().enumerate() {
            let p = p.map(f64::from);
            for (j, &o) in offsets.iter().enumerate() {
                // Vary the direction so the probes meet faces, edges and vertices.
                let d = [
                    ((i * 7 + j * 3) % 11) as f64 - 5.0,
                    ((i * 5 + j) % 13) as f64 - 6.0,
                    ((i * 3 + j * 7) % 9) as f64 - 4.0,
                ];
                let l = norm(d).max(1e-9);
                out.push([0, 1, 2].map(|k| p[k] + o * d[k] / l));
            }
            // The vertex itself (on the surface).
            out.push(p);
        }
        out
    }

    #[test]
    fn same_distances_and_sides_as_the_bvh_index_within_the_reach() {
        let mesh = dented_sphere(4, 5.0);
        let near = NearIndex::new(&mesh, |_| true);
        let bvh = SurfaceIndex::new(&mesh, |_| true);
        let reach = 0.8;
        let mut within = 0;
        for p in probes(&mesh, &[0.01, 0.1, 0.4, 0.79, 1.5, 3.0]) {
            let exact = bvh.closest(p).expect("closest");
            match near.closest_within(p, reach) {
                Some(c) => {
                    within += 1;
                    assert!(
                        (c.distance - exact.distance).abs() < 1e-9,
                        "{p:?}: {} vs {}",
                        c.distance,
                        exact.distance
                    );
                    assert!(c.distance <= reach);
                    // The side may only differ on the surface itself (distance 0 is inside
                    // for both, up to rounding of the projection).
                    if exact.distance > 1e-9 {
                        assert_eq!(c.inside, exact.inside, "{p:?} at {}", exact.distance);
                    }
                }
                None => assert!(
                    exact.distance > reach - 1e-9,
                    "{p:?}: missed at {}",
                    exact.distance
                ),
            }
        }
        assert!(within > 1000, "{within}");
    }

    /// A regular tetrahedron (edge 3 mm): its edges are sharp enough (normals 109° apart) that
    /// one face's normal gives the wrong side near them; only the pseudo-normal is right.
    #[test]
    fn sides_at_the_sharp_edges_and_vertices_of_a_tetrahedron() {
        let s = 3.0 / (2.0f32).sqrt() / 2.0;
        let mesh = TriMesh {
            positions: vec![[s, s, s], [s, -s, -s], [-s, s, -s], [-s, -s, s]],
            faces: vec![[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]],
        };
        let near = NearIndex::new(&mesh, |_| true);
        let bvh = SurfaceIndex::new(&mesh, |_| true);
        let pos: Vec<[f64; 3]> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
        let mut anchors = pos.clone();
        for (a, b) in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)] {
            anchors.push([0, 1, 2].map(|k| 0.5 * (pos[a][k] + pos[b][k])));
        }
        let mut checked = 0;
        for a in &anchors {
            for i in 0..6 {
                for j in 0..12 {
                    let (th, ph) = (
                        0.5 * std::f64::consts::PI * (i as f64 + 0.5) / 3.0,
                        j as f64 * std::f64::consts::FRAC_PI_6,
                    );
                    let d = [th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()];
                    for r in [0.05, 0.3] {
                        let p = [0, 1, 2].map(|k| a[k] + r * d[k]);
                        let exact = bvh.closest(p).expect("bvh");
                        let c = near.closest_within(p, 0.5).expect("within reach");
                        if exact.distance < 1e-9 {
                            // On an edge (some directions run along one): no side to check.
                            continue;
                        }
                        assert!((c.distance - exact.distance).abs() < 1e-9, "{p:?}");
                        assert_eq!(c.inside, exact.inside, "{p:?}");
                        // The brute-force side: inside the tetrahedron ⇔ behind all four planes.
                        let behind = mesh.faces.iter().all(|f| {
                            let t = f.map(|v| pos[v as usize]);
                            dot(sub(p, t[0]), cross(sub(t[1], t[0]), sub(t[2], t[0]))) < 0.0
                        });
                        assert_eq!(c.inside, behind, "{p:?}");
                        checked += 1;
                    }
                }
            }
        }
        // Most probes: some directions run exactly along an edge (skipped above).
        assert!(checked > 10 * 6 * 12 * 2 * 9 / 10, "{checked}");
    }

    #[test]
    fn far_and_invalid_queries_and_an_empty_index_answer_none() {
        let mesh = dented_sphere(2, 5.0);
        let near = NearIndex::new(&mesh, |_| true);
        assert!(near.closest_within([0.0, 0.0, 40.0], 1.0).is_none());
        assert!(near.closest_within([f64::NAN, 0.0, 0.0], 1.0).is_none());
        assert!(near.closest_within([5.0, 0.0, 0.0], f64::NAN).is_none());
        // The centre is 3–5 mm from the surface (the dent is nearest): inside, found with a
        // long enough reach, at the BVH's distance.
        let c = near.closest_within([0.0, 0.0, 0.0], 6.0).expect("centre");
        let exact = SurfaceIndex::new(&mesh, |_| true)
            .closest([0.0; 3])
            .expect("bvh");
        assert!(
            c.inside && (c.distance - exact.distance).abs() < 1e-9,
            "{c:?} vs {exact:?}"
        );
        assert!(near.closest_within([0.0, 0.0, 0.0], 2.0).is_none());
        let none = NearIndex::new(&mesh, |_| false);
        assert!(none.is_empty() && none.closest_within([5.0, 0.0, 0.0], 1.0).is_none());
    }
}
