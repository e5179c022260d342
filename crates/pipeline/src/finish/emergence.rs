//! The emergence strip: the outer surface's first [`STRIP_MM`] above the margin rebuilt as a
//! designed profile instead of the cut's fans of slivers.
//!
//! The trim leaves the outer surface's edge length (about 0.3 mm) down to the rim, in fans of
//! slivers from short rim edges to vertices up to 1 mm up the emergence; thickening then lifts
//! the collar and the next ring by their own shortfalls. On held-out v2 the first 0.25 mm of
//! the thickened crown came out about 4× as rough as before thickening, 0.25–0.5 mm about 2.5×,
//! while everything above 1 mm matched the model's shell (metrics-v1 §9). Smoothing those
//! vertices (`even_emergence`) could not fix it: an umbrella over slivers is no smoothing.
//!
//! So the thickened surface below [`STRIP_MM`] is cut away (exactly, along that height) and
//! rebuilt as a structured strip between the rim and the cut: one column per rim vertex, rows
//! every [`ROW_MM`], each column a cubic Hermite curve from its rim vertex (leaving along the
//! chord) to the cut at the same margin parameter (arriving along the surface above, so the
//! profile has no kink there). Where a column comes nearer the intaglio than the wall the band
//! asks (`min(min_thickness, 0.6 h)`), it bows out along the margin's outward normal by a bump
//! that keeps both ends and the tangent at the top (`t (1 − t)²` of the Hermite parameter,
//! peak at a third of the way up), the bows evened along the margin into the lowest smooth
//! profile over the columns' needs, at most [`BOW_MAX_MM`]. Where the intaglio stands outside
//! the rim over a lip of the die, that bow is what keeps the emergence off it (capping it at
//! 0.2 mm let the relief be taken back on 3 more held-out cases). Anything unexpected (the cut
//! is not one loop, it does not run once along the margin, the strip would not close) leaves
//! the surface as it was.
//!
//! Held-out v2, finished outer roughness over the shell's: median 1.38 → 1.14, ≤ 1.3× on
//! 7 → 21 of 24 cases; the strip costs about 18 ms a case.

use std::collections::HashMap;

use crownsmith_mesh::TriMesh;
use crownsmith_metrics::SurfaceIndex;

use super::cut::{boundary_loops_strict, cut_positive, largest_by_area};
use super::margin::MarginFrame;
use super::trim::Outer;
use crate::linalg::{V3, cross, dot, norm, scale, sub};

/// Height above the margin the strip covers at most, mm (less where the emergence band is
/// lower).
pub(crate) const STRIP_MM: f64 = 0.8;
/// Row spacing of the strip along its columns, mm (about; rows are even in the curve's
/// parameter).
const ROW_MM: f64 = 0.1;
/// Extra wall the bow aims for over the band's minimum, mm (the faces between the rows).
const WALL_SLACK_MM: f64 = 0.01;
/// Rounds of measuring the strip's wall and bowing the columns out.
const BOW_ROUNDS: usize = 4;
/// Longest step back along the margin a cut loop may take, mm.
const BACK_MM: f64 = 0.3;
/// Largest bow at the bump's peak, mm.
const BOW_MAX_MM: f64 = 0.5;
/// Share of the column (in the Hermite parameter) whose wall the bow covers.
const BOW_REACH: f64 = 0.75;
/// Columns on each side the margin's outward normal is evened over.
const BOW_SPREAD: usize = 3;
/// Smoothing steps of the columns' bows along the margin.
const BOW_EVEN_STEPS: usize = 30;

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn unit(a: V3) -> Option<V3> {
    let l = norm(a);
    (l > 1e-12).then(|| scale(a, 1.0 / l))
}

/// Why the strip was not built (debug logs).
#[derive(Debug)]
pub(crate) struct Skipped(pub &'static str);

/// What the strip did.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Strip {
    /// Columns (rim vertices) of the strip.
    pub columns: usize,
    /// Columns bowed out for the wall.
    pub bowed: usize,
    /// Largest bow at the bump's peak, mm.
    pub max_bow_mm: f64,
}

