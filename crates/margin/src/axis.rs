//! Insertion axis: which way is occlusal, and the base of the die removed.
//!
//! Cues, strongest first:
//! 1. an open base: the longest boundary loop; its Newell normal is the axis, pointing to the side
//!    where the die's vertices lie;
//! 2. a closed base made of few large triangles (a fan, or the walls of an extruded stump): faces
//!    larger than `tol::BIG_FACE_RATIO` × the median are dropped, which opens the base, then cue 1;
//! 3. a closed base cut flat (a sectioned lab die, finely meshed): the largest planar region the
//!    whole die lies behind is dropped, then cue 1;
//! 4. otherwise the direction the area-weighted normals avoid most (smallest eigenvector of
//!    `Σ area · n nᵀ`: the axial walls dominate a die), its sign from the third moment of the
//!    normals (a flat base against a domed top). Confidence is lowered.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::topology::{boundary_loops, largest_component, submesh};

use crate::geom::{V3, add, cross, dot, norm, normalized, scale, sub, sym_eigen, to_f64};
use crate::tol::{BIG_FACE_RATIO, FLAT_BASE_MAX_DEG, FLAT_BASE_MIN_SHARE, FLAT_BASE_TOL_MM};

/// Which cue gave the axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AxisCue {
    /// The die had an open base.
    OpenBase,
    /// The base was closed by large triangles, which were removed.
    RemovedBase,
    /// No base found; the axis comes from the normal distribution.
    Normals,
}

/// The die ready for detection: base closure removed where found, the axis (unit, occlusal) and a
/// point on it (mm, die frame).
pub(crate) struct Axis {
    pub mesh: TriMesh,
    pub axis: V3,
    pub centre: V3,
    pub cue: AxisCue,
}

fn face_area(p: &[[f32; 3]], f: [u32; 3]) -> f64 {
    let a = to_f64(p[f[0] as usize]);
    let b = to_f64(p[f[1] as usize]);
    let c = to_f64(p[f[2] as usize]);
    0.5 * norm(cross(sub(b, a), sub(c, a)))
}

fn area_centroid(mesh: &TriMesh) -> V3 {
    let mut acc = [0.0; 3];
    let mut total = 0.0;
    for &f in &mesh.faces {
        let a = face_area(&mesh.positions, f);
        let c = scale(
            add(
                add(
                    to_f64(mesh.positions[f[0] as usize]),
                    to_f64(mesh.positions[f[1] as usize]),
                ),
                to_f64(mesh.positions[f[2] as usize]),
            ),
            1.0 / 3.0,
        );
        acc = add(acc, scale(c, a));
        total += a;
    }
    if total > 0.0 {
        scale(acc, 1.0 / total)
    } else {
        [0.0; 3]
    }
}

/// Axis from the longest (by length) boundary loop, if any.
fn from_boundary(mesh: &TriMesh) -> Option<V3> {
    let loops = boundary_loops(mesh);
    let len = |l: &Vec<u32>| -> f64 {
        (0..l.len())
            .map(|k| {
                norm(sub(
                    to_f64(mesh.positions[l[k] as usize]),
                    to_f64(mesh.positions[l[(k + 1) % l.len()] as usize]),
                ))
            })
            .sum()
    };
    let lp = loops
        .iter()
        .filter(|l| l.len() >= 8)
        .max_by(|a, b| len(a).total_cmp(&len(b)))?;
    // Newell's normal of the loop polygon
    let mut nrm = [0.0; 3];
    let mut c = [0.0; 3];
    for k in 0..lp.len() {
        let p = to_f64(mesh.positions[lp[k] as usize]);
        let q = to_f64(mesh.positions[lp[(k + 1) % lp.len()] as usize]);
        nrm = add(nrm, cross(p, q));
        c = add(c, p);
    }
    c = scale(c, 1.0 / lp.len() as f64);
    let mut n = normalized(nrm)?;
    let g = area_centroid(mesh);
    if dot(sub(g, c), n) < 0.0 {
        n = scale(n, -1.0);
    }
    Some(n)
}

fn from_normals(mesh: &TriMesh) -> Option<V3> {
    let mut m = [[0.0; 3]; 3];
    let mut faces_n: Vec<(f64, V3)> = Vec::with_capacity(mesh.faces.len());
    for &f in &mesh.faces {
        let a = to_f64(mesh.positions[f[0] as usize]);
        let b = to_f64(mesh.positions[f[1] as usize]);
        let c = to_f64(mesh.positions[f[2] as usize]);
        let cr = cross(sub(b, a), sub(c, a));
        let area = 0.5 * norm(cr);
        let Some(n) = normalized(cr) else { continue };
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += area * n[i] * n[j];
            }
        }
        faces_n.push((area, n));
    }
    let (_, vecs) = sym_eigen(m);
    let d = normalized(vecs[0])?;
    let third: f64 = faces_n.iter().map(|(a, n)| a * dot(*n, d).powi(3)).sum();
    Some(if third < 0.0 { d } else { scale(d, -1.0) })
}

