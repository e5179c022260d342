//! Stage 7, QA: margin fit, occlusal contact against the antagonist, proximal contacts against
//! the neighbours, mesh validity (all in model-frame mm; every measure is rigid-invariant).

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;
use crownsmith_metrics::{
    DistanceStats, MeshValidity, OcclusalReport, ProximalClass, SurfaceIndex, margin_fit,
    mesh_validity, min_signed_distance, occlusal_report,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::adapt::Surroundings;
use crate::context::Frame;
use crate::finish::{Finished, SolidReport};
use crate::linalg::V3;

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
}

impl Default for QaOptions {
    fn default() -> Self {
        QaOptions {
            min_thickness_mm: 0.5,
            thickness_margin_exclusion_mm: 1.0,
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
        Ok(())
    }
}

/// Wall thickness, outer surface → intaglio, over outer vertices away from the margin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThicknessReport {
    /// Thinnest wall, mm (negative = the outer surface dips behind the intaglio).
    pub min_mm: f64,
    /// Where it is: the outer vertex, model-frame mm (origin at the margin centroid).
    pub min_location_model_mm: [f64; 3],
    /// Median thickness, mm.
    pub median_mm: f64,
    /// Share of the measured outer vertices thinner than the minimum, 0–1.
    pub share_below_min: f64,
    /// The minimum used, mm.
    pub min_allowed_mm: f64,
    /// Outer vertices measured.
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
}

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
    let side_of: Vec<Option<bool>> = master
        .faces
        .iter()
        .map(|f| {
            let c = centroid(f);
            if c[2] <= 0.5 || c[0].abs() <= 2.0 {
                return None;
            }
            let far_from_die = die_index
                .nearest(c.map(|v| v as f32))
                .is_none_or(|(_, d)| f64::from(d) > 1.0);
            far_from_die.then_some(c[0] > 0.0)
        })
        .collect();
    [(Side::NegativeX, false), (Side::PositiveX, true)]
        .into_iter()
        .filter_map(|(side, positive)| {
            // Out of the neighbour on the +x side is −x (toward the crown), and vice versa.
            let out = if positive { -1.0 } else { 1.0 };
            let surf = SurfaceIndex::new(master, |fi| side_of[fi] == Some(positive))
                .with_way_out([out, 0.0, 0.0]);
            (surf.len() >= 10).then_some((side, surf))
        })
        .collect()
}

/// The antagonist crop (from [`local_crop`]) indexed for distance queries; `None` when it has
/// nothing near the crown. Its way out is −z (metrics-v1 §4.3).
pub(crate) fn antagonist_index(antagonist: &TriMesh) -> Option<SurfaceIndex> {
    // The antagonist is above the crown (model frame): −z leads out of it.
    let ant = SurfaceIndex::new(antagonist, |_| true).with_way_out([0.0, 0.0, -1.0]);
    (!ant.is_empty()).then_some(ant)
}

/// Computes the QA report. `margin` is the resampled margin in model-frame mm; `around` holds
/// the antagonist and neighbours of the master crop (`master_is_cloud`: the master arch came as
/// a point cloud), `die` the die crop from [`local_crop`].
pub(crate) fn assess(
    finished: &Finished,
    margin: &[V3],
    around: &Surroundings,
    master_is_cloud: bool,
    die: &TriMesh,
    options: &QaOptions,
) -> (Qa, Vec<String>) {
    let mut warnings = Vec::new();
    let fit = margin_fit(&finished.rim, margin).ok();
    let occlusal_span = tracing::info_span!("qa_occlusal").entered();
    let occlusal = around
        .antagonist
        .as_ref()
        .and_then(|ant| occlusal_report(&finished.outer, ant).ok());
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
    if let Some(o) = &occlusal
        && o.penetration
    {
        warnings.push(format!(
            "crown penetrates the antagonist by {:.3} mm: adjust the occlusal surface",
            o.penetration_depth_mm
        ));
    }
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
        let class = ProximalClass::of(d);
        if class == ProximalClass::Open {
            warnings.push(format!(
                "no proximal contact on the {side:?} side (gap {d:.3} mm)"
            ));
        }
        proximal.push(ProximalReport {
            side: *side,
            min_signed_distance_mm: d,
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
    (
        Qa {
            margin_fit: fit,
            occlusal,
            proximal,
            mesh: mesh_validity(&finished.mesh),
            solid: finished.solid,
            thickness,
            intaglio_gap,
        },
        warnings,
    )
}

/// Thickness at the outer vertices at least `thickness_margin_exclusion_mm` from the margin
/// line: minus the signed distance to the intaglio (whose faces point toward the die, so the
/// crown material is its "inside").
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
    let pts: Vec<V3> = finished
        .outer
        .par_iter()
        .copied()
        .filter(|p| frame.distance(*p) >= options.thickness_margin_exclusion_mm)
        .collect();
    let mut t: Vec<(f64, V3)> = idx
        .closest_many(&pts)
        .into_iter()
        .zip(&pts)
        .filter_map(|(c, p)| c.map(|c| (if c.inside { c.distance } else { -c.distance }, *p)))
        .collect();
    if t.is_empty() {
        return None;
    }
    let (min_mm, min_location_model_mm) = t
        .iter()
        .copied()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((f64::NAN, [0.0; 3]));
    let below = t.iter().filter(|x| x.0 < options.min_thickness_mm).count();
    let count = t.len();
    t.sort_by(|a, b| a.0.total_cmp(&b.0));
    Some(ThicknessReport {
        min_mm,
        min_location_model_mm,
        median_mm: t[count / 2].0,
        share_below_min: below as f64 / count as f64,
        min_allowed_mm: options.min_thickness_mm,
        count,
    })
}
