//! Margin detection on synthetic dies whose margin is known by construction (`support/`):
//! one test per finish-line style, base closures, rotation, density and noise invariance, the
//! output contract, and the errors on inputs with no margin.

mod support;

use crownsmith_margin::{DetectOptions, MarginDetection, MarginError, detect_margin};
use crownsmith_mesh::TriMesh;
use support::{Base, Params, Rng, Style, build, mean_symmetric_distance};

fn detect(mesh: &TriMesh) -> MarginDetection {
    detect_margin(mesh, None, &DetectOptions::default()).expect("a margin")
}

/// Distance (mm) from `p` to the nearest triangle of `mesh` whose interior (with a 1e-6 margin)
/// `p` projects into; infinity when it projects into none.
fn distance_to_surface(mesh: &TriMesh, p: [f64; 3]) -> f64 {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let mut best = f64::INFINITY;
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| mesh.positions[i as usize].map(f64::from));
        let (u, v, w) = (sub(b, a), sub(c, a), sub(p, a));
        let (uu, uv, vv, wu, wv) = (dot(u, u), dot(u, v), dot(v, v), dot(w, u), dot(w, v));
        let den = uu * vv - uv * uv;
        if den <= 0.0 {
            continue;
        }
        let s = (vv * wu - uv * wv) / den;
        let t = (uu * wv - uv * wu) / den;
        if s < -1e-6 || t < -1e-6 || s + t > 1.0 + 1e-6 {
            continue;
        }
        let q = [
            a[0] + s * u[0] + t * v[0],
            a[1] + s * u[1] + t * v[1],
            a[2] + s * u[2] + t * v[2],
        ];
        best = best.min(dot(sub(p, q), sub(p, q)).sqrt());
    }
    best
}

fn check_style(style: Style, bound_mm: f64) {
    let die = build(&Params::new(style));
    let det = detect(&die.mesh);
    let d = mean_symmetric_distance(&det.points, &die.margin);
    println!(
        "{style:?}: mean symmetric distance {d:.4} mm, confidence {:.2}",
        det.confidence
    );
    assert!(
        d <= bound_mm,
        "{style:?}: {d:.4} mm from the true margin (bound {bound_mm})"
    );
    assert!(
        det.axis[2] > 0.99,
        "{style:?}: axis {:?} is not +z",
        det.axis
    );
}

#[test]
fn chamfer_margin_within_0_06_mm() {
    check_style(Style::Chamfer, 0.06);
}

#[test]
fn shoulder_margin_within_0_06_mm() {
    check_style(Style::Shoulder, 0.06);
}

#[test]
fn rounded_shoulder_margin_within_0_06_mm() {
    check_style(Style::RoundedShoulder, 0.06);
}

#[test]
fn knife_edge_margin_within_0_06_mm() {
    check_style(Style::KnifeEdge, 0.06);
}

#[test]
fn ditched_die_margin_within_0_06_mm() {
    check_style(Style::Ditched, 0.06);
}

#[test]
fn closed_fan_and_stump_bases_give_the_same_margin() {
    for base in [Base::Fan, Base::Stump] {
        let mut p = Params::new(Style::Chamfer);
        p.base = base;
        let die = build(&p);
        let det = detect(&die.mesh);
        let d = mean_symmetric_distance(&det.points, &die.margin);
        println!("{base:?}: {d:.4} mm");
        assert!(d <= 0.05, "{base:?} base: {d:.4} mm from the true margin");
        assert!(det.axis[2] > 0.99, "{base:?}: axis {:?}", det.axis);
    }
}

