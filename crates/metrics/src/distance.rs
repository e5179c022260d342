//! Point-to-triangle and point-to-polyline distances, and a signed distance to a surface.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn add_scaled(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + t * b[0], a[1] + t * b[1], a[2] + t * b[2]]
}
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// The closest point to `p` on triangle `(a, b, c)` (Ericson, *Real-Time Collision Detection*,
/// §5.1.5). Degenerate triangles give a point on their longest edge or a vertex.
pub fn closest_point_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    project_on_triangle(p, a, b, c).0
}

/// [`closest_point_on_triangle`] with where on the triangle the point lies: a vertex (0 = a,
/// 1 = b, 2 = c), an edge (parry's order: 0 = ab, 1 = bc, 2 = ac) or the interior.
pub(crate) fn project_on_triangle(
    p: [f64; 3],
    a: [f64; 3],
    b: [f64; 3],
    c: [f64; 3],
) -> ([f64; 3], At) {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, At::Vertex(0));
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, At::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 && d1 - d3 != 0.0 {
        return (add_scaled(a, ab, d1 / (d1 - d3)), At::Edge(0));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, At::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 && d2 - d6 != 0.0 {
        return (add_scaled(a, ac, d2 / (d2 - d6)), At::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    let e = (d4 - d3) + (d5 - d6);
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 && e != 0.0 {
        return (add_scaled(b, sub(c, b), (d4 - d3) / e), At::Edge(1));
    }
    let denom = va + vb + vc;
    if denom == 0.0 {
        // Degenerate: best of the three vertices.
        let mut best = (a, At::Vertex(0));
        for (k, q) in [(1, b), (2, c)] {
            if norm(sub(p, q)) < norm(sub(p, best.0)) {
                best = (q, At::Vertex(k));
            }
        }
        return best;
    }
    let v = vb / denom;
    let w = vc / denom;
    (add_scaled(add_scaled(a, ab, v), ac, w), At::Face)
}

/// Distance from `p` to the closed polyline `line` (`#N × 3`, the last point joins the first), mm.
/// `+∞` for an empty line.
pub fn point_polyline_distance(p: [f64; 3], line: &[[f64; 3]]) -> f64 {
    let n = line.len();
    let mut best = f64::INFINITY;
    for i in 0..n {
        let a = line[i];
        let b = line[(i + 1) % n];
        let ab = sub(b, a);
        let len2 = dot(ab, ab);
        let t = if len2 > 0.0 {
            (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        best = best.min(norm(sub(p, add_scaled(a, ab, t))));
    }
    best
}

/// The nearest surface point to a query, from [`SurfaceIndex::closest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    /// The closest point on the surface (or the nearest indexed point of a point cloud), mm.
    pub point: [f64; 3],
    /// Euclidean distance from the query to [`Closest::point`], mm (≥ 0).
    pub distance: f64,
    /// The query lies behind the surface: the vector from the closest point to the query
    /// points against the angle-weighted pseudo-normal of the closest feature (face, edge or
    /// vertex; Bærentzen & Aanæs 2005). Exact for closed, consistently oriented surfaces;
    /// always `false` for a point cloud (no orientation).
    pub inside: bool,
    /// The closest face and where on it (vertex, edge, interior): what
    /// [`SurfaceIndex::folded`] looks at. `None` for a point cloud.
    pub(crate) feature: Option<(u32, At)>,
}

/// Where on its face a closest point lies (parry's `TrianglePointLocation` without the
/// barycentric coordinates): a vertex of the face (0–2), an edge (parry's order: 0 = AB, 1 = BC,
/// 2 = AC), or its interior.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum At {
    Vertex(u32),
    Edge(u32),
    Face,
}

/// A surface prepared for distance queries: a triangle mesh in a bounding-volume hierarchy
/// (`crate::bvh`) with angle-weighted pseudo-normals, or — when the input has no faces — its
/// vertices as a point cloud.
///
/// The closest point is exact (BVH descent, point–triangle projection in f64). The inside test
/// uses the pseudo-normal of the closest feature, which is correct at edges and vertices (a
/// single face normal is not). Outward normals are assumed (counter-clockwise faces seen from
/// outside).
///
/// A point cloud (no faces) gives unsigned distances to its nearest vertex; callers check
/// [`SurfaceIndex::is_signed`] and warn.
pub struct SurfaceIndex {
    mesh: Option<Indexed>,
    /// Faces of each vertex (CSR over the indexed faces: `vf_faces[vf_start[v]..vf_start[v + 1]]`).
    vf_start: Vec<u32>,
    vf_faces: Vec<u32>,
    cloud: PointIndex,
    cloud_points: Vec<[f32; 3]>,
    len: usize,
    /// The direction that leads out of the surface, when the caller knows it (unit).
    way_out: Option<[f64; 3]>,
}

impl std::fmt::Debug for SurfaceIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SurfaceIndex")
            .field("signed", &self.is_signed())
            .field("len", &self.len)
            .finish_non_exhaustive()
    }
}

