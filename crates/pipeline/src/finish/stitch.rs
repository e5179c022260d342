//! Joining the outer rim and the intaglio rim with one triangle strip, both ordered by their
//! arc-length parameter along the margin line (a zipper: each step advances the rim whose next
//! vertex comes first along the line).

use super::FinishError;
use super::margin::MarginFrame;
use crate::linalg::V3;

/// Strip triangles between `outer` (a rim loop in the direction its faces traverse it) and
/// `inner` (the intaglio rim, in its faces' direction); indices are those of `outer_pos` /
/// `inner_pos` offset by `inner_base` for the inner ones.
pub(crate) fn zip(
    frame: &MarginFrame,
    outer: &[u32],
    outer_pos: &[V3],
    inner: &[u32],
    inner_pos: &[V3],
    inner_base: u32,
) -> Result<Vec<[u32; 3]>, FinishError> {
    let len = frame.length();
    let param = |p: V3| frame.locate(p).s;
    let so: Vec<f64> = outer
        .iter()
        .map(|&v| param(outer_pos[v as usize]))
        .collect();
    let si: Vec<f64> = inner
        .iter()
        .map(|&v| param(inner_pos[v as usize]))
        .collect();
    let wrapped = |d: f64| (d + 0.5 * len).rem_euclid(len) - 0.5 * len;
    let drift = |s: &[f64]| -> f64 {
        (0..s.len())
            .map(|k| wrapped(s[(k + 1) % s.len()] - s[k]))
            .sum()
    };
    let (d_outer, d_inner) = (drift(&so), drift(&si));
    // Each rim must run once around the margin.
    if (d_outer.abs() - len).abs() > 0.25 * len || (d_inner.abs() - len).abs() > 0.25 * len {
        return Err(FinishError::Stitch(format!(
            "a rim does not run once along the margin (outer {:.2} mm, intaglio {:.2} mm of {:.2} mm)",
            d_outer.abs(),
            d_inner.abs(),
            len
        )));
    }
    if d_outer.signum() == d_inner.signum() {
        return Err(FinishError::Stitch(
            "outer and intaglio rims run the same way along the margin (inconsistent orientation)"
                .into(),
        ));
    }
    // Parameter increasing along the outer loop's direction.
    let sign = d_outer.signum();
    let unwrap = |s: &[f64], start: f64| -> Vec<f64> {
        let mut out = Vec::with_capacity(s.len());
        let mut acc = start;
        out.push(acc);
        for k in 1..s.len() {
            acc += wrapped(sign * (s[k] - s[k - 1]));
            out.push(acc);
        }
        out
    };
    let uo = unwrap(&so, sign * so[0]);
    // The inner loop reversed so it runs the same way; start at the vertex nearest uo[0].
    let mut ji: Vec<u32> = inner.iter().rev().copied().collect();
    let mut sj: Vec<f64> = si.iter().rev().copied().collect();
    let k0 = (0..sj.len())
        .min_by(|&a, &b| {
            wrapped(sign * sj[a] - uo[0])
                .abs()
                .total_cmp(&wrapped(sign * sj[b] - uo[0]).abs())
        })
        .unwrap_or(0);
    ji.rotate_left(k0);
    sj.rotate_left(k0);
    let uj = unwrap(&sj, uo[0] + wrapped(sign * sj[0] - uo[0]));
    let (n, m) = (uo.len(), uj.len());
    let next_o = |i: usize| if i + 1 < n { uo[i + 1] } else { uo[0] + len };
    let next_j = |k: usize| if k + 1 < m { uj[k + 1] } else { uj[0] + len };
    let o = |i: usize| outer[i % n];
    let j = |k: usize| ji[k % m] + inner_base;
    let (mut i, mut k) = (0usize, 0usize);
    let mut tris = Vec::with_capacity(n + m);
    while i < n || k < m {
        let advance_outer = if i == n {
            false
        } else if k == m {
            true
        } else {
            next_o(i) <= next_j(k)
        };
        if advance_outer {
            tris.push([o(i), j(k), o(i + 1)]);
            i += 1;
        } else {
            tris.push([o(i), j(k), j(k + 1)]);
            k += 1;
        }
    }
    Ok(tris)
}
