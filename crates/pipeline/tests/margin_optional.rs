//! Issue 22, "the margin line becomes optional": a case folder without a margin line has it
//! detected on the die and generates a crown whose report says so; a named margin file that is
//! missing stays an error; an empty margin handed to `Pipeline::generate` is detected too.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::topology::MeshReport;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{MarginSource, Options, Pipeline, load_case};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A copy of the sample case without `margin_line.xyz` and without the case.json entry.
fn sample_without_margin() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("case");
    std::fs::create_dir(&dir).expect("mkdir");
    for e in std::fs::read_dir(root().join("tests/data/sample_case")).expect("sample") {
        let e = e.expect("entry");
        if e.file_name() != "margin_line.xyz" {
            std::fs::copy(e.path(), dir.join(e.file_name())).expect("copy");
        }
    }
    let p = dir.join("case.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    v.as_object_mut().expect("object").remove("margin_line");
    std::fs::write(&p, serde_json::to_string_pretty(&v).expect("ser")).expect("write");
    (tmp, dir)
}

fn pipeline() -> Pipeline {
    let model = Model::load(
        &root().join("crates/model/tests/data"),
        &ModelOptions::default(),
    )
    .expect("fixture model");
    Pipeline::new(Arc::new(model))
}

fn options() -> Options {
    Options {
        dpsr_resolution: Some(64),
        ..Options::default()
    }
}

/// Mean distance from each point of `a` to the nearest point of `b`, mm.
fn mean_nearest(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn issue_22_case_without_margin_line_detects_it_and_generates_a_crown() {
    let (_tmp, dir) = sample_without_margin();
    let case = load_case(&dir, &ReadLimits::default()).expect("a case without a margin loads");
    let MarginSource::Detected {
        confidence, axis, ..
    } = case.margin_source.clone()
    else {
        panic!("margin must be detected, got {:?}", case.margin_source);
    };
    assert!((0.0..=1.0).contains(&confidence), "{confidence}");
    let axis_len = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    assert!((axis_len - 1.0).abs() < 1e-9, "{axis:?}");
    assert!(case.margin.len() >= 16, "{} points", case.margin.len());
    // The detected line lies on the given one (the sample's margin_line.xyz), within 0.2 mm.
    let truth = crownsmith_pipeline::case::read_margin(
        &root().join("tests/data/sample_case/margin_line.xyz"),
    )
    .expect("truth");
    let d = mean_nearest(&case.margin, &truth);
    assert!(d < 0.2, "detected line {d:.3} mm from the given one");

    let crown = pipeline().generate(&case, &options()).expect("crown");
    let r = MeshReport::of(&crown.mesh);
    assert!(r.watertight && r.signed_volume > 0.0, "{r:?}");
    assert_eq!(crown.margin_source, case.margin_source);
    assert!(
        crown
            .margin_source
            .summary()
            .starts_with("margin detected (confidence "),
        "{}",
        crown.margin_source.summary()
    );
    // The sample die's detection is unsure (a second crest below it): a warning says so.
    let low = crown
        .warnings
        .iter()
        .any(|w| w.contains("margin detected on the die with low confidence"));
    assert_eq!(
        low,
        confidence < crownsmith_pipeline::LOW_MARGIN_CONFIDENCE,
        "{:?}",
        crown.warnings
    );
}

#[test]
fn issue_22_an_empty_margin_given_to_generate_is_detected_first() {
    let mut case = load_case(
        &root().join("tests/data/sample_case"),
        &ReadLimits::default(),
    )
    .expect("sample");
    assert_eq!(case.margin_source, MarginSource::Given);
    case.margin.clear();
    let crown = pipeline().generate(&case, &options()).expect("crown");
    assert!(
        matches!(crown.margin_source, MarginSource::Detected { .. }),
        "{:?}",
        crown.margin_source
    );
    assert!(crown.qa.expect("qa").margin_fit.is_some());
}

#[test]
fn issue_22_a_named_margin_file_that_is_missing_or_empty_stays_an_error() {
    let (_tmp, dir) = sample_without_margin();
    let p = dir.join("case.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    v["margin_line"] = "margin_line.xyz".into();
    std::fs::write(&p, serde_json::to_string(&v).expect("ser")).expect("write");
    let e = load_case(&dir, &ReadLimits::default())
        .expect_err("a named, missing file is refused")
        .to_string();
    assert!(e.contains("margin_line.xyz"), "{e}");
    assert!(e.contains("remove the \"margin_line\" entry"), "{e}");
    // An empty file is not "no margin" either.
    std::fs::write(dir.join("margin_line.xyz"), "# nothing\n").expect("write");
    let e = load_case(&dir, &ReadLimits::default())
        .expect_err("an empty margin file is refused")
        .to_string();
    assert!(
        e.contains("margin_line.xyz") && e.contains("no point"),
        "{e}"
    );
}

#[test]
fn issue_22_no_crest_on_the_die_is_an_error_naming_the_die_and_why() {
    let (_tmp, dir) = sample_without_margin();
    // A smooth closed ball (icosphere, 1,280 faces, 8 mm across) has no margin crest.
    let ball = icosphere(4.0, 3);
    crownsmith_mesh::io::write_mesh(&dir.join("die.ply"), &ball).expect("write die");
    let e = load_case(&dir, &ReadLimits::default())
        .expect_err("no margin on a ball")
        .to_string();
    assert!(e.contains("die.ply"), "{e}");
    assert!(e.contains("could not be detected"), "{e}");
    assert!(e.contains("margin_line.xyz"), "{e}");
}

/// A sphere of `radius` mm at the origin: an icosahedron subdivided `levels` times.
fn icosphere(radius: f64, levels: usize) -> crownsmith_mesh::TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        let mut m = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| -> u32 {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let (p, q) = (v[a as usize], v[b as usize]);
                v.push([
                    (p[0] + q[0]) / 2.0,
                    (p[1] + q[1]) / 2.0,
                    (p[2] + q[2]) / 2.0,
                ]);
                (v.len() - 1) as u32
            })
        };
        for [a, b, c] in f {
            let (ab, bc, ca) = (m(a, b, &mut v), m(b, c, &mut v), m(c, a, &mut v));
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    let positions = v
        .iter()
        .map(|p| {
            let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            p.map(|c| (c / l * radius) as f32)
        })
        .collect();
    crownsmith_mesh::TriMesh::new(positions, f).expect("mesh")
}
