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
    let height = margin_height(&case.margin, &crown.mesh);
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
    // The folds are measured apart (`folded_min_mm`), the same way.
    let mut fold_values = Vec::new();
    let mut on_folds = 0usize;
    for (q, face) in random_area_samples(die, 6000, 7) {
        if height(q) < 0.02 {
            continue;
        }
        let d = tris
            .iter()
            .map(|t| norm(sub(q, closest_point_on_triangle(q, t[0], t[1], t[2]))))
            .fold(f64::INFINITY, f64::min);
        // Only points near the crown can be inside it.
        let inside = d < 1.0 && winding(q, &tris) > 0.5;
        let value = if inside { -d } else { d };
        if die.faces[face].iter().any(|&v| fold_vertex[v as usize]) {
            on_folds += 1;
            // QA measures the folds on their own faces only (not the rim of faces around
            // them that the reference also leaves out of the main figure).
            if on_fold[face] {
                fold_values.push(value);
            }
            continue;
        }
        values.push(value);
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
    // On the folds, QA's own figure finds the deepest point the reference finds there.
    if let Some(ref_fold_min) = fold_values
        .iter()
        .copied()
        .filter(|v| v.abs() < 1.0)
        .reduce(f64::min)
    {
        let qa_fold_min = clearance.folded_min_mm.expect("folds measured apart");
        eprintln!("folds: QA min {qa_fold_min:.4} mm, reference {ref_fold_min:.4} mm");
        assert!(
            qa_fold_min <= ref_fold_min + 0.02,
            "QA says the folds are at least {qa_fold_min:.4} mm clear, the reference finds {ref_fold_min:.4} mm"
        );
    }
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

/// The margin line's centroid and its plane's unit normal, pointing toward `toward`'s centroid.
fn margin_plane(margin: &[V3], toward: &TriMesh) -> (V3, V3) {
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
    let m = toward.positions.len() as f64;
    let centre = toward.positions.iter().fold([0.0; 3], |s, q| {
        [
            s[0] + f64::from(q[0]) / m,
            s[1] + f64::from(q[1]) / m,
            s[2] + f64::from(q[2]) / m,
        ]
    });
    if dot(normal, sub(centre, c0)) < 0.0 {
        normal = normal.map(|v| -v);
    }
    (c0, normal.map(|v| v / norm(normal)))
}

/// Heights over the nearest margin point along the margin plane's normal toward `crown`, as
/// the die-clearance reference measures them.
fn margin_height<'a>(margin: &'a [V3], crown: &TriMesh) -> impl Fn(V3) -> f64 + 'a {
    let (c0, normal) = margin_plane(margin, crown);
    move |q: V3| {
        let m = margin
            .iter()
            .min_by(|a, b| norm(sub(q, **a)).total_cmp(&norm(sub(q, **b))))
            .copied()
            .unwrap_or(c0);
        dot(sub(q, m), normal)
    }
}

