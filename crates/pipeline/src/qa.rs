//! Stage 7, QA: margin fit, occlusal contact against the antagonist, proximal contacts against
//! the neighbours, mesh validity (all in model-frame mm; every measure is rigid-invariant).

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;
use crownsmith_metrics::{
    DistanceStats, MeshValidity, OcclusalClass, OcclusalReport, ProximalClass, SurfaceIndex,
    margin_fit, mesh_validity, min_signed_distance, occlusal_report,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adapt::Surroundings;
use crate::context::Frame;
use crate::finish::{Finished, SolidReport};
use crate::linalg::{V3, cross, norm, scale, sub};

/// Which neighbour, along the model frame's x axis (the arch direction at the tooth).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Side {
    /// −x.
    NegativeX,
    /// +x.
    PositiveX,
}

/// Crown vs one neighbour.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProximalReport {
    /// Which neighbour.
    pub side: Side,
    /// Minimum signed distance crown → neighbour, mm.
    pub min_signed_distance_mm: f64,
    /// Its class.
    pub class: ProximalClass,
}

/// QA settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QaOptions {
    /// Wall thickness below which a crown point counts as too thin, mm (default 0.5).
    pub min_thickness_mm: f64,
    /// Outer points nearer than this to the margin line are left out of the thickness (the
    /// crown thins to the margin by design), mm (default 1.0).
    pub thickness_margin_exclusion_mm: f64,
    /// Spacing of the area samples QA measures on (outer surface: contacts, penetration and
    /// wall; die: clearance under the intaglio), mm (default 0.1; 0.02–1): besides its corners,
    /// every face larger than this whose interior can hold the deepest point (or cross a level
    /// whose area share is reported) is sampled on a lattice this fine, so a check holds
    /// everywhere on the surface and not only at the vertices.
    pub sample_spacing_mm: f64,
}

impl Default for QaOptions {
    fn default() -> Self {
        QaOptions {
            min_thickness_mm: 0.5,
            thickness_margin_exclusion_mm: 1.0,
            sample_spacing_mm: DEFAULT_SAMPLE_SPACING_MM,
        }
    }
}

impl QaOptions {
    /// Checks ranges; the error names the field.
    ///
    /// # Errors
    /// `(field, reason)` for a value outside its range.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.min_thickness_mm.is_finite() && (0.0..=5.0).contains(&self.min_thickness_mm)) {
            return Err((
                "min_thickness_mm",
                format!("{} mm is not in 0–5 mm", self.min_thickness_mm),
            ));
        }
        let e = self.thickness_margin_exclusion_mm;
        if !(e.is_finite() && (0.0..=5.0).contains(&e)) {
            return Err((
                "thickness_margin_exclusion_mm",
                format!("{e} mm is not in 0–5 mm"),
            ));
        }
        let sp = self.sample_spacing_mm;
        if !(sp.is_finite() && (0.02..=1.0).contains(&sp)) {
            return Err(("sample_spacing_mm", format!("{sp} mm is not in 0.02–1 mm")));
        }
        Ok(())
    }
}

/// Default of [`QaOptions::sample_spacing_mm`], mm.
pub const DEFAULT_SAMPLE_SPACING_MM: f64 = 0.1;
/// Most samples one face gets (a sliver many spacings long is sampled more coarsely).
const MAX_SAMPLES_PER_FACE: usize = 400;
/// How far die material may stand inside the crown before QA calls it a seating problem, mm.
pub const DIE_INSIDE_TOLERANCE_MM: f64 = 0.01;

/// Clearance between the die and the crown over dense samples of the die above the margin:
/// the signed distance of each die sample to the crown solid (positive = outside the material,
/// in the cement space), against the gap the options ask for at its height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DieClearance {
    /// Smallest clearance, mm (negative = that much die inside the crown material: the crown
    /// would not seat).
    pub min_mm: f64,
    /// Where: the die sample, model-frame mm (origin at the margin centroid).
    pub min_location_model_mm: [f64; 3],
    /// Its height above the margin line, mm.
    pub min_height_mm: f64,
    /// Median clearance over the die's faces reaching above the margin, mm (the cement space;
    /// the margin gap's band lowers it a little).
    pub median_mm: f64,
    /// Share of the die's area (above the margin) lying more than
    /// [`DIE_INSIDE_TOLERANCE_MM`] inside the material, 0–1.
    pub share_inside: f64,
    /// Share of the die's area with less clearance than asked for, 0–1: below the cement gap
    /// (+ spacing) − [`DIE_INSIDE_TOLERANCE_MM`] above the margin distance, below
    /// −[`DIE_INSIDE_TOLERANCE_MM`] within it.
    pub share_below_required: f64,
    /// Die area measured (above the margin), mm².
    pub area_mm2: f64,
    /// Die samples measured.
    pub count: usize,
    /// Spacing of the die samples, mm: [`QaOptions::sample_spacing_mm`], or half the
    /// intaglio's median edge where that is coarser.
    pub spacing_mm: f64,
    /// Die area above the margin left out because the die crosses itself there (a fold of the
    /// scan: faces that cross another and their neighbours, [`Finished::die_folds`]), mm²:
    /// the die has no inside there, so no clearance can be told.
    #[serde(default)]
    pub folded_area_mm2: f64,
    /// Smallest clearance over that folded area, measured apart on the same dense samples
    /// (the closed solid's ray parity needs no inside of the die), mm; `None` without folds.
    /// Negative: the fold — a fin of the scan or real die — stands that deep in the material.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub folded_min_mm: Option<f64>,
}

