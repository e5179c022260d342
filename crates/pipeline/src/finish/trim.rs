//! The outer anatomy cut along the margin line: the surface is split exactly where its height
//! above the margin (see [`MarginFrame`]) is zero, the occlusal side kept, and a band above the
//! rim moved so the rim lies on the margin line (smoothstep weight 1 at the rim, 0 at the band's
//! top), which gives a smooth emergence profile instead of a ledge.

use crownsmith_mesh::TriMesh;
use crownsmith_mesh::spatial::PointIndex;
use rayon::prelude::*;

use super::FinishError;
use super::cut::{boundary_loops_strict, cut_positive, largest_by_area};
use super::margin::MarginFrame;
use crate::linalg::{V3, sub};

/// The trimmed outer surface.
pub(crate) struct Outer {
    /// Outward faces, model-frame mm.
    pub mesh: TriMesh,
    /// The rim loop (on the margin line), in the direction the faces traverse it.
    pub rim: Vec<u32>,
}

/// Cuts `crown` (the reconstruction's largest component, outward, model-frame mm, median edge
/// `edge` mm) along the margin and blends a band of `band` mm.
pub(crate) fn trim(
    crown: &TriMesh,
    edge: f64,
    frame: &MarginFrame,
    band: f64,
) -> Result<Outer, FinishError> {
    // Marching cubes leaves tiny triangles where the surface passes near grid nodes.
    let crown = {
        let _g = tracing::info_span!("outer_remesh").entered();
        super::remesh::remesh(crown, edge)
    };
    let h: Vec<f64> = crown
        .positions
        .par_iter()
        .map(|p| frame.locate(p.map(f64::from)).h)
        .collect();
    let (piece, _) = cut_positive(&crown, &h, 0.25 * edge);
    if piece.faces.is_empty() {
        return Err(FinishError::Outer(
            "the reconstructed surface lies entirely below the margin line".into(),
        ));
    }
    let (mut mesh, _) = largest_by_area(&piece);
    let loops = boundary_loops_strict(&mesh).map_err(FinishError::Outer)?;
    if loops.is_empty() {
        return Err(FinishError::Outer(
            "the trimmed surface has no opening at the margin".into(),
        ));
    }
    if loops.len() > 1 {
        return Err(FinishError::Outer(format!(
            "the surface above the margin has {} openings (expected 1): the reconstruction dips below the margin line away from the rim",
            loops.len()
        )));
    }
    let rim = loops[0].clone();
    // Rim displacements onto the line; band vertices follow the nearest rim vertex's.
    let rim_pos: Vec<V3> = rim
        .iter()
        .map(|&v| mesh.positions[v as usize].map(f64::from))
        .collect();
    let targets = frame.rim_targets(&rim_pos);
    let disp: Vec<V3> = rim_pos
        .iter()
        .zip(&targets)
        .map(|(p, t)| sub(*t, *p))
        .collect();
    let index = PointIndex::new(
        &rim_pos
            .iter()
            .map(|p| p.map(|v| v as f32))
            .collect::<Vec<_>>(),
    );
    let mut is_rim = vec![false; mesh.positions.len()];
    for &v in &rim {
        is_rim[v as usize] = true;
    }
    let mut rim_slot = vec![usize::MAX; mesh.positions.len()];
    for (k, &v) in rim.iter().enumerate() {
        rim_slot[v as usize] = k;
    }
    // Each vertex's blend reads only the rim: in parallel.
    mesh.positions
        .par_iter_mut()
        .enumerate()
        .for_each(|(vi, p)| {
            let q = p.map(f64::from);
            if rim_slot[vi] != usize::MAX {
                // Exactly onto the line.
                *p = targets[rim_slot[vi]].map(|v| v as f32);
                return;
            }
            let w = if is_rim[vi] {
                1.0
            } else {
                let hh = frame.locate(q).h;
                if hh >= band {
                    return;
                }
                let t = (1.0 - hh.max(0.0) / band).clamp(0.0, 1.0);
                t * t * (3.0 - 2.0 * t)
            };
            // Inverse-distance blend of the 4 nearest rim displacements (no seams in the band).
            let near = index.knn(*p, 4);
            if near.is_empty() {
                return;
            }
            let mut d = [0.0f64; 3];
            let mut wsum = 0.0;
            for (k, dist) in near {
                let wk = 1.0 / (f64::from(dist) + 1e-3).powi(2);
                for c in 0..3 {
                    d[c] += wk * disp[k][c];
                }
                wsum += wk;
            }
            let d = d.map(|x| x / wsum);
            *p = [q[0] + w * d[0], q[1] + w * d[1], q[2] + w * d[2]].map(|v| v as f32);
        });
    let mut rim = rim;
    super::rim::insert_corners(&mut mesh, &mut rim, frame);
    Ok(Outer { mesh, rim })
}
