//! Analytic dies under a dome crown: the gap, the rim, the thickness and the block-out against
//! their closed forms; validity before and after an STL round trip.

use super::*;
use crownsmith_metrics::{SurfaceIndex, point_polyline_distance};
use std::collections::HashMap;

/// A surface of revolution about z from a profile `(r, z)` (bottom → top); an end with r = 0
/// becomes a pole. Faces outward.
pub(crate) fn revolve(profile: &[(f64, f64)], n: usize) -> TriMesh {
    let mut positions = Vec::new();
    let mut row_ids: Vec<Vec<u32>> = Vec::new();
    for &(r, z) in profile {
        if r == 0.0 {
            positions.push([0.0, 0.0, z as f32]);
            row_ids.push(vec![(positions.len() - 1) as u32; n]);
        } else {
            let mut row = Vec::new();
            for i in 0..n {
                let t = i as f64 / n as f64 * std::f64::consts::TAU;
                positions.push([(r * t.cos()) as f32, (r * t.sin()) as f32, z as f32]);
                row.push((positions.len() - 1) as u32);
            }
            row_ids.push(row);
        }
    }
    let mut faces = Vec::new();
    for j in 0..profile.len() - 1 {
        for i in 0..n {
            let a = row_ids[j][i];
            let b = row_ids[j][(i + 1) % n];
            let c = row_ids[j + 1][(i + 1) % n];
            let d = row_ids[j + 1][i];
            for f in [[a, b, c], [a, c, d]] {
                if f[0] != f[1] && f[1] != f[2] && f[0] != f[2] {
                    faces.push(f);
                }
            }
        }
    }
    TriMesh { positions, faces }
}

/// Resamples a polyline profile to steps of at most `step` mm.
pub(crate) fn dense(profile: &[(f64, f64)], step: f64) -> Vec<(f64, f64)> {
    let mut out = vec![profile[0]];
    for w in profile.windows(2) {
        let (a, b) = (w[0], w[1]);
        let l = (b.0 - a.0).hypot(b.1 - a.1);
        let k = (l / step).ceil().max(1.0) as usize;
        for s in 1..=k {
            let t = s as f64 / k as f64;
            out.push((a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1)));
        }
    }
    out
}

/// Distance from (r, z) to a profile polyline.
fn profile_distance(p: (f64, f64), profile: &[(f64, f64)]) -> f64 {
    let line: Vec<[f64; 3]> = profile.iter().map(|&(r, z)| [r, z, 0.0]).collect();
    // Open polyline: the closing segment is far away (from the root to the axis) for our dies.
    point_polyline_distance([p.0, p.1, 0.0], &line)
}

const MARGIN_R: f64 = 4.5;

/// Root below the margin, a chamfer to the axial wall (taper ~6°), a rounded occlusal table.
pub(crate) fn die_profile(undercut: bool) -> Vec<(f64, f64)> {
    let mut p = vec![(MARGIN_R, -3.0), (MARGIN_R, 0.0), (3.9, 0.6)];
    if undercut {
        // The wall narrows to a neck at z = 1.6 and widens again above it.
        p.extend([(3.7, 1.6), (3.85, 2.6), (3.7, 3.8)]);
    } else {
        p.extend([(3.75, 2.0), (3.6, 3.8)]);
    }
    p.extend([(3.3, 4.4), (2.5, 4.8), (0.0, 5.0)]);
    p
}

pub(crate) fn crown_profile() -> Vec<(f64, f64)> {
    vec![
        (0.0, -1.0),
        (4.75, -1.0),
        (4.8, 0.0),
        (5.0, 1.0),
        (5.2, 2.0),
        (5.1, 3.0),
        (4.6, 4.5),
        (3.5, 6.0),
        (2.0, 6.8),
        (0.0, 7.2),
    ]
}

pub(crate) fn margin() -> Vec<V3> {
    (0..128)
        .map(|k| {
            let t = k as f64 / 128.0 * std::f64::consts::TAU;
            [MARGIN_R * t.cos(), MARGIN_R * t.sin(), 0.0]
        })
        .collect()
}

fn case(undercut: bool) -> (TriMesh, TriMesh, Vec<(f64, f64)>) {
    let dp = dense(&die_profile(undercut), 0.1);
    let die = revolve(&dp, 160);
    let crown = revolve(&dense(&crown_profile(), 0.2), 128);
    (crown, die, dp)
}

fn cyl(p: V3) -> (f64, f64) {
    (p[0].hypot(p[1]), p[2])
}

