//! Margin-line detection on a die (the prepared tooth), geometric and without a model.
//!
//! [`detect_margin`] takes a die mesh in millimetres, in any orientation, and returns the margin
//! line: a closed, ordered loop of points on the die surface, at most
//! [`DetectOptions::point_spacing_mm`] apart, with the insertion axis it assumed and a confidence.
//! It does not read files (use `crownsmith_mesh::io`), does not repair meshes and does not judge
//! whether the preparation is clinically acceptable.
//!
//! # Method
//!
//! The margin is the lower edge of the convex crest where the reduced preparation leaves the
//! unprepared tooth (chamfer, shoulder, rounded shoulder and knife-edge alike, and the crest over
//! a lab die's ditch). The steps:
//!
//! 1. **Axis** (`axis.rs`): the normal of the open base's boundary loop; a base closed by large
//!    triangles (fan, extruded stump) or cut by a plane (sectioned lab die) is removed first;
//!    otherwise the direction the normals avoid.
//! 2. **Sharpness** (`sharpness.rs`): the signed normal curvature across the margin (along the axis
//!    projected on the surface), convex positive, smoothed over a 0.15 mm ball; only vertices on
//!    the axial walls (|n·axis| ≤ 0.5) may carry the margin.
//! 3. **Loop** (`path.rs`): the surface unrolled into an (angle, height) map around the axis; the
//!    closed path winding once around the axis with the least ∫ cost ds (cost falling with
//!    sharpness, rising slightly with height), by dynamic programming with a bounded slope and a
//!    fixed start row per run, on the map smoothed with σ = 0.12 mm.
//! 4. **Refinement** (`refine.rs`): each point moved across the loop to where, below the crest's
//!    peak, the sharpness falls to 0.8 of the peak; then smoothed, resampled and projected on the
//!    die.
//! 5. **Confidence**: how much sharper the loop is than the die around it, on how much of the loop
//!    the crest is clear, whether a nearly as cheap crest runs just below the loop, and whether
//!    the axis came from a base.
//!
//! Why this: dies come from many scanners and preparation styles but all share one geometric fact
//! — the margin is a closed crest around the insertion axis — and a global minimum over closed
//! paths uses all of the loop at once, so a weak stretch (knife-edge, noise) is bridged by the
//! sharp rest instead of derailing a local tracker. The unrolled map makes "closed, winding once"
//! a boundary condition of a 1-D dynamic program: exact, fast (≈ columns × rows × slope) and
//! independent of the mesh density.
//!
//! # Example
//!
//! A flat plate has no room for a margin:
//!
//! ```
//! use crownsmith_margin::{detect_margin, DetectOptions, MarginError};
//! use crownsmith_mesh::TriMesh;
//!
//! // a 10 × 10 mm plate of 2 × 20 × 20 triangles
//! let n = 21;
//! let positions: Vec<[f32; 3]> = (0..n * n)
//!     .map(|i| [(i % n) as f32 * 0.5, (i / n) as f32 * 0.5, 0.0])
//!     .collect();
//! let mut faces = Vec::new();
//! for y in 0..n - 1 {
//!     for x in 0..n - 1 {
//!         let a = (y * n + x) as u32;
//!         faces.push([a, a + 1, a + n as u32 + 1]);
//!         faces.push([a, a + n as u32 + 1, a + n as u32]);
//!     }
//! }
//! let plate = TriMesh::new(positions, faces).unwrap();
//! let err = detect_margin(&plate, None, &DetectOptions::default()).unwrap_err();
//! assert!(matches!(err, MarginError::DieTooSmall { .. }));
//! ```
//!
//! # Behaviour
//!
//! * Options out of range give [`MarginError::InvalidOption`]; a die over
//!   [`DetectOptions::max_extent_mm`] (an arch, or not in mm) gives [`MarginError::DieTooLarge`].
//! * Invalid meshes (indices out of range, non-finite coordinates) give [`MarginError::Mesh`];
//!   fewer than [`DetectOptions::min_faces`] or more than [`DetectOptions::max_faces`] triangles
//!   give [`MarginError::TooFewFaces`] / [`MarginError::TooManyFaces`].
//! * A die lower than [`DetectOptions::min_height_mm`] along its axis (a plate) gives
//!   [`MarginError::DieTooSmall`]; a die with no convex crest around the axis (a smooth blob)
//!   gives [`MarginError::NoCrest`].
//! * Non-manifold or multi-part meshes are used as they are; disconnected pieces take part in
//!   the map, so crop the die first.
//!
//! # Limitations
//!
//! * The margin must be a single-valued height over the angle around the axis (no margin that
//!   folds back over itself seen from occlusal); slopes steeper than
//!   [`DetectOptions::max_slope`] are cut short.
//! * One placement rule serves every finish line: sharp corners (shoulder, knife-edge, ditch)
//!   come out ≈ 0.04–0.05 mm below the corner, smooth chamfers ≈ 0.02 mm below the onset,
//!   rounded shoulders ≈ 0.04 mm above it (synthetic dies, 0.1 mm edges).
//! * A closed base neither made of large triangles nor planar (a finely remeshed rounded base)
//!   keeps its rim, a sharp convex crest near the margin; the axis then comes from the normals
//!   and the rim may win. A flat occlusal table larger than a flat base would be taken for it.
//! * A die that still holds the gingiva or neighbouring teeth has other crests; crop it first.
//! * The FDI number only raises the slope limit for anterior teeth.
//! * No features are optional; the crate has no cargo features.