/// Faces of each of `nv` vertices as CSR arrays (start offsets, face ids).
pub(crate) fn vertex_faces(faces: &[[u32; 3]], nv: usize) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; nv + 1];
    for f in faces {
        for &v in f {
            start[v as usize + 1] += 1;
        }
    }
    for i in 0..nv {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut out = vec![0u32; start[nv] as usize];
    for (fi, f) in faces.iter().enumerate() {
        for &v in f {
            out[fill[v as usize] as usize] = fi as u32;
            fill[v as usize] += 1;
        }
    }
    (start, out)
}

/// The unit normal of face `f` (indices into `positions`, mm) when it can be indexed for
/// distance queries: indices in range and distinct, `|ab × ac|` above 1e-12 mm²; else `None`.
pub(crate) fn usable_face_normal(f: &[u32; 3], positions: &[[f32; 3]]) -> Option<[f64; 3]> {
    if f.iter().any(|&i| i as usize >= positions.len())
        || f[0] == f[1]
        || f[1] == f[2]
        || f[0] == f[2]
    {
        return None;
    }
    let t = f.map(|i| positions[i as usize].map(f64::from));
    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let l = norm(n);
    (l > 1e-12).then(|| n.map(|x| x / l))
}

/// The indexed triangles of a [`SurfaceIndex`]: the mesh's vertices (never renumbered), the
/// usable kept faces, their unit normals, each vertex's angle-weighted normal sum (direction
/// only) and the tree.
struct Indexed {
    positions: Vec<[f64; 3]>,
    faces: Vec<[u32; 3]>,
    face_normals: Vec<[f64; 3]>,
    vertex_normals: Vec<[f64; 3]>,
    bvh: crate::bvh::FaceBvh,
}

impl Indexed {
    fn indices(&self) -> &[[u32; 3]] {
        &self.faces
    }
}

impl SurfaceIndex {
    /// Indexes the faces of `mesh` for which `keep(face)` is true (coordinates in the caller's
    /// frame, mm). Degenerate faces (zero area, repeated or out-of-range indices) are skipped.
    /// A mesh without faces is indexed as a point cloud of its vertices (unsigned distances).
    pub fn new(mesh: &TriMesh, keep: impl Fn(usize) -> bool) -> SurfaceIndex {
        let nv = mesh.positions.len();
        let indices: Vec<[u32; 3]> = mesh
            .faces
            .iter()
            .enumerate()
            .filter(|&(fi, f)| keep(fi) && usable_face_normal(f, &mesh.positions).is_some())
            .map(|(_, f)| *f)
            .collect();
        if mesh.faces.is_empty() {
            let cloud_points: Vec<[f32; 3]> = mesh
                .positions
                .iter()
                .copied()
                .filter(|p| p.iter().all(|v| v.is_finite()))
                .collect();
            let cloud = PointIndex::new(&cloud_points);
            let len = cloud.len();
            return SurfaceIndex {
                mesh: None,
                vf_start: Vec::new(),
                vf_faces: Vec::new(),
                cloud,
                cloud_points,
                len,
                way_out: None,
            };
        }
        let len = indices.len();
        let tri = (!indices.is_empty()).then(|| {
            let positions: Vec<[f64; 3]> =
                mesh.positions.iter().map(|p| p.map(f64::from)).collect();
            let mut face_normals = Vec::with_capacity(indices.len());
            let mut vertex_normals = vec![[0.0f64; 3]; nv];
            let mut corners = Vec::with_capacity(indices.len());
            for f in &indices {
                let t = f.map(|i| positions[i as usize]);
                let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
                let l = norm(n);
                let n = n.map(|x| x / l);
                for k in 0..3 {
                    let (u, v) = (sub(t[(k + 1) % 3], t[k]), sub(t[(k + 2) % 3], t[k]));
                    let angle = norm(cross(u, v)).atan2(dot(u, v));
                    let vn = &mut vertex_normals[f[k] as usize];
                    for j in 0..3 {
                        vn[j] += angle * n[j];
                    }
                }
                face_normals.push(n);
                corners.push(t);
            }
            Indexed {
                bvh: crate::bvh::FaceBvh::new(&corners),
                positions,
                faces: indices,
                face_normals,
                vertex_normals,
            }
        });
        let len = if tri.is_some() { len } else { 0 };
        let (vf_start, vf_faces) = match &tri {
            Some(t) => vertex_faces(t.indices(), nv),
            None => (Vec::new(), Vec::new()),
        };
        SurfaceIndex {
            mesh: tri,
            vf_start,
            vf_faces,
            cloud: PointIndex::new(&[]),
            cloud_points: Vec::new(),
            len,
            way_out: None,
        }
    }

    /// The same index with a known way out of the surface: `dir` (model frame, normalised
    /// here; a zero or non-finite `dir` is ignored) leads from inside the scanned object out of
    /// it — e.g. −z out of an antagonist above the crown, −x out of a neighbour on the +x side.
    /// The open-scan rule then also needs the ray from the query along `dir` to leave the
    /// surface within [`crate::tol::WAY_OUT_RAY_MM`] before it counts an inside answer as
    /// inside (metrics-v1 §4.3 "Way out").
    pub fn with_way_out(mut self, dir: [f64; 3]) -> SurfaceIndex {
        let l = norm(dir);
        self.way_out = (l.is_finite() && l > 1e-12).then(|| dir.map(|v| v / l));
        self
    }

