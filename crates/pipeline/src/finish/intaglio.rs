//! The intaglio: the die above the margin, offset outward by the gap profile, undercuts blocked
//! out along the insertion axis, faces turned toward the die (the solid's outside there).

use crownsmith_mesh::TriMesh;
use rayon::prelude::*;

use super::FinishError;
use super::cut::{boundary_loops_strict, cut_positive, largest_by_area};
use super::margin::MarginFrame;
use super::remesh::remesh;
use crate::linalg::{V3, cross, dot, norm, scale, sub};

/// The gap profile of the intaglio, mm.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GapProfile {
    pub cement_gap: f64,
    pub margin_distance: f64,
    pub margin_gap: f64,
    pub spacing: f64,
    /// Width of the smooth step from the margin gap to the cement gap, mm.
    pub ramp: f64,
}

impl GapProfile {
    /// The offset at height `h` above the margin: the margin gap up to the margin distance,
    /// then a smoothstep over `ramp` to cement gap + spacing.
    pub(crate) fn at(&self, h: f64) -> f64 {
        let t = ((h - self.margin_distance) / self.ramp.max(1e-9)).clamp(0.0, 1.0);
        let w = t * t * (3.0 - 2.0 * t);
        self.margin_gap + (self.cement_gap + self.spacing - self.margin_gap) * w
    }
}

/// The intaglio surface and its rim.
pub(crate) struct Intaglio {
    /// Faces oriented toward the die, mm, model frame.
    pub mesh: TriMesh,
    /// The rim loop, in the direction the faces traverse it.
    pub rim: Vec<u32>,
    /// What the relief between the vertices did ([`super::relief::relieve`]).
    pub relief: super::relief::Relief,
    /// What tenting over die peaks did ([`super::tent::tent`]).
    pub tent: super::tent::Tent,
    /// The positions before the relief and the tent (per vertex of `mesh`), mm: finishing
    /// takes the relief back where the solid crosses itself.
    pub unrelieved: Vec<[f32; 3]>,
    /// Vertices moved by the undercut block-out.
    pub blocked_vertices: usize,
    /// Crossing triangle pairs the offset die cap had before untangling (folds of the scan).
    pub inherited_crossings: usize,
    /// Crossing triangle pairs left after untangling (0: the intaglio alone is free of them).
    pub crossings_left: usize,
    /// Vertices within [`super::MARGIN_WEDGE_MM`] above the margin moved in over a lip of
    /// the die ([`trim_lip`]).
    pub lip_vertices: usize,
}

/// How far below the margin a die face may lie and still count as near the intaglio, mm.
pub(crate) const DIE_NEAR_MM: f64 = 1.0;

/// Angle-weighted vertex normals of `mesh` (outward = the faces' counter-clockwise side).
pub(crate) fn vertex_normals(mesh: &TriMesh) -> Vec<V3> {
    let mut n = vec![[0.0f64; 3]; mesh.positions.len()];
    for f in &mesh.faces {
        let p = f.map(|i| mesh.positions[i as usize].map(f64::from));
        let fnrm = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let l = norm(fnrm);
        if l.is_nan() || l <= 0.0 {
            continue;
        }
        let fnrm = scale(fnrm, 1.0 / l);
        for k in 0..3 {
            let a = sub(p[(k + 1) % 3], p[k]);
            let b = sub(p[(k + 2) % 3], p[k]);
            let ang = (dot(a, b) / (norm(a) * norm(b)).max(1e-300))
                .clamp(-1.0, 1.0)
                .acos();
            let v = &mut n[f[k] as usize];
            for d in 0..3 {
                v[d] += ang * fnrm[d];
            }
        }
    }
    n.into_iter()
        .map(|v| {
            let l = norm(v);
            if l > 0.0 { scale(v, 1.0 / l) } else { v }
        })
        .collect()
}

