//! crownsmith-metrics: the geometric and clinical measures of a generated crown (thesis ch. 7.6).
//!
//! What it does: point-set distances (Chamfer L1/L2, F-score@τ), margin fit between two closed
//! polylines, signed distance from points to a triangle surface with the occlusal and proximal
//! contact classes, and mesh validity. What it does not do: decide where the rim or the
//! neighbours are (the pipeline does), or any I/O.
//!
//! All inputs are millimetres in one common frame (any rigid frame: every measure is invariant
//! to rotation and translation); all outputs are mm (or mm³, or shares 0–1).
//!
//! ```
//! use crownsmith_metrics::{chamfer, f_score};
//! let a = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0]];
//! let b = [[0.0f32, 0.0, 0.1], [1.0, 0.0, 0.1]];
//! let c = chamfer(&a, &b).expect("non-empty");
//! assert!((c.l1 - 0.1).abs() < 1e-6 && (c.l2 - 0.02).abs() < 1e-6);
//! assert_eq!(f_score(&a, &b, 0.2).expect("non-empty"), 1.0);
//! ```
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod anatomy;
mod bvh;
mod distance;
pub mod near;
pub mod roughness;
#[cfg(test)]
mod test_shapes;
mod validity;

pub use anatomy::{
    Anatomy, AnatomyParams, BadFdi, ToothFrame, anatomy, masked_vertices, mesial_sign,
    outer_face_mask,
};
pub use distance::{Closest, SurfaceIndex, closest_point_on_triangle, point_polyline_distance};
pub use near::NearIndex;
pub use roughness::roughness_deg;
pub use validity::{MeshValidity, mesh_validity};

use crownsmith_mesh::spatial::PointIndex;
use serde::{Deserialize, Serialize};

/// Tolerances and class limits, with their reasons.
pub mod tol {
    /// Occlusal class 1 (planned contact) upper limit, mm: +0.02 … 0 (thesis ch. 7.6.3).
    pub const OCCLUSAL_PLANNED_MM: f64 = 0.02;
    /// Occlusal class 2 / class 3 and proximal optimal / heavy limit, mm: −0.02.
    pub const PREMATURE_HEAVY_MM: f64 = -0.02;
    /// Distance under which a crown point counts as in contact with the antagonist, mm (thesis).
    pub const CONTACT_MM: f64 = 0.5;
    /// Depth up to which "behind the nearest face" is trusted as "inside", mm. Scans are open
    /// surfaces: far from the surface the nearest face's normal says little about inside and
    /// outside, so a point farther than this is reported outside (positive distance). Deeper
    /// penetrations than this are reported as this depth at least once the point is closer.
    pub const SIGN_TRUST_MM: f64 = 1.5;
    /// Two faces touching the closest feature whose unit normals have a dot product below this
    /// (more than 120° apart) make it a fold, where the open-scan rule ignores an inside answer
    /// (metrics-v1 §4.3).
    pub const FOLD_COS: f64 = -0.5;
    /// Length of the ray that confirms an inside answer along a surface's way out, mm
    /// (metrics-v1 §4.3: twice [`SIGN_TRUST_MM`], so a point 1.5 mm inside a wall sloping 60°
    /// from the ray still finds the exit).
    pub const WAY_OUT_RAY_MM: f64 = 2.0 * SIGN_TRUST_MM;
}

/// An empty input where points are needed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} is empty; a measure needs at least one point")]
pub struct EmptyInput {
    /// Which argument.
    pub what: &'static str,
}

/// Chamfer distances between two point sets (PoinTr convention), mm and mm².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Chamfer {
    /// `(mean_a d(a, B) + mean_b d(b, A)) / 2`, mm.
    pub l1: f64,
    /// `mean_a d(a, B)² + mean_b d(b, A)²`, mm².
    pub l2: f64,
}