#[test]
fn flat_sectioned_base_gives_the_same_margin() {
    for style in [Style::Chamfer, Style::Shoulder] {
        let mut p = Params::new(style);
        p.base = Base::FlatSection;
        let die = build(&p);
        let det = detect(&die.mesh);
        let d = mean_symmetric_distance(&det.points, &die.margin);
        println!(
            "{style:?} on a flat sectioned base: {d:.4} mm, axis {:?}",
            det.axis
        );
        assert!(
            d <= 0.06,
            "{style:?}, flat base: {d:.4} mm from the true margin"
        );
        assert!(
            det.axis[2] > 0.99,
            "{style:?}, flat base: axis {:?}",
            det.axis
        );
        // and in another frame
        let (r, t) = support::random_motion(&mut Rng::new(11));
        let moved = support::transform_mesh(&die.mesh, &r, t);
        let det2 = detect(&moved);
        let expected: Vec<[f64; 3]> = die
            .margin
            .iter()
            .map(|&q| support::apply(&r, t, q))
            .collect();
        let d2 = mean_symmetric_distance(&det2.points, &expected);
        println!("{style:?} on a flat sectioned base, rotated: {d2:.4} mm");
        assert!(
            d2 <= 0.06,
            "{style:?}, flat base, rotated: {d2:.4} mm from the true margin"
        );
    }
}

#[test]
fn steep_anterior_scallop_is_followed() {
    // an incisor-sized die (3.2 × 2.6 mm) with a 1.8 mm interproximal scallop (slope up to 1.4)
    for style in [Style::Chamfer, Style::KnifeEdge] {
        let mut p = Params::new(style);
        p.radii = (3.2, 2.6);
        p.scallop = 1.8;
        let die = build(&p);
        let det = detect_margin(&die.mesh, Some(11), &DetectOptions::default()).unwrap();
        let d = mean_symmetric_distance(&det.points, &die.margin);
        println!("{style:?}, steep scallop: {d:.4} mm");
        assert!(
            d <= 0.06,
            "{style:?}, steep scallop: {d:.4} mm from the true margin"
        );
    }
}

#[test]
fn flipped_winding_gives_the_same_loop() {
    let die = build(&Params::new(Style::Chamfer));
    let det = detect(&die.mesh);
    let mut flipped = die.mesh.clone();
    flipped.flip();
    let det2 = detect(&flipped);
    let d = mean_symmetric_distance(&det.points, &det2.points);
    assert!(d <= 1e-6, "flipping the winding moved the loop {d} mm");
}

#[test]
fn output_contract_holds() {
    let die = build(&Params::new(Style::Shoulder));
    let opts = DetectOptions::default();
    let det = detect_margin(&die.mesh, Some(36), &opts).unwrap();
    let n = det.points.len();
    assert!(n >= 16);
    for k in 0..n {
        let (a, b) = (det.points[k], det.points[(k + 1) % n]);
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!(
            d <= opts.point_spacing_mm + 1e-9,
            "gap of {d} mm after point {k}"
        );
        assert!(d > 0.0, "point {k} repeated");
    }
    let l = det.axis.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((l - 1.0).abs() < 1e-9);
    assert!((0.0..=1.0).contains(&det.confidence));
    assert!(
        det.confidence >= 0.7,
        "a clean shoulder gives confidence {}",
        det.confidence
    );
    // counter-clockwise seen from occlusal (+z): positive signed area in the xy plane
    let area: f64 = (0..n)
        .map(|k| {
            let (a, b) = (det.points[k], det.points[(k + 1) % n]);
            a[0] * b[1] - a[1] * b[0]
        })
        .sum();
    assert!(area > 0.0);
    // simple: seen from occlusal the angle around the die's axis (x = y = 0) only grows
    let mut turned = 0.0;
    for k in 0..n {
        let (a, b) = (det.points[k], det.points[(k + 1) % n]);
        let step = (a[0] * b[1] - a[1] * b[0]).atan2(a[0] * b[0] + a[1] * b[1]);
        assert!(step > 0.0, "the loop turns back at point {k} ({step} rad)");
        turned += step;
    }
    assert!(
        (turned - std::f64::consts::TAU).abs() < 1e-6,
        "winds {turned} rad"
    );
    // on the surface: every 7th point within 1 µm of the plane of a triangle it projects into
    for p in det.points.iter().step_by(7) {
        let d = distance_to_surface(&die.mesh, *p);
        assert!(d < 1e-3, "point {p:?} is {d} mm off the die surface");
    }
}