/// A closed die sectioned by a plane: the largest planar region (normals within
/// [`FLAT_BASE_MAX_DEG`], centres within [`FLAT_BASE_TOL_MM`] of one plane, at least
/// [`FLAT_BASE_MIN_SHARE`] of the area) that the whole die lies behind, removed (largest
/// remaining component). `None` when there is no such region.
fn without_flat_base(mesh: &TriMesh) -> Option<TriMesh> {
    let mut total = 0.0;
    let mut fdata: Vec<(f64, V3, V3)> = Vec::with_capacity(mesh.faces.len());
    let mut buckets: std::collections::HashMap<(i32, i32, i32), f64> = Default::default();
    for &f in &mesh.faces {
        let a = to_f64(mesh.positions[f[0] as usize]);
        let b = to_f64(mesh.positions[f[1] as usize]);
        let c = to_f64(mesh.positions[f[2] as usize]);
        let cr = cross(sub(b, a), sub(c, a));
        let area = 0.5 * norm(cr);
        let n = normalized(cr).unwrap_or([0.0; 3]);
        let centre = scale(add(add(a, b), c), 1.0 / 3.0);
        total += area;
        let key = (
            (n[0] * 20.0).round() as i32,
            (n[1] * 20.0).round() as i32,
            (n[2] * 20.0).round() as i32,
        );
        *buckets.entry(key).or_default() += area;
        fdata.push((area, n, centre));
    }
    let mut keys: Vec<((i32, i32, i32), f64)> = buckets.into_iter().collect();
    keys.sort_by(|a, b| b.1.total_cmp(&a.1));
    let cos_max = FLAT_BASE_MAX_DEG.to_radians().cos();
    let mut best: Option<(f64, Vec<bool>)> = None;
    for (key, _) in keys.into_iter().take(4) {
        let m0 = normalized([key.0 as f64, key.1 as f64, key.2 as f64])?;
        // refine the normal over the faces near the bucket direction
        let mut acc = [0.0; 3];
        for (area, n, _) in &fdata {
            if dot(*n, m0) > cos_max {
                acc = add(acc, scale(*n, *area));
            }
        }
        let Some(m) = normalized(acc) else { continue };
        let mut offsets: Vec<f64> = fdata
            .iter()
            .filter(|(_, n, _)| dot(*n, m) > cos_max)
            .map(|(_, _, c)| dot(*c, m))
            .collect();
        if offsets.is_empty() {
            continue;
        }
        let mid = offsets.len() / 2;
        let o = *offsets.select_nth_unstable_by(mid, f64::total_cmp).1;
        let region: Vec<bool> = fdata
            .iter()
            .map(|(_, n, c)| dot(*n, m) > cos_max && (dot(*c, m) - o).abs() < FLAT_BASE_TOL_MM)
            .collect();
        let area: f64 = fdata
            .iter()
            .zip(&region)
            .filter(|(_, r)| **r)
            .map(|(f, _)| f.0)
            .sum();
        let behind = mesh
            .positions
            .iter()
            .all(|p| dot(to_f64(*p), m) - o <= FLAT_BASE_TOL_MM);
        if behind && area >= FLAT_BASE_MIN_SHARE * total && best.as_ref().is_none_or(|b| area > b.0)
        {
            best = Some((area, region));
        }
    }
    let (_, region) = best?;
    let keep: Vec<bool> = region.iter().map(|r| !r).collect();
    let mut open = largest_component(&submesh(mesh, &keep));
    open.remove_unreferenced_vertices();
    (open.faces.len() * 2 > mesh.faces.len()).then_some(open)
}

/// Remove the base closure if there is one and estimate the axis.
pub(crate) fn estimate(mesh: &TriMesh) -> Option<Axis> {
    let _span = tracing::debug_span!("margin.axis").entered();
    if let Some(axis) = from_boundary(mesh) {
        return Some(Axis {
            centre: area_centroid(mesh),
            mesh: mesh.clone(),
            axis,
            cue: AxisCue::OpenBase,
        });
    }
    let mut areas: Vec<f64> = mesh
        .faces
        .iter()
        .map(|&f| face_area(&mesh.positions, f))
        .collect();
    let mut sorted = areas.clone();
    let mid = sorted.len() / 2;
    let median = *sorted.select_nth_unstable_by(mid, f64::total_cmp).1;
    let keep: Vec<bool> = areas
        .iter_mut()
        .map(|a| *a <= BIG_FACE_RATIO * median)
        .collect();
    let dropped = keep.iter().filter(|k| !**k).count();
    if dropped > 0 && dropped * 5 < mesh.faces.len() {
        let mut open = largest_component(&submesh(mesh, &keep));
        open.remove_unreferenced_vertices();
        if open.faces.len() * 2 > mesh.faces.len() {
            if let Some(axis) = from_boundary(&open) {
                return Some(Axis {
                    centre: area_centroid(&open),
                    mesh: open,
                    axis,
                    cue: AxisCue::RemovedBase,
                });
            }
        }
    }
    if let Some(open) = without_flat_base(mesh) {
        if let Some(axis) = from_boundary(&open) {
            return Some(Axis {
                centre: area_centroid(&open),
                mesh: open,
                axis,
                cue: AxisCue::RemovedBase,
            });
        }
    }
    let axis = from_normals(mesh)?;
    Some(Axis {
        centre: area_centroid(mesh),
        mesh: mesh.clone(),
        axis,
        cue: AxisCue::Normals,
    })
}