#[test]
fn tapered_die_gives_a_valid_solid_with_the_cement_gap_rim_and_thickness() {
    let (crown, die, dp) = case(false);
    let opts = FinishOptions::default();
    let f = finish(&crown, &margin(), &die, &opts).expect("solid");
    let solid = f.solid.expect("report");
    assert!(solid.is_valid(), "{solid:?}");
    let back = stl_round_trip_report(&f.mesh).expect("stl");
    assert!(back.is_valid(), "after STL: {back:?}");
    assert_eq!(back.self_intersections, 0);

    // Rim on the margin both ways.
    let fit = crownsmith_metrics::margin_fit(&f.rim, &margin()).expect("fit");
    assert!(fit.max < 0.02, "rim vs margin {fit:?}");

    // Intaglio vertices above the ramp are the cement gap from the die (analytic profile);
    // below the margin distance the margin gap. Vertices within 0.3 mm of the profile's
    // creases are skipped (a vertex offset at a concave crease is nearer than the gap; at a
    // convex one the relief lifts the faces whose chords cut it, and their ring).
    let creases: Vec<(f64, f64)> = die_profile(false);
    let near_crease = |q: (f64, f64)| creases.iter().any(|c| (q.0 - c.0).hypot(q.1 - c.1) < 0.3);
    let inner = f.intaglio_surface.as_ref().expect("intaglio");
    let mut checked = 0;
    for p in &inner.positions {
        let q = cyl(p.map(f64::from));
        if near_crease(q) {
            continue;
        }
        let d = profile_distance(q, &dp);
        let h = q.1; // the margin is flat at z = 0, up = z.
        // Relief lifts the corners of a face whose chords dip below the gap by the face's
        // largest shortfall, so a vertex may stand up to 0.02 mm over the gap, never under it.
        if h > 0.75 {
            assert!(d > 0.07 && d < 0.1, "gap {d} at {q:?}");
            checked += 1;
        } else if h < 0.45 && h > 0.1 {
            assert!(d > 0.01 && d < 0.04, "margin gap {d} at {q:?}");
        }
    }
    assert!(checked > 500, "{checked} intaglio vertices checked");

    // Thickness outer → intaglio equals the analytic distance to the die minus the gap.
    let idx = SurfaceIndex::new(inner, |_| true);
    let mut worst: f64 = 0.0;
    for p in &f.outer {
        let q = cyl(*p);
        if q.1 < 1.5 || q.1 > 4.0 {
            continue;
        }
        let measured = idx.closest(*p).expect("indexed").distance;
        let analytic = profile_distance(q, &dp) - 0.08;
        worst = worst.max((measured - analytic).abs());
    }
    assert!(worst < 0.02, "thickness error {worst} mm");
}

#[test]
fn undercut_is_blocked_out_along_the_insertion_axis() {
    let (crown, die, dp) = case(true);
    let f = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    assert!(f.solid.expect("report").is_valid());
    assert!(
        f.warnings.iter().any(|w| w.contains("blocked out")),
        "{:?}",
        f.warnings
    );
    // A straight pull along z clears the die: at every intaglio vertex, no die point above it
    // reaches farther from the axis.
    let inner = f.intaglio_surface.as_ref().expect("intaglio");
    let max_r_above = |z: f64| {
        dp.iter()
            .filter(|q| q.1 >= z)
            .map(|q| q.0)
            .fold(0.0f64, f64::max)
    };
    let mut worst = f64::NEG_INFINITY;
    for p in &inner.positions {
        let (r, z) = cyl(p.map(f64::from));
        if r < 3.0 {
            continue; // the occlusal table faces the pull direction
        }
        worst = worst.max(max_r_above(z) - r);
    }
    assert!(worst < 1e-3, "undercut left: {worst} mm");
    // Without block-out the neck would be 0.15 mm deep.
    let neck = cyl(inner
        .positions
        .iter()
        .map(|p| p.map(f64::from))
        .filter(|p| (p[2] - 1.6).abs() < 0.05)
        .min_by(|a, b| cyl(*a).0.total_cmp(&cyl(*b).0))
        .expect("neck vertices"));
    assert!(neck.0 > 3.85, "neck radius {}", neck.0);
}

#[test]
fn outer_shell_is_open_at_the_margin_only() {
    let (crown, die, _) = case(false);
    let f = finish(
        &crown,
        &margin(),
        &die,
        &FinishOptions {
            output: OutputKind::OuterShell,
            ..FinishOptions::default()
        },
    )
    .expect("shell");
    assert_eq!(cut::boundary_loops_strict(&f.mesh).expect("loops").len(), 1);
    assert!(f.intaglio_surface.is_none());
}

#[test]
fn a_die_point_cloud_is_an_error_not_a_bad_solid() {
    let (crown, die, _) = case(false);
    let cloud = TriMesh {
        positions: die.positions.clone(),
        faces: Vec::new(),
    };
    let e = finish(&crown, &margin(), &cloud, &FinishOptions::default()).expect_err("no faces");
    assert!(matches!(e, FinishError::Die(_)), "{e}");
}

#[test]
fn options_out_of_range_name_the_field() {
    let o = FinishOptions {
        cement_gap_mm: -0.1,
        ..FinishOptions::default()
    };
    assert_eq!(o.validate().expect_err("bad").0, "cement_gap_mm");
    let o = FinishOptions {
        insertion_axis: Some([0.0, 0.0, 0.0]),
        ..FinishOptions::default()
    };
    assert_eq!(o.validate().expect_err("bad").0, "insertion_axis");
    let (crown, die, _) = case(false);
    let o = FinishOptions {
        insertion_axis: Some([1.0, 0.0, 0.0]),
        ..FinishOptions::default()
    };
    assert!(finish(&crown, &margin(), &die, &o).is_err());
}