/// Whether the preparation leaves room for the material under the antagonist (issue 23 part 4,
/// what exocad calls "insufficient reduction"): over dense samples of the die above the margin
/// (its folds included), the signed distance to the antagonist against
/// the room a crown needs there — the gap profile's clearance plus the minimum wall. Where the
/// die comes closer than that, no crown can both keep its wall and stay out of the bite: QA
/// says where and by how much, and adaptation's conflict (a contact kept high at the minimum
/// wall) is the preparation's, not the design's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PreparationReport {
    /// Room asked for above the margin distance: cement gap + spacing + minimum wall, mm.
    pub required_mm: f64,
    /// Smallest room found (die → antagonist, negative = the die inside the antagonist), mm;
    /// `None` where the antagonist is farther than the room asked for + [`PREPARATION_REACH_MM`]
    /// from every die sample.
    pub min_room_mm: Option<f64>,
    /// Die area above the margin with less room than asked for, mm² (0: the reduction is
    /// sufficient for the material).
    pub short_area_mm2: f64,
    /// Largest shortfall, mm (0 when none): how much more the die should be reduced there.
    pub deepest_short_mm: f64,
    /// Where: the die sample, model-frame mm (origin at the margin centroid).
    pub deepest_location_model_mm: [f64; 3],
    /// Its height above the margin line, mm.
    pub deepest_height_mm: f64,
}

/// How much farther than the room asked for the antagonist is searched from each die sample, mm.
pub const PREPARATION_REACH_MM: f64 = 0.3;

/// The clearance the options ask for between die and crown at height `h` mm above the margin,
/// less the tolerance: cement gap + spacing − 0.01 above the margin distance, −0.01 within it.
pub fn required_clearance_mm(finish: &crate::FinishOptions, h: f64) -> f64 {
    if h >= finish.margin_distance_mm + RAMP_MM {
        finish.cement_gap_mm + finish.spacing_mm - DIE_INSIDE_TOLERANCE_MM
    } else {
        -DIE_INSIDE_TOLERANCE_MM
    }
}

/// Width of the gap profile's step from margin gap to cement gap, mm (finishing's ramp).
const RAMP_MM: f64 = 0.2;

/// Wall thickness, outer surface → intaglio, over the outer surface away from the margin
/// (vertices and dense area samples).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThicknessReport {
    /// Thinnest wall, mm (negative = the outer surface dips behind the intaglio).
    pub min_mm: f64,
    /// Where it is: the outer vertex, model-frame mm (origin at the margin centroid).
    pub min_location_model_mm: [f64; 3],
    /// Median thickness, mm.
    pub median_mm: f64,
    /// Share of the measured outer surface's area thinner than the minimum, 0–1.
    pub share_below_min: f64,
    /// The minimum used, mm.
    pub min_allowed_mm: f64,
    /// Points measured (vertices and area samples).
    pub count: usize,
}

/// The QA report of one crown.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Qa {
    /// Rim vs given margin, mm (`None` when the crown has no rim).
    pub margin_fit: Option<DistanceStats>,
    /// Crown vs antagonist (`None` when the antagonist has no triangles near the crown).
    pub occlusal: Option<OcclusalReport>,
    /// One per neighbour found.
    pub proximal: Vec<ProximalReport>,
    /// Mesh validity of the returned crown.
    pub mesh: MeshValidity,
    /// Solid checks of the returned crown (vertex-manifoldness, self-intersections, …);
    /// `None` for an outer shell.
    pub solid: Option<SolidReport>,
    /// Wall thickness (`None` for an outer shell or when no outer vertex is far enough from
    /// the margin).
    pub thickness: Option<ThicknessReport>,
    /// Intaglio → die distance over intaglio vertices, mm (`None` for an outer shell or a die
    /// without triangles).
    pub intaglio_gap: Option<DistanceStats>,
    /// Die → crown clearance over dense samples of the die above the margin (`None` for an
    /// outer shell or a die without triangles above the margin).
    pub die_clearance: Option<DieClearance>,
    /// Roughness of the returned outer surface against the model's outer shell before
    /// finishing (metrics-v1 §9); `None` where either has too few faces.
    #[serde(default)]
    pub outer_roughness: Option<Roughness>,
    /// Room the preparation leaves for the material under the antagonist (`None` without an
    /// antagonist with faces near the die, or without die faces above the margin).
    #[serde(default)]
    pub preparation: Option<PreparationReport>,
}

/// How crumpled the outer surface is (metrics-v1 §9: the area-weighted mean angle between a
/// face's normal and the mean normal of the 40 area samples around it, about 0.3 mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Roughness {
    /// The returned crown's outer surface (after finishing and adaptation), degrees.
    pub finished_deg: f64,
    /// The model's outer shell, trimmed at the margin, before thickening, separation and
    /// adaptation moved it, degrees.
    pub shell_deg: f64,
    /// `finished_deg / shell_deg` (issue 23 asks for ≤ [`ROUGHNESS_RATIO_MAX`]).
    pub ratio: f64,
}

