//! [`MarginError`]: why no margin loop could be found.

use crownsmith_mesh::MeshError;

/// Why [`detect_margin`](crate::detect_margin) found no margin loop. Each variant's doc says what
/// to do about it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MarginError {
    /// The die mesh is invalid (index out of range, non-finite coordinate). Fix the export.
    #[error("invalid die mesh: {0}")]
    Mesh(#[from] MeshError),
    /// Too few triangles to hold a crest; send the die as a triangle mesh, not a point set.
    #[error(
        "die has {faces} triangles, fewer than the {min} needed; send a triangle mesh of the whole die"
    )]
    TooFewFaces {
        /// Triangles in the die.
        faces: usize,
        /// [`DetectOptions::min_faces`](crate::DetectOptions::min_faces).
        min: usize,
    },
    /// More triangles than [`DetectOptions::max_faces`](crate::DetectOptions::max_faces); decimate
    /// the die or raise the limit.
    #[error("die has {faces} triangles, more than the limit {max}; decimate it or raise max_faces")]
    TooManyFaces {
        /// Triangles in the die.
        faces: usize,
        /// The limit.
        max: usize,
    },
    /// The die is too small (or flat) along or across its insertion axis to hold a margin; check
    /// the units (mm) and that the file is the die.
    #[error(
        "die too small for a margin: {height_mm:.2} mm along the axis (min {min_height_mm}), {width_mm:.2} mm across (min {min_width_mm}); check that it is a die in mm"
    )]
    DieTooSmall {
        /// Extent along the estimated insertion axis, mm.
        height_mm: f64,
        /// Extent across the axis, mm.
        width_mm: f64,
        /// The required height, mm.
        min_height_mm: f64,
        /// The required width, mm.
        min_width_mm: f64,
    },
    /// The die is larger than [`DetectOptions::max_extent_mm`](crate::DetectOptions::max_extent_mm)
    /// along or across its axis: not a single die, or not in mm. Crop the die or convert to mm.
    #[error(
        "die too large for a single tooth: {extent_mm:.1} mm (max {max_extent_mm}); crop the die or check that it is in mm"
    )]
    DieTooLarge {
        /// Largest extent along or across the estimated axis, mm.
        extent_mm: f64,
        /// The limit, mm.
        max_extent_mm: f64,
    },
    /// An option is out of its range; its doc on [`DetectOptions`](crate::DetectOptions) gives it.
    #[error("option {name} = {value} is out of range ({range}); see DetectOptions")]
    InvalidOption {
        /// Field name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The accepted range.
        range: &'static str,
    },
    /// No closed crest winds around the insertion axis (`detail` says where the search stopped);
    /// mark the margin by hand.
    #[error("no margin crest found around the insertion axis: {detail}; mark the margin by hand")]
    NoCrest {
        /// What was missing.
        detail: String,
    },
}
