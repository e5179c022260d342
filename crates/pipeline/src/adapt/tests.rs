//! Analytic adaptation cases: the dome crown of the finish tests under a plane antagonist set too
//! deep, beside a sphere neighbour that overlaps it, and a deliberate thickness conflict.

use super::*;
use crate::finish::tests::{crown_profile, dense, die_profile, margin, revolve};
use crate::finish::{FinishOptions, finish, solid_report};
use crownsmith_mesh::TriMesh;

/// A 24 × 24 mm grid at height `z` whose faces look down (−z), like an upper antagonist.
fn plane_facing_down(z: f64) -> TriMesh {
    let n = 48u32;
    let mut positions = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            positions.push([
                (f64::from(i) * 0.5 - 12.0) as f32,
                (f64::from(j) * 0.5 - 12.0) as f32,
                z as f32,
            ]);
        }
    }
    let id = |i: u32, j: u32| i * (n + 1) + j;
    let mut faces = Vec::new();
    for i in 0..n {
        for j in 0..n {
            faces.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            faces.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
        }
    }
    TriMesh { positions, faces }
}

/// A UV sphere, outward faces.
fn sphere(c: V3, r: f64) -> TriMesh {
    let (nu, nv) = (96usize, 48usize);
    let mut positions = vec![[c[0] as f32, c[1] as f32, (c[2] - r) as f32]];
    for j in 1..nv {
        let th = std::f64::consts::PI * j as f64 / nv as f64;
        for i in 0..nu {
            let ph = std::f64::consts::TAU * i as f64 / nu as f64;
            positions.push([
                (c[0] + r * th.sin() * ph.cos()) as f32,
                (c[1] + r * th.sin() * ph.sin()) as f32,
                (c[2] - r * th.cos()) as f32,
            ]);
        }
    }
    positions.push([c[0] as f32, c[1] as f32, (c[2] + r) as f32]);
    let top = (positions.len() - 1) as u32;
    let ring = |j: usize, i: usize| (1 + (j - 1) * nu + i % nu) as u32;
    let mut faces = Vec::new();
    for i in 0..nu {
        faces.push([0, ring(1, i + 1), ring(1, i)]);
        faces.push([top, ring(nv - 1, i), ring(nv - 1, i + 1)]);
    }
    for j in 1..nv - 1 {
        for i in 0..nu {
            let (a, b, c2, d) = (
                ring(j, i),
                ring(j, i + 1),
                ring(j + 1, i + 1),
                ring(j + 1, i),
            );
            faces.push([a, b, c2]);
            faces.push([a, c2, d]);
        }
    }
    TriMesh { positions, faces }
}

fn solid() -> Finished {
    let die = revolve(&dense(&die_profile(false), 0.1), 160);
    let crown = revolve(&dense(&crown_profile(), 0.2), 128);
    finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid")
}

/// Top of the crown profile, mm.
const TIP: V3 = [0.0, 0.0, 7.2];

fn index(m: &TriMesh) -> SurfaceIndex {
    SurfaceIndex::new(m, |_| true)
}

fn run(f: &mut Finished, s: &Surroundings, min_wall: f64, o: &AdaptOptions) -> AdaptReport {
    adapt(f, &margin(), [0.0, 0.0, 1.0], s, min_wall, o)
}

