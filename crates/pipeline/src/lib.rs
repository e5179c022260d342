//! crownsmith-pipeline: a case in, a crown out — the public API behind the server, the CLI, the
//! batch runner, tests and benchmarks.
//!
//! Stages ([`Pipeline::generate`]), each a plain function on plain data with a `tracing` span:
//! 1. **validate** ([`validate_case`]): mm, finite, limits, margin closed → [`PipelineError::InvalidInput`] naming the field;
//! 2. **context** ([`context::build_context`]): the model frame and input of models-spec §1–2;
//! 3. **infer**: ONNX Runtime via `crownsmith-model`;
//! 4. **surface**: predicted points back to model-frame mm, DPSR in the manifest's cube;
//! 5. **mesh**: marching cubes at ψ = 0;
//! 6. **finish** ([`finish::finish`]): outer surface trimmed on the margin line, intaglio at the
//!    cement gap, one closed solid;
//! 7. **adapt** ([`adapt`]): the outer anatomy deformed to the antagonist and neighbour contact
//!    targets within the material's minimum wall (on by default);
//! 8. **QA**: margin fit, occlusal and proximal contacts, wall thickness, mesh validity.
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

pub mod adapt;
pub mod case;
pub mod context;
mod error;
pub mod finish;
mod linalg;
pub mod plausibility;
pub mod qa;
mod surface;
pub mod validate;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crownsmith_dpsr::Dpsr;
use crownsmith_mesh::{PointCloud, TriMesh};
use crownsmith_model::{Model, ModelInput};
use serde::{Deserialize, Serialize};

use adapt::retry::{adapt_stage, after_as_returned};
pub use adapt::{AdaptOptions, AdaptReport, ConflictPolicy, Material};
pub use case::{Case, LOW_MARGIN_CONFIDENCE, MarginSource, load_case};
pub use error::{ErrorKind, PipelineError};
pub use finish::{FinishError, FinishOptions, OutputKind, SolidReport};
pub use qa::{ProximalReport, Qa, QaOptions, Side, ThicknessReport};
pub use validate::{decode_mesh, packed_mesh, validate_case};

/// Options of one generation; `None` = the manifest's value.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// DPSR resolution per axis (even, 32–256).
    pub dpsr_resolution: Option<usize>,
    /// DPSR σ, SAP units (0–8).
    pub dpsr_sigma: Option<f64>,
    /// Marching cubes on every `mesh_step`-th node of the DPSR grid, vertices snapped onto the
    /// full grid's surface (1–4; see [`crownsmith_dpsr::lattice`]). `None` =
    /// [`default_mesh_step`] of the resolution (2 at 128³: a 0.34 mm lattice, about a quarter of
    /// the triangles, every vertex on the 128³ surface).
    pub mesh_step: Option<usize>,
    /// Return the model's predicted points (mm, case frame).
    pub return_point_cloud: bool,
    /// Skip QA.
    pub skip_qa: bool,
    /// Stop with [`PipelineError::DeadlineExceeded`] when a stage would start after this.
    pub deadline: Option<Instant>,
    /// Finish settings: cement gap, margin distance and gap, spacing, insertion axis, output
    /// kind (a closed solid by default).
    pub finish: finish::FinishOptions,
    /// QA settings.
    pub qa: qa::QaOptions,
    /// Adaptation to the antagonist and the neighbours (on by default); the minimum wall it
    /// keeps is [`finish::FinishOptions::min_thickness_mm`].
    pub adapt: adapt::AdaptOptions,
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
    /// Validation (with detecting the margin line on the die when the case has none).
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
    /// Adaptation, with indexing the antagonist and the neighbours (shared with QA).
    pub adapt: Duration,
    /// QA (with indexing the antagonist and the neighbours when adaptation is off).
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
            + self.adapt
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
    /// What adaptation changed (`None` when it was turned off).
    pub adaptation: Option<AdaptReport>,
    /// Stage times.
    pub timings: Timings,
    /// Findings for the user.
    pub warnings: Vec<String>,
    /// Predicted oriented points, mm, case frame (when asked for).
    pub predicted: Option<PointCloud>,
    /// The model frame used.
    pub frame: context::Frame,
    /// Where the margin line came from: given, or detected on the die (with its confidence)
    /// because the case had none.
    pub margin_source: MarginSource,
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