    /// The way out given to [`SurfaceIndex::with_way_out`] (unit), if any.
    pub fn way_out(&self) -> Option<[f64; 3]> {
        self.way_out
    }

    /// True when nothing is indexed (no usable face and no point).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Number of indexed triangles (or points, for a point cloud).
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when the index has triangles, so distances carry an inside/outside sign; false for
    /// a point cloud (distances are unsigned, ≥ 0).
    pub fn is_signed(&self) -> bool {
        self.mesh.is_some()
    }

    /// The closest surface point to `p` (mm), with the pseudo-normal inside test; `None` for an
    /// empty index or a non-finite query.
    pub fn closest(&self, p: [f64; 3]) -> Option<Closest> {
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        if let Some(m) = &self.mesh {
            let (face, q, at, d2) = m.bvh.closest_within(p, f64::INFINITY)?;
            return Some(self.answer(m, p, face, q, at, d2));
        }
        let (i, _) = self.cloud.nearest(p.map(|v| v as f32))?;
        let q = self.cloud_points[i].map(f64::from);
        Some(Closest {
            point: q,
            distance: norm(sub(p, q)),
            inside: false,
            feature: None,
        })
    }

    /// The answer for query `p` whose closest point `q` (squared distance `d2`) lies at `at`
    /// on indexed face `face`: inside when `p − q` points against the feature's pseudo-normal
    /// (a query on the surface counts as inside).
    fn answer(&self, m: &Indexed, p: [f64; 3], face: u32, q: [f64; 3], at: At, d2: f64) -> Closest {
        Closest {
            point: q,
            distance: d2.sqrt(),
            inside: dot(sub(p, q), self.pseudo_normal(m, face, at)) <= 0.0,
            feature: Some((face, at)),
        }
    }

    /// The pseudo-normal (direction only) of feature `at` of indexed face `face`: the face's
    /// normal, the sum of the unit normals of an edge's faces, or a vertex's angle-weighted sum.
    fn pseudo_normal(&self, m: &Indexed, face: u32, at: At) -> [f64; 3] {
        let f = m.faces[face as usize];
        match at {
            At::Face => m.face_normals[face as usize],
            At::Vertex(i) => m.vertex_normals[f[i as usize % 3] as usize],
            At::Edge(i) => {
                let (a, b) = match i {
                    0 => (f[0], f[1]),
                    1 => (f[1], f[2]),
                    _ => (f[0], f[2]),
                };
                self.faces_of(a)
                    .iter()
                    .filter(|&&g| m.faces[g as usize].contains(&b))
                    .fold([0.0; 3], |acc, &g| {
                        let n = m.face_normals[g as usize];
                        [acc[0] + n[0], acc[1] + n[1], acc[2] + n[2]]
                    })
            }
        }
    }

    /// Whether the surface folds at the feature closest to `c`'s query: two of its faces (a
    /// vertex's faces, an edge's faces, a face and its edge neighbours) have unit normals more
    /// than 120° apart ([`crate::tol::FOLD_COS`]; a scan's crumpled spot, flipped faces or a
    /// spike, where the pseudo-normal does not tell the side). The open-scan rule counts an
    /// inside answer at a fold as outside (metrics-v1 §4.3); [`SurfaceIndex::signed_distance`]
    /// applies it. Computed on demand (it reads the feature's faces): `false` for a point
    /// cloud and for an outside answer (the rule can only turn inside into outside).
    pub fn folded(&self, c: &Closest) -> bool {
        let (Some(m), Some((face, loc)), true) = (&self.mesh, c.feature, c.inside) else {
            return false;
        };
        m.indices().get(face as usize).is_some_and(|t| match loc {
            At::Vertex(i) => self.folded_at(m, &[(t[i as usize % 3], None)]),
            At::Edge(i) => {
                let (a, b) = match i {
                    0 => (t[0], t[1]),
                    1 => (t[1], t[2]),
                    _ => (t[0], t[2]),
                };
                self.folded_at(m, &[(a, Some(b))])
            }
            At::Face => self.folded_at(
                m,
                &[(t[0], Some(t[1])), (t[1], Some(t[2])), (t[2], Some(t[0]))],
            ),
        })
    }

    /// The corners of the face `c`'s closest point lies on (on a corner or an edge of it too),
    /// as vertex indices of the indexed mesh (vertices are never renumbered; degenerate and
    /// unkept faces are not indexed, so the face's own index would mean nothing to the
    /// caller). `None` for a point cloud.
    pub fn face_corners(&self, c: &Closest) -> Option<[u32; 3]> {
        let (m, (face, _)) = (self.mesh.as_ref()?, c.feature?);
        m.indices().get(face as usize).copied()
    }

