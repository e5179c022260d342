//! Trilinear, periodic rasterisation of point values onto a grid (the SAP convention).

/// The 8 trilinear corners of a unit-cube point on a periodic `res³` grid: flat node indices and
/// weights. `i0 = floor(p·r)`, `f = p·r − i0`, `i1 = (i0 + 1) mod r`; corner `c` takes bit 2 for
/// x, bit 1 for y, bit 0 for z (set → `i1`, weight `f`; unset → `i0`, weight `1 − f`).
pub fn corners(p: [f32; 3], res: usize) -> ([usize; 8], [f32; 8]) {
    let r = res as f32;
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut f = [0f32; 3];
    for d in 0..3 {
        let s = p[d] * r;
        let fl = s.floor();
        f[d] = s - fl;
        let i = (fl as i64).rem_euclid(res as i64) as usize;
        i0[d] = i;
        i1[d] = (i + 1) % res;
    }
    let mut idx = [0usize; 8];
    let mut w = [0f32; 8];
    for c in 0..8 {
        let bx = (c >> 2) & 1;
        let by = (c >> 1) & 1;
        let bz = c & 1;
        let ix = if bx == 1 { i1[0] } else { i0[0] };
        let iy = if by == 1 { i1[1] } else { i0[1] };
        let iz = if bz == 1 { i1[2] } else { i0[2] };
        idx[c] = (ix * res + iy) * res + iz;
        let wx = if bx == 1 { f[0] } else { 1.0 - f[0] };
        let wy = if by == 1 { f[1] } else { 1.0 - f[1] };
        let wz = if bz == 1 { f[2] } else { 1.0 - f[2] };
        w[c] = wx * wy * wz;
    }
    (idx, w)
}

/// Scatter-add `values[n]` at `points[n]` into `grid` (flat `res³`, zeroed by the caller).
pub fn scatter(
    grid: &mut [f32],
    res: usize,
    corners_of: &[([usize; 8], [f32; 8])],
    values: impl Fn(usize) -> f32,
) {
    debug_assert_eq!(grid.len(), res * res * res);
    for (n, (idx, w)) in corners_of.iter().enumerate() {
        let v = values(n);
        for c in 0..8 {
            grid[idx[c]] += w[c] * v;
        }
    }
}
