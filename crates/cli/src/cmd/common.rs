//! Flags and helpers shared by the model-using subcommands (generate, batch, eval, model, doctor).

/// `writeln!` into a `String` buffer (printed at the end with [`emit`], so a closed pipe such as
/// `| head` ends the command quietly instead of panicking in `println!`).
macro_rules! outln {
    ($o:expr) => {{
        $o.push('\n');
    }};
    ($o:expr, $($t:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($o, $($t)*);
    }};
}
pub(crate) use outln;

/// Writes `text` to stdout; a closed pipe is not an error.
pub fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{
    AdaptOptions, ConflictPolicy, Crown, FinishOptions, Material, OutputKind, Pipeline, QaOptions,
};
use serde::Serialize;

/// Where the model and ONNX Runtime are.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// Model directory holding manifest.json and the ONNX file.
    #[arg(
        long,
        value_name = "DIR",
        default_value = "models/default",
        env = "CROWNSMITH_MODEL"
    )]
    pub model: PathBuf,
    /// ONNX Runtime library [default: $ORT_DYLIB_PATH, then
    /// third_party/ort/onnxruntime/capi/libonnxruntime.so.1.31.1 under the current directory or an
    /// ancestor of the executable].
    #[arg(long, value_name = "FILE", env = "CROWNSMITH_ORT_LIB")]
    pub ort_lib: Option<PathBuf>,
    /// ONNX Runtime intra-op threads per session.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
}

impl ModelArgs {
    /// Loads and warms the model with `sessions` sessions.
    pub fn load(&self, sessions: usize) -> anyhow::Result<Arc<Model>> {
        let m = Model::load(
            &self.model,
            &ModelOptions {
                ort_library: self.ort_lib.clone(),
                sessions,
                intra_threads: self.intra_threads,
                warm_up: true,
            },
        )
        .with_context(|| format!("loading the model from {}", self.model.display()))?;
        Ok(Arc::new(m))
    }

    /// A pipeline around a freshly loaded model.
    pub fn pipeline(&self, sessions: usize) -> anyhow::Result<Pipeline> {
        Ok(Pipeline::new(self.load(sessions)?))
    }
}

/// DPSR flags.
#[derive(Debug, Clone, clap::Args)]
pub struct SurfaceArgs {
    /// DPSR grid resolution (even, 32–256) [default: the manifest's, 128].
    #[arg(long)]
    pub res: Option<usize>,
    /// DPSR σ in SAP units [default: the manifest's, 2.0].
    #[arg(long)]
    pub sigma: Option<f64>,
    /// Marching cubes on every N-th DPSR grid node, vertices snapped onto the full grid's
    /// surface (1–4) [default: 2 from --res 96 up, else 1]; 1 = densest mesh, slowest finishing.
    #[arg(long, value_name = "N")]
    pub mesh_step: Option<usize>,
}

