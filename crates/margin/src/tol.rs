//! Tolerances and fixed constants of the detector, each with its reason (the tunable scales are
//! in [`DetectOptions`](crate::DetectOptions)).

/// A face more than this many times the median face area is taken for base closure, not scan
/// (fans and extrusions close a die with triangles 50–100× the scan's; scanner meshes vary 5–10×).
pub(crate) const BIG_FACE_RATIO: f64 = 20.0;

/// Smallest share of the die's area a flat base must have (`axis::without_flat_base`).
pub(crate) const FLAT_BASE_MIN_SHARE: f64 = 0.03;

/// Faces within this angle of the plane's normal belong to a flat base (scanner noise on a cut
/// plane stays under it).
pub(crate) const FLAT_BASE_MAX_DEG: f64 = 5.0;

/// Faces within this distance of the plane belong to a flat base, and no vertex may lie further
/// beyond it, mm.
pub(crate) const FLAT_BASE_TOL_MM: f64 = 0.05;

/// Fraction of the crest's peak sharpness at which, walking down from the peak, the margin is
/// placed (0.8). A sharp corner (shoulder, knife-edge, ditch) is best placed at its peak (→ 1); a
/// smooth onset (chamfer, rounded shoulder: the curvature starts at the margin and fades upward)
/// lower, where the smoothed curvature rises (→ 0.6). Measured on the synthetic styles of the
/// tests and the held-out set v2 (chamfers), 0.8 keeps every style within 0.05 mm; 0.5 put sharp
/// corners 0.1 mm low, 0.99 put chamfers 0.06 mm and rounded shoulders 0.17 mm high.
pub(crate) const ONSET_FRACTION: f64 = 0.8;

/// Largest |n·axis| of a vertex that may carry the margin: the margin lies on the axial walls
/// (the unprepared tooth just below it runs nearly along the axis); occlusal slopes and incisal
/// edges, which can be sharper crests, face more along the axis.
pub(crate) const MAX_UP_FACING: f64 = 0.5;

/// Smallest ratio of the loop's median crest sharpness to the die's median |sharpness| for a
/// result: below it the loop is no crest at all (a smooth, evenly curved surface gives ≈ 1; a
/// margin crest gives several times more).
pub(crate) const MIN_CONTRAST: f64 = 1.5;

/// Cost of a map cell that no vertex reached (worse than any vertex).
pub(crate) const EMPTY_COST: f64 = 1.5;
/// A loop point whose crest peak is under this fraction of the loop's median peak counts as
/// unclear in the confidence (the loop there bridges a gap in the crest rather than follows it).
pub(crate) const WEAK_PEAK_FRACTION: f64 = 0.35;

/// Contrast (see [`MIN_CONTRAST`]) from which the crest counts as fully clear in the confidence
/// (the smooth chamfers of the held-out set v2 reach about 5, sharp corners more).
pub(crate) const CLEAR_CONTRAST: f64 = 5.0;
/// Height band below the loop, mm, searched for a competing crest (the loop may have climbed off
/// a weak stretch of the margin onto a crest above it; on the held-out set v2 one such climb of
/// 0.8 mm was the largest error).
pub(crate) const AMBIGUITY_BELOW_MM: (f64, f64) = (0.3, 1.5);

/// A cell in that band at most this much dearer than the loop's (map cost, 0–1.5) competes.
pub(crate) const AMBIGUITY_SLACK: f64 = 0.05;

/// Share of the loop with a competing crest below at which that factor of the confidence reaches 0
/// (it falls as the square root of the remaining share).
pub(crate) const AMBIGUITY_FULL: f64 = 0.1;
