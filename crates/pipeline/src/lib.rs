//! crownsmith-pipeline: a case in, a crown out — the public API behind the server, the CLI, the
//! batch runner, tests and benchmarks.
//!
//! Stages ([`Pipeline::generate`]), each a plain function on plain data with a `tracing` span:
//! 1. **validate** ([`validate_case`]): mm, finite, limits, margin closed → [`PipelineError::InvalidInput`] naming the field;
//! 2. **context** ([`context::build_context`]): the model frame and input of models-spec §1–2;
//! 3. **infer**: ONNX Runtime via `crownsmith-model`;
//! 4. **surface**: predicted points back to model-frame mm, DPSR in the manifest's cube;
//! 5. **mesh**: marching cubes at ψ = 0;
//! 6. **finish** ([`finish::finish`]): crown component, trimmed below the margin, closed, outward;
//! 7. **QA**: margin fit, occlusal and proximal contacts, mesh validity.
//!
//! The crown comes back in millimetres in the case's (scanner) frame. The pipeline is
//! deterministic: no stage draws random numbers (FPS is deterministic; `seed` only drives the
//! surface sampling of [`compare_to_gt`]).
//!
//! What it does not do: network or file formats of the API (the server and CLI encode), or
//! training.
//!
//! ```
//! use crownsmith_pipeline::context::{farthest_point_sampling, resample_closed_polyline};
//! // The contract's margin resampling (equal arc length, first point kept) and FPS (index 0
//! // first, then the farthest point; deterministic).
//! let square = [[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 4.0, 0.0], [0.0, 4.0, 0.0]];
//! let m = resample_closed_polyline(&square, 8).expect("non-degenerate");
//! assert_eq!(m[1], [2.0, 0.0, 0.0]);
//! assert_eq!(farthest_point_sampling(&square, 2), vec![0, 2]);
//! ```
//!
//! A whole run: `Pipeline::new(Arc::new(Model::load(dir, &opts)?)).generate(&load_case(case_dir,
//! &limits)?, &Options::default())?` gives a [`Crown`] (see `tests/generate.rs`).
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod case;
pub mod context;
mod error;
pub mod finish;
mod linalg;
pub mod plausibility;
pub mod qa;
pub mod validate;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crownsmith_dpsr::{Dpsr, UnitCube, reconstruct_mm};
use crownsmith_mesh::{PointCloud, TriMesh};
use crownsmith_model::{Model, ModelInput};
use serde::{Deserialize, Serialize};

pub use case::{Case, load_case};
pub use error::{ErrorKind, PipelineError};
pub use qa::{ProximalReport, Qa, Side};
pub use validate::{decode_mesh, packed_mesh, validate_case};

/// Options of one generation; `None` = the manifest's value.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// DPSR resolution per axis (even, 32–256).
    pub dpsr_resolution: Option<usize>,
    /// DPSR σ, SAP units (0–8).
    pub dpsr_sigma: Option<f64>,
    /// Return the model's predicted points (mm, case frame).
    pub return_point_cloud: bool,
    /// Skip QA.
    pub skip_qa: bool,
    /// Stop with [`PipelineError::DeadlineExceeded`] when a stage would start after this.
    pub deadline: Option<Instant>,
    /// Cooperative cancellation: once set (by a server whose client went away, or a watchdog),
    /// the run stops with [`PipelineError::Cancelled`] at the next check (between stages and
    /// inside the long loops of validation); see [`Options::check`].
    pub cancel: Option<Arc<AtomicBool>>,
}

impl Options {
    /// `Err` when the run must stop before `stage`: the deadline passed or cancel was set.
    ///
    /// # Errors
    /// [`PipelineError::Cancelled`] or [`PipelineError::DeadlineExceeded`] naming `stage`.
    pub fn check(&self, stage: &'static str) -> Result<(), PipelineError> {
        if self
            .cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Acquire))
        {
            return Err(PipelineError::Cancelled { stage });
        }
        match self.deadline {
            Some(d) if Instant::now() >= d => Err(PipelineError::DeadlineExceeded { stage }),
            _ => Ok(()),
        }
    }
}

/// Wall-clock time per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Validation.
    pub validate: Duration,
    /// Context building.
    pub context: Duration,
    /// Waiting for a model session.
    pub queue: Duration,
    /// ONNX Runtime.
    pub infer: Duration,
    /// DPSR (rasterise, FFT, solve, normalise).
    pub dpsr: Duration,
    /// Marching cubes.
    pub mesh: Duration,
    /// Finishing.
    pub finish: Duration,
    /// QA.
    pub qa: Duration,
}

