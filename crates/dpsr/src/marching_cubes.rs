//! Marching cubes on a [`Grid3`] → indexed [`TriMesh`].
//!
//! Written in this crate because the crates.io `marching-cubes` crate is broken (inverted edge
//! test, out-of-bounds reads) and the alternatives return triangle soup or are not marching cubes;
//! see `marching_cubes_tables.rs` for how the case table is derived.
//!
//! # Behaviour
//! - A node is *inside* when its value is `< level`; triangles are wound counter-clockwise seen
//!   from outside (normals toward increasing values), so a closed ψ surface (inside negative) has
//!   positive signed volume.
//! - One vertex per crossed grid edge, shared by all cells around that edge; vertex positions are
//!   linear interpolations along the edge, never NaN (a crossed edge has `v0 < level ≤ v1` or the
//!   reverse, so the denominator is non-zero). Values exactly at `level` count as outside; this can
//!   produce zero-area triangles but no topological defect.
//! - The output is edge-manifold for any finite field (each edge in at most two triangles);
//!   it is closed wherever the surface does not reach the grid boundary.
//! - Non-finite grid values are an error.
//!
//! Memory: O(r²) for the edge caches plus one byte per node for the inside flags, and the output.

use crate::marching_cubes_tables::{CORNERS, EDGES, table};
use crate::{DpsrError, Grid3};
use crownsmith_mesh::TriMesh;

/// Extract the `level` iso-surface; vertex positions are `to_world([i, j, k])` of the fractional
/// node coordinates (node units, `0..r−1`).
///
/// # Errors
/// [`DpsrError::NonFiniteGrid`] when a value is NaN or infinite.
pub fn marching_cubes_with(
    grid: &Grid3,
    level: f32,
    to_world: impl Fn([f64; 3]) -> [f64; 3],
) -> Result<TriMesh, DpsrError> {
    let _span = tracing::debug_span!("marching_cubes", res = grid.res()).entered();
    let r = grid.res();
    let data = grid.data();
    if let Some(index) = data.iter().position(|v| !v.is_finite()) {
        return Err(DpsrError::NonFiniteGrid { index });
    }
    let mut mesh = TriMesh::default();
    if r < 2 {
        return Ok(mesh);
    }
    let inside: Vec<u8> = data.iter().map(|&v| u8::from(v < level)).collect();
    // Per node row (i, j): 0 all outside, 1 all inside, 2 mixed.
    let row_state: Vec<u8> = inside
        .chunks(r)
        .map(|row| {
            let s = row.iter().map(|&b| u32::from(b)).sum::<u32>();
            if s == 0 {
                0
            } else if s == r as u32 {
                1
            } else {
                2
            }
        })
        .collect();
    let tbl = table();
    let none = u32::MAX;
    let plane = r * r;
    // Edge caches: x-edges of the current slab, y/z edges of the low and high planes.
    let mut x_cache = vec![none; plane];
    let mut lo = (vec![none; plane], vec![none; plane]);
    let mut hi = (vec![none; plane], vec![none; plane]);
    let node = |i: usize, j: usize, k: usize| (i * r + j) * r + k;

    for i in 0..r - 1 {
        x_cache.fill(none);
        for j in 0..r - 1 {
            let rows = [
                row_state[i * r + j],
                row_state[i * r + j + 1],
                row_state[(i + 1) * r + j],
                row_state[(i + 1) * r + j + 1],
            ];
            if rows.iter().all(|&s| s == 0) || rows.iter().all(|&s| s == 1) {
                continue;
            }
            for k in 0..r - 1 {
                let mut cfg = 0usize;
                for (c, o) in CORNERS.iter().enumerate() {
                    cfg |= usize::from(inside[node(i + o[0], j + o[1], k + o[2])]) << c;
                }
                if cfg == 0 || cfg == 255 {
                    continue;
                }
                for poly in &tbl[cfg] {
                    let mut ids = [0u32; 13];
                    let mut centre = [0f64; 3];
                    for &e in &poly.edges {
                        let (c0, _, axis) = EDGES[e as usize];
                        let o = CORNERS[c0 as usize];
                        let (ni, nj, nk) = (i + o[0], j + o[1], k + o[2]);
                        let slot = nj * r + nk;
                        let cache = match axis {
                            0 => &mut x_cache[slot],
                            1 => {
                                if o[0] == 0 {
                                    &mut lo.0[slot]
                                } else {
                                    &mut hi.0[slot]
                                }
                            }
                            _ => {
                                if o[0] == 0 {
                                    &mut lo.1[slot]
                                } else {
                                    &mut hi.1[slot]
                                }
                            }
                        };
                        if *cache == none {
                            let a = node(ni, nj, nk);
                            let step = [
                                usize::from(axis == 0),
                                usize::from(axis == 1),
                                usize::from(axis == 2),
                            ];
                            let b = node(ni + step[0], nj + step[1], nk + step[2]);
                            let (v0, v1) = (f64::from(data[a]), f64::from(data[b]));
                            let t = ((f64::from(level) - v0) / (v1 - v0)).clamp(0.0, 1.0);
                            let p = [
                                ni as f64 + t * step[0] as f64,
                                nj as f64 + t * step[1] as f64,
                                nk as f64 + t * step[2] as f64,
                            ];
                            *cache = mesh.positions.len() as u32;
                            mesh.positions.push(to_world(p).map(|v| v as f32));
                        }
                        ids[e as usize] = *cache;
                        if poly.center {
                            let p = mesh.positions[*cache as usize];
                            for d in 0..3 {
                                centre[d] += f64::from(p[d]) / poly.edges.len() as f64;
                            }
                        }
                    }
                    if poly.center {
                        ids[12] = mesh.positions.len() as u32;
                        mesh.positions.push(centre.map(|v| v as f32));
                    }
                    for t in &poly.triangles {
                        mesh.faces.push([
                            ids[t[0] as usize],
                            ids[t[1] as usize],
                            ids[t[2] as usize],
                        ]);
                    }
                }
            }
        }
        std::mem::swap(&mut lo, &mut hi);
        hi.0.fill(none);
        hi.1.fill(none);
    }
    Ok(mesh)
}

