//! Relief of the intaglio where the die comes closer than the gap profile between the
//! intaglio's vertices.
//!
//! The intaglio is the die offset along vertex normals, coarsened to the outer surface's edge
//! length and smoothed where the die folds. Each of those steps is exact at the vertices at
//! best: on a convex die a flat face of the offset cuts into the offset surface by its sagitta
//! (edge² / 8 R), so at an incisal edge or a cusp tip of the preparation (R of a few tenths of
//! a millimetre) the die stands out through the middle of the faces while every vertex keeps
//! the cement gap. QA measures the die on dense samples against the closed solid and found it
//! 1–10 % inside the material on real cases.
//!
//! The fix measures it here, before the solid exists, the other way round: the intaglio is
//! sampled densely ([`crownsmith_mesh::sample::dense_samples`], every face at first) and each
//! sample's signed clearance to the die read (the die's inside test holds: it is the clean,
//! consistently oriented surface of the two). The corners of every face with a sample short
//! of the gap profile (less QA's tolerance, plus [`RELIEF_MARGIN_MM`]) move by the largest
//! shortfall, each along its own way out of the die (from its nearest die point — at an edge
//! of the preparation the bisector its faces share); a one-ring dilation at half strength
//! keeps the relief from leaving single-vertex dimples. Rounds repeat on the faces that were
//! short and their neighbours until none is or [`RELIEF_ROUNDS`] are spent. Where the die
//! crosses itself (a scan's fold: two sheets ask for opposite moves) nothing is read; moves
//! that make the intaglio cross itself go back. A solid that still crosses itself after the
//! outer surface is thickened over the relieved intaglio falls back to the unrelieved one
//! ([`super::FinishOptions::relieve_intaglio`]).
//!
//! Held-out set v2 (24 cases, 128³, model 2.4.0, the same QA): the die's area more than
//! 0.01 mm inside the crown material fell from a median 1.5 % to 0.2 %, the area short of the
//! cement gap from 23 % to 0.9 %; the median cement space rose from 0.067 to 0.096 mm.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::sample::dense_samples;
use crownsmith_metrics::SurfaceIndex;
use rayon::prelude::*;

use super::intaglio::GapProfile;
use crate::linalg::{V3, cross, dot, norm, sub};

/// Rounds of measuring and moving.
pub(crate) const RELIEF_ROUNDS: usize = 8;

/// Safety over QA's bound, mm: relief aims at the gap profile less QA's tolerance plus this.
pub(super) const RELIEF_MARGIN_MM: f64 = 0.01;

/// Die faces with a corner lower than this above the margin are not relieved, mm (the rim and
/// the lip logic own the first tenth of a millimetre).
pub(super) const RELIEF_FLOOR_MM: f64 = 0.1;

/// The largest single move, mm (a die that stands deeper in the crown than this is a
/// preparation problem, not a chord error).
const RELIEF_MAX_MM: f64 = 0.3;

/// The largest move of one vertex in one round, mm (the nearest faces change as the intaglio
/// moves; small steps let the next round see them).
const RELIEF_STEP_MM: f64 = 0.1;

/// A sample this close to its aim counts as there, mm (the rounds close a shortfall
/// geometrically and would otherwise never stop).
pub(super) const RELIEF_DONE_MM: f64 = 0.002;

/// What [`relieve`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Relief {
    /// Intaglio vertices moved.
    pub moved: usize,
    /// Largest move of one vertex, mm.
    pub max_move_mm: f64,
    /// Intaglio samples still short of the aim after the last round (before the moves that
    /// made the intaglio cross itself went back).
    pub short_left: usize,
    /// Deepest shortfall left, mm (0 when none).
    pub worst_left_mm: f64,
    /// Intaglio samples measured.
    pub samples: usize,
    /// Moved vertices put back because the intaglio crossed itself there.
    pub reverted: usize,
}