    /// Whether the feature closest to `c`'s query lies on the surface's boundary: an edge with
    /// one face, or a vertex of such an edge (a scan's edge, a crop's cut). Behind a boundary
    /// the pseudo-normal does not tell the side — a crown vertex below a neighbour crop cut
    /// 0.5 mm above the margin plane read 1.2–1.4 mm "inside" it — so the open-scan rule counts
    /// an inside answer there as outside (metrics-v1 §4.3). `false` for a point cloud, a face
    /// interior and an outside answer.
    pub fn on_boundary(&self, c: &Closest) -> bool {
        let (Some(m), Some((face, loc)), true) = (&self.mesh, c.feature, c.inside) else {
            return false;
        };
        let Some(t) = m.indices().get(face as usize) else {
            return false;
        };
        match loc {
            At::Vertex(i) => {
                let v = t[i as usize % 3];
                self.faces_of(v).iter().any(|&f| {
                    m.indices().get(f as usize).is_some_and(|u| {
                        u.iter()
                            .filter(|&&w| w != v)
                            .any(|&w| self.edge_faces(m, v, w) == 1)
                    })
                })
            }
            At::Edge(i) => {
                let (a, b) = match i {
                    0 => (t[0], t[1]),
                    1 => (t[1], t[2]),
                    _ => (t[0], t[2]),
                };
                self.edge_faces(m, a, b) == 1
            }
            At::Face => false,
        }
    }

    /// The indexed faces of vertex `v`.
    fn faces_of(&self, v: u32) -> &[u32] {
        let v = v as usize;
        match (self.vf_start.get(v), self.vf_start.get(v + 1)) {
            (Some(&a), Some(&b)) => &self.vf_faces[a as usize..b as usize],
            _ => &[],
        }
    }

    /// How many indexed faces hold the edge `a`–`b`.
    fn edge_faces(&self, m: &Indexed, a: u32, b: u32) -> usize {
        self.faces_of(a)
            .iter()
            .filter(|&&f| m.indices().get(f as usize).is_some_and(|t| t.contains(&b)))
            .count()
    }

    /// The open-scan sign of `c` (the answer for query `p`): negative (inside) only for an
    /// inside answer within [`crate::tol::SIGN_TRUST_MM`] that is neither at a fold nor on the
    /// boundary and, where the way out is known, whose ray along it leaves the surface.
    fn open_scan_signed(&self, p: [f64; 3], c: &Closest) -> f64 {
        if c.inside
            && c.distance <= crate::tol::SIGN_TRUST_MM
            && !self.folded(c)
            && !self.on_boundary(c)
            && self
                .way_out
                .is_none_or(|d| self.ray_leaves(p, d, crate::tol::WAY_OUT_RAY_MM) == Some(true))
        {
            -c.distance
        } else {
            c.distance
        }
    }

    /// Whether the faces of a feature include two whose unit normals are more than
    /// [`crate::tol::FOLD_COS`] apart: the surface folds there. `feature` lists `(v, None)`
    /// for the faces of vertex `v` or `(v, Some(w))` for the faces of edge `v`–`w`; a face is
    /// its three edges (itself and its edge neighbours).
    fn folded_at(&self, m: &Indexed, feature: &[(u32, Option<u32>)]) -> bool {
        let idx = m.indices();
        let verts = &m.positions;
        let mut faces: Vec<u32> = Vec::new();
        for &(v, w) in feature {
            let v = v as usize;
            if let (Some(&a), Some(&b)) = (self.vf_start.get(v), self.vf_start.get(v + 1)) {
                faces.extend(
                    self.vf_faces[a as usize..b as usize]
                        .iter()
                        .copied()
                        .filter(|&f| {
                            w.is_none_or(|w| idx.get(f as usize).is_some_and(|t| t.contains(&w)))
                        }),
                );
            }
        }
        faces.sort_unstable();
        faces.dedup();
        let normals: Vec<[f64; 3]> = faces
            .iter()
            .filter_map(|&f| idx.get(f as usize))
            .filter_map(|t| {
                let c = t.map(|i| verts[i as usize]);
                let n = cross(sub(c[1], c[0]), sub(c[2], c[0]));
                let l = norm(n);
                (l > 1e-12).then(|| n.map(|x| x / l))
            })
            .collect();
        normals.iter().enumerate().any(|(i, a)| {
            normals[i + 1..]
                .iter()
                .any(|b| dot(*a, *b) < crate::tol::FOLD_COS)
        })
    }

