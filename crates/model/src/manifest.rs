//! The model manifest (`manifest.json`, models-spec `crown-completion-v1` §5).
//!
//! Only the fields the Rust side uses are typed; `training`, `metrics` and `baseline_metrics`
//! are kept as JSON values and passed through (e.g. to `GetModelInfo`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::ModelError;

/// The `schema` value this crate reads.
pub const MANIFEST_SCHEMA: &str = "crownsmith-model-manifest/1";
/// The `contract` value this crate serves.
pub const CONTRACT: &str = "crown-completion-v1";

/// A parsed manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`MANIFEST_SCHEMA`].
    pub schema: String,
    /// Always [`CONTRACT`].
    pub contract: String,
    /// Model name, e.g. `crown-completion-small`.
    pub name: String,
    /// Model version, e.g. `0.1.0`.
    pub version: String,
    /// Export time, RFC 3339.
    pub created: String,
    /// The ONNX file.
    pub onnx: OnnxRef,
    /// Graph inputs, in any order.
    pub inputs: Vec<TensorDecl>,
    /// Graph outputs, in any order.
    pub outputs: Vec<TensorDecl>,
    /// Model-frame parameters (§1).
    pub frame: FrameParams,
    /// Context-building parameters (§2).
    pub context: ContextParams,
    /// Surface reconstruction parameters (§4).
    pub dpsr: DpsrParams,
    /// Training provenance (data, steps, seed, config), passed through.
    #[serde(default)]
    pub training: serde_json::Value,
    /// Held-out metrics at export time, passed through.
    #[serde(default)]
    pub metrics: serde_json::Value,
    /// Baseline metrics at export time, passed through.
    #[serde(default)]
    pub baseline_metrics: serde_json::Value,
}

/// `onnx` section.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OnnxRef {
    /// File name relative to the manifest's directory.
    pub file: String,
    /// Lower-case hex sha256 of the file.
    pub sha256: String,
    /// ONNX opset of the graph.
    pub opset: i64,
}

/// One dimension of a declared tensor shape.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(u64),
    /// A named dynamic dimension; the contract uses `"batch"`.
    Dynamic(String),
}

impl std::fmt::Display for Dim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Dynamic(s) => write!(f, "{s}"),
        }
    }
}

/// A tensor as the manifest declares it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorDecl {
    /// Name in the graph.
    pub name: String,
    /// Element type, `float32` for every tensor of this contract.
    pub dtype: String,
    /// Dimensions; a dynamic one is a string.
    pub shape: Vec<Dim>,
}

impl TensorDecl {
    /// The shape as text, e.g. `[batch, 2048, 6]`.
    pub fn shape_text(&self) -> String {
        let dims: Vec<String> = self.shape.iter().map(|d| d.to_string()).collect();
        format!("[{}]", dims.join(", "))
    }
}

/// `frame` section (models-spec §1).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameParams {
    /// M, the number of resampled margin points (128).
    pub margin_points: usize,
    /// k antagonist vertices nearest to the margin centroid that orient z (64).
    pub antagonist_nearest_k: usize,
    /// Below this lingual projection (mm) the x axis comes from the master crop's PCA (1.0).
    pub min_lingual_projection_mm: f64,
    /// Model units per mm (0.1).
    pub scale_per_mm: f64,
    /// How the lingual axis is found (§1.4); absent in manifests before it existed, which
    /// means [`LingualReference::MasterAll`].
    #[serde(default)]
    pub lingual_reference: LingualReference,
}

/// How the lingual axis is found (models-spec §1.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LingualReference {
    /// Toward the centroid of all master-arch vertices (models up to 1.x; how far the arch is
    /// cropped turns the frame).
    #[default]
    MasterAll,
    /// Perpendicular to the master crop's major principal axis (the arch tangent), on the side
    /// of the whole-master centroid.
    CropTangent,
}

/// `context` section (models-spec §2).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ContextParams {
    /// Crop radius around the margin centroid, mm (14).
    pub crop_radius_mm: f64,
    /// FPS count of the master block (1280).
    pub master_points: usize,
    /// FPS count of the die block (256).
    pub die_points: usize,
    /// FPS count of the antagonist block (512).
    pub antagonist_points: usize,
}