#[test]
fn self_intersection_and_pinched_vertex_are_found() {
    // Two tetrahedra crossing each other.
    let tet = |o: [f32; 3]| TriMesh {
        positions: vec![
            o,
            [o[0] + 1.0, o[1], o[2]],
            [o[0], o[1] + 1.0, o[2]],
            [o[0], o[1], o[2] + 1.0],
        ],
        faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    };
    let a = tet([0.0; 3]);
    let b = tet([0.2, 0.2, 0.2]);
    let mut m = a.clone();
    m.positions.extend(b.positions.iter());
    m.faces.extend(b.faces.iter().map(|f| f.map(|i| i + 4)));
    assert!(check::self_intersections(&m) > 0);
    assert_eq!(check::self_intersections(&a), 0);
    // Two tetrahedra sharing one vertex: a pinched (non-manifold) vertex.
    let mut p = a.clone();
    let c = tet([-1.0, -1.0, -1.0]);
    p.positions.extend(c.positions[..3].iter());
    // c's vertex 3 at (-1,-1,0) moved to a's vertex 0 at the origin: reuse index 0.
    let map = [4u32, 5, 6, 0];
    p.faces
        .extend(c.faces.iter().map(|f| f.map(|i| map[i as usize])));
    assert_eq!(check::non_manifold_vertices(&p), 1);
    assert!(!solid_report(&p).is_valid());
}

/// The restricted search finds exactly the full search's pairs that touch the subset (the
/// re-check after adaptation keeps the unmoved pairs and searches only the moved faces).
#[test]
fn crossing_search_restricted_to_a_subset_agrees_with_the_full_one() {
    // Three crossing tetrahedra in a row: a crosses b, b crosses c, a and c are apart.
    let tet = |o: [f32; 3]| TriMesh {
        positions: vec![
            o,
            [o[0] + 1.0, o[1], o[2]],
            [o[0], o[1] + 1.0, o[2]],
            [o[0], o[1], o[2] + 1.0],
        ],
        faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    };
    let mut m = TriMesh {
        positions: Vec::new(),
        faces: Vec::new(),
    };
    // Crossing rows of three at several places, so the grid has many cells.
    let origins: Vec<[f32; 3]> = (0..6)
        .flat_map(|k| {
            let c = [2.5 * k as f32, 1.5 * (k % 2) as f32, -0.7 * k as f32];
            [0.0f32, 0.2, 0.4].map(|d| [c[0] + d, c[1] + d, c[2] + d])
        })
        .collect();
    for o in origins {
        let t = tet(o);
        let base = m.positions.len() as u32;
        m.positions.extend(t.positions);
        m.faces.extend(t.faces.iter().map(|f| f.map(|i| i + base)));
    }
    let all = check::intersecting_pairs(&m);
    assert!(!all.is_empty());
    let every_third = |f: usize| f % 3 == 1;
    for marked in [0..4usize, 4..8, 8..12, 0..0, 30..40, 0..72] {
        let subset: Vec<bool> = (0..m.faces.len()).map(|f| marked.contains(&f)).collect();
        let got = check::intersecting_pairs_among(&m, Some(&subset));
        let want: Vec<(u32, u32)> = all
            .iter()
            .copied()
            .filter(|&(i, j)| subset[i as usize] || subset[j as usize])
            .collect();
        assert_eq!(got, want, "faces {marked:?}");
    }
    let subset: Vec<bool> = (0..m.faces.len()).map(every_third).collect();
    let want: Vec<(u32, u32)> = all
        .iter()
        .copied()
        .filter(|&(i, j)| subset[i as usize] || subset[j as usize])
        .collect();
    assert_eq!(check::intersecting_pairs_among(&m, Some(&subset)), want);
    assert_eq!(check::intersecting_pairs_among(&m, None), all);
}

/// The intaglio of `die` over the flat margin of [`margin`] with the default gaps (cement gap
/// 0.08 mm from 0.5 mm up, margin gap 0.02 mm), edges of about `edge` mm, volume-keeping
/// untangling, relieved or not; with the margin frame it was built in.
fn intaglio_of(
    die: &TriMesh,
    edge: f64,
    relieve: bool,
) -> (intaglio::Intaglio, margin::MarginFrame) {
    let frame = margin::MarginFrame::new(&margin(), [0.0, 0.0, 1.0]).expect("frame");
    let h = intaglio::die_heights(die, &frame);
    let gap = intaglio::GapProfile {
        cement_gap: 0.08,
        margin_distance: 0.5,
        margin_gap: 0.02,
        spacing: 0.0,
        ramp: 0.2,
    };
    let inner = intaglio::build(
        intaglio::DieView {
            mesh: die,
            h: &h,
            folds: &[],
        },
        &frame,
        &gap,
        edge,
        intaglio::Untangling {
            keep_volume: true,
            relieve,
        },
    )
    .expect("intaglio");
    (inner, frame)
}