/// Runs one stage: the deadline and cancellation check ([`Options::check`]), a `tracing` span
/// named after the stage, and its wall time into `$slot`.
macro_rules! stage {
    ($name:literal, $options:expr, $slot:expr, $body:expr) => {{
        check_deadline($options, $name)?;
        let _g = tracing::info_span!($name).entered();
        let s = Instant::now();
        let r = $body;
        $slot = s.elapsed();
        r
    }};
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
    /// [`PipelineError::DeadlineExceeded`], [`PipelineError::Model`], [`PipelineError::Surface`],
    /// [`PipelineError::Finish`] when no valid crown solid could be made.
    pub fn generate(&self, case: &Case, options: &Options) -> Result<Crown, PipelineError> {
        let manifest = self.model.manifest();
        let mut t = Timings::default();
        let (res, sigma, step) = surface_params(options, manifest)?;
        // Issue 22: a case without a margin line has it detected on the die first (on a copy;
        // callers that want the detected line call `Case::detect_margin` themselves first).
        let detected;
        let (case, detect_time) = if case.margin.is_empty() {
            check_deadline(options, "margin")?;
            let _g = tracing::info_span!("margin").entered();
            let s = Instant::now();
            let mut c = case.clone();
            c.detect_margin().map_err(|e| {
                PipelineError::invalid(
                    "margin_line",
                    format!("is empty and could not be detected on the die: {e}"),
                )
            })?;
            detected = c;
            (&detected, s.elapsed())
        } else {
            (case, Duration::ZERO)
        };
        let plausibility = stage!("validate", options, t.validate, validate_all(case, options))?;
        t.validate += detect_time;
        let ctx = stage!("context", options, t.context, {
            context::build_context(case, manifest)
        })?;
        let out = stage!("infer", options, t.infer, self.infer(&ctx, case.tooth_fdi))?;
        (t.queue, t.infer) = (out.queue, out.run);
        let solver = self.solver(res, sigma)?;
        let surf = stage!("dpsr", options, t.dpsr, {
            surface::reconstruct(&solver, step, manifest, &ctx.frame, &out)
        })?;
        (t.dpsr, t.mesh) = (surf.dpsr, surf.mc);
        let mut warnings: Vec<String> = case.margin_source.warning().into_iter().collect();
        warnings.extend(plausibility);
        warnings.extend(context::cropped_arch_warning(case, &ctx.frame));
        warnings.extend(surf.warnings.iter().cloned());
        let local = Local::of(case, &ctx, manifest);
        let (mut finished, axis) = stage!("finish", options, t.finish, {
            finish_stage(&surf.mesh, &local, &options.finish, &ctx.frame)
        })?;
        // Indexing the antagonist and the neighbours serves adaptation and QA: its time counts
        // in the first of them that runs.
        let indexed = Instant::now();
        let mut around = local.surroundings(case, &ctx.frame);
        if options.adapt.enabled {
            t.adapt += indexed.elapsed();
        } else if !options.skip_qa {
            t.qa += indexed.elapsed();
        }
        let adaptation = if options.adapt.enabled {
            // One adaptation of `f` (timed into `spent`: the tries below add up in t.adapt).
            let adapt_try =
                |f: &mut finish::Finished,
                 axis: [f64; 3],
                 around: &adapt::Surroundings,
                 repair: bool,
                 spent: &mut Duration|
                 -> Result<(AdaptReport, Vec<String>, bool), PipelineError> {
                    let took;
                    let r = stage!(
                        "adapt",
                        options,
                        took,
                        adapt_stage(f, &local, axis, around, options, case.tooth_fdi, repair)
                    );
                    *spent += took;
                    Ok(r)
                };
            // A relieved crown whose adaptation fails is finished again without the relief
            // (below) before a local repair is tried on it.
            let relieved = finished.relieved;
            let (mut report, mut w, mut undone) =
                adapt_try(&mut finished, axis, &around, !relieved, &mut t.adapt)?;
            // A relieved intaglio thins the wall where it moved out; where no adaptation of
            // that solid stays valid, the crown is finished again without the relief (a
            // tighter intaglio, adapted contacts) and kept when its adaptation holds; when that
            // fails too, the relieved one is adapted again with the local repair.
            if undone && finished.relieved {
                let plain = finish::FinishOptions {
                    relieve_intaglio: false,
                    ..options.finish
                };
                let again_finish;
                let (mut f2, a2) = stage!("finish", options, again_finish, {
                    finish_stage(&surf.mesh, &local, &plain, &ctx.frame)
                })?;
                t.finish += again_finish;
                let (r2, mut w2, undone2) = adapt_try(&mut f2, a2, &around, false, &mut t.adapt)?;
                if !undone2 {
                    w2.push(
                        "finished again without the intaglio relief: no adaptation of the relieved crown was a valid solid (check the die clearance in QA)"
                            .to_string(),
                    );
                    (finished, report, w, undone) = (f2, r2, w2, false);
                } else {
                    // Neither adapts as a whole: the relieved crown (it seats) adapted again
                    // and repaired where it crosses itself.
                    let (r3, w3, undone3) =
                        adapt_try(&mut finished, axis, &around, true, &mut t.adapt)?;
                    if !undone3 {
                        (report, w, undone) = (r3, w3, false);
                    }
                }
            }
            // Still undone: the bite is what folds the solid, so the neighbours are adapted
            // alone (issue 23: proximal contacts adapted whatever the occlusal outcome) and
            // the occlusal surface stays as designed, reported so.
            if undone && around.antagonist.is_some() && !around.neighbours.is_empty() {
                let antagonist = around.antagonist.take();
                let proximal = adapt_try(&mut finished, axis, &around, true, &mut t.adapt);
                around.antagonist = antagonist;
                let (mut rp, mut wp, undone_p) = proximal?;
                if !undone_p {
                    let why = report
                        .conflicts
                        .iter()
                        .find_map(|c| c.strip_prefix("undone: "))
                        .unwrap_or("not a valid solid")
                        .to_string();
                    rp.occlusal = report.occlusal;
                    rp.occlusal_class = report.occlusal_class;
                    let said = format!(
                        "occlusal contact left as designed: adapting the bite gave no valid solid ({why}); the neighbours were adapted alone"
                    );
                    wp.insert(0, format!("adaptation: {said}"));
                    rp.conflicts.insert(0, said);
                    (report, w) = (rp, wp);
                }
            }
            warnings.extend(finished.warnings.iter().cloned());
            warnings.extend(w);
            Some(report)
        } else {
            warnings.extend(finished.warnings.iter().cloned());
            None
        };
        let qa = if options.skip_qa {
            None
        } else {
            let took;
            let (report, w) = stage!(
                "qa",
                options,
                took,
                Ok::<_, PipelineError>(qa::assess(
                    &finished,
                    &local.margin,
                    &around,
                    case.master.faces.is_empty() && !case.master.positions.is_empty(),
                    &local.die,
                    &options.qa,
                    &options.finish,
                ))
            )?;
            t.qa += took;
            warnings.extend(w);
            Some(report)
        };
        let mut adaptation = adaptation;
        if let (Some(a), Some(q)) = (adaptation.as_mut(), qa.as_ref()) {
            after_as_returned(a, q, &mut warnings);
        }
        let mut crown = assemble(finished, qa, t, warnings, &surf, &ctx.frame, options);
        crown.adaptation = adaptation;
        crown.margin_source = case.margin_source.clone();
        Ok(crown)
    }

    fn infer(
        &self,
        ctx: &context::Context,
        tooth_fdi: u32,
    ) -> Result<crownsmith_model::ModelOutput, PipelineError> {
        Ok(self.model.infer(&ModelInput {
            batch: 1,
            context: ctx.context.clone(),
            margin: ctx.margin.clone(),
            // Passed to the graph only when the manifest declares an `fdi` input (contract v2).
            fdi: vec![i64::from(tooth_fdi)],
        })?)
    }
}

