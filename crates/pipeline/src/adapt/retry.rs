//! The adaptation stage as the pipeline runs it: one adaptation, the re-check of the moved
//! solid, and what happens when it fails — adapted again without the height fit, then with the
//! cautious reaches, then the first attempt repaired locally where it crossed itself
//! ([`repair_adapted`]), else the crown returned as designed; and the report's "after" figures
//! set to the crown as QA measured it ([`after_as_returned`]). The pipeline (`lib.rs`) decides
//! between the relieved and the unrelieved crown and the proximal-only try.

use crate::adapt::{self, AdaptReport};
use crate::{Local, Options, finish, qa};

/// Adapts the finished crown; the solid is re-checked and, should the deformed one fail a
/// check, adaptation runs again without the height fit, then with the cautious reaches
/// ([`adapt::AdaptOptions::cautious`]); should those fail too, the first attempt is repaired
/// where it crossed itself when `repair` is set and that is in few places
/// ([`repair_adapted`]), and failing that the unadapted solid is kept with a warning (never an
/// invalid solid) and the third value is true. `fdi` (0 = unknown) picks
/// the occlusal reach ([`adapt::AdaptOptions::for_tooth`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn adapt_stage(
    finished: &mut finish::Finished,
    local: &Local,
    axis: [f64; 3],
    around: &adapt::Surroundings,
    options: &Options,
    fdi: u32,
    repair: bool,
) -> (AdaptReport, Vec<String>, bool) {
    let adapt_options = options.adapt.for_tooth(fdi);
    let before = finished.clone();
    let first = adapt_checked(
        finished,
        &before,
        local,
        axis,
        around,
        options,
        &adapt_options,
    );
    let (why, mut report) = match first {
        Ok((r, w)) => return (r, w, false),
        Err(e) => *e,
    };
    let first_failed = repair.then(|| finished.clone());
    // First without the height fit (scaling the anatomy can fold a steep wall), then with
    // the cautious reaches.
    let no_fit = adapt::AdaptOptions {
        fit_height: false,
        ..adapt_options
    };
    let cautious = adapt_options.cautious();
    let mut tried = vec![adapt_options];
    for (fallback, what) in [
        (no_fit, "without the height fit".to_string()),
        (
            cautious,
            format!(
                "with the cautious reaches (occlusal {:.2} mm, proximal {:.2} mm, no height fit)",
                cautious.occlusal_reach_mm, cautious.proximal_reach_mm
            ),
        ),
    ] {
        if tried.contains(&fallback) {
            continue;
        }
        tried.push(fallback);
        *finished = before.clone();
        if let Ok((report, mut warnings)) =
            adapt_checked(finished, &before, local, axis, around, options, &fallback)
        {
            warnings.push(format!(
                "adaptation: the full reach gave an invalid solid ({why}); adapted again {what}"
            ));
            return (report, warnings, false);
        }
    }
    // The first attempt repaired where it crossed itself, when it crossed itself in few places:
    // the moves smoothed around the new crossings, then taken back there, half of them first,
    // then all over more and more rings (the crown stays adapted elsewhere; QA's figures of the
    // returned crown go into the report).
    if let Some(first) = first_failed {
        *finished = first;
        let (_, pairs) = recheck(finished, &before);
        let mut old = before.crossing_pairs.clone();
        old.sort_unstable();
        let new_pairs = pairs
            .iter()
            .filter(|p| old.binary_search(p).is_err())
            .count();
        // Only an adaptation that reached the bite (within 0.05 mm) is worth repairing: one the
        // minimum wall held in the antagonist needs the preparation's room (QA's preparation
        // report), and the crown stays as designed.
        let reached = report
            .occlusal
            .as_ref()
            .is_none_or(|o| o.after_mm >= o.target_mm[0] - 0.05);
        if reached
            && new_pairs <= MAX_REPAIRED_CROSSINGS
            && let Some(done) =
                repair_adapted(finished, &before, local, axis, options, &report, &why)
        {
            return done;
        }
    }
    *finished = before;
    let warnings = vec![format!(
        "adaptation undone: the deformed crown was not a valid solid ({why}); the crown is returned as designed, check its contacts"
    )];
    // The report describes the crown returned, as designed: its contacts are where they were
    // before, and the failed attempt's conflicts (about a shape not returned) are dropped. (The
    // contact areas and closest heights are still the attempt's: not re-measured here.)
    let as_designed = |c: &mut adapt::ContactChange| {
        c.after_mm = c.before_mm;
        c.penetration_after_mm = (-c.before_mm).max(0.0);
        c.met = c.before_mm >= c.target_mm[0] && c.before_mm <= c.target_mm[1];
    };
    if let Some(o) = report.occlusal.as_mut() {
        as_designed(o);
        report.occlusal_class = Some(crownsmith_metrics::OcclusalClass::of(o.after_mm));
    }
    for p in &mut report.proximal {
        as_designed(&mut p.contact);
        p.class = crownsmith_metrics::ProximalClass::of(p.contact.after_mm);
    }
    report.conflicts = vec![format!("undone: {why}")];
    report.max_displacement_mm = 0.0;
    report.moved_area_mm2 = 0.0;
    report.height_scale = None;
    (report, warnings, true)
}

