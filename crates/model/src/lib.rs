//! crownsmith-model: loads a `crown-completion-v1` or `-v2` model (models-spec) and runs it with
//! ONNX Runtime.
//!
//! What it does: reads `manifest.json`, validates it against `models-spec/manifest.schema.json`
//! (embedded) and the contract, checks it against the ONNX file (sha256 of the bytes,
//! input/output names, dtypes and shapes as ONNX Runtime reports them) and refuses a mismatch
//! with a message naming the tensor; locates and loads the ONNX Runtime library
//! ([`runtime`]: flag > `ORT_DYLIB_PATH` > project default); keeps a pool of sessions so that
//! concurrent requests run in parallel; warms the sessions up.
//!
//! What it does not do: build the model input from a case (that is `crownsmith-pipeline`),
//! or any geometry. Tensors are flat `f32` slices in the model frame, row-major `[B, N, C]`.
//!
//! ```no_run
//! use crownsmith_model::{Model, ModelOptions, ModelInput};
//! let model = Model::load("models/default".as_ref(), &ModelOptions::default())?;
//! let m = model.manifest();
//! let (n, k) = (m.context.total_points(), m.frame.margin_points);
//! let input = ModelInput { batch: 1, context: vec![0.0; n * 6], margin: vec![0.0; k * 3], fdi: vec![36] };
//! let out = model.infer(&input)?;
//! assert_eq!(out.points.len(), model.output_points() * 3);
//! # Ok::<(), crownsmith_model::ModelError>(())
//! ```
#![deny(unsafe_code)]
#![warn(missing_docs)]

mod error;
pub mod manifest;
mod pool;
pub mod runtime;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorRef, ValueType};
use sha2::{Digest, Sha256};

pub use error::ModelError;
pub use manifest::{
    DPSR_RESOLUTION_MAX, DPSR_RESOLUTION_MIN, Dim, LingualReference, Manifest, TensorDecl,
    dpsr_resolution_ok,
};
use pool::Pool;
pub use runtime::{LibraryLocation, LibrarySource, Runtime, locate_library};

/// How to load a model.
#[derive(Debug, Clone)]
pub struct ModelOptions {
    /// ONNX Runtime library; `None` = `ORT_DYLIB_PATH`, then the project default.
    pub ort_library: Option<PathBuf>,
    /// Sessions in the pool = concurrent inferences (default 1; ≥ 1).
    pub sessions: usize,
    /// ONNX Runtime intra-op threads per session (default 1; ≥ 1).
    pub intra_threads: usize,
    /// Run each session once on zeros after loading (default true), so the first request does
    /// not pay for lazy initialisation.
    pub warm_up: bool,
}

impl Default for ModelOptions {
    fn default() -> Self {
        ModelOptions {
            ort_library: None,
            sessions: 1,
            intra_threads: 1,
            warm_up: true,
        }
    }
}

/// A tensor as ONNX Runtime reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    /// Name in the graph.
    pub name: String,
    /// Element type, e.g. `float32`.
    pub dtype: String,
    /// Dimensions; `-1` for a dynamic one.
    pub shape: Vec<i64>,
}

/// The input of one inference: `batch` cases, flat row-major, model frame.
#[derive(Debug, Clone)]
pub struct ModelInput {
    /// Number of cases B (≥ 1).
    pub batch: usize,
    /// `context`, `B × N × 6` f32: x, y, z (model units) then the one-hot source.
    pub context: Vec<f32>,
    /// `margin`, `B × M × 3` f32, model units.
    pub margin: Vec<f32>,
    /// The FDI tooth number of each case (11–48, 0 = unknown): `B` values, or empty for "all
    /// unknown". Passed as the `fdi` input only to models whose manifest declares it (contract
    /// `crown-completion-v2`); a v1 model ignores it.
    pub fdi: Vec<i64>,
}

/// The output of one inference: `batch` cases, flat row-major, model frame.
#[derive(Debug, Clone)]
pub struct ModelOutput {
    /// Number of cases B.
    pub batch: usize,
    /// `points`, `B × K × 3` f32, model units.
    pub points: Vec<f32>,
    /// `normals`, `B × K × 3` f32, unit vectors (model frame).
    pub normals: Vec<f32>,
    /// Time spent waiting for a free session.
    pub queue: Duration,
    /// Time spent in ONNX Runtime.
    pub run: Duration,
}

