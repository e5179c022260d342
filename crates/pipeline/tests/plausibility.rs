//! Stage 1 refuses inputs that are valid files but not a plausible crown case, and passes the
//! bundled cases; cancellation stops a run at the next check.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crownsmith_mesh::{ReadLimits, TriMesh};
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::validate::validate_case_with;
use crownsmith_pipeline::{Case, ErrorKind, Options, Pipeline, PipelineError, load_case};
use rand::{Rng, SeedableRng};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn sample() -> Case {
    load_case(
        &root().join("tests/data/sample_case"),
        &ReadLimits::default(),
    )
    .expect("sample")
}

fn refused(case: &Case) -> PipelineError {
    validate_case_with(case, &Options::default()).expect_err("must be refused")
}

/// `n` random triangles with their own corners inside the box of `like`.
fn random_triangles(like: &TriMesh, n: usize, seed: u64) -> TriMesh {
    let b = like.aabb().expect("aabb");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut positions = Vec::new();
    for _ in 0..3 * n {
        positions.push([0, 1, 2].map(|k| rng.random_range(b.min[k]..b.max[k]) as f32));
    }
    let faces = (0..n as u32)
        .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
        .collect();
    TriMesh { positions, faces }
}

/// `n` random triangles over shared random vertices (a welded junk mesh).
fn random_indexed(like: &TriMesh, n: usize, seed: u64) -> TriMesh {
    let mut m = random_triangles(like, n / 2, seed);
    let v = m.positions.len() as u32;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 1);
    m.faces = (0..n)
        .map(|_| [0, 1, 2].map(|_| rng.random_range(0..v)))
        .collect();
    m
}

#[test]
fn the_bundled_cases_pass() {
    for dir in ["tests/data/sample_case", "tests/data/context_fixture"] {
        let c = load_case(&root().join(dir), &ReadLimits::default()).expect("case");
        let w = validate_case_with(&c, &Options::default())
            .unwrap_or_else(|e| panic!("{dir} must pass stage 1: {e}"));
        assert!(w.is_empty(), "{dir}: no warning expected, got {w:?}");
    }
}

#[test]
fn random_triangles_are_refused_for_every_mesh() {
    let base = sample();
    for (field, seed) in [("master_arch", 1), ("antagonist_arch", 2), ("die", 3)] {
        for junk in [random_triangles, random_indexed] {
            let mut c = base.clone();
            let slot = match field {
                "master_arch" => &mut c.master,
                "antagonist_arch" => &mut c.antagonist,
                _ => &mut c.die,
            };
            *slot = junk(slot, 2000, seed);
            let e = refused(&c);
            assert_eq!(e.field(), Some(field), "{e}");
            assert_eq!(e.kind(), ErrorKind::InvalidInput);
        }
    }
}

#[test]
fn a_die_that_is_the_whole_arch_is_refused() {
    let mut c = sample();
    c.die = c.master.clone();
    let e = refused(&c);
    assert_eq!(e.field(), Some("die"), "{e}");
    assert!(e.to_string().contains("not the arch"), "{e}");
}

#[test]
fn an_antagonist_identical_to_the_master_is_refused() {
    let mut c = sample();
    c.antagonist = c.master.clone();
    let e = refused(&c);
    assert_eq!(e.field(), Some("antagonist_arch"), "{e}");
    assert!(e.to_string().contains("coincides"), "{e}");
}

#[test]
fn a_margin_off_the_die_is_refused() {
    let mut c = sample();
    for p in &mut c.margin {
        for v in p.iter_mut() {
            *v += 25.0;
        }
    }
    let e = refused(&c);
    assert_eq!(e.field(), Some("margin_line"), "{e}");
    assert!(e.to_string().contains("not on the die"), "{e}");
}

#[test]
fn a_die_away_from_the_margin_on_the_arch_is_refused_naming_the_die() {
    let mut c = sample();
    for p in &mut c.die.positions {
        p[0] += 30.0;
    }
    let e = refused(&c);
    assert_eq!(e.field(), Some("die"), "{e}");
}

#[test]
fn a_scene_far_from_the_origin_is_refused() {
    let mut c = sample();
    let off = 1.0e7f32;
    for m in [&mut c.master, &mut c.antagonist, &mut c.die] {
        for p in &mut m.positions {
            p[0] += off;
        }
    }
    for p in &mut c.margin {
        p[0] += f64::from(off);
    }
    let e = refused(&c);
    assert_eq!(e.field(), Some("master_arch"), "{e}");
    assert!(e.to_string().contains("origin"), "{e}");
}

#[test]
fn an_antagonist_far_from_the_tooth_is_a_warning() {
    let mut c = sample();
    for p in &mut c.antagonist.positions {
        p[2] += 60.0;
    }
    let w = validate_case_with(&c, &Options::default()).expect("a warning, not a refusal");
    assert!(w.iter().any(|w| w.contains("antagonist")), "{w:?}");
}

#[test]
fn a_wrong_tooth_number_is_a_warning() {
    let mut c = sample();
    c.tooth_fdi = 31; // a lower central incisor is ~5 mm wide; the sample is a molar
    let w = validate_case_with(&c, &Options::default()).expect("a warning, not a refusal");
    assert!(w.iter().any(|w| w.contains("tooth 31")), "{w:?}");
}

fn pipeline() -> Pipeline {
    let model = Model::load(
        &root().join("crates/model/tests/data"),
        &ModelOptions::default(),
    )
    .expect("fixture model");
    Pipeline::new(Arc::new(model))
}

#[test]
fn a_cancelled_run_stops_with_cancelled_and_a_late_cancel_at_a_stage_boundary() {
    let p = pipeline();
    let c = sample();
    let flag = Arc::new(AtomicBool::new(true));
    let opts = Options {
        dpsr_resolution: Some(64),
        cancel: Some(Arc::clone(&flag)),
        ..Options::default()
    };
    let e = p
        .generate(&c, &opts)
        .expect_err("cancelled before it starts");
    assert!(
        matches!(e, PipelineError::Cancelled { stage: "validate" }),
        "{e}"
    );
    assert_eq!(e.kind(), ErrorKind::Cancelled);

    // Cancels at increasing delays: each run either completes or stops at a stage boundary
    // with Cancelled naming that stage; never another error, never a hang.
    let mut stages = Vec::new();
    for delay_ms in [0u64, 2, 5, 10, 20, 40, 80, 160] {
        let flag = Arc::new(AtomicBool::new(false));
        let opts = Options {
            dpsr_resolution: Some(128),
            cancel: Some(Arc::clone(&flag)),
            ..Options::default()
        };
        let setter = {
            let flag = Arc::clone(&flag);
            std::thread::spawn(move || {
                std::thread::sleep(std::time::Duration::from_millis(delay_ms));
                flag.store(true, Ordering::Release);
            })
        };
        match p.generate(&c, &opts) {
            Ok(_) => stages.push("done"),
            Err(PipelineError::Cancelled { stage }) => stages.push(stage),
            Err(e) => panic!("delay {delay_ms} ms: {e}"),
        }
        setter.join().expect("join");
    }
    assert!(stages.iter().any(|s| *s != "done"), "{stages:?}");
}
