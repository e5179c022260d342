//! The minimum-cost closed loop around the axis, on the unrolled (angle, height) map.
//!
//! Every usable vertex is splatted into the cells of a `columns × rows` map (angle around the axis,
//! height along it) keeping, per cell, its lowest cost and that vertex. Dynamic programming then
//! finds, for a start row in column 0, the cheapest path that visits every column once, moves at
//! most `max_slope` in height per unit of length around the axis, and returns to its start row;
//! the cost of a step is its length (mm) times the mean cost of its two cells. A first pass over
//! two laps without a fixed start proposes start rows; the best closed path over those and the
//! cheapest rows of column 0 wins.

use std::f64::consts::TAU;

use crate::geom::{V3, dot, sub};
use crate::tol::EMPTY_COST;

/// The unrolled cost map.
pub(crate) struct CostMap {
    pub columns: usize,
    pub rows: usize,
    pub row_mm: f64,
    /// Length of one column around the axis at the typical radius, mm.
    pub arc_mm: f64,
    cost: Vec<f64>,
    vertex: Vec<u32>,
}

/// Cylindrical coordinates of a point: angle in `[0, 2π)`, height and radius (mm).
pub(crate) fn cylindrical(p: V3, centre: V3, axis: V3, e1: V3, e2: V3) -> (f64, f64, f64) {
    let q = sub(p, centre);
    let h = dot(q, axis);
    let x = dot(q, e1);
    let y = dot(q, e2);
    let mut th = y.atan2(x);
    if th < 0.0 {
        th += TAU;
    }
    (th, h, x.hypot(y))
}

impl CostMap {
    /// Build the map from usable vertices `(angle, height, radius, cost, vertex)`; `splat_mm` is the
    /// half-size of each vertex's footprint (about one edge length); the costs are then smoothed
    /// with a Gaussian of `sigma_mm` (around the axis and along it; the walls near the margin are
    /// close to isometric with the map).
    pub fn build(
        samples: &[(f64, f64, f64, f64, u32)],
        columns: usize,
        row_mm: f64,
        splat_mm: f64,
        sigma_mm: f64,
    ) -> Option<CostMap> {
        let mut hmin = f64::INFINITY;
        let mut hmax = f64::NEG_INFINITY;
        let mut radii: Vec<f64> = Vec::with_capacity(samples.len());
        for s in samples {
            hmin = hmin.min(s.1);
            hmax = hmax.max(s.1);
            radii.push(s.2);
        }
        if radii.is_empty() {
            return None;
        }
        let mid = radii.len() / 2;
        let rho = *radii.select_nth_unstable_by(mid, f64::total_cmp).1;
        let rows = (((hmax - hmin) / row_mm).ceil() as usize + 1).max(2);
        let mut map = CostMap {
            columns,
            rows,
            row_mm,
            arc_mm: (rho * TAU / columns as f64).max(1e-6),
            cost: vec![EMPTY_COST; columns * rows],
            vertex: vec![u32::MAX; columns * rows],
        };
        let dr = (splat_mm / row_mm).ceil() as i64;
        for &(th, h, r, c, v) in samples {
            let col_w = (r.max(1e-3) * TAU / columns as f64).max(1e-6);
            let dc = ((splat_mm / col_w).ceil() as i64).min(columns as i64 / 8);
            let k0 = ((th / TAU) * columns as f64).floor() as i64;
            let j0 = ((h - hmin) / row_mm).round() as i64;
            for dk in -dc..=dc {
                let k = (k0 + dk).rem_euclid(columns as i64) as usize;
                for dj in -dr..=dr {
                    let j = j0 + dj;
                    if j < 0 || j >= rows as i64 {
                        continue;
                    }
                    let idx = k * rows + j as usize;
                    if c < map.cost[idx] {
                        map.cost[idx] = c;
                        map.vertex[idx] = v;
                    }
                }
            }
        }
        map.smooth(sigma_mm);
        Some(map)
    }