#[test]
fn intaglio_stays_above_its_rim_on_a_steep_wall() {
    // A wall rising straight up from the margin, with a row of vertices 18 µm above the line
    // (closer than the cut's snap keeps, on a fine scan): moved sideways by the margin gap,
    // that row would lie below the rim (lifted 0.02 mm along up) and fold the intaglio under
    // the margin face.
    let mut profile = vec![(MARGIN_R, -1.0), (MARGIN_R, -0.04), (MARGIN_R, 0.018)];
    let upper = [
        (MARGIN_R, 0.018),
        (4.3, 2.0),
        (3.6, 3.8),
        (2.5, 4.6),
        (0.0, 4.9),
    ];
    profile.extend(dense(&upper, 0.04).into_iter().skip(1));
    let die = revolve(&profile, 720);
    let (inner, frame) = intaglio_of(&die, 0.05, true);
    let mut on_rim = vec![false; inner.mesh.positions.len()];
    for &v in &inner.rim {
        on_rim[v as usize] = true;
    }
    let heights: Vec<f64> = inner
        .mesh
        .positions
        .iter()
        .map(|p| frame.locate(p.map(f64::from)).h)
        .collect();
    let rim_top = inner
        .rim
        .iter()
        .map(|&v| heights[v as usize])
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((rim_top - 0.02).abs() < 1e-3, "rim at {rim_top} mm");
    let inside: Vec<f64> = (0..heights.len())
        .filter(|&v| !on_rim[v])
        .map(|v| heights[v])
        .collect();
    let lowest = inside.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        lowest > rim_top + 1e-3,
        "an intaglio vertex at {lowest} mm is below the rim ({rim_top} mm)"
    );
    // The near row is there (lifted to about 0.034 mm), so the test sees the case it is for.
    let near = inside.iter().filter(|&&x| x < 0.04).count();
    assert!(
        near > 100,
        "{near} intaglio vertices within 0.04 mm of the margin"
    );
    assert_eq!(inner.crossings_left, 0);
}

#[test]
fn a_fold_of_the_outer_surface_is_smoothed_out_of_the_solid() {
    let (mut crown, die, _) = case(false);
    // One vertex of the crown's wall 2 mm up pulled 0.6 mm sideways, past its neighbours: its
    // faces now cross theirs (as where a sunk crown top was pushed out of the die).
    let v = crown
        .positions
        .iter()
        .position(|p| (f64::from(p[2]) - 2.0).abs() < 0.05 && p[1].abs() < 1e-3 && p[0] > 0.0)
        .expect("a wall vertex at z = 2, angle 0");
    crown.positions[v][1] += 0.6;
    assert!(
        !check::intersecting_pairs(&crown).is_empty(),
        "the folded crown crosses itself"
    );
    let f = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    let solid = f.solid.expect("report");
    assert!(solid.is_valid(), "{solid:?}");
    assert!(f.crossing_pairs.is_empty(), "{:?}", f.crossing_pairs);
    // Only the fold moved: the outer surface elsewhere is where the crown was.
    let idx = SurfaceIndex::new(&revolve(&dense(&crown_profile(), 0.2), 128), |_| true);
    let p = crown.positions[v].map(f64::from);
    for q in &f.outer {
        let far = crate::linalg::norm(crate::linalg::sub(*q, p)) > 2.0 && q[2] > 1.5;
        if far {
            let d = idx.closest(*q).expect("indexed").distance;
            assert!(d < 0.02, "outer vertex {q:?} is {d} mm off the crown");
        }
    }
}

/// A disc of radius 2 mm (z = 0, facing +z) whose centre is a pole of 128 slivers (first ring
/// at 0.03 mm). `crumple`: one first-ring vertex thrown across the pole and 10 µm down, its
/// neighbours 10 µm up, so its faces cross the pole's faces on the other side.
fn pole_disc(crumple: bool) -> TriMesh {
    let n = 128;
    let mut positions = vec![[0.0f32, 0.0, 0.0]];
    let rings = [0.03, 0.4, 0.9, 1.4, 2.0];
    for (j, &r) in rings.iter().enumerate() {
        for i in 0..n {
            let mut t = std::f64::consts::TAU * i as f64 / n as f64;
            let mut z = 0.0;
            if crumple && j == 0 {
                match i {
                    10 => {
                        t += std::f64::consts::PI - 0.5;
                        z = -0.01;
                    }
                    9 | 11 => z = 0.01,
                    _ => {}
                }
            }
            positions.push([(r * t.cos()) as f32, (r * t.sin()) as f32, z as f32]);
        }
    }
    let id = |j: usize, i: usize| (1 + j * n + i % n) as u32;
    let mut faces = Vec::new();
    for i in 0..n {
        faces.push([0, id(0, i), id(0, i + 1)]);
    }
    for j in 0..rings.len() - 1 {
        for i in 0..n {
            faces.push([id(j, i), id(j + 1, i), id(j + 1, i + 1)]);
            faces.push([id(j, i), id(j + 1, i + 1), id(j, i + 1)]);
        }
    }
    TriMesh { positions, faces }
}