/// Finish (intaglio) and QA flags, mm.
#[derive(Debug, Clone, clap::Args)]
pub struct FinishArgs {
    /// Intaglio offset from the die above the margin distance, mm.
    #[arg(long, default_value_t = 0.08, value_name = "MM")]
    pub cement_gap: f64,
    /// Height above the margin where the cement gap starts, mm.
    #[arg(long, default_value_t = 0.5, value_name = "MM")]
    pub margin_distance: f64,
    /// Intaglio offset from the die below the margin distance, mm.
    #[arg(long, default_value_t = 0.02, value_name = "MM")]
    pub margin_gap: f64,
    /// Extra spacing added to the cement gap, mm.
    #[arg(long, default_value_t = 0.0, value_name = "MM")]
    pub spacing: f64,
    /// Insertion direction in the case frame, "X,Y,Z" [default: the margin plane's normal, or where the die is undercut along it the direction within 30° with the least undercut]
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_axis)]
    pub insertion_axis: Option<[f64; 3]>,
    /// Write only the outer anatomy (open at the margin) instead of the closed solid.
    #[arg(long)]
    pub outer_shell: bool,
    /// Do not relieve the intaglio between its vertices where the die comes closer than the
    /// cement gap (the intaglio is then exact at its vertices only; see the README's "Relief").
    #[arg(long)]
    pub no_relief: bool,
    /// Crown material; sets the minimum wall (zirconia 0.5 mm, lithium-disilicate 1.0, pmma 1.0).
    #[arg(long, default_value = "zirconia", value_name = "MATERIAL", value_parser = Material::parse)]
    pub material: Material,
    /// Minimum wall thickness, mm, overriding the material's: finishing thickens to it,
    /// adaptation keeps it (see --conflict-policy), QA reports walls below it.
    #[arg(long, value_name = "MM")]
    pub min_thickness: Option<f64>,
    /// Do not adapt the crown to the antagonist and the neighbours.
    #[arg(long)]
    pub no_adapt: bool,
    /// Do not scale the height of a crown that sinks deeper into the antagonist than
    /// --adapt-max-move to fit the bite (it is then left as designed and reported).
    #[arg(long)]
    pub no_height_fit: bool,
    /// Occlusal contact target band, signed clearance crown → antagonist, mm (negative = inside).
    #[arg(long, default_value = "0,0.02", value_name = "LO,HI", value_parser = parse_band)]
    pub occlusal_target: [f64; 2],
    /// Proximal contact target band, signed distance crown → neighbour, mm.
    #[arg(long, default_value = "-0.02,0", value_name = "LO,HI", value_parser = parse_band, allow_hyphen_values = true)]
    pub proximal_target: [f64; 2],
    /// When a contact target and the minimum wall conflict: keep-thickness (report the contact)
    /// or keep-contact (report the thin area).
    #[arg(long, default_value = "keep-thickness", value_name = "POLICY", value_parser = parse_policy)]
    pub conflict_policy: ConflictPolicy,
    /// Largest move of the anatomy by adaptation, mm; deeper overlaps are reported instead.
    #[arg(long, default_value_t = 2.5, value_name = "MM")]
    pub adapt_max_move: f64,
    /// An open occlusal contact at most this far beyond the target band is raised into contact
    /// (the crown's height scaled up), mm (0–2; 0 = never raise); wider gaps are reported.
    #[arg(long, default_value_t = AdaptOptions::default().occlusal_reach_mm, value_name = "MM")]
    pub occlusal_reach: f64,
    /// The occlusal reach for incisors and canines (FDI position 1–3), mm (0–2; default 0: an
    /// open anterior bite is reported, not raised — anterior contacts lie on the lingual slope,
    /// set by overjet and overbite); the smaller of the two reaches applies.
    #[arg(long, default_value_t = AdaptOptions::default().anterior_occlusal_reach_mm, value_name = "MM")]
    pub anterior_occlusal_reach: f64,
}

fn parse_band(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e} (expected two numbers \"LO,HI\" in mm)"))?;
    match v.as_slice() {
        [lo, hi] if lo < hi => Ok([*lo, *hi]),
        [_, _] => Err(format!("{s:?}: LO must be below HI")),
        _ => Err(format!("{s:?}: expected two numbers \"LO,HI\" in mm")),
    }
}

fn parse_policy(s: &str) -> Result<ConflictPolicy, String> {
    match s {
        "keep-thickness" => Ok(ConflictPolicy::KeepThickness),
        "keep-contact" => Ok(ConflictPolicy::KeepContact),
        _ => Err(format!("{s:?}: expected keep-thickness or keep-contact")),
    }
}

fn parse_axis(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e} (expected three numbers \"X,Y,Z\")"))?;
    match v.as_slice() {
        [x, y, z] => Ok([*x, *y, *z]),
        _ => Err(format!("{s:?}: expected three numbers \"X,Y,Z\"")),
    }
}