/// A loaded, validated model with a pool of sessions. `Sync`: share it behind an `Arc`.
pub struct Model {
    manifest: Manifest,
    manifest_path: PathBuf,
    onnx_path: PathBuf,
    sha256: String,
    inputs: Vec<TensorInfo>,
    outputs: Vec<TensorInfo>,
    pool: Pool<Session>,
    options: ModelOptions,
    runtime: Runtime,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("name", &self.manifest.name)
            .field("version", &self.manifest.version)
            .field("sha256", &self.sha256)
            .field("onnx", &self.onnx_path)
            .finish()
    }
}

/// Lower-case hex sha256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn dtype_name(ty: &ort::value::TensorElementType) -> String {
    use ort::value::TensorElementType as T;
    match ty {
        T::Float32 => "float32".into(),
        T::Float64 => "float64".into(),
        T::Float16 => "float16".into(),
        T::Int64 => "int64".into(),
        T::Int32 => "int32".into(),
        other => other.to_string(),
    }
}

fn outlet_info(o: &ort::value::Outlet) -> TensorInfo {
    match o.dtype() {
        ValueType::Tensor { ty, shape, .. } => TensorInfo {
            name: o.name().to_string(),
            dtype: dtype_name(ty),
            shape: shape.to_vec(),
        },
        other => TensorInfo {
            name: o.name().to_string(),
            dtype: other.to_string(),
            shape: Vec::new(),
        },
    }
}

/// Checks the graph's tensors against the manifest's declarations: same set of names, dtypes
/// equal, ranks equal, fixed dims equal, a manifest dynamic dim is dynamic (-1) in the graph.
fn check_signature(
    kind: &str,
    declared: &[TensorDecl],
    actual: &[TensorInfo],
) -> Result<(), String> {
    for d in declared {
        let Some(a) = actual.iter().find(|a| a.name == d.name) else {
            let names: Vec<&str> = actual.iter().map(|a| a.name.as_str()).collect();
            return Err(format!(
                "manifest {kind} `{}` is not in the graph (graph {kind}s: {names:?})",
                d.name
            ));
        };
        if a.dtype != d.dtype {
            return Err(format!(
                "{kind} `{}`: manifest dtype {}, graph dtype {}",
                d.name, d.dtype, a.dtype
            ));
        }
        let dims_ok = a.shape.len() == d.shape.len()
            && d.shape.iter().zip(&a.shape).all(|(dd, ad)| match dd {
                Dim::Fixed(n) => *ad == *n as i64,
                Dim::Dynamic(_) => *ad < 0,
            });
        if !dims_ok {
            return Err(format!(
                "{kind} `{}`: manifest shape {}, graph shape {:?} (-1 = dynamic)",
                d.name,
                d.shape_text(),
                a.shape
            ));
        }
    }
    for a in actual {
        if !declared.iter().any(|d| d.name == a.name) {
            return Err(format!(
                "graph {kind} `{}` is not declared in the manifest",
                a.name
            ));
        }
    }
    Ok(())
}