/// The boundary loop's positions (µm, sorted) of a mesh with one boundary loop.
fn boundary_points(m: &TriMesh) -> Vec<[i64; 3]> {
    let loops = crownsmith_mesh::topology::boundary_loops(m);
    assert_eq!(loops.len(), 1);
    let mut pts: Vec<[i64; 3]> = loops[0]
        .iter()
        .map(|&v| m.positions[v as usize].map(|x| (f64::from(x) * 1e6).round() as i64))
        .collect();
    pts.sort_unstable();
    pts
}

/// `out` is edge- and vertex-manifold without zero-area faces, and its boundary is `input`'s.
fn assert_manifold_with_the_boundary_of(out: &TriMesh, input: &TriMesh) {
    let report = solid_report(out);
    assert_eq!(report.non_manifold_edges, 0, "{report:?}");
    assert_eq!(report.non_manifold_vertices, 0, "{report:?}");
    assert_eq!(report.degenerate_faces, 0, "{report:?}");
    assert_eq!(
        boundary_points(out),
        boundary_points(input),
        "the boundary moved"
    );
}

#[test]
fn collapsing_a_pole_leaves_a_manifold_disc_with_its_boundary() {
    let mesh = pole_disc(false);
    let focus: Vec<bool> = mesh
        .positions
        .iter()
        .map(|p| f64::from(p[0]).hypot(f64::from(p[1])) < 0.1)
        .collect();
    let out = remesh::collapse_within(&mesh, &focus, 0.2);
    // The pole's 129 vertices (1.5 µm edges) are down to a few.
    let near = out
        .positions
        .iter()
        .filter(|p| f64::from(p[0]).hypot(f64::from(p[1])) < 0.1)
        .count();
    assert!(
        near <= 4,
        "{near} vertices left within 0.1 mm of the pole (129 before)"
    );
    assert_manifold_with_the_boundary_of(&out, &mesh);
    // Outside the focus nothing moved: every vertex beyond 0.1 mm is one of the input's.
    for p in &out.positions {
        if f64::from(p[0]).hypot(f64::from(p[1])) > 0.1 {
            assert!(mesh.positions.contains(p), "{p:?} moved");
        }
    }
}

#[test]
fn a_crumpled_pole_is_collapsed_until_nothing_crosses() {
    let mesh = pole_disc(true);
    let before = check::intersecting_pairs(&mesh).len();
    assert!(before > 0, "the pole's faces cross");
    let (collapsed, now) = intaglio::collapse_folds(&mesh, 0.34, before).expect("fewer crossings");
    assert_eq!(now, 0);
    assert!(check::intersecting_pairs(&collapsed).is_empty());
    assert_manifold_with_the_boundary_of(&collapsed, &mesh);
    assert!(collapsed.faces.len() < mesh.faces.len());
}

/// The smallest and the median clearance from dense samples of `die` (at least `above` mm over the margin) to
/// the intaglio `inner`, mm: the distance to the nearest intaglio point, negative where that
/// point lies behind the sample (against the die's outward face normal: the die stands out
/// through the intaglio). Read die → intaglio, the other way round from the relief's own
/// measure.
fn clearance(
    die: &TriMesh,
    inner: &TriMesh,
    frame: &margin::MarginFrame,
    above: f64,
) -> (f64, f64) {
    let index = SurfaceIndex::new(inner, |_| true);
    let h = intaglio::die_heights(die, frame);
    let keep = |f: usize| die.faces[f].iter().all(|&v| h[v as usize] >= above);
    let mut all: Vec<f64> = crownsmith_mesh::sample::dense_samples(die, 0.03, 4096, keep)
        .iter()
        .filter_map(|s| {
            let t = die.triangle(s.face as usize);
            let n = crate::linalg::cross(
                crate::linalg::sub(t[1], t[0]),
                crate::linalg::sub(t[2], t[0]),
            );
            let c = index.closest(s.point)?;
            let along = crate::linalg::dot(crate::linalg::sub(c.point, s.point), n);
            Some(if along >= 0.0 {
                c.distance
            } else {
                -c.distance
            })
        })
        .collect();
    all.sort_by(f64::total_cmp);
    (all[0], all[all.len() / 2])
}

#[test]
fn relief_keeps_a_sharp_preparation_edge_outside_a_coarse_intaglio() {
    // A flat occlusal table meeting the tapered axial wall at a sharp edge (r 3.6 mm, z 3 mm):
    // an intaglio coarsened to 0.45 mm edges cuts the offset edge with its chords, so the
    // die stands out through its faces although every vertex keeps the cement gap.
    let profile = dense(
        &[(MARGIN_R, -1.0), (MARGIN_R, 0.0), (3.6, 3.0), (0.0, 3.0)],
        0.05,
    );
    let die = revolve(&profile, 600);
    let (plain, frame) = intaglio_of(&die, 0.45, false);
    let (relieved, _) = intaglio_of(&die, 0.45, true);
    // Above the ramp the gap asks for 0.08 mm, QA's bound 0.07 mm.
    let (before, _) = clearance(&die, &plain.mesh, &frame, 0.8);
    let (after, median) = clearance(&die, &relieved.mesh, &frame, 0.8);
    assert!(
        before < 0.06,
        "the coarse intaglio keeps {before:.3} mm: the test needs a chord error to fix"
    );
    assert!(
        after >= 0.07,
        "relieved intaglio: {after:.3} mm (unrelieved {before:.3} mm); relief {:?}",
        relieved.relief
    );
    // Relief opens the gap where it is short, not everywhere: the cement space stays about
    // the gap asked for.
    assert!(
        median < 0.1,
        "median clearance {median:.3} mm after relief (the gap is 0.08 mm)"
    );
    assert_eq!(relieved.crossings_left, 0);
}