/// Rebuilds the emergence of `outer` (thickened, model-frame mm) below `height` mm (at most
/// [`STRIP_MM`]: the emergence band of the finish options, which the trim blended) as a
/// designed strip (see the module doc); `idx` indexes the intaglio. The rim keeps its vertices
/// and positions (new indices in the returned `Outer`).
pub(crate) fn rebuild(
    outer: &Outer,
    frame: &MarginFrame,
    idx: &SurfaceIndex,
    min_thickness: f64,
    height: f64,
) -> Result<(Outer, Strip), Skipped> {
    let height = height.min(STRIP_MM);
    if height < 2.0 * ROW_MM {
        return Err(Skipped("emergence band under two rows"));
    }
    let mesh = &outer.mesh;
    let len = frame.length();
    let wrapped = |d: f64| (d + 0.5 * len).rem_euclid(len) - 0.5 * len;
    let pos = |m: &TriMesh, v: u32| m.positions[v as usize].map(f64::from);

    // The rim's parameter, increasing along the rim's direction.
    let rim = &outer.rim;
    if rim.len() < 8 {
        return Err(Skipped("rim too short"));
    }
    let rim_pos: Vec<V3> = rim.iter().map(|&v| pos(mesh, v)).collect();
    let rim_s: Vec<f64> = rim_pos.iter().map(|&p| frame.locate(p).s).collect();
    let drift: f64 = (0..rim.len())
        .map(|k| wrapped(rim_s[(k + 1) % rim.len()] - rim_s[k]))
        .sum();
    if (drift.abs() - len).abs() > 0.05 * len {
        return Err(Skipped("the rim does not run once along the margin"));
    }
    let sign = drift.signum();
    let unwrap_from = |s: &[f64], start: f64| -> Option<Vec<f64>> {
        let mut u = Vec::with_capacity(s.len());
        let mut acc = start;
        u.push(acc);
        // Small steps back (the foot of a cut vertex over a concave stretch of the line) are
        // held at the furthest parameter so far; a long one means the loop is not a graph
        // over the line.
        let mut raw = start;
        for k in 1..s.len() {
            raw += wrapped(sign * (s[k] - s[k - 1]));
            if raw < acc - BACK_MM {
                return None;
            }
            acc = acc.max(raw);
            u.push(acc);
        }
        Some(u)
    };
    let rim_u = unwrap_from(&rim_s, sign * rim_s[0]).ok_or(Skipped("the rim runs back"))?;

    // The surface above the strip, cut exactly at its top.
    let h: Vec<f64> = mesh
        .positions
        .iter()
        .map(|p| frame.locate(p.map(f64::from)).h - height)
        .collect();
    let (piece, _) = cut_positive(mesh, &h, 0.02);
    let (upper, _) = largest_by_area(&piece);
    let loops = boundary_loops_strict(&upper).map_err(|_| Skipped("bow-tie on the cut"))?;
    if loops.len() != 1 {
        return Err(Skipped("the cut is not one loop"));
    }
    let top = &loops[0];
    let top_pos: Vec<V3> = top.iter().map(|&v| pos(&upper, v)).collect();
    let top_s: Vec<f64> = top_pos.iter().map(|&p| frame.locate(p).s).collect();
    // Start the cut loop at its vertex nearest the rim's first parameter, unwrapped from there.
    let start = (0..top.len())
        .min_by(|&a, &b| {
            wrapped(sign * top_s[a] - rim_u[0])
                .abs()
                .total_cmp(&wrapped(sign * top_s[b] - rim_u[0]).abs())
        })
        .unwrap_or(0);
    let order: Vec<usize> = (0..top.len()).map(|k| (start + k) % top.len()).collect();
    let s_ordered: Vec<f64> = order.iter().map(|&k| top_s[k]).collect();
    let u0 = rim_u[0] + wrapped(sign * s_ordered[0] - rim_u[0]);
    let mut top_u =
        unwrap_from(&s_ordered, u0).ok_or(Skipped("the cut runs back along the margin"))?;
    let raw_drift: f64 = (0..top.len())
        .map(|k| wrapped(sign * (s_ordered[(k + 1) % top.len()] - s_ordered[k])))
        .sum();
    let end = top_u[0] + len;
    if top_u[top.len() - 1] > end + BACK_MM {
        return Err(Skipped("the cut runs back along the margin at its start"));
    }
    for u in top_u.iter_mut() {
        *u = u.min(end);
    }
    if (raw_drift - len).abs() > 0.05 * len {
        return Err(Skipped("the cut does not run once along the margin"));
    }

    // Vertex normals of the surface above (area-weighted), for the direction down it at the cut.
    let mut vn = vec![[0.0f64; 3]; upper.positions.len()];
    for f in &upper.faces {
        let t = f.map(|v| pos(&upper, v));
        let n = cross(sub(t[1], t[0]), sub(t[2], t[0]));
        for &v in f {
            vn[v as usize] = add(vn[v as usize], n);
        }
    }
    // Per cut vertex (in `order`): position, and the unit direction up the surface across it.
    let m = order.len();
    let mut top_up = Vec::with_capacity(m);
    for k in 0..m {
        let (prev, next) = (order[(k + m - 1) % m], order[(k + 1) % m]);
        let tau = unit(sub(top_pos[next], top_pos[prev])).ok_or(Skipped("repeated cut vertex"))?;
        let n = unit(vn[top[order[k]] as usize]).ok_or(Skipped("cut vertex without normal"))?;
        let mut d = unit(cross(n, tau)).ok_or(Skipped("normal along the cut"))?;
        let up = frame.up_at(top_s[order[k]]);
        if dot(d, up) < 0.0 {
            d = scale(d, -1.0);
        }
        top_up.push(d);
    }
    // The cut point (and its direction up) at the parameter `u` (unwrapped like the rim's).
    let top_at = |u: f64| -> (V3, V3) {
        let u = top_u[0] + (u - top_u[0]).rem_euclid(len);
        let k = top_u.partition_point(|&x| x <= u).clamp(1, m) - 1;
        let (a, b) = (k, (k + 1) % m);
        let ub = if b == 0 { top_u[0] + len } else { top_u[b] };
        let t = if ub > top_u[a] {
            ((u - top_u[a]) / (ub - top_u[a])).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let p = add(
            scale(top_pos[order[a]], 1.0 - t),
            scale(top_pos[order[b]], t),
        );
        let d = add(scale(top_up[a], 1.0 - t), scale(top_up[b], t));
        (p, unit(d).unwrap_or(top_up[a]))
    };

    // The columns: Hermite curves from each rim vertex to the cut, bowed out along the
    // outward normal of the margin there.
    let n_rim = rim.len();
    let rows = ((height / ROW_MM).round() as usize).max(2);
    struct Column {
        r: V3,
        t: V3,
        m0: V3,
        m1: V3,
        out: V3,
    }
    let columns: Vec<Column> = (0..n_rim)
        .map(|i| {
            let r = rim_pos[i];
            let (t, d) = top_at(rim_u[i]);
            let chord = sub(t, r);
            let c = norm(chord).max(1e-6);
            let (_, _, out) = frame.locate_out(r);
            Column {
                r,
                t,
                m0: chord,
                m1: scale(d, c),
                out,
            }
        })
        .collect();
    // The margin's outward normal is constant along each of its segments: evened over the
    // neighbouring columns so the bow turns smoothly.
    let outs: Vec<V3> = (0..n_rim)
        .map(|i| {
            let mut o = [0.0; 3];
            for d in 0..=2 * BOW_SPREAD {
                o = add(o, columns[(i + n_rim + d - BOW_SPREAD) % n_rim].out);
            }
            unit(o).unwrap_or(columns[i].out)
        })
        .collect();
    let columns: Vec<Column> = columns
        .into_iter()
        .zip(outs)
        .map(|(c, out)| Column { out, ..c })
        .collect();
    let bump = |t: f64| t * (1.0 - t) * (1.0 - t);
    let at = |c: &Column, t: f64, bow: f64| -> V3 {
        let (t2, t3) = (t * t, t * t * t);
        let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
        let h10 = t3 - 2.0 * t2 + t;
        let h01 = -2.0 * t3 + 3.0 * t2;
        let h11 = t3 - t2;
        [0, 1, 2].map(|k| {
            h00 * c.r[k] + h10 * c.m0[k] + h01 * c.t[k] + h11 * c.m1[k] + bow * bump(t) * c.out[k]
        })
    };
    let wall = |p: V3| -> f64 {
        idx.closest_within(p, min_thickness + 0.5)
            .map_or(f64::INFINITY, |c| {
                if c.inside { c.distance } else { -c.distance }
            })
    };
    let mut bow = vec![0.0f64; n_rim];
    let mut strip = Strip {
        columns: n_rim,
        ..Strip::default()
    };
    if idx.is_signed() && min_thickness > 0.0 {
        use rayon::prelude::*;
        for _ in 0..BOW_ROUNDS {
            // Each column's bow that would cover its shortest row (the move gains on the wall by
            // about its own length: the bow runs along the outward normal, the wall mostly too).
            let need: Vec<f64> = (0..n_rim)
                .into_par_iter()
                .map(|i| {
                    let c = &columns[i];
                    // Up to three quarters of the way: above, the bump has no reach and the
                    // wall is that of the surface above (thickening's).
                    (1..=2 * rows - 1)
                        .map(|k| k as f64 / (2 * rows) as f64)
                        .filter(|&t| t <= BOW_REACH)
                        .map(|t| {
                            let p = at(c, t, bow[i]);
                            let hh = frame.locate(p).h.max(0.0);
                            let want = min_thickness.min(0.6 * hh) + WALL_SLACK_MM * (1.0 - t);
                            (want - wall(p)).max(0.0) / bump(t)
                        })
                        .fold(0.0, f64::max)
                })
                .collect();
            if need.iter().all(|&x| x <= 1e-4) {
                break;
            }
            // Evened along the margin: the lowest smooth profile over the columns' needs
            // (alternately a [1 2 1] smoothing and the needs as a floor).
            let cap = BOW_MAX_MM / bump(1.0 / 3.0);
            let floor: Vec<f64> = bow
                .iter()
                .zip(&need)
                .map(|(b, n)| (b + n).min(cap))
                .collect();
            let mut even = floor.clone();
            for _ in 0..BOW_EVEN_STEPS {
                even = (0..n_rim)
                    .map(|i| {
                        let (a, c) = (even[(i + n_rim - 1) % n_rim], even[(i + 1) % n_rim]);
                        (0.25 * (a + c) + 0.5 * even[i]).max(floor[i])
                    })
                    .collect();
            }
            bow = even;
        }
        strip.bowed = bow.iter().filter(|&&b| b > 0.0).count();
        strip.max_bow_mm = bow.iter().fold(0.0f64, |a, &b| a.max(b * bump(1.0 / 3.0)));
    }

    // The new surface: the part above, then the rim, then the strip's inner rows.
    let mut positions = upper.positions.clone();
    let rim_base = positions.len() as u32;
    positions.extend(rim_pos.iter().map(|p| p.map(|x| x as f32)));
    let row_base = positions.len() as u32;
    for r in 1..rows {
        let t = r as f64 / rows as f64;
        for (i, c) in columns.iter().enumerate() {
            positions.push(at(c, t, bow[i]).map(|x| x as f32));
        }
    }
    let vid = |r: usize, i: usize| -> u32 {
        let i = (i % n_rim) as u32;
        if r == 0 {
            rim_base + i
        } else {
            row_base + (r as u32 - 1) * n_rim as u32 + i
        }
    };
    let mut faces = upper.faces.clone();
    for r in 0..rows - 1 {
        for i in 0..n_rim {
            let (a, b, c, d) = (vid(r, i), vid(r, i + 1), vid(r + 1, i + 1), vid(r + 1, i));
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
    }
    // The last row to the cut loop: a zipper by parameter; the loop's edges are traversed
    // against the surface above's direction (it runs the rim's way).
    let last = rows - 1;
    let (mut i, mut j) = (0usize, 0usize);
    let u_top = |j: usize| if j < m { top_u[j] } else { top_u[j - m] + len };
    let u_row = |i: usize| {
        if i < n_rim {
            rim_u[i]
        } else {
            rim_u[i - n_rim] + len
        }
    };
    let top_v = |j: usize| top[order[j % m]];
    while i < n_rim || j < m {
        let advance_row = j >= m || (i < n_rim && u_row(i + 1) <= u_top(j + 1));
        if advance_row {
            faces.push([vid(last, i), vid(last, i + 1), top_v(j)]);
            i += 1;
        } else {
            faces.push([vid(last, i), top_v(j + 1), top_v(j)]);
            j += 1;
        }
    }
    let mut new = TriMesh { positions, faces };
    // The strip must continue the surface above: every edge used once each way.
    let mut count: HashMap<(u32, u32), i32> = HashMap::new();
    for f in &new.faces {
        for k in 0..3 {
            *count.entry((f[k], f[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    if count.values().any(|&c| c > 1) {
        return Err(Skipped("the strip runs against the surface above"));
    }
    let map = new.remove_unreferenced_vertices();
    let mut slot = vec![u32::MAX; map.iter().map(|&o| o as usize + 1).max().unwrap_or(0)];
    for (k, &o) in map.iter().enumerate() {
        slot[o as usize] = k as u32;
    }
    let rim_new: Vec<u32> = (0..n_rim as u32)
        .map(|i| slot[(rim_base + i) as usize])
        .collect();
    if rim_new.contains(&u32::MAX) {
        return Err(Skipped("a rim vertex was dropped"));
    }
    let boundary = boundary_loops_strict(&new).map_err(|_| Skipped("bow-tie in the strip"))?;
    if boundary.len() != 1 || boundary[0].len() != n_rim {
        return Err(Skipped("the strip left another opening"));
    }
    Ok((
        Outer {
            mesh: new,
            rim: rim_new,
        },
        strip,
    ))
}