    /// [`SurfaceIndex::closest`] of every point of `points`, in parallel over runs of
    /// consecutive points: within a run each query is bounded by its distance to the previous
    /// answer's surface point (a point on the surface, so never nearer than the answer), which
    /// lets the BVH descent discard most of the tree when consecutive points are near each
    /// other, as a mesh's vertices in their stored order are. The same distances as one
    /// [`SurfaceIndex::closest`] per point.
    pub fn closest_many(&self, points: &[[f64; 3]]) -> Vec<Option<Closest>> {
        use rayon::prelude::*;
        const RUN: usize = 64;
        points
            .par_chunks(RUN)
            .flat_map_iter(|run| {
                let mut last: Option<[f64; 3]> = None;
                run.iter()
                    .map(|&p| {
                        let c = last
                            .and_then(|q| {
                                // Slightly past the known surface point, so rounding cannot
                                // make the bounded search miss it.
                                let bound = norm(sub(p, q)) * (1.0 + 1e-9) + 1e-9;
                                self.closest_within(p, bound)
                            })
                            .or_else(|| self.closest(p));
                        last = c.map(|c| c.point);
                        c
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// Like [`SurfaceIndex::closest`], but `None` as well when the surface is farther than
    /// `max_distance` mm from `p` (the BVH descent stops early, so this is cheaper for far
    /// queries).
    pub fn closest_within(&self, p: [f64; 3], max_distance: f64) -> Option<Closest> {
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        if let Some(m) = &self.mesh {
            let (face, q, at, d2) = m.bvh.closest_within(p, max_distance)?;
            return Some(self.answer(m, p, face, q, at, d2));
        }
        self.closest(p).filter(|c| c.distance <= max_distance)
    }

    /// Whether `p` lies inside a **closed** indexed surface by ray parity: the number of faces
    /// crossed by rays from `p` along two fixed, skew directions (to 100 mm), read where both
    /// agree; `None` when they disagree (a ray grazed an edge or a vertex), for a point cloud
    /// or a non-finite `p`. Independent of the faces' orientation and normals, so it settles
    /// an answer of the pseudo-normal test next to a defect (a tiny fold, a flipped face) of
    /// an otherwise closed solid; meaningless for an open scan.
    pub fn inside_by_parity(&self, p: [f64; 3]) -> Option<bool> {
        let m = self.mesh.as_ref()?;
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        const DIRS: [[f64; 3]; 2] = [
            [0.267_261_24, 0.534_522_48, 0.801_783_73],
            [-0.424_264_07, 0.424_264_07, -0.8],
        ];
        let [a, b] = DIRS.map(|d| m.bvh.count_hits(p, d, 100.0) % 2 == 1);
        (a == b).then_some(a)
    }

    /// Whether a ray from `origin` along `dir` (unit) first meets the surface from behind within
    /// `max_distance` mm — it *leaves* the oriented surface there, so `origin` is inside it as
    /// seen along `dir`. `Some(false)`: the first hit is a front face (the ray enters: `origin`
    /// is outside); `None`: no hit, or the index is a point cloud. Used to confirm an inside
    /// answer of the pseudo-normal test, which an open scan can fool far from its surface.
    pub fn ray_leaves(&self, origin: [f64; 3], dir: [f64; 3], max_distance: f64) -> Option<bool> {
        let m = self.mesh.as_ref()?;
        if !(origin.iter().chain(&dir).all(|v| v.is_finite()) && max_distance > 0.0) {
            return None;
        }
        let (_, _, back) = m.bvh.first_hit(origin, dir, max_distance)?;
        Some(back)
    }

    /// The first hit of the ray from `origin` along `dir` (unit) within `max_distance` mm: the
    /// distance along the ray, mm, and the hit face's unit normal turned toward the origin (its outward normal when met from outside). `None` without a
    /// hit, for a non-finite ray, or for a point cloud.
    pub fn cast_ray(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        max_distance: f64,
    ) -> Option<(f64, [f64; 3])> {
        let m = self.mesh.as_ref()?;
        if !(origin.iter().chain(&dir).all(|v| v.is_finite()) && max_distance > 0.0) {
            return None;
        }
        let (face, t, back) = m.bvh.first_hit(origin, dir, max_distance)?;
        let n = m.face_normals[face as usize];
        Some((t, if back { n.map(|x| -x) } else { n }))
    }

    /// Signed distance from `p` to the surface, mm: `+` outside (in front of the surface),
    /// `−` inside within [`crate::tol::SIGN_TRUST_MM`] (scans are open surfaces, so deeper
    /// points count as outside). Unsigned (≥ 0) for a point cloud. `+∞` for an empty index.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        self.closest(p)
            .map_or(f64::INFINITY, |c| self.open_scan_signed(p, &c))
    }

    /// [`SurfaceIndex::signed_distance`] where the surface is at most `max_distance` mm from
    /// `p`, `None` beyond (cheaper for far queries). With `max_distance` ≥
    /// [`crate::tol::SIGN_TRUST_MM`] the value, where given, equals `signed_distance(p)`.
    pub fn signed_distance_within(&self, p: [f64; 3], max_distance: f64) -> Option<f64> {
        let c = self.closest_within(p, max_distance)?;
        Some(self.open_scan_signed(p, &c))
    }

    /// Signed distance without the depth limit of [`SurfaceIndex::signed_distance`], mm: for
    /// closed, outward surfaces (a crown, a die crop's inside region). `+∞` when empty.
    pub fn signed_distance_unbounded(&self, p: [f64; 3]) -> f64 {
        match self.closest(p) {
            None => f64::INFINITY,
            Some(c) if c.inside => -c.distance,
            Some(c) => c.distance,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_point_regions() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let i = closest_point_on_triangle([0.2, 0.2, 5.0], a, b, c);
        assert!(
            (i[0] - 0.2).abs() < 1e-12 && (i[1] - 0.2).abs() < 1e-12 && i[2].abs() < 1e-12,
            "{i:?}"
        );
        assert_eq!(closest_point_on_triangle([-1.0, -1.0, 0.0], a, b, c), a);
        assert_eq!(closest_point_on_triangle([2.0, -0.5, 0.0], a, b, c), b);
        let e = closest_point_on_triangle([1.0, 1.0, 0.0], a, b, c);
        assert!((e[0] - 0.5).abs() < 1e-12 && (e[1] - 0.5).abs() < 1e-12);
    }

    /// The open-scan rule on an open square sheet z = 0 facing +z (x, y in 0–2, 4 faces): under
    /// a face inside, behind the edge x = 2 or the corner (2, 2) outside (metrics-v1 §4.3); the
    /// Python twin is `test_open_scan_rule_ignores_inside_answers_behind_the_boundary`.
    #[test]
    fn an_inside_answer_behind_the_boundary_counts_as_outside() {
        let mesh = TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [2.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [1.0, 2.0, 0.0],
                [2.0, 2.0, 0.0],
            ],
            faces: vec![[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]],
        };
        let s = SurfaceIndex::new(&mesh, |_| true);
        let cases = [
            ([0.5, 1.0, -0.2], -0.2),
            ([2.5, 1.0, -0.2], (0.25f64 + 0.04).sqrt()),
            ([2.3, 2.4, -0.1], (0.09f64 + 0.16 + 0.01).sqrt()),
            ([1.0, 1.0, -0.3], -0.3),
        ];
        for (p, want) in cases {
            let got = s.signed_distance(p);
            assert!((got - want).abs() < 1e-9, "{p:?}: {got} vs {want}");
        }
        let c = s.closest([2.5, 1.0, -0.2]).expect("closest");
        assert!(c.inside && s.on_boundary(&c), "{c:?}");
    }

    /// The way-out rule (metrics-v1 §4.3) on a vertical sheet x = 0 facing −x (y 0–2, z 0–1): a
    /// point 0.2 mm behind its interior is inside without a way out and with the way out −x
    /// (the ray leaves through the sheet), outside with the way out +z (the ray runs up beside
    /// the sheet and meets nothing). The Python twin is
    /// `test_open_scan_rule_needs_the_ray_along_the_way_out_to_leave`.
    #[test]
    fn an_inside_answer_needs_the_ray_along_the_way_out_to_leave() {
        let mesh = TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [0.0, 2.0, 1.0],
                [0.0, 0.0, 1.0],
            ],
            faces: vec![[0, 2, 1], [0, 3, 2]],
        };
        let p = [0.2, 1.0, 0.5];
        let plain = SurfaceIndex::new(&mesh, |_| true);
        assert!((plain.signed_distance(p) + 0.2).abs() < 1e-9);
        let out_x = SurfaceIndex::new(&mesh, |_| true).with_way_out([-2.0, 0.0, 0.0]);
        assert_eq!(out_x.way_out(), Some([-1.0, 0.0, 0.0]));
        assert!((out_x.signed_distance(p) + 0.2).abs() < 1e-9);
        assert!((out_x.signed_distance_within(p, 1.0).unwrap() + 0.2).abs() < 1e-9);
        let out_z = SurfaceIndex::new(&mesh, |_| true).with_way_out([0.0, 0.0, 1.0]);
        assert!((out_z.signed_distance(p) - 0.2).abs() < 1e-9);
        // In front of the sheet the rule changes nothing.
        assert!((out_z.signed_distance([-0.3, 1.0, 0.5]) - 0.3).abs() < 1e-9);
        // A zero direction is no way out.
        assert_eq!(
            SurfaceIndex::new(&mesh, |_| true)
                .with_way_out([0.0; 3])
                .way_out(),
            None
        );
    }

    /// The ray test on a closed, outward box: from inside every axis ray leaves it (back face
    /// first), from outside a ray toward it enters (front face), a ray away from it misses.
    #[test]
    fn rays_leave_a_closed_surface_from_inside_and_enter_it_from_outside() {
        let positions: Vec<[f32; 3]> = (0..8)
            .map(|k| {
                [
                    if k & 1 == 0 { -1.0 } else { 1.0 },
                    if k & 2 == 0 { -1.0 } else { 1.0 },
                    if k & 4 == 0 { -1.0 } else { 1.0 },
                ]
            })
            .collect();
        // Outward faces of the cube on vertices (x, y, z bits).
        let quads = [
            [0, 2, 3, 1], // z = -1
            [4, 5, 7, 6], // z = +1
            [0, 1, 5, 4], // y = -1
            [2, 6, 7, 3], // y = +1
            [0, 4, 6, 2], // x = -1
            [1, 3, 7, 5], // x = +1
        ];
        let faces: Vec<[u32; 3]> = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        let mesh = TriMesh { positions, faces };
        assert!(
            crownsmith_mesh::topology::signed_volume(&mesh) > 0.0,
            "outward cube"
        );
        let idx = SurfaceIndex::new(&mesh, |_| true);
        for d in [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, -1.0],
        ] {
            assert_eq!(
                idx.ray_leaves([0.1, 0.2, 0.3], d, 10.0),
                Some(true),
                "{d:?}"
            );
        }
        assert_eq!(
            idx.ray_leaves([0.0, 0.0, 3.0], [0.0, 0.0, -1.0], 10.0),
            Some(false)
        );
        assert_eq!(idx.ray_leaves([0.0, 0.0, 3.0], [0.0, 0.0, 1.0], 10.0), None);
        assert_eq!(
            idx.ray_leaves([0.0, 0.0, 3.0], [0.0, 0.0, -1.0], 1.0),
            None,
            "too short"
        );
    }

    #[test]
    fn signed_distance_to_a_plane_patch() {
        // A 10 × 10 mm grid in z = 0 with normals +z.
        let n = 20;
        let mut positions = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                positions.push([i as f32 * 0.5 - 5.0, j as f32 * 0.5 - 5.0, 0.0]);
            }
        }
        let mut faces = Vec::new();
        let id = |i: u32, j: u32| i * (n + 1) + j;
        for i in 0..n {
            for j in 0..n {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let mesh = TriMesh { positions, faces };
        let s = SurfaceIndex::new(&mesh, |_| true);
        assert!((s.signed_distance([0.3, 0.1, 0.25]) - 0.25).abs() < 1e-6);
        assert!((s.signed_distance([0.3, 0.1, -0.04]) + 0.04).abs() < 1e-6);
        assert!(s.is_signed());
        // Vertices only: unsigned distance to the nearest vertex.
        let cloud = SurfaceIndex::new(
            &TriMesh {
                positions: mesh.positions.clone(),
                faces: Vec::new(),
            },
            |_| true,
        );
        assert!(!cloud.is_signed() && !cloud.is_empty());
        assert!((cloud.signed_distance([0.0, 0.0, -0.3]) - 0.3).abs() < 1e-6);
        // The bounded query agrees with the unbounded one inside its range and stops outside.
        for q in [[0.3, 0.1, 0.25], [0.3, 0.1, -0.04], [4.0, -2.0, 0.9]] {
            let a = s.closest(q).expect("closest");
            let b = s.closest_within(q, 1.0).expect("within 1 mm");
            assert!((a.distance - b.distance).abs() < 1e-12 && a.inside == b.inside);
        }
        assert!(s.closest_within([0.3, 0.1, 1.5], 1.0).is_none());
        assert!(cloud.closest_within([0.0, 0.0, -0.3], 0.2).is_none());
        assert!(cloud.closest_within([0.0, 0.0, -0.3], 0.4).is_some());
    }

    /// Closed test solids with outward faces and their exact inside tests.
    fn cube() -> TriMesh {
        let positions = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { -1.0 } else { 1.0 },
                    if i & 2 == 0 { -1.0 } else { 1.0 },
                    if i & 4 == 0 { -1.0 } else { 1.0 },
                ]
            })
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = -1
            [4, 5, 7, 6], // z = +1
            [0, 1, 5, 4], // y = -1
            [2, 6, 7, 3], // y = +1
            [0, 4, 6, 2], // x = -1
            [1, 3, 7, 5], // x = +1
        ];
        let mut faces = Vec::new();
        for q in quads {
            faces.push([q[0], q[1], q[2]]);
            faces.push([q[0], q[2], q[3]]);
        }
        TriMesh { positions, faces }
    }

    fn tetra() -> TriMesh {
        TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.5, 0.0, 0.0],
                [0.0, 1.5, 0.0],
                [0.0, 0.0, 1.5],
            ],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    fn brute(mesh: &TriMesh, p: [f64; 3]) -> f64 {
        mesh.faces
            .iter()
            .map(|f| {
                let t = f.map(|i| mesh.positions[i as usize].map(f64::from));
                norm(sub(p, closest_point_on_triangle(p, t[0], t[1], t[2])))
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Deterministic points clustered around vertices, edge midpoints and faces, at distances
    /// of ±0.001–0.8 (a small LCG: no dependency for test data).
    fn probes(anchors: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let mut s: u64 = 0x2545_f491_4f6c_dd1d;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut out = Vec::new();
        for a in anchors {
            for k in 0..60 {
                let r = [0.001, 0.01, 0.1, 0.4, 0.8][k % 5];
                let d = [rnd(), rnd(), rnd()];
                let l = norm(d).max(1e-9);
                out.push(add_scaled(*a, d, r / l));
            }
        }
        out
    }

    fn check(mesh: &TriMesh, anchors: &[[f64; 3]], inside: impl Fn([f64; 3]) -> bool) {
        let s = SurfaceIndex::new(mesh, |_| true);
        for p in probes(anchors) {
            let want = brute(mesh, p);
            if want < 1e-6 {
                continue; // on the surface: the sign is arbitrary
            }
            let c = s.closest(p).expect("indexed");
            assert!(
                (c.distance - want).abs() < 1e-9,
                "{p:?}: {} vs {want}",
                c.distance
            );
            assert_eq!(c.inside, inside(p), "{p:?} at {want}");
            let sd = s.signed_distance_unbounded(p);
            assert!((sd.abs() - want).abs() < 1e-9);
            assert_eq!(sd < 0.0, inside(p));
        }
    }

    #[test]
    fn cube_distances_and_signs_match_brute_force_at_vertices_edges_faces() {
        let m = cube();
        let mut anchors: Vec<[f64; 3]> = m.positions.iter().map(|p| p.map(f64::from)).collect();
        for f in &m.faces {
            let t = f.map(|i| m.positions[i as usize].map(f64::from));
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                anchors.push([
                    (a[0] + b[0]) / 2.0,
                    (a[1] + b[1]) / 2.0,
                    (a[2] + b[2]) / 2.0,
                ]);
            }
            anchors.push([
                (t[0][0] + t[1][0] + t[2][0]) / 3.0,
                (t[0][1] + t[1][1] + t[2][1]) / 3.0,
                (t[0][2] + t[1][2] + t[2][2]) / 3.0,
            ]);
        }
        check(&m, &anchors, |p| p.iter().all(|v| v.abs() < 1.0));
    }

    /// The warm-started batch query gives every point the distance and side of a single
    /// query, for points in a coherent order (a sweep) and in a scattered one.
    #[test]
    fn closest_many_equals_one_query_per_point() {
        let m = cube();
        let s = SurfaceIndex::new(&m, |_| true);
        let mut sweep: Vec<[f64; 3]> = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                sweep.push([-1.6 + 0.08 * i as f64, -1.5 + 0.075 * j as f64, 0.37]);
            }
        }
        let anchors: Vec<[f64; 3]> = m.positions.iter().map(|p| p.map(f64::from)).collect();
        for pts in [sweep, probes(&anchors)] {
            let many = s.closest_many(&pts);
            assert_eq!(many.len(), pts.len());
            for (p, c) in pts.iter().zip(many) {
                let (a, b) = (s.closest(*p).expect("one"), c.expect("many"));
                assert!((a.distance - b.distance).abs() < 1e-12, "{p:?}");
                if a.distance > 1e-9 {
                    assert_eq!(a.inside, b.inside, "{p:?}");
                }
            }
        }
    }

    #[test]
    fn tetrahedron_distances_and_signs_match_brute_force() {
        let m = tetra();
        let mut anchors: Vec<[f64; 3]> = m.positions.iter().map(|p| p.map(f64::from)).collect();
        for i in 0..4 {
            for j in i + 1..4 {
                let (a, b) = (m.positions[i], m.positions[j]);
                anchors.push([
                    f64::from(a[0] + b[0]) / 2.0,
                    f64::from(a[1] + b[1]) / 2.0,
                    f64::from(a[2] + b[2]) / 2.0,
                ]);
            }
        }
        check(&m, &anchors, |p| {
            p[0] > 0.0 && p[1] > 0.0 && p[2] > 0.0 && p[0] + p[1] + p[2] < 1.5
        });
    }
}