/// Relieves `cap` (the intaglio before its faces turn toward the die: normals away from the
/// die, model-frame mm) where its dense samples come closer to `die` (vertex heights `h` above
/// the margin) than `gap` less [`crate::qa::DIE_INSIDE_TOLERANCE_MM`] plus
/// [`RELIEF_MARGIN_MM`], or lie inside it; `fixed` vertices (the rim) stay. Samples nearest to
/// a fold of the die (`folds`, per die vertex: [`super::intaglio::die_folds`]) are left alone:
/// two sheets of a fold ask for opposite moves. `spacing`: the samples' spacing, mm.
///
/// The intaglio is measured against the die, not the die against the intaglio: read the other
/// way, a die sample at a thin incisal edge can find its nearest intaglio point on the far
/// wall, and moving that wall toward it drives the intaglio into the die (tried: the held-out
/// tooth 11's die went from 3 % to 5–7 % inside).
pub(crate) fn relieve(
    cap: &mut TriMesh,
    fixed: &[bool],
    die: &TriMesh,
    h: &[f64],
    folds: &[bool],
    gap: &GapProfile,
    spacing: f64,
) -> Relief {
    let folded = |c: &[u32; 3]| {
        c.iter()
            .any(|&v| folds.get(v as usize).copied().unwrap_or(false))
    };
    let mut out = Relief::default();
    if cap.faces.is_empty() || die.faces.is_empty() {
        return out;
    }
    let die_index = {
        let _g = tracing::debug_span!("relief_die_index").entered();
        SurfaceIndex::new(die, |f| {
            die.faces[f]
                .iter()
                .any(|&v| h.get(v as usize).is_some_and(|&x| x >= -super::DIE_NEAR_MM))
        })
    };
    if !die_index.is_signed() {
        return out;
    }
    let nbr = super::intaglio::vertex_rings(cap);
    let original = cap.positions.clone();
    let mut moved = vec![false; cap.positions.len()];
    let mut total = vec![0.0f64; cap.positions.len()];
    // Faces to measure: every face at first, then those that were short and their neighbours.
    let mut watch: Vec<bool> = vec![true; cap.faces.len()];
    // Each round measures, then moves; one more measures what the last move left.
    for round in 0..=RELIEF_ROUNDS {
        let _g = tracing::debug_span!("relief_round", round).entered();
        let samples = dense_samples(cap, spacing, 256, |f| watch[f]);
        if round == 0 {
            out.samples = samples.len();
        }
        // (face, shortfall, way out) for every sample short of its aim.
        let short: Vec<(u32, f64, V3)> = samples
            .par_iter()
            .filter_map(|s| {
                let c = die_index.closest_within(s.point, RELIEF_MAX_MM + 0.5)?;
                // Behind the die's boundary or at a crumpled spot of it (a scan's pole, a
                // fold) the inside test does not tell the side: those samples are left alone.
                if die_index.on_boundary(&c) || die_index.folded(&c) {
                    return None;
                }
                let corners = die_index.face_corners(&c)?;
                if folded(&corners) {
                    return None;
                }
                let t = corners.map(|v| die.positions[v as usize].map(f64::from));
                let hd = interpolate(c.point, t, corners.map(|v| h[v as usize]));
                if hd < RELIEF_FLOOR_MM {
                    return None;
                }
                let aim = gap.at(hd) - crate::qa::DIE_INSIDE_TOLERANCE_MM + RELIEF_MARGIN_MM;
                let clearance = if c.inside { -c.distance } else { c.distance };
                if clearance >= aim - RELIEF_DONE_MM {
                    return None;
                }
                let away = if c.distance > 1e-4 {
                    let d = sub(s.point, c.point).map(|x| x / c.distance);
                    if c.inside { d.map(|x| -x) } else { d }
                } else {
                    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
                    let l = norm(n);
                    if l <= 0.0 {
                        return None;
                    }
                    n.map(|x| x / l)
                };
                Some((s.face, aim - clearance, away))
            })
            .collect();
        out.short_left = short.len();
        out.worst_left_mm = short.iter().map(|x| x.1).fold(0.0, f64::max);
        if short.is_empty() || round == RELIEF_ROUNDS {
            break;
        }
        // Per intaglio vertex: the largest shortfall on its faces, and that sample's way out.
        let mut push = vec![(0.0f64, [0.0f64; 3]); cap.positions.len()];
        for &(face, d, away) in &short {
            for &v in &cap.faces[face as usize] {
                let p = &mut push[v as usize];
                if d > p.0 {
                    *p = (d.min(RELIEF_STEP_MM), away);
                }
            }
        }
        // Half-strength one-ring dilation: no vertex moves alone.
        let spread: Vec<(f64, V3)> = (0..push.len())
            .map(|v| {
                let ring = nbr[v]
                    .iter()
                    .map(|&w| push[w as usize])
                    .fold((0.0, [0.0; 3]), |a, b| if b.0 > a.0 { b } else { a });
                if push[v].0 >= 0.5 * ring.0 {
                    push[v]
                } else {
                    (0.5 * ring.0, ring.1)
                }
            })
            .collect();
        // Each vertex moves along its own way out of the die (from its nearest die point;
        // at an edge of the preparation that is the bisector its samples' ways out share),
        // the sample's way out where it stands on the die.
        let moves: Vec<(usize, V3)> = spread
            .par_iter()
            .enumerate()
            .filter(|&(v, &(d, _))| d > 0.0 && !fixed[v] && total[v] + d <= RELIEF_MAX_MM)
            .map(|(v, &(d, fallback))| {
                let p = cap.positions[v].map(f64::from);
                let dir = die_index
                    .closest_within(p, RELIEF_MAX_MM + 0.5)
                    .filter(|c| {
                        c.distance > 1e-3
                            && !die_index.folded(c)
                            && !die_index.face_corners(c).is_some_and(|f| folded(&f))
                    })
                    .map(|c| {
                        let u = sub(p, c.point).map(|x| x / c.distance);
                        if c.inside { u.map(|x| -x) } else { u }
                    })
                    .unwrap_or(fallback);
                (v, [0, 1, 2].map(|k| p[k] + d * dir[k]))
            })
            .collect();
        for (v, q) in moves {
            cap.positions[v] = q.map(|x| x as f32);
            moved[v] = true;
            total[v] += spread[v].0;
        }
        // Moving out only opens the gap of the faces that moved; the next round measures the
        // faces that were short and those sharing a corner with them.
        let mut was_short = vec![false; cap.positions.len()];
        for &(face, _, _) in &short {
            for &v in &cap.faces[face as usize] {
                was_short[v as usize] = true;
            }
        }
        watch = cap
            .faces
            .iter()
            .map(|f| f.iter().any(|&v| was_short[v as usize]))
            .collect();
    }
    // Relief must not make the intaglio cross itself (a vertex moved past a fold of the
    // intaglio next to it): the vertices of faces in new crossing pairs, and their ring, go
    // back; what still crosses after three tries goes back as a whole.
    let moved_faces: Vec<bool> = cap
        .faces
        .iter()
        .map(|f| f.iter().any(|&v| moved[v as usize]))
        .collect();
    let before = super::check::intersecting_pairs_among(
        &TriMesh {
            positions: original.clone(),
            faces: cap.faces.clone(),
        },
        Some(&moved_faces),
    );
    for attempt in 0..4 {
        let after = super::check::intersecting_pairs_among(cap, Some(&moved_faces));
        let new: Vec<(u32, u32)> = after
            .into_iter()
            .filter(|p| before.binary_search(p).is_err())
            .collect();
        if new.is_empty() {
            break;
        }
        let mut back = vec![false; cap.positions.len()];
        for (a, b) in new {
            for f in [a, b] {
                for &v in &cap.faces[f as usize] {
                    back[v as usize] = true;
                    for &w in &nbr[v as usize] {
                        back[w as usize] = true;
                    }
                }
            }
        }
        for (v, b) in back.iter().enumerate() {
            if *b || attempt == 3 {
                cap.positions[v] = original[v];
                if moved[v] {
                    out.reverted += 1;
                }
                moved[v] = false;
                total[v] = 0.0;
            }
        }
    }
    out.moved = moved.iter().filter(|&&m| m).count();
    out.max_move_mm = total.iter().copied().fold(0.0, f64::max);
    out
}

/// The value at `p` of the linear interpolant of `vals` at the corners `t` of a triangle
/// (barycentric coordinates from sub-triangle areas; the mean for a degenerate triangle).
pub(super) fn interpolate(p: V3, t: [V3; 3], vals: [f64; 3]) -> f64 {
    let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let nn = dot(n, n);
    if nn <= 1e-24 || norm(n) <= 0.0 {
        return (vals[0] + vals[1] + vals[2]) / 3.0;
    }
    let b1 = dot(cross(sub(p, t[0]), sub(t[2], t[0])), n) / nn;
    let b2 = dot(cross(sub(t[1], t[0]), sub(p, t[0])), n) / nn;
    let b0 = 1.0 - b1 - b2;
    b0 * vals[0] + b1 * vals[1] + b2 * vals[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_is_exact_at_corners_and_linear_inside() {
        let t = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
        let v = [1.0, 3.0, 5.0];
        for (k, c) in t.iter().enumerate() {
            assert!((interpolate(*c, t, v) - v[k]).abs() < 1e-12);
        }
        // f = 1 + x + 2 y at (0.5, 0.5).
        assert!((interpolate([0.5, 0.5, 0.0], t, v) - 2.5).abs() < 1e-12);
    }
}