/// The roughness ratio above which QA warns that finishing crumpled the anatomy.
pub const ROUGHNESS_RATIO_MAX: f64 = 1.3;

/// The part of `mesh` within `radius` mm of the frame origin, in model-frame mm (faces whose
/// three vertices are inside).
pub fn local_crop(mesh: &TriMesh, frame: &Frame, radius: f64) -> TriMesh {
    let r2 = radius * radius;
    let mut map = vec![u32::MAX; mesh.positions.len()];
    let mut positions = Vec::new();
    for (i, p) in mesh.positions.iter().enumerate() {
        let q = frame.to_local_mm(p.map(f64::from));
        if q[0] * q[0] + q[1] * q[1] + q[2] * q[2] <= r2 {
            map[i] = positions.len() as u32;
            positions.push(q.map(|v| v as f32));
        }
    }
    let faces = mesh
        .faces
        .iter()
        .filter_map(|f| {
            let g = f.map(|i| map[i as usize]);
            g.iter().all(|&i| i != u32::MAX).then_some(g)
        })
        .collect();
    TriMesh { positions, faces }
}

/// The neighbours of the tooth in the master crop, by side (model-frame mm): master triangles
/// away from the die (> 1 mm from every die vertex), above the gingiva (centroid z > 0.5 mm
/// above the margin plane), beside the tooth along the arch (|x| > 2 mm), split by the sign of
/// x; a side with fewer than 10 such triangles has no neighbour. A point-cloud master gives
/// unsigned indices (see [`SurfaceIndex::is_signed`]). Each index knows its way out (∓x, toward
/// the crown; metrics-v1 §4.3).
pub(crate) fn neighbours(master: &TriMesh, die: &TriMesh) -> Vec<(Side, SurfaceIndex)> {
    let _g = tracing::debug_span!("neighbours").entered();
    let die_index = PointIndex::new(&die.positions);
    let centroid = |f: &[u32; 3]| -> V3 {
        let p = f.map(|i| master.positions[i as usize].map(f64::from));
        [
            (p[0][0] + p[1][0] + p[2][0]) / 3.0,
            (p[0][1] + p[1][1] + p[2][1]) / 3.0,
            (p[0][2] + p[1][2] + p[2][2]) / 3.0,
        ]
    };
    // Side of each master face: Some(true) = +x neighbour, Some(false) = −x, None = not a
    // neighbour. Computed once (one nearest-die query per face).
    // Only a centroid within 1 mm of the die's box can be within 1 mm of a die vertex.
    let near_box = crownsmith_mesh::Aabb::from_points(&die.positions).map(|b| {
        let lo = b.min.map(|v| v - 1.0);
        let hi = b.max.map(|v| v + 1.0);
        move |c: &V3| (0..3).all(|k| c[k] >= lo[k] && c[k] <= hi[k])
    });
    let side_of: Vec<Option<bool>> = master
        .faces
        .par_iter()
        .map(|f| {
            let c = centroid(f);
            if c[2] <= 0.5 || c[0].abs() <= 2.0 {
                return None;
            }
            let far_from_die = !near_box.as_ref().is_some_and(|inside| inside(&c))
                || die_index
                    .nearest(c.map(|v| v as f32))
                    .is_none_or(|(_, d)| f64::from(d) > 1.0);
            far_from_die.then_some(c[0] > 0.0)
        })
        .collect();
    // Out of the neighbour on the +x side is −x (toward the crown), and vice versa.
    let side = |side: Side, positive: bool| {
        let out = if positive { -1.0 } else { 1.0 };
        let surf = SurfaceIndex::new(master, |fi| side_of[fi] == Some(positive))
            .with_way_out([out, 0.0, 0.0]);
        (surf.len() >= 10).then_some((side, surf))
    };
    let (negative, positive) = rayon::join(
        || side(Side::NegativeX, false),
        || side(Side::PositiveX, true),
    );
    negative.into_iter().chain(positive).collect()
}

/// The antagonist crop (from [`local_crop`]) indexed for distance queries; `None` when it has
/// nothing near the crown. Its way out is −z (metrics-v1 §4.3).
pub(crate) fn antagonist_index(antagonist: &TriMesh) -> Option<SurfaceIndex> {
    // The antagonist is above the crown (model frame): −z leads out of it.
    let ant = SurfaceIndex::new(antagonist, |_| true).with_way_out([0.0, 0.0, -1.0]);
    (!ant.is_empty()).then_some(ant)
}

/// A value measured on a surface: at a sample point standing for `area` mm² of it.
#[derive(Debug, Clone, Copy)]
struct Measured {
    value: f64,
    point: V3,
    area: f64,
}