pub(crate) fn median_edge(mesh: &TriMesh) -> f64 {
    let mut e: Vec<f64> = mesh
        .faces
        .iter()
        .flat_map(|f| {
            let p = f.map(|i| mesh.positions[i as usize].map(f64::from));
            [
                norm(sub(p[1], p[0])),
                norm(sub(p[2], p[1])),
                norm(sub(p[0], p[2])),
            ]
        })
        .collect();
    if e.is_empty() {
        return 0.0;
    }
    let mid = e.len() / 2;
    *e.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// The heights of `die`'s vertices above the margin `frame` (mm, in vertex order), in
/// parallel: the die crop is the largest mesh finishing reads, and [`build`] needs them all.
pub(crate) fn die_heights(die: &TriMesh, frame: &MarginFrame) -> Vec<f64> {
    die.positions
        .par_iter()
        .map(|p| frame.locate(p.map(f64::from)).h)
        .collect()
}

/// Per vertex of `die`: a corner of a face that crosses another face of the die above the
/// margin (`h`: the vertex heights from [`die_heights`]), or of a face next to one — a fold of
/// the scan, where the die has no inside and no clearance can be measured or relieved.
pub(crate) fn die_folds(die: &TriMesh, h: &[f64]) -> Vec<bool> {
    let above: Vec<bool> = die
        .faces
        .iter()
        .map(|f| {
            f.iter()
                .any(|&v| h.get(v as usize).is_some_and(|&x| x > 0.0))
        })
        .collect();
    let mut crossing = vec![false; die.positions.len()];
    for (a, b) in super::check::intersecting_pairs_among(die, Some(&above)) {
        for f in [a, b] {
            for &v in &die.faces[f as usize] {
                crossing[v as usize] = true;
            }
        }
    }
    let mut folds = crossing.clone();
    for f in &die.faces {
        if f.iter().any(|&v| crossing[v as usize]) {
            for &v in f {
                folds[v as usize] = true;
            }
        }
    }
    folds
}

/// The one-ring of every vertex of `mesh`: its neighbours along edges, each once (vertex
/// order of first appearance).
pub(crate) fn vertex_rings(mesh: &TriMesh) -> Vec<Vec<u32>> {
    let mut nbr: Vec<Vec<u32>> = vec![Vec::new(); mesh.positions.len()];
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if !nbr[a as usize].contains(&b) {
                nbr[a as usize].push(b);
                nbr[b as usize].push(a);
            }
        }
    }
    nbr
}

/// Per face of `die`: a vertex at most [`DIE_NEAR_MM`] below the margin (`h`: the vertex
/// heights from [`die_heights`]) — the part of the die an intaglio vertex can be nearest to.
pub(crate) fn die_near(die: &TriMesh, h: &[f64]) -> Vec<bool> {
    die.faces
        .iter()
        .map(|f| {
            f.iter()
                .any(|&v| h.get(v as usize).is_some_and(|&x| x >= -DIE_NEAR_MM))
        })
        .collect()
}

/// The die as [`build`] reads it: the crop (model-frame mm), its vertex heights above the
/// margin ([`die_heights`]) and its fold vertices ([`die_folds`]; empty = none).
#[derive(Clone, Copy)]
pub(crate) struct DieView<'a> {
    pub mesh: &'a TriMesh,
    pub h: &'a [f64],
    pub folds: &'a [bool],
}

/// How [`build`] makes the intaglio.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Untangling {
    /// The die's folds smoothed out with volume-keeping steps first ([`untangle_with`]).
    pub keep_volume: bool,
    /// Then relieved between its vertices ([`super::relief::relieve`]).
    pub relieve: bool,
}

