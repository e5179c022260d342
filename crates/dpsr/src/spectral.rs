//! The spectral Poisson solve: rasterised normals → indicator ψ.
//!
//! # Layout of the spectrum
//! The real grid (x slowest, z fastest) is transformed by a real-to-complex FFT along z
//! (`h = r/2 + 1` bins), then complex FFTs along y and x. The complex spectrum is kept in the
//! order `(kz, ky, kx)` with kx fastest, so that every 1-D pass runs on contiguous lines; the two
//! reorderings happen per slab/plane inside the parallel passes (no global transpose).
//!
//! # Memory
//! For resolution `r`: a raster grid and the returned ψ grid (`4 r³` bytes each) plus four
//! complex buffers of `8 r² h` bytes (two work buffers, the z component's spectrum, the
//! accumulated divergence): at 256³ about 2 × 64 + 4 × 68 MB ≈ 400 MB (measured peak 413 MB), at
//! 128³ about 50 MB, at 384³ about 1.3 GB. The raster and complex buffers are kept by the solver
//! for the next solve (up to [`KEPT_WORKSPACES`] sets).

use std::sync::Arc;
use std::time::{Duration, Instant};

use rayon::prelude::*;
use realfft::num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};

use crate::rasterize::{corners, scatter};
use crate::{DpsrError, Grid3, MAX_RESOLUTION, MIN_RESOLUTION};

/// Time spent in each step of one solve.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DpsrTimings {
    /// Rasterising the three normal components.
    pub rasterize: Duration,
    /// The three forward 3-D transforms, with the divergence −i ω·V̂ accumulated in the last pass.
    pub forward_fft: Duration,
    /// The spectral Poisson filter (Gaussian σ, inverse Laplacian) and the inverse 3-D transform.
    pub inverse_fft: Duration,
    /// Interpolation at the points and the shift/scale normalisation.
    pub normalize: Duration,
}

impl DpsrTimings {
    /// Sum of all steps.
    pub fn total(&self) -> Duration {
        self.rasterize + self.forward_fft + self.inverse_fft + self.normalize
    }
}

/// A DPSR solver for one resolution and σ (FFT plans and filters are built once and reused;
/// the solver is `Send + Sync` and can serve concurrent requests).
pub struct Dpsr {
    res: usize,
    sigma: f64,
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    fwd: Arc<dyn Fft<f32>>,
    inv: Arc<dyn Fft<f32>>,
    /// ω = 2π k per index along x and y (fftfreq · r).
    omega_full: Vec<f64>,
    /// ω along z (rfftfreq · r).
    omega_half: Vec<f64>,
    /// Per-axis Gaussian factors exp(−2σ²k²/r²); the product over axes is G(k).
    gauss_full: Vec<f64>,
    gauss_half: Vec<f64>,
    /// Complex work buffers kept between solves (at most [`KEPT_WORKSPACES`]), so that a
    /// long-running server does not page-fault hundreds of MB per request.
    workspaces: std::sync::Mutex<Vec<Workspace>>,
}

/// Workspaces a solver keeps for reuse (each `4 r³ + 32 r² (r/2 + 1)` bytes).
pub const KEPT_WORKSPACES: usize = 2;

/// Buffers of one solve. `raster` is all zeros between solves (only the nodes a solve touched
/// are reset), the complex buffers hold garbage.
struct Workspace {
    raster: Vec<f32>,
    work: Vec<Complex32>,
    work_t: Vec<Complex32>,
    extra: Vec<Complex32>,
    acc: Vec<Complex32>,
}

/// What the x pass reads and does with each transformed plane.
#[derive(Clone, Copy)]
enum XSink<'a> {
    /// Store the spectrum.
    Store,
    /// Store `−i ω_x V̂` (the x term of the divergence).
    SetDivX,
    /// `src` holds the y component, this the z component (both after their y pass): transform
    /// `ω_y Y + ω_z Z` (those factors are constant along x) and add `−i` times it.
    AddDivYZ(&'a [Complex32]),
}

impl std::fmt::Debug for Dpsr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dpsr")
            .field("res", &self.res)
            .field("sigma", &self.sigma)
            .finish()
    }
}

