//! The model manifest (`manifest.json`, models-spec `crown-completion-v1` §5 and
//! `crown-completion-v2`).
//!
//! Every manifest is first validated against `models-spec/manifest.schema.json` itself (embedded
//! at build time, JSON Schema draft 2020-12, `jsonschema` crate), so the schema is the single
//! statement of field types and ranges; the Rust checks after it cover only what a schema cannot
//! say (tensor shapes against the `frame`/`context` counts). Only the fields the Rust side uses
//! are typed; `training`, `metrics` and `baseline_metrics` are kept as JSON values and passed
//! through (e.g. to `GetModelInfo`).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::ModelError;

/// The `schema` value this crate reads.
pub const MANIFEST_SCHEMA: &str = "crownsmith-model-manifest/1";
/// Contract v1: inputs `context`, `margin`.
pub const CONTRACT: &str = "crown-completion-v1";
/// Contract v2: v1 plus the input `fdi` (int64 `[batch]`, the request's FDI, 0 = unknown).
pub const CONTRACT_V2: &str = "crown-completion-v2";
/// The contracts this runtime serves.
pub const CONTRACTS: [&str; 2] = [CONTRACT, CONTRACT_V2];
/// Name of the v2 FDI input.
pub const FDI_INPUT: &str = "fdi";
/// Smallest DPSR grid resolution (nodes per axis) a manifest or a request may ask for. The one
/// range of the project: the manifest schema (`dpsr.resolution`), the pipeline's
/// `options.dpsr_resolution` and the proto's `dpsr_resolution` all state 32–256, even.
pub const DPSR_RESOLUTION_MIN: usize = 32;
/// Largest DPSR grid resolution (see [`DPSR_RESOLUTION_MIN`]).
pub const DPSR_RESOLUTION_MAX: usize = 256;

/// `models-spec/manifest.schema.json`, embedded.
pub const SCHEMA_JSON: &str = include_str!("../../../models-spec/manifest.schema.json");

/// Whether `res` is an allowed DPSR resolution: even and in
/// [`DPSR_RESOLUTION_MIN`]`..=`[`DPSR_RESOLUTION_MAX`].
pub fn dpsr_resolution_ok(res: usize) -> bool {
    (DPSR_RESOLUTION_MIN..=DPSR_RESOLUTION_MAX).contains(&res) && res % 2 == 0
}

fn schema_validator() -> &'static jsonschema::Validator {
    static V: OnceLock<jsonschema::Validator> = OnceLock::new();
    V.get_or_init(|| {
        let schema: serde_json::Value =
            serde_json::from_str(SCHEMA_JSON).expect("the embedded manifest schema is JSON");
        jsonschema::draft202012::new(&schema).expect("the embedded manifest schema compiles")
    })
}

