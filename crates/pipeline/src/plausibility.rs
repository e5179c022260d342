//! Stage 1, second half: do the inputs make a plausible crown case *together*? Each mesh can be
//! a valid file on its own and still be the wrong thing: random triangles, a "die" that is the
//! whole arch, an antagonist that is a copy of the master, a margin that is nowhere near the die,
//! or a scene so far from the origin that `f32` coordinates lose the precision a crown needs.
//!
//! Refusals are [`PipelineError::InvalidInput`] naming the field; milder findings come back as
//! warnings (they end up in the response's `warnings`). Every check is O(V + F) or works on a
//! bounded sample, so it cannot become the expensive part of a request.
//!
//! The thresholds are deliberately loose (several times away from anything a real scan or the
//! synthetic generator produces); each is a public constant with its reason.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;

use crate::{Case, Options, PipelineError};

/// Farthest a vertex may be from the origin, mm. `f32` has a 24-bit mantissa: at 2 m its step is
/// 0.12 µm, at 10⁷ mm (10 km) it is 1 mm — coarser than the 0.05–0.1 mm a margin needs.
pub const MAX_COORDINATE_MM: f64 = 2000.0;

/// Largest bounding-box side of a die, mm. A die is one prepared tooth (a molar is ~11 mm wide,
/// a die with its stem rarely above 25 mm); an arch is 40–70 mm.
pub const DIE_MAX_EXTENT_MM: f64 = 40.0;

/// A die at least this fraction of the master arch's size is the arch, not one tooth.
pub const DIE_MAX_SHARE_OF_ARCH: f64 = 0.6;

/// Median distance from the margin line to the die surface above which the margin is not on the
/// die, mm (a margin traced on the die is within a few tenths of a millimetre of its vertices).
pub const MARGIN_MAX_MEDIAN_DISTANCE_MM: f64 = 1.5;

/// Median edge length relative to the bounding-box diagonal above which a mesh is taken as random
/// triangles (a scan has edges of 0.05–1 mm on a 10–80 mm object: below 0.05).
pub const MAX_MEDIAN_EDGE_SHARE: f64 = 0.15;

/// Fewest triangles per referenced vertex (3F / V) of a connected surface: a closed surface has
/// ~6, an open scan 5–6; triangles that share no vertex have 1.
pub const MIN_FACES_PER_VERTEX: f64 = 2.0;

/// Median distance between antagonist and master vertices below which the antagonist is a copy
/// of the master, mm.
pub const MIN_ARCH_SEPARATION_MM: f64 = 0.01;

/// Occlusal distance (margin centroid to the nearest antagonist vertex) above which a warning
/// says the antagonist does not face the tooth, mm (a crown is 5–9 mm tall; in occlusion the
/// opposing cusps are within ~12 mm of the margin).
pub const MAX_OCCLUSAL_DISTANCE_MM: f64 = 20.0;

/// Vertices sampled for the distance checks (evenly strided), so that a 5 M-vertex scan costs no
/// more than a small one.
const SAMPLE: usize = 2048;

/// Expected mesio-distal width of the tooth with FDI number `fdi` (permanent dentition), mm;
/// `None` for 0 (unknown). Textbook means, used only for a warning.
pub fn expected_width_mm(fdi: u32) -> Option<f64> {
    let upper = fdi / 10 == 1 || fdi / 10 == 2;
    let w = match (upper, fdi % 10) {
        (true, 1) => 8.5,
        (true, 2) => 6.5,
        (true, 3) => 7.5,
        (true, 4 | 5) => 7.0,
        (true, 6) => 10.0,
        (true, 7) => 9.0,
        (true, 8) => 8.5,
        (false, 1) => 5.0,
        (false, 2) => 5.5,
        (false, 3) => 6.5,
        (false, 4 | 5) => 7.0,
        (false, 6) => 11.0,
        (false, 7) => 10.5,
        (false, 8) => 10.0,
        _ => return None,
    };
    (fdi != 0).then_some(w)
}