    /// Separable Gaussian smoothing of the cell costs, σ in mm (cyclic around the axis, clamped
    /// at the ends of the height range). Empty cells keep `EMPTY_COST` and do not take part.
    fn smooth(&mut self, sigma_mm: f64) {
        if sigma_mm <= 0.0 {
            return;
        }
        let kernel = |sigma_cells: f64| -> Vec<f64> {
            let r = (2.5 * sigma_cells).ceil().max(1.0) as i64;
            (-r..=r)
                .map(|d| (-0.5 * (d as f64 / sigma_cells.max(1e-6)).powi(2)).exp())
                .collect()
        };
        let (nc, nr) = (self.columns, self.rows);
        let filled: Vec<bool> = self.vertex.iter().map(|&v| v != u32::MAX).collect();
        let kh = kernel(sigma_mm / self.row_mm);
        let ka = kernel(sigma_mm / self.arc_mm);
        let rh = (kh.len() / 2) as i64;
        let ra = (ka.len() / 2) as i64;
        let mut tmp = vec![0.0; nc * nr];
        let mut wtmp = vec![0.0; nc * nr];
        for k in 0..nc {
            for j in 0..nr {
                let (mut acc, mut w) = (0.0, 0.0);
                for (t, &kv) in kh.iter().enumerate() {
                    let jj = j as i64 + t as i64 - rh;
                    if jj < 0 || jj >= nr as i64 {
                        continue;
                    }
                    let idx = k * nr + jj as usize;
                    if filled[idx] {
                        acc += kv * self.cost[idx];
                        w += kv;
                    }
                }
                tmp[k * nr + j] = acc;
                wtmp[k * nr + j] = w;
            }
        }
        for k in 0..nc {
            for j in 0..nr {
                let idx = k * nr + j;
                if !filled[idx] {
                    continue;
                }
                let (mut acc, mut w) = (0.0, 0.0);
                for (t, &kv) in ka.iter().enumerate() {
                    let kk = (k as i64 + t as i64 - ra).rem_euclid(nc as i64) as usize;
                    acc += kv * tmp[kk * nr + j];
                    w += kv * wtmp[kk * nr + j];
                }
                if w > 0.0 {
                    self.cost[idx] = acc / w;
                }
            }
        }
    }

    pub fn cost(&self, k: usize, j: usize) -> f64 {
        self.cost[k * self.rows + j]
    }

    pub fn vertex(&self, k: usize, j: usize) -> Option<u32> {
        let v = self.vertex[k * self.rows + j];
        (v != u32::MAX).then_some(v)
    }

    /// Share of the loop's columns (`rows[k]` per column) where the map holds, between
    /// `min_below_mm` and `max_below_mm` below the chosen cell, a cell nearly as cheap (at most
    /// `slack` more): there the loop may have left the margin for a crest above it.
    pub fn ambiguity(
        &self,
        rows: &[usize],
        min_below_mm: f64,
        max_below_mm: f64,
        slack: f64,
    ) -> f64 {
        let lo_off = (min_below_mm / self.row_mm).ceil() as usize;
        let hi_off = (max_below_mm / self.row_mm).floor() as usize;
        let n = rows
            .iter()
            .enumerate()
            .filter(|&(k, &j)| {
                let c = self.cost(k, j);
                (lo_off..=hi_off)
                    .filter(|&o| o <= j)
                    .any(|o| self.vertex(k, j - o).is_some() && self.cost(k, j - o) <= c + slack)
            })
            .count();
        n as f64 / rows.len().max(1) as f64
    }

    /// Share of columns holding at least one vertex.
    pub fn filled_columns(&self) -> f64 {
        let filled = (0..self.columns)
            .filter(|&k| (0..self.rows).any(|j| self.vertex(k, j).is_some()))
            .count();
        filled as f64 / self.columns as f64
    }

    fn step(&self, dj: i64) -> f64 {
        let dh = dj as f64 * self.row_mm;
        (self.arc_mm * self.arc_mm + dh * dh).sqrt()
    }