#![deny(missing_docs)]

mod axis;
mod error;
mod geom;
mod options;
mod path;
mod refine;
mod sharpness;
mod surface;
mod tol;

pub use error::MarginError;
pub use options::DetectOptions;

use crownsmith_mesh::TriMesh;

use crate::axis::AxisCue;
use crate::geom::{V3, dot, frame};
use crate::path::{CostMap, cylindrical};
use crate::surface::Surface;
use crate::tol::{
    AMBIGUITY_BELOW_MM, AMBIGUITY_FULL, AMBIGUITY_SLACK, CLEAR_CONTRAST, MAX_UP_FACING,
    MIN_CONTRAST, WEAK_PEAK_FRACTION,
};

/// A detected margin line.
#[derive(Debug, Clone, PartialEq)]
pub struct MarginDetection {
    /// `#P × 3` f64, mm, the die's frame: a closed, ordered, simple loop on the die surface,
    /// counter-clockwise seen from occlusal (looking down `-axis`), consecutive points (and the
    /// last back to the first) at most [`DetectOptions::point_spacing_mm`] apart; the first point
    /// is not repeated at the end.
    pub points: Vec<[f64; 3]>,
    /// Unit insertion axis assumed, die frame, pointing occlusally (from the margin toward the
    /// occlusal surface).
    pub axis: [f64; 3],
    /// 0 (a guess) to 1 (a clear crest all around the loop, axis from the base).
    pub confidence: f64,
    /// Why the confidence is low (`None` when it is 0.7 or more).
    pub reason: Option<String>,
}