/// Parity with parry's BVH and pseudo-normals, the index this one replaced: same distances and
/// sides on a dented, wavy closed surface and an open sheet, bounded and unbounded.
#[cfg(test)]
mod parity {
    use super::*;
    use parry3d_f64::math::Vector;
    use parry3d_f64::query::PointQueryWithLocation;

    fn parry_of(mesh: &TriMesh) -> parry3d_f64::shape::TriMesh {
        parry3d_f64::shape::TriMesh::with_flags(
            mesh.positions
                .iter()
                .map(|p| Vector::new(p[0].into(), p[1].into(), p[2].into()))
                .collect(),
            mesh.faces.clone(),
            parry3d_f64::shape::TriMeshFlags::ORIENTED,
        )
        .expect("parry mesh")
    }

    fn check(mesh: &TriMesh, probes: impl Iterator<Item = [f64; 3]>) -> usize {
        let ours = SurfaceIndex::new(mesh, |_| true);
        let theirs = parry_of(mesh);
        let mut n = 0;
        for p in probes {
            let c = ours.closest(p).expect("closest");
            let (proj, _) =
                theirs.project_local_point_and_get_location(Vector::new(p[0], p[1], p[2]), false);
            let q = [proj.point.x, proj.point.y, proj.point.z];
            let d = norm(sub(p, q));
            assert!(
                (c.distance - d).abs() < 1e-9,
                "{p:?}: {} vs {d}",
                c.distance
            );
            if d > 1e-6 {
                assert_eq!(c.inside, proj.is_inside, "{p:?} at {d}");
            }
            for r in [0.1, 0.5] {
                let w = ours.closest_within(p, r);
                assert_eq!(w.is_some(), d <= r, "{p:?} within {r}: {d}");
            }
            n += 1;
        }
        n
    }

