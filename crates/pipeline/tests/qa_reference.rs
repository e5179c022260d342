//! QA against a brute-force reference on dense samples: the die clearance QA reports for a crown
//! (default model, default options; the sample case, and held-out tooth 11 where the generated
//! set is present) is checked against random area samples
//! of the die measured by exhaustive closest-point search over every crown triangle, signed by
//! the generalized winding number of the closed crown solid — no index, no pseudo-normals, no
//! lattice, nothing QA uses. QA must never report a shallower deepest point than the reference
//! finds, and the share of the die inside the material must agree.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::sample::sample_surface;
use crownsmith_metrics::closest_point_on_triangle;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::{Options, Pipeline, load_case};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// Generalized winding number of the triangles `tris` at `p` (Van Oosterom–Strackee solid
/// angles): 1 inside a closed outward surface, 0 outside.
fn winding(p: V3, tris: &[[V3; 3]]) -> f64 {
    let mut w = 0.0;
    for t in tris {
        let (a, b, c) = (sub(t[0], p), sub(t[1], p), sub(t[2], p));
        let (la, lb, lc) = (norm(a), norm(b), norm(c));
        let det = dot(a, cross(b, c));
        let den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la;
        w += 2.0 * det.atan2(den);
    }
    w / (4.0 * std::f64::consts::PI)
}

#[test]
fn die_clearance_agrees_with_a_brute_force_reference_on_the_sample_case() {
    check_die_clearance(&root().join("tests/data/sample_case"));
}

/// Held-out tooth 11 (set v2, written by `scripts/test.sh` from `../shared/data`): its intaglio
/// cuts into the die on several % of its area, so QA's minimum and share are checked where they
/// are not zero.
#[test]
fn die_clearance_agrees_with_a_brute_force_reference_on_a_held_out_incisor() {
    let dir = std::env::var_os("CROWNSMITH_HELDOUT_DIR")
        .map_or_else(|| root().join("generated/heldout-real-v2"), PathBuf::from)
        .join("real-ref1-11");
    if !dir.join("case.json").is_file() {
        eprintln!(
            "skipped: {} is missing (scripts/test.sh writes it when ../shared/data is present)",
            dir.display()
        );
        return;
    }
    check_die_clearance(&dir);
}

fn check_die_clearance(case_dir: &Path) {
    let dir = root().join("models/default");
    if !dir.join("manifest.json").is_file() {
        eprintln!("skipped: models/default is not present");
        return;
    }
    let model = Model::load(&dir, &ModelOptions::default()).expect("models/default");
    let p = Pipeline::new(Arc::new(model));
    let case = load_case(case_dir, &ReadLimits::default()).expect("case");
    let crown = p.generate(&case, &Options::default()).expect("crown");
    let qa = crown.qa.expect("qa");
    let clearance = qa.die_clearance.expect("die clearance on a solid");

    // The reference, case frame: the margin plane's normal toward the crown; heights over the
    // nearest margin point (close to QA's margin frame; the test keeps to the die well above
    // the margin, where both agree on "above").
    let margin = &case.margin;
    let n = margin.len() as f64;
    let c0 = margin.iter().fold([0.0; 3], |s, q| {
        [s[0] + q[0] / n, s[1] + q[1] / n, s[2] + q[2] / n]
    });
    let mut normal = [0.0; 3];
    for k in 0..margin.len() {
        let (a, b) = (sub(margin[k], c0), sub(margin[(k + 1) % margin.len()], c0));
        let c = cross(a, b);
        normal = [normal[0] + c[0], normal[1] + c[1], normal[2] + c[2]];
    }
    let crown_c = crown.mesh.positions.iter().fold([0.0; 3], |s, q| {
        let m = crown.mesh.positions.len() as f64;
        [
            s[0] + f64::from(q[0]) / m,
            s[1] + f64::from(q[1]) / m,
            s[2] + f64::from(q[2]) / m,
        ]
    });
    if dot(normal, sub(crown_c, c0)) < 0.0 {
        normal = normal.map(|v| -v);
    }
    let normal = normal.map(|v| v / norm(normal));
    let height = |q: V3| {
        let m = margin
            .iter()
            .min_by(|a, b| norm(sub(q, **a)).total_cmp(&norm(sub(q, **b))))
            .copied()
            .unwrap_or(c0);
        dot(sub(q, m), normal)
    };
    let tris: Vec<[V3; 3]> = (0..crown.mesh.faces.len())
        .map(|f| crown.mesh.triangle(f))
        .collect();
    let samples = sample_surface(&case.die, 6000, 7);
    let mut values = Vec::new();
    for q in &samples.positions {
        let q = q.map(f64::from);
        if height(q) < 0.3 {
            continue;
        }
        let d = tris
            .iter()
            .map(|t| norm(sub(q, closest_point_on_triangle(q, t[0], t[1], t[2]))))
            .fold(f64::INFINITY, f64::min);
        // Only points near the crown can be inside it.
        let inside = d < 1.0 && winding(q, &tris) > 0.5;
        values.push(if inside { -d } else { d });
    }
    assert!(
        values.len() > 500,
        "{} die samples above the margin",
        values.len()
    );
    let ref_min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let ref_inside = values.iter().filter(|&&v| v < -0.01).count() as f64 / values.len() as f64;
    eprintln!(
        "{}: die clearance: QA min {:.4} mm ({:.2} % inside, {} samples at {:.3} mm), reference min {:.4} mm ({:.2} % inside, {} samples)",
        case.case_id,
        clearance.min_mm,
        100.0 * clearance.share_inside,
        clearance.count,
        clearance.spacing_mm,
        ref_min,
        100.0 * ref_inside,
        values.len()
    );
    // QA's lattice is denser than the reference's random samples: it finds the deepest point
    // the reference finds, up to the clearance's change over one lattice step.
    assert!(
        clearance.min_mm <= ref_min + 0.02,
        "QA says the die is at least {:.4} mm clear, the reference finds {ref_min:.4} mm",
        clearance.min_mm
    );
    // The same share of the die inside the material (QA measures from the margin up, the
    // reference from 0.3 mm: within the margin band the die is clear by the margin gap).
    let sigma = (ref_inside * (1.0 - ref_inside) / values.len() as f64).sqrt();
    assert!(
        (clearance.share_inside - ref_inside).abs() <= 0.01 + 3.0 * sigma,
        "share of the die inside: QA {:.4}, reference {ref_inside:.4}",
        clearance.share_inside
    );
    // A die inside the material is always a warning.
    assert_eq!(
        crown.warnings.iter().any(|w| w.contains("would not seat")),
        clearance.share_inside > 0.0,
        "{:?}",
        crown.warnings
    );
}