/// `value` measured everywhere on the `keep` faces of `mesh` (mm): at every vertex, and on a
/// lattice of `spacing` mm over each face whose interior can matter. A value that is
/// 1-Lipschitz on the surface (a distance to another surface) differs from the nearest corner's
/// by at most the face's longest edge, so a face is sampled only where its interior can hold the
/// minimum (its lowest corner less its longest edge reaches the lowest vertex value) or can cross
/// one of the `levels` the caller counts area against (the level lies within its corner range
/// widened by the longest edge), and only when it is larger than the lattice (a face within
/// `spacing` has its corners that near every point of it). Every other face stands as one entry:
/// its area at its centroid's value interpolated from its corners (the smallest corner's when one
/// has none). The minimum is then exact to the lattice, and so is the share of area below each
/// level. Corner entries carry no area. A `None` value (nothing within
/// reach) is left out at a sample and reads +∞ at a corner.
fn measure_dense(
    mesh: &TriMesh,
    keep: impl Fn(usize) -> bool + Sync + Send,
    levels: &[f64],
    spacing: f64,
    value: impl Fn(V3) -> Option<f64> + Sync,
) -> Vec<Measured> {
    let kept: Vec<bool> = (0..mesh.faces.len()).into_par_iter().map(&keep).collect();
    let mut used = vec![false; mesh.positions.len()];
    for (f, _) in mesh.faces.iter().zip(&kept).filter(|(_, k)| **k) {
        for &v in f {
            used[v as usize] = true;
        }
    }
    let at_vertex: Vec<Option<f64>> = mesh
        .positions
        .par_iter()
        .zip(&used)
        .map(|(p, &u)| if u { value(p.map(f64::from)) } else { None })
        .collect();
    let corner = |v: u32| at_vertex[v as usize].unwrap_or(f64::INFINITY);
    let floor = at_vertex
        .iter()
        .zip(&used)
        .filter_map(|(v, &u)| v.filter(|_| u))
        .fold(f64::INFINITY, f64::min);
    let mut near = vec![false; mesh.faces.len()];
    let mut out: Vec<Measured> = Vec::new();
    for (fi, f) in mesh.faces.iter().enumerate() {
        if !kept[fi] {
            continue;
        }
        let t = mesh.triangle(fi);
        let longest = (0..3)
            .map(|k| norm(sub(t[(k + 1) % 3], t[k])))
            .fold(0.0f64, f64::max);
        let lowest = f.iter().map(|&v| corner(v)).fold(f64::INFINITY, f64::min);
        let highest = f
            .iter()
            .map(|&v| corner(v))
            .fold(f64::NEG_INFINITY, f64::max);
        let matters = lowest - longest <= floor
            || levels
                .iter()
                .any(|&l| lowest - longest <= l && l <= highest + longest);
        if matters && longest > spacing {
            near[fi] = true;
        } else {
            // The face's value where it stands for its area: its centroid's, interpolated
            // (its corners, with no area, carry the extremes).
            let mean = f.iter().map(|&v| corner(v)).sum::<f64>() / 3.0;
            out.push(Measured {
                value: if mean.is_finite() { mean } else { lowest },
                point: scale([0, 1, 2].map(|k| t[0][k] + t[1][k] + t[2][k]), 1.0 / 3.0),
                area: 0.5 * norm(cross(sub(t[1], t[0]), sub(t[2], t[0]))),
            });
        }
    }
    for (v, val) in at_vertex.iter().enumerate() {
        if let (true, Some(x)) = (used[v], val) {
            out.push(Measured {
                value: *x,
                point: mesh.positions[v].map(f64::from),
                area: 0.0,
            });
        }
    }
    let samples =
        crownsmith_mesh::sample::dense_samples(mesh, spacing, MAX_SAMPLES_PER_FACE, |f| near[f]);
    out.par_extend(samples.par_iter().filter(|s| s.area > 0.0).filter_map(|s| {
        value(s.point).map(|x| Measured {
            value: x,
            point: s.point,
            area: s.area,
        })
    }));
    out
}

/// The smallest value and where it is.
fn lowest(m: &[Measured]) -> Option<Measured> {
    m.iter().copied().min_by(|a, b| a.value.total_cmp(&b.value))
}

/// Share of the measured area with a value below `level`, 0–1 (0 when nothing has area).
fn area_share_below(m: &[Measured], level: impl Fn(&Measured) -> f64) -> f64 {
    let total: f64 = m.iter().map(|x| x.area).sum();
    if total <= 0.0 {
        return 0.0;
    }
    // `+ 0.0`: an empty sum of f64 is −0.0, which reports as "-0.00 %".
    m.iter()
        .filter(|x| x.value < level(x))
        .map(|x| x.area)
        .sum::<f64>()
        / total
        + 0.0
}

