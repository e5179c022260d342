//! Loads the tiny fixture model with the real ONNX Runtime and checks validation and inference.

use std::path::{Path, PathBuf};

use crownsmith_model::{Model, ModelError, ModelInput, ModelOptions, sha256_hex};

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

fn opts() -> ModelOptions {
    ModelOptions {
        sessions: 2,
        ..ModelOptions::default()
    }
}

#[test]
fn fixture_loads_reports_signature_and_runs() {
    let model = Model::load(&data(), &opts()).expect("fixture model loads");
    assert_eq!(model.sessions(), 2);
    assert_eq!(model.sha256(), model.manifest().onnx.sha256);
    let names: Vec<&str> = model.inputs().iter().map(|t| t.name.as_str()).collect();
    assert!(names.contains(&"context") && names.contains(&"margin"));
    let ctx = model
        .inputs()
        .iter()
        .find(|t| t.name == "context")
        .expect("context");
    assert_eq!(ctx.shape, vec![-1, 2048, 6]);
    assert_eq!(ctx.dtype, "float32");

    // Batch of 2: the fixture projects each context point onto a 0.4-unit sphere at (0,0,0.3).
    let n = model.context_points();
    let m = model.margin_points();
    let mut context = vec![0.0f32; 2 * n * 6];
    for (i, row) in context.chunks_mut(6).enumerate() {
        let t = i as f32 * 0.01;
        row[0] = t.sin();
        row[1] = t.cos();
        row[2] = 0.5 + (i % 7) as f32 * 0.1;
    }
    let out = model
        .infer(&ModelInput {
            batch: 2,
            context,
            margin: vec![0.1; 2 * m * 3],
            fdi: vec![36, 0],
        })
        .expect("inference");
    assert_eq!(out.points.len(), 2 * model.output_points() * 3);
    for (p, nrm) in out.points.chunks(3).zip(out.normals.chunks(3)) {
        let r = ((p[0]).powi(2) + p[1].powi(2) + (p[2] - 0.3).powi(2)).sqrt();
        assert!((r - 0.4).abs() < 1e-4, "radius {r}");
        let len = (nrm[0].powi(2) + nrm[1].powi(2) + nrm[2].powi(2)).sqrt();
        assert!((len - 1.0).abs() < 1e-4, "normal length {len}");
    }
}

#[test]
fn wrong_input_length_is_an_error_not_a_panic() {
    let model = Model::load(
        &data(),
        &ModelOptions {
            warm_up: false,
            ..opts()
        },
    )
    .expect("loads");
    let err = model
        .infer(&ModelInput {
            batch: 1,
            context: vec![0.0; 10],
            margin: vec![0.0; 384],
            fdi: Vec::new(),
        })
        .unwrap_err();
    assert!(
        matches!(err, ModelError::InputSize { ref name, .. } if name == "context"),
        "{err}"
    );
}

#[test]
fn hash_mismatch_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::copy(data().join("sphere.onnx"), dir.path().join("sphere.onnx")).expect("copy");
    let text = std::fs::read_to_string(data().join("manifest.json")).expect("manifest");
    let real = sha256_hex(&std::fs::read(data().join("sphere.onnx")).expect("onnx"));
    let text = text.replace(&real, &"0".repeat(64));
    std::fs::write(dir.path().join("manifest.json"), text).expect("write");
    let err = Model::load(dir.path(), &opts()).unwrap_err();
    assert!(matches!(err, ModelError::HashMismatch { .. }), "{err}");
    assert!(err.to_string().contains(&real), "{err}");
}

#[test]
fn graph_that_differs_from_manifest_is_refused_naming_the_tensor() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bytes = std::fs::read(data().join("sphere_m64.onnx")).expect("onnx");
    std::fs::write(dir.path().join("sphere.onnx"), &bytes).expect("write onnx");
    let text = std::fs::read_to_string(data().join("manifest.json")).expect("manifest");
    let real = sha256_hex(&std::fs::read(data().join("sphere.onnx")).expect("onnx"));
    let text = text.replace(&real, &sha256_hex(&bytes));
    std::fs::write(dir.path().join("manifest.json"), text).expect("write");
    let err = Model::load(dir.path(), &opts()).unwrap_err();
    assert!(matches!(err, ModelError::SignatureMismatch { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("`margin`") && msg.contains("64"), "{msg}");
}

#[test]
fn missing_model_directory_names_the_file() {
    let err = Model::load(Path::new("/nonexistent/model"), &opts()).unwrap_err();
    assert!(
        err.to_string().contains("/nonexistent/model/manifest.json"),
        "{err}"
    );
}

/// Contract v2: the `fdi` input reaches the graph (the v2 fixture's sphere radius is
/// 0.4 + 0.001·fdi), per batch item; an empty list means "unknown" (0) for every case.
#[test]
fn v2_model_gets_the_fdi_per_case() {
    let model = Model::load(&data().join("v2"), &opts()).expect("v2 fixture loads");
    assert!(model.manifest().takes_fdi());
    let fdi = model
        .inputs()
        .iter()
        .find(|t| t.name == "fdi")
        .expect("fdi");
    assert_eq!(
        (fdi.dtype.as_str(), fdi.shape.as_slice()),
        ("int64", &[-1][..])
    );
    let n = model.context_points();
    let m = model.margin_points();
    let k = model.output_points();
    let context: Vec<f32> = (0..2 * n * 6).map(|i| ((i % 13) as f32) * 0.1).collect();
    let radii = |fdi: Vec<i64>| -> Vec<f32> {
        let out = model
            .infer(&ModelInput {
                batch: 2,
                context: context.clone(),
                margin: vec![0.0; 2 * m * 3],
                fdi,
            })
            .expect("inference");
        out.points
            .chunks(k * 3)
            .map(|case| {
                let p = &case[..3];
                (p[0].powi(2) + p[1].powi(2) + (p[2] - 0.3).powi(2)).sqrt()
            })
            .collect()
    };
    let r = radii(vec![36, 11]);
    assert!(
        (r[0] - 0.436).abs() < 1e-4 && (r[1] - 0.411).abs() < 1e-4,
        "{r:?}"
    );
    let r = radii(Vec::new());
    assert!(r.iter().all(|x| (x - 0.4).abs() < 1e-4), "{r:?}");
    let err = model
        .infer(&ModelInput {
            batch: 2,
            context: context.clone(),
            margin: vec![0.0; 2 * m * 3],
            fdi: vec![36],
        })
        .unwrap_err();
    assert!(
        matches!(err, ModelError::InputSize { ref name, .. } if name == "fdi"),
        "{err}"
    );
}

/// A v1 model ignores the FDI (models/default 1.x keeps working unchanged).
#[test]
fn v1_model_ignores_the_fdi() {
    let model = Model::load(&data(), &opts()).expect("v1 fixture loads");
    assert!(!model.manifest().takes_fdi());
    let n = model.context_points();
    let m = model.margin_points();
    let out = model
        .infer(&ModelInput {
            batch: 1,
            context: vec![0.2; n * 6],
            margin: vec![0.0; m * 3],
            fdi: vec![36],
        })
        .expect("v1 inference with an FDI");
    assert_eq!(out.points.len(), model.output_points() * 3);
}
