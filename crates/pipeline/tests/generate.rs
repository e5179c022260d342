//! The whole pipeline with the real ONNX Runtime on the fixture model (a 4 mm sphere 3 mm above
//! the margin centroid) and the cross-language fixture case: a closed, outward crown trimmed at
//! the margin, QA filled, deterministic, bad input named.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::topology::MeshReport;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{ErrorKind, Options, Pipeline, load_case};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn pipeline() -> Pipeline {
    let model = Model::load(
        &root().join("crates/model/tests/data"),
        &ModelOptions::default(),
    )
    .expect("fixture model");
    Pipeline::new(Arc::new(model))
}

fn case() -> crownsmith_pipeline::Case {
    load_case(
        &root().join("tests/data/context_fixture"),
        &ReadLimits::default(),
    )
    .expect("case")
}

#[test]
fn sphere_model_gives_a_closed_outward_crown_with_qa() {
    let p = pipeline();
    let c = case();
    let crown = p
        .generate(
            &c,
            &Options {
                dpsr_resolution: Some(64),
                ..Options::default()
            },
        )
        .expect("crown");
    let r = MeshReport::of(&crown.mesh);
    assert!(r.watertight && r.closed_oriented, "{r:?}");
    assert!(r.signed_volume > 0.0);
    assert_eq!(r.components, 1);
    // A 4 mm sphere cut near its equator-ish: volume between the half and the whole ball.
    let ball = 4.0 / 3.0 * std::f64::consts::PI * 64.0;
    assert!(
        r.signed_volume > 0.3 * ball && r.signed_volume < 1.05 * ball,
        "volume {}",
        r.signed_volume
    );
    let qa = crown.qa.expect("qa");
    assert!(qa.mesh.watertight);
    let fit = qa.margin_fit.expect("margin fit");
    assert!(fit.count > 100 && fit.max.is_finite() && fit.min >= 0.0);
    // The crown is in the case frame: its centre is near the margin centroid, not at the origin.
    let b = crown.mesh.aabb().expect("aabb").center();
    let d = ((b[0] - crown.frame.origin[0]).powi(2)
        + (b[1] - crown.frame.origin[1]).powi(2)
        + (b[2] - crown.frame.origin[2]).powi(2))
    .sqrt();
    assert!(
        d < 6.0,
        "crown centre {b:?} is {d} mm from the margin centroid"
    );
    // Deterministic.
    let again = p
        .generate(
            &c,
            &Options {
                dpsr_resolution: Some(64),
                ..Options::default()
            },
        )
        .expect("crown");
    assert_eq!(again.mesh, crown.mesh);
}

#[test]
fn bad_inputs_name_their_field() {
    let p = pipeline();
    let base = case();
    let field_of = |c: &crownsmith_pipeline::Case| {
        let e = p.generate(c, &Options::default()).expect_err("must fail");
        assert_eq!(e.kind(), ErrorKind::InvalidInput, "{e}");
        e.field().map(str::to_string).unwrap_or_default()
    };
    let mut c = base.clone();
    c.die.positions[3][1] = f32::NAN;
    assert_eq!(field_of(&c), "die");
    let mut c = base.clone();
    for v in c.master.positions.iter_mut() {
        *v = v.map(|x| x / 1000.0);
    }
    assert_eq!(field_of(&c), "master_arch");
    let mut c = base.clone();
    c.die.positions.clear();
    assert_eq!(field_of(&c), "die");
    let mut c = base.clone();
    c.margin.truncate(3);
    assert_eq!(field_of(&c), "margin_line");
    let mut c = base.clone();
    let n = c.margin.len();
    c.margin.truncate(n * 2 / 3); // an open line: the closing segment is long
    assert_eq!(field_of(&c), "margin_line");
    let mut c = base.clone();
    for v in c.die.positions.iter_mut() {
        v[0] += 100.0;
    }
    assert_eq!(field_of(&c), "die");
}

/// The project's default model (random weights until the trained one lands, then trained) on
/// the bundled sample case: whatever the model predicts, the crown must be closed and outward.
#[test]
fn default_model_on_the_sample_case_gives_a_closed_outward_crown() {
    let dir = root().join("models/default");
    if !dir.join("manifest.json").is_file() {
        eprintln!("skipped: models/default is not present");
        return;
    }
    let model = Model::load(&dir, &ModelOptions::default())
        .expect("models/default loads and matches its manifest");
    let p = Pipeline::new(Arc::new(model));
    let c = load_case(
        &root().join("tests/data/sample_case"),
        &ReadLimits::default(),
    )
    .expect("sample case");
    let crown = p.generate(&c, &Options::default()).expect("crown");
    let r = MeshReport::of(&crown.mesh);
    assert!(
        r.watertight && r.closed_oriented && r.signed_volume > 0.0,
        "{r:?}"
    );
    let qa = crown.qa.expect("qa");
    assert!(qa.margin_fit.is_some() && qa.occlusal.is_some());
}
