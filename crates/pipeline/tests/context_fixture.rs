//! The Rust context builder reproduces the Python one (`tests/data/context_fixture/`, written by
//! `python -m crownsmith_train.data.fixture`): same indices, coordinates to 1e−6, frame to 1e−9.
#![allow(clippy::needless_range_loop)] // index loops compare two row-major tables element by element

use std::path::{Path, PathBuf};

use crownsmith_mesh::ReadLimits;
use crownsmith_model::Manifest;
use crownsmith_pipeline::{context, load_case};

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/context_fixture")
}

fn manifest_with(spec: &serde_json::Value) -> Manifest {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/tests/data/manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(base).expect("manifest")).expect("json");
    m["frame"] = spec["frame"].clone();
    m["context"] = spec["context"].clone();
    serde_json::from_value(m).expect("manifest")
}

fn rows(v: &serde_json::Value) -> Vec<Vec<f64>> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|x| x.as_f64().expect("number"))
                .collect()
        })
        .collect()
}

#[test]
fn rust_context_equals_python_fixture() {
    let dir = fixture_dir();
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("expected.json")).expect("expected.json"),
    )
    .expect("json");
    let manifest = manifest_with(&expected["spec"]);
    let case = load_case(&dir, &ReadLimits::default()).expect("fixture case");
    let ctx = context::build_context(&case, &manifest).expect("context");

    // Frame to 1e-9.
    let origin: Vec<f64> = expected["frame"]["origin_mm"]
        .as_array()
        .expect("origin")
        .iter()
        .map(|x| x.as_f64().expect("f"))
        .collect();
    for k in 0..3 {
        assert!(
            (ctx.frame.origin[k] - origin[k]).abs() < 1e-9,
            "origin {:?} vs {origin:?}",
            ctx.frame.origin
        );
    }
    let rot = rows(&expected["frame"]["rotation_rows_xyz"]);
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (ctx.frame.rotation[i][j] - rot[i][j]).abs() < 1e-9,
                "rotation row {i}: {:?} vs {:?}",
                ctx.frame.rotation[i],
                rot[i]
            );
        }
    }

    // Indices exactly.
    for (b, name) in ["master", "die", "antagonist"].iter().enumerate() {
        let want: Vec<usize> = expected["indices"][name]
            .as_array()
            .expect("indices")
            .iter()
            .map(|x| x.as_u64().expect("index") as usize)
            .collect();
        assert_eq!(ctx.indices[b].len(), want.len(), "{name} count");
        let first_diff = ctx.indices[b].iter().zip(&want).position(|(a, b)| a != b);
        assert_eq!(first_diff, None, "{name}: first differing FPS index");
    }

    // Margin (mm and model) and context to 1e-6.
    let margin_mm = rows(&expected["margin_mm"]);
    assert_eq!(ctx.margin_mm.len(), margin_mm.len());
    for (a, b) in ctx.margin_mm.iter().zip(&margin_mm) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-6, "margin_mm {a:?} vs {b:?}");
        }
    }
    let margin = rows(&expected["margin"]);
    for (i, b) in margin.iter().enumerate() {
        for k in 0..3 {
            let a = f64::from(ctx.margin[i * 3 + k]);
            assert!((a - b[k]).abs() < 1e-6, "margin row {i}: {a} vs {}", b[k]);
        }
    }
    let context = rows(&expected["context"]);
    assert_eq!(ctx.context.len(), context.len() * 6);
    let mut worst = 0.0f64;
    for (i, b) in context.iter().enumerate() {
        for k in 0..6 {
            worst = worst.max((f64::from(ctx.context[i * 6 + k]) - b[k]).abs());
        }
    }
    assert!(worst < 1e-6, "context max abs difference {worst}");
}