impl Timings {
    /// Sum of the stages.
    pub fn total(&self) -> Duration {
        self.validate
            + self.context
            + self.queue
            + self.infer
            + self.dpsr
            + self.mesh
            + self.finish
            + self.qa
    }
}

/// A generated crown.
#[derive(Debug, Clone)]
pub struct Crown {
    /// Closed, outward crown, mm, case frame.
    pub mesh: TriMesh,
    /// QA report (`None` when skipped).
    pub qa: Option<Qa>,
    /// Stage times.
    pub timings: Timings,
    /// Findings for the user.
    pub warnings: Vec<String>,
    /// Predicted oriented points, mm, case frame (when asked for).
    pub predicted: Option<PointCloud>,
    /// The model frame used.
    pub frame: context::Frame,
}

/// The pipeline around one loaded model; `Sync`, share behind an `Arc`.
pub struct Pipeline {
    model: Arc<Model>,
    dpsr: Mutex<HashMap<(usize, u64), Arc<Dpsr>>>,
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("model", &self.model)
            .finish()
    }
}

fn check_deadline(options: &Options, stage: &'static str) -> Result<(), PipelineError> {
    options.check(stage)
}

impl Pipeline {
    /// A pipeline serving `model`.
    pub fn new(model: Arc<Model>) -> Pipeline {
        Pipeline {
            model,
            dpsr: Mutex::new(HashMap::new()),
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    fn solver(&self, res: usize, sigma: f64) -> Result<Arc<Dpsr>, PipelineError> {
        let key = (res, sigma.to_bits());
        let mut cache = self.dpsr.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(s) = cache.get(&key) {
            return Ok(Arc::clone(s));
        }
        let s = Arc::new(
            Dpsr::new(res, sigma)
                .map_err(|e| PipelineError::invalid("options.dpsr_resolution", e.to_string()))?,
        );
        cache.insert(key, Arc::clone(&s));
        Ok(s)
    }

    /// Runs every stage on `case` (mm, scanner frame) and returns the crown in that frame.
    ///
    /// # Errors
    /// [`PipelineError::InvalidInput`] for bad input (naming the field),
    /// [`PipelineError::DeadlineExceeded`], [`PipelineError::Model`], [`PipelineError::Surface`].
    pub fn generate(&self, case: &Case, options: &Options) -> Result<Crown, PipelineError> {
        let manifest = self.model.manifest();
        let mut t = Timings::default();
        let res = options.dpsr_resolution.unwrap_or(manifest.dpsr.resolution);
        let sigma = options.dpsr_sigma.unwrap_or(manifest.dpsr.sigma);
        if !(32..=256).contains(&res) || res % 2 != 0 {
            return Err(PipelineError::invalid(
                "options.dpsr_resolution",
                format!("{res} is not an even number in 32–256"),
            ));
        }
        if !(sigma.is_finite() && (0.0..=8.0).contains(&sigma)) {
            return Err(PipelineError::invalid(
                "options.dpsr_sigma",
                format!("{sigma} is not in 0–8"),
            ));
        }

        check_deadline(options, "validate")?;
        let s = Instant::now();
        let plausibility_warnings = {
            let _g = tracing::info_span!("validate").entered();
            validate::validate_case_with(case, options)?
        };
        t.validate = s.elapsed();

        check_deadline(options, "context")?;
        let s = Instant::now();
        let ctx = {
            let _g = tracing::info_span!("context").entered();
            context::build_context(case, manifest)?
        };
        t.context = s.elapsed();

        check_deadline(options, "infer")?;
        let out = {
            let _g = tracing::info_span!("infer").entered();
            self.model.infer(&ModelInput {
                batch: 1,
                context: ctx.context.clone(),
                margin: ctx.margin.clone(),
            })?
        };
        t.queue = out.queue;
        t.infer = out.run;

        check_deadline(options, "dpsr")?;
        let frame = ctx.frame;
        let sc = frame.scale;
        let mut pts_local = Vec::with_capacity(out.points.len() / 3);
        let mut nrm = Vec::with_capacity(out.points.len() / 3);
        for (p, n) in out.points.chunks_exact(3).zip(out.normals.chunks_exact(3)) {
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if !(l.is_finite() && l > 1e-6) {
                continue;
            }
            pts_local.push([
                (f64::from(p[0]) / sc) as f32,
                (f64::from(p[1]) / sc) as f32,
                (f64::from(p[2]) / sc) as f32,
            ]);
            nrm.push([n[0] / l, n[1] / l, n[2] / l]);
        }
        let c = manifest.dpsr.cube_center_model;
        let cube = UnitCube {
            center: [c[0] / sc, c[1] / sc, c[2] / sc],
            side: manifest.dpsr.cube_side_mm,
        };
        let solver = self.solver(res, sigma)?;
        let (surface, kept, dt, mc) = {
            let _g = tracing::info_span!("dpsr", res, sigma).entered();
            reconstruct_mm(&solver, &cube, &pts_local, &nrm)
                .map_err(|e| PipelineError::Surface(e.to_string()))?
        };
        t.dpsr = dt.total();
        t.mesh = mc;
        let mut warnings = plausibility_warnings;
        if kept < pts_local.len() {
            warnings.push(format!(
                "{} of {} predicted points fell outside the {} mm reconstruction cube and were ignored",
                pts_local.len() - kept,
                pts_local.len(),
                cube.side
            ));
        }
        if surface.faces.is_empty() {
            return Err(PipelineError::Surface(
                "marching cubes found no surface in the predicted field (the model output is degenerate)".into(),
            ));
        }

        check_deadline(options, "finish")?;
        let s = Instant::now();
        let margin_local: Vec<[f64; 3]> = ctx
            .margin_mm
            .iter()
            .map(|p| frame.to_local_mm(*p))
            .collect();
        let finished = {
            let _g = tracing::info_span!("finish").entered();
            finish::finish(&surface, &margin_local)
        };
        warnings.extend(finished.warnings.iter().cloned());
        t.finish = s.elapsed();

        let qa = if options.skip_qa {
            None
        } else {
            check_deadline(options, "qa")?;
            let s = Instant::now();
            let _g = tracing::info_span!("qa").entered();
            let r = manifest.context.crop_radius_mm + 2.0;
            let master = qa::local_crop(&case.master, &frame, r);
            let antagonist = qa::local_crop(&case.antagonist, &frame, r);
            let die = qa::local_crop(&case.die, &frame, r);
            let (report, w) = qa::assess(&finished, &margin_local, &master, &antagonist, &die);
            warnings.extend(w);
            t.qa = s.elapsed();
            Some(report)
        };

        let mut mesh = finished.mesh;
        for p in mesh.positions.iter_mut() {
            let q = frame.local_mm_to_scanner(p.map(f64::from));
            *p = q.map(|v| v as f32);
        }
        let predicted = options.return_point_cloud.then(|| PointCloud {
            positions: pts_local
                .iter()
                .map(|p| {
                    frame
                        .local_mm_to_scanner(p.map(f64::from))
                        .map(|v| v as f32)
                })
                .collect(),
            normals: Some(
                nrm.iter()
                    .map(|n| frame.dir_to_scanner(n.map(f64::from)).map(|v| v as f32))
                    .collect(),
            ),
        });
        Ok(Crown {
            mesh,
            qa,
            timings: t,
            warnings,
            predicted,
            frame,
        })
    }
}

/// Metrics of a crown against the ground truth (`eval`), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GtMetrics {
    /// Chamfer L1 and L2 between surface samples (10,000 points each; vertices for a point set).
    pub chamfer: crownsmith_metrics::Chamfer,
    /// F-score at 0.1 mm.
    pub f_score_0_1: f64,
    /// F-score at 0.3 mm.
    pub f_score_0_3: f64,
}

/// Compares `crown` with the ground truth `gt` (both mm, same frame); `seed` drives the
/// surface sampling.
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming `crown_gt` when it has no points.
pub fn compare_to_gt(crown: &TriMesh, gt: &TriMesh, seed: u64) -> Result<GtMetrics, PipelineError> {
    let sample = |m: &TriMesh| -> Vec<[f32; 3]> {
        if m.faces.is_empty() {
            m.positions.clone()
        } else {
            crownsmith_mesh::sample::sample_surface(m, 10_000, seed).positions
        }
    };
    let a = sample(crown);
    let b = sample(gt);
    let err = |e: crownsmith_metrics::EmptyInput| PipelineError::invalid("crown_gt", e.to_string());
    Ok(GtMetrics {
        chamfer: crownsmith_metrics::chamfer(&a, &b).map_err(err)?,
        f_score_0_1: crownsmith_metrics::f_score(&a, &b, 0.1).map_err(err)?,
        f_score_0_3: crownsmith_metrics::f_score(&a, &b, 0.3).map_err(err)?,
    })
}
