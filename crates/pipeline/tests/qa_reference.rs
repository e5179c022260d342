//! QA against a brute-force reference on dense samples: the die clearance QA reports for a crown
//! (default model, default options; the sample case, and held-out tooth 11 where the generated
//! set is present) is checked against random area samples
//! of the die measured by exhaustive closest-point search over every crown triangle, signed by
//! the generalized winding number of the closed crown solid — no index, no pseudo-normals, no
//! lattice, nothing QA uses. QA must never report a shallower deepest point than the reference
//! finds, and the share of the die inside the material must agree.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crownsmith_mesh::{ReadLimits, TriMesh};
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

/// `n` points uniformly by area on `mesh` with the face each lies on (faces drawn by area,
/// uniform barycentric coordinates; a fixed xorshift stream from `seed`).
fn random_area_samples(mesh: &TriMesh, n: usize, seed: u64) -> Vec<(V3, usize)> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut cum = Vec::with_capacity(mesh.faces.len());
    let mut total = 0.0;
    for f in 0..mesh.faces.len() {
        let t = mesh.triangle(f);
        total += 0.5 * norm(cross(sub(t[1], t[0]), sub(t[2], t[0])));
        cum.push(total);
    }
    (0..n)
        .map(|_| {
            let f = cum
                .partition_point(|&c| c < next() * total)
                .min(cum.len() - 1);
            let (mut u, mut v) = (next(), next());
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            let t = mesh.triangle(f);
            let p = [0, 1, 2].map(|k| t[0][k] + u * (t[1][k] - t[0][k]) + v * (t[2][k] - t[0][k]));
            (p, f)
        })
        .collect()
}

#[test]
fn die_clearance_agrees_with_a_brute_force_reference_on_the_sample_case() {
    check_die_clearance(&root().join("tests/data/sample_case"), &Options::default());
}

/// Held-out tooth 11 (set v2, written by `scripts/test.sh` from `../shared/data`), with the
/// intaglio relieved (the default: next to nothing inside) and without the relief, where the
/// intaglio cuts into the die on a few % of its area, so QA's minimum and share are also
/// checked where they are not zero.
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
    check_die_clearance(&dir, &Options::default());
    let mut unrelieved = Options::default();
    unrelieved.finish.relieve_intaglio = false;
    let share = check_die_clearance(&dir, &unrelieved);
    assert!(
        share > 0.005,
        "without relief the share inside was {share:.4}: the test needs a case that has one"
    );
}

/// Generates the case in `case_dir` with `options` and checks QA's die clearance against the
/// reference; returns QA's share of the die inside the material.
fn check_die_clearance(case_dir: &Path, options: &Options) -> f64 {
    let dir = root().join("models/default");
    if !dir.join("manifest.json").is_file() {
        eprintln!("skipped: models/default is not present");
        return 0.0;
    }
    let model = Model::load(&dir, &ModelOptions::default()).expect("models/default");
    let p = Pipeline::new(Arc::new(model));
    let case = load_case(case_dir, &ReadLimits::default()).expect("case");
    let crown = p.generate(&case, options).expect("crown");
    let qa = crown.qa.expect("qa");
    let clearance = qa.die_clearance.expect("die clearance on a solid");

    // The reference, case frame: the margin plane's normal toward the crown; heights over the
    // nearest margin point (close to QA's margin frame; the test keeps to the die from 0.02 mm
    // above the margin, where both agree on "above").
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
    // Where the die crosses itself (the generated dies' folded poles and seams) it has no
    // inside, and QA leaves that area out (`folded_area_mm2`: faces crossing another and the
    // faces sharing a corner with one): so does the reference, found on its own.
    let die = &case.die;
    let mut crossing = vec![false; die.positions.len()];
    for (a, b) in crownsmith_pipeline::finish::check::intersecting_pairs(die) {
        for f in [a, b] {
            for &v in &die.faces[f as usize] {
                crossing[v as usize] = true;
            }
        }
    }
    let on_fold: Vec<bool> = die
        .faces
        .iter()
        .map(|f| f.iter().any(|&v| crossing[v as usize]))
        .collect();
    let mut fold_vertex = vec![false; die.positions.len()];
    for (f, &on) in die.faces.iter().zip(&on_fold) {
        if on {
            for &v in f {
                fold_vertex[v as usize] = true;
            }
        }
    }
    let mut values = Vec::new();
    let mut on_folds = 0usize;
    for (q, face) in random_area_samples(die, 6000, 7) {
        if height(q) < 0.02 {
            continue;
        }
        if die.faces[face].iter().any(|&v| fold_vertex[v as usize]) {
            on_folds += 1;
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
        "{}: die clearance: QA min {:.4} mm ({:.2} % inside, {} samples at {:.3} mm, {:.2} mm² on folds left out), reference min {:.4} mm ({:.2} % inside, {} samples, {on_folds} near folds left out)",
        case.case_id,
        clearance.min_mm,
        100.0 * clearance.share_inside,
        clearance.count,
        clearance.spacing_mm,
        clearance.folded_area_mm2,
        ref_min,
        100.0 * ref_inside,
        values.len()
    );
    // Both see the folds, or neither does.
    assert_eq!(
        clearance.folded_area_mm2 > 0.0,
        on_folds > 0,
        "QA left out {:.2} mm² of folds, the reference {on_folds} samples",
        clearance.folded_area_mm2
    );
    // QA's lattice is denser than the reference's random samples: it finds the deepest point
    // the reference finds, up to the clearance's change over one lattice step.
    assert!(
        clearance.min_mm <= ref_min + 0.02,
        "QA says the die is at least {:.4} mm clear, the reference finds {ref_min:.4} mm",
        clearance.min_mm
    );
    // The same share of the die inside the material (QA measures from the margin up, the
    // reference from 0.02 mm; QA leaves out only the crop's folds, so it may count a little more).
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
    clearance.share_inside
}