impl Model {
    /// Loads a model from a directory holding `manifest.json` (or from the manifest file itself),
    /// verifies it against the ONNX file and builds `options.sessions` sessions.
    ///
    /// # Errors
    /// [`ModelError::RuntimeNotFound`]/[`ModelError::RuntimeLoad`] when ONNX Runtime is missing,
    /// [`ModelError::ManifestParse`]/[`ModelError::ManifestInvalid`] for a bad manifest,
    /// [`ModelError::HashMismatch`] or [`ModelError::SignatureMismatch`] when the manifest does
    /// not describe the ONNX file, [`ModelError::Session`] when ONNX Runtime refuses the graph.
    pub fn load(path: &Path, options: &ModelOptions) -> Result<Model, ModelError> {
        let manifest_path = if path.extension().is_some_and(|e| e == "json") && !path.is_dir() {
            path.to_path_buf()
        } else {
            path.join("manifest.json")
        };
        let manifest = Manifest::from_file(&manifest_path)?;
        let onnx_path = manifest.onnx_path(&manifest_path);
        let bytes = std::fs::read(&onnx_path).map_err(|source| ModelError::Io {
            path: onnx_path.clone(),
            source,
        })?;
        let sha256 = sha256_hex(&bytes);
        if !sha256.eq_ignore_ascii_case(&manifest.onnx.sha256) {
            return Err(ModelError::HashMismatch {
                path: onnx_path,
                expected: manifest.onnx.sha256.clone(),
                actual: sha256,
            });
        }
        let runtime = runtime::runtime(options.ort_library.as_deref())?;
        let sessions = options.sessions.max(1);
        let threads = options.intra_threads.max(1);
        // Sessions are built in parallel: graph optimisation dominates a container's start to
        // SERVING, and each build is independent.
        let pool = std::thread::scope(|scope| {
            let builds: Vec<_> = (0..sessions)
                .map(|_| scope.spawn(|| build_session(&runtime, &bytes, threads, &onnx_path)))
                .collect();
            builds
                .into_iter()
                .map(|b| b.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect::<Result<Vec<_>, _>>()
        })?;
        let (inputs, outputs) = match pool.first() {
            Some(s) => (
                s.inputs().iter().map(outlet_info).collect::<Vec<_>>(),
                s.outputs().iter().map(outlet_info).collect::<Vec<_>>(),
            ),
            None => (Vec::new(), Vec::new()),
        };
        let mismatch = |reason: String| ModelError::SignatureMismatch {
            path: onnx_path.clone(),
            reason,
        };
        check_signature("input", &manifest.inputs, &inputs).map_err(mismatch)?;
        check_signature("output", &manifest.outputs, &outputs).map_err(mismatch)?;
        let model = Model {
            manifest,
            manifest_path,
            onnx_path,
            sha256,
            inputs,
            outputs,
            pool: Pool::new(pool),
            options: ModelOptions {
                sessions,
                intra_threads: threads,
                ..options.clone()
            },
            runtime,
        };
        tracing::info!(
            name = %model.manifest.name,
            version = %model.manifest.version,
            sha256 = %model.sha256,
            sessions,
            intra_threads = threads,
            "model loaded"
        );
        if options.warm_up {
            model.warm_up()?;
        }
        Ok(model)
    }

    /// Runs every session once on zero inputs (batch 1); returns the time taken.
    pub fn warm_up(&self) -> Result<Duration, ModelError> {
        let t = Instant::now();
        let input = ModelInput {
            batch: 1,
            context: vec![0.0; self.context_points() * 6],
            margin: vec![0.0; self.margin_points() * 3],
            fdi: Vec::new(),
        };
        // Hold all sessions at once so each one runs.
        let mut guards = Vec::new();
        for _ in 0..self.pool.len() {
            guards.push(self.pool.acquire());
        }
        for g in guards.iter_mut() {
            run_session(g, &self.manifest, &input)?;
        }
        let took = t.elapsed();
        tracing::info!(ms = took.as_secs_f64() * 1e3, "model warmed up");
        Ok(took)
    }

    /// Runs the model on `input`, waiting for a free session (FIFO-ish; see [`Model::sessions`]).
    ///
    /// # Errors
    /// [`ModelError::InputSize`] when a tensor's length is not `batch × rows × channels`;
    /// [`ModelError::Inference`] when ONNX Runtime fails or returns the wrong shape.
    pub fn infer(&self, input: &ModelInput) -> Result<ModelOutput, ModelError> {
        let b = input.batch;
        let n = self.context_points();
        let m = self.margin_points();
        if b == 0 || input.context.len() != b * n * 6 {
            return Err(ModelError::InputSize {
                name: "context".into(),
                expected: b.max(1) * n * 6,
                actual: input.context.len(),
                shape: format!("[{b}, {n}, 6]"),
            });
        }
        if input.margin.len() != b * m * 3 {
            return Err(ModelError::InputSize {
                name: "margin".into(),
                expected: b * m * 3,
                actual: input.margin.len(),
                shape: format!("[{b}, {m}, 3]"),
            });
        }
        if !(input.fdi.is_empty() || input.fdi.len() == b) {
            return Err(ModelError::InputSize {
                name: "fdi".into(),
                expected: b,
                actual: input.fdi.len(),
                shape: format!("[{b}] (or empty = unknown)"),
            });
        }
        let t0 = Instant::now();
        let mut session = self.pool.acquire();
        let queue = t0.elapsed();
        let t1 = Instant::now();
        let (points, normals) = run_session(&mut session, &self.manifest, input)?;
        drop(session);
        Ok(ModelOutput {
            batch: b,
            points,
            normals,
            queue,
            run: t1.elapsed(),
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }
    /// The manifest's path.
    pub fn manifest_path(&self) -> &Path {
        &self.manifest_path
    }
    /// The ONNX file's path.
    pub fn onnx_path(&self) -> &Path {
        &self.onnx_path
    }
    /// Lower-case hex sha256 of the ONNX file, as read and verified.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }
    /// Graph inputs as ONNX Runtime reports them.
    pub fn inputs(&self) -> &[TensorInfo] {
        &self.inputs
    }
    /// Graph outputs as ONNX Runtime reports them.
    pub fn outputs(&self) -> &[TensorInfo] {
        &self.outputs
    }
    /// Context rows N per case (master + die + antagonist).
    pub fn context_points(&self) -> usize {
        self.manifest.context.total_points()
    }
    /// Margin points M per case.
    pub fn margin_points(&self) -> usize {
        self.manifest.frame.margin_points
    }
    /// Predicted points K per case.
    pub fn output_points(&self) -> usize {
        self.manifest.output_points()
    }
    /// Number of sessions (concurrent inferences).
    pub fn sessions(&self) -> usize {
        self.pool.len()
    }
    /// Intra-op threads per session.
    pub fn intra_threads(&self) -> usize {
        self.options.intra_threads
    }
    /// The ONNX Runtime library in use.
    pub fn runtime_library(&self) -> &Path {
        &self.runtime.library
    }
}

fn build_session(
    rt: &Runtime,
    bytes: &[u8],
    threads: usize,
    path: &Path,
) -> Result<Session, ModelError> {
    let err = |e: String| ModelError::Session {
        path: path.to_path_buf(),
        reason: e,
    };
    Session::builder(&rt.env)
        .map_err(|e| err(e.to_string()))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(|e| err(e.to_string()))?
        .with_intra_threads(threads)
        .map_err(|e| err(e.to_string()))?
        .with_inter_threads(1)
        .map_err(|e| err(e.to_string()))?
        .commit_from_memory(bytes)
        .map_err(|e| err(e.to_string()))
}

fn run_session(
    session: &mut Session,
    manifest: &Manifest,
    input: &ModelInput,
) -> Result<(Vec<f32>, Vec<f32>), ModelError> {
    let b = input.batch;
    let n = manifest.context.total_points();
    let m = manifest.frame.margin_points;
    let k = manifest.output_points();
    let inf = |e: ort::Error| ModelError::Inference(e.to_string());
    let ctx = TensorRef::from_array_view(([b, n, 6], input.context.as_slice())).map_err(inf)?;
    let mar = TensorRef::from_array_view(([b, m, 3], input.margin.as_slice())).map_err(inf)?;
    let outputs = if manifest.takes_fdi() {
        let fdi = if input.fdi.is_empty() {
            vec![0i64; b]
        } else {
            input.fdi.clone()
        };
        let fdi = ort::value::Tensor::from_array(([b], fdi)).map_err(inf)?;
        session
            .run(ort::inputs!["context" => ctx, "margin" => mar, "fdi" => fdi])
            .map_err(inf)?
    } else {
        session
            .run(ort::inputs!["context" => ctx, "margin" => mar])
            .map_err(inf)?
    };
    let take = |name: &str| -> Result<Vec<f32>, ModelError> {
        let v = outputs
            .get(name)
            .ok_or_else(|| ModelError::Inference(format!("the graph returned no `{name}`")))?;
        let (shape, data) = v.try_extract_tensor::<f32>().map_err(inf)?;
        let want = [b as i64, k as i64, 3];
        if shape[..] != want[..] {
            return Err(ModelError::Inference(format!(
                "`{name}` has shape {shape:?}, expected {want:?}"
            )));
        }
        if let Some(i) = data.iter().position(|x| !x.is_finite()) {
            return Err(ModelError::Inference(format!(
                "`{name}` holds a non-finite value at flat index {i}"
            )));
        }
        Ok(data.to_vec())
    };
    let points = take("points")?;
    let normals = take("normals")?;
    Ok((points, normals))
}
