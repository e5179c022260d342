//! Contract crown-completion-v2 through the whole pipeline: the case's `tooth_fdi` reaches a v2
//! model as its `fdi` input. The v2 fixture model is the 4 mm sphere of the v1 fixture whose
//! radius grows by 0.01 mm per FDI unit, so the crown of a case with FDI 36 is a larger sphere
//! cap (radius 4.36 mm) than the same case with FDI 0 (4 mm). The fixture's die is a point
//! cloud, which cannot carry an intaglio, so the test asks for the outer shell and compares areas.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::sample::face_areas;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{FinishOptions, Options, OutputKind, Pipeline, load_case};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn the_case_fdi_reaches_a_v2_model() {
    let model = Model::load(
        &root().join("crates/model/tests/data/v2"),
        &ModelOptions::default(),
    )
    .expect("v2 fixture model");
    assert!(model.manifest().takes_fdi());
    let p = Pipeline::new(Arc::new(model));
    let mut case = load_case(
        &root().join("tests/data/context_fixture"),
        &ReadLimits::default(),
    )
    .expect("case");
    let opts = Options {
        dpsr_resolution: Some(64),
        finish: FinishOptions {
            output: OutputKind::OuterShell,
            ..FinishOptions::default()
        },
        ..Options::default()
    };
    let mut area = |fdi: u32| {
        case.tooth_fdi = fdi;
        let crown = p.generate(&case, &opts).expect("crown");
        assert!(!crown.mesh.faces.is_empty(), "FDI {fdi}: empty crown");
        face_areas(&crown.mesh).iter().sum::<f64>()
    };
    let a0 = area(0);
    let a36 = area(36);
    // the cap above a fixed margin of a ball scaled by 4.36 / 4: area × ≈ (4.36 / 4)² ≈ 1.19 or more
    let ratio = a36 / a0;
    assert!(
        ratio > 1.08 && ratio < 1.5,
        "area ratio {ratio} (FDI 36 vs 0)"
    );
}