/// Builds the intaglio from the die above the margin `frame`, remeshed to edges of about
/// `edge` mm, made as `how` says.
pub(crate) fn build(
    view: DieView<'_>,
    frame: &MarginFrame,
    gap: &GapProfile,
    edge: f64,
    how: Untangling,
) -> Result<Intaglio, FinishError> {
    let DieView {
        mesh: die,
        h,
        folds,
    } = view;
    let Untangling {
        keep_volume,
        relieve,
    } = how;
    if die.faces.is_empty() {
        return Err(FinishError::Die(
            "the die has no triangles near the margin (a point cloud cannot carry an intaglio); send the die as a mesh or ask for the outer shell".into(),
        ));
    }
    let snap = 0.25 * median_edge(die);
    let (piece, _) = cut_positive(die, h, snap);
    if piece.faces.is_empty() {
        return Err(FinishError::Die(
            "no part of the die lies above the margin line; check that the margin is on the die"
                .into(),
        ));
    }
    let (cap, _) = largest_by_area(&piece);
    let mut cap = {
        let _g = tracing::info_span!("intaglio_remesh").entered();
        remesh(&cap, edge)
    };
    let mut loops = boundary_loops_strict(&cap).map_err(FinishError::Die)?;
    if loops.is_empty() {
        return Err(FinishError::Die(
            "the die above the margin has no opening at the margin".into(),
        ));
    }
    // The longest opening is the margin; small holes of the scan (each under a quarter of the
    // margin's length) are closed with a fan at their centroid.
    let loop_len = |l: &[u32], pos: &[[f32; 3]]| -> f64 {
        (0..l.len())
            .map(|k| {
                let a = pos[l[k] as usize].map(f64::from);
                let b = pos[l[(k + 1) % l.len()] as usize].map(f64::from);
                norm(sub(b, a))
            })
            .sum()
    };
    loops.sort_by(|a, b| loop_len(b, &cap.positions).total_cmp(&loop_len(a, &cap.positions)));
    let rim_len = loop_len(&loops[0], &cap.positions);
    for hole in loops.drain(1..) {
        let l = loop_len(&hole, &cap.positions);
        if l > 0.25 * rim_len {
            return Err(FinishError::Die(format!(
                "the die above the margin has a {l:.1} mm opening besides the {rim_len:.1} mm margin: fill the scan's holes"
            )));
        }
        let n = hole.len() as f64;
        let c = hole.iter().fold([0.0f64; 3], |acc, &v| {
            let p = cap.positions[v as usize].map(f64::from);
            [0, 1, 2].map(|k| acc[k] + p[k] / n)
        });
        cap.positions.push(c.map(|x| x as f32));
        let ci = (cap.positions.len() - 1) as u32;
        for k in 0..hole.len() {
            cap.faces.push([hole[(k + 1) % hole.len()], hole[k], ci]);
        }
    }
    // The die rim onto the margin line (the line is drawn on the die; this removes the cut's
    // linear-interpolation error).
    let rim_pos: Vec<V3> = loops[0]
        .iter()
        .map(|&v| cap.positions[v as usize].map(f64::from))
        .collect();
    for (&v, t) in loops[0].iter().zip(frame.rim_targets(&rim_pos)) {
        cap.positions[v as usize] = t.map(|x| x as f32);
    }
    // The line's corners into the rim, as on the outer rim (the two rims then follow the same
    // polyline, one margin gap apart).
    super::rim::insert_corners(&mut cap, &mut loops[0], frame);
    let normals = vertex_normals(&cap);
    let mut on_rim = vec![false; cap.positions.len()];
    for &v in &loops[0] {
        on_rim[v as usize] = true;
    }
    // Heights after the lift keep their order (h + lift(h) increases with h) while
    // margin_gap / lift_top < 1.
    let lift_top = (2.0 * gap.margin_gap).max(0.1);
    for (i, p) in cap.positions.iter_mut().enumerate() {
        let q = p.map(f64::from);
        let foot = frame.locate(q);
        let g = gap.at(foot.h.max(0.0));
        // Rim vertices rise along the margin's up direction: the margin face then lies inside
        // the wedge between the outer surface's emergence and the die (a rim moved along the
        // die normal could stand outside a steep emergence profile).
        let up = frame.up_at(foot.s);
        if on_rim[i] {
            *p = [0, 1, 2].map(|k| (q[k] + g * up[k]) as f32);
            continue;
        }
        // Vertices just above the rim also rise, by a share of the margin gap falling to 0 at
        // `lift_top`: the rim rises by the whole margin gap, and a vertex the cut left a few µm
        // above the line on a steep wall (moved sideways by its normal) would otherwise end up
        // below the rim, folding the intaglio under the margin face.
        let lift = gap.margin_gap * (1.0 - foot.h.max(0.0) / lift_top).max(0.0);
        let n = normals[i];
        *p = [0, 1, 2].map(|k| (q[k] + g * n[k] + lift * up[k]) as f32);
    }
    let blocked_vertices = {
        let _g = tracing::info_span!("block_out").entered();
        block_out(&mut cap, frame, &normals, &on_rim)
    };
    let lip_vertices = trim_lip(&mut cap, frame, &on_rim, gap.margin_gap);
    // Folds inherited from the die: smoothed out with volume-keeping (Taubin) steps first, the
    // crumpled clusters left collapsed; where that leaves crossings, again from the offset cap
    // with the plain steps (which open more folds but pull the intaglio into the die).
    let untangled = |mut cap: TriMesh, taubin: bool| -> (TriMesh, usize, usize) {
        let (first, mut left) = {
            let _g = tracing::info_span!("untangle").entered();
            untangle_with(&mut cap, &on_rim, taubin)
        };
        if left > 0 {
            let _g = tracing::info_span!("collapse_folds").entered();
            if let Some((collapsed, l)) = collapse_folds(&cap, edge, left) {
                cap = collapsed;
                left = l;
            }
        }
        (cap, first, left)
    };
    let (kept, inherited_crossings, crossings_left) = match keep_volume {
        true => match untangled(cap.clone(), true) {
            done @ (_, _, 0) => done,
            _ => untangled(cap, false),
        },
        false => untangled(cap, false),
    };
    let mut cap = kept;
    // Between the vertices the die can stand out through the faces (chord error at sharp
    // edges of the preparation): relieved where dense samples of it come closer to the die
    // than the gap. Untangling and collapsing may have renumbered the vertices; the rim is
    // the boundary again.
    let unrelieved = cap.positions.clone();
    let (relief, tent) = if !relieve {
        Default::default()
    } else {
        let mut fixed = vec![false; cap.positions.len()];
        for l in boundary_loops_strict(&cap).map_err(FinishError::Die)? {
            for v in l {
                fixed[v as usize] = true;
            }
        }
        let spacing = (0.5 * edge).clamp(0.05, 0.1);
        let relief = {
            let _g = tracing::info_span!("relief").entered();
            super::relief::relieve(&mut cap, &fixed, die, h, folds, gap, spacing)
        };
        // What relief cannot see or must leave alone (a peak of the die no intaglio sample is
        // near, a fold): tented over along the axis.
        let tent = {
            let _g = tracing::info_span!("tent").entered();
            super::tent::tent(&mut cap, &fixed, die, h, folds, gap, frame)
        };
        (relief, tent)
    };
    tracing::debug!(?relief, ?tent, "intaglio relief");
    cap.flip();
    let rim = boundary_loops_strict(&cap)
        .map_err(FinishError::Die)?
        .into_iter()
        .next()
        .unwrap_or_default();
    Ok(Intaglio {
        mesh: cap,
        rim,
        blocked_vertices,
        lip_vertices,
        inherited_crossings,
        crossings_left,
        relief,
        tent,
        unrelieved,
    })
}