/// Detect the margin line of a die.
///
/// * `die`: the prepared tooth, `#V × 3` f32 positions in mm (any frame, any orientation) and
///   triangles; open or closed base.
/// * `fdi`: the FDI tooth number (11–48) when known. Anterior teeth (x1–x3) have steeper
///   interproximal scallops, so their slope limit is raised by a third; otherwise unused.
/// * `options`: limits and scales, [`DetectOptions::default`] for scanned dies.
///
/// Costs about 0.1–1 s for 20k–300k faces on one core (see the crate's `margin_eval` example).
///
/// # Errors
/// [`MarginError`]: invalid or out-of-limits mesh, die too small or flat, or no crest around the
/// axis.
pub fn detect_margin(
    die: &TriMesh,
    fdi: Option<u8>,
    options: &DetectOptions,
) -> Result<MarginDetection, MarginError> {
    let _span = tracing::info_span!("margin.detect", faces = die.faces.len()).entered();
    options.validate()?;
    die.validate("die")?;
    let faces = die.faces.len();
    if faces < options.min_faces {
        return Err(MarginError::TooFewFaces {
            faces,
            min: options.min_faces,
        });
    }
    if faces > options.max_faces {
        return Err(MarginError::TooManyFaces {
            faces,
            max: options.max_faces,
        });
    }
    if let Some(b) = die.aabb() {
        let extent = (0..3).map(|d| b.max[d] - b.min[d]).fold(0.0, f64::max);
        if extent > options.max_extent_mm {
            return Err(MarginError::DieTooLarge {
                extent_mm: extent,
                max_extent_mm: options.max_extent_mm,
            });
        }
    }
    let ax = axis::estimate(die).ok_or_else(|| MarginError::NoCrest {
        detail: "no insertion axis could be estimated (degenerate triangles)".to_string(),
    })?;
    let a = ax.axis;
    let (e1, e2) = frame(a);
    let s = Surface::new(&ax.mesh);

    // extents along and across the axis
    let cyl: Vec<(f64, f64, f64)> = s
        .pos
        .iter()
        .map(|&p| cylindrical(p, ax.centre, a, e1, e2))
        .collect();
    let (mut hmin, mut hmax) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (&p, &(_, h, _)) in s.pos.iter().zip(&cyl) {
        hmin = hmin.min(h);
        hmax = hmax.max(h);
        let (x, y) = (dot(p, e1), dot(p, e2));
        xmin = xmin.min(x);
        xmax = xmax.max(x);
        ymin = ymin.min(y);
        ymax = ymax.max(y);
    }
    let height = hmax - hmin;
    let width = (xmax - xmin).min(ymax - ymin);
    if height < options.min_height_mm || width < options.min_width_mm {
        return Err(MarginError::DieTooSmall {
            height_mm: height,
            width_mm: width,
            min_height_mm: options.min_height_mm,
            min_width_mm: options.min_width_mm,
        });
    }

    let raw = sharpness::raw_curvature(&s, a);
    let sharp = sharpness::smooth(&s, &raw, options.smoothing_radius_mm);

    // usable vertices: not on or next to an open boundary, facing sideways, away from the axis
    let mut near_boundary = s.boundary.clone();
    for (i, &b) in s.boundary.iter().enumerate() {
        if b {
            for &j in s.neighbours(i) {
                near_boundary[j as usize] = true;
            }
        }
    }
    let mut radii: Vec<f64> = cyl.iter().map(|c| c.2).collect();
    let mid = radii.len() / 2;
    let rho_med = *radii.select_nth_unstable_by(mid, f64::total_cmp).1;
    let usable: Vec<usize> = (0..s.pos.len())
        .filter(|&i| {
            let na = dot(s.normals[i], a);
            !near_boundary[i]
                && (-MAX_UP_FACING..=MAX_UP_FACING).contains(&na)
                && cyl[i].2 > 0.3 * rho_med
        })
        .collect();
    if usable.len() < 32 {
        return Err(MarginError::NoCrest {
            detail: format!(
                "only {} vertices face sideways around the axis",
                usable.len()
            ),
        });
    }
    let mut pos_sharp: Vec<f64> = usable
        .iter()
        .map(|&i| sharp[i])
        .filter(|&k| k > 0.0)
        .collect();
    if pos_sharp.len() < 16 {
        return Err(MarginError::NoCrest {
            detail: "the die has no convex crest around the axis".to_string(),
        });
    }
    let q = (pos_sharp.len() as f64 * 0.98) as usize;
    let q = q.min(pos_sharp.len() - 1);
    let kref = *pos_sharp.select_nth_unstable_by(q, f64::total_cmp).1;
    let mut abs_sharp: Vec<f64> = usable.iter().map(|&i| sharp[i].abs()).collect();
    let m = abs_sharp.len() / 2;
    let background = *abs_sharp.select_nth_unstable_by(m, f64::total_cmp).1;

    let samples: Vec<(f64, f64, f64, f64, u32)> = usable
        .iter()
        .map(|&i| {
            let (th, h, r) = cyl[i];
            let c = 1.0 - (sharp[i].max(0.0) / kref).min(1.0)
                + options.low_bias * (h - hmin) / height
                + 0.02;
            (th, h, r, c, i as u32)
        })
        .collect();
    let map = CostMap::build(
        &samples,
        options.columns,
        options.row_mm,
        s.median_edge.max(options.row_mm),
        options.map_sigma_mm,
    )
    .ok_or_else(|| MarginError::NoCrest {
        detail: "no usable vertex".to_string(),
    })?;
    if map.filled_columns() < 0.95 {
        return Err(MarginError::NoCrest {
            detail: format!(
                "the die covers only {:.0} % of the angles around the axis",
                100.0 * map.filled_columns()
            ),
        });
    }
    let anterior = fdi.is_some_and(|f| (1..=3).contains(&(f % 10)));
    let slope = if anterior {
        options.max_slope * 4.0 / 3.0
    } else {
        options.max_slope
    };
    let (mean_cost, rows) = map.best_loop(slope).ok_or_else(|| MarginError::NoCrest {
        detail: "no closed path around the axis".to_string(),
    })?;
    let loop_v: Vec<u32> = rows
        .iter()
        .enumerate()
        .filter_map(|(k, &j)| map.vertex(k, j))
        .collect();
    if loop_v.len() * 10 < map.columns * 9 || mean_cost > 1.0 {
        return Err(MarginError::NoCrest {
            detail: format!(
                "the cheapest loop around the axis crosses empty or flat ground (mean cost {mean_cost:.2})"
            ),
        });
    }

    let refined = refine::refine(&s, &sharp, &loop_v, a, options.refine_window_mm);
    let pts: Vec<V3> = refined.iter().map(|r| r.point).collect();
    let mut pts = refine::drop_backward(&pts, ax.centre, a);
    refine::smooth_loop(&mut pts, 2);
    let proj = refine::Projector::new(&s);
    let spacing = options.point_spacing_mm;
    let mut points = refine::resample_on_surface(&proj, &pts, spacing, ax.centre, a);
    // counter-clockwise seen from occlusal
    let mut signed = 0.0;
    for k in 0..points.len() {
        let p = points[k];
        let q = points[(k + 1) % points.len()];
        signed += dot(
            geom::cross(geom::sub(p, ax.centre), geom::sub(q, ax.centre)),
            a,
        );
    }
    if signed < 0.0 {
        points.reverse();
    }

    // confidence
    let crossed = refined.iter().filter(|r| r.found).count();
    let ambiguous = map.ambiguity(
        &rows,
        AMBIGUITY_BELOW_MM.0,
        AMBIGUITY_BELOW_MM.1,
        AMBIGUITY_SLACK,
    );
    let mut peaks: Vec<f64> = refined.iter().map(|r| r.peak).collect();
    let mp = peaks.len() / 2;
    let peak_med = *peaks.select_nth_unstable_by(mp, f64::total_cmp).1;
    let strong = refined
        .iter()
        .filter(|r| r.peak >= WEAK_PEAK_FRACTION * peak_med)
        .count() as f64
        / refined.len() as f64;
    let contrast = peak_med / background.max(1e-6);
    if contrast < MIN_CONTRAST {
        return Err(MarginError::NoCrest {
            detail: format!(
                "the sharpest loop around the axis is only {contrast:.2}× as sharp as the die around it (need {MIN_CONTRAST})"
            ),
        });
    }
    let c_contrast = ((contrast - MIN_CONTRAST) / (CLEAR_CONTRAST - MIN_CONTRAST)).clamp(0.0, 1.0);
    let c_axis = match ax.cue {
        AxisCue::OpenBase | AxisCue::RemovedBase => 1.0,
        AxisCue::Normals => 0.6,
    };
    let c_ambiguity = (1.0 - ambiguous / AMBIGUITY_FULL).clamp(0.0, 1.0).sqrt();
    let confidence = (strong * c_contrast.sqrt() * c_axis * c_ambiguity).clamp(0.0, 1.0);
    let mut why = Vec::new();
    if strong < 0.8 {
        why.push(format!(
            "the crest is weak or unclear on {:.0} % of the loop",
            100.0 * (1.0 - strong)
        ));
    }
    if c_contrast < 0.5 {
        why.push(format!(
            "the crest is only {contrast:.1}× as sharp as the die around it"
        ));
    }
    if ambiguous >= 0.3 * AMBIGUITY_FULL {
        why.push(format!(
            "a crest nearly as sharp runs {:.1}–{:.1} mm below the loop on {:.0} % of it (the loop may have left the margin there)",
            AMBIGUITY_BELOW_MM.0,
            AMBIGUITY_BELOW_MM.1,
            100.0 * ambiguous
        ));
    }
    if ax.cue == AxisCue::Normals {
        why.push("no base found: the insertion axis was guessed from the normals".to_string());
    }
    tracing::debug!(
        confidence,
        contrast,
        strong,
        mean_cost,
        crossed,
        ambiguous,
        points = points.len(),
        "margin detected"
    );
    Ok(MarginDetection {
        points,
        axis: a,
        confidence,
        reason: (confidence < 0.7 && !why.is_empty()).then(|| why.join("; ")),
    })
}
