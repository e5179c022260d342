//! Mesh validity of a crown: watertight, manifold, components, volume.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::topology::{MeshReport, boundary_loops};
use serde::{Deserialize, Serialize};

/// The validity checks a CAM-ready crown must pass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeshValidity {
    /// Every edge is shared by exactly two faces.
    pub watertight: bool,
    /// No edge is shared by more than two faces.
    pub manifold: bool,
    /// Watertight and every edge traversed in opposite directions by its two faces.
    pub oriented: bool,
    /// Face-connected components.
    pub components: usize,
    /// Signed volume, mm³ (> 0 = outward orientation).
    pub volume_mm3: f64,
    /// Vertices.
    pub vertices: usize,
    /// Triangles.
    pub faces: usize,
    /// Boundary loops (0 when closed).
    pub boundary_loops: usize,
}

/// Checks `mesh` (mm).
pub fn mesh_validity(mesh: &TriMesh) -> MeshValidity {
    let r = MeshReport::of(mesh);
    MeshValidity {
        watertight: r.watertight,
        manifold: r.non_manifold_edges == 0,
        oriented: r.closed_oriented,
        components: r.components,
        volume_mm3: r.signed_volume,
        vertices: r.vertices,
        faces: r.faces,
        boundary_loops: if r.boundary_edges == 0 {
            0
        } else {
            boundary_loops(mesh).len()
        },
    }
}
