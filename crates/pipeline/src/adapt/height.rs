//! Height fit: a crown that sinks deeper into the antagonist than local adaptation may move
//! ([`fit`]), or stays open above it ([`raise`]).
//!
//! Local adaptation lowers cusps by at most `max_move_mm`; a predicted crown that is simply
//! too tall for the bite (1.5–3.5 mm into the antagonist on some real cases) would need its
//! whole occlusal table cut flat. Instead its outer anatomy is scaled in height about the
//! margin: every outer vertex moves down (model −z, away from the antagonist) by `(1 − s) · h`,
//! `h` its height above the margin (0 on the rim, which stays on the margin line), so cusps,
//! ridges and fissures keep their shape at `s` times their height. The scale is the largest
//! `s ≥ MIN_SCALE` after which the deepest penetration is within half the move limit (local
//! adaptation then finishes the contacts); it is refused — the crown left as designed and
//! reported as before — when even `MIN_SCALE` is not enough, or when it would bring the wall
//! under the material's minimum anywhere it was not already thinner.

use crownsmith_metrics::SurfaceIndex;
use rayon::prelude::*;

use super::{SIGN_TRUST_MM, Wall, signed};
use crate::linalg::V3;

/// The way out of the antagonist: model −z.
const DOWN: V3 = [0.0, 0.0, -1.0];

/// The smallest height scale applied (below it the crown is too tall to be this crown).
pub const MIN_SCALE: f64 = 0.6;

/// Bisection steps on the scale (2⁻¹⁰ of the 0.4 range ≈ 0.0004).
const STEPS: usize = 10;

/// A raised crown's closest vertex ends this far above the band's middle at most, mm.
const RAISE_TOL_MM: f64 = 0.001;

/// What the fit did.
#[derive(Debug, Clone, Copy)]
pub(super) struct HeightFit {
    /// The height scale applied.
    pub scale: f64,
    /// Deepest signed distance to the antagonist before and after, mm.
    pub before_mm: f64,
    pub after_mm: f64,
}

/// Why no fit was applied.
#[derive(Debug, Clone, Copy)]
pub(super) enum NoFit {
    /// Even [`MIN_SCALE`] leaves the crown deeper than the move limit (deepest after, mm).
    TooDeep(f64),
    /// The scale the bite needs would thin the wall under the minimum (that scale).
    Wall(f64),
}

/// `base` with its heights scaled by `s` (see the module docs).
fn scaled(base: &[V3], heights: &[f64], s: f64) -> Vec<V3> {
    base.iter()
        .zip(heights)
        .map(|(p, h)| {
            let h = if h.is_finite() { h.max(0.0) } else { 0.0 };
            [p[0], p[1], p[2] - (1.0 - s) * h]
        })
        .collect()
}

/// Scales the outer anatomy in `pos` (model-frame mm) to fit under `antagonist` so that the
/// deepest penetration is at most `max_depth` below the band's middle `mid`; see the module
/// docs. `pos` is unchanged on `Err`.
pub(super) fn fit(
    antagonist: &SurfaceIndex,
    pos: &mut [V3],
    heights: &[f64],
    wall: &Wall<'_>,
    mid: f64,
    max_depth: f64,
) -> Result<HeightFit, NoFit> {
    let base = pos.to_vec();
    // Only vertices that are in the antagonist, or near it, can be the deepest after the crown
    // moves down (moving down never brings a vertex into it).
    let cand: Vec<usize> = (0..base.len())
        .filter(|&i| signed(antagonist, base[i], SIGN_TRUST_MM, DOWN).is_some_and(|d| d < 0.0))
        .collect();
    let deepest = |p: &[V3]| {
        cand.par_iter()
            .filter_map(|&i| signed(antagonist, p[i], SIGN_TRUST_MM, DOWN))
            .reduce(|| f64::INFINITY, f64::min)
    };
    let before = deepest(&base);
    let fits = |s: f64| mid - deepest(&scaled(&base, heights, s)) <= max_depth;
    if !fits(MIN_SCALE) {
        return Err(NoFit::TooDeep(deepest(&scaled(&base, heights, MIN_SCALE))));
    }
    let (mut lo, mut hi) = (MIN_SCALE, 1.0);
    for _ in 0..STEPS {
        let m = 0.5 * (lo + hi);
        if fits(m) { lo = m } else { hi = m }
    }
    let s = lo;
    let moved = scaled(&base, heights, s);
    if thins(wall, &base, &moved, heights) {
        return Err(NoFit::Wall(s));
    }
    let after = deepest(&moved);
    pos.copy_from_slice(&moved);
    Ok(HeightFit {
        scale: s,
        before_mm: before,
        after_mm: after,
    })
}