/// Moves the intaglio's non-rim vertices lower than [`super::MARGIN_WEDGE_MM`] above the
/// margin in along the line's horizontal normal until they stand at most `limit` mm (the margin
/// gap) outside the line: where the die runs out over the line just above it (a lip a few tens
/// of µm wide at a shoulder's edge, scan noise), the intaglio would stand outside the outer
/// surface's emergence, which leaves the rim no wider than that. The crown then bears on the lip
/// (by at most its width); returns the vertices moved.
fn trim_lip(cap: &mut TriMesh, frame: &MarginFrame, on_rim: &[bool], limit: f64) -> usize {
    let mut moved = 0;
    for (i, p) in cap.positions.iter_mut().enumerate() {
        if on_rim[i] {
            continue;
        }
        let q = p.map(f64::from);
        let (foot, off, out) = frame.locate_out(q);
        if foot.h < super::MARGIN_WEDGE_MM && off > limit {
            *p = [0, 1, 2].map(|k| (q[k] - (off - limit) * out[k]) as f32);
            moved += 1;
        }
    }
    moved
}

/// Blocks out undercuts along the frame's insertion axis `a`: a vertex is under an overhang
/// when the ray from it along `a` meets the surface again. Such a vertex moves outward along
/// the horizontal part of its normal (⟂ `a`) by the smallest distance (bisection to 0.01 mm,
/// at most 2 mm) after which the ray is clear, which fills the space under the overhang up to
/// its silhouette, so a straight pull along the axis clears the die. Returns the number of
/// vertices moved. `fixed` vertices (the rim, on the margin) stay.
fn block_out(mesh: &mut TriMesh, frame: &MarginFrame, normals: &[V3], fixed: &[bool]) -> usize {
    use parry3d_f64::math::Vector;
    use parry3d_f64::query::{Ray, RayCast};
    let a = frame.axis;
    let Ok(shape) = parry3d_f64::shape::TriMesh::new(
        mesh.positions
            .iter()
            .map(|p| Vector::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .collect(),
        mesh.faces.clone(),
    ) else {
        return 0;
    };
    let dir = Vector::new(a[0], a[1], a[2]);
    let hit = |p: V3| {
        let o = Vector::new(p[0] + 1e-3 * a[0], p[1] + 1e-3 * a[1], p[2] + 1e-3 * a[2]);
        shape
            .cast_local_ray(&Ray::new(o, dir), 50.0, false)
            .is_some_and(|t| t > 1e-3)
    };
    // Each vertex's move reads only the unmoved surface: found in parallel.
    let moves: Vec<(usize, V3)> = mesh
        .positions
        .par_iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let n = normals[i];
            if fixed[i] || dot(n, a) > 0.3 {
                return None; // faces the pull direction
            }
            let q = p.map(f64::from);
            if !hit(q) {
                return None;
            }
            let h = sub(n, scale(a, dot(n, a)));
            let l = norm(h);
            if l < 1e-6 {
                return None;
            }
            let h = scale(h, 1.0 / l);
            let at = |d: f64| [q[0] + d * h[0], q[1] + d * h[1], q[2] + d * h[2]];
            if hit(at(2.0)) {
                return None; // not an undercut this move can clear (e.g. under the occlusal table)
            }
            let (mut lo, mut hi) = (0.0, 2.0);
            while hi - lo > 0.01 {
                let mid = 0.5 * (lo + hi);
                if hit(at(mid)) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            Some((i, at(hi)))
        })
        .collect();
    for (i, p) in &moves {
        mesh.positions[*i] = p.map(|x| x as f32);
    }
    moves.len()
}