/// The adaptation report's "after" figures set to the crown as returned, as QA measured it (the
/// same metric): a separation pass after adaptation (new crossings of the outer surface moved
/// out to the wall, [`adapt_checked`]) moves outer vertices after the report was measured. A
/// contact that this leaves outside its band gets a conflict (and its warning) saying so. An
/// undone adaptation's report already describes the crown as designed and stays.
pub(crate) fn after_as_returned(report: &mut AdaptReport, qa: &qa::Qa, warnings: &mut Vec<String>) {
    if report.conflicts.iter().any(|c| c.starts_with("undone")) {
        return;
    }
    let mut added = Vec::new();
    let mut set = |what: String, c: &mut adapt::ContactChange, after: f64| {
        if (c.after_mm - after).abs() <= 1e-9 {
            return;
        }
        let was_met = c.met;
        c.after_mm = after;
        c.penetration_after_mm = (-after).max(0.0);
        c.met = after >= c.target_mm[0] && after <= c.target_mm[1];
        if was_met && !c.met {
            added.push(format!(
                "{what} contact {after:.3} mm is outside the target {:.3}…{:.3} mm as returned (the outer surface was moved after adaptation: out of the intaglio, or where the adaptation crossed itself)",
                c.target_mm[0], c.target_mm[1]
            ));
        }
    };
    if let (Some(o), Some(q)) = (report.occlusal.as_mut(), qa.occlusal.as_ref()) {
        set("occlusal".to_string(), o, q.min_signed_distance_mm);
        report.occlusal_class = Some(crownsmith_metrics::OcclusalClass::of(o.after_mm));
    }
    for p in &mut report.proximal {
        if let Some(q) = qa.proximal.iter().find(|q| q.side == p.side) {
            set(
                format!("{:?} proximal", p.side),
                &mut p.contact,
                q.min_signed_distance_mm,
            );
            p.class = crownsmith_metrics::ProximalClass::of(p.contact.after_mm);
        }
    }
    warnings.extend(added.iter().map(|c| format!("adaptation: {c}")));
    report.conflicts.extend(added);
}

/// The most new crossing pairs an adaptation may have for [`repair_adapted`] to try: more
/// means a fold over a whole region (a deep bite pushed into a steep wall), which a local
/// repair only crumples.
const MAX_REPAIRED_CROSSINGS: usize = 32;

