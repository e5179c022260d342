//! Anatomy of a crown in the tooth frame (`models-spec/metrics-v1.md` §6–7): mesio-distal and
//! bucco-lingual width, occlusal height and cusp-scale occlusal relief, on the crown's outer
//! surface only; and which faces of a solid crown are outer (not the intaglio).
//!
//! The relief fit is a 6 × 6 least-squares problem solved here by Householder QR (no linear
//! algebra dependency for one small solve; QR rather than normal equations for accuracy).

use std::collections::HashMap;

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;
use serde::{Deserialize, Serialize};

use crate::EmptyInput;

/// Defaults of the anatomy measures (spec §6–7).
pub mod defaults {
    /// Cell size of the occlusal height field, mm.
    pub const RELIEF_CELL_MM: f64 = 0.5;
    /// Share of the mesio-distal and bucco-lingual extents the occlusal core box spans.
    pub const RELIEF_CORE_FRACTION: f64 = 0.7;
    /// Fewer occupied cells than this: the relief is undefined.
    pub const RELIEF_MIN_CELLS: usize = 12;
    /// A face within this distance (mm) of the die whose normal faces the die is intaglio.
    pub const INTAGLIO_NEAR_MM: f64 = 1.0;
}

/// Not a tooth number.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("FDI {0}: not a tooth number (quadrant 1–8, position 1–8)")]
pub struct BadFdi(pub u32);

/// `+1` when the model frame's `+x` points mesially (FDI quadrants 1, 3, 5, 7), `−1` for 2, 4,
/// 6, 8 (spec §6; a right-handed, non-mirrored scan).
///
/// # Errors
/// [`BadFdi`] for a number that is not a tooth.
pub fn mesial_sign(fdi: u32) -> Result<f64, BadFdi> {
    let (q, p) = (fdi / 10, fdi % 10);
    if !(1..=8).contains(&q) || !(1..=8).contains(&p) {
        return Err(BadFdi(fdi));
    }
    Ok(if q % 2 == 1 { 1.0 } else { -1.0 })
}

/// The tooth frame (spec §6): origin and axes (mesial, lingual, occlusal) in the caller's frame;
/// `t_i = (R_i0 d_0 + R_i1 d_1) + R_i2 d_2` with `d = p − origin`, mm (no scale). For quadrants
/// 2 and 4 it is a mirror image of the model frame (no measure here uses orientation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ToothFrame {
    /// Origin, mm (the model frame's origin: the margin centroid).
    pub origin: [f64; 3],
    /// Rows: mesial, lingual, occlusal unit axes.
    pub rows: [[f64; 3]; 3],
}

impl ToothFrame {
    /// From the model frame (origin mm, rotation rows x, y, z) and the tooth's FDI number.
    ///
    /// # Errors
    /// [`BadFdi`].
    pub fn from_model_frame(
        origin: [f64; 3],
        rotation: [[f64; 3]; 3],
        fdi: u32,
    ) -> Result<ToothFrame, BadFdi> {
        let s = mesial_sign(fdi)?;
        let mut rows = rotation;
        rows[0] = rows[0].map(|v| s * v);
        Ok(ToothFrame { origin, rows })
    }

    /// A point into the tooth frame, mm.
    pub fn to_tooth(&self, p: [f64; 3]) -> [f64; 3] {
        let d = [
            p[0] - self.origin[0],
            p[1] - self.origin[1],
            p[2] - self.origin[2],
        ];
        self.rows.map(|r| (r[0] * d[0] + r[1] * d[1]) + r[2] * d[2])
    }
}

/// Spec §6: `true` for the faces of the crown's outer surface. A face is intaglio (`false`) when
/// the die point nearest to its centroid `g` is within `near_mm` and the face normal points at it
/// (`n · (q − g) > 0`). With no die points every face is outer. Coordinates: any right-handed
/// frame shared by `mesh` and `die`, mm.
pub fn outer_face_mask(mesh: &TriMesh, die: &[[f32; 3]], near_mm: f64) -> Vec<bool> {
    if die.is_empty() {
        return vec![true; mesh.faces.len()];
    }
    let index = PointIndex::new(die);
    mesh.faces
        .iter()
        .map(|f| {
            let t = f.map(|i| mesh.positions[i as usize].map(f64::from));
            let g = [0, 1, 2].map(|k| ((t[0][k] + t[1][k]) + t[2][k]) / 3.0);
            let e1 = [0, 1, 2].map(|k| t[1][k] - t[0][k]);
            let e2 = [0, 1, 2].map(|k| t[2][k] - t[0][k]);
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            // f32 k-d search, then the exact f64 nearest among a few candidates.
            let mut best: Option<(f64, [f64; 3])> = None;
            for (i, _) in index.knn(g.map(|v| v as f32), 4) {
                let q = die[i].map(f64::from);
                let d2 = ((q[0] - g[0]).powi(2) + (q[1] - g[1]).powi(2)) + (q[2] - g[2]).powi(2);
                if best.is_none_or(|(b, _)| d2 < b) {
                    best = Some((d2, q));
                }
            }
            let Some((d2, q)) = best else { return true };
            let facing = n[0] * (q[0] - g[0]) + n[1] * (q[1] - g[1]) + n[2] * (q[2] - g[2]) > 0.0;
            !(d2.sqrt() <= near_mm && facing)
        })
        .collect()
}