impl Dpsr {
    /// Plan a solver. `res` must be even, within [`MIN_RESOLUTION`]..=[`MAX_RESOLUTION`];
    /// `sigma` ≥ 0 in SAP units (σ = 2 ≈ a spatial Gaussian of 0.64 voxel).
    ///
    /// # Errors
    /// [`DpsrError::Resolution`], [`DpsrError::Sigma`].
    pub fn new(res: usize, sigma: f64) -> Result<Dpsr, DpsrError> {
        if !(MIN_RESOLUTION..=MAX_RESOLUTION).contains(&res) || res % 2 != 0 {
            return Err(DpsrError::Resolution(res));
        }
        if !(sigma.is_finite() && sigma >= 0.0) {
            return Err(DpsrError::Sigma(sigma));
        }
        let mut rp = RealFftPlanner::<f32>::new();
        let mut cp = FftPlanner::<f32>::new();
        let h = res / 2 + 1;
        let r = res as f64;
        let k_full: Vec<f64> = (0..res)
            .map(|i| if i < res / 2 { i as f64 } else { i as f64 - r })
            .collect();
        let k_half: Vec<f64> = (0..h).map(|i| i as f64).collect();
        let gauss = |k: &f64| (-2.0 * sigma * sigma * k * k / (r * r)).exp();
        Ok(Dpsr {
            res,
            sigma,
            r2c: rp.plan_fft_forward(res),
            c2r: rp.plan_fft_inverse(res),
            fwd: cp.plan_fft_forward(res),
            inv: cp.plan_fft_inverse(res),
            omega_full: k_full
                .iter()
                .map(|k| 2.0 * std::f64::consts::PI * k)
                .collect(),
            omega_half: k_half
                .iter()
                .map(|k| 2.0 * std::f64::consts::PI * k)
                .collect(),
            gauss_full: k_full.iter().map(gauss).collect(),
            gauss_half: k_half.iter().map(gauss).collect(),
            workspaces: std::sync::Mutex::new(Vec::new()),
        })
    }

    /// Resolution.
    pub fn res(&self) -> usize {
        self.res
    }

    /// σ (SAP units).
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// ψ for oriented points in the unit cube (see the crate docs for the conventions).
    ///
    /// # Errors
    /// [`DpsrError::NoPoints`], [`DpsrError::LengthMismatch`], [`DpsrError::OutsideCube`],
    /// [`DpsrError::BadNormal`], [`DpsrError::Degenerate`].
    pub fn solve(&self, points: &[[f32; 3]], normals: &[[f32; 3]]) -> Result<Grid3, DpsrError> {
        self.solve_timed(points, normals).map(|(g, _)| g)
    }