/// What [`untangle`] leaves is a crumpled cluster (a pole of a scan: hundreds of slivers around
/// one vertex, offset past each other), which smoothing cannot open: the short edges (under
/// `0.6 · edge` mm) among the crossing faces' vertices and their one-ring collapse
/// ([`super::remesh::collapse_within`]), then untangling goes on. Returns the collapsed surface
/// and its crossing pairs left when that is fewer than `left` (and the surface still has one
/// boundary loop), else `None`. Indices change; the boundary keeps its positions.
pub(crate) fn collapse_folds(cap: &TriMesh, edge: f64, left: usize) -> Option<(TriMesh, usize)> {
    let mut focus = vec![false; cap.positions.len()];
    for (a, b) in super::check::intersecting_pairs(cap) {
        for f in [a, b] {
            for &v in &cap.faces[f as usize] {
                focus[v as usize] = true;
            }
        }
    }
    let seeds = focus.clone();
    for f in &cap.faces {
        if f.iter().any(|&v| seeds[v as usize]) {
            for &v in f {
                focus[v as usize] = true;
            }
        }
    }
    let mut collapsed = super::remesh::collapse_within(cap, &focus, 0.6 * edge);
    let loops = boundary_loops_strict(&collapsed).ok()?;
    if loops.len() != 1 {
        return None;
    }
    let mut fixed = vec![false; collapsed.positions.len()];
    for &v in &loops[0] {
        fixed[v as usize] = true;
    }
    let (_, now) = untangle(&mut collapsed, &fixed);
    (now < left).then_some((collapsed, now))
}

/// Rounds of [`untangle`].
const UNTANGLE_ROUNDS: usize = 12;

/// Removes the folds a die scan passes on to the intaglio (scans and synthetic dies often cross
/// themselves where a wall folds over): the vertices of crossing triangles and their one-ring
/// are smoothed (uniform Laplacian, factor 0.5, three steps) and the search repeated, at most
/// [`UNTANGLE_ROUNDS`] rounds (wider or longer smoothing opens more folds but pulls the
/// intaglio into the die: see [`collapse_folds`] for what it leaves). The rim stays. Returns
/// the crossing pairs found first and those left (0 when untangled).
pub(crate) fn untangle(mesh: &mut TriMesh, fixed: &[bool]) -> (usize, usize) {
    untangle_with(mesh, fixed, false)
}

