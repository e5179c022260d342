//! The error type of the surface stage.

/// What can go wrong in DPSR or marching cubes.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DpsrError {
    /// Resolution outside the supported range or odd.
    #[error("DPSR resolution {0} is not supported: use an even resolution between {min} and {max} (64–384 in practice)", min = crate::MIN_RESOLUTION, max = crate::MAX_RESOLUTION)]
    Resolution(usize),
    /// σ negative or not finite.
    #[error(
        "DPSR sigma {0} is invalid: use a finite σ ≥ 0 (SAP units; 2 for predictions, 0 for dense ground truth)"
    )]
    Sigma(f64),
    /// Points and normals differ in length.
    #[error("{points} points but {normals} normals: give one normal per point")]
    LengthMismatch {
        /// Number of points.
        points: usize,
        /// Number of normals.
        normals: usize,
    },
    /// No point to reconstruct from.
    #[error("no oriented points: DPSR needs at least one point with a normal")]
    NoPoints,
    /// A point lies outside the unit cube [0, 1)³ or is not finite.
    #[error(
        "point {index} at {position:?} is outside the unit cube [0, 1)³; map the points with `UnitCube::to_unit` and drop or clamp the ones outside"
    )]
    OutsideCube {
        /// Point index.
        index: usize,
        /// Its coordinates (unit-cube frame).
        position: [f32; 3],
    },
    /// A normal is not finite.
    #[error("normal {index} is not finite ({normal:?}); normals must be finite unit vectors")]
    BadNormal {
        /// Normal index.
        index: usize,
        /// The value.
        normal: [f32; 3],
    },
    /// The field is flat (e.g. all normals zero or cancelling): no surface can be normalised.
    #[error(
        "the indicator field is degenerate (|φ(corner) − mean φ(points)| = {0:e}); the normals are zero or cancel out"
    )]
    Degenerate(f64),
    /// A grid value is not finite.
    #[error("grid value at node {index} is not finite; marching cubes needs a finite field")]
    NonFiniteGrid {
        /// Flat node index.
        index: usize,
    },
    /// The marching-cubes lattice step is out of range for the grid.
    #[error(
        "mesh step {step} is not supported on a {res}³ grid: use 1 (every node) to {max} with at least 2 lattice nodes per axis",
        max = crate::lattice::MAX_STEP
    )]
    MeshStep {
        /// The step asked for.
        step: usize,
        /// The grid's resolution.
        res: usize,
    },
    /// An FFT plan failed (should not happen with validated sizes).
    #[error("FFT failed: {0}")]
    Fft(String),
}