    /// [`Dpsr::solve`], also returning the time of each step.
    ///
    /// # Errors
    /// As [`Dpsr::solve`].
    pub fn solve_timed(
        &self,
        points: &[[f32; 3]],
        normals: &[[f32; 3]],
    ) -> Result<(Grid3, DpsrTimings), DpsrError> {
        let _span = tracing::debug_span!(
            "dpsr",
            res = self.res,
            sigma = self.sigma,
            points = points.len()
        )
        .entered();
        validate(points, normals)?;
        let r = self.res;
        let h = r / 2 + 1;
        let mut t = DpsrTimings::default();

        let start = Instant::now();
        let corners_of: Vec<_> = points.iter().map(|p| corners(*p, r)).collect();
        let pooled = self.workspaces.lock().ok().and_then(|mut v| v.pop());
        let zero = Complex32::new(0.0, 0.0);
        let Workspace {
            mut raster,
            mut work,
            mut work_t,
            mut extra,
            mut acc,
        } = match pooled {
            Some(ws) => ws,
            None => Workspace {
                raster: vec![0f32; r * r * r],
                work: vec![zero; r * r * h],
                work_t: vec![zero; r * r * h],
                extra: vec![zero; r * r * h],
                acc: vec![zero; r * r * h],
            },
        };
        t.rasterize += start.elapsed();

        // Forward transforms. The x pass of component x stores −i ω_x V̂_x in `acc`; the y and
        // z components are weighted by ω_y, ω_z after their y pass (those factors are constant
        // along x) and summed while gathered, so that they share one x pass that adds to `acc`.
        for d in 0..3 {
            let s = Instant::now();
            scatter(&mut raster, r, &corners_of, |n| normals[n][d]);
            t.rasterize += s.elapsed();
            let s = Instant::now();
            let out = if d == 2 { &mut extra } else { &mut work_t };
            self.pass_z_y(&raster, &mut work, out)?;
            t.forward_fft += s.elapsed();
            let s = Instant::now();
            for (idx, _) in &corners_of {
                for &i in idx {
                    raster[i] = 0.0;
                }
            }
            t.rasterize += s.elapsed();
            if d == 0 {
                let s = Instant::now();
                self.pass_x(&work_t, &mut acc, XSink::SetDivX);
                t.forward_fft += s.elapsed();
            }
        }
        let s = Instant::now();
        self.pass_x(&work_t, &mut acc, XSink::AddDivYZ(&extra));
        t.forward_fft += s.elapsed();

        // The filter G(k) / (−|ω|² + 1e−6) and Φ̂(0) = 0 are applied inside the inverse's
        // first pass.
        let s = Instant::now();
        let mut real = vec![0f32; r * r * r];
        self.inverse(&mut acc, &mut work, &mut real, true)?;
        t.inverse_fft += s.elapsed();
        if let Ok(mut kept) = self.workspaces.lock() {
            if kept.len() < KEPT_WORKSPACES {
                kept.push(Workspace {
                    raster,
                    work,
                    work_t,
                    extra,
                    acc,
                });
            }
        }

        // Normalise: ψ = −0.5 (φ − m) / |φ[0,0,0] − m|, m = mean φ at the points. The inverse
        // FFT's 1/r³ is left out: ψ does not depend on the scale of φ.
        let s = Instant::now();
        let mut grid =
            Grid3::from_vec(r, real).ok_or_else(|| DpsrError::Fft("grid size".into()))?;
        let m = corners_of
            .par_iter()
            .map(|(idx, w)| {
                (0..8)
                    .map(|c| f64::from(w[c]) * f64::from(grid.data()[idx[c]]))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / points.len() as f64;
        let denom = (f64::from(grid.data()[0]) - m).abs();
        if denom.is_nan() || denom <= 1e-30 || !denom.is_finite() {
            return Err(DpsrError::Degenerate(denom));
        }
        let scale = (-0.5 / denom) as f32;
        let m32 = m as f32;
        grid.data_mut()
            .par_iter_mut()
            .for_each(|v| *v = (*v - m32) * scale);
        t.normalize += s.elapsed();
        Ok((grid, t))
    }

    /// Passes 1–2 of the forward transform: r2c along z (into `a`, order `(x, y, kz)`), then per
    /// x-slab a transpose to `(kz, y)` and complex FFTs along y (into `b`, order `(x, kz, ky)`).
    /// `real` is left unchanged (each line is copied to a scratch line first).
    fn pass_z_y(
        &self,
        real: &[f32],
        a: &mut [Complex32],
        b: &mut [Complex32],
    ) -> Result<(), DpsrError> {
        let r = self.res;
        let h = r / 2 + 1;
        real.par_chunks(r * r)
            .zip(a.par_chunks_mut(r * h))
            .with_min_len(min_len(self.res))
            .try_for_each_init(
                || (self.r2c.make_scratch_vec(), vec![0f32; r]),
                |(scratch, buf), (slab, spec)| -> Result<(), DpsrError> {
                    for (line, sline) in slab.chunks(r).zip(spec.chunks_mut(h)) {
                        buf.copy_from_slice(line);
                        self.r2c
                            .process_with_scratch(buf, sline, scratch)
                            .map_err(|e| DpsrError::Fft(e.to_string()))?;
                    }
                    Ok(())
                },
            )?;
        a.par_chunks(r * h)
            .zip(b.par_chunks_mut(r * h))
            .with_min_len(min_len(self.res))
            .for_each_init(
                || vec![Complex32::new(0.0, 0.0); self.fwd.get_inplace_scratch_len()],
                |scratch, (src, dst)| {
                    transpose_rect(src, dst, r, h);
                    self.fwd.process_with_scratch(dst, scratch);
                },
            );
        Ok(())
    }

    /// Pass 3 of the forward transform: per kz-plane, gather the `(x, ky)` rows of `src`
    /// (order `(x, kz, ky)`), transpose to `(ky, x)` and FFT along x; then store or accumulate
    /// into `dst` (order `(kz, ky, kx)`) as `sink` says. `−i w V̂ = w (b − i a)` for `V̂ = a + i b`.
    fn pass_x(&self, src: &[Complex32], dst: &mut [Complex32], sink: XSink) {
        let r = self.res;
        let h = r / 2 + 1;
        dst.par_chunks_mut(r * r)
            .enumerate()
            .with_min_len(min_len(self.res))
            .for_each_init(
                || {
                    (
                        vec![Complex32::new(0.0, 0.0); self.fwd.get_inplace_scratch_len()],
                        vec![Complex32::new(0.0, 0.0); r * r],
                        vec![Complex32::new(0.0, 0.0); r * r],
                    )
                },
                |(scratch, rows, plane), (kz, out)| {
                    for i in 0..r {
                        let row = (i * h + kz) * r;
                        let dst_row = &mut rows[i * r..(i + 1) * r];
                        if let XSink::AddDivYZ(z) = sink {
                            let oz = self.omega_half[kz] as f32;
                            let (ys, zs) = (&src[row..row + r], &z[row..row + r]);
                            for (((o, y), zv), oy) in
                                dst_row.iter_mut().zip(ys).zip(zs).zip(&self.omega_full)
                            {
                                *o = *y * (*oy as f32) + *zv * oz;
                            }
                        } else {
                            dst_row.copy_from_slice(&src[row..row + r]);
                        }
                    }
                    let target: &mut [Complex32] = match sink {
                        XSink::Store => out,
                        _ => plane,
                    };
                    transpose(rows, target, r);
                    self.fwd.process_with_scratch(target, scratch);
                    match sink {
                        XSink::Store => {}
                        XSink::SetDivX => {
                            for (a_row, v_row) in out.chunks_mut(r).zip(plane.chunks(r)) {
                                for ((a, v), w) in a_row.iter_mut().zip(v_row).zip(&self.omega_full)
                                {
                                    let w = *w as f32;
                                    *a = Complex32::new(w * v.im, -w * v.re);
                                }
                            }
                        }
                        XSink::AddDivYZ(_) => {
                            for (a, v) in out.iter_mut().zip(plane.iter()) {
                                a.re += v.im;
                                a.im -= v.re;
                            }
                        }
                    }
                },
            );
    }

    /// Spectrum in `(kz, ky, kx)` order → real grid (x, y, z) in `real`. `spec` is destroyed.
    fn inverse(
        &self,
        spec: &mut [Complex32],
        tmp: &mut [Complex32],
        real: &mut [f32],
        filter: bool,
    ) -> Result<(), DpsrError> {
        let r = self.res;
        let h = r / 2 + 1;
        // 1. per kz-plane: (when `filter`) multiply by G(k) / (−|ω|² + 1e−6) in f64 and zero the
        //    DC term; inverse FFT along x on contiguous lines; transpose the plane (ky, kx) →
        //    (x, ky) into tmp so that step 2 reads contiguous rows.
        spec.par_chunks_mut(r * r)
            .zip(tmp.par_chunks_mut(r * r))
            .enumerate()
            .with_min_len(min_len(self.res))
            .for_each_init(
                || vec![Complex32::new(0.0, 0.0); self.inv.get_inplace_scratch_len()],
                |scratch, (kz, (plane, out))| {
                    if filter {
                        self.apply_filter(kz, plane);
                    }
                    self.inv.process_with_scratch(plane, scratch);
                    transpose(plane, out, r);
                },
            );
        // 2. per x-slab i: gather the (kz, j) lines, inverse FFT along y, transpose to (j, kz),
        //    zero the imaginary DC/Nyquist parts, c2r along z.
        let planes: &[Complex32] = tmp;
        spec.par_chunks_mut(r * h)
            .zip(real.par_chunks_mut(r * r))
            .enumerate()
            .with_min_len(min_len(self.res))
            .try_for_each_init(
                || {
                    (
                        vec![Complex32::new(0.0, 0.0); self.inv.get_inplace_scratch_len()],
                        self.c2r.make_scratch_vec(),
                        vec![Complex32::new(0.0, 0.0); r * h],
                    )
                },
                |(scratch, scratch_r, lines), (i, (slab_kzj, out))| -> Result<(), DpsrError> {
                    for kz in 0..h {
                        let row = (kz * r + i) * r;
                        slab_kzj[kz * r..(kz + 1) * r].copy_from_slice(&planes[row..row + r]);
                    }
                    self.inv.process_with_scratch(slab_kzj, scratch);
                    transpose_rect(slab_kzj, lines, h, r);
                    for (j, line) in lines.chunks_mut(h).enumerate() {
                        line[0].im = 0.0;
                        line[h - 1].im = 0.0;
                        self.c2r
                            .process_with_scratch(line, &mut out[j * r..(j + 1) * r], scratch_r)
                            .map_err(|e| DpsrError::Fft(e.to_string()))?;
                    }
                    Ok(())
                },
            )
    }
}

/// Square transpose of an `n × n` row-major block.
fn transpose(src: &[Complex32], dst: &mut [Complex32], n: usize) {
    transpose_rect(src, dst, n, n);
}

/// Transpose a `rows × cols` row-major block: `dst[c][r] = src[r][c]`, through 8 × 8 tiles
/// copied as whole rows (contiguous reads and writes, few bounds checks).
fn transpose_rect(src: &[Complex32], dst: &mut [Complex32], rows: usize, cols: usize) {
    const T: usize = 8;
    let zero = Complex32::new(0.0, 0.0);
    let (rows_full, cols_full) = (rows - rows % T, cols - cols % T);
    let mut tile = [[zero; T]; T];
    for rb in (0..rows_full).step_by(T) {
        for cb in (0..cols_full).step_by(T) {
            for (r, t) in tile.iter_mut().enumerate() {
                t.copy_from_slice(&src[(rb + r) * cols + cb..][..T]);
            }
            for c in 0..T {
                let out = &mut dst[(cb + c) * rows + rb..][..T];
                for (r, o) in out.iter_mut().enumerate() {
                    *o = tile[r][c];
                }
            }
        }
    }
    // The ragged right and bottom edges.
    for r in 0..rows {
        let c0 = if r < rows_full { cols_full } else { 0 };
        for c in c0..cols {
            dst[c * rows + r] = src[r * cols + c];
        }
    }
}

impl Dpsr {
    /// Multiply one kz-plane (order `(ky, kx)`) of the divergence spectrum by
    /// `G(k) / (−|ω|² + 1e−6)`, computed in f64; zero `Φ̂(0, 0, 0)`.
    fn apply_filter(&self, kz: usize, plane: &mut [Complex32]) {
        let r = self.res;
        let (oz, gz) = (self.omega_half[kz], self.gauss_half[kz]);
        for (j, row) in plane.chunks_mut(r).enumerate() {
            let (oy, gy) = (self.omega_full[j], self.gauss_full[j]);
            let (oyz, gyz) = (oy * oy + oz * oz, gy * gz);
            for ((v, ox), gx) in row.iter_mut().zip(&self.omega_full).zip(&self.gauss_full) {
                let lap = -(ox * ox + oyz) + 1e-6;
                *v *= (gx * gyz / lap) as f32;
            }
        }
        if kz == 0 {
            plane[0] = Complex32::new(0.0, 0.0);
        }
    }
}

/// Lines of work per rayon job: a few jobs per thread, so that the per-job scratch buffers of
/// `for_each_init` are allocated a handful of times per pass, not once per plane.
fn min_len(res: usize) -> usize {
    (res / (4 * rayon::current_num_threads().max(1))).max(1)
}

fn validate(points: &[[f32; 3]], normals: &[[f32; 3]]) -> Result<(), DpsrError> {
    if points.is_empty() {
        return Err(DpsrError::NoPoints);
    }
    if points.len() != normals.len() {
        return Err(DpsrError::LengthMismatch {
            points: points.len(),
            normals: normals.len(),
        });
    }
    for (index, p) in points.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite() && *v >= 0.0 && *v < 1.0) {
            return Err(DpsrError::OutsideCube {
                index,
                position: *p,
            });
        }
    }
    for (index, n) in normals.iter().enumerate() {
        if !n.iter().all(|v| v.is_finite()) {
            return Err(DpsrError::BadNormal { index, normal: *n });
        }
    }
    Ok(())
}

