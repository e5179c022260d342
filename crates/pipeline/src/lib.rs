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

pub use adapt::{AdaptOptions, AdaptReport, ConflictPolicy, Material};
pub use case::{Case, load_case};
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
    /// Adaptation.
    pub adapt: Duration,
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
        let plausibility = stage!("validate", options, t.validate, validate_all(case, options))?;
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
        let mut warnings = plausibility;
        warnings.extend(context::cropped_arch_warning(case, &ctx.frame));
        warnings.extend(surf.warnings.iter().cloned());
        let local = Local::of(case, &ctx, manifest);
        let (mut finished, axis) = stage!("finish", options, t.finish, {
            finish_stage(&surf.mesh, &local, &options.finish, &ctx.frame)
        })?;
        let mut around = local.surroundings(case, &ctx.frame);
        let adaptation = if options.adapt.enabled {
            let relieved = finished.relieved;
            let (mut report, mut w, mut undone) = stage!(
                "adapt",
                options,
                t.adapt,
                Ok::<_, PipelineError>(adapt_stage(
                    &mut finished,
                    &local,
                    axis,
                    &around,
                    options,
                    case.tooth_fdi,
                    // A relieved crown whose adaptation fails is finished again without the
                    // relief (below) before a local repair is tried on it.
                    !relieved,
                ))
            )?;
            // A relieved intaglio thins the wall where it moved out; where no adaptation of
            // that solid stays valid, the crown is finished again without the relief (a
            // tighter intaglio, adapted contacts) and kept when its adaptation holds; when that
            // fails too, the relieved one is adapted again with the local repair.
            if undone && finished.relieved {
                let plain = finish::FinishOptions {
                    relieve_intaglio: false,
                    ..options.finish
                };
                let (again_finish, again_adapt);
                let (mut f2, a2) = stage!("finish", options, again_finish, {
                    finish_stage(&surf.mesh, &local, &plain, &ctx.frame)
                })?;
                let (r2, mut w2, undone2) = stage!(
                    "adapt",
                    options,
                    again_adapt,
                    Ok::<_, PipelineError>(adapt_stage(
                        &mut f2,
                        &local,
                        a2,
                        &around,
                        options,
                        case.tooth_fdi,
                        false,
                    ))
                )?;
                t.finish += again_finish;
                t.adapt += again_adapt;
                if !undone2 {
                    w2.push(
                        "finished again without the intaglio relief: no adaptation of the relieved crown was a valid solid (check the die clearance in QA)"
                            .to_string(),
                    );
                    (finished, report, w) = (f2, r2, w2);
                    undone = false;
                } else {
                    // Neither adapts as a whole: the relieved crown (it seats) adapted again
                    // and repaired where it crosses itself.
                    let again_repair;
                    let (r3, w3, undone3) = stage!(
                        "adapt",
                        options,
                        again_repair,
                        Ok::<_, PipelineError>(adapt_stage(
                            &mut finished,
                            &local,
                            axis,
                            &around,
                            options,
                            case.tooth_fdi,
                            true,
                        ))
                    )?;
                    t.adapt += again_repair;
                    if !undone3 {
                        (report, w) = (r3, w3);
                        undone = false;
                    }
                }
            }
            // Still undone: the bite is what folds the solid, so the neighbours are adapted
            // alone (issue 23: proximal contacts adapted whatever the occlusal outcome) and
            // the occlusal surface stays as designed, reported so.
            if undone && around.antagonist.is_some() && !around.neighbours.is_empty() {
                let antagonist = around.antagonist.take();
                let again_proximal;
                let (mut rp, mut wp, undone_p) = stage!(
                    "adapt",
                    options,
                    again_proximal,
                    Ok::<_, PipelineError>(adapt_stage(
                        &mut finished,
                        &local,
                        axis,
                        &around,
                        options,
                        case.tooth_fdi,
                        true,
                    ))
                )?;
                around.antagonist = antagonist;
                t.adapt += again_proximal;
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
            let (report, w) = stage!(
                "qa",
                options,
                t.qa,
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
            warnings.extend(w);
            Some(report)
        };
        let mut adaptation = adaptation;
        if let (Some(a), Some(q)) = (adaptation.as_mut(), qa.as_ref()) {
            after_as_returned(a, q, &mut warnings);
        }
        let mut crown = assemble(finished, qa, t, warnings, &surf, &ctx.frame, options);
        crown.adaptation = adaptation;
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
        let master = qa::local_crop(&case.master, frame, self.crop_radius);
        let antagonist = qa::local_crop(&case.antagonist, frame, self.crop_radius);
        adapt::Surroundings {
            antagonist: qa::antagonist_index(&antagonist),
            neighbours: qa::neighbours(&master, &self.die),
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

/// Adapts the finished crown; the solid is re-checked and, should the deformed one fail a
/// check, adaptation runs again without the height fit, then with the cautious reaches
/// ([`adapt::AdaptOptions::cautious`]); should those fail too, the first attempt is repaired
/// where it crossed itself when `repair` is set and that is in few places
/// ([`repair_adapted`]), and failing that the unadapted solid is kept with a warning (never an
/// invalid solid) and the third value is true. `fdi` (0 = unknown) picks
/// the occlusal reach ([`adapt::AdaptOptions::for_tooth`]).
#[allow(clippy::too_many_arguments)]
fn adapt_stage(
    finished: &mut finish::Finished,
    local: &Local,
    axis: [f64; 3],
    around: &adapt::Surroundings,
    options: &Options,
    fdi: u32,
    repair: bool,
) -> (AdaptReport, Vec<String>, bool) {
    let adapt_options = options.adapt.for_tooth(fdi);
    let before = finished.clone();
    let first = adapt_checked(
        finished,
        &before,
        local,
        axis,
        around,
        options,
        &adapt_options,
    );
    let (why, mut report) = match first {
        Ok((r, w)) => return (r, w, false),
        Err(e) => *e,
    };
    let first_failed = repair.then(|| finished.clone());
    // First without the height fit (scaling the anatomy can fold a steep wall), then with
    // the cautious reaches.
    let no_fit = adapt::AdaptOptions {
        fit_height: false,
        ..adapt_options
    };
    let cautious = adapt_options.cautious();
    let mut tried = vec![adapt_options];
    for (fallback, what) in [
        (no_fit, "without the height fit".to_string()),
        (
            cautious,
            format!(
                "with the cautious reaches (occlusal {:.2} mm, proximal {:.2} mm, no height fit)",
                cautious.occlusal_reach_mm, cautious.proximal_reach_mm
            ),
        ),
    ] {
        if tried.contains(&fallback) {
            continue;
        }
        tried.push(fallback);
        *finished = before.clone();
        if let Ok((report, mut warnings)) =
            adapt_checked(finished, &before, local, axis, around, options, &fallback)
        {
            warnings.push(format!(
                "adaptation: the full reach gave an invalid solid ({why}); adapted again {what}"
            ));
            return (report, warnings, false);
        }
    }
    // The first attempt repaired where it crossed itself, when it crossed itself in few places:
    // the moves smoothed around the new crossings, then taken back there, half of them first,
    // then all over more and more rings (the crown stays adapted elsewhere; QA's figures of the
    // returned crown go into the report).
    if let Some(first) = first_failed {
        *finished = first;
        let (_, pairs) = recheck(finished, &before);
        let mut old = before.crossing_pairs.clone();
        old.sort_unstable();
        let new_pairs = pairs
            .iter()
            .filter(|p| old.binary_search(p).is_err())
            .count();
        // Only an adaptation that reached the bite (within 0.05 mm) is worth repairing: one the
        // minimum wall held in the antagonist needs the preparation's room (QA's preparation
        // report), and the crown stays as designed.
        let reached = report
            .occlusal
            .as_ref()
            .is_none_or(|o| o.after_mm >= o.target_mm[0] - 0.05);
        if reached
            && new_pairs <= MAX_REPAIRED_CROSSINGS
            && let Some(done) =
                repair_adapted(finished, &before, local, axis, options, &report, &why)
        {
            return done;
        }
    }
    *finished = before;
    let warnings = vec![format!(
        "adaptation undone: the deformed crown was not a valid solid ({why}); the crown is returned as designed, check its contacts"
    )];
    // The report describes the crown returned, as designed: its contacts are where they were
    // before, and the failed attempt's conflicts (about a shape not returned) are dropped. (The
    // contact areas and closest heights are still the attempt's: not re-measured here.)
    let as_designed = |c: &mut adapt::ContactChange| {
        c.after_mm = c.before_mm;
        c.penetration_after_mm = (-c.before_mm).max(0.0);
        c.met = c.before_mm >= c.target_mm[0] && c.before_mm <= c.target_mm[1];
    };
    if let Some(o) = report.occlusal.as_mut() {
        as_designed(o);
        report.occlusal_class = Some(crownsmith_metrics::OcclusalClass::of(o.after_mm));
    }
    for p in &mut report.proximal {
        as_designed(&mut p.contact);
        p.class = crownsmith_metrics::ProximalClass::of(p.contact.after_mm);
    }
    report.conflicts = vec![format!("undone: {why}")];
    report.max_displacement_mm = 0.0;
    report.moved_area_mm2 = 0.0;
    report.height_scale = None;
    (report, warnings, true)
}

/// The adaptation report's "after" figures set to the crown as returned, as QA measured it (the
/// same metric): a separation pass after adaptation (new crossings of the outer surface moved
/// out to the wall, [`adapt_checked`]) moves outer vertices after the report was measured. A
/// contact that this leaves outside its band gets a conflict (and its warning) saying so. An
/// undone adaptation's report already describes the crown as designed and stays.
fn after_as_returned(report: &mut AdaptReport, qa: &qa::Qa, warnings: &mut Vec<String>) {
    if report.conflicts.iter().any(|c| c.starts_with("undone")) {
        return;
    }
    let mut added = Vec::new();
    let mut set = |what: String, c: &mut adapt::ContactChange, after: f64| {
        if (c.after_mm - after).abs() <= 1e-9 {
            return;
        }
        let was_met = c.met;
        c.after_mm = after;
        c.penetration_after_mm = (-after).max(0.0);
        c.met = after >= c.target_mm[0] && after <= c.target_mm[1];
        if was_met && !c.met {
            added.push(format!(
                "{what} contact {after:.3} mm is outside the target {:.3}…{:.3} mm as returned (the outer surface was moved after adaptation: out of the intaglio, or where the adaptation crossed itself)",
                c.target_mm[0], c.target_mm[1]
            ));
        }
    };
    if let (Some(o), Some(q)) = (report.occlusal.as_mut(), qa.occlusal.as_ref()) {
        set("occlusal".to_string(), o, q.min_signed_distance_mm);
        report.occlusal_class = Some(crownsmith_metrics::OcclusalClass::of(o.after_mm));
    }
    for p in &mut report.proximal {
        if let Some(q) = qa.proximal.iter().find(|q| q.side == p.side) {
            set(
                format!("{:?} proximal", p.side),
                &mut p.contact,
                q.min_signed_distance_mm,
            );
            p.class = crownsmith_metrics::ProximalClass::of(p.contact.after_mm);
        }
    }
    warnings.extend(added.iter().map(|c| format!("adaptation: {c}")));
    report.conflicts.extend(added);
}

/// The most new crossing pairs an adaptation may have for [`repair_adapted`] to try: more
/// means a fold over a whole region (a deep bite pushed into a steep wall), which a local
/// repair only crumples.
const MAX_REPAIRED_CROSSINGS: usize = 32;

/// Repairs an adapted solid `finished` that crossed itself (`why`) locally around its new
/// crossings ([`Repair`], step after step, each re-checked): the adaptation's report and
/// warnings once one gives a valid solid, `None` when none did (`finished` is then the last
/// try: the caller restores it).
fn repair_adapted(
    finished: &mut finish::Finished,
    before: &finish::Finished,
    local: &Local,
    axis: [f64; 3],
    options: &Options,
    report: &AdaptReport,
    why: &str,
) -> Option<(AdaptReport, Vec<String>, bool)> {
    let steps = [
        (Repair::Smooth(20), 3usize),
        (Repair::Smooth(40), 6),
        (Repair::Back(0.5), 1),
        (Repair::Back(0.5), 2),
        (Repair::Back(1.0), 2),
        (Repair::Back(1.0), 4),
        (Repair::Back(1.0), 8),
    ];
    for (repair, rings) in steps {
        let (_, pairs) = recheck(finished, before);
        let moved = match repair {
            Repair::Smooth(n) => finish::smooth_moves(
                finished,
                before,
                &pairs,
                rings,
                n,
                options.finish.min_thickness_mm,
            ),
            Repair::Back(share) => finish::take_back_moves(finished, before, &pairs, rings, share),
        };
        if !moved {
            continue;
        }
        if let Ok((report, mut warnings)) =
            validate_adapted(finished, before, local, axis, options, report.clone())
        {
            let thinned = thinned_share(finished, before, options.finish.min_thickness_mm);
            tracing::debug!(?repair, rings, thinned, "adaptation repaired");
            if thinned > MAX_REPAIR_THINNED {
                // A repair that takes the wall is no repair: the bite needs the preparation's
                // room (QA's preparation report says where), not a thinner crown.
                return None;
            }
            let how = match repair {
                Repair::Smooth(_) => "smoothed",
                Repair::Back(_) => "taken back",
            };
            warnings.push(format!(
                "adaptation: the deformed crown crossed itself ({why}); the moves were {how} there (within {rings} ring{} of those faces)",
                if rings == 1 { "" } else { "s" }
            ));
            return Some((report, warnings, false));
        }
    }
    None
}

/// The largest share of the outer surface's vertices a repaired adaptation may have moved
/// under the minimum wall ([`thinned_share`]).
const MAX_REPAIR_THINNED: f64 = 0.005;

/// The share of the outer vertices of `finished` that lie nearer the intaglio than
/// `min_wall_mm` (less 0.01 mm) and nearer than in `before` by more than 0.01 mm: what its
/// moves since `before` took of the wall. 0 without an intaglio index.
fn thinned_share(finished: &finish::Finished, before: &finish::Finished, min_wall_mm: f64) -> f64 {
    let Some(index) = finished.intaglio_index.as_ref() else {
        return 0.0;
    };
    let n = finished.outer_surface.positions.len();
    if n == 0 || before.outer_surface.positions.len() != n {
        return 0.0;
    }
    let wall = |p: [f32; 3]| {
        index
            .closest_within(p.map(f64::from), min_wall_mm)
            .map_or(f64::INFINITY, |c| c.distance)
    };
    let thinned = (0..n)
        .filter(|&v| {
            let (p, q) = (
                finished.outer_surface.positions[v],
                before.outer_surface.positions[v],
            );
            p != q && {
                let now = wall(p);
                now < min_wall_mm - 0.01 && now < wall(q) - 0.01
            }
        })
        .count();
    thinned as f64 / n as f64
}

/// A local repair of an adaptation that crossed itself, around the new crossings.
#[derive(Clone, Copy, Debug)]
enum Repair {
    /// The moves smoothed by that many steps ([`finish::smooth_moves`]).
    Smooth(usize),
    /// That share of the moves taken back ([`finish::take_back_moves`]).
    Back(f64),
}

/// Why an adapted solid was refused, with the adaptation's report.
type Invalid = (String, AdaptReport);

/// One adaptation of `finished` with `adapt_options` and the re-check of the moved solid:
/// the report and warnings, or why the moved solid is invalid with the report (`finished` is
/// then the moved, invalid one: the caller restores it).
#[allow(clippy::too_many_arguments)]
fn adapt_checked(
    finished: &mut finish::Finished,
    before: &finish::Finished,
    local: &Local,
    axis: [f64; 3],
    around: &adapt::Surroundings,
    options: &Options,
    adapt_options: &adapt::AdaptOptions,
) -> Result<(AdaptReport, Vec<String>), Box<Invalid>> {
    let report = adapt::adapt(
        finished,
        &local.margin,
        axis,
        around,
        options.finish.min_thickness_mm,
        adapt_options,
    );
    validate_adapted(finished, before, local, axis, options, report)
}

/// The re-check of an adapted solid (see [`adapt_checked`]): the report and warnings, or why
/// the moved solid is invalid.
fn validate_adapted(
    finished: &mut finish::Finished,
    before: &finish::Finished,
    local: &Local,
    axis: [f64; 3],
    options: &Options,
    report: AdaptReport,
) -> Result<(AdaptReport, Vec<String>), Box<Invalid>> {
    let warnings: Vec<String> = report
        .conflicts
        .iter()
        .map(|c| format!("adaptation: {c}"))
        .collect();
    if report.max_displacement_mm > 0.0 && finished.solid.is_some() {
        let (check, pairs) = recheck(finished, before);
        // New crossings of the outer surface (a contact moved a wall into the intaglio) get one
        // pass of the finishing's separation before the deformed solid is judged.
        let n_outer = finished.outer_surface.faces.len() as u32;
        let outer = |p: &[(u32, u32)]| {
            p.iter()
                .filter(|(i, j)| *i < n_outer || *j < n_outer)
                .count()
        };
        let (check, pairs) = if outer(&pairs) > outer(&before.crossing_pairs)
            && finish::separate_finished(
                finished,
                &local.margin,
                axis,
                options.finish.min_thickness_mm,
                &pairs,
            ) > 0
        {
            recheck(finished, before)
        } else {
            (check, pairs)
        };
        // Moving vertices keeps the topology; what can break is geometry: degenerate or
        // crossing triangles, the volume's sign. Crossings the designed solid already had (and
        // was allowed to have, see FinishOptions::reject_self_intersections; scanned dies
        // bring thousands into the intaglio) may stay; adaptation must not add any that
        // involve the outer surface, the only part it moves (its faces come first).
        let crossings_ok = check.self_intersections == 0
            || (!options.finish.reject_self_intersections
                && outer(&pairs) <= outer(&before.crossing_pairs));
        let rest_ok = finish::SolidReport {
            self_intersections: 0,
            ..check
        }
        .is_valid();
        if crossings_ok && rest_ok {
            finished.solid = Some(check);
            finished.crossing_pairs = pairs;
        } else {
            return Err(Box::new((check.problem().unwrap_or_default(), report)));
        }
    }
    Ok((report, warnings))
}

/// The solid checks of `finished` after adaptation moved positions of `before`: the topology
/// checks (closed, oriented, manifold, components) carry over; the geometry ones are redone, and
/// crossings are searched again only among faces with a moved vertex (the designed solid's
/// pairs between unmoved faces stand).
fn recheck(
    finished: &finish::Finished,
    before: &finish::Finished,
) -> (finish::SolidReport, Vec<(u32, u32)>) {
    let mut check = before
        .solid
        .unwrap_or_else(|| finish::solid_report(&before.mesh));
    let mesh = &finished.mesh;
    check.volume_mm3 = crownsmith_mesh::topology::signed_volume(mesh);
    check.degenerate_faces = (0..mesh.faces.len())
        .filter(|&fi| {
            let f = mesh.faces[fi];
            f[0] == f[1]
                || f[1] == f[2]
                || f[0] == f[2]
                || finish::check::triangle_area(mesh.triangle(fi))
                    < finish::check::MIN_TRIANGLE_AREA_MM2
        })
        .count();
    // Only faces with a moved vertex can have gained or lost a crossing: the designed
    // solid's pairs between unmoved faces stand, the rest is searched again.
    let moved_vertex: Vec<bool> = mesh
        .positions
        .iter()
        .zip(&before.mesh.positions)
        .map(|(a, b)| a != b)
        .collect();
    let moved: Vec<bool> = mesh
        .faces
        .iter()
        .map(|f| f.iter().any(|&v| moved_vertex[v as usize]))
        .collect();
    let mut pairs: Vec<(u32, u32)> = before
        .crossing_pairs
        .iter()
        .copied()
        .filter(|&(i, j)| !moved[i as usize] && !moved[j as usize])
        .collect();
    pairs.extend(finish::check::intersecting_pairs_among(mesh, Some(&moved)));
    pairs.sort_unstable();
    pairs.dedup();
    check.self_intersections = pairs.len();
    (check, pairs)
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