/// Computes the QA report. `margin` is the resampled margin in model-frame mm; `around` holds
/// the antagonist and neighbours of the master crop (`master_is_cloud`: the master arch came as
/// a point cloud), `die` the die crop from [`local_crop`]; `finish` the options the crown was
/// finished with (the clearance asked for under the intaglio).
///
/// Contacts, penetration and wall thickness are measured over the whole outer surface (every
/// vertex and a lattice of [`QaOptions::sample_spacing_mm`] over every face that can come
/// within reach, see `measure_dense`), the die clearance over the whole die above the margin:
/// a class is the class of the deepest point anywhere on the crown, not of its vertices.
pub(crate) fn assess(
    finished: &Finished,
    margin: &[V3],
    around: &Surroundings,
    master_is_cloud: bool,
    die: &TriMesh,
    options: &QaOptions,
    finish: &crate::FinishOptions,
) -> (Qa, Vec<String>) {
    let mut warnings = Vec::new();
    let spacing = options.sample_spacing_mm;
    let outer = &finished.outer_surface;
    let fit = margin_fit(&finished.rim, margin).ok();
    let occlusal_span = tracing::info_span!("qa_occlusal").entered();
    let occlusal = around
        .antagonist
        .as_ref()
        .and_then(|ant| occlusal_dense(outer, &finished.outer, ant, spacing));
    match (&occlusal, &around.antagonist) {
        (None, _) => {
            warnings.push("antagonist has nothing near the crown: occlusal QA skipped".into())
        }
        (Some(_), Some(ant)) if !ant.is_signed() => {
            // metrics-v1 §4: a point cloud gives unsigned distances; penetration cannot be seen.
            warnings.push(
                "antagonist is a point cloud (no faces): occlusal distances are unsigned, penetration cannot be measured; supply a meshed antagonist scan"
                    .into(),
            );
        }
        _ => {}
    }
    if let Some((o, at)) = &occlusal
        && o.penetration
    {
        // Inside answers deeper than metrics-v1's sign trust (scans are open surfaces) are not
        // taken: a depth at that bound is a lower bound.
        let at_least = if o.penetration_depth_mm >= crownsmith_metrics::tol::SIGN_TRUST_MM - 1e-3 {
            "at least "
        } else {
            ""
        };
        warnings.push(format!(
            "crown penetrates the antagonist by {at_least}{:.3} mm (deepest at model-frame {:.2?}): adjust the occlusal surface",
            o.penetration_depth_mm, at
        ));
    }
    let occlusal = occlusal.map(|(o, _)| o);
    drop(occlusal_span);
    let proximal_span = tracing::info_span!("qa_proximal").entered();
    let mut proximal = Vec::new();
    if master_is_cloud {
        warnings.push(
            "master arch is a point cloud: proximal distances are unsigned (faces are needed for contacts); send it as a mesh"
                .into(),
        );
    }
    for (side, surf) in &around.neighbours {
        let positive = *side == Side::PositiveX;
        // The crown's half on this side (by face centroid), margin to cusp tip.
        let on_side = |fi: usize| {
            let t = outer.triangle(fi);
            (t[0][0] + t[1][0] + t[2][0] > 0.0) == positive
        };
        // Only the minimum matters here (the class).
        let m = measure_dense(outer, on_side, &[], spacing, |p| {
            surf.signed_distance_within(p, crownsmith_metrics::tol::SIGN_TRUST_MM)
        });
        let d = match lowest(&m).filter(|x| x.value.is_finite()) {
            Some(x) => x,
            None => {
                // Nothing within reach of the signed search: the exact minimum over vertices.
                let pts: Vec<V3> = finished
                    .outer
                    .iter()
                    .copied()
                    .filter(|p| (p[0] > 0.0) == positive)
                    .collect();
                let d = min_signed_distance(&pts, surf);
                if !d.is_finite() {
                    continue;
                }
                Measured {
                    value: d,
                    point: [0.0; 3],
                    area: 0.0,
                }
            }
        };
        let class = ProximalClass::of(d.value);
        match class {
            ProximalClass::Open => warnings.push(format!(
                "no proximal contact on the {side:?} side (gap {:.3} mm)",
                d.value
            )),
            ProximalClass::Heavy => {
                let h = crate::finish::margin::MarginFrame::new(margin, [0.0, 0.0, 1.0])
                    .map_or(f64::NAN, |f| f.locate(d.point).h);
                warnings.push(format!(
                    "the crown reaches {:.3} mm into the {side:?} neighbour ({h:.2} mm above the margin, model-frame {:.2?}): it would bind there on insertion",
                    -d.value, d.point
                ));
            }
            ProximalClass::Optimal => {}
        }
        proximal.push(ProximalReport {
            side: *side,
            min_signed_distance_mm: d.value,
            class,
        });
    }
    drop(proximal_span);
    let thickness = {
        let _g = tracing::info_span!("qa_thickness").entered();
        finished
            .intaglio_surface
            .as_ref()
            .and_then(|inner| thickness(finished, inner, margin, options))
    };
    if let Some(t) = &thickness
        && t.share_below_min > 0.0
    {
        warnings.push(format!(
            "wall thinner than {:.2} mm on {:.1} % of the crown (min {:.3} mm at model-frame {:.2?})",
            t.min_allowed_mm,
            100.0 * t.share_below_min,
            t.min_mm,
            t.min_location_model_mm
        ));
    }
    let intaglio_gap = finished.intaglio_surface.as_ref().and_then(|inner| {
        let _g = tracing::info_span!("qa_gap").entered();
        // The die from 1 mm below the margin up, on a grid (`Finished::die_index`, built by
        // finishing); an intaglio vertex with no die face within 1 mm of it is measured on the
        // whole die crop. A point-cloud die has no side: no signed gap.
        let d = finished.die_index.as_ref()?;
        let signed = |c: crownsmith_metrics::Closest| {
            if c.inside { -c.distance } else { c.distance }
        };
        let whole = std::sync::OnceLock::new();
        let v: Vec<f64> = inner
            .positions
            .par_iter()
            .filter_map(|p| {
                let p = p.map(f64::from);
                d.closest_within(p, crate::finish::DIE_NEAR_MM)
                    .or_else(|| {
                        whole
                            .get_or_init(|| SurfaceIndex::new(die, |_| true))
                            .closest(p)
                    })
                    .map(signed)
            })
            .collect();
        DistanceStats::of(&v)
    });
    let die_clearance = {
        let _g = tracing::info_span!("qa_die_clearance").entered();
        die_clearance(finished, margin, die, options, finish)
    };
    if let Some(c) = &die_clearance
        && c.share_inside > 0.0
    {
        warnings.push(format!(
            "the die stands inside the crown material on {:.2} % of its area above the margin (up to {:.3} mm, {:.2} mm above the margin at model-frame {:.2?}): the crown would not seat; relieve the intaglio there",
            100.0 * c.share_inside,
            -c.min_mm,
            c.min_height_mm,
            c.min_location_model_mm
        ));
    }
    if let Some(c) = &die_clearance
        && c.folded_area_mm2 > 0.0
    {
        match c.folded_min_mm {
            Some(m) if m < -DIE_INSIDE_TOLERANCE_MM => warnings.push(format!(
                "the die crosses itself over {:.2} mm² above the margin (a fold of the scan), and there it stands up to {:.3} mm inside the crown material: the intaglio is not relieved over folds; if the fold is real die, relieve it, else rescan",
                c.folded_area_mm2, -m
            )),
            _ => warnings.push(format!(
                "the die crosses itself over {:.2} mm² above the margin (a fold of the scan): it stays outside the crown material there, but the clearance figures above leave it out; check the die scan",
                c.folded_area_mm2
            )),
        }
    }
    let preparation = {
        let _g = tracing::info_span!("qa_preparation").entered();
        around
            .antagonist
            .as_ref()
            .filter(|a| a.is_signed())
            .and_then(|ant| preparation(finished, margin, die, ant, options, finish))
    };
    if let Some(p) = &preparation
        && p.deepest_short_mm > DIE_INSIDE_TOLERANCE_MM
    {
        warnings.push(format!(
            "the preparation leaves less than {:.2} mm (the cement gap and the {:.2} mm minimum wall) to the antagonist over {} of the die, up to {:.2} mm short {:.2} mm above the margin at model-frame {:.2?}: reduce the preparation there, or the crown is thinner or high there",
            p.required_mm,
            finish.min_thickness_mm,
            if p.short_area_mm2 >= 0.01 {
                format!("{:.2} mm²", p.short_area_mm2)
            } else {
                "less than 0.01 mm²".into()
            },
            p.deepest_short_mm,
            p.deepest_height_mm,
            p.deepest_location_model_mm
        ));
    }
    let outer_roughness = {
        let _g = tracing::info_span!("qa_roughness").entered();
        finished.shell_roughness_deg.and_then(|shell| {
            let finished_deg =
                crownsmith_metrics::roughness_deg(&finished.outer_surface, |_| true)?;
            (shell > 0.0).then_some(Roughness {
                finished_deg,
                shell_deg: shell,
                ratio: finished_deg / shell,
            })
        })
    };
    if let Some(r) = &outer_roughness
        && r.ratio > ROUGHNESS_RATIO_MAX
    {
        warnings.push(format!(
            "the finished outer surface is {:.2}× as rough as the model's shell ({:.1}° vs {:.1}°): finishing crumpled the anatomy into facets; smooth it before milling",
            r.ratio, r.finished_deg, r.shell_deg
        ));
    }
    (
        Qa {
            margin_fit: fit,
            occlusal,
            proximal,
            mesh: mesh_validity(&finished.mesh),
            solid: finished.solid,
            thickness,
            intaglio_gap,
            die_clearance,
            outer_roughness,
            preparation,
        },
        warnings,
    )
}