/// The vertices (ascending index, each once, f64) used by the faces where `mask` is true.
pub fn masked_vertices(mesh: &TriMesh, mask: &[bool]) -> Vec<[f64; 3]> {
    let mut used = vec![false; mesh.positions.len()];
    for (f, &m) in mesh.faces.iter().zip(mask) {
        if m {
            for &i in f {
                used[i as usize] = true;
            }
        }
    }
    mesh.positions
        .iter()
        .zip(&used)
        .filter(|(_, u)| **u)
        .map(|(p, _)| p.map(f64::from))
        .collect()
}

/// Parameters of [`anatomy`] (defaults in [`defaults`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnatomyParams {
    /// Height-field cell, mm.
    pub cell_mm: f64,
    /// Core box share of the extents, 0–1.
    pub core_fraction: f64,
    /// Minimum occupied cells for a relief value.
    pub min_cells: usize,
}

impl Default for AnatomyParams {
    fn default() -> Self {
        AnatomyParams {
            cell_mm: defaults::RELIEF_CELL_MM,
            core_fraction: defaults::RELIEF_CORE_FRACTION,
            min_cells: defaults::RELIEF_MIN_CELLS,
        }
    }
}

/// Widths, height and relief of a crown (spec §6–7), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Anatomy {
    /// Extent along the mesial axis, mm.
    pub md_width_mm: f64,
    /// Extent along the lingual axis, mm.
    pub bl_width_mm: f64,
    /// Highest point minus the mean margin height, mm.
    pub occlusal_height_mm: f64,
    /// RMS of the occlusal height field about its least-squares quadratic, mm (`None`: too few
    /// cells).
    pub relief_rms_mm: Option<f64>,
    /// Largest minus smallest residual of that fit, mm.
    pub relief_range_mm: Option<f64>,
    /// Occupied height-field cells.
    pub relief_cells: usize,
}

/// Spec §6–7 on outer-surface `points` and the `margin`, both in the tooth frame (mm).
///
/// # Errors
/// [`EmptyInput`] when either is empty.
pub fn anatomy(
    points: &[[f64; 3]],
    margin: &[[f64; 3]],
    params: &AnatomyParams,
) -> Result<Anatomy, EmptyInput> {
    if points.is_empty() {
        return Err(EmptyInput {
            what: "outer-surface points",
        });
    }
    if margin.is_empty() {
        return Err(EmptyInput { what: "margin" });
    }
    let ext = |k: usize| {
        points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            })
    };
    let (x0, x1) = ext(0);
    let (y0, y1) = ext(1);
    let (_, z1) = ext(2);
    let margin_z = margin.iter().map(|p| p[2]).sum::<f64>() / margin.len() as f64;
    let (xc, yc) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let a = 0.5 * params.core_fraction * (x1 - x0);
    let b = 0.5 * params.core_fraction * (y1 - y0);
    let mut best: HashMap<(i64, i64), usize> = HashMap::new();
    for (k, p) in points.iter().enumerate() {
        let (u, v) = (p[0] - xc, p[1] - yc);
        if u.abs() > a || v.abs() > b {
            continue;
        }
        let key = (
            ((u + a) / params.cell_mm).floor() as i64,
            ((v + b) / params.cell_mm).floor() as i64,
        );
        let e = best.entry(key).or_insert(k);
        if p[2] > points[*e][2] {
            *e = k;
        }
    }
    let cells = best.len();
    let (mut rms, mut range) = (None, None);
    if cells >= params.min_cells.max(6) {
        let mut idx: Vec<usize> = best.into_values().collect();
        idx.sort_unstable();
        let rows: Vec<[f64; 6]> = idx
            .iter()
            .map(|&k| {
                let (u, v) = (points[k][0] - xc, points[k][1] - yc);
                [1.0, u, v, u * u, u * v, v * v]
            })
            .collect();
        let z: Vec<f64> = idx.iter().map(|&k| points[k][2]).collect();
        if let Some(coef) = least_squares6(&rows, &z) {
            let r: Vec<f64> = rows
                .iter()
                .zip(&z)
                .map(|(row, zi)| zi - row.iter().zip(&coef).map(|(a, c)| a * c).sum::<f64>())
                .collect();
            let n = r.len() as f64;
            rms = Some((r.iter().map(|x| x * x).sum::<f64>() / n).sqrt());
            let (lo, hi) = r
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
                    (l.min(x), h.max(x))
                });
            range = Some(hi - lo);
        }
    }
    Ok(Anatomy {
        md_width_mm: x1 - x0,
        bl_width_mm: y1 - y0,
        occlusal_height_mm: z1 - margin_z,
        relief_rms_mm: rms,
        relief_range_mm: range,
        relief_cells: cells,
    })
}