impl FinishArgs {
    /// The pipeline options these flags set (finish, QA, adaptation).
    pub fn options(&self) -> (FinishOptions, QaOptions, AdaptOptions) {
        let min_thickness = self
            .min_thickness
            .unwrap_or_else(|| self.material.min_thickness_mm());
        (
            FinishOptions {
                cement_gap_mm: self.cement_gap,
                margin_distance_mm: self.margin_distance,
                margin_gap_mm: self.margin_gap,
                spacing_mm: self.spacing,
                insertion_axis: self.insertion_axis,
                output: if self.outer_shell {
                    OutputKind::OuterShell
                } else {
                    OutputKind::Solid
                },
                min_thickness_mm: min_thickness,
                relieve_intaglio: !self.no_relief,
                ..FinishOptions::default()
            },
            QaOptions {
                min_thickness_mm: min_thickness,
                ..QaOptions::default()
            },
            AdaptOptions {
                enabled: !self.no_adapt,
                occlusal_min_mm: self.occlusal_target[0],
                occlusal_max_mm: self.occlusal_target[1],
                proximal_min_mm: self.proximal_target[0],
                proximal_max_mm: self.proximal_target[1],
                policy: self.conflict_policy,
                max_move_mm: self.adapt_max_move,
                occlusal_reach_mm: self.occlusal_reach,
                anterior_occlusal_reach_mm: self.anterior_occlusal_reach,
                fit_height: !self.no_height_fit,
                ..AdaptOptions::default()
            },
        )
    }
}

/// The per-case JSON report written by `generate` and `batch`.
#[derive(Debug, Serialize)]
pub struct CaseReport {
    /// Case id (folder name for batch).
    pub case: String,
    /// "ok" or "failed".
    pub status: String,
    /// The error, when failed.
    pub error: Option<String>,
    /// Model name, version, sha256.
    pub model: ModelId,
    /// QA.
    pub qa: Option<crownsmith_pipeline::Qa>,
    /// What adaptation changed (`None` when turned off or failed).
    pub adaptation: Option<crownsmith_pipeline::AdaptReport>,
    /// Stage times, ms.
    pub timings_ms: Option<serde_json::Value>,
    /// Warnings.
    pub warnings: Vec<String>,
    /// Where the margin line came from (`None` when the case could not be read).
    pub margin: Option<MarginReport>,
    /// The crown file, relative to the report.
    pub crown: Option<String>,
}

/// The report's `margin` entry: given, or detected on the die with its confidence (issue 22).
#[derive(Debug, Serialize)]
pub struct MarginReport {
    /// "margin given" or "margin detected (confidence 0.94)".
    pub summary: String,
    /// `source` ("given" or "detected") and, when detected, `confidence` (0–1), `axis` (unit,
    /// case frame, occlusal) and `reason` (why the confidence is low, else null).
    #[serde(flatten)]
    pub source: crownsmith_pipeline::MarginSource,
    /// Confidence below [`crownsmith_pipeline::LOW_MARGIN_CONFIDENCE`] (0.7): also a warning.
    pub low_confidence: bool,
}

impl MarginReport {
    /// Of a crown's or a case's margin source.
    pub fn of(source: &crownsmith_pipeline::MarginSource) -> MarginReport {
        MarginReport {
            summary: source.summary(),
            low_confidence: source.warning().is_some(),
            source: source.clone(),
        }
    }
}

/// A model's identity.
#[derive(Debug, Clone, Serialize)]
pub struct ModelId {
    /// Name.
    pub name: String,
    /// Version.
    pub version: String,
    /// sha256 of the ONNX file.
    pub sha256: String,
}

impl ModelId {
    /// Of a loaded model.
    pub fn of(m: &Model) -> ModelId {
        ModelId {
            name: m.manifest().name.clone(),
            version: m.manifest().version.clone(),
            sha256: m.sha256().to_string(),
        }
    }
}

/// Stage times in ms as JSON.
pub fn timings_json(c: &Crown) -> serde_json::Value {
    let t = c.timings;
    let ms = |d: std::time::Duration| (d.as_secs_f64() * 1e5).round() / 100.0;
    serde_json::json!({
        "validate": ms(t.validate), "context": ms(t.context), "queue": ms(t.queue),
        "infer": ms(t.infer), "dpsr": ms(t.dpsr), "mesh": ms(t.mesh),
        "finish": ms(t.finish), "adapt": ms(t.adapt), "qa": ms(t.qa), "total": ms(t.total()),
    })
}

/// Writes `value` as pretty JSON to `path` atomically (temp file + rename).
pub fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(value)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Case folders under `dir` (those holding case.json), sorted by name.
pub fn case_dirs(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if dir.join("case.json").is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.join("case.json").is_file())
        .collect();
    v.sort();
    if v.is_empty() {
        anyhow::bail!(
            "{} holds no case folder (a folder with case.json); see shared/design/CASE_FORMAT.md",
            dir.display()
        );
    }
    Ok(v)
}