/// The contact distance of the thesis (a point nearer than this counts as in contact), mm.
fn tol_contact() -> f64 {
    crownsmith_metrics::tol::CONTACT_MM
}

/// The occlusal report over the whole outer surface (`outer`, with `vertices` its positions)
/// against the antagonist, and where the deepest point is (model-frame mm); `None` when the
/// antagonist is empty. The contact share is the share of the measured area within
/// [`crownsmith_metrics::tol::CONTACT_MM`].
fn occlusal_dense(
    outer: &TriMesh,
    vertices: &[V3],
    ant: &SurfaceIndex,
    spacing: f64,
) -> Option<(OcclusalReport, V3)> {
    if ant.is_empty() || outer.faces.is_empty() {
        return None;
    }
    let m = measure_dense(
        outer,
        |_| true,
        // The class needs the minimum; the contact share (a statistic) is read off the corners.
        &[],
        spacing,
        |p| ant.signed_distance_within(p, crownsmith_metrics::tol::SIGN_TRUST_MM),
    );
    let Some(low) = lowest(&m).filter(|x| x.value.is_finite()) else {
        // Nothing within reach of the signed search: the vertex report (exact minimum).
        return occlusal_report(vertices, ant).ok().map(|o| (o, [0.0; 3]));
    };
    let min = low.value;
    Some((
        OcclusalReport {
            min_signed_distance_mm: min,
            class: OcclusalClass::of(min),
            penetration: min < 0.0,
            penetration_depth_mm: (-min).max(0.0),
            contact_share: area_share_below(&m, |_| tol_contact() + 1e-12),
        },
        low.point,
    ))
}