#[test]
fn rotation_moves_the_loop_with_the_die() {
    let mut rng = Rng::new(7);
    for style in [Style::Chamfer, Style::Shoulder] {
        let die = build(&Params::new(style));
        let det = detect(&die.mesh);
        for _ in 0..3 {
            let (r, t) = support::random_motion(&mut rng);
            let moved = support::transform_mesh(&die.mesh, &r, t);
            let det2 = detect(&moved);
            let expected: Vec<[f64; 3]> = det
                .points
                .iter()
                .map(|&p| support::apply(&r, t, p))
                .collect();
            let d = mean_symmetric_distance(&det2.points, &expected);
            println!("{style:?} rotated: {d:.4} mm");
            assert!(
                d <= 0.05,
                "{style:?}: the rotated die's loop is {d:.4} mm from the rotated loop"
            );
            let axis = support::apply(&r, [0.0; 3], det.axis);
            let c: f64 = (0..3).map(|i| axis[i] * det2.axis[i]).sum();
            assert!(c > 0.999, "axis did not rotate with the die ({c})");
        }
    }
}

#[test]
fn subdivision_and_regeneration_do_not_move_the_loop() {
    for style in [Style::Chamfer, Style::Shoulder, Style::KnifeEdge] {
        let die = build(&Params::new(style));
        let det = detect(&die.mesh);
        let fine = support::subdivide(&die.mesh);
        let det_fine = detect(&fine);
        let d = mean_symmetric_distance(&det.points, &det_fine.points);
        println!("{style:?} subdivided: {d:.4} mm between the loops");
        assert!(d <= 0.05, "{style:?}: subdividing moved the loop {d:.4} mm");
        // the same die regenerated twice as dense in both directions
        let mut p = Params::new(style);
        p.columns = 512;
        p.step = 0.05;
        let dense = build(&p);
        let det_dense = detect(&dense.mesh);
        let d = mean_symmetric_distance(&det_dense.points, &dense.margin);
        println!("{style:?} regenerated at 2× density: {d:.4} mm from the truth");
        assert!(d <= 0.05, "{style:?} dense: {d:.4} mm from the true margin");
    }
}

#[test]
fn scanner_noise_keeps_the_loop_within_0_08_mm() {
    let mut rng = Rng::new(3);
    for style in [Style::Chamfer, Style::Shoulder] {
        let die = build(&Params::new(style));
        let noisy = support::add_noise(&die.mesh, 0.015, &mut rng);
        let det = detect(&noisy);
        let d = mean_symmetric_distance(&det.points, &die.margin);
        println!("{style:?} with 0.015 mm noise: {d:.4} mm");
        assert!(d <= 0.08, "{style:?} noisy: {d:.4} mm from the true margin");
    }
}

#[test]
fn flat_plate_is_too_small() {
    let n = 41;
    let positions: Vec<[f32; 3]> = (0..n * n)
        .map(|i| [(i % n) as f32 * 0.25, (i / n) as f32 * 0.25, 0.0])
        .collect();
    let mut faces = Vec::new();
    for y in 0..n - 1 {
        for x in 0..n - 1 {
            let a = (y * n + x) as u32;
            faces.push([a, a + 1, a + n as u32 + 1]);
            faces.push([a, a + n as u32 + 1, a + n as u32]);
        }
    }
    let plate = TriMesh::new(positions, faces).unwrap();
    let err = detect_margin(&plate, None, &DetectOptions::default()).unwrap_err();
    assert!(matches!(err, MarginError::DieTooSmall { .. }), "{err}");
    assert!(err.to_string().contains("mm"));
}