/// Whether `moved` brings the wall under its minimum at a vertex where `base` was not already
/// thinner.
fn thins(wall: &Wall<'_>, base: &[V3], moved: &[V3], heights: &[f64]) -> bool {
    wall.intaglio.is_some()
        && (0..base.len()).into_par_iter().any(|i| {
            let need = wall.required(heights[i]);
            let now = wall.at(moved[i]);
            now < need && now < wall.at(base[i]) - 1e-4
        })
}

/// Whether `moved` leaves the wall worse than `base` as QA reports it: more vertices under
/// their minimum, or a thinnest wall thinner than before (and under the minimum). A raise
/// stretches the crown away from the intaglio almost everywhere, so a vertex-by-vertex rule
/// ([`thins`]) would refuse one that thickens most of a thin crown and thins one spot: on the
/// sample case with model 2.4.0 the share under 0.5 mm went from 32 % to 8 % and the thinnest
/// wall from 0.005 to 0.15 mm.
fn worse_wall(wall: &Wall<'_>, base: &[V3], moved: &[V3], heights: &[f64]) -> bool {
    if wall.intaglio.is_none() {
        return false;
    }
    let stats = |p: &[V3]| {
        (0..p.len())
            .into_par_iter()
            .map(|i| {
                let need = wall.required(heights[i]);
                let now = wall.at(p[i]);
                (
                    usize::from(now < need),
                    if now < need { now } else { f64::INFINITY },
                )
            })
            .reduce(|| (0, f64::INFINITY), |a, b| (a.0 + b.0, a.1.min(b.1)))
    };
    let (n0, min0) = stats(base);
    let (n1, min1) = stats(moved);
    n1 > n0 || min1 < min0 - 1e-4
}

