//! [`DetectOptions`]: every limit and scale of the detector, with its default and reason.

/// Options of [`detect_margin`](crate::detect_margin). Lengths are millimetres.
///
/// The defaults suit dies scanned or generated at 0.03–0.3 mm edge length; every field says its
/// default and the range that makes sense.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectOptions {
    /// Largest die accepted, triangles (default 400,000; larger dies give
    /// [`MarginError::TooManyFaces`](crate::MarginError::TooManyFaces) — decimate them first).
    pub max_faces: usize,
    /// Smallest die accepted, triangles (default 200: fewer cannot hold a crest).
    pub min_faces: usize,
    /// Largest distance between consecutive output points, mm (default 0.1, range 0.01–1).
    pub point_spacing_mm: f64,
    /// Smallest extent of the die along its insertion axis, mm (default 1.5: a lower die, e.g. a
    /// flat plate, has no room for a margin and gives [`MarginError::DieTooSmall`](crate::MarginError::DieTooSmall)).
    pub min_height_mm: f64,
    /// Smallest extent across the axis, mm (default 2.0).
    pub min_width_mm: f64,
    /// Largest extent along or across the axis, mm (default 40: a single die is at most ≈ 25 mm;
    /// larger inputs are arches or not in mm and give
    /// [`MarginError::DieTooLarge`](crate::MarginError::DieTooLarge)).
    pub max_extent_mm: f64,
    /// Radius of the ball over which the per-vertex sharpness is smoothed, mm (default 0.15,
    /// range 0.05–0.4: this field places the margin across the crest, so more smoothing blurs it
    /// and moves it; the steadiness for the search comes from `map_sigma_mm`).
    pub smoothing_radius_mm: f64,
    /// σ of the Gaussian smoothing of the unrolled cost map, mm (default 0.12, range 0–0.5:
    /// steadies the loop search under scanner noise without moving the refined points).
    pub map_sigma_mm: f64,
    /// Number of angular columns of the unrolled (angle, height) map (default 360, range 64–2048).
    pub columns: usize,
    /// Height of one row of the unrolled map, mm (default 0.05, range 0.01–0.5).
    pub row_mm: f64,
    /// Steepest margin allowed, height change per unit of length around the axis (default 3.0:
    /// ≈ 72°, enough for the interproximal scallop of anterior teeth; range 0.1–10).
    pub max_slope: f64,
    /// Half-height of the search window of the per-point refinement, mm (default 0.5, range
    /// 0.1–2).
    pub refine_window_mm: f64,
    /// Weight of the preference for lower loops (default 0.3, range 0–1; added to a cost in 0–1
    /// times the height over the die's height): between two crests around the die the one nearer
    /// the base is the margin (the incisal and occlusal edges above it can be sharper).
    pub low_bias: f64,
}

impl DetectOptions {
    /// Check every field against its range.
    ///
    /// # Errors
    /// [`MarginError::InvalidOption`](crate::MarginError::InvalidOption) naming the first field
    /// out of range.
    pub fn validate(&self) -> Result<(), crate::MarginError> {
        let check = |name: &'static str, value: f64, lo: f64, hi: f64, range: &'static str| {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(crate::MarginError::InvalidOption { name, value, range })
            }
        };
        check(
            "point_spacing_mm",
            self.point_spacing_mm,
            0.01,
            1.0,
            "0.01–1",
        )?;
        check("min_height_mm", self.min_height_mm, 0.0, 100.0, "0–100")?;
        check("min_width_mm", self.min_width_mm, 0.0, 100.0, "0–100")?;
        check("max_extent_mm", self.max_extent_mm, 1.0, 1000.0, "1–1000")?;
        check(
            "smoothing_radius_mm",
            self.smoothing_radius_mm,
            0.02,
            1.0,
            "0.02–1",
        )?;
        check("map_sigma_mm", self.map_sigma_mm, 0.0, 1.0, "0–1")?;
        check("columns", self.columns as f64, 64.0, 2048.0, "64–2048")?;
        check("row_mm", self.row_mm, 0.01, 0.5, "0.01–0.5")?;
        check("max_slope", self.max_slope, 0.1, 10.0, "0.1–10")?;
        check("refine_window_mm", self.refine_window_mm, 0.1, 2.0, "0.1–2")?;
        check("low_bias", self.low_bias, 0.0, 1.0, "0–1")?;
        Ok(())
    }
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            max_faces: 400_000,
            min_faces: 200,
            point_spacing_mm: 0.1,
            min_height_mm: 1.5,
            min_width_mm: 2.0,
            max_extent_mm: 40.0,
            smoothing_radius_mm: 0.15,
            map_sigma_mm: 0.12,
            columns: 360,
            row_mm: 0.05,
            max_slope: 3.0,
            refine_window_mm: 0.5,
            low_bias: 0.3,
        }
    }
}