#[test]
fn smooth_sphere_has_no_crest() {
    // a UV sphere of radius 5 mm: convex everywhere alike, no margin
    let (nr, nc) = (80usize, 160usize);
    let mut positions = vec![[0.0f32, 0.0, 5.0]];
    for i in 1..nr {
        let phi = std::f64::consts::PI * i as f64 / nr as f64;
        for k in 0..nc {
            let th = std::f64::consts::TAU * k as f64 / nc as f64;
            positions.push([
                (5.0 * phi.sin() * th.cos()) as f32,
                (5.0 * phi.sin() * th.sin()) as f32,
                (5.0 * phi.cos()) as f32,
            ]);
        }
    }
    positions.push([0.0, 0.0, -5.0]);
    let south = (positions.len() - 1) as u32;
    let mut faces = Vec::new();
    let row = |i: usize| 1 + ((i - 1) * nc) as u32;
    for k in 0..nc as u32 {
        let k1 = (k + 1) % nc as u32;
        faces.push([0, row(1) + k, row(1) + k1]);
        faces.push([row(nr - 1) + k, south, row(nr - 1) + k1]);
    }
    for i in 1..nr - 1 {
        for k in 0..nc as u32 {
            let k1 = (k + 1) % nc as u32;
            let (a, b) = (row(i), row(i + 1));
            faces.push([a + k, b + k, b + k1]);
            faces.push([a + k, b + k1, a + k1]);
        }
    }
    let sphere = TriMesh::new(positions, faces).unwrap();
    match detect_margin(&sphere, None, &DetectOptions::default()) {
        Err(MarginError::NoCrest { detail }) => println!("sphere: {detail}"),
        Err(e) => panic!("sphere: expected NoCrest, got {e}"),
        Ok(d) => panic!(
            "sphere: expected NoCrest, got a loop of {} points, confidence {}",
            d.points.len(),
            d.confidence
        ),
    }
}

#[test]
fn limits_are_enforced() {
    let die = build(&Params::new(Style::Chamfer));
    let opts = DetectOptions {
        max_faces: 1000,
        ..DetectOptions::default()
    };
    assert!(matches!(
        detect_margin(&die.mesh, None, &opts),
        Err(MarginError::TooManyFaces { max: 1000, .. })
    ));
    let bad = DetectOptions {
        row_mm: 0.0,
        ..DetectOptions::default()
    };
    assert!(matches!(
        detect_margin(&die.mesh, None, &bad),
        Err(MarginError::InvalidOption { name: "row_mm", .. })
    ));
    let scaled = TriMesh {
        positions: die
            .mesh
            .positions
            .iter()
            .map(|p| p.map(|x| x * 1000.0))
            .collect(),
        faces: die.mesh.faces.clone(),
    };
    let err = detect_margin(&scaled, None, &DetectOptions::default()).unwrap_err();
    assert!(matches!(err, MarginError::DieTooLarge { .. }), "{err}");
    let tiny = TriMesh::new(
        vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        vec![[0, 1, 2]],
    )
    .unwrap();
    assert!(matches!(
        detect_margin(&tiny, None, &DetectOptions::default()),
        Err(MarginError::TooFewFaces { .. })
    ));
}

/// Timing on a 291k-face die; run in release: `cargo test --release -p crownsmith-margin --test
/// synthetic -- --ignored` (a debug build is several times slower).
#[test]
#[ignore = "timing: run in release with --ignored"]
fn dense_die_of_300k_faces_within_2_s() {
    let mut p = Params::new(Style::Chamfer);
    p.columns = 768;
    p.step = 0.035;
    let die = build(&p);
    let t = std::time::Instant::now();
    let det = detect(&die.mesh);
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let d = mean_symmetric_distance(&det.points, &die.margin);
    println!("{} faces: {ms:.0} ms, {d:.4} mm", die.mesh.faces.len());
    assert!(ms < 2000.0, "{ms:.0} ms for {} faces", die.mesh.faces.len());
    assert!(d <= 0.06);
}