/// A crown whose occlusal anatomy (four cusps and the fissures between them, ±0.25 mm) sits
/// only 0.15–0.65 mm over a flat-topped die: thickening must lift it to the 0.5 mm wall on
/// dense samples and keep its anatomy — the outer surface more than 1.5 mm above the margin
/// no rougher than the model's shell there (metrics-v1 §9), within 15 % (2026-12-22: wall 0.496
/// mm, 2.26° against 2.08°). The per-vertex moves thickening made before `finish::push` left the
/// thinnest wall here at 0.131 mm and crumpled such tables into facets.
#[test]
fn thickening_lifts_a_thin_occlusal_table_without_crumpling_it() {
    let die = revolve(&dense(&die_profile(false), 0.1), 160);
    // The crown profile lowered so the occlusal table is about 0.4 mm over the die's top,
    // then cusps: z += 0.25 · cos(4θ) · (r / 3.5) over the table (r < 3.5 mm).
    let mut crown = revolve(&dense(&crown_profile(), 0.2), 128);
    for p in &mut crown.positions {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let r = x.hypot(y);
        let mut z2 = if z > 4.0 {
            z - 1.8 * ((z - 4.0) / 3.2).min(1.0)
        } else {
            z
        };
        if r < 3.5 && z > 4.0 {
            z2 += 0.25 * (4.0 * y.atan2(x)).cos() * (r / 3.5);
        }
        p[2] = z2 as f32;
    }
    let f = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    let solid = f.solid.expect("report");
    assert!(
        solid.is_valid() && solid.self_intersections == 0,
        "{solid:?}"
    );
    let inner = f.intaglio_surface.as_ref().expect("intaglio");
    let idx = SurfaceIndex::new(inner, |_| true);
    // The wall on dense samples of the outer faces wholly above 1 mm.
    let outer = &f.outer_surface;
    let high = |m: &TriMesh, fi: usize, z: f64| {
        m.faces[fi]
            .iter()
            .all(|&v| f64::from(m.positions[v as usize][2]) > z)
    };
    let samples = crownsmith_mesh::sample::dense_samples(outer, 0.1, 64, |fi| high(outer, fi, 1.0));
    assert!(samples.len() > 1000, "{} samples", samples.len());
    let thinnest = samples
        .iter()
        .filter_map(|s| idx.closest(s.point))
        .map(|c| if c.inside { c.distance } else { -c.distance })
        .fold(f64::INFINITY, f64::min);
    eprintln!("thinnest wall {thinnest:.3} mm");
    assert!(thinnest > 0.47, "thinnest wall {thinnest:.3} mm");
    let shell =
        crownsmith_metrics::roughness_deg(&crown, |fi| high(&crown, fi, 1.5)).expect("shell");
    let lifted =
        crownsmith_metrics::roughness_deg(outer, |fi| high(outer, fi, 1.5)).expect("outer");
    eprintln!("roughness above 1.5 mm: outer {lifted:.2}°, shell {shell:.2}°");
    assert!(
        lifted <= 1.15 * shell,
        "outer surface {lifted:.2}° against the shell's {shell:.2}°"
    );
}

/// A solid of the revolved case with one outer vertex near the top of the crown (2 mm off the
/// axis) moved 0.6 mm sideways and 0.3 mm down, as a steep adaptation move can: the faces
/// around it fold over their neighbours. Returns the designed solid, the folded one, the
/// folded vertex and its move.
fn folded_solid() -> (Finished, Finished, usize, V3) {
    let (crown, die, _) = case(false);
    let before = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    let v = (0..before.outer.len())
        .min_by(|&a, &b| {
            let d = |p: V3| (p[0] - 2.0).hypot(p[1]) + (p[2] - 6.0).abs();
            d(before.outer[a]).total_cmp(&d(before.outer[b]))
        })
        .expect("outer vertices");
    let step = [0.6, 0.0, -0.3];
    let mut folded = before.clone();
    let p = folded.outer[v];
    set_outer(
        &mut folded,
        v,
        [p[0] + step[0], p[1] + step[1], p[2] + step[2]],
    );
    (before, folded, v, step)
}