#[test]
fn a_dome_set_too_deep_under_a_plane_ends_in_the_band_with_only_the_cusp_moved() {
    let mut f = solid();
    let start = f.outer.clone();
    let rim = f.rim.clone();
    let plane_z = TIP[2] - 0.5;
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(plane_z))),
        neighbours: Vec::new(),
    };
    let r = run(&mut f, &s, 0.5, &AdaptOptions::default());
    let o = r.occlusal.expect("occlusal contact");
    assert!((o.before_mm + 0.5).abs() < 0.01, "{o:?}");
    // Analytic check against the plane itself: distance = plane_z − z.
    let min = f
        .outer
        .iter()
        .map(|p| plane_z - p[2])
        .fold(f64::INFINITY, f64::min);
    assert!((0.0..=0.02).contains(&min), "min clearance {min}");
    assert!(o.met && (o.after_mm - min).abs() < 1e-6, "{o:?} vs {min}");
    assert_eq!(r.occlusal_class, Some(OcclusalClass::Planned));
    // Lowered, not flattened: the top is still a point near the axis, the contact patch small.
    let top = f
        .outer
        .iter()
        .copied()
        .max_by(|a, b| a[2].total_cmp(&b[2]))
        .expect("vertices");
    assert!(top[0].hypot(top[1]) < 0.3, "top moved sideways to {top:?}");
    assert!(o.contact_area_mm2 < 0.5, "contact area {o:?}");
    // The cusp keeps its shape where it moved as a whole: within 1 mm of the tip every vertex
    // went down by the tip's move (±0.01 mm), so its relief to the tip is unchanged.
    let tip_move = r.max_displacement_mm;
    for (p, q) in start.iter().zip(&f.outer) {
        if norm(sub(*p, TIP)) < 1.0 {
            assert!((p[2] - q[2] - tip_move).abs() < 0.01, "{p:?} → {q:?}");
        }
    }
    // Away from the cusp (beyond the kernel radius 1.5 + 3·0.51 mm, plus half a millimetre: the
    // faces around the tip that dip under the plane between their corners push from their
    // corners) the anatomy moves < 0.05 mm.
    for (p, q) in start.iter().zip(&f.outer) {
        let moved = norm(sub(*p, *q));
        if norm(sub(*p, TIP)) > 3.6 {
            assert!(moved < 0.05, "{p:?} moved {moved}");
        }
    }
    assert!((r.max_displacement_mm - 0.51).abs() < 0.02, "{r:?}");
    // The rim does not move, and the result is still a valid solid.
    for (a, b) in f.rim.iter().zip(rim.iter()) {
        assert_eq!(a, b);
    }
    let rep = solid_report(&f.mesh);
    assert!(rep.is_valid(), "{rep:?}");
    assert!(r.conflicts.is_empty(), "{:?}", r.conflicts);
}

#[test]
fn an_overlapping_sphere_neighbour_ends_in_the_proximal_band() {
    let mut f = solid();
    let start = f.outer.clone();
    // Crown radius 5.1 mm at z = 3 (the occlusal half, where contacts are): the sphere
    // overlaps it by about 0.8 mm on +x.
    let (c, rad) = ([5.1 + 3.0 - 0.8, 0.0, 3.0], 3.0);
    let s = Surroundings {
        antagonist: None,
        neighbours: vec![(Side::PositiveX, index(&sphere(c, rad)))],
    };
    let r = run(&mut f, &s, 0.5, &AdaptOptions::default());
    let p = r.proximal.first().expect("one proximal contact");
    assert!(p.contact.before_mm < -0.7, "{p:?}");
    assert!(p.contact.met && p.class == ProximalClass::Optimal, "{p:?}");
    // Against the analytic sphere (its facets lie within 0.01 mm of it).
    let min = f
        .outer
        .iter()
        .filter(|q| q[0] > 0.0)
        .map(|q| norm(sub(*q, c)) - rad)
        .fold(f64::INFINITY, f64::min);
    assert!((-0.03..=0.01).contains(&min), "sphere clearance {min}");
    // The −x side, far from the neighbour, does not move.
    for (a, b) in start.iter().zip(&f.outer) {
        if a[0] < -1.0 {
            assert_eq!(a, b);
        }
    }
    assert!(solid_report(&f.mesh).is_valid());
}

