//! Property test of the finish stage (issue 8): every crown solid is closed, edge- and
//! vertex-manifold, outward, one component, without degenerate triangles or coincident
//! vertices, before and after an STL round trip with vertex welding, and free of crossing
//! triangles — on the real held-out cases of set v2 (24 of the 28 tooth positions: four teeth of
//! reference dentition 1 get no margin; when they have been written, see below) and on the sample
//! case with its margin line jittered radially by up to ±0.1 mm.
//!
//! The held-out cases are generated, not committed: write them with
//! `PYTHONPATH=$PWD/export .venv/bin/python -m crownsmith_train.cli heldout-data --out generated/heldout-real-v2 --crop-mm 0 --version 2 --quiet`
//! (needs `../shared/data/teeth-ssm`), or point `CROWNSMITH_HELDOUT_DIR` at such a folder.
//! Without them that test prints why it is skipped and passes.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::finish::{SolidReport, solid_report, stl_round_trip_report};
use crownsmith_pipeline::{Case, Options, Pipeline, load_case};
use rand::{Rng, SeedableRng};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The default model when present (the crowns a user gets), else the fixture sphere.
fn pipeline() -> Pipeline {
    let default = root().join("models/default");
    let dir = if default.join("manifest.json").is_file() {
        default
    } else {
        root().join("crates/model/tests/data")
    };
    let model = Model::load(&dir, &ModelOptions::default()).expect("model");
    Pipeline::new(Arc::new(model))
}

/// Everything but self-intersections (counted and reported in QA, checked separately).
fn topology_problems(s: &SolidReport) -> Option<String> {
    SolidReport {
        self_intersections: 0,
        ..*s
    }
    .problem()
}

/// Generates `case` at 128³ and checks the solid; returns a description of what is wrong.
fn check(p: &Pipeline, case: &Case, name: &str) -> Result<usize, String> {
    let opts = Options {
        dpsr_resolution: Some(128),
        ..Options::default()
    };
    let crown = p
        .generate(case, &opts)
        .map_err(|e| format!("{name}: {e}"))?;
    let s = solid_report(&crown.mesh);
    if let Some(problem) = topology_problems(&s) {
        return Err(format!("{name}: {problem} ({s:?})"));
    }
    let b = stl_round_trip_report(&crown.mesh).map_err(|e| format!("{name}: {e}"))?;
    if let Some(problem) = topology_problems(&b) {
        return Err(format!(
            "{name}: after the STL round trip: {problem} ({b:?})"
        ));
    }
    if s.self_intersections > 0
        && !crown
            .warnings
            .iter()
            .any(|w| w.contains("self-intersecting"))
    {
        return Err(format!(
            "{name}: {} crossing pairs without a warning",
            s.self_intersections
        ));
    }
    Ok(s.self_intersections)
}

#[test]
fn sample_case_with_jittered_margins_gives_valid_solids() {
    let p = pipeline();
    let base = load_case(
        &root().join("tests/data/sample_case"),
        &ReadLimits::default(),
    )
    .expect("sample case");
    let n = base.margin.len() as f64;
    let c = base
        .margin
        .iter()
        .fold([0.0; 3], |a, q| [0, 1, 2].map(|k| a[k] + q[k] / n));
    // The margin plane's normal (Newell's method over the closed polyline).
    let mut nrm = [0.0f64; 3];
    for (i, a) in base.margin.iter().enumerate() {
        let b = base.margin[(i + 1) % base.margin.len()];
        nrm[0] += (a[1] - b[1]) * (a[2] + b[2]);
        nrm[1] += (a[2] - b[2]) * (a[0] + b[0]);
        nrm[2] += (a[0] - b[0]) * (a[1] + b[1]);
    }
    let l = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
    let nrm = nrm.map(|v| v / l);
    let mut failures = Vec::new();
    for seed in 0..3u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut case = base.clone();
        for q in case.margin.iter_mut() {
            let v = [0, 1, 2].map(|k| q[k] - c[k]);
            let along = v[0] * nrm[0] + v[1] * nrm[1] + v[2] * nrm[2];
            let r = [0, 1, 2].map(|k| v[k] - along * nrm[k]);
            let rl = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt().max(1e-9);
            let j = rng.random_range(-0.1..0.1);
            *q = [0, 1, 2].map(|k| q[k] + j * r[k] / rl);
        }
        // Since both rims follow the margin polyline corner by corner and the intaglio rises
        // above its rim (2026-12-20; 12, 13 and 3 pairs at the margin before), these solids
        // are free of crossings too.
        match check(&p, &case, &format!("jitter seed {seed}")) {
            Ok(0) => eprintln!("jitter seed {seed}: valid, 0 crossing pairs"),
            Ok(si) => failures.push(format!("jitter seed {seed}: {si} crossing pairs")),
            Err(e) => failures.push(e),
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn heldout_cases_of_all_tooth_positions_give_valid_solids() {
    let dir = std::env::var_os("CROWNSMITH_HELDOUT_DIR")
        .map_or_else(|| root().join("generated/heldout-real-v2"), PathBuf::from);
    if !dir.join("index.json").is_file() {
        eprintln!(
            "skipped: no held-out cases at {} (write them with `crownsmith_train.cli heldout-data --out generated/heldout-real-v2 --crop-mm 0 --version 2`, needs ../shared/data)",
            dir.display()
        );
        return;
    }
    let mut cases: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("held-out folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("case.json").is_file())
        .collect();
    cases.sort();
    assert!(
        !cases.is_empty(),
        "{}: index.json but no case folders",
        dir.display()
    );
    let p = pipeline();
    let mut failures = Vec::new();
    let mut fdis = std::collections::BTreeSet::new();
    let (mut clean, mut crossing) = (0usize, 0usize);
    for path in &cases {
        let name = path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let case = match load_case(path, &ReadLimits::default()) {
            Ok(c) => c,
            Err(e) => {
                failures.push(format!("{name}: {e}"));
                continue;
            }
        };
        fdis.insert(case.tooth_fdi);
        match check(&p, &case, &name) {
            Ok(si) => {
                eprintln!(
                    "{name} (FDI {}): valid, {si} crossing pairs",
                    case.tooth_fdi
                );
                clean += usize::from(si == 0);
                crossing += si;
            }
            Err(e) => failures.push(e),
        }
    }
    eprintln!(
        "{} cases, {} tooth positions; {clean} free of crossings, {crossing} crossing pairs in all",
        cases.len(),
        fdis.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {} cases: {failures:#?}",
        failures.len(),
        cases.len()
    );
    // Every solid free of crossing triangles (2026-12-20; 18 of 27 with 141 pairs before the
    // rims followed the margin's corners, the intaglio rose above its rim, the outer surface's
    // own folds were smoothed out and crumpled poles of the dies collapsed).
    assert_eq!(
        crossing,
        0,
        "{clean} of {} solids free of crossings, {crossing} crossing pairs",
        cases.len()
    );
}