/// The marching-cubes lattice step used when [`Options::mesh_step`] is `None`: 2 from 96³ up
/// (at the default 128³ over the 22 mm cube a 0.34 mm lattice: finer than the model's 8,192
/// predicted points resolve on a crown, and the chord between snapped vertices stays within
/// about 0.02 mm of the 128³ surface), 1 below.
pub fn default_mesh_step(resolution: usize) -> usize {
    if resolution >= 96 { 2 } else { 1 }
}

fn surface_params(
    options: &Options,
    manifest: &crownsmith_model::Manifest,
) -> Result<(usize, f64, usize), PipelineError> {
    let res = options.dpsr_resolution.unwrap_or(manifest.dpsr.resolution);
    let sigma = options.dpsr_sigma.unwrap_or(manifest.dpsr.sigma);
    if !crownsmith_model::dpsr_resolution_ok(res) {
        return Err(PipelineError::invalid(
            "options.dpsr_resolution",
            format!(
                "{res} is not an even number in {}–{}",
                crownsmith_model::DPSR_RESOLUTION_MIN,
                crownsmith_model::DPSR_RESOLUTION_MAX
            ),
        ));
    }
    if !(sigma.is_finite() && (0.0..=8.0).contains(&sigma)) {
        return Err(PipelineError::invalid(
            "options.dpsr_sigma",
            format!("{sigma} is not in 0–8"),
        ));
    }
    let step = options.mesh_step.unwrap_or_else(|| default_mesh_step(res));
    if !(1..=crownsmith_dpsr::lattice::MAX_STEP).contains(&step) || res / step < 16 {
        return Err(PipelineError::invalid(
            "options.mesh_step",
            format!(
                "{step} is not in 1–{} with at least 16 lattice nodes per axis at {res}³",
                crownsmith_dpsr::lattice::MAX_STEP
            ),
        ));
    }
    Ok((res, sigma, step))
}

