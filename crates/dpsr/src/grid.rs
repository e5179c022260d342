//! [`Grid3`] (a cubic scalar grid) and [`UnitCube`] (the mm box ↔ unit cube map).

/// A scalar field on an `r × r × r` grid of nodes.
///
/// Flattening: node `(i, j, k)` is `data[(i·r + j)·r + k]` — `i` along x (slowest), `k` along z
/// (fastest), the order of a C-contiguous numpy array `[x, y, z]`. Node `(i, j, k)` sits at
/// `(i, j, k) / r` in the unit cube; the grid is periodic (node `r` is node 0) for DPSR.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid3 {
    res: usize,
    data: Vec<f32>,
}

impl Grid3 {
    /// A grid filled with `value`.
    pub fn filled(res: usize, value: f32) -> Grid3 {
        Grid3 {
            res,
            data: vec![value; res * res * res],
        }
    }

    /// Wrap existing data; `None` when `data.len() != res³`.
    pub fn from_vec(res: usize, data: Vec<f32>) -> Option<Grid3> {
        (data.len() == res * res * res).then_some(Grid3 { res, data })
    }

    /// Resolution `r`.
    pub fn res(&self) -> usize {
        self.res
    }

    /// Flat data (see the type docs for the order).
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Mutable flat data.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Value at node `(i, j, k)`; panics when out of range (callers iterate within `res`).
    pub fn at(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[(i * self.res + j) * self.res + k]
    }

    /// Trilinear, periodic interpolation at a unit-cube point (the SAP convention).
    pub fn interpolate(&self, p: [f32; 3]) -> f32 {
        let (idx, w) = crate::rasterize::corners(p, self.res);
        let mut v = 0.0f32;
        for c in 0..8 {
            v += w[c] * self.data[idx[c]];
        }
        v
    }
}

/// An axis-aligned cube in millimetres mapped to the unit cube `[0, 1)³`:
/// `u = (p − center) / side + 0.5`.
///
/// The pipeline chooses the cube around the crown (e.g. 22 mm); callers then never handle grid
/// indices: [`UnitCube::to_unit`] before DPSR, [`UnitCube::node_to_mm`] for marching cubes output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitCube {
    /// Centre of the cube, mm (caller's frame).
    pub center: [f64; 3],
    /// Side length, mm.
    pub side: f64,
}

impl UnitCube {
    /// Map a point in mm to unit-cube coordinates.
    pub fn to_unit(&self, p: [f64; 3]) -> [f64; 3] {
        [
            (p[0] - self.center[0]) / self.side + 0.5,
            (p[1] - self.center[1]) / self.side + 0.5,
            (p[2] - self.center[2]) / self.side + 0.5,
        ]
    }

    /// Map unit-cube coordinates back to mm.
    pub fn to_mm(&self, u: [f64; 3]) -> [f64; 3] {
        [
            (u[0] - 0.5) * self.side + self.center[0],
            (u[1] - 0.5) * self.side + self.center[1],
            (u[2] - 0.5) * self.side + self.center[2],
        ]
    }

    /// Map fractional grid-node coordinates (node units, `0..r`) of a grid of resolution `res` to mm.
    pub fn node_to_mm(&self, node: [f64; 3], res: usize) -> [f64; 3] {
        let r = res as f64;
        self.to_mm([node[0] / r, node[1] / r, node[2] / r])
    }

    /// Voxel edge length in mm at resolution `res`.
    pub fn voxel_mm(&self, res: usize) -> f64 {
        self.side / res as f64
    }

    /// Map points (mm) and keep those strictly inside `[margin, 1 − margin)³`. Returns the unit
    /// coordinates and the kept original indices.
    pub fn points_to_unit(&self, points: &[[f32; 3]], margin: f64) -> (Vec<[f32; 3]>, Vec<usize>) {
        let mut out = Vec::with_capacity(points.len());
        let mut kept = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            let u = self.to_unit(p.map(f64::from));
            if u.iter().all(|&v| v >= margin && v < 1.0 - margin) {
                out.push(u.map(|v| v as f32));
                kept.push(i);
            }
        }
        (out, kept)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_cube_round_trip() {
        let c = UnitCube {
            center: [10.0, -3.0, 2.5],
            side: 22.0,
        };
        let p = [12.0, -1.0, 0.0];
        let u = c.to_unit(p);
        let back = c.to_mm(u);
        for d in 0..3 {
            assert!((back[d] - p[d]).abs() < 1e-12);
        }
        assert_eq!(c.to_unit(c.center), [0.5, 0.5, 0.5]);
        let corner = c.node_to_mm([0.0, 0.0, 0.0], 128);
        assert!((corner[0] - (10.0 - 11.0)).abs() < 1e-12);
    }
}
