//! The insertion (seating) axis chosen from the die when the request gives none.
//!
//! A crown is seated along one direction; wherever the die above the margin faces away from it
//! (an overhang, an undercut), the intaglio must be blocked out along it, and the blocked-out
//! wall stands farther from the die than the outer surface the model predicted — on a die whose
//! long axis leans away from the margin plane's normal (incisors and canines with a scalloped
//! margin) by 0.5 mm and more, so thickening and separation then fold the outer surface. A lab's
//! CAD picks the path of insertion with the least undercut; so does [`choose`]: among directions
//! within [`MAX_TILT_DEG`] of the margin plane's normal (model-frame z), the least
//! [`undercut_area`], the direction nearest the normal among those within a tolerance of it.

use crownsmith_mesh::TriMesh;

use super::margin::MarginFrame;
use crate::linalg::{V3, cross, dot, norm, scale, sub};

/// Largest tilt of a chosen axis from the margin plane's normal, degrees.
pub(crate) const MAX_TILT_DEG: f64 = 30.0;
/// Tilt steps of the search, degrees.
const TILT_STEP_DEG: f64 = 2.0;
/// Azimuth steps of the search, degrees.
const AZIMUTH_STEP_DEG: f64 = 10.0;
/// Die faces lower than this above the margin are not counted (the line's own chamfer), mm.
const ABOVE_MM: f64 = 0.05;
/// The normal is kept unless its undercut exceeds this, mm² (scan noise).
pub(crate) const KEEP_BELOW_MM2: f64 = 0.5;

/// The axis [`choose`] picked and the undercut along it and along the normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AxisChoice {
    /// Unit insertion direction, model frame.
    pub axis: V3,
    /// Tilt from the margin plane's normal, degrees.
    pub tilt_deg: f64,
    /// [`undercut_area`] along the margin plane's normal, mm².
    pub undercut_normal_mm2: f64,
    /// [`undercut_area`] along [`AxisChoice::axis`], mm².
    pub undercut_mm2: f64,
}

/// The die faces above the margin: (unit normal, area in mm²) of each face whose three vertices
/// lie more than [`ABOVE_MM`] above the margin line of `frame`.
fn faces_above(die: &TriMesh, frame: &MarginFrame) -> Vec<(V3, f64)> {
    let h: Vec<f64> = die
        .positions
        .iter()
        .map(|p| frame.locate(p.map(f64::from)).h)
        .collect();
    die.faces
        .iter()
        .filter(|f| f.iter().all(|&v| h[v as usize] > ABOVE_MM))
        .filter_map(|f| {
            let [a, b, c] = f.map(|i| die.positions[i as usize].map(f64::from));
            let n = cross(sub(b, a), sub(c, a));
            let l = norm(n);
            (l > 1e-12).then(|| (scale(n, 1.0 / l), 0.5 * l))
        })
        .collect()
}

/// The die's area above the margin that faces away from `axis` (weighted by how far it faces
/// away: Σ area · max(0, −n·axis)), mm². Zero for a die every wall of which can be seen from
/// above along `axis`. Faces are oriented outward (the die scan's convention).
pub(crate) fn undercut_area(faces: &[(V3, f64)], axis: V3) -> f64 {
    faces
        .iter()
        .map(|&(n, a)| a * (-dot(n, axis)).max(0.0))
        .sum()
}