fn strided<T: Copy>(v: &[T], n: usize) -> Vec<T> {
    let step = v.len().div_ceil(n.max(1)).max(1);
    v.iter().step_by(step).copied().collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn largest_side(mesh: &TriMesh) -> f64 {
    mesh.aabb().map_or(0.0, |b| {
        let e = b.extent();
        e[0].max(e[1]).max(e[2])
    })
}

/// Refuses coordinates farther than [`MAX_COORDINATE_MM`] from the origin.
fn check_far(field: &str, mesh: &TriMesh) -> Result<(), PipelineError> {
    let lim = MAX_COORDINATE_MM as f32;
    if let Some((i, p)) = mesh
        .positions
        .iter()
        .enumerate()
        .find(|(_, p)| p.iter().any(|v| v.abs() > lim))
    {
        return Err(PipelineError::invalid(
            field,
            format!(
                "vertex {i} is at ({:.0}, {:.0}, {:.0}) mm, farther than {MAX_COORDINATE_MM} mm from the origin: 32-bit coordinates lose the precision a crown needs there; move the scene near the origin (all meshes and the margin by the same offset)",
                p[0], p[1], p[2]
            ),
        ));
    }
    Ok(())
}

/// Refuses meshes that are random or unconnected triangles rather than a scanned surface.
fn check_surface(field: &str, mesh: &TriMesh) -> Result<(), PipelineError> {
    if mesh.faces.is_empty() {
        return Ok(()); // a point cloud: nothing to judge here
    }
    let mut used = vec![false; mesh.positions.len()];
    for f in &mesh.faces {
        for &i in f {
            used[i as usize] = true;
        }
    }
    let referenced = used.iter().filter(|&&u| u).count().max(1);
    let per_vertex = 3.0 * mesh.faces.len() as f64 / referenced as f64;
    if mesh.faces.len() >= 16 && per_vertex < MIN_FACES_PER_VERTEX {
        return Err(PipelineError::invalid(
            field,
            format!(
                "its {} triangles share almost no vertices ({per_vertex:.2} triangle corners per vertex, a scanned surface has 5–6): this is a triangle soup, not a surface; export a connected (welded) mesh",
                mesh.faces.len()
            ),
        ));
    }
    let diag = mesh.aabb().map_or(0.0, |b| b.diagonal());
    let edges: Vec<f64> = strided(&mesh.faces, SAMPLE)
        .iter()
        .flat_map(|f| {
            let p = f.map(|i| mesh.positions[i as usize].map(f64::from));
            [(0, 1), (1, 2), (2, 0)].map(|(a, b)| crate::linalg::dist2(p[a], p[b]).sqrt())
        })
        .collect();
    let share = median(edges) / diag.max(f64::MIN_POSITIVE);
    if mesh.faces.len() >= 16 && share > MAX_MEDIAN_EDGE_SHARE {
        return Err(PipelineError::invalid(
            field,
            format!(
                "its triangles are as long as the mesh is wide (median edge {:.0}% of the bounding-box diagonal, a scan has under 5%): random or garbled triangles, not a scanned surface; re-export the mesh",
                100.0 * share
            ),
        ));
    }
    Ok(())
}

/// The cross-input checks of stage 1 (see the module docs); returns warnings.
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming the field; [`PipelineError::Cancelled`] or
/// [`PipelineError::DeadlineExceeded`] when `options` says stop.
pub fn check_case(case: &Case, options: &Options) -> Result<Vec<String>, PipelineError> {
    let mut warnings = Vec::new();
    for (field, mesh) in [
        ("master_arch", &case.master),
        ("antagonist_arch", &case.antagonist),
        ("die", &case.die),
    ] {
        check_far(field, mesh)?;
        check_surface(field, mesh)?;
        options.check("validate")?;
    }
    let lim = MAX_COORDINATE_MM;
    if let Some(i) = case
        .margin
        .iter()
        .position(|p| p.iter().any(|v| v.abs() > lim))
    {
        return Err(PipelineError::invalid(
            "margin_line",
            format!(
                "point {i} is farther than {lim} mm from the origin; move the scene near the origin"
            ),
        ));
    }

    // The die is one tooth, not the arch.
    let die_size = largest_side(&case.die);
    let arch_size = largest_side(&case.master);
    if die_size > DIE_MAX_EXTENT_MM || die_size > DIE_MAX_SHARE_OF_ARCH * arch_size {
        return Err(PipelineError::invalid(
            "die",
            format!(
                "is {die_size:.1} mm across and the master arch {arch_size:.1} mm: a die is the one prepared tooth (at most {DIE_MAX_EXTENT_MM} mm and under {:.0}% of the arch); send the die mesh, not the arch",
                100.0 * DIE_MAX_SHARE_OF_ARCH
            ),
        ));
    }

    // The margin lies on the die.
    let die_index = PointIndex::new(&case.die.positions);
    let margin_f32: Vec<[f32; 3]> = case.margin.iter().map(|p| p.map(|v| v as f32)).collect();
    let d = median(
        die_index
            .nearest_distances(&strided(&margin_f32, SAMPLE))
            .into_iter()
            .map(f64::from)
            .collect(),
    );
    let master_index = PointIndex::new(&case.master.positions);
    if d.is_nan() || d > MARGIN_MAX_MEDIAN_DISTANCE_MM {
        // Which of the two is misplaced: a margin that lies on the master arch is right, so the
        // die is elsewhere (another frame, another tooth).
        let on_master = median(
            master_index
                .nearest_distances(&strided(&margin_f32, SAMPLE))
                .into_iter()
                .map(f64::from)
                .collect(),
        );
        if on_master <= 2.0 * MARGIN_MAX_MEDIAN_DISTANCE_MM {
            return Err(PipelineError::invalid(
                "die",
                format!(
                    "is {d:.2} mm (median) from the margin line, which lies on the master arch: the die is not where the prepared tooth is; send the die in the scan frame of the arches, for the same tooth"
                ),
            ));
        }
        return Err(PipelineError::invalid(
            "margin_line",
            format!(
                "is not on the die: its points are {d:.2} mm (median) from the die surface, at most {MARGIN_MAX_MEDIAN_DISTANCE_MM} mm is expected; check that the margin line and the die are in the same frame and belong to the same tooth"
            ),
        ));
    }
    options.check("validate")?;

    // The antagonist is another arch, facing the tooth.
    let separation = median(
        master_index
            .nearest_distances(&strided(&case.antagonist.positions, SAMPLE))
            .into_iter()
            .map(f64::from)
            .collect(),
    );
    if separation < MIN_ARCH_SEPARATION_MM {
        return Err(PipelineError::invalid(
            "antagonist_arch",
            format!(
                "coincides with the master arch (median vertex distance {separation:.4} mm): send the scan of the opposing arch, in occlusion"
            ),
        ));
    }
    let n = case.margin.len() as f64;
    let c = case.margin.iter().fold([0.0f64; 3], |a, p| {
        [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
    });
    let occlusal = PointIndex::new(&case.antagonist.positions)
        .nearest(c.map(|v| v as f32))
        .map_or(f64::INFINITY, |(_, d)| f64::from(d));
    if occlusal > MAX_OCCLUSAL_DISTANCE_MM {
        warnings.push(format!(
            "the antagonist arch is {occlusal:.1} mm from the preparation (more than {MAX_OCCLUSAL_DISTANCE_MM} mm): it does not face this tooth in occlusion, so the crown's occlusal height and the occlusal QA are unreliable; send the arches in their bite position"
        ));
    }

    // The preparation's size against the tooth it is said to be.
    if let Some(w) = expected_width_mm(case.tooth_fdi) {
        let lo = case.margin.iter().fold([f64::INFINITY; 3], |a, p| {
            [a[0].min(p[0]), a[1].min(p[1]), a[2].min(p[2])]
        });
        let hi = case.margin.iter().fold([f64::NEG_INFINITY; 3], |a, p| {
            [a[0].max(p[0]), a[1].max(p[1]), a[2].max(p[2])]
        });
        let size = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
        if !(0.4 * w..=1.8 * w).contains(&size) {
            warnings.push(format!(
                "the margin line is {size:.1} mm across, but tooth {} is typically {w} mm wide: check tooth_fdi and the margin",
                case.tooth_fdi
            ));
        }
    }
    Ok(warnings)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widths_cover_every_fdi_tooth() {
        for q in 1..=4 {
            for t in 1..=8 {
                assert!(expected_width_mm(q * 10 + t).is_some());
            }
        }
        assert_eq!(expected_width_mm(0), None);
        assert_eq!(expected_width_mm(19), None);
    }
}