/// Euclidean nearest-neighbour distances (mm) from every point of `from` to `to`: an f32 k-d
/// search for candidates, then the exact f64 distance (spec §1), so the result does not depend
/// on the float32 rounding of the search.
pub fn nn_distances(from: &[[f32; 3]], to: &[[f32; 3]]) -> Vec<f64> {
    let index = PointIndex::new(to);
    from.iter()
        .map(|p| {
            let a = p.map(f64::from);
            index
                .knn(*p, 4)
                .into_iter()
                .map(|(i, _)| {
                    let b = to[i].map(f64::from);
                    (((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) + (a[2] - b[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

/// Chamfer L1 and L2 between `a` and `b` (each `#N × 3`, mm).
///
/// # Errors
/// [`EmptyInput`] when either set is empty.
pub fn chamfer(a: &[[f32; 3]], b: &[[f32; 3]]) -> Result<Chamfer, EmptyInput> {
    if a.is_empty() {
        return Err(EmptyInput {
            what: "first point set",
        });
    }
    if b.is_empty() {
        return Err(EmptyInput {
            what: "second point set",
        });
    }
    let dab = nn_distances(a, b);
    let dba = nn_distances(b, a);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let mean_sq = |v: &[f64]| v.iter().map(|d| d * d).sum::<f64>() / v.len() as f64;
    Ok(Chamfer {
        l1: 0.5 * (mean(&dab) + mean(&dba)),
        l2: mean_sq(&dab) + mean_sq(&dba),
    })
}

/// F-score at `tau` mm: harmonic mean of precision (share of `pred` within `tau` of `gt`) and
/// recall (share of `gt` within `tau` of `pred`); 0 when both are 0.
///
/// # Errors
/// [`EmptyInput`] when either set is empty.
pub fn f_score(pred: &[[f32; 3]], gt: &[[f32; 3]], tau: f64) -> Result<f64, EmptyInput> {
    if pred.is_empty() {
        return Err(EmptyInput {
            what: "predicted points",
        });
    }
    if gt.is_empty() {
        return Err(EmptyInput {
            what: "ground-truth points",
        });
    }
    let share = |d: Vec<f64>| d.iter().filter(|&&x| x <= tau).count() as f64 / d.len() as f64;
    let p = share(nn_distances(pred, gt));
    let r = share(nn_distances(gt, pred));
    Ok(if p + r > 0.0 {
        2.0 * p * r / (p + r)
    } else {
        0.0
    })
}

/// Summary of a set of distances, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DistanceStats {
    /// Largest.
    pub max: f64,
    /// Smallest.
    pub min: f64,
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Number of distances.
    pub count: usize,
}

impl DistanceStats {
    /// Stats of `d` (finite values; non-finite ones are ignored). `None` when nothing is left.
    pub fn of(d: &[f64]) -> Option<DistanceStats> {
        let mut v: Vec<f64> = d.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Some(DistanceStats {
            max: v[n - 1],
            min: v[0],
            mean,
            std: var.sqrt(),
            median,
            count: n,
        })
    }
}

/// Margin fit (thesis ch. 7.6.2): bidirectional distances between the crown's rim and the given
/// margin line, both closed polylines (`#N × 3`, mm). Each vertex of one is measured to the
/// nearest point of the other polyline (segments, not only vertices); the stats cover both
/// directions together.
///
/// # Errors
/// [`EmptyInput`] when either polyline is empty.
pub fn margin_fit(rim: &[[f64; 3]], margin: &[[f64; 3]]) -> Result<DistanceStats, EmptyInput> {
    if rim.is_empty() {
        return Err(EmptyInput { what: "crown rim" });
    }
    if margin.is_empty() {
        return Err(EmptyInput {
            what: "margin line",
        });
    }
    let mut d: Vec<f64> = rim
        .iter()
        .map(|p| point_polyline_distance(*p, margin))
        .collect();
    d.extend(margin.iter().map(|p| point_polyline_distance(*p, rim)));
    DistanceStats::of(&d).ok_or(EmptyInput { what: "distances" })
}

/// Occlusal contact class of the minimum signed distance crown → antagonist (thesis ch. 7.6.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OcclusalClass {
    /// > +0.02 mm: no contact.
    NoContact,
    /// Class 1, +0.02 … 0 mm: planned contact.
    Planned,
    /// Class 2, 0 … −0.02 mm: light premature contact.
    LightPremature,
    /// Class 3, < −0.02 mm: heavy premature contact.
    HeavyPremature,
}

impl OcclusalClass {
    /// The class of a minimum signed distance `d` mm.
    pub fn of(d: f64) -> OcclusalClass {
        if d > tol::OCCLUSAL_PLANNED_MM {
            OcclusalClass::NoContact
        } else if d >= 0.0 {
            OcclusalClass::Planned
        } else if d >= tol::PREMATURE_HEAVY_MM {
            OcclusalClass::LightPremature
        } else {
            OcclusalClass::HeavyPremature
        }
    }
}

/// Proximal contact class of the minimum signed distance crown → neighbour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ProximalClass {
    /// Class 1, > 0 mm: loss of contact (a failure).
    Open,
    /// Class 2, 0 … −0.02 mm: optimal.
    Optimal,
    /// Class 3, < −0.02 mm: heavy.
    Heavy,
}

impl ProximalClass {
    /// The class of a minimum signed distance `d` mm.
    pub fn of(d: f64) -> ProximalClass {
        if d > 0.0 {
            ProximalClass::Open
        } else if d >= tol::PREMATURE_HEAVY_MM {
            ProximalClass::Optimal
        } else {
            ProximalClass::Heavy
        }
    }
}

/// Crown against the antagonist.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OcclusalReport {
    /// Minimum signed distance over crown points, mm (negative = inside the antagonist).
    pub min_signed_distance_mm: f64,
    /// Class of the minimum.
    pub class: OcclusalClass,
    /// Any crown point inside the antagonist.
    pub penetration: bool,
    /// Deepest penetration, mm (≥ 0).
    pub penetration_depth_mm: f64,
    /// Share of crown points with signed distance ≤ 0.5 mm, 0–1.
    pub contact_share: f64,
}

/// Occlusal report of `crown_points` (`#N × 3`, mm) against `antagonist`.
///
/// # Errors
/// [`EmptyInput`] when there are no crown points or the antagonist has no triangles.
pub fn occlusal_report(
    crown_points: &[[f64; 3]],
    antagonist: &SurfaceIndex,
) -> Result<OcclusalReport, EmptyInput> {
    if crown_points.is_empty() {
        return Err(EmptyInput {
            what: "crown points",
        });
    }
    if antagonist.is_empty() {
        return Err(EmptyInput {
            what: "antagonist surface",
        });
    }
    let sd = signed_distances(crown_points, antagonist);
    let min = sd.iter().copied().fold(f64::INFINITY, f64::min);
    let contact = sd.iter().filter(|&&d| d <= tol::CONTACT_MM).count();
    Ok(OcclusalReport {
        min_signed_distance_mm: min,
        class: OcclusalClass::of(min),
        penetration: min < 0.0,
        penetration_depth_mm: (-min).max(0.0),
        contact_share: contact as f64 / sd.len() as f64,
    })
}

/// Crown points against another surface (spec §5), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Penetration {
    /// Smallest signed distance, mm (negative = inside the other surface).
    pub min_signed_distance_mm: f64,
    /// Deepest penetration, mm (≥ 0).
    pub penetration_depth_mm: f64,
    /// Share of points with signed distance < 0, 0–1.
    pub penetrating_share: f64,
    /// Share of points with signed distance ≤ [`tol::CONTACT_MM`], 0–1.
    pub contact_share: f64,
    /// False when the surface is a point cloud: distances are unsigned and no point can be
    /// inside (callers warn).
    pub signed: bool,
}

/// Spec §5: the penetration summary of signed distances `sd` (mm) of crown points to another
/// surface; `signed` is false when that surface is a point cloud (then nothing is ever inside).
///
/// # Errors
/// [`EmptyInput`] when `sd` is empty.
pub fn penetration_summary(sd: &[f64], signed: bool) -> Result<Penetration, EmptyInput> {
    if sd.is_empty() {
        return Err(EmptyInput {
            what: "crown points",
        });
    }
    let n = sd.len() as f64;
    let min = sd.iter().copied().fold(f64::INFINITY, f64::min);
    Ok(Penetration {
        min_signed_distance_mm: min,
        penetration_depth_mm: (-min).max(0.0),
        penetrating_share: sd.iter().filter(|&&d| d < 0.0).count() as f64 / n,
        contact_share: sd.iter().filter(|&&d| d <= tol::CONTACT_MM).count() as f64 / n,
        signed,
    })
}

/// Spec §5: [`penetration_summary`] of the signed distances of `points` (mm) to `surface`.
/// `bounded` applies the open-scan rule of [`SurfaceIndex::signed_distance`] (inside deeper than
/// [`tol::SIGN_TRUST_MM`] counts as outside: antagonist and neighbour scans); otherwise
/// [`SurfaceIndex::signed_distance_unbounded`] (closed surfaces). A point-cloud surface gives
/// unsigned distances and `signed = false`.
///
/// # Errors
/// [`EmptyInput`] when there are no points or the surface is empty.
pub fn penetration(
    points: &[[f64; 3]],
    surface: &SurfaceIndex,
    bounded: bool,
) -> Result<Penetration, EmptyInput> {
    if surface.is_empty() {
        return Err(EmptyInput {
            what: "other surface",
        });
    }
    let sd: Vec<f64> = if bounded {
        // Exact where the summary looks: the minimum, below 0 and up to the contact tolerance.
        signed_distances(points, surface)
    } else {
        use rayon::prelude::*;
        points
            .par_iter()
            .map(|p| surface.signed_distance_unbounded(*p))
            .collect()
    };
    penetration_summary(&sd, surface.is_signed())
}

/// Minimum signed distance of `points` to `surface`, mm (`+∞` when `points` is empty).
pub fn min_signed_distance(points: &[[f64; 3]], surface: &SurfaceIndex) -> f64 {
    signed_distances(points, surface)
        .into_iter()
        .fold(f64::INFINITY, f64::min)
}

/// [`SurfaceIndex::signed_distance`] of every point where it is at most
/// [`tol::SIGN_TRUST_MM`], `+∞` elsewhere — unless no point is that near, then every
/// point's exact value (so the minimum is always exact, and every value at or below
/// [`tol::CONTACT_MM`] is exact). The bounded search stops early far from the surface;
/// points run in parallel.
fn signed_distances(points: &[[f64; 3]], surface: &SurfaceIndex) -> Vec<f64> {
    use rayon::prelude::*;
    let near: Vec<f64> = points
        .par_iter()
        .map(|p| {
            surface
                .signed_distance_within(*p, tol::SIGN_TRUST_MM)
                .unwrap_or(f64::INFINITY)
        })
        .collect();
    if near.iter().any(|d| d.is_finite()) || surface.is_empty() {
        return near;
    }
    points
        .par_iter()
        .map(|p| surface.signed_distance(*p))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_at_the_thesis_limits() {
        assert_eq!(OcclusalClass::of(0.03), OcclusalClass::NoContact);
        assert_eq!(OcclusalClass::of(0.02), OcclusalClass::Planned);
        assert_eq!(OcclusalClass::of(0.0), OcclusalClass::Planned);
        assert_eq!(OcclusalClass::of(-0.01), OcclusalClass::LightPremature);
        assert_eq!(OcclusalClass::of(-0.03), OcclusalClass::HeavyPremature);
        assert_eq!(ProximalClass::of(0.001), ProximalClass::Open);
        assert_eq!(ProximalClass::of(-0.02), ProximalClass::Optimal);
        assert_eq!(ProximalClass::of(-0.021), ProximalClass::Heavy);
    }

    #[test]
    fn chamfer_of_a_set_with_itself_is_zero_and_fscore_one() {
        let a: Vec<[f32; 3]> = (0..50)
            .map(|i| [i as f32, (i * i % 7) as f32, 1.0])
            .collect();
        let c = chamfer(&a, &a).expect("non-empty");
        assert_eq!((c.l1, c.l2), (0.0, 0.0));
        assert_eq!(f_score(&a, &a, 0.01).expect("non-empty"), 1.0);
        assert!(chamfer(&a, &[]).is_err());
    }

    #[test]
    fn chamfer_is_asymmetric_sum_by_hand() {
        // A = {0}, B = {0, 3}: d(A→B) = [0], d(B→A) = [0, 3].
        let a = [[0.0f32; 3]];
        let b = [[0.0f32; 3], [3.0, 0.0, 0.0]];
        let c = chamfer(&a, &b).expect("non-empty");
        assert!((c.l1 - 0.75).abs() < 1e-9, "{c:?}");
        assert!((c.l2 - 4.5).abs() < 1e-9, "{c:?}");
        // precision 1, recall 0.5 at τ = 1 → F = 2/3.
        assert!((f_score(&a, &b, 1.0).expect("ok") - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn margin_fit_of_concentric_circles_is_the_radius_gap() {
        let circle = |r: f64, n: usize| -> Vec<[f64; 3]> {
            (0..n)
                .map(|i| {
                    let t = i as f64 / n as f64 * std::f64::consts::TAU;
                    [r * t.cos(), r * t.sin(), 0.0]
                })
                .collect()
        };
        let s = margin_fit(&circle(5.0, 400), &circle(5.3, 500)).expect("non-empty");
        assert!(
            (s.mean - 0.3).abs() < 1e-3 && (s.max - 0.3).abs() < 1e-3 && s.std < 1e-3,
            "{s:?}"
        );
        assert_eq!(s.count, 900);
    }

    #[test]
    fn stats_median_even_and_odd() {
        let s = DistanceStats::of(&[3.0, 1.0, 2.0, 10.0]).expect("some");
        assert_eq!(s.median, 2.5);
        assert_eq!(
            DistanceStats::of(&[3.0, 1.0, 2.0]).expect("some").median,
            2.0
        );
        assert!(DistanceStats::of(&[f64::NAN]).is_none());
    }
}
