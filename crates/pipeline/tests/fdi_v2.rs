//! Contract crown-completion-v2 through the whole pipeline: the case's `tooth_fdi` reaches a v2
//! model as its `fdi` input. The v2 fixture model is the 4 mm sphere of the v1 fixture whose
//! radius grows by 0.01 mm per FDI unit, so the crown of a case with FDI 36 is a larger sphere
//! cap (radius 4.36 mm) than the same case with FDI 0 (4 mm).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::topology::MeshReport;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{Options, Pipeline, load_case};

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
        ..Options::default()
    };
    let mut volume = |fdi: u32| {
        case.tooth_fdi = fdi;
        let crown = p.generate(&case, &opts).expect("crown");
        let r = MeshReport::of(&crown.mesh);
        assert!(r.watertight && r.closed_oriented, "FDI {fdi}: {r:?}");
        r.signed_volume
    };
    let v0 = volume(0);
    let v36 = volume(36);
    // same cut of a ball scaled by 4.36 / 4 → volume × ≈ 1.3 (the cut plane is fixed, so a bit less)
    let ratio = v36 / v0;
    assert!(
        ratio > 1.15 && ratio < 1.4,
        "volume ratio {ratio} (FDI 36 vs 0)"
    );
}