/// Repairs an adapted solid `finished` that crossed itself (`why`) locally around its new
/// crossings ([`Repair`], step after step, each re-checked): the adaptation's report and
/// warnings once one gives a valid solid, `None` when none did (`finished` is then the last
/// try: the caller restores it).
fn repair_adapted(
    finished: &mut finish::Finished,
    before: &finish::Finished,
    local: &Local,
    axis: [f64; 3],
    options: &Options,
    report: &AdaptReport,
    why: &str,
) -> Option<(AdaptReport, Vec<String>, bool)> {
    let steps = [
        (Repair::Smooth(20), 3usize),
        (Repair::Smooth(40), 6),
        (Repair::Back(0.5), 1),
        (Repair::Back(0.5), 2),
        (Repair::Back(1.0), 2),
        (Repair::Back(1.0), 4),
        (Repair::Back(1.0), 8),
    ];
    for (repair, rings) in steps {
        let (_, pairs) = recheck(finished, before);
        let moved = match repair {
            Repair::Smooth(n) => finish::smooth_moves(
                finished,
                before,
                &pairs,
                rings,
                n,
                options.finish.min_thickness_mm,
            ),
            Repair::Back(share) => finish::take_back_moves(finished, before, &pairs, rings, share),
        };
        if !moved {
            continue;
        }
        if let Ok((report, mut warnings)) =
            validate_adapted(finished, before, local, axis, options, report.clone())
        {
            let thinned = thinned_share(finished, before, options.finish.min_thickness_mm);
            tracing::debug!(?repair, rings, thinned, "adaptation repaired");
            if thinned > MAX_REPAIR_THINNED {
                // A repair that takes the wall is no repair: the bite needs the preparation's
                // room (QA's preparation report says where), not a thinner crown.
                return None;
            }
            let how = match repair {
                Repair::Smooth(_) => "smoothed",
                Repair::Back(_) => "taken back",
            };
            warnings.push(format!(
                "adaptation: the deformed crown crossed itself ({why}); the moves were {how} there (within {rings} ring{} of those faces)",
                if rings == 1 { "" } else { "s" }
            ));
            return Some((report, warnings, false));
        }
    }
    None
}

/// The largest share of the outer surface's vertices a repaired adaptation may have moved
/// under the minimum wall ([`thinned_share`]).
const MAX_REPAIR_THINNED: f64 = 0.005;

/// The share of the outer vertices of `finished` that lie nearer the intaglio than
/// `min_wall_mm` (less 0.01 mm) and nearer than in `before` by more than 0.01 mm: what its
/// moves since `before` took of the wall. 0 without an intaglio index.
fn thinned_share(finished: &finish::Finished, before: &finish::Finished, min_wall_mm: f64) -> f64 {
    let Some(index) = finished.intaglio_index.as_ref() else {
        return 0.0;
    };
    let n = finished.outer_surface.positions.len();
    if n == 0 || before.outer_surface.positions.len() != n {
        return 0.0;
    }
    let wall = |p: [f32; 3]| {
        index
            .closest_within(p.map(f64::from), min_wall_mm)
            .map_or(f64::INFINITY, |c| c.distance)
    };
    let thinned = (0..n)
        .filter(|&v| {
            let (p, q) = (
                finished.outer_surface.positions[v],
                before.outer_surface.positions[v],
            );
            p != q && {
                let now = wall(p);
                now < min_wall_mm - 0.01 && now < wall(q) - 0.01
            }
        })
        .count();
    thinned as f64 / n as f64
}

/// A local repair of an adaptation that crossed itself, around the new crossings.
#[derive(Clone, Copy, Debug)]
enum Repair {
    /// The moves smoothed by that many steps ([`finish::smooth_moves`]).
    Smooth(usize),
    /// That share of the moves taken back ([`finish::take_back_moves`]).
    Back(f64),
}

/// Why an adapted solid was refused, with the adaptation's report.
type Invalid = (String, AdaptReport);

/// One adaptation of `finished` with `adapt_options` and the re-check of the moved solid:
/// the report and warnings, or why the moved solid is invalid with the report (`finished` is
/// then the moved, invalid one: the caller restores it).
#[allow(clippy::too_many_arguments)]
fn adapt_checked(
    finished: &mut finish::Finished,
    before: &finish::Finished,
    local: &Local,
    axis: [f64; 3],
    around: &adapt::Surroundings,
    options: &Options,
    adapt_options: &adapt::AdaptOptions,
) -> Result<(AdaptReport, Vec<String>), Box<Invalid>> {
    let report = adapt::adapt(
        finished,
        &local.margin,
        axis,
        around,
        options.finish.min_thickness_mm,
        adapt_options,
    );
    validate_adapted(finished, before, local, axis, options, report)
}

