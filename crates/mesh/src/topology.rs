//! Topology checks: edge manifoldness, orientation consistency, boundary loops, connected
//! components, watertightness, signed volume, and largest-component extraction.

use std::collections::HashMap;

use crate::TriMesh;
use crate::types::v3;

/// Undirected edge key (smaller index first).
fn key(a: u32, b: u32) -> (u32, u32) {
    if a < b { (a, b) } else { (b, a) }
}

/// Per undirected edge: how many faces use it, and the net direction count
/// (+1 for each use a→b with a<b, −1 for b→a). A consistently oriented interior edge has 2 uses
/// and net 0.
fn edge_table(mesh: &TriMesh) -> HashMap<(u32, u32), (u32, i32)> {
    let mut map: HashMap<(u32, u32), (u32, i32)> = HashMap::with_capacity(mesh.faces.len() * 2);
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            let e = map.entry(key(a, b)).or_insert((0, 0));
            e.0 += 1;
            e.1 += if a < b { 1 } else { -1 };
        }
    }
    map
}

/// A summary of a mesh's validity, the fields QA reports.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshReport {
    /// Vertex count.
    pub vertices: usize,
    /// Triangle count.
    pub faces: usize,
    /// Edges used by exactly one face.
    pub boundary_edges: usize,
    /// Edges used by more than two faces.
    pub non_manifold_edges: usize,
    /// Two-face edges traversed in the same direction by both faces (orientation flips).
    pub inconsistent_edges: usize,
    /// Triangles with a repeated vertex index.
    pub degenerate_faces: usize,
    /// Connected components (vertex-connected through faces).
    pub components: usize,
    /// Closed and edge-manifold: every edge is shared by exactly two faces.
    pub watertight: bool,
    /// Watertight and consistently oriented.
    pub closed_oriented: bool,
    /// Signed volume, mm³ (positive for outward winding when closed).
    pub signed_volume: f64,
    /// Surface area, mm².
    pub area: f64,
}

impl MeshReport {
    /// Compute the report (O(F log F): the edge uses sorted).
    pub fn of(mesh: &TriMesh) -> MeshReport {
        // Every edge use as (edge, direction), sorted: the runs are the edges, as in
        // `edge_table` but without hashing (this runs on every crown, twice).
        let mut uses: Vec<(u64, i32)> = mesh
            .faces
            .iter()
            .flat_map(|f| {
                (0..3).map(move |k| {
                    let (a, b) = (f[k], f[(k + 1) % 3]);
                    let (lo, hi) = key(a, b);
                    (
                        (u64::from(lo) << 32) | u64::from(hi),
                        if a < b { 1 } else { -1 },
                    )
                })
            })
            .collect();
        uses.sort_unstable();
        let mut boundary = 0;
        let mut nonman = 0;
        let mut inconsistent = 0;
        for run in uses.chunk_by(|x, y| x.0 == y.0) {
            let net: i32 = run.iter().map(|u| u.1).sum();
            match run.len() {
                1 => boundary += 1,
                2 if net != 0 => inconsistent += 1,
                2 => {}
                _ => nonman += 1,
            }
        }
        let degenerate = mesh
            .faces
            .iter()
            .filter(|f| f[0] == f[1] || f[1] == f[2] || f[0] == f[2])
            .count();
        let watertight = !mesh.faces.is_empty() && boundary == 0 && nonman == 0;
        MeshReport {
            vertices: mesh.positions.len(),
            faces: mesh.faces.len(),
            boundary_edges: boundary,
            non_manifold_edges: nonman,
            inconsistent_edges: inconsistent,
            degenerate_faces: degenerate,
            components: component_count(mesh),
            watertight,
            closed_oriented: watertight && inconsistent == 0,
            signed_volume: signed_volume(mesh),
            area: crate::sample::face_areas(mesh).iter().sum(),
        }
    }
}

/// Signed volume enclosed by the mesh (divergence theorem), mm³. Positive when closed and
/// wound counter-clockwise seen from outside. Computed relative to the bounding-box centre to
/// limit cancellation.
pub fn signed_volume(mesh: &TriMesh) -> f64 {
    let Some(b) = mesh.aabb() else { return 0.0 };
    let o = b.center();
    let mut vol = 0.0;
    for f in 0..mesh.faces.len() {
        let [a, bb, c] = mesh.triangle(f);
        let (a, bb, c) = (v3::sub(a, o), v3::sub(bb, o), v3::sub(c, o));
        vol += v3::dot(a, v3::cross(bb, c));
    }
    vol / 6.0
}

/// Union-find over vertices joined by faces.
struct Dsu(Vec<u32>);

impl Dsu {
    fn new(n: usize) -> Self {
        Dsu((0..n as u32).collect())
    }
    fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            let p = self.0[x as usize];
            self.0[x as usize] = self.0[p as usize];
            x = p;
        }
        x
    }
    fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.0[ra.max(rb) as usize] = ra.min(rb);
        }
    }
}

/// Component label (0..k, in order of first face) for every face.
pub fn face_components(mesh: &TriMesh) -> (Vec<u32>, usize) {
    let mut dsu = Dsu::new(mesh.positions.len());
    for f in &mesh.faces {
        dsu.union(f[0], f[1]);
        dsu.union(f[1], f[2]);
    }
    let mut label: HashMap<u32, u32> = HashMap::new();
    let mut out = Vec::with_capacity(mesh.faces.len());
    for f in &mesh.faces {
        let r = dsu.find(f[0]);
        let next = label.len() as u32;
        out.push(*label.entry(r).or_insert(next));
    }
    let n = label.len();
    (out, n)
}