/// The clearance between the die above the margin and the crown solid over dense die samples
/// (see [`DieClearance`]); `None` for an outer shell, a point-cloud die or a die with nothing
/// above the margin.
fn die_clearance(
    finished: &Finished,
    margin: &[V3],
    die: &TriMesh,
    options: &QaOptions,
    finish: &crate::FinishOptions,
) -> Option<DieClearance> {
    finished.intaglio_surface.as_ref()?;
    if die.faces.is_empty() {
        return None;
    }
    let frame = crate::finish::margin::MarginFrame::new(margin, finished.axis)?;
    let h: Vec<f64> = {
        let _g = tracing::debug_span!("die_heights").entered();
        die.positions
            .par_iter()
            .map(|p| frame.locate(p.map(f64::from)).h)
            .collect()
    };
    // The closed solid tells inside from outside everywhere (the intaglio alone is open at
    // its rim, where the die meets the margin).
    let solid = {
        let _g = tracing::debug_span!("solid_index").entered();
        SurfaceIndex::new(&finished.mesh, |_| true)
    };
    if !solid.is_signed() {
        return None;
    }
    let folds = finished.die_folds.as_slice();
    let on_fold = |fi: usize| {
        die.faces[fi]
            .iter()
            .any(|&v| folds.get(v as usize).copied().unwrap_or(false))
    };
    let reaches_above = |fi: usize| die.faces[fi].iter().any(|&v| h[v as usize] > 0.0);
    let above = |fi: usize| reaches_above(fi) && !on_fold(fi);
    let folded_area_mm2: f64 = (0..die.faces.len())
        .filter(|&fi| reaches_above(fi) && on_fold(fi))
        .map(|fi| crate::finish::check::triangle_area(die.triangle(fi)))
        .sum();
    let levels = [
        -DIE_INSIDE_TOLERANCE_MM,
        finish.cement_gap_mm + finish.spacing_mm - DIE_INSIDE_TOLERANCE_MM,
    ];
    // The die is sampled at half the intaglio's edge length where that is coarser than the
    // spacing asked for: what dips between the intaglio's vertices is deepest at its faces'
    // centres and edge midpoints, and the die is the densest mesh QA reads.
    let spacing = options
        .sample_spacing_mm
        .max(0.5 * crate::finish::median_edge_of(finished.intaglio_surface.as_ref()?));
    let clearance = |p: V3| {
        let c = solid.closest_within(p, 1.0)?;
        // The solid is closed: an inside answer of the pseudo-normal test (which a sliver or
        // a flipped face next to the closest point can turn) is confirmed by ray parity.
        let inside = c.inside
            && (c.distance <= DIE_INSIDE_TOLERANCE_MM || solid.inside_by_parity(p).unwrap_or(true));
        Some(if inside { -c.distance } else { c.distance })
    };
    let folded_min_mm = (folded_area_mm2 > 0.0)
        .then(|| {
            let _g = tracing::debug_span!("die_fold_samples").entered();
            let on_folds = measure_dense(
                die,
                |fi| reaches_above(fi) && on_fold(fi),
                &levels,
                spacing,
                clearance,
            );
            lowest(&on_folds).map(|x| x.value).filter(|v| v.is_finite())
        })
        .flatten();
    let m = {
        let _g = tracing::debug_span!("die_samples").entered();
        measure_dense(die, above, &levels, spacing, clearance)
    };
    let _g = tracing::debug_span!("die_shares").entered();
    let (low, low_h) = {
        let low = lowest(&m).filter(|x| x.value.is_finite())?;
        (low, frame.locate(low.point).h)
    };
    // Heights only where they decide: a sample with at least the cement gap + spacing less the
    // tolerance has what any height asks for.
    let full = finish.cement_gap_mm + finish.spacing_mm - DIE_INSIDE_TOLERANCE_MM;
    let short: Vec<bool> = m
        .par_iter()
        .map(|x| x.value < full && x.value < required_clearance_mm(finish, frame.locate(x.point).h))
        .collect();
    let area: f64 = m.iter().map(|x| x.area).sum();
    let share = |a: f64| if area > 0.0 { a / area + 0.0 } else { 0.0 };
    let mut all: Vec<f64> = m.iter().map(|x| x.value).collect();
    all.sort_by(f64::total_cmp);
    Some(DieClearance {
        min_mm: low.value,
        min_location_model_mm: low.point,
        min_height_mm: low_h,
        median_mm: all.get(all.len() / 2).copied().unwrap_or(f64::NAN),
        share_inside: share(
            m.iter()
                .filter(|x| x.value < -DIE_INSIDE_TOLERANCE_MM)
                .map(|x| x.area)
                .sum(),
        ),
        share_below_required: share(
            m.iter()
                .zip(&short)
                .filter(|(_, s)| **s)
                .map(|(x, _)| x.area)
                .sum(),
        ),
        area_mm2: area,
        count: m.len(),
        spacing_mm: spacing,
        folded_area_mm2,
        folded_min_mm,
    })
}