#[test]
fn an_open_contact_within_reach_is_closed_and_a_far_one_is_reported() {
    let mut f = solid();
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(TIP[2] + 0.2))),
        neighbours: Vec::new(),
    };
    let r = run(&mut f, &s, 0.5, &AdaptOptions::default());
    let o = r.occlusal.expect("occlusal");
    assert!((o.before_mm - 0.2).abs() < 0.01 && o.met, "{o:?}");
    // Raised by scaling its height (the default), the rim kept.
    assert!(r.height_scale.is_some_and(|s| s > 1.0), "{r:?}");
    let mut f = solid();
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(TIP[2] + 0.2))),
        neighbours: Vec::new(),
    };
    let r = run(&mut f, &s, 0.5, &AdaptOptions::default().cautious());
    let o = r.occlusal.expect("occlusal");
    assert!(o.met && r.height_scale.is_none(), "a bump instead: {o:?}");
    // A gap wider than the reach (beyond the band) stays as it is, reported.
    let far = AdaptOptions::default().occlusal_reach_mm + 0.3;
    let mut f = solid();
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(TIP[2] + far))),
        neighbours: Vec::new(),
    };
    let r = run(&mut f, &s, 0.5, &AdaptOptions::default());
    let o = r.occlusal.expect("occlusal");
    assert!(!o.met && (o.after_mm - far).abs() < 0.01, "{o:?}");
    assert!(r.conflicts.iter().any(|c| c.contains("reach")), "{r:?}");
    assert_eq!(r.max_displacement_mm, 0.0);
}

#[test]
fn an_open_anterior_bite_is_reported_not_raised() {
    assert!(is_anterior(11) && is_anterior(43) && !is_anterior(14) && !is_anterior(0));
    let o = AdaptOptions::default();
    assert_eq!(o.for_tooth(36), o);
    assert_eq!(o.for_tooth(0), o);
    assert_eq!(
        o.for_tooth(21).occlusal_reach_mm,
        o.anterior_occlusal_reach_mm
    );
    // The 0.2 mm open contact a molar gets raised into stays open on an incisor, reported.
    let mut f = solid();
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(TIP[2] + 0.2))),
        neighbours: Vec::new(),
    };
    let r = run(&mut f, &s, 0.5, &o.for_tooth(11));
    let c = r.occlusal.expect("occlusal");
    assert!(!c.met && (c.after_mm - 0.2).abs() < 0.01, "{c:?}");
    assert!(
        r.height_scale.is_none() && r.max_displacement_mm == 0.0,
        "{r:?}"
    );
    assert!(
        r.conflicts
            .iter()
            .any(|c| c.contains("incisors and canines")),
        "{r:?}"
    );
    // An explicit anterior reach raises it again.
    let mut f = solid();
    let raised = AdaptOptions {
        anterior_occlusal_reach_mm: 0.5,
        ..o
    };
    let r = run(&mut f, &s, 0.5, &raised.for_tooth(11));
    assert!(r.occlusal.is_some_and(|c| c.met), "{r:?}");
}

#[test]
fn a_thickness_conflict_follows_the_policy() {
    // Lithium disilicate needs 1.0 mm; the die top (5.0) + cement gap leaves the intaglio at
    // ≈ 5.08, so a plane at 5.9 cannot be reached with a 1 mm wall.
    let plane_z = 5.9;
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(plane_z))),
        neighbours: Vec::new(),
    };
    let min_wall = Material::LithiumDisilicate.min_thickness_mm();
    // 1.3 mm deep: beyond the default 1 mm limit, so allow 2 mm here.
    let keep_opts = AdaptOptions {
        max_move_mm: 2.0,
        ..AdaptOptions::default()
    };
    let mut f = solid();
    let keep = run(&mut f, &s, min_wall, &keep_opts);
    let o = keep.occlusal.expect("occlusal");
    assert!(!o.met && o.after_mm < 0.0, "{o:?}");
    assert!(keep.thickness_limited_vertices > 0, "{keep:?}");
    assert!(
        keep.min_thickness_moved_mm.expect("moved") >= min_wall - 0.01,
        "{keep:?}"
    );
    assert!(
        keep.conflicts.iter().any(|c| c.contains("keep-thickness")),
        "{:?}",
        keep.conflicts
    );
    assert!(solid_report(&f.mesh).is_valid());

    let mut f = solid();
    let opts = AdaptOptions {
        policy: ConflictPolicy::KeepContact,
        ..keep_opts
    };
    let contact = run(&mut f, &s, min_wall, &opts);
    let o = contact.occlusal.expect("occlusal");
    assert!(o.met, "{o:?}");
    assert!(contact.thin_vertices > 0, "{contact:?}");
    let t = contact.min_thickness_moved_mm.expect("moved");
    assert!((HARD_FLOOR_MM - 0.01..min_wall).contains(&t), "{t}");
    assert!(
        contact.conflicts.iter().any(|c| c.contains("keep-contact")),
        "{:?}",
        contact.conflicts
    );
    assert!(solid_report(&f.mesh).is_valid());
}