fn component_count(mesh: &TriMesh) -> usize {
    face_components(mesh).1
}

/// The sub-mesh made of the faces whose `keep` flag is set, with unused vertices removed.
pub fn submesh(mesh: &TriMesh, keep: &[bool]) -> TriMesh {
    let mut out = TriMesh {
        positions: mesh.positions.clone(),
        faces: mesh
            .faces
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(f, _)| *f)
            .collect(),
    };
    out.remove_unreferenced_vertices();
    out
}

/// The connected component with the most faces (ties: the first), unused vertices removed.
pub fn largest_component(mesh: &TriMesh) -> TriMesh {
    let (labels, n) = face_components(mesh);
    if n <= 1 {
        let mut m = mesh.clone();
        m.remove_unreferenced_vertices();
        return m;
    }
    let mut counts = vec![0usize; n];
    for &l in &labels {
        counts[l as usize] += 1;
    }
    let best = (0..n)
        .max_by_key(|&i| (counts[i], std::cmp::Reverse(i)))
        .unwrap_or(0) as u32;
    let keep: Vec<bool> = labels.iter().map(|&l| l == best).collect();
    submesh(mesh, &keep)
}

/// Boundary loops as ordered vertex lists, each following the winding of its faces (a boundary
/// edge a→b of a face is followed by the boundary edge leaving b). Loops are returned longest
/// first. Boundary vertices with more than one outgoing boundary edge (non-manifold vertices)
/// are resolved by taking the first edge found; such loops may then split.
pub fn boundary_loops(mesh: &TriMesh) -> Vec<Vec<u32>> {
    let table = edge_table(mesh);
    let mut next: HashMap<u32, Vec<u32>> = HashMap::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if table.get(&key(a, b)).is_some_and(|e| e.0 == 1) {
                next.entry(a).or_default().push(b);
            }
        }
    }
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    let mut loops = Vec::new();
    for s in starts {
        while next.get(&s).is_some_and(|v| !v.is_empty()) {
            let mut lp = vec![s];
            let mut cur = s;
            while let Some(n) = next.get_mut(&cur).and_then(|v| v.pop()) {
                if n == s || lp.len() > mesh.positions.len() {
                    break;
                }
                lp.push(n);
                cur = n;
            }
            loops.push(lp);
        }
    }
    loops.sort_by_key(|l| std::cmp::Reverse(l.len()));
    loops
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube() -> TriMesh {
        let p = (0..8)
            .map(|i| [(i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32])
            .collect();
        // outward CCW faces of the unit cube
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let mut faces = Vec::new();
        for q in quads {
            faces.push([q[0], q[1], q[2]]);
            faces.push([q[0], q[2], q[3]]);
        }
        TriMesh {
            positions: p,
            faces,
        }
    }

    #[test]
    fn closed_cube() {
        let r = MeshReport::of(&cube());
        assert!(r.watertight && r.closed_oriented);
        assert_eq!(r.components, 1);
        assert!((r.signed_volume - 1.0).abs() < 1e-9);
        assert!((r.area - 6.0).abs() < 1e-9);
    }

    #[test]
    fn open_cube_has_one_ordered_loop() {
        let mut m = cube();
        m.faces.truncate(10); // remove the +x face
        let r = MeshReport::of(&m);
        assert!(!r.watertight);
        assert_eq!(r.boundary_edges, 4);
        let loops = boundary_loops(&m);
        assert_eq!(loops.len(), 1);
        let mut l = loops[0].clone();
        l.sort_unstable();
        assert_eq!(l, vec![1, 3, 5, 7]);
        // consecutive loop vertices are joined by a boundary edge
        let lp = &loops[0];
        for k in 0..lp.len() {
            let (a, b) = (lp[k], lp[(k + 1) % lp.len()]);
            assert!(
                m.faces
                    .iter()
                    .any(|f| (0..3).any(|j| f[j] == a && f[(j + 1) % 3] == b))
            );
        }
    }

    #[test]
    fn flipped_face_is_inconsistent_and_components_counted() {
        let mut m = cube();
        m.faces[0].swap(1, 2);
        assert_eq!(MeshReport::of(&m).inconsistent_edges, 3);
        let mut two = cube();
        let off = two.positions.len() as u32;
        two.positions
            .extend(cube().positions.iter().map(|p| [p[0] + 3.0, p[1], p[2]]));
        two.faces
            .extend(cube().faces.iter().take(6).map(|f| f.map(|i| i + off)));
        assert_eq!(MeshReport::of(&two).components, 2);
        let big = largest_component(&two);
        assert_eq!(big.faces.len(), 12);
        assert_eq!(big.positions.len(), 8);
    }

    #[test]
    fn a_fin_on_an_edge_is_one_non_manifold_edge_and_two_boundary_edges() {
        let mut m = cube();
        let f = m.faces[0];
        m.positions.push([0.5, 0.5, 3.0]);
        let fin = (m.positions.len() - 1) as u32;
        m.faces.push([f[0], f[1], fin]);
        let r = MeshReport::of(&m);
        assert_eq!(
            (r.non_manifold_edges, r.boundary_edges, r.watertight),
            (1, 2, false)
        );
    }
}
