//! Errors of model loading and inference.

use std::path::PathBuf;

/// What went wrong while locating ONNX Runtime, reading a manifest, checking it against its ONNX
/// file, or running the model. Every message names the file or tensor and says what to do.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// No ONNX Runtime library was found. Install it with `scripts/setup-ort.sh`, or pass
    /// `--ort-lib PATH` / set `ORT_DYLIB_PATH`.
    #[error(
        "ONNX Runtime library not found (tried: {tried}); run `scripts/setup-ort.sh` or pass --ort-lib PATH / set ORT_DYLIB_PATH to libonnxruntime.so.1.31.1"
    )]
    RuntimeNotFound {
        /// The candidate paths, in the order tried.
        tried: String,
    },
    /// The library exists but could not be loaded (wrong file, wrong version, missing symbols).
    #[error(
        "cannot load ONNX Runtime from {path}: {reason}; point --ort-lib / ORT_DYLIB_PATH at the onnxruntime 1.31 wheel's libonnxruntime.so.1.31.1"
    )]
    RuntimeLoad {
        /// The library path.
        path: PathBuf,
        /// The loader's message.
        reason: String,
    },
    /// A file could not be read.
    #[error(
        "cannot read {path}: {source}; check that the model directory holds manifest.json and the ONNX file it names"
    )]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The manifest is not valid JSON or lacks a required field.
    #[error(
        "manifest {path} is not a valid crownsmith-model-manifest/1 document: {reason}; see models-spec/manifest.schema.json"
    )]
    ManifestParse {
        /// The manifest file.
        path: PathBuf,
        /// The parser's message (field and line).
        reason: String,
    },
    /// The manifest parses but says something this runtime cannot serve.
    #[error("manifest {path}: {reason}")]
    ManifestInvalid {
        /// The manifest file.
        path: PathBuf,
        /// Which field is wrong and why.
        reason: String,
    },
    /// The ONNX file's sha256 differs from the manifest's `onnx.sha256`.
    #[error(
        "ONNX file {path} has sha256 {actual} but its manifest says {expected}; the manifest does not describe this file: re-export the model or fix onnx.sha256"
    )]
    HashMismatch {
        /// The ONNX file.
        path: PathBuf,
        /// `onnx.sha256` from the manifest.
        expected: String,
        /// sha256 of the file as read.
        actual: String,
    },
    /// The ONNX graph's inputs/outputs differ from the manifest's.
    #[error(
        "ONNX file {path} does not match its manifest: {reason}; re-export the model or fix the manifest"
    )]
    SignatureMismatch {
        /// The ONNX file.
        path: PathBuf,
        /// Which tensor differs and how.
        reason: String,
    },
    /// ONNX Runtime refused to create a session from the file.
    #[error("ONNX Runtime cannot load {path}: {reason}")]
    Session {
        /// The ONNX file.
        path: PathBuf,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// The caller's tensors do not have the sizes the model expects.
    #[error(
        "model input `{name}` has {actual} values but the model expects {expected} ({shape}); this is a bug in the caller"
    )]
    InputSize {
        /// Tensor name.
        name: String,
        /// Expected element count.
        expected: usize,
        /// Given element count.
        actual: usize,
        /// Expected shape, as text.
        shape: String,
    },
    /// ONNX Runtime failed while running the model, or returned tensors of the wrong shape.
    #[error("inference failed: {0}")]
    Inference(String),
}