impl ContextParams {
    /// Total context rows: master + die + antagonist.
    pub fn total_points(&self) -> usize {
        self.master_points + self.die_points + self.antagonist_points
    }
}

/// `dpsr` section (models-spec §4).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DpsrParams {
    /// Side of the reconstruction cube, mm (22).
    pub cube_side_mm: f64,
    /// Cube centre in model units (`[0, 0, 0.3]`).
    pub cube_center_model: [f64; 3],
    /// Grid resolution per axis (128).
    pub resolution: usize,
    /// Gaussian σ in SAP units (2.0).
    pub sigma: f64,
}

impl Manifest {
    /// Reads and checks a manifest file (JSON, [`MANIFEST_SCHEMA`]). This checks the document on
    /// its own; [`crate::Model::load`] also checks it against the ONNX file.
    pub fn from_file(path: &Path) -> Result<Manifest, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text, path)
    }

    /// Parses and checks manifest text; `path` is only used in messages.
    pub fn from_json(text: &str, path: &Path) -> Result<Manifest, ModelError> {
        let m: Manifest = serde_json::from_str(text).map_err(|e| ModelError::ManifestParse {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        m.check(path)?;
        Ok(m)
    }

    /// The ONNX file's path, resolved against the manifest's directory.
    pub fn onnx_path(&self, manifest_path: &Path) -> PathBuf {
        manifest_path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(&self.onnx.file)
    }

    /// The declared input named `name`.
    pub fn input(&self, name: &str) -> Option<&TensorDecl> {
        self.inputs.iter().find(|t| t.name == name)
    }

    /// The declared output named `name`.
    pub fn output(&self, name: &str) -> Option<&TensorDecl> {
        self.outputs.iter().find(|t| t.name == name)
    }

    /// Number of predicted points per case (dimension 1 of `points`).
    pub fn output_points(&self) -> usize {
        match self.output("points").map(|t| t.shape.get(1)) {
            Some(Some(Dim::Fixed(n))) => *n as usize,
            _ => 0,
        }
    }

    fn check(&self, path: &Path) -> Result<(), ModelError> {
        let bad = |reason: String| ModelError::ManifestInvalid {
            path: path.to_path_buf(),
            reason,
        };
        if self.schema != MANIFEST_SCHEMA {
            return Err(bad(format!(
                "`schema` is {:?}, this runtime reads {MANIFEST_SCHEMA:?}",
                self.schema
            )));
        }
        if self.contract != CONTRACT {
            return Err(bad(format!(
                "`contract` is {:?}, this runtime serves {CONTRACT:?}",
                self.contract
            )));
        }
        let sha = &self.onnx.sha256;
        if sha.len() != 64 || !sha.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad(format!(
                "`onnx.sha256` must be 64 hex digits, got {sha:?}"
            )));
        }
        if self.onnx.file.is_empty() {
            return Err(bad("`onnx.file` is empty".into()));
        }
        let f = &self.frame;
        if f.margin_points < 16 {
            return Err(bad(format!(
                "`frame.margin_points` is {}, must be ≥ 16",
                f.margin_points
            )));
        }
        if f.antagonist_nearest_k == 0 {
            return Err(bad("`frame.antagonist_nearest_k` must be ≥ 1".into()));
        }
        if !(f.scale_per_mm.is_finite() && f.scale_per_mm > 0.0) {
            return Err(bad(format!(
                "`frame.scale_per_mm` must be > 0, got {}",
                f.scale_per_mm
            )));
        }
        if !(f.min_lingual_projection_mm.is_finite() && f.min_lingual_projection_mm >= 0.0) {
            return Err(bad("`frame.min_lingual_projection_mm` must be ≥ 0".into()));
        }
        let c = &self.context;
        if !(c.crop_radius_mm.is_finite() && c.crop_radius_mm > 0.0) {
            return Err(bad("`context.crop_radius_mm` must be > 0".into()));
        }
        if c.master_points == 0 || c.die_points == 0 || c.antagonist_points == 0 {
            return Err(bad(
                "`context.master_points`, `die_points`, `antagonist_points` must be ≥ 1".into(),
            ));
        }
        let d = &self.dpsr;
        if !(d.cube_side_mm.is_finite() && d.cube_side_mm > 0.0) {
            return Err(bad("`dpsr.cube_side_mm` must be > 0".into()));
        }
        if !(8..=512).contains(&d.resolution) {
            return Err(bad(format!(
                "`dpsr.resolution` is {}, must be in 8..=512",
                d.resolution
            )));
        }
        if !(d.sigma.is_finite() && d.sigma >= 0.0) {
            return Err(bad("`dpsr.sigma` must be ≥ 0".into()));
        }
        // The contract's tensors (§2–3).
        let n = c.total_points() as u64;
        let m = f.margin_points as u64;
        let batch = Dim::Dynamic("batch".into());
        let want =
            |name: &str, list: &[TensorDecl], dims: &[Option<u64>]| -> Result<(), ModelError> {
                let t = list.iter().find(|t| t.name == name).ok_or_else(|| {
                    bad(format!(
                        "no tensor named `{name}` (the contract requires it)"
                    ))
                })?;
                if t.dtype != "float32" {
                    return Err(bad(format!(
                        "tensor `{name}` has dtype {:?}, the contract requires \"float32\"",
                        t.dtype
                    )));
                }
                let ok = t.shape.len() == dims.len() + 1
                    && t.shape[0] == batch
                    && t.shape[1..].iter().zip(dims).all(|(s, w)| match (s, w) {
                        (Dim::Fixed(a), Some(b)) => a == b,
                        (Dim::Fixed(a), None) => *a > 0,
                        _ => false,
                    });
                if !ok {
                    let wanted: Vec<String> = dims
                        .iter()
                        .map(|d| d.map_or("N".to_string(), |v| v.to_string()))
                        .collect();
                    return Err(bad(format!(
                        "tensor `{name}` has shape {}, the contract requires [batch, {}]",
                        t.shape_text(),
                        wanted.join(", ")
                    )));
                }
                Ok(())
            };
        want("context", &self.inputs, &[Some(n), Some(6)])?;
        want("margin", &self.inputs, &[Some(m), Some(3)])?;
        want("points", &self.outputs, &[None, Some(3)])?;
        let k = self.output_points() as u64;
        want("normals", &self.outputs, &[Some(k), Some(3)])?;
        if self.inputs.len() != 2 {
            return Err(bad(format!(
                "{} inputs declared; the contract has exactly `context` and `margin`",
                self.inputs.len()
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> String {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/manifest.json");
        std::fs::read_to_string(p).expect("fixture manifest")
    }

    #[test]
    fn fixture_manifest_parses() {
        let m = Manifest::from_json(&fixture(), Path::new("m.json")).expect("valid");
        assert_eq!(m.context.total_points(), 2048);
        assert_eq!(m.output_points(), 2048);
        assert_eq!(
            m.input("margin").map(|t| t.shape_text()).as_deref(),
            Some("[batch, 128, 3]")
        );
    }

    #[test]
    fn wrong_margin_count_is_refused_naming_the_tensor() {
        let text = fixture().replace("\"margin_points\": 128", "\"margin_points\": 100");
        let err = Manifest::from_json(&text, Path::new("m.json"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`margin`") && err.contains("[batch, 100, 3]"),
            "{err}"
        );
    }

    #[test]
    fn wrong_schema_is_refused() {
        let text = fixture().replace("crownsmith-model-manifest/1", "other/2");
        let err = Manifest::from_json(&text, Path::new("m.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("schema"), "{err}");
    }

    #[test]
    fn missing_field_names_it() {
        let text = fixture().replace("\"dpsr\"", "\"dpsr_x\"");
        let err = Manifest::from_json(&text, Path::new("m.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("dpsr"), "{err}");
    }
}
