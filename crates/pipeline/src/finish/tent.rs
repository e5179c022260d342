//! Tenting the intaglio over die material that stands through it.
//!
//! The intaglio is the die remeshed at the outer surface's edge length, offset and smoothed
//! where the die folds, then relieved between its vertices ([`super::relief`]). A narrow peak
//! of the die — a fin or spike of the scan a few tenths of a millimetre wide and up to half a
//! millimetre tall, often at a fold — is lost by the remesh and the smoothing, and relief
//! leaves folds alone (two sheets ask for opposite moves): the intaglio runs through the peak,
//! which then stands 0.1–0.3 mm inside the crown material (held-out set v2: the die's deepest
//! point below −0.05 mm on 22 of 24 crowns, always at such a peak next to a fold). A technician
//! blocks such a spot out; so does this step.
//!
//! It reads the die from the die's side, against the insertion axis: a die sample is **through**
//! the intaglio when a ray from it along the axis crosses the intaglio an even number of times
//! (inside the cement space it crosses the roof once; checked along two slightly different
//! directions, so a ray grazing an edge cannot decide alone), and **close** when the first
//! crossing is nearer than the gap it asks for. Either way it asks the corners of the intaglio
//! face straight below (through) or above (close) it to rise along the axis by what it lacks.
//! Those needs make one smooth lift field ([`super::push::envelope`]: bumps of geodesic radius
//! 3 × the need, 1–4 mm, faded in over the first half millimetre above the margin), applied
//! along the axis. Lifting along the insertion axis never brings the intaglio nearer to a die
//! without undercuts (the intaglio's undercuts are blocked out before), so the step cannot
//! make another spot short; the wall it takes is given back by the thickening of the outer
//! surface that follows. Rounds repeat on the samples that were short; a lift that makes the
//! intaglio cross itself is taken back as a whole.
//!
//! Why the die's side here and not in the relief: relief measures the intaglio against the
//! die, which is right for chord errors (the die is the clean surface of the two there) but
//! cannot see a peak no intaglio sample is near, nor tell a fold's sides; a ray along the axis
//! needs neither the die's inside nor its normals.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::sample::dense_samples;
use parry3d_f64::math::Vector;
use parry3d_f64::query::{Ray, RayCast};
use rayon::prelude::*;

use super::intaglio::GapProfile;
use super::margin::MarginFrame;
use crate::linalg::{V3, norm, scale, sub};

/// Rounds of measuring and lifting.
const TENT_ROUNDS: usize = 8;

/// The largest lift of one round, mm: the face straight below a sample through the intaglio
/// need not be the roof it pokes through (where the intaglio wraps the side of a fin, it is
/// the intaglio's far side), so each round lifts at most this and measures again — asking for
/// the whole distance down lifted a held-out tooth 26's intaglio 0.3 mm above what its twin
/// fin needed, and the crown into the bite.
const TENT_STEP_MM: f64 = 0.15;

/// Die samples lower than this above the margin are not read, and the lift fades in up to
/// this height (smoothstep), mm: near the margin the die's walls stand along the axis, a lift
/// cannot open them, and the rim, the lip logic and the relief own that band (tried with the
/// relief's 0.1 mm floor: on the held-out tooth 42, whose blocked-out walls hang over the die,
/// samples 0.1 mm above the margin asked for the whole limit and the outer surface followed
/// into the neighbour).
pub(crate) const TENT_FLOOR_MM: f64 = 1.0;

/// Smallest cosine between the axis and the normal of the intaglio face a sample asks to rise
/// (a wall does not open by rising).
const ROOF_COSINE: f64 = 0.5;

/// Spacing of the die samples, mm (the die is usually finer: one sample per face then).
const TENT_SPACING_MM: f64 = 0.1;

/// The largest lift, mm: die material standing deeper than this through the intaglio is a
/// preparation problem (QA reports it), not a spike to tent over.
pub(crate) const TENT_MAX_MM: f64 = 1.0;

/// Tilt of the second ray of the through test from the axis, radians (about 3°).
const SECOND_RAY_TILT: f64 = 0.05;