/// Picks the insertion axis for `die` (model-frame mm, outward faces) above the margin of
/// `frame` (built about model z): the margin plane's normal unless its undercut is over
/// [`KEEP_BELOW_MM2`]; then the direction within [`MAX_TILT_DEG`] with the least undercut
/// (the smallest tilt among those within 0.1 mm² + 10 % of the least).
pub(crate) fn choose(die: &TriMesh, frame: &MarginFrame) -> AxisChoice {
    let faces = faces_above(die, frame);
    let z = [0.0, 0.0, 1.0];
    let u0 = undercut_area(&faces, z);
    let keep = AxisChoice {
        axis: z,
        tilt_deg: 0.0,
        undercut_normal_mm2: u0,
        undercut_mm2: u0,
    };
    if u0 <= KEEP_BELOW_MM2 {
        return keep;
    }
    let mut scored = vec![(0.0, z, u0)];
    let tilts = (MAX_TILT_DEG / TILT_STEP_DEG).round() as usize;
    let azimuths = (360.0 / AZIMUTH_STEP_DEG).round() as usize;
    for i in 1..=tilts {
        let t = (i as f64 * TILT_STEP_DEG).to_radians();
        for j in 0..azimuths {
            let p = (j as f64 * AZIMUTH_STEP_DEG).to_radians();
            let a = [t.sin() * p.cos(), t.sin() * p.sin(), t.cos()];
            scored.push((t.to_degrees(), a, undercut_area(&faces, a)));
        }
    }
    let least = scored.iter().map(|s| s.2).fold(f64::INFINITY, f64::min);
    let tol = 0.1 + 0.1 * least;
    scored
        .into_iter()
        .filter(|s| s.2 <= least + tol)
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.2.total_cmp(&b.2)))
        .map_or(keep, |(tilt, axis, u)| AxisChoice {
            axis,
            tilt_deg: tilt,
            undercut_normal_mm2: u0,
            undercut_mm2: u,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tapered stump (frustum, closed top) whose axis leans `lean_deg` toward +x, standing on
    /// a circular margin of radius 3 mm in z = 0; outward faces.
    fn stump(lean_deg: f64) -> (TriMesh, Vec<V3>) {
        let (n, rows) = (48usize, 12usize);
        let lean = lean_deg.to_radians().tan();
        let mut positions = Vec::new();
        for r in 0..=rows {
            let z = 4.0 * r as f64 / rows as f64;
            // 6° taper: the radius shrinks with height; the centre moves with the lean.
            let rad = 3.0 - z * 6f64.to_radians().tan();
            for k in 0..n {
                let a = std::f64::consts::TAU * k as f64 / n as f64;
                positions.push([
                    (z * lean + rad * a.cos()) as f32,
                    (rad * a.sin()) as f32,
                    z as f32,
                ]);
            }
        }
        positions.push([(4.0 * lean) as f32, 0.0, 4.0]);
        let top = (positions.len() - 1) as u32;
        let mut faces = Vec::new();
        for r in 0..rows {
            for k in 0..n {
                let (a, b) = ((r * n + k) as u32, (r * n + (k + 1) % n) as u32);
                let (c, d) = (a + n as u32, b + n as u32);
                faces.push([a, b, d]);
                faces.push([a, d, c]);
            }
        }
        for k in 0..n {
            let (a, b) = ((rows * n + k) as u32, (rows * n + (k + 1) % n) as u32);
            faces.push([a, b, top]);
        }
        let margin = (0..96)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 96.0;
                [3.0 * a.cos(), 3.0 * a.sin(), 0.0]
            })
            .collect();
        (TriMesh { positions, faces }, margin)
    }

    #[test]
    fn an_upright_die_keeps_the_margin_normal() {
        let (die, margin) = stump(0.0);
        let frame = MarginFrame::new(&margin, [0.0, 0.0, 1.0]).expect("frame");
        let c = choose(&die, &frame);
        assert_eq!(c.axis, [0.0, 0.0, 1.0]);
        assert!(c.undercut_normal_mm2 < 1e-9, "{c:?}");
    }

    #[test]
    fn a_leaning_die_gets_an_axis_along_its_lean() {
        let (die, margin) = stump(20.0);
        let frame = MarginFrame::new(&margin, [0.0, 0.0, 1.0]).expect("frame");
        let c = choose(&die, &frame);
        assert!(c.undercut_normal_mm2 > 2.0, "{c:?}");
        assert!(c.undercut_mm2 < 0.05 * c.undercut_normal_mm2, "{c:?}");
        // Toward +x, by the lean less the 6° taper (the least tilt that clears the wall).
        assert!(c.axis[0] > 0.0 && c.axis[1].abs() < 0.05, "{c:?}");
        assert!((12.0..=22.0).contains(&c.tilt_deg), "{c:?}");
    }
}