/// Validation of the case (with its plausibility warnings) and of the finish and QA options.
fn validate_all(case: &Case, options: &Options) -> Result<Vec<String>, PipelineError> {
    let warnings = validate::validate_case_with(case, options)?;
    options
        .adapt
        .validate()
        .map_err(|(f, r)| PipelineError::invalid(format!("options.adapt.{f}"), r))?;
    options
        .finish
        .validate()
        .map_err(|(f, r)| PipelineError::invalid(format!("options.finish.{f}"), r))?;
    options
        .qa
        .validate()
        .map_err(|(f, r)| PipelineError::invalid(format!("options.qa.{f}"), r))?;
    Ok(warnings)
}

/// The case around the tooth in model-frame mm: the resampled margin and the die crop.
struct Local {
    margin: Vec<[f64; 3]>,
    die: TriMesh,
    crop_radius: f64,
}

impl Local {
    fn of(case: &Case, ctx: &context::Context, manifest: &crownsmith_model::Manifest) -> Local {
        let crop_radius = manifest.context.crop_radius_mm + 2.0;
        Local {
            margin: ctx
                .margin_mm
                .iter()
                .map(|p| ctx.frame.to_local_mm(*p))
                .collect(),
            die: qa::local_crop(&case.die, &ctx.frame, crop_radius),
            crop_radius,
        }
    }

    /// The antagonist and the neighbours around the tooth, indexed once for adaptation and QA.
    fn surroundings(&self, case: &Case, frame: &context::Frame) -> adapt::Surroundings {
        let _g = tracing::info_span!("surroundings").entered();
        let (antagonist, neighbours) = rayon::join(
            || {
                let antagonist = qa::local_crop(&case.antagonist, frame, self.crop_radius);
                qa::antagonist_index(&antagonist)
            },
            || {
                let master = qa::local_crop(&case.master, frame, self.crop_radius);
                qa::neighbours(&master, &self.die)
            },
        );
        adapt::Surroundings {
            antagonist,
            neighbours,
        }
    }
}

/// The finished crown and the insertion axis used, model frame (unit).
fn finish_stage(
    surface: &TriMesh,
    local: &Local,
    options: &finish::FinishOptions,
    frame: &context::Frame,
) -> Result<(finish::Finished, [f64; 3]), PipelineError> {
    let mut o = *options;
    if let Some(a) = o.insertion_axis {
        // Case frame → model frame (rotation only).
        let l = frame
            .rotation
            .map(|row| row[0] * a[0] + row[1] * a[1] + row[2] * a[2]);
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        if !(n > 0.0 && l[2] / n >= 0.3) {
            return Err(PipelineError::invalid(
                "options.finish.insertion_axis",
                format!(
                    "{a:?} is more than 72° from the occlusal direction of the preparation (the crown could not be seated)"
                ),
            ));
        }
        o.insertion_axis = Some(l.map(|v| v / n));
    }
    let finished = finish::finish(surface, &local.margin, &local.die, &o)?;
    let axis = finished.axis;
    Ok((finished, axis))
}

/// The crown in the case frame.
fn assemble(
    finished: finish::Finished,
    qa: Option<Qa>,
    timings: Timings,
    warnings: Vec<String>,
    surf: &surface::Surface,
    frame: &context::Frame,
    options: &Options,
) -> Crown {
    let mut mesh = finished.mesh;
    for p in mesh.positions.iter_mut() {
        *p = frame
            .local_mm_to_scanner(p.map(f64::from))
            .map(|v| v as f32);
    }
    let predicted = options.return_point_cloud.then(|| PointCloud {
        positions: surf
            .points
            .iter()
            .map(|p| {
                frame
                    .local_mm_to_scanner(p.map(f64::from))
                    .map(|v| v as f32)
            })
            .collect(),
        normals: Some(
            surf.normals
                .iter()
                .map(|n| frame.dir_to_scanner(n.map(f64::from)).map(|v| v as f32))
                .collect(),
        ),
    });
    Crown {
        mesh,
        qa,
        adaptation: None,
        timings,
        warnings,
        predicted,
        frame: *frame,
        margin_source: MarginSource::Given,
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
