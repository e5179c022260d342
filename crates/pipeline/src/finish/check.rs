//! Validity of a crown solid: the checks a mill or printer needs, and the same after an STL
//! round trip (binary STL written, read back with vertex welding).
//!
//! Self-intersection search is a uniform grid over triangle bounding boxes (a sorted flat
//! list of cell entries) with an exact f64 segment–triangle crossing test for every nearby pair that does not share an edge
//! (coplanar overlaps are not counted). Hand-written: the mesh crates here have no such test
//! and it is short.

use std::collections::HashSet;

use crownsmith_mesh::topology::MeshReport;
use crownsmith_mesh::{MeshFormat, ReadLimits, TriMesh};
use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use crate::linalg::{V3, cross, dot, sub};

/// Smallest triangle area a solid may have, mm² (1 µm²).
pub const MIN_TRIANGLE_AREA_MM2: f64 = 1e-6;

/// Everything that makes a mesh a valid closed solid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolidReport {
    /// Every edge has exactly two faces.
    pub watertight: bool,
    /// The two faces of each edge traverse it in opposite directions.
    pub oriented: bool,
    /// Edges with more than two faces.
    pub non_manifold_edges: usize,
    /// Vertices whose faces do not form one fan (pinched or bow-tie vertices).
    pub non_manifold_vertices: usize,
    /// Face-connected components.
    pub components: usize,
    /// Signed volume, mm³ (> 0 = outward).
    pub volume_mm3: f64,
    /// Triangles with area under [`MIN_TRIANGLE_AREA_MM2`] or a repeated index.
    pub degenerate_faces: usize,
    /// Pairs of distinct vertices at the same position (they would merge in an STL).
    pub duplicate_vertices: usize,
    /// Pairs of triangles not sharing an edge that cross each other.
    pub self_intersections: usize,
}

impl SolidReport {
    /// True for a closed, outward, edge- and vertex-manifold, one-component solid without
    /// degenerate triangles, coincident vertices or self-intersections.
    pub fn is_valid(&self) -> bool {
        self.watertight
            && self.oriented
            && self.non_manifold_edges == 0
            && self.non_manifold_vertices == 0
            && self.components == 1
            && self.volume_mm3 > 0.0
            && self.degenerate_faces == 0
            && self.duplicate_vertices == 0
            && self.self_intersections == 0
    }

    /// The first failed check in words, `None` when valid.
    pub fn problem(&self) -> Option<String> {
        if !self.watertight {
            return Some(format!(
                "not closed ({} non-manifold edges or open edges)",
                self.non_manifold_edges
            ));
        }
        if !self.oriented {
            return Some("faces are not consistently oriented".into());
        }
        if self.non_manifold_vertices > 0 {
            return Some(format!(
                "{} non-manifold vertices",
                self.non_manifold_vertices
            ));
        }
        if self.components != 1 {
            return Some(format!("{} components (expected 1)", self.components));
        }
        if self.volume_mm3 <= 0.0 {
            return Some(format!("volume {:.3} mm³ (inward)", self.volume_mm3));
        }
        if self.degenerate_faces > 0 {
            return Some(format!(
                "{} degenerate triangles (< 1 µm²)",
                self.degenerate_faces
            ));
        }
        if self.duplicate_vertices > 0 {
            return Some(format!(
                "{} coincident vertex pairs",
                self.duplicate_vertices
            ));
        }
        if self.self_intersections > 0 {
            return Some(format!(
                "{} self-intersecting triangle pairs",
                self.self_intersections
            ));
        }
        None
    }
}

/// Area of a triangle, mm².
pub fn triangle_area(t: [V3; 3]) -> f64 {
    crate::finish::cut::tri_area(t)
}

/// Checks `mesh` (mm).
pub fn solid_report(mesh: &TriMesh) -> SolidReport {
    solid_report_and_pairs(mesh).0
}

/// [`solid_report`] and the crossing face pairs it counted (see [`intersecting_pairs`]).
pub fn solid_report_and_pairs(mesh: &TriMesh) -> (SolidReport, Vec<(u32, u32)>) {
    solid_report_and_pairs_among(mesh, None)
}