#[test]
fn materials_and_options_are_checked() {
    assert_eq!(Material::parse("emax"), Ok(Material::LithiumDisilicate));
    assert_eq!(
        Material::parse("PMMA").map(Material::min_thickness_mm),
        Ok(1.0)
    );
    assert!(Material::parse("gold").unwrap_err().contains("zirconia"));
    let bad = AdaptOptions {
        occlusal_max_mm: 0.0,
        ..AdaptOptions::default()
    };
    assert_eq!(bad.validate().unwrap_err().0, "occlusal_max_mm");
    let bad = AdaptOptions {
        proximal_reach_mm: f64::NAN,
        ..AdaptOptions::default()
    };
    assert_eq!(bad.validate().unwrap_err().0, "proximal_reach_mm");
    let bad = AdaptOptions {
        anterior_occlusal_reach_mm: -0.1,
        ..AdaptOptions::default()
    };
    let (field, why) = bad.validate().unwrap_err();
    assert_eq!(field, "anterior_occlusal_reach_mm");
    assert!(why.contains("0–2"), "{why}");
    assert!(AdaptOptions::default().validate().is_ok());
}

#[test]
fn finishing_is_deterministic() {
    let (a, b) = (solid(), solid());
    assert_eq!(a.mesh.positions, b.mesh.positions);
    assert_eq!(a.mesh.faces, b.mesh.faces);
}

#[test]
fn an_overlap_deeper_than_the_limit_is_left_as_designed_and_reported() {
    let mut f = solid();
    let start = f.outer.clone();
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(TIP[2] - 1.4))),
        neighbours: Vec::new(),
    };
    let no_fit = AdaptOptions {
        fit_height: false,
        max_move_mm: 1.0,
        ..AdaptOptions::default()
    };
    let r = run(&mut f, &s, 0.5, &no_fit);
    assert_eq!(r.max_displacement_mm, 0.0);
    assert_eq!(start, f.outer);
    assert!(r.height_scale.is_none());
    assert!(
        r.conflicts.iter().any(|c| c.contains("adaptation limit")),
        "{:?}",
        r.conflicts
    );
}

/// The same crown 1.4 mm too deep with a 1 mm move limit, the height fit on (the default): its anatomy is scaled
/// in height about the margin, then adapted — it ends in the occlusal band, the scale is
/// reported, and the rim (lowest vertices) does not move.
#[test]
fn a_crown_too_tall_for_the_bite_is_scaled_in_height_then_ends_in_the_band() {
    let mut f = solid();
    let start = f.outer.clone();
    let s = Surroundings {
        antagonist: Some(index(&plane_facing_down(TIP[2] - 1.4))),
        neighbours: Vec::new(),
    };
    let one_mm = AdaptOptions {
        max_move_mm: 1.0,
        ..AdaptOptions::default()
    };
    let r = run(&mut f, &s, 0.5, &one_mm);
    let scale = r.height_scale.expect("height fitted");
    assert!((0.6..1.0).contains(&scale), "{scale}");
    let o = r.occlusal.expect("occlusal contact");
    assert!(o.met, "{o:?} {:?}", r.conflicts);
    assert!(
        o.before_mm < -1.3,
        "the report keeps the contact as predicted: {o:?}"
    );
    let z_min = start.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    for (a, b) in start.iter().zip(&f.outer) {
        if a[2] <= z_min + 1e-6 {
            assert_eq!(a, b, "a rim vertex moved");
        }
    }
    assert!(
        r.max_displacement_mm < 1.4 + 0.5,
        "{}",
        r.max_displacement_mm
    );
}