    fn scatter(i: usize, half: f64) -> [f64; 3] {
        let h = |k: usize| ((i * 2_654_435_761 + k * 40_503) % 10_007) as f64 / 10_007.0;
        [0, 1, 2].map(|k| half * (2.0 * h(k + 1) - 1.0))
    }

    #[test]
    fn same_answers_as_parry_on_a_closed_and_an_open_surface() {
        let closed = crate::test_shapes::octahedron_sphere(4, |u| {
            3.0 * (1.0 - 0.4 * (u[2] - 0.7).max(0.0) / 0.3) + 0.3 * (5.0 * u[0]).sin()
        });
        assert_eq!(check(&closed, (0..4000).map(|i| scatter(i, 4.5))), 4000);
        // Ray parity agrees with the pseudo-normal side of a clean closed surface.
        let index = SurfaceIndex::new(&closed, |_| true);
        let mut agreed = 0;
        for i in 0..2000 {
            let p = scatter(i, 4.5);
            let c = index.closest(p).expect("closest");
            if c.distance > 1e-6
                && let Some(inside) = index.inside_by_parity(p)
            {
                assert_eq!(inside, c.inside, "{p:?}");
                agreed += 1;
            }
        }
        assert!(agreed > 1900, "{agreed}");
        // Its top half only: an open scan-like surface.
        let open = TriMesh {
            positions: closed.positions.clone(),
            faces: closed
                .faces
                .iter()
                .copied()
                .filter(|f| f.iter().all(|&v| closed.positions[v as usize][2] >= -0.2))
                .collect(),
        };
        assert_eq!(check(&open, (0..4000).map(|i| scatter(i, 4.5))), 4000);
    }
}