/// [`solid_report_and_pairs`] where only pairs with a face marked in `subset` can cross (the
/// caller knows the unmarked faces are free of crossings among themselves, e.g. an intaglio
/// its untangling left clean); `None` = search every pair.
pub fn solid_report_and_pairs_among(
    mesh: &TriMesh,
    subset: Option<&[bool]>,
) -> (SolidReport, Vec<(u32, u32)>) {
    // The topology counts (one core) beside the crossing search (which splits its pair tests
    // over the cores).
    let ((r, degenerate, duplicate_vertices, non_manifold_vertices), pairs) = rayon::join(
        || {
            let r = MeshReport::of(mesh);
            let degenerate = mesh
                .faces
                .iter()
                .enumerate()
                .filter(|(fi, f)| {
                    f[0] == f[1]
                        || f[1] == f[2]
                        || f[0] == f[2]
                        || crate::finish::cut::tri_area(mesh.triangle(*fi)) < MIN_TRIANGLE_AREA_MM2
                })
                .count();
            let mut seen: HashSet<[u32; 3]> = HashSet::new();
            let duplicate_vertices = mesh
                .positions
                .iter()
                .filter(|p| !seen.insert(p.map(|v| if v == 0.0 { 0 } else { v.to_bits() })))
                .count();
            (
                r,
                degenerate,
                duplicate_vertices,
                non_manifold_vertices(mesh),
            )
        },
        || intersecting_pairs_among(mesh, subset),
    );
    (
        SolidReport {
            watertight: r.watertight,
            oriented: r.closed_oriented,
            non_manifold_edges: r.non_manifold_edges,
            non_manifold_vertices,
            components: r.components,
            volume_mm3: r.signed_volume,
            degenerate_faces: degenerate,
            duplicate_vertices,
            self_intersections: pairs.len(),
        },
        pairs,
    )
}

/// [`solid_report`] of `mesh` written as binary STL and read back with vertex welding.
pub fn stl_round_trip_report(mesh: &TriMesh) -> Result<SolidReport, String> {
    let bytes = crownsmith_mesh::io::write_bytes(mesh, None, MeshFormat::StlBinary);
    let back = crownsmith_mesh::io::read_bytes(
        &bytes,
        Some(MeshFormat::StlBinary),
        "crown.stl",
        &ReadLimits::default(),
    )
    .map_err(|e| e.to_string())?
    .into_mesh();
    Ok(solid_report(&back))
}