#[test]
fn a_fold_of_an_adaptation_move_is_smoothed_out_keeping_the_move() {
    let (before, mut folded, v, step) = folded_solid();
    let pairs = check::intersecting_pairs(&folded.mesh);
    assert!(
        pairs.len() > before.crossing_pairs.len(),
        "the test move must fold the surface: {} pairs",
        pairs.len()
    );
    assert!(smooth_moves(&mut folded, &before, &pairs, 3, 20, 0.5));
    let after = check::intersecting_pairs(&folded.mesh);
    assert!(
        after.len() <= before.crossing_pairs.len(),
        "{} crossing pairs left (designed {})",
        after.len(),
        before.crossing_pairs.len()
    );
    // The move is spread over the region, not dropped: its sum over the outer vertices
    // stays (Jacobi steps of a mean only move it around, the rim and beyond stay fixed).
    let moved: Vec<V3> = (0..folded.outer.len())
        .map(|u| {
            let (p, q) = (folded.outer[u], before.outer[u]);
            [p[0] - q[0], p[1] - q[1], p[2] - q[2]]
        })
        .collect();
    let sum_x: f64 = moved.iter().map(|d| d[0]).sum();
    assert!(
        sum_x > 0.3 * step[0],
        "sideways move kept {sum_x:.3} of {}",
        step[0]
    );
    let here = moved[v];
    assert!(
        here[0] < 0.5 * step[0],
        "the folded vertex still moves {here:?}"
    );
    // Outer points, outer surface and mesh agree.
    for u in 0..folded.outer.len() {
        assert_eq!(
            folded.outer_surface.positions[u],
            folded.outer[u].map(|x| x as f32)
        );
        assert_eq!(folded.mesh.positions[u], folded.outer_surface.positions[u]);
    }
}

#[test]
fn a_fold_of_an_adaptation_move_is_taken_back_by_its_share() {
    let (before, folded, v, step) = folded_solid();
    let pairs = check::intersecting_pairs(&folded.mesh);
    let mut half = folded.clone();
    assert!(take_back_moves(&mut half, &before, &pairs, 1, 0.5));
    let left = half.outer[v][0] - before.outer[v][0];
    assert!(
        (left - 0.5 * step[0]).abs() < 1e-6,
        "half taken back: {left}"
    );
    let mut all = folded.clone();
    assert!(take_back_moves(&mut all, &before, &pairs, 1, 1.0));
    assert_eq!(all.outer[v], before.outer[v]);
    assert!(check::intersecting_pairs(&all.mesh).len() <= before.crossing_pairs.len());
    // Nothing new crosses in the designed solid: nothing to take back.
    let mut same = before.clone();
    assert!(!take_back_moves(
        &mut same,
        &before,
        &before.crossing_pairs,
        1,
        1.0
    ));
}

/// The outer surface of the revolved case with a zigzag crease in its emergence (every other
/// vertex between 0.05 and 0.6 mm above the margin pushed 0.06 mm out, as the collar's own
/// shortfalls push it) comes out of [`even_emergence`] smoother, with the rim where it was and
/// no vertex under the wall thickening wants there.
/// Crumples the emergence of an outer surface about z: every other vertex between 0.05 mm and
/// `up_to` mm above the margin goes out by 0.06 mm (radially).
fn crumple_band(outer: &mut TriMesh, frame: &margin::MarginFrame, up_to: f64) {
    for (v, p) in outer.positions.iter_mut().enumerate() {
        let hv = frame.locate(p.map(f64::from)).h;
        if v % 2 == 0 && hv > 0.05 && hv < up_to {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            let r = x.hypot(y);
            p[0] = (x + 0.06 * x / r) as f32;
            p[1] = (y + 0.06 * y / r) as f32;
        }
    }
}