/// Least squares `min |A c − z|` for `A` with 6 columns (Householder QR); `None` when rank
/// deficient.
#[allow(clippy::needless_range_loop)] // row/column index loops of a small dense matrix
fn least_squares6(a: &[[f64; 6]], z: &[f64]) -> Option<[f64; 6]> {
    let m = a.len();
    if m < 6 {
        return None;
    }
    let mut a: Vec<[f64; 6]> = a.to_vec();
    let mut z = z.to_vec();
    for j in 0..6 {
        let norm = (j..m).map(|i| a[i][j] * a[i][j]).sum::<f64>().sqrt();
        if norm < 1e-12 {
            return None;
        }
        let alpha = if a[j][j] > 0.0 { -norm } else { norm };
        let mut v: Vec<f64> = (j..m).map(|i| a[i][j]).collect();
        v[0] -= alpha;
        let vv: f64 = v.iter().map(|x| x * x).sum();
        if vv == 0.0 {
            continue;
        }
        for col in j..6 {
            let s: f64 = (j..m).map(|i| v[i - j] * a[i][col]).sum::<f64>() * 2.0 / vv;
            for i in j..m {
                a[i][col] -= s * v[i - j];
            }
        }
        let s: f64 = (j..m).map(|i| v[i - j] * z[i]).sum::<f64>() * 2.0 / vv;
        for i in j..m {
            z[i] -= s * v[i - j];
        }
    }
    let mut c = [0.0; 6];
    for j in (0..6).rev() {
        let s: f64 = (j + 1..6).map(|k| a[j][k] * c[k]).sum();
        c[j] = (z[j] - s) / a[j][j];
    }
    Some(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relief_of_a_quadratic_dome_is_zero_and_cusps_raise_it() {
        let mut pts = Vec::new();
        for i in 0..81 {
            for j in 0..65 {
                let x = -5.0 + i as f64 * 0.125;
                let y = -4.0 + j as f64 * 0.125;
                pts.push([x, y, 6.0 - 0.08 * x * x - 0.1 * y * y + 0.02 * x * y]);
            }
        }
        let margin = [[5.0, 0.0, 0.0], [0.0, 4.0, 0.0], [-5.0, 0.0, 0.0]];
        let a = anatomy(&pts, &margin, &AnatomyParams::default()).expect("points");
        assert!((a.md_width_mm - 10.0).abs() < 1e-12 && (a.bl_width_mm - 8.0).abs() < 1e-12);
        assert!((a.occlusal_height_mm - 6.0).abs() < 1e-12);
        assert!(a.relief_rms_mm.expect("cells") < 1e-9, "{a:?}");
        for p in &mut pts {
            p[2] += 0.5 * (2.0 * p[0]).cos() * (2.0 * p[1]).cos();
        }
        let b = anatomy(&pts, &margin, &AnatomyParams::default()).expect("points");
        assert!(b.relief_rms_mm.expect("cells") > 0.2, "{b:?}");
    }

    #[test]
    fn mesial_sign_by_quadrant() {
        assert_eq!(mesial_sign(16), Ok(1.0));
        assert_eq!(mesial_sign(26), Ok(-1.0));
        assert_eq!(mesial_sign(37), Ok(1.0));
        assert_eq!(mesial_sign(41), Ok(-1.0));
        assert!(mesial_sign(19).is_err() && mesial_sign(0).is_err() && mesial_sign(91).is_err());
    }
}