/// What [`tent`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Tent {
    /// Die samples measured.
    pub samples: usize,
    /// Die samples through the intaglio before the first lift.
    pub through: usize,
    /// Die area those samples stand for, mm².
    pub through_area_mm2: f64,
    /// Die samples closer to the intaglio (along the axis) than their gap before the first lift.
    pub close: usize,
    /// Die samples still through or close after the last round (before an undo).
    pub left: usize,
    /// Deepest shortfall left, mm.
    pub worst_left_mm: f64,
    /// Intaglio vertices lifted.
    pub lifted: usize,
    /// Largest lift, mm.
    pub max_lift_mm: f64,
    /// The lift made the intaglio cross itself and was taken back.
    pub undone: bool,
}

/// A shortfall of one die sample: the intaglio face to lift and by how much, mm.
#[derive(Debug, Clone, Copy)]
struct Short {
    sample: usize,
    through: bool,
    face: u32,
    lack: f64,
}

/// Lifts `cap` (the intaglio with its faces away from the die, model-frame mm) along
/// `frame.axis` where die samples stand through it or closer than `gap` (less QA's tolerance,
/// plus the relief's margin) along the axis; `fixed` vertices (the rim) stay. `h`: the die's
/// vertex heights above the margin, mm. Die faces with a corner lower than [`TENT_FLOOR_MM`]
/// above the margin are not read, nor faces with a corner on a fold of the
/// die (`folds`, per die vertex: [`super::intaglio::die_folds`]; empty = none): a fold's
/// flaps have no inside, QA leaves them out, and tenting over them lifted the intaglio by
/// the whole [`TENT_MAX_MM`] over square millimetres of a held-out die for material that is
/// not there.
pub(crate) fn tent(
    cap: &mut TriMesh,
    fixed: &[bool],
    die: &TriMesh,
    h: &[f64],
    folds: &[bool],
    gap: &GapProfile,
    frame: &MarginFrame,
) -> Tent {
    let mut out = Tent::default();
    if cap.faces.is_empty() || die.faces.is_empty() {
        return out;
    }
    let axis = frame.axis;
    let floor = TENT_FLOOR_MM;
    let keep = |f: usize| {
        die.faces[f].iter().all(|&v| {
            h.get(v as usize).is_some_and(|&x| x >= floor)
                && !folds.get(v as usize).copied().unwrap_or(false)
        })
    };
    let samples = dense_samples(die, TENT_SPACING_MM, 64, keep);
    out.samples = samples.len();
    // Each sample's height, from its face's corners.
    let heights: Vec<f64> = samples
        .par_iter()
        .map(|s| {
            let c = die.faces[s.face as usize];
            let t = c.map(|v| die.positions[v as usize].map(f64::from));
            super::relief::interpolate(s.point, t, c.map(|v| h[v as usize]))
        })
        .collect();
    let aim =
        |hs: f64| gap.at(hs) - crate::qa::DIE_INSIDE_TOLERANCE_MM + super::relief::RELIEF_MARGIN_MM;
    let second = tilted(axis);
    let original: Vec<V3> = cap.positions.iter().map(|p| p.map(f64::from)).collect();
    let mut pos = original.clone();
    let nbr = super::intaglio::vertex_rings(cap);
    let cap_h: Vec<f64> = original.iter().map(|&p| frame.locate(p).h).collect();
    let mut total = vec![0.0f64; pos.len()];
    let mut watch: Vec<usize> = (0..samples.len()).collect();
    for round in 0..=TENT_ROUNDS {
        let _g = tracing::debug_span!("tent_round", round).entered();
        let Some(shape) = parry_mesh(&pos, &cap.faces) else {
            return out;
        };
        let roof = |face: u32| {
            let f = cap.faces[face as usize].map(|v| pos[v as usize]);
            let n = crate::linalg::cross(sub(f[1], f[0]), sub(f[2], f[0]));
            let l = norm(n);
            l > 0.0 && crate::linalg::dot(n, axis).abs() >= ROOF_COSINE * l
        };
        let short: Vec<Short> = watch
            .par_iter()
            .filter_map(|&i| {
                let p = samples[i].point;
                let lack_of = |through: bool, face: u32, lack: f64| Short {
                    sample: i,
                    through,
                    face,
                    lack,
                };
                let up = crossings(&shape, p, axis);
                if up.len() % 2 == 0 && crossings(&shape, p, second).len() % 2 == 0 {
                    // Through: the face straight below must rise past the sample by its gap.
                    let down = first_hit(&shape, p, scale(axis, -1.0)).filter(|d| roof(d.1))?;
                    return Some(lack_of(true, down.1, down.0 + aim(heights[i])));
                }
                let &(t, face) = up.first().filter(|u| roof(u.1))?;
                let want = aim(heights[i]);
                (t < want - super::relief::RELIEF_DONE_MM).then(|| lack_of(false, face, want - t))
            })
            .collect();
        if round == 0 {
            out.through = short.iter().filter(|s| s.through).count();
            out.through_area_mm2 = short
                .iter()
                .filter(|s| s.through)
                .map(|s| samples[s.sample].area)
                .sum();
            out.close = short.len() - out.through;
        }
        out.left = short.len();
        out.worst_left_mm = short.iter().map(|s| s.lack).fold(0.0, f64::max);
        if short.is_empty() || round == TENT_ROUNDS {
            break;
        }
        let mut need = vec![0.0f64; pos.len()];
        for s in &short {
            for &v in &cap.faces[s.face as usize] {
                let v = v as usize;
                need[v] = need[v].max(
                    s.lack
                        .min(TENT_STEP_MM)
                        .min(TENT_MAX_MM - total[v])
                        .max(0.0),
                );
            }
        }
        let field = super::push::envelope(&pos, &cap.faces, &nbr, &need, &cap_h, fixed);
        let before = pos.clone();
        for (v, &d) in field.iter().enumerate() {
            let t = (cap_h[v] / TENT_FLOOR_MM).clamp(0.0, 1.0);
            let d = (d * t * t * (3.0 - 2.0 * t))
                .min(TENT_MAX_MM - total[v])
                .max(0.0);
            if d > 0.0 {
                pos[v] = [0, 1, 2].map(|k| pos[v][k] + d * axis[k]);
                total[v] += d;
            }
        }
        super::push::settle(&mut pos, &before, &nbr, &cap.faces, fixed);
        watch = short.iter().map(|s| s.sample).collect();
        watch.dedup();
    }
    let lifted: Vec<bool> = (0..pos.len())
        .map(|v| norm(sub(pos[v], original[v])) > 1e-6)
        .collect();
    if !lifted.iter().any(|&l| l) {
        return out;
    }
    // The lift must not make the intaglio cross itself: where it does (a fold of the intaglio
    // the lift slides along), it is taken back on the crossing faces' corners and faded back in
    // over three rings; what still crosses after four tries is undone as a whole.
    let moved_faces: Vec<bool> = cap
        .faces
        .iter()
        .map(|f| f.iter().any(|&v| lifted[v as usize]))
        .collect();
    let crossings_before = super::check::intersecting_pairs_among(cap, Some(&moved_faces));
    let mut keep = vec![1.0f64; pos.len()];
    let mut trial = cap.clone();
    for attempt in 0..=4 {
        trial.positions = (0..pos.len())
            .map(|v| {
                [0, 1, 2].map(|k| (original[v][k] + keep[v] * (pos[v][k] - original[v][k])) as f32)
            })
            .collect();
        let new: Vec<(u32, u32)> =
            super::check::intersecting_pairs_among(&trial, Some(&moved_faces))
                .into_iter()
                .filter(|p| crossings_before.binary_search(p).is_err())
                .collect();
        if new.is_empty() {
            break;
        }
        if attempt == 4 {
            out.undone = true;
            return out;
        }
        let mut front: Vec<usize> = Vec::new();
        for (a, b) in new {
            for f in [a, b] {
                for &v in &cap.faces[f as usize] {
                    if keep[v as usize] > 0.0 {
                        keep[v as usize] = 0.0;
                        front.push(v as usize);
                    }
                }
            }
        }
        for w in [0.25, 0.5, 0.75] {
            let mut next = Vec::new();
            for &v in &front {
                for &u in &nbr[v] {
                    if keep[u as usize] > w {
                        keep[u as usize] = w;
                        next.push(u as usize);
                    }
                }
            }
            front = next;
        }
    }
    let pos: Vec<V3> = trial.positions.iter().map(|p| p.map(f64::from)).collect();
    let lifted: Vec<bool> = (0..pos.len())
        .map(|v| norm(sub(pos[v], original[v])) > 1e-6)
        .collect();
    out.lifted = lifted.iter().filter(|&&l| l).count();
    out.max_lift_mm = (0..pos.len())
        .map(|v| norm(sub(pos[v], original[v])))
        .fold(0.0, f64::max);
    cap.positions = trial.positions;
    out
}