/// The other cases of the fixture: `frame.lingual_reference = "crop_tangent"` on the same PLY
/// case, and the STL case whose die is a binary STL triangle soup (welded on reading, so the
/// die indices refer to welded vertices in first-occurrence order, as in Python).
#[test]
fn rust_context_equals_python_fixture_variants() {
    let dir = fixture_dir();
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("expected.json")).expect("expected.json"),
    )
    .expect("json");
    let variants = expected["variants"].as_array().expect("variants");
    assert_eq!(variants.len(), 2);
    for v in variants {
        let name = v["name"].as_str().expect("name");
        let manifest = manifest_with(&v["spec"]);
        assert_eq!(
            manifest.frame.lingual_reference,
            crownsmith_model::LingualReference::CropTangent
        );
        let case = load_case(
            &dir.join(v["case"].as_str().expect("case")),
            &ReadLimits::default(),
        )
        .expect("fixture case");
        if let Some(n) = v["die_vertices_welded"].as_u64() {
            assert_eq!(
                case.die.positions.len() as u64,
                n,
                "{name}: welded die vertices"
            );
        }
        let ctx = context::build_context(&case, &manifest).expect("context");
        let rot = rows(&v["frame"]["rotation_rows_xyz"]);
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (ctx.frame.rotation[i][j] - rot[i][j]).abs() < 1e-9,
                    "{name}: rotation row {i}: {:?} vs {:?}",
                    ctx.frame.rotation[i],
                    rot[i]
                );
            }
        }
        for (b, block) in ["master", "die", "antagonist"].iter().enumerate() {
            let want: Vec<usize> = v["indices"][block]
                .as_array()
                .expect("indices")
                .iter()
                .map(|x| x.as_u64().expect("index") as usize)
                .collect();
            let first_diff = ctx.indices[b].iter().zip(&want).position(|(a, b)| a != b);
            assert_eq!(ctx.indices[b].len(), want.len(), "{name} {block} count");
            assert_eq!(
                first_diff, None,
                "{name} {block}: first differing FPS index"
            );
        }
        let margin = rows(&v["margin"]);
        for (i, m) in margin.iter().enumerate() {
            for k in 0..3 {
                let a = f64::from(ctx.margin[i * 3 + k]);
                assert!((a - m[k]).abs() < 1e-6, "{name}: margin row {i}");
            }
        }
    }
}

/// A manifest written before `lingual_reference` existed means the legacy frame.
#[test]
fn a_manifest_without_lingual_reference_is_master_all() {
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture_dir().join("expected.json")).expect("expected.json"),
    )
    .expect("json");
    let mut spec = expected["spec"].clone();
    spec["frame"]
        .as_object_mut()
        .expect("frame")
        .remove("lingual_reference");
    assert_eq!(
        manifest_with(&spec).frame.lingual_reference,
        crownsmith_model::LingualReference::MasterAll
    );
}

/// A whole master arch tells the lingual side (no warning, the frame's `+y` on the centroid's
/// side by ≥ 10 mm); the same scan cropped to 16 mm around the margin does not, and says so.
#[test]
fn a_cropped_master_arch_is_reported() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let manifest =
        Manifest::from_file(&root.join("models/default/manifest.json")).expect("manifest");
    let case =
        load_case(&root.join("tests/data/sample_case"), &ReadLimits::default()).expect("case");
    let (frame, _) = context::compute_frame(&case, &manifest).expect("frame");
    let evidence = context::lingual_evidence_mm(&case, &frame);
    assert!(evidence >= 10.0, "whole arch: {evidence} mm");
    assert_eq!(context::cropped_arch_warning(&case, &frame), None);

    let mut cropped = case.clone();
    let c = frame.origin;
    let keep = |p: &[f32; 3]| {
        let d: Vec<f64> = (0..3).map(|k| f64::from(p[k]) - c[k]).collect();
        d.iter().map(|x| x * x).sum::<f64>() <= 16.0 * 16.0
    };
    cropped.master.positions.retain(keep);
    cropped.master.faces.clear(); // the frame reads vertices only
    let (frame, _) = context::compute_frame(&cropped, &manifest).expect("frame of the crop");
    let e = context::lingual_evidence_mm(&cropped, &frame);
    assert!(e < context::CROPPED_ARCH_WARN_MM, "crop: {e} mm");
    let w = context::cropped_arch_warning(&cropped, &frame).expect("a warning");
    assert!(w.contains("send the whole master arch"), "{w}");
}