/// The inflating step of [`untangle_with`]'s Taubin smoothing (λ = 0.5).
const TAUBIN_MU: f64 = -0.53;

/// [`untangle`], with `taubin`: each of the three Laplacian steps followed by an inflating one
/// (Taubin's λ|μ smoothing), which keeps a convex region from shrinking — the plain steps pull
/// the intaglio of a folded die scan into the die (held-out set v2: the die stood up to
/// 0.71 mm inside the crown material, 0.14–0.27 mm with these steps).
pub(crate) fn untangle_with(mesh: &mut TriMesh, fixed: &[bool], taubin: bool) -> (usize, usize) {
    let nbr = vertex_rings(mesh);
    let (mut first, mut left) = (None, 0);
    // After the first round only faces with a moved vertex can gain or lose a crossing: those
    // are searched again, the other pairs carried over (the same pairs as a full search).
    let mut moved: Option<Vec<bool>> = None;
    let mut old: Vec<(u32, u32)> = Vec::new();
    for _round in 0..UNTANGLE_ROUNDS {
        let pairs = match moved.take() {
            None => super::check::intersecting_pairs(mesh),
            Some(marked) => {
                let mut p = super::check::intersecting_pairs_among(mesh, Some(&marked));
                p.extend(
                    old.drain(..)
                        .filter(|&(a, b)| !marked[a as usize] && !marked[b as usize]),
                );
                p.sort_unstable();
                p
            }
        };
        left = pairs.len();
        first.get_or_insert(left);
        if pairs.is_empty() {
            break;
        }
        let before = mesh.positions.clone();
        let mut active = vec![false; mesh.positions.len()];
        for &(a, b) in &pairs {
            for f in [a, b] {
                for &v in &mesh.faces[f as usize] {
                    active[v as usize] = true;
                    for &w in &nbr[v as usize] {
                        active[w as usize] = true;
                    }
                }
            }
        }
        for step in 0..(if taubin { 6 } else { 3 }) {
            // Taubin's λ|μ pairs: each shrinking step followed by an inflating one.
            let factor = if taubin && step % 2 == 1 {
                TAUBIN_MU
            } else {
                0.5
            };
            let pos: Vec<V3> = mesh.positions.iter().map(|p| p.map(f64::from)).collect();
            for (i, p) in mesh.positions.iter_mut().enumerate() {
                if !active[i] || fixed[i] || nbr[i].is_empty() {
                    continue;
                }
                let mut m = [0.0; 3];
                for &w in &nbr[i] {
                    for k in 0..3 {
                        m[k] += pos[w as usize][k];
                    }
                }
                let m = scale(m, 1.0 / nbr[i].len() as f64);
                *p = [0, 1, 2].map(|k| (pos[i][k] + factor * (m[k] - pos[i][k])) as f32);
            }
            // Smoothing must not make slivers: moves that shrink a face under 10 µm² go back.
            for _ in 0..10 {
                let mut undo = Vec::new();
                for f in &mesh.faces {
                    let t = f.map(|v| mesh.positions[v as usize].map(f64::from));
                    let a = 0.5 * norm(cross(sub(t[1], t[0]), sub(t[2], t[0])));
                    if a < 1e-5 {
                        let t0 = f.map(|v| pos[v as usize]);
                        let a0 = 0.5 * norm(cross(sub(t0[1], t0[0]), sub(t0[2], t0[0])));
                        if a < a0 {
                            undo.extend(f.iter().copied());
                        }
                    }
                }
                let mut changed = false;
                for v in undo {
                    let old = pos[v as usize].map(|x| x as f32);
                    if mesh.positions[v as usize] != old {
                        mesh.positions[v as usize] = old;
                        changed = true;
                    }
                }
                if !changed {
                    break;
                }
            }
        }
        let marked = mesh
            .faces
            .iter()
            .map(|f| {
                f.iter()
                    .any(|&v| mesh.positions[v as usize] != before[v as usize])
            })
            .collect();
        moved = Some(marked);
        old = pairs;
    }
    (first.unwrap_or(0), left)
}
