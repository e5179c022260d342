//! Stage 7, QA: margin fit, occlusal contact against the antagonist, proximal contacts against
//! the neighbours, mesh validity (all in model-frame mm; every measure is rigid-invariant).

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;
use crownsmith_metrics::{
    DistanceStats, MeshValidity, OcclusalReport, ProximalClass, SurfaceIndex, margin_fit,
    mesh_validity, min_signed_distance, occlusal_report,
};
use serde::{Deserialize, Serialize};

use crate::context::Frame;
use crate::finish::Finished;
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

/// Computes the QA report. `margin` is the resampled margin in model-frame mm; `master`,
/// `antagonist`, `die` are the crops from [`local_crop`].
pub(crate) fn assess(
    finished: &Finished,
    margin: &[V3],
    master: &TriMesh,
    antagonist: &TriMesh,
    die: &TriMesh,
) -> (Qa, Vec<String>) {
    let mut warnings = Vec::new();
    let fit = margin_fit(&finished.rim, margin).ok();
    let ant = SurfaceIndex::new(antagonist, |_| true);
    let occlusal = occlusal_report(&finished.outer, &ant).ok();
    if occlusal.is_none() {
        warnings.push("antagonist has nothing near the crown: occlusal QA skipped".into());
    } else if !ant.is_signed() {
        // metrics-v1 §4: a point cloud gives unsigned distances; penetration cannot be seen.
        warnings.push(
            "antagonist is a point cloud (no faces): occlusal distances are unsigned, penetration cannot be measured; supply a meshed antagonist scan"
                .into(),
        );
    }
    if let Some(o) = &occlusal
        && o.penetration
    {
        warnings.push(format!(
            "crown penetrates the antagonist by {:.3} mm: adjust the occlusal surface",
            o.penetration_depth_mm
        ));
    }
    // Neighbours: master triangles away from the die (> 1 mm from every die vertex), above the
    // gingiva (centroid z > 0.5 mm above the margin plane), beside the tooth along the arch
    // (|x| > 2 mm), split by the sign of x.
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
    let mut proximal = Vec::new();
    for (side, positive) in [(Side::NegativeX, false), (Side::PositiveX, true)] {
        let surf = SurfaceIndex::new(master, |fi| side_of[fi] == Some(positive));
        if surf.len() < 10 {
            continue;
        }
        let pts: Vec<V3> = finished
            .outer
            .iter()
            .copied()
            .filter(|p| (p[0] > 0.0) == positive)
            .collect();
        let d = min_signed_distance(&pts, &surf);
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
            side,
            min_signed_distance_mm: d,
            class,
        });
    }
    (
        Qa {
            margin_fit: fit,
            occlusal,
            proximal,
            mesh: mesh_validity(&finished.mesh),
        },
        warnings,
    )
}