/// Extract the `level` iso-surface with vertices in unit-cube coordinates (node / r).
///
/// # Errors
/// [`DpsrError::NonFiniteGrid`].
pub fn marching_cubes(grid: &Grid3, level: f32) -> Result<TriMesh, DpsrError> {
    let r = grid.res() as f64;
    marching_cubes_with(grid, level, |p| [p[0] / r, p[1] / r, p[2] / r])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crownsmith_mesh::topology::MeshReport;

    fn field(r: usize, mut f: impl FnMut(f64, f64, f64) -> f32) -> Grid3 {
        let mut d = Vec::with_capacity(r * r * r);
        for i in 0..r {
            for j in 0..r {
                for k in 0..r {
                    d.push(f(i as f64, j as f64, k as f64));
                }
            }
        }
        Grid3::from_vec(r, d).unwrap()
    }

    #[test]
    fn sphere_is_closed_and_outward() {
        let g = field(40, |x, y, z| {
            (((x - 19.3).powi(2) + (y - 20.1).powi(2) + (z - 18.7).powi(2)).sqrt() - 12.0) as f32
        });
        let m = marching_cubes(&g, 0.0).unwrap();
        let rep = MeshReport::of(&m);
        assert!(rep.watertight && rep.closed_oriented, "{rep:?}");
        assert_eq!(rep.components, 1);
        let v = rep.signed_volume * 40f64.powi(3);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 12f64.powi(3);
        assert!((v - exact).abs() / exact < 0.02, "{v} vs {exact}");
    }

    #[test]
    fn random_noise_is_manifold() {
        let mut state = 0x2545F4914F6CDD1Du64;
        let g = field(24, |_, _, _| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 1000) as f32 / 1000.0 - 0.5
        });
        let m = marching_cubes(&g, 0.0).unwrap();
        let rep = MeshReport::of(&m);
        assert_eq!(rep.non_manifold_edges, 0);
        assert_eq!(rep.inconsistent_edges, 0);
        assert!(m.positions.iter().all(|p| p.iter().all(|v| v.is_finite())));
        assert!(rep.faces > 1000);
    }

    #[test]
    fn exact_zeros_at_nodes() {
        // Integer-valued field with many nodes exactly at the level.
        let g = field(20, |x, y, z| {
            ((x as i64 % 3) - 1 + (y as i64 % 2) - (z as i64 % 2)) as f32
        });
        let m = marching_cubes(&g, 0.0).unwrap();
        let rep = MeshReport::of(&m);
        assert_eq!(rep.non_manifold_edges, 0);
        assert_eq!(rep.inconsistent_edges, 0);
        assert!(m.positions.iter().all(|p| p.iter().all(|v| v.is_finite())));
    }

    #[test]
    fn nan_is_an_error() {
        let mut g = Grid3::filled(8, 1.0);
        g.data_mut()[17] = f32::NAN;
        assert!(matches!(
            marching_cubes(&g, 0.0),
            Err(DpsrError::NonFiniteGrid { index: 17 })
        ));
    }
}
