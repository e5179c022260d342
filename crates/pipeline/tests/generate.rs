//! The whole pipeline with the real ONNX Runtime on the fixture model (a 4 mm sphere 3 mm above
//! the margin centroid) and the cross-language fixture case: a closed, outward crown trimmed at
//! the margin, QA filled, deterministic, bad input named.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::topology::MeshReport;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::finish::{solid_report, stl_round_trip_report};
use crownsmith_pipeline::{ErrorKind, FinishOptions, Options, OutputKind, Pipeline, load_case};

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

/// The fixture case's arches and die are point clouds: the outer shell is trimmed on the
/// margin line; a solid needs a die mesh and is refused with the field named.
#[test]
fn sphere_model_gives_an_outer_shell_on_the_margin_and_refuses_a_solid_without_a_die_mesh() {
    let p = pipeline();
    let c = case();
    let shell = || Options {
        dpsr_resolution: Some(64),
        finish: FinishOptions {
            output: OutputKind::OuterShell,
            ..FinishOptions::default()
        },
        ..Options::default()
    };
    let crown = p.generate(&c, &shell()).expect("crown");
    let r = MeshReport::of(&crown.mesh);
    assert_eq!(r.components, 1);
    assert_eq!(r.non_manifold_edges, 0);
    assert_eq!(
        crownsmith_mesh::topology::boundary_loops(&crown.mesh).len(),
        1,
        "one opening, at the margin"
    );
    let qa = crown.qa.clone().expect("qa");
    let fit = qa.margin_fit.expect("margin fit");
    assert!(
        fit.count > 100 && fit.max < 0.02,
        "rim on the margin line: {fit:?}"
    );
    assert!(
        crown.warnings.iter().any(|w| w.contains("point cloud")),
        "unsigned distances are reported: {:?}",
        crown.warnings
    );
    let e = p
        .generate(
            &c,
            &Options {
                dpsr_resolution: Some(64),
                ..Options::default()
            },
        )
        .expect_err("no die mesh");
    assert_eq!(e.kind(), ErrorKind::InvalidInput, "{e}");
    assert_eq!(e.field(), Some("die"));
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
    let again = p.generate(&c, &shell()).expect("crown");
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
    // A solid a mill accepts, also after writing and re-reading the STL (welded): closed,
    // manifold, outward, no degenerate triangles. Crossing triangles (the sample die crosses
    // itself in 1,396 pairs; the predicted outer surface can cross the intaglio) are allowed by
    // default only with a warning that counts them (FinishOptions::reject_self_intersections).
    let without_crossings =
        |s: crownsmith_pipeline::SolidReport| crownsmith_pipeline::SolidReport {
            self_intersections: 0,
            ..s
        };
    let solid = solid_report(&crown.mesh);
    assert!(without_crossings(solid).is_valid(), "{solid:?}");
    let back = stl_round_trip_report(&crown.mesh).expect("stl");
    assert!(
        without_crossings(back).is_valid(),
        "after the STL round trip: {back:?}"
    );
    let warned = crown
        .warnings
        .iter()
        .any(|w| w.contains("self-intersecting"));
    assert_eq!(
        warned,
        solid.self_intersections > 0,
        "{solid:?} {:?}",
        crown.warnings
    );
    let qa = crown.qa.expect("qa");
    assert!(qa.margin_fit.is_some() && qa.occlusal.is_some());
    let fit = qa.margin_fit.expect("fit");
    assert!(fit.max < 0.02, "rim on the margin: {fit:?}");
    let gap = qa.intaglio_gap.expect("gap");
    assert!(
        (gap.median - 0.08).abs() < 0.02,
        "intaglio at the cement gap: {gap:?}"
    );
    let t = qa.thickness.expect("thickness");
    eprintln!(
        "sample case: {} self-intersecting pairs; margin max {:.4} mean {:.4} mm; gap median {:.4} max {:.4} mm; thickness min {:.3} median {:.3} mm, {:.1} % < {} mm; {} triangles",
        solid.self_intersections,
        fit.max,
        fit.mean,
        gap.median,
        gap.max,
        t.min_mm,
        t.median_mm,
        100.0 * t.share_below_min,
        t.min_allowed_mm,
        crown.mesh.faces.len()
    );
}

/// Regression: the fixture sphere over the sample die (its lower half inside the die, so the
/// wall is thickened over most of it, and marching cubes leaves near-zero triangles where the
/// surface passes grid nodes) gives a closed, manifold solid without degenerate triangles at
/// 128³ and 256³, also after an STL round trip. It used to be refused (degenerate triangles
/// left by the remesh and made by moving each outer vertex to its closest intaglio point).
#[test]
fn fixture_sphere_over_the_sample_die_gives_a_valid_solid_at_128_and_256() {
    let p = pipeline();
    let c = load_case(
        &root().join("tests/data/sample_case"),
        &ReadLimits::default(),
    )
    .expect("sample case");
    for res in [128usize, 256] {
        let opts = Options {
            dpsr_resolution: Some(res),
            ..Options::default()
        };
        let crown = p
            .generate(&c, &opts)
            .unwrap_or_else(|e| panic!("{res}³: {e}"));
        for (what, s) in [
            ("solid", solid_report(&crown.mesh)),
            (
                "after the STL round trip",
                stl_round_trip_report(&crown.mesh).expect("stl"),
            ),
        ] {
            assert!(
                s.watertight
                    && s.oriented
                    && s.non_manifold_edges == 0
                    && s.non_manifold_vertices == 0
                    && s.components == 1
                    && s.volume_mm3 > 0.0
                    && s.degenerate_faces == 0
                    && s.duplicate_vertices == 0,
                "{res}³ {what}: {s:?}"
            );
        }
        let fit = crown.qa.expect("qa").margin_fit.expect("fit");
        assert!(fit.max < 0.02, "{res}³: rim on the margin: {fit:?}");
    }
}
