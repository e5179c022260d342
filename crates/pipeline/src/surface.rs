//! Stages 4–5, surface: the model's predicted oriented points (model units) back to model-frame
//! mm, DPSR in the manifest's cube, marching cubes at ψ = 0 on every `mesh_step`-th node with
//! the vertices snapped onto the full grid's surface.

use std::time::Duration;

use crownsmith_dpsr::{Dpsr, UnitCube, reconstruct_mm};
use crownsmith_mesh::TriMesh;
use crownsmith_model::{Manifest, ModelOutput};

use crate::PipelineError;
use crate::context::Frame;

/// The reconstructed outer surface and what came with it.
pub(crate) struct Surface {
    /// Marching-cubes mesh, model-frame mm.
    pub mesh: TriMesh,
    /// Predicted points used, model-frame mm.
    pub points: Vec<[f32; 3]>,
    /// Their unit normals (model frame).
    pub normals: Vec<[f32; 3]>,
    /// DPSR time (rasterise, FFT, solve, normalise).
    pub dpsr: Duration,
    /// Marching-cubes time.
    pub mc: Duration,
    /// Findings for the user.
    pub warnings: Vec<String>,
}

/// Reconstructs the surface of `out` (model units, frame `frame`) with `solver`, extracted on
/// every `mesh_step`-th grid node.
///
/// # Errors
/// [`PipelineError::Surface`] when DPSR fails or marching cubes finds no surface.
pub(crate) fn reconstruct(
    solver: &Dpsr,
    mesh_step: usize,
    manifest: &Manifest,
    frame: &Frame,
    out: &ModelOutput,
) -> Result<Surface, PipelineError> {
    let sc = frame.scale;
    let mut points = Vec::with_capacity(out.points.len() / 3);
    let mut normals = Vec::with_capacity(out.points.len() / 3);
    for (p, n) in out.points.chunks_exact(3).zip(out.normals.chunks_exact(3)) {
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if !(l.is_finite() && l > 1e-6) {
            continue;
        }
        points.push([
            (f64::from(p[0]) / sc) as f32,
            (f64::from(p[1]) / sc) as f32,
            (f64::from(p[2]) / sc) as f32,
        ]);
        normals.push([n[0] / l, n[1] / l, n[2] / l]);
    }
    let c = manifest.dpsr.cube_center_model;
    let cube = UnitCube {
        center: [c[0] / sc, c[1] / sc, c[2] / sc],
        side: manifest.dpsr.cube_side_mm,
    };
    let (mesh, kept, dt, mc) = reconstruct_mm(solver, &cube, &points, &normals, mesh_step)
        .map_err(|e| PipelineError::Surface(e.to_string()))?;
    let mut warnings = Vec::new();
    if kept < points.len() {
        warnings.push(format!(
            "{} of {} predicted points fell outside the {} mm reconstruction cube and were ignored",
            points.len() - kept,
            points.len(),
            cube.side
        ));
    }
    if mesh.faces.is_empty() {
        return Err(PipelineError::Surface(
            "marching cubes found no surface in the predicted field (the model output is degenerate)".into(),
        ));
    }
    Ok(Surface {
        mesh,
        points,
        normals,
        dpsr: dt.total(),
        mc,
        warnings,
    })
}