#[test]
fn evening_the_emergence_smooths_a_crease_above_the_rim_keeping_rim_and_wall() {
    let (crown, die, _) = case(false);
    let f = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    let frame = margin::MarginFrame::new(&margin(), [0.0, 0.0, 1.0]).expect("frame");
    let inner = f.intaglio_surface.as_ref().expect("intaglio");
    let idx = crownsmith_metrics::SurfaceIndex::new(inner, |_| true);
    let mut outer = f.outer_surface.clone();
    let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &outer.faces {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut rim: Vec<u32> = edges
        .iter()
        .filter(|&(_, &n)| n == 1)
        .flat_map(|(&(a, b), _)| [a, b])
        .collect();
    rim.sort_unstable();
    rim.dedup();
    let h = |p: [f32; 3]| frame.locate(p.map(f64::from)).h;
    crumple_band(&mut outer, &frame, 0.6);
    let band = |m: &TriMesh, fi: usize| {
        m.faces[fi]
            .iter()
            .all(|&v| h(m.positions[v as usize]) < 0.8)
    };
    let creased = outer.clone();
    let before =
        crownsmith_metrics::roughness_deg(&creased, |fi| band(&creased, fi)).expect("band");
    let moved = even_emergence(&mut outer, &rim, &idx, &frame, 0.5);
    let after = crownsmith_metrics::roughness_deg(&outer, |fi| band(&outer, fi)).expect("band");
    eprintln!("emergence roughness {before:.2}° → {after:.2}°, {moved} vertices moved");
    assert!(moved > 0);
    assert!(after < 0.7 * before, "roughness {before:.2}° → {after:.2}°");
    for &v in &rim {
        assert_eq!(outer.positions[v as usize], creased.positions[v as usize]);
    }
    for (p, q) in outer.positions.iter().zip(&creased.positions) {
        if p == q {
            continue;
        }
        let want = 0.5f64.min(0.6 * h(*p).max(0.0));
        if let Some(c) = idx.closest_within(p.map(f64::from), 1.0) {
            let wall = if c.inside { c.distance } else { -c.distance };
            assert!(
                wall >= want - 0.006,
                "wall {wall:.3} mm where {want:.3} is wanted"
            );
        }
    }
}

#[test]
fn the_emergence_strip_replaces_a_crumpled_band_keeping_rim_wall_and_the_surface_above() {
    let (crown, die, _) = case(false);
    let f = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    let frame = margin::MarginFrame::new(&margin(), [0.0, 0.0, 1.0]).expect("frame");
    let inner = f.intaglio_surface.as_ref().expect("intaglio");
    let idx = crownsmith_metrics::SurfaceIndex::new(inner, |_| true);
    let mut mesh = f.outer_surface.clone();
    let rim = cut::boundary_loops_strict(&mesh).expect("loops")[0].clone();
    let h = |p: [f32; 3]| frame.locate(p.map(f64::from)).h;
    crumple_band(&mut mesh, &frame, 0.7);
    let band = |m: &TriMesh, fi: usize| {
        m.faces[fi]
            .iter()
            .all(|&v| h(m.positions[v as usize]) < emergence::STRIP_MM)
    };
    let before = crownsmith_metrics::roughness_deg(&mesh, |fi| band(&mesh, fi)).expect("band");
    let crumpled = trim::Outer {
        mesh: mesh.clone(),
        rim: rim.clone(),
    };
    let (rebuilt, strip) =
        emergence::rebuild(&crumpled, &frame, &idx, 0.5, 1.0).expect("the strip is built");
    let out = &rebuilt.mesh;
    let after = crownsmith_metrics::roughness_deg(out, |fi| band(out, fi)).expect("band");
    eprintln!("band roughness {before:.2}° → {after:.2}°, {strip:?}");
    assert!(after < 0.5 * before, "roughness {before:.2}° → {after:.2}°");
    // The rim keeps its positions, in order, and stays the only opening; every edge is used once
    // each way (the strip continues the surface above).
    assert_eq!(rebuilt.rim.len(), rim.len());
    for (&a, &b) in rebuilt.rim.iter().zip(&rim) {
        assert_eq!(out.positions[a as usize], mesh.positions[b as usize]);
    }
    let loops = cut::boundary_loops_strict(out).expect("loops");
    assert_eq!(loops.len(), 1);
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &out.faces {
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
        }
    }
    assert!(
        directed.values().all(|&n| n == 1),
        "an edge is used twice the same way"
    );
    assert!(solid_report(out).degenerate_faces == 0);
    // The surface above the strip is kept vertex for vertex.
    let kept: std::collections::HashSet<[u32; 3]> =
        out.positions.iter().map(|p| p.map(f32::to_bits)).collect();
    for p in &mesh.positions {
        if h(*p) > emergence::STRIP_MM + 0.05 {
            assert!(kept.contains(&p.map(f32::to_bits)), "vertex at {p:?} lost");
        }
    }
    // The wall the band asks, on the strip's vertices up to three quarters of the way.
    for p in &out.positions {
        let hv = h(*p);
        if hv <= 0.0 || hv > 0.75 * emergence::STRIP_MM {
            continue;
        }
        let want = 0.5f64.min(0.6 * hv);
        let c = idx
            .closest_within(p.map(f64::from), 1.0)
            .expect("near the intaglio");
        let wall = if c.inside { c.distance } else { -c.distance };
        assert!(
            wall >= want - 0.005,
            "wall {wall:.3} mm at h {hv:.2} where {want:.3} is wanted"
        );
    }
}

#[test]
fn the_emergence_strip_stays_within_a_lower_emergence_band() {
    let (crown, die, _) = case(false);
    let f = finish(&crown, &margin(), &die, &FinishOptions::default()).expect("solid");
    let frame = margin::MarginFrame::new(&margin(), [0.0, 0.0, 1.0]).expect("frame");
    let idx = crownsmith_metrics::SurfaceIndex::new(
        f.intaglio_surface.as_ref().expect("intaglio"),
        |_| true,
    );
    let mesh = f.outer_surface.clone();
    let rim = cut::boundary_loops_strict(&mesh).expect("loops")[0].clone();
    let outer = trim::Outer {
        mesh: mesh.clone(),
        rim,
    };
    let (rebuilt, _) = emergence::rebuild(&outer, &frame, &idx, 0.5, 0.4).expect("a 0.4 mm strip");
    // Every vertex of the input above the 0.4 mm band is kept where it was.
    let kept: std::collections::HashSet<[u32; 3]> = rebuilt
        .mesh
        .positions
        .iter()
        .map(|p| p.map(f32::to_bits))
        .collect();
    let h = |p: [f32; 3]| frame.locate(p.map(f64::from)).h;
    let above: Vec<_> = mesh.positions.iter().filter(|p| h(**p) > 0.45).collect();
    assert!(!above.is_empty());
    assert!(above.iter().all(|p| kept.contains(&p.map(f32::to_bits))));
    // A band too low for two rows is left to the trim's blend.
    assert!(emergence::rebuild(&outer, &frame, &idx, 0.5, 0.15).is_err());
}