/// The other way: a crown whose occlusal surface stays open, farther than the band from the
/// antagonist, is scaled *up* in height about the margin until its closest vertex reaches the
/// band's middle `mid` — every cusp keeps its shape and the first contact forms where the
/// anatomy comes closest — provided the top moves at most `reach_mm`, and at most as far as
/// leaves the wall no worse ([`worse_wall`]: a stretched crown's walls can come nearer the
/// intaglio in places). `None` (and `pos` unchanged) when the gap is more than the reach can
/// close or every raise makes the wall worse; the scale otherwise. `d0` holds the signed
/// distances at `pos` (`None` for far vertices).
pub(super) fn raise(
    antagonist: &SurfaceIndex,
    pos: &mut [V3],
    d0: &[Option<f64>],
    heights: &[f64],
    wall: &Wall<'_>,
    mid: f64,
    reach_mm: f64,
) -> Option<f64> {
    let top = heights
        .iter()
        .copied()
        .filter(|h| h.is_finite())
        .fold(0.0, f64::max);
    if top <= 0.0 || reach_mm <= 0.0 {
        return None;
    }
    let base = pos.to_vec();
    let horizon = reach_mm + SIGN_TRUST_MM;
    // A vertex rises by at most `reach_mm`, so only those within the closest distance + the
    // reach (+ a margin for sloped antagonists) can become the closest.
    let nearest = d0.iter().flatten().copied().fold(f64::INFINITY, f64::min);
    if !nearest.is_finite() {
        return None;
    }
    let cand: Vec<usize> = (0..base.len())
        .filter(|&i| d0[i].is_some_and(|d| d <= nearest + reach_mm + 0.5))
        .collect();
    let closest = |p: &[V3]| {
        cand.par_iter()
            .filter_map(|&i| signed(antagonist, p[i], horizon, DOWN))
            .reduce(|| f64::INFINITY, f64::min)
    };
    let s_max = 1.0 + reach_mm / top;
    // g(s) = closest(s) − mid falls as s grows: the largest s with g(s) ≥ 0, bracketed by
    // [lo, hi] with g(lo) ≥ 0 > g(hi) and found by regula falsi with the Illinois rule (a
    // handful of evaluations where bisection took 14), to within RAISE_TOL_MM of the middle.
    let g = |s: f64| closest(&scaled(&base, heights, s)) - mid;
    let (mut lo, mut hi) = (1.0, s_max);
    let (mut g_lo, mut g_hi) = (g(lo), g(hi));
    if g_hi > 0.0 || g_lo.is_nan() || g_lo < 0.0 {
        return None;
    }
    let mut side = 0i8;
    // The true g at `lo` (the Illinois rule scales the stored end values).
    let mut at_lo = g_lo;
    for _ in 0..2 * STEPS {
        if at_lo <= RAISE_TOL_MM || hi - lo <= 1e-6 {
            break;
        }
        let m = (lo - g_lo * (hi - lo) / (g_hi - g_lo))
            .clamp(lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo));
        let g_m = g(m);
        if g_m >= 0.0 {
            (lo, g_lo, at_lo) = (m, g_m, g_m);
            if side == 1 {
                g_hi *= 0.5;
            }
            side = 1;
        } else {
            (hi, g_hi) = (m, g_m);
            if side == -1 {
                g_lo *= 0.5;
            }
            side = -1;
        }
    }
    let mut s = lo;
    if worse_wall(wall, &base, &scaled(&base, heights, s), heights) {
        // The largest scale below that leaves the wall no worse (thinning grows with the scale).
        let (mut ok, mut bad) = (1.0, s);
        for _ in 0..STEPS {
            let m = 0.5 * (ok + bad);
            if worse_wall(wall, &base, &scaled(&base, heights, m), heights) {
                bad = m;
            } else {
                ok = m;
            }
        }
        if ok <= 1.0 + 1e-4 {
            return None;
        }
        s = ok;
    }
    pos.copy_from_slice(&scaled(&base, heights, s));
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crownsmith_mesh::TriMesh;

    /// An "intaglio" plane z = 0 facing −z (the material above it), 20 mm square.
    fn plane() -> SurfaceIndex {
        let m = TriMesh {
            positions: vec![
                [-10.0, -10.0, 0.0],
                [10.0, -10.0, 0.0],
                [10.0, 10.0, 0.0],
                [-10.0, 10.0, 0.0],
            ],
            faces: vec![[0, 2, 1], [0, 3, 2]],
        };
        SurfaceIndex::new(&m, |_| true)
    }

    #[test]
    fn a_raise_that_thickens_most_walls_is_not_worse_one_that_thins_more_vertices_is() {
        let idx = plane();
        let wall = Wall {
            intaglio: Some(&idx),
            min: 0.5,
            policy: super::super::ConflictPolicy::KeepThickness,
        };
        let heights = [2.0, 2.0, 2.0];
        // Two vertices under the wall rise over it, one at 0.45 falls to 0.40 (the thinnest
        // is still 0.45 → 0.40 vs the base's 0.30): fewer thin vertices, thinnest no thinner.
        let base = [[0.0, 0.0, 0.3], [1.0, 0.0, 0.4], [2.0, 0.0, 0.45]];
        let moved = [[0.0, 0.0, 0.6], [1.0, 0.0, 0.7], [2.0, 0.0, 0.40]];
        assert!(!worse_wall(&wall, &base, &moved, &heights));
        // The thinnest wall gets thinner: worse.
        let moved = [[0.0, 0.0, 0.2], [1.0, 0.0, 0.7], [2.0, 0.0, 0.6]];
        assert!(worse_wall(&wall, &base, &moved, &heights));
        // More vertices under the minimum: worse.
        let base = [[0.0, 0.0, 0.3], [1.0, 0.0, 0.6], [2.0, 0.0, 0.6]];
        let moved = [[0.0, 0.0, 0.35], [1.0, 0.0, 0.45], [2.0, 0.0, 0.6]];
        assert!(worse_wall(&wall, &base, &moved, &heights));
    }
}