/// The re-check of an adapted solid (see [`adapt_checked`]): the report and warnings, or why
/// the moved solid is invalid.
fn validate_adapted(
    finished: &mut finish::Finished,
    before: &finish::Finished,
    local: &Local,
    axis: [f64; 3],
    options: &Options,
    report: AdaptReport,
) -> Result<(AdaptReport, Vec<String>), Box<Invalid>> {
    let warnings: Vec<String> = report
        .conflicts
        .iter()
        .map(|c| format!("adaptation: {c}"))
        .collect();
    if report.max_displacement_mm > 0.0 && finished.solid.is_some() {
        let (check, pairs) = recheck(finished, before);
        // New crossings of the outer surface (a contact moved a wall into the intaglio) get one
        // pass of the finishing's separation before the deformed solid is judged.
        let n_outer = finished.outer_surface.faces.len() as u32;
        let outer = |p: &[(u32, u32)]| {
            p.iter()
                .filter(|(i, j)| *i < n_outer || *j < n_outer)
                .count()
        };
        let (check, pairs) = if outer(&pairs) > outer(&before.crossing_pairs)
            && finish::separate_finished(
                finished,
                &local.margin,
                axis,
                options.finish.min_thickness_mm,
                &pairs,
            ) > 0
        {
            recheck(finished, before)
        } else {
            (check, pairs)
        };
        // Moving vertices keeps the topology; what can break is geometry: degenerate or
        // crossing triangles, the volume's sign. Crossings the designed solid already had (and
        // was allowed to have, see FinishOptions::reject_self_intersections; scanned dies
        // bring thousands into the intaglio) may stay; adaptation must not add any that
        // involve the outer surface, the only part it moves (its faces come first).
        let crossings_ok = check.self_intersections == 0
            || (!options.finish.reject_self_intersections
                && outer(&pairs) <= outer(&before.crossing_pairs));
        let rest_ok = finish::SolidReport {
            self_intersections: 0,
            ..check
        }
        .is_valid();
        if crossings_ok && rest_ok {
            finished.solid = Some(check);
            finished.crossing_pairs = pairs;
        } else {
            return Err(Box::new((check.problem().unwrap_or_default(), report)));
        }
    }
    Ok((report, warnings))
}

/// The solid checks of `finished` after adaptation moved positions of `before`: the topology
/// checks (closed, oriented, manifold, components) carry over; the geometry ones are redone, and
/// crossings are searched again only among faces with a moved vertex (the designed solid's
/// pairs between unmoved faces stand).
fn recheck(
    finished: &finish::Finished,
    before: &finish::Finished,
) -> (finish::SolidReport, Vec<(u32, u32)>) {
    let mut check = before
        .solid
        .unwrap_or_else(|| finish::solid_report(&before.mesh));
    let mesh = &finished.mesh;
    check.volume_mm3 = crownsmith_mesh::topology::signed_volume(mesh);
    check.degenerate_faces = (0..mesh.faces.len())
        .filter(|&fi| {
            let f = mesh.faces[fi];
            f[0] == f[1]
                || f[1] == f[2]
                || f[0] == f[2]
                || finish::check::triangle_area(mesh.triangle(fi))
                    < finish::check::MIN_TRIANGLE_AREA_MM2
        })
        .count();
    // Only faces with a moved vertex can have gained or lost a crossing: the designed
    // solid's pairs between unmoved faces stand, the rest is searched again.
    let moved_vertex: Vec<bool> = mesh
        .positions
        .iter()
        .zip(&before.mesh.positions)
        .map(|(a, b)| a != b)
        .collect();
    let moved: Vec<bool> = mesh
        .faces
        .iter()
        .map(|f| f.iter().any(|&v| moved_vertex[v as usize]))
        .collect();
    let mut pairs: Vec<(u32, u32)> = before
        .crossing_pairs
        .iter()
        .copied()
        .filter(|&(i, j)| !moved[i as usize] && !moved[j as usize])
        .collect();
    pairs.extend(finish::check::intersecting_pairs_among(mesh, Some(&moved)));
    pairs.sort_unstable();
    pairs.dedup();
    check.self_intersections = pairs.len();
    (check, pairs)
}
