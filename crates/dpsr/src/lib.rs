//! # crownsmith-dpsr
//!
//! The surface stage of crownsmith: the forward pass of differentiable Poisson surface
//! reconstruction (DPSR, *Shape as Points*) from oriented points to an indicator grid ψ, and
//! marching cubes from ψ to an indexed, outward-oriented [`TriMesh`](crownsmith_mesh::TriMesh).
//! It does not learn anything and has no gradients: training uses the PyTorch twin in `export/`,
//! and both are held to the same golden fixtures (`tests/data/dpsr/`).
//!
//! # Conventions (identical to the reference implementation)
//! - Points `p ∈ [0, 1)³`; grid of `r³` nodes, node `(i, j, k)` at `(i, j, k)/r`, periodic;
//!   see [`Grid3`] for the flattening order. Map millimetres with [`UnitCube`].
//! - Each normal component is scattered with trilinear weights (`i0 = ⌊p r⌋`, `f = p r − i0`,
//!   `i1 = (i0 + 1) mod r`).
//! - Integer frequencies `k` (fftfreq · r on x and y, rfftfreq · r on z), `ω = 2πk`, Gaussian
//!   `G = exp(−2σ²|k|²/r²)`; `Φ̂ = Σ_d −i ω_d G V̂_d / (−|ω|² + 10⁻⁶)`, `Φ̂(0) = 0`, `φ = F⁻¹Φ̂`.
//! - `ψ = −0.5 (φ − m) / |φ(0,0,0) − m|` with `m` the mean of φ interpolated at the points:
//!   ψ ≈ 0 on the surface, ψ(corner) = +0.5, **negative inside**.
//!
//! # Performance and memory
//! Real-to-complex transforms (`realfft`) along z and complex transforms along y and x, each pass
//! parallel over lines with rayon: 3 forward and 1 inverse 3-D transforms per solve (the y and z
//! components share their last pass). Memory is about `8 r³ + 32 r² (r/2 + 1)` bytes (≈ 400 MB at
//! 256³, 50 MB at 128³); see `spectral.rs`.
//! Resolutions from [`MIN_RESOLUTION`] to [`MAX_RESOLUTION`] (even) are accepted; 64–384 is the
//! useful range.
//!
//! ```
//! use crownsmith_dpsr::{Dpsr, marching_cubes};
//! use crownsmith_mesh::topology::MeshReport;
//! // Oriented points on a sphere of radius 0.3 around the cube centre.
//! let (mut pts, mut nrm) = (Vec::new(), Vec::new());
//! for a in 0..40 {
//!     for b in 0..80 {
//!         let (t, p) = (std::f32::consts::PI * (a as f32 + 0.5) / 40.0, std::f32::consts::PI * b as f32 / 40.0);
//!         let n = [t.sin() * p.cos(), t.sin() * p.sin(), t.cos()];
//!         pts.push([0.5 + 0.3 * n[0], 0.5 + 0.3 * n[1], 0.5 + 0.3 * n[2]]);
//!         nrm.push(n);
//!     }
//! }
//! let psi = Dpsr::new(32, 2.0)?.solve(&pts, &nrm)?;
//! assert!(psi.at(16, 16, 16) < 0.0 && (psi.at(0, 0, 0) - 0.5).abs() < 1e-5);
//! let mesh = marching_cubes(&psi, 0.0)?;
//! assert!(MeshReport::of(&mesh).watertight);
//! # Ok::<(), crownsmith_dpsr::DpsrError>(())
//! ```
#![deny(unsafe_code)]
#![warn(missing_docs)]
// Index loops over x, y, z read better than iterator chains in geometry code.
#![allow(clippy::needless_range_loop)]

mod error;
mod grid;
pub mod lattice;
pub mod marching_cubes;
pub mod marching_cubes_tables;
pub mod rasterize;
pub mod spectral;

pub use error::DpsrError;
pub use grid::{Grid3, UnitCube};
pub use lattice::marching_cubes_coarse;
pub use marching_cubes::{marching_cubes, marching_cubes_with};
pub use spectral::{Dpsr, DpsrTimings};

/// `n` oriented points on a sphere (Fibonacci lattice: deterministic, near-uniform), with exact
/// outward unit normals; positions in the caller's unit (`center`, `radius`). Used by the
/// benchmarks, the timing probe and tests as the standard input.
pub fn fibonacci_sphere(n: usize, center: [f64; 3], radius: f64) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let t = golden * i as f64;
            let d = [r * t.cos(), r * t.sin(), z];
            let p = [
                center[0] + radius * d[0],
                center[1] + radius * d[1],
                center[2] + radius * d[2],
            ];
            (p.map(|v| v as f32), d.map(|v| v as f32))
        })
        .unzip()
}

/// Smallest accepted resolution.
pub const MIN_RESOLUTION: usize = 8;
/// Largest accepted resolution (memory ≈ 3.7 GB at 512³).
pub const MAX_RESOLUTION: usize = 512;

/// Reconstruct a mesh in millimetres from oriented points in millimetres: map with `cube`, run
/// DPSR, extract ψ = 0 on every `mesh_step`-th grid node with the vertices snapped onto the full
/// grid's level set ([`marching_cubes_coarse`]; 1 = every node), map vertices back. Points
/// outside the cube (with a 1-voxel margin) are dropped; the returned count says how many were
/// kept.
///
/// # Errors
/// Any [`DpsrError`] (e.g. [`DpsrError::NoPoints`] when no point is inside the cube,
/// [`DpsrError::MeshStep`] for a bad step).
pub fn reconstruct_mm(
    dpsr: &Dpsr,
    cube: &UnitCube,
    points_mm: &[[f32; 3]],
    normals: &[[f32; 3]],
    mesh_step: usize,
) -> Result<
    (
        crownsmith_mesh::TriMesh,
        usize,
        DpsrTimings,
        std::time::Duration,
    ),
    DpsrError,
> {
    if points_mm.len() != normals.len() {
        return Err(DpsrError::LengthMismatch {
            points: points_mm.len(),
            normals: normals.len(),
        });
    }
    let margin = 1.0 / dpsr.res() as f64;
    let (unit, kept) = cube.points_to_unit(points_mm, margin);
    let kept_normals: Vec<[f32; 3]> = kept.iter().map(|&i| normals[i]).collect();
    let (psi, timings) = dpsr.solve_timed(&unit, &kept_normals)?;
    let start = std::time::Instant::now();
    let res = dpsr.res();
    let mesh = marching_cubes_coarse(&psi, 0.0, mesh_step, |n| cube.node_to_mm(n, res))?;
    Ok((mesh, kept.len(), timings, start.elapsed()))
}