/// Problems of `doc` against `models-spec/manifest.schema.json`, each as `at /json/pointer: what`
/// (empty = valid). At most 8 are reported.
pub fn schema_errors(doc: &serde_json::Value) -> Vec<String> {
    schema_validator()
        .iter_errors(doc)
        .take(8)
        .map(|e| {
            let at = e.instance_path().to_string();
            let at = if at.is_empty() { "/".to_string() } else { at };
            format!("at {at}: {e}")
        })
        .collect()
}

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
    ///
    /// Order: JSON syntax ([`ModelError::ManifestParse`]), the schema
    /// ([`ModelError::ManifestInvalid`] listing each violation with its JSON pointer), then the
    /// cross-field checks of the contract.
    pub fn from_json(text: &str, path: &Path) -> Result<Manifest, ModelError> {
        let parse = |e: serde_json::Error| ModelError::ManifestParse {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        let doc: serde_json::Value = serde_json::from_str(text).map_err(parse)?;
        let problems = schema_errors(&doc);
        if !problems.is_empty() {
            return Err(ModelError::ManifestInvalid {
                path: path.to_path_buf(),
                reason: format!(
                    "does not follow models-spec/manifest.schema.json: {}",
                    problems.join("; ")
                ),
            });
        }
        let m: Manifest = serde_json::from_value(doc).map_err(parse)?;
        m.check(path)?;
        Ok(m)
    }

    /// Whether the graph takes the request's FDI (`fdi` input, contract v2).
    pub fn takes_fdi(&self) -> bool {
        self.input(FDI_INPUT).is_some()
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

    /// The checks the schema cannot express (the schema has run before).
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
        if !CONTRACTS.contains(&self.contract.as_str()) {
            return Err(bad(format!(
                "`contract` is {:?}, this runtime serves {CONTRACTS:?}",
                self.contract
            )));
        }
        // The contract's tensors (§2–3): shapes tied to the frame / context counts.
        let c = &self.context;
        let f = &self.frame;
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
        let v2 = self.contract == CONTRACT_V2;
        let expected_inputs = if v2 { 3 } else { 2 };
        if self.inputs.len() != expected_inputs || v2 != self.takes_fdi() {
            return Err(bad(format!(
                "{} inputs declared ({:?}); contract {} has exactly {}",
                self.inputs.len(),
                self.inputs
                    .iter()
                    .map(|t| t.name.as_str())
                    .collect::<Vec<_>>(),
                self.contract,
                if v2 {
                    "`context`, `margin` and `fdi`"
                } else {
                    "`context` and `margin`"
                }
            )));
        }
        if let Some(t) = self.input(FDI_INPUT)
            && (t.dtype != "int64" || t.shape != [batch])
        {
            return Err(bad(format!(
                "tensor `fdi` is {} {}, contract {CONTRACT_V2} requires int64 [batch]",
                t.dtype,
                t.shape_text()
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

    fn fixture_v2() -> String {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/v2/manifest.json");
        std::fs::read_to_string(p).expect("v2 fixture manifest")
    }

    fn refused(text: &str) -> String {
        Manifest::from_json(text, Path::new("m.json"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn v2_manifest_declares_fdi() {
        let m = Manifest::from_json(&fixture_v2(), Path::new("m.json")).expect("valid v2");
        assert!(m.takes_fdi());
        assert_eq!(m.contract, CONTRACT_V2);
        let v1 = Manifest::from_json(&fixture(), Path::new("m.json")).expect("valid v1");
        assert!(!v1.takes_fdi());
    }

    #[test]
    fn fdi_input_must_match_the_contract() {
        // v1 with an fdi input, v2 without one, and an fdi of the wrong dtype are all refused
        let v1_with_fdi = fixture_v2().replace(CONTRACT_V2, CONTRACT);
        let err = refused(&v1_with_fdi);
        assert!(err.contains("/inputs"), "{err}");
        let mut doc: serde_json::Value = serde_json::from_str(&fixture_v2()).expect("json");
        doc["inputs"].as_array_mut().expect("inputs").pop();
        let err = refused(&doc.to_string());
        assert!(err.contains("/inputs"), "{err}");
        let err = refused(&fixture_v2().replace("\"int64\"", "\"int32\""));
        assert!(err.contains("/inputs/2/dtype"), "{err}");
    }

    #[test]
    fn dpsr_resolution_range_is_the_schema_range() {
        for bad in [DPSR_RESOLUTION_MIN - 2, DPSR_RESOLUTION_MAX + 2, 129, 1000] {
            let text = fixture().replace("\"resolution\": 128", &format!("\"resolution\": {bad}"));
            let err = refused(&text);
            assert!(err.contains("/dpsr/resolution"), "{bad}: {err}");
            assert!(!dpsr_resolution_ok(bad));
        }
        for good in [DPSR_RESOLUTION_MIN, 64, 192, DPSR_RESOLUTION_MAX] {
            let text = fixture().replace("\"resolution\": 128", &format!("\"resolution\": {good}"));
            assert!(
                Manifest::from_json(&text, Path::new("m.json")).is_ok(),
                "{good}"
            );
            assert!(dpsr_resolution_ok(good));
        }
        // the constants are the schema's numbers (one range, stated once in the schema)
        let schema: serde_json::Value = serde_json::from_str(SCHEMA_JSON).expect("schema");
        let r = &schema["properties"]["dpsr"]["properties"]["resolution"];
        assert_eq!(r["minimum"].as_u64(), Some(DPSR_RESOLUTION_MIN as u64));
        assert_eq!(r["maximum"].as_u64(), Some(DPSR_RESOLUTION_MAX as u64));
        assert_eq!(r["multipleOf"].as_u64(), Some(2));
    }

    #[test]
    fn schema_violations_name_the_field() {
        let text = fixture().replace("\"opset\": 17", "\"opset\": \"17\"");
        let err = refused(&text);
        assert!(
            err.contains("/onnx/opset") && err.contains("schema"),
            "{err}"
        );
        let text = fixture().replace("\"scale_per_mm\": 0.1", "\"scale_per_mm\": 0.0");
        assert!(refused(&text).contains("/frame/scale_per_mm"));
        let mut doc: serde_json::Value = serde_json::from_str(&fixture()).expect("json");
        doc["training"]
            .as_object_mut()
            .expect("training")
            .remove("data_source");
        let err = refused(&doc.to_string());
        assert!(
            err.contains("/training") && err.contains("data_source"),
            "{err}"
        );
    }

    #[test]
    fn committed_default_manifest_follows_the_schema() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default/manifest.json");
        if let Ok(text) = std::fs::read_to_string(&p) {
            let doc: serde_json::Value = serde_json::from_str(&text).expect("json");
            assert_eq!(schema_errors(&doc), Vec::<String>::new());
        }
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