/// Run only the four 3-D FFTs of one solve (3 forward + 1 inverse) on an arbitrary grid: the
/// floor that a solve is compared against in the benchmarks.
#[doc(hidden)]
pub fn fft_floor(dpsr: &Dpsr, real: &mut [f32]) -> Result<(), DpsrError> {
    let r = dpsr.res;
    let h = r / 2 + 1;
    let mut work = vec![Complex32::new(0.0, 0.0); r * r * h];
    let mut tmp = vec![Complex32::new(0.0, 0.0); r * r * h];
    for _ in 0..3 {
        dpsr.pass_z_y(real, &mut work, &mut tmp)?;
        dpsr.pass_x(&tmp, &mut work, XSink::Store);
    }
    dpsr.inverse(&mut work, &mut tmp, real, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_rect_matches_naive() {
        for (rows, cols) in [(8, 8), (16, 9), (33, 17), (5, 3), (128, 65)] {
            let src: Vec<Complex32> = (0..rows * cols)
                .map(|i| Complex32::new(i as f32, -(i as f32)))
                .collect();
            let mut dst = vec![Complex32::new(0.0, 0.0); rows * cols];
            transpose_rect(&src, &mut dst, rows, cols);
            for r in 0..rows {
                for c in 0..cols {
                    assert_eq!(
                        dst[c * rows + r],
                        src[r * cols + c],
                        "{rows}x{cols} at ({r},{c})"
                    );
                }
            }
        }
    }
}
