//! The Rust metrics reproduce the Python reference on the shared fixture
//! (`tests/data/metrics_fixture/fixture.json`, written by `tests/fixtures/metrics_reference.py`;
//! `models-spec/metrics-v1.md`): every value to 1e−6 relative on the same inputs.

use std::path::Path;

use crownsmith_mesh::TriMesh;
use crownsmith_metrics::{
    AnatomyParams, SurfaceIndex, ToothFrame, anatomy, chamfer, f_score, margin_fit,
    masked_vertices, outer_face_mask, penetration,
};
use serde_json::Value;

fn fixture() -> Value {
    let p =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/metrics_fixture/fixture.json");
    serde_json::from_str(&std::fs::read_to_string(p).expect("fixture.json")).expect("json")
}

fn v3(v: &Value) -> Vec<[f64; 3]> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|r| {
            let r = r.as_array().expect("row");
            [0, 1, 2].map(|k| r[k].as_f64().expect("number"))
        })
        .collect()
}

fn f32s(v: &Value) -> Vec<[f32; 3]> {
    // Every fixture point is a float32 value written exactly, so this cast is lossless.
    v3(v).into_iter().map(|p| p.map(|x| x as f32)).collect()
}

fn num(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

/// Relative difference with an absolute floor of 1e−9 (the fixture's stated tolerance); prints
/// each comparison (`--nocapture`) so the parity figures can be read off.
fn check(what: &str, got: f64, want: f64) -> f64 {
    let err = (got - want).abs() / want.abs().max(1e-300);
    eprintln!("{what}: relative difference {err:.1e}");
    assert!(
        (got - want).abs() <= (1e-6 * want.abs()).max(1e-9),
        "{what}: rust {got} vs python {want}"
    );
    err
}

fn crown(fx: &Value) -> TriMesh {
    let positions = f32s(&fx["crown"]["vertices"]);
    let faces = fx["crown"]["faces"]
        .as_array()
        .expect("faces")
        .iter()
        .map(|f| {
            let f = f.as_array().expect("face");
            [0, 1, 2].map(|k| f[k].as_u64().expect("index") as u32)
        })
        .collect();
    TriMesh { positions, faces }
}

#[test]
fn point_sets_and_margin_fit_match_python() {
    let fx = fixture();
    let e = &fx["expected"];
    let (a, b) = (f32s(&fx["points_a"]), f32s(&fx["points_b"]));
    let c = chamfer(&a, &b).expect("points");
    check("CD-L1", c.l1, num(&e["chamfer_l1_mm"]));
    check("CD-L2", c.l2, num(&e["chamfer_l2_mm2"]));
    check(
        "F@0.1",
        f_score(&a, &b, 0.1).expect("points"),
        num(&e["f_score_0_1"]),
    );
    check(
        "F@0.3",
        f_score(&a, &b, 0.3).expect("points"),
        num(&e["f_score_0_3"]),
    );
    let s = margin_fit(&v3(&fx["rim"]), &v3(&fx["margin"])).expect("polylines");
    let m = &e["margin_fit"];
    check("margin max", s.max, num(&m["max"]));
    check("margin min", s.min, num(&m["min"]));
    check("margin mean", s.mean, num(&m["mean"]));
    check("margin std", s.std, num(&m["std"]));
    check("margin median", s.median, num(&m["median"]));
    assert_eq!(s.count as u64, m["count"].as_u64().expect("count"));
}

#[test]
fn signed_distance_and_penetration_match_python() {
    let fx = fixture();
    let e = &fx["expected"];
    let mesh = crown(&fx);
    let q = v3(&fx["queries"]);
    let surf = SurfaceIndex::new(&mesh, |_| true);
    assert!(surf.is_signed());
    let mut worst = 0.0f64;
    for (name, key, bounded) in [
        ("unbounded", "signed_distance_unbounded_mm", false),
        ("trust", "signed_distance_trust_mm", true),
    ] {
        let want: Vec<f64> = e[key].as_array().expect("sd").iter().map(num).collect();
        assert_eq!(want.len(), q.len());
        for (p, w) in q.iter().zip(&want) {
            let got = if bounded {
                surf.signed_distance(*p)
            } else {
                surf.signed_distance_unbounded(*p)
            };
            worst = worst.max(check(
                &format!("signed distance ({name}) at {p:?}"),
                got,
                *w,
            ));
        }
        let pen = penetration(&q, &surf, bounded).expect("points");
        let pe = &e[if bounded {
            "penetration_trust"
        } else {
            "penetration_unbounded"
        }];
        check(
            "min sd",
            pen.min_signed_distance_mm,
            num(&pe["min_signed_distance_mm"]),
        );
        check(
            "depth",
            pen.penetration_depth_mm,
            num(&pe["penetration_depth_mm"]),
        );
        check(
            "penetrating share",
            pen.penetrating_share,
            num(&pe["penetrating_share"]),
        );
        check(
            "contact share",
            pen.contact_share,
            num(&pe["contact_share"]),
        );
    }
    // A closed box with queries deep inside: the open-scan rule changes some signs.
    let boxm = TriMesh {
        positions: f32s(&fx["box"]["vertices"]),
        faces: fx["box"]["faces"]
            .as_array()
            .expect("faces")
            .iter()
            .map(|f| {
                let f = f.as_array().expect("face");
                [0, 1, 2].map(|k| f[k].as_u64().expect("index") as u32)
            })
            .collect(),
    };
    let bs = SurfaceIndex::new(&boxm, |_| true);
    let bq = v3(&fx["box"]["queries"]);
    let mut changed = 0;
    for (i, p) in bq.iter().enumerate() {
        let u = num(&e["box_signed_distance_unbounded_mm"][i]);
        let t = num(&e["box_signed_distance_trust_mm"][i]);
        worst = worst.max(check("box unbounded", bs.signed_distance_unbounded(*p), u));
        worst = worst.max(check("box trust", bs.signed_distance(*p), t));
        changed += usize::from(u != t);
    }
    assert!(changed > 0, "the fixture must exercise the open-scan rule");
    // An open sheet with a crumpled spot (flipped faces): the fold rule of the open-scan rule.
    let sheet = TriMesh {
        positions: f32s(&fx["folded_sheet"]["vertices"]),
        faces: fx["folded_sheet"]["faces"]
            .as_array()
            .expect("faces")
            .iter()
            .map(|f| {
                let f = f.as_array().expect("face");
                [0, 1, 2].map(|k| f[k].as_u64().expect("index") as u32)
            })
            .collect(),
    };
    let ss = SurfaceIndex::new(&sheet, |_| true);
    let (mut folds, mut trusted_inside) = (0, 0);
    for (i, p) in v3(&fx["folded_sheet"]["queries"]).iter().enumerate() {
        let t = num(&e["folded_sheet_signed_distance_trust_mm"][i]);
        worst = worst.max(check("folded sheet trust", ss.signed_distance(*p), t));
        let c = ss.closest(*p).expect("closest");
        let want = e["folded_sheet_folded"][i].as_bool().expect("bool");
        assert_eq!(ss.folded(&c), want, "fold flag of sheet query {i}");
        folds += usize::from(want);
        trusted_inside += usize::from(t < 0.0);
    }
    assert!(
        folds > 0 && trusted_inside > 0,
        "the fixture must exercise the fold rule"
    );
    // A point cloud (no faces): unsigned distance to the nearest vertex.
    let cloud = SurfaceIndex::new(
        &TriMesh {
            positions: mesh.positions.clone(),
            faces: Vec::new(),
        },
        |_| true,
    );
    assert!(!cloud.is_signed());
    let want: Vec<f64> = e["unsigned_distance_cloud_mm"]
        .as_array()
        .expect("ud")
        .iter()
        .map(num)
        .collect();
    for (p, w) in q.iter().zip(&want) {
        worst = worst.max(check("cloud distance", cloud.signed_distance(*p), *w));
    }
    eprintln!("signed distance: worst relative difference {worst:.2e}");
}

#[test]
fn outer_surface_and_anatomy_match_python() {
    let fx = fixture();
    let e = &fx["expected"];
    let mesh = crown(&fx);
    let die = f32s(&fx["die_points"]);
    let mask = outer_face_mask(&mesh, &die, 1.0);
    let outer = mask.iter().filter(|&&m| m).count() as u64;
    assert_eq!(outer, e["outer_faces"].as_u64().expect("n"));
    assert_eq!(outer, e["outer_faces_by_construction"].as_u64().expect("n"));
    let verts = masked_vertices(&mesh, &mask);
    assert_eq!(verts.len() as u64, e["outer_vertices"].as_u64().expect("n"));
    let fr = &fx["frame"];
    let origin = v3(&Value::Array(vec![fr["origin_mm"].clone()]))[0];
    let rot = v3(&fr["rotation_rows_xyz"]);
    let tf = ToothFrame::from_model_frame(
        origin,
        [rot[0], rot[1], rot[2]],
        fr["fdi"].as_u64().expect("fdi") as u32,
    )
    .expect("fdi");
    let pts: Vec<[f64; 3]> = verts.iter().map(|p| tf.to_tooth(*p)).collect();
    let margin: Vec<[f64; 3]> = v3(&fx["margin"]).iter().map(|p| tf.to_tooth(*p)).collect();
    let a = anatomy(&pts, &margin, &AnatomyParams::default()).expect("points");
    let w = &e["anatomy"];
    check("MD width", a.md_width_mm, num(&w["md_width_mm"]));
    check("BL width", a.bl_width_mm, num(&w["bl_width_mm"]));
    check(
        "height",
        a.occlusal_height_mm,
        num(&w["occlusal_height_mm"]),
    );
    assert_eq!(a.relief_cells as f64, num(&w["relief_cells"]));
    check(
        "relief rms",
        a.relief_rms_mm.expect("cells"),
        num(&w["relief_rms_mm"]),
    );
    check(
        "relief range",
        a.relief_range_mm.expect("cells"),
        num(&w["relief_range_mm"]),
    );
}