/// QA's preparation report (the room between the die and the antagonist) against exhaustive
/// closest-point search over every antagonist triangle near the die, from every die vertex and
/// random die area samples above the margin: the smallest room agrees, and a die closer to the
/// antagonist than the cement gap + the minimum wall is reported short by what the reference
/// finds, with a warning. Held-out tooth 26 as it is and with the antagonist 1 mm deeper in the
/// bite (the stress set's `deep1`), where the reduction is short.
#[test]
fn preparation_report_agrees_with_a_brute_force_reference() {
    let dir = std::env::var_os("CROWNSMITH_HELDOUT_DIR")
        .map_or_else(|| root().join("generated/heldout-real-v2"), PathBuf::from)
        .join("real-ref1-26");
    let model_dir = root().join("models/default");
    if !dir.join("case.json").is_file() || !model_dir.join("manifest.json").is_file() {
        eprintln!(
            "skipped: {} or models/default is missing (scripts/test.sh writes the held-out set when ../shared/data is present)",
            dir.display()
        );
        return;
    }
    let model = Model::load(&model_dir, &ModelOptions::default()).expect("models/default");
    let p = Pipeline::new(Arc::new(model));
    let case = load_case(&dir, &ReadLimits::default()).expect("case");
    let mut deep = case.clone();
    let (_, normal) = margin_plane(&case.margin, &case.die);
    for p in &mut deep.antagonist.positions {
        *p = [0, 1, 2].map(|k| p[k] - normal[k] as f32);
    }
    let mut shorts = Vec::new();
    for (what, case) in [("as scanned", &case), ("1 mm deeper", &deep)] {
        let crown = p.generate(case, &Options::default()).expect("crown");
        let prep = crown
            .qa
            .as_ref()
            .and_then(|q| q.preparation)
            .expect("preparation report");
        let height = margin_height(&case.margin, &crown.mesh);
        let (lo, hi) = case.die.positions.iter().fold(
            ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
            |(lo, hi), q| {
                (
                    [0, 1, 2].map(|k| lo[k].min(f64::from(q[k]))),
                    [0, 1, 2].map(|k| hi[k].max(f64::from(q[k]))),
                )
            },
        );
        let reach = prep.required_mm + 0.5;
        let tris: Vec<[V3; 3]> = (0..case.antagonist.faces.len())
            .map(|f| case.antagonist.triangle(f))
            .filter(|t| {
                t.iter()
                    .any(|v| (0..3).all(|k| v[k] > lo[k] - reach && v[k] < hi[k] + reach))
            })
            .collect();
        let die = &case.die;
        let points: Vec<V3> = die
            .positions
            .iter()
            .map(|q| q.map(f64::from))
            .chain(
                random_area_samples(die, 4000, 11)
                    .into_iter()
                    .map(|(q, _)| q),
            )
            .filter(|&q| height(q) > 0.02)
            .collect();
        let room = |q: V3| {
            tris.iter()
                .map(|t| norm(sub(q, closest_point_on_triangle(q, t[0], t[1], t[2]))))
                .fold(f64::INFINITY, f64::min)
        };
        let ref_min = points
            .iter()
            .map(|&q| room(q))
            .fold(f64::INFINITY, f64::min);
        eprintln!(
            "{} {what}: QA room {:?} (short {:.3} mm over {:.3} mm², required {:.3}), reference {ref_min:.4} mm over {} points",
            case.case_id,
            prep.min_room_mm,
            prep.deepest_short_mm,
            prep.short_area_mm2,
            prep.required_mm,
            points.len()
        );
        if ref_min < prep.required_mm + 0.25 {
            let q = prep.min_room_mm.expect("a room within reach");
            if q > 0.0 {
                // QA's lattice is at least as dense as the reference's points (every vertex is
                // in both): it finds what the reference finds, and no more than one die edge
                // (0.1 mm) closer.
                assert!(
                    q <= ref_min + 0.01,
                    "QA room {q:.4}, reference {ref_min:.4}"
                );
                assert!(q >= ref_min - 0.1, "QA room {q:.4}, reference {ref_min:.4}");
            } else {
                // The die inside the antagonist (QA's signed room below 0): the reference's
                // unsigned search finds the die crossing the antagonist's surface.
                assert!(ref_min < 0.02, "QA room {q:.4}, reference {ref_min:.4}");
            }
        }
        if ref_min < prep.required_mm - 0.02 {
            assert!(
                prep.deepest_short_mm >= prep.required_mm - ref_min - 0.01,
                "QA short {:.4}, the reference sees {:.4}",
                prep.deepest_short_mm,
                prep.required_mm - ref_min
            );
            assert!(
                crown
                    .warnings
                    .iter()
                    .any(|w| w.contains("the preparation leaves less than")),
                "{:?}",
                crown.warnings
            );
        }
        if ref_min > prep.required_mm + 0.1 {
            assert_eq!(
                prep.deepest_short_mm, 0.0,
                "short where the reference finds room"
            );
        }
        shorts.push(prep.deepest_short_mm);
    }
    assert!(
        shorts[1] > shorts[0] + 0.5,
        "1 mm deeper in the bite should leave the preparation short by most of that: {shorts:?}"
    );
}