/// The room between the die above the margin and the antagonist `ant` over dense die samples
/// (see [`PreparationReport`]); `None` for a die without faces above the margin or when no
/// antagonist face is within reach of any.
fn preparation(
    finished: &Finished,
    margin: &[V3],
    die: &TriMesh,
    ant: &SurfaceIndex,
    options: &QaOptions,
    finish: &crate::FinishOptions,
) -> Option<PreparationReport> {
    if die.faces.is_empty() {
        return None;
    }
    let frame = crate::finish::margin::MarginFrame::new(margin, finished.axis)?;
    let h: Vec<f64> = die
        .positions
        .par_iter()
        .map(|p| frame.locate(p.map(f64::from)).h)
        .collect();
    // Folds count here: a distance to the antagonist needs no inside of the die, and a fold's
    // flap standing into the bite leaves the crown no more room than real material would.
    let above = |fi: usize| die.faces[fi].iter().any(|&v| h[v as usize] > 0.0);
    let wall = finish.min_thickness_mm;
    let room_at = |hp: f64| required_clearance_mm(finish, hp) + DIE_INSIDE_TOLERANCE_MM + wall;
    let required = room_at(f64::INFINITY);
    let reach = required + PREPARATION_REACH_MM;
    let m = measure_dense(die, above, &[required], options.sample_spacing_mm, |p| {
        ant.signed_distance_within(p, reach)
    });
    let finite: Vec<&Measured> = m.iter().filter(|x| x.value.is_finite()).collect();
    let min_room = finite.iter().map(|x| x.value).fold(f64::INFINITY, f64::min);
    let mut short_area = 0.0;
    let mut deepest: Option<(f64, V3, f64)> = None;
    for x in &finite {
        if x.value >= required {
            continue;
        }
        let hp = frame.locate(x.point).h;
        let lack = room_at(hp) - x.value;
        if lack <= 0.0 {
            continue;
        }
        short_area += x.area;
        if deepest.is_none_or(|d| lack > d.0) {
            deepest = Some((lack, x.point, hp));
        }
    }
    let (deepest_short_mm, deepest_location_model_mm, deepest_height_mm) =
        deepest.unwrap_or((0.0, [0.0; 3], 0.0));
    Some(PreparationReport {
        required_mm: required,
        min_room_mm: min_room.is_finite().then_some(min_room),
        short_area_mm2: short_area + 0.0,
        deepest_short_mm,
        deepest_location_model_mm,
        deepest_height_mm,
    })
}

/// Thickness over the outer surface at least `thickness_margin_exclusion_mm` from the margin
/// line (every vertex, and dense samples of every face that can be thinner than the minimum):
/// minus the signed distance to the intaglio (whose faces point toward the die, so the crown
/// material is its "inside"). The share below the minimum is a share of that area.
fn thickness(
    finished: &Finished,
    inner: &TriMesh,
    margin: &[V3],
    options: &QaOptions,
) -> Option<ThicknessReport> {
    let built;
    let idx = match &finished.intaglio_index {
        Some(i) => i.as_ref(),
        None => {
            built = SurfaceIndex::new(inner, |_| true);
            &built
        }
    };
    if !idx.is_signed() {
        return None;
    }
    // Distances to the margin through the frame's sample index (a scan over every segment
    // per vertex was most of the QA time).
    let frame = crate::finish::margin::MarginFrame::new(margin, [0.0, 0.0, 1.0])?;
    let outer = &finished.outer_surface;
    let far: Vec<bool> = outer
        .positions
        .par_iter()
        .map(|p| frame.distance(p.map(f64::from)) >= options.thickness_margin_exclusion_mm)
        .collect();
    let keep = |fi: usize| outer.faces[fi].iter().all(|&v| far[v as usize]);
    let m: Vec<Measured> = measure_dense(
        outer,
        keep,
        // The minimum exactly; the share below the minimum from the corners of faces the
        // minimum's search leaves unsampled (a statistic of the whole wall).
        &[],
        options.sample_spacing_mm,
        |p| {
            // Beyond the minimum + 1 mm from the intaglio a point's exact wall does not matter
            // (it counts as thick); an outer point that far behind the intaglio is not expected.
            idx.closest_within(p, options.min_thickness_mm + 1.0)
                .map(|c| if c.inside { c.distance } else { -c.distance })
                .or(Some(f64::INFINITY))
        },
    );
    let low = lowest(&m).filter(|x| x.value.is_finite())?;
    let mut v: Vec<f64> = m
        .iter()
        .filter(|x| x.area == 0.0)
        .map(|x| x.value)
        .collect();
    v.sort_by(f64::total_cmp);
    Some(ThicknessReport {
        min_mm: low.value,
        min_location_model_mm: low.point,
        median_mm: v.get(v.len() / 2).copied().unwrap_or(low.value),
        share_below_min: area_share_below(&m, |_| options.min_thickness_mm),
        min_allowed_mm: options.min_thickness_mm,
        count: m.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_spacing_out_of_range_names_its_field() {
        for bad in [0.0, 0.01, 1.5, f64::NAN] {
            let o = QaOptions {
                sample_spacing_mm: bad,
                ..QaOptions::default()
            };
            let (field, why) = o.validate().expect_err("out of range");
            assert_eq!(field, "sample_spacing_mm", "{bad}: {why}");
        }
        assert!(QaOptions::default().validate().is_ok());
    }
}