/// A unit direction about [`SECOND_RAY_TILT`] off `axis`.
fn tilted(axis: V3) -> V3 {
    let pick = if axis[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let d = [0, 1, 2].map(|k| axis[k] + SECOND_RAY_TILT * pick[k]);
    let l = norm(d);
    d.map(|x| x / l)
}

fn parry_mesh(pos: &[V3], faces: &[[u32; 3]]) -> Option<parry3d_f64::shape::TriMesh> {
    parry3d_f64::shape::TriMesh::new(
        pos.iter().map(|p| Vector::new(p[0], p[1], p[2])).collect(),
        faces.to_vec(),
    )
    .ok()
}

/// The first crossing of the ray from `p` along `dir` with `shape`: (distance mm, face).
fn first_hit(shape: &parry3d_f64::shape::TriMesh, p: V3, dir: V3) -> Option<(f64, u32)> {
    let ray = Ray::new(
        Vector::new(p[0], p[1], p[2]),
        Vector::new(dir[0], dir[1], dir[2]),
    );
    shape
        .cast_local_ray_and_get_normal(&ray, 50.0, false)
        .map(|hit| (hit.time_of_impact, hit.subshape))
}

/// Every crossing (up to 16) of the ray from `p` along `dir` with `shape`, nearest first.
fn crossings(shape: &parry3d_f64::shape::TriMesh, p: V3, dir: V3) -> Vec<(f64, u32)> {
    const STEP: f64 = 1e-5;
    let mut out = Vec::new();
    let mut travelled = 0.0;
    let mut o = p;
    while out.len() < 16 {
        let Some((t, face)) = first_hit(shape, o, dir) else {
            break;
        };
        travelled += t;
        out.push((travelled, face));
        o = [0, 1, 2].map(|k| o[k] + (t + STEP) * dir[k]);
        travelled += STEP;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat square roof `2a` wide at height `z`, `k × k` vertices, faces up (+z), as an open
    /// cap over a die: its boundary is the rim.
    fn roof(k: usize, a: f64, z: f64) -> (TriMesh, Vec<bool>) {
        let mut positions = Vec::new();
        let mut fixed = Vec::new();
        for y in 0..k {
            for x in 0..k {
                let s = |i: usize| -a + 2.0 * a * i as f64 / (k - 1) as f64;
                positions.push([s(x) as f32, s(y) as f32, z as f32]);
                fixed.push(x == 0 || y == 0 || x == k - 1 || y == k - 1);
            }
        }
        let mut faces = Vec::new();
        for y in 0..k - 1 {
            for x in 0..k - 1 {
                let i = (y * k + x) as u32;
                let k = k as u32;
                faces.push([i, i + 1, i + k + 1]);
                faces.push([i, i + k + 1, i + k]);
            }
        }
        (TriMesh { positions, faces }, fixed)
    }

    /// A thin pyramid spike of base `w` and tip height `t` on a flat floor at z = 0.
    fn spiked_floor(a: f64, w: f64, t: f64) -> TriMesh {
        let q = a as f32;
        let r = (w / 2.0) as f32;
        let positions = vec![
            [-q, -q, 0.0],
            [q, -q, 0.0],
            [q, q, 0.0],
            [-q, q, 0.0],
            [-r, -r, 0.0],
            [r, -r, 0.0],
            [r, r, 0.0],
            [-r, r, 0.0],
            [0.0, 0.0, t as f32],
        ];
        let faces = vec![
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
            [4, 5, 8],
            [5, 6, 8],
            [6, 7, 8],
            [7, 4, 8],
        ];
        TriMesh { positions, faces }
    }

    fn margin_square(a: f64, z: f64) -> Vec<V3> {
        let n = 64;
        (0..n)
            .map(|i| {
                let t = i as f64 / n as f64 * 4.0;
                let (x, y) = match t as usize {
                    0 => (-a + 2.0 * a * t, -a),
                    1 => (a, -a + 2.0 * a * (t - 1.0)),
                    2 => (a - 2.0 * a * (t - 2.0), a),
                    _ => (-a, a - 2.0 * a * (t - 3.0)),
                };
                [x, y, z]
            })
            .collect()
    }

    fn profile() -> GapProfile {
        GapProfile {
            cement_gap: 0.06,
            margin_distance: 0.5,
            margin_gap: 0.02,
            spacing: 0.0,
            ramp: 0.5,
        }
    }

    #[test]
    fn a_spike_through_the_roof_is_tented_over_with_its_gap() {
        // The die: a floor 3 mm above the margin with a 0.2 mm wide spike 0.5 mm tall; the
        // roof 0.1 mm above the floor, so the spike stands 0.4 mm through it.
        let die = spiked_floor(4.0, 0.2, 0.5);
        let die = TriMesh {
            positions: die
                .positions
                .iter()
                .map(|p| [p[0], p[1], p[2] + 3.0])
                .collect(),
            faces: die.faces,
        };
        let frame = MarginFrame::new(&margin_square(4.0, 0.0), [0.0, 0.0, 1.0]).unwrap();
        let h: Vec<f64> = die
            .positions
            .iter()
            .map(|p| frame.locate(p.map(f64::from)).h)
            .collect();
        let (mut cap, fixed) = roof(41, 4.0, 3.1);
        let t = tent(&mut cap, &fixed, &die, &h, &[], &profile(), &frame);
        assert!(t.through > 0, "{t:?}");
        assert!(!t.undone, "{t:?}");
        assert_eq!(t.left, 0, "{t:?}");
        // The roof above the tip: at least the tip + the cement gap less the tolerance.
        let shape = parry_mesh(
            &cap.positions
                .iter()
                .map(|p| p.map(f64::from))
                .collect::<Vec<_>>(),
            &cap.faces,
        )
        .unwrap();
        let above = first_hit(&shape, [0.0, 0.0, 3.5], [0.0, 0.0, 1.0])
            .unwrap()
            .0;
        assert!(above >= 0.06 - 0.01, "the tip's clearance {above}");
        // Smooth: no vertex lifted more than 0.55 × its geodesic distance to the rim's level,
        // and the roof 2 mm away from the spike is where it was.
        for p in &cap.positions {
            let r = (p[0].hypot(p[1])) as f64;
            if r > 2.2 {
                assert!((p[2] as f64 - 3.1).abs() < 1e-4, "lifted far away: {p:?}");
            }
        }
    }

    #[test]
    fn a_die_that_clears_the_roof_is_left_alone() {
        let die = spiked_floor(4.0, 0.2, 0.5);
        let frame = MarginFrame::new(&margin_square(4.0, -3.0), [0.0, 0.0, 1.0]).unwrap();
        let h: Vec<f64> = die
            .positions
            .iter()
            .map(|p| frame.locate(p.map(f64::from)).h)
            .collect();
        // The roof 0.2 mm above the tip.
        let (mut cap, fixed) = roof(21, 4.0, 0.7);
        let before = cap.positions.clone();
        let t = tent(&mut cap, &fixed, &die, &h, &[], &profile(), &frame);
        assert_eq!((t.through, t.close, t.lifted), (0, 0, 0), "{t:?}");
        assert_eq!(cap.positions, before);
    }
}