/// Vertices whose incident faces are not one edge-connected fan (counting each vertex once).
pub fn non_manifold_vertices(mesh: &TriMesh) -> usize {
    // For vertex v, each face (v, a, b) contributes the link edge a → b; the link of a
    // manifold vertex is one path or one cycle. Link edges in one flat buffer per vertex
    // (counting sort), components by a small union-find per vertex.
    let nv = mesh.positions.len();
    let mut start = vec![0usize; nv + 1];
    for f in &mesh.faces {
        for &v in f {
            start[v as usize + 1] += 1;
        }
    }
    for i in 0..nv {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut link = vec![(0u32, 0u32); start[nv]];
    for f in &mesh.faces {
        for k in 0..3 {
            let v = f[k] as usize;
            link[fill[v]] = (f[(k + 1) % 3], f[(k + 2) % 3]);
            fill[v] += 1;
        }
    }
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut bad = 0;
    let mut ids: Vec<u32> = Vec::new();
    let mut parent: Vec<usize> = Vec::new();
    for v in 0..nv {
        let edges = &link[start[v]..start[v + 1]];
        if edges.is_empty() {
            continue;
        }
        ids.clear();
        parent.clear();
        let id = |w: u32, ids: &mut Vec<u32>, parent: &mut Vec<usize>| {
            ids.iter().position(|&x| x == w).unwrap_or_else(|| {
                ids.push(w);
                parent.push(parent.len());
                ids.len() - 1
            })
        };
        for &(a, b) in edges {
            let (ia, ib) = (id(a, &mut ids, &mut parent), id(b, &mut ids, &mut parent));
            let (ra, rb) = (find(&mut parent, ia), find(&mut parent, ib));
            parent[ra] = rb;
        }
        let r0 = find(&mut parent, 0);
        if (1..parent.len()).any(|x| find(&mut parent, x) != r0) {
            bad += 1;
        }
    }
    bad
}

fn seg_crosses_triangle(p: V3, q: V3, t: [V3; 3]) -> bool {
    // Möller–Trumbore with the segment parameter strictly inside (0, 1).
    const EPS: f64 = 1e-12;
    let d = sub(q, p);
    let e1 = sub(t[1], t[0]);
    let e2 = sub(t[2], t[0]);
    let h = cross(d, e2);
    let a = dot(e1, h);
    if a.abs() < EPS {
        return false;
    }
    let f = 1.0 / a;
    let s = sub(p, t[0]);
    let u = f * dot(s, h);
    if !(1e-9..=1.0 - 1e-9).contains(&u) {
        return false;
    }
    let qv = cross(s, e1);
    let v = f * dot(d, qv);
    if v < 1e-9 || u + v > 1.0 - 1e-9 {
        return false;
    }
    let w = f * dot(e2, qv);
    w > 1e-9 && w < 1.0 - 1e-9
}

/// Pairs of triangles that do not share an edge and cross (an edge of one passes through the
/// interior of the other).
pub fn self_intersections(mesh: &TriMesh) -> usize {
    intersecting_pairs(mesh).len()
}

/// The face pairs counted by [`self_intersections`], `(lower, higher)` face index, sorted.
pub fn intersecting_pairs(mesh: &TriMesh) -> Vec<(u32, u32)> {
    intersecting_pairs_among(mesh, None)
}

/// [`intersecting_pairs`] restricted to pairs with at least one face marked in `subset`
/// (indexed by face; `None` = every pair). For a re-check after some vertices moved: pairs
/// between unmoved faces cannot have changed.
pub fn intersecting_pairs_among(mesh: &TriMesh, subset: Option<&[bool]>) -> Vec<(u32, u32)> {
    let _g = tracing::debug_span!("crossings", faces = mesh.faces.len()).entered();
    let marked = |i: u32| subset.is_none_or(|s| s.get(i as usize).copied().unwrap_or(false));
    let n = mesh.faces.len();
    if n < 2 {
        return Vec::new();
    }
    let tris: Vec<[V3; 3]> = (0..n).map(|f| mesh.triangle(f)).collect();
    let boxes: Vec<(V3, V3)> = tris
        .iter()
        .map(|t| {
            let mut lo = t[0];
            let mut hi = t[0];
            for p in &t[1..] {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            (lo, hi)
        })
        .collect();
    let mean_extent = boxes
        .iter()
        .map(|(lo, hi)| (hi[0] - lo[0]).max(hi[1] - lo[1]).max(hi[2] - lo[2]))
        .sum::<f64>()
        / n as f64;
    let cell = (2.0 * mean_extent).max(1e-6);
    // Cells counted from the lower corner of all boxes, packed 21 bits per axis into one u64
    // (sorting and comparing one word; a mesh spanning over 2²¹ cells per axis — far beyond
    // any crown — would alias cells, which only adds candidate pairs, never loses one).
    let origin = boxes.iter().fold([f64::INFINITY; 3], |m, b| {
        [m[0].min(b.0[0]), m[1].min(b.0[1]), m[2].min(b.0[2])]
    });
    let coord = |p: V3| [0, 1, 2].map(|k| ((p[k] - origin[k]) / cell).floor().max(0.0) as u64);
    let pack =
        |c: [u64; 3]| ((c[0] & 0x1f_ffff) << 42) | ((c[1] & 0x1f_ffff) << 21) | (c[2] & 0x1f_ffff);
    let key = |p: V3| pack(coord(p));
    // (cell, triangle) for every cell a box touches, sorted by cell: one flat buffer instead
    // of a hash map of vectors (the search runs on every crown, twice with the intaglio).
    let mut entries: Vec<(u64, u32)> = Vec::with_capacity(2 * n);
    let cells_of = |i: usize, out: &mut Vec<(u64, u32)>| {
        let (a, b) = (coord(boxes[i].0), coord(boxes[i].1));
        for x in a[0]..=b[0] {
            for y in a[1]..=b[1] {
                for z in a[2]..=b[2] {
                    out.push((pack([x, y, z]), i as u32));
                }
            }
        }
    };
    // Triangle `b`'s vertices other than those it shares with `a` strictly on one side of
    // `a`'s plane: no edge of either can cross the other's interior (the two meet `a`'s plane
    // at most in shared vertices).
    let apart = |a: &[V3; 3], fa: [u32; 3], b: &[V3; 3], fb: [u32; 3]| {
        let nrm = cross(sub(a[1], a[0]), sub(a[2], a[0]));
        let (mut pos, mut neg) = (false, false);
        for k in 0..3 {
            if fa.contains(&fb[k]) {
                continue;
            }
            let d = dot(nrm, sub(b[k], a[0]));
            pos |= d >= 0.0;
            neg |= d <= 0.0;
        }
        pos != neg
    };
    // With most faces marked, listing every face's cells is cheaper than a hash set of the
    // marked faces' cells (the pair test still skips unmarked pairs).
    let few = subset.is_some_and(|s| 4 * s.iter().filter(|&&m| m).count() < n);
    match subset {
        Some(_) if few => {
            // Only cells a marked face touches can hold a pair with a marked face: the marked
            // faces' cells first, then the other faces' entries in those cells only.
            (0..n)
                .filter(|&i| marked(i as u32))
                .for_each(|i| cells_of(i, &mut entries));
            let hot: HashSet<u64> = entries.iter().map(|e| e.0).collect();
            let mut rest = Vec::new();
            for i in (0..n).filter(|&i| !marked(i as u32)) {
                rest.clear();
                cells_of(i, &mut rest);
                entries.extend(rest.iter().filter(|e| hot.contains(&e.0)));
            }
        }
        _ => (0..n).for_each(|i| cells_of(i, &mut entries)),
    }
    entries.par_sort_unstable();
    // Runs of one cell, tested in parallel in chunks of runs (most runs yield nothing).
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    while start < entries.len() {
        let mut end = start + 1;
        while end < entries.len() && entries[end].0 == entries[start].0 {
            end += 1;
        }
        if end - start > 1 {
            runs.push((start, end));
        }
        start = end;
    }
    let test_run = |&(s, e): &(usize, usize), pairs: &mut Vec<(u32, u32)>| {
        let list = &entries[s..e];
        let c = list[0].0;
        for (ii, &(_, i)) in list.iter().enumerate() {
            for &(_, j) in &list[ii + 1..] {
                if !(marked(i) || marked(j)) {
                    continue;
                }
                let (bi, bj) = (boxes[i as usize], boxes[j as usize]);
                if (0..3).any(|k| bi.1[k] < bj.0[k] || bj.1[k] < bi.0[k]) {
                    continue;
                }
                // Count the pair in one cell only: the cell of the overlap's lower corner.
                let lo = [0, 1, 2].map(|k| bi.0[k].max(bj.0[k]));
                if key(lo) != c {
                    continue;
                }
                let (fi, fj) = (mesh.faces[i as usize], mesh.faces[j as usize]);
                let shared = fi.iter().filter(|v| fj.contains(v)).count();
                if shared >= 2 {
                    continue;
                }
                let (ti, tj) = (tris[i as usize], tris[j as usize]);
                if apart(&ti, fi, &tj, fj) || apart(&tj, fj, &ti, fi) {
                    continue;
                }
                // With one shared vertex only the edges away from it can cross the other
                // triangle (an edge from the shared vertex meets it there, or lies in its plane).
                let away = |f: [u32; 3], k: usize, other: [u32; 3]| {
                    shared == 0 || !(other.contains(&f[k]) || other.contains(&f[(k + 1) % 3]))
                };
                let crosses = (0..3)
                    .any(|k| away(fi, k, fj) && seg_crosses_triangle(ti[k], ti[(k + 1) % 3], tj))
                    || (0..3).any(|k| {
                        away(fj, k, fi) && seg_crosses_triangle(tj[k], tj[(k + 1) % 3], ti)
                    });
                if crosses {
                    pairs.push((i.min(j), i.max(j)));
                }
            }
        }
    };
    let mut pairs: Vec<(u32, u32)> = runs
        .par_chunks(512)
        .flat_map_iter(|chunk| {
            let mut out = Vec::new();
            for r in chunk {
                test_run(r, &mut out);
            }
            out
        })
        .collect();
    pairs.sort_unstable();
    pairs
}