    /// Dynamic programming over `laps × columns` columns. `start`: `Some(row)` fixes column 0's
    /// row (and the loop must come back to it), `None` lets every row start free. Returns the total
    /// cost and one row per column (of the last lap).
    fn run(&self, start: Option<usize>, laps: usize, max_dj: i64) -> Option<(f64, Vec<usize>)> {
        let (nc, nr) = (self.columns * laps, self.rows);
        let mut dist = vec![f64::INFINITY; nr];
        match start {
            Some(j0) => dist[j0] = 0.0,
            None => dist.iter_mut().for_each(|d| *d = 0.0),
        }
        let mut back = vec![0i8; nc * nr];
        let mut next = vec![f64::INFINITY; nr];
        let steps: Vec<f64> = (0..=max_dj).map(|d| self.step(d)).collect();
        for kk in 1..=nc {
            let kprev = (kk - 1) % self.columns;
            let k = kk % self.columns;
            next.iter_mut().for_each(|d| *d = f64::INFINITY);
            for (j, nx) in next.iter_mut().enumerate() {
                let cj = self.cost(k, j);
                let lo = (j as i64 - max_dj).max(0) as usize;
                let hi = (j as i64 + max_dj).min(nr as i64 - 1) as usize;
                let mut best = f64::INFINITY;
                let mut arg = 0i8;
                for (jp, &dp) in dist.iter().enumerate().take(hi + 1).skip(lo) {
                    if !dp.is_finite() {
                        continue;
                    }
                    let dj = (j as i64 - jp as i64).unsigned_abs() as usize;
                    let c = dp + steps[dj] * 0.5 * (cj + self.cost(kprev, jp));
                    if c < best {
                        best = c;
                        arg = (jp as i64 - j as i64) as i8;
                    }
                }
                *nx = best;
                back[(kk - 1) * nr + j] = arg;
            }
            std::mem::swap(&mut dist, &mut next);
        }
        let end = match start {
            Some(j0) => j0,
            None => (0..nr).min_by(|&a, &b| dist[a].total_cmp(&dist[b]))?,
        };
        let total = dist[end];
        if !total.is_finite() {
            return None;
        }
        // backtrack the last lap: column kk = nc ↔ column 0
        let mut rows = vec![0usize; self.columns];
        let mut j = end;
        for kk in (nc - self.columns + 1..=nc).rev() {
            rows[kk % self.columns] = j;
            j = (j as i64 + back[(kk - 1) * nr + j] as i64) as usize;
        }
        Some((total, rows))
    }

    /// The cheapest closed loop: one row per column, and its mean cost per mm.
    pub fn best_loop(&self, max_slope: f64) -> Option<(f64, Vec<usize>)> {
        let _span =
            tracing::debug_span!("margin.path", columns = self.columns, rows = self.rows).entered();
        let max_dj = ((max_slope * self.arc_mm / self.row_mm).ceil() as i64).clamp(1, 100);
        let mut starts: Vec<usize> = Vec::new();
        if let Some((_, free)) = self.run(None, 2, max_dj) {
            let j = free[0] as i64;
            for d in [0i64, -1, 1, -3, 3] {
                let r = j + d;
                if r >= 0 && (r as usize) < self.rows {
                    starts.push(r as usize);
                }
            }
        }
        let mut col0: Vec<usize> = (0..self.rows)
            .filter(|&j| {
                let c = self.cost(0, j);
                c < EMPTY_COST
                    && (j == 0 || self.cost(0, j - 1) >= c)
                    && (j + 1 == self.rows || self.cost(0, j + 1) >= c)
            })
            .collect();
        col0.sort_by(|&a, &b| self.cost(0, a).total_cmp(&self.cost(0, b)));
        for j in col0.into_iter().take(4) {
            if !starts.contains(&j) {
                starts.push(j);
            }
        }
        let mut best: Option<(f64, Vec<usize>)> = None;
        for s in starts {
            if let Some((c, rows)) = self.run(Some(s), 1, max_dj) {
                if best.as_ref().is_none_or(|b| c < b.0) {
                    best = Some((c, rows));
                }
            }
        }
        best.map(|(c, rows)| {
            let len: f64 = (0..self.columns)
                .map(|k| {
                    let a = rows[k] as i64;
                    let b = rows[(k + 1) % self.columns] as i64;
                    self.step((a - b).abs())
                })
                .sum();
            (c / len.max(1e-9), rows)
        })
    }
}
