//! Stage 6, finish (model-frame mm: origin at the margin centroid, z toward the antagonist):
//! turn the reconstructed outer surface into a crown a lab can mill — one closed solid.
//!
//! 1. **Trim** ([`trim`]): the outer surface is cut exactly along the margin line (its
//!    intersection with the band swept by the line's outward normals), the occlusal side kept,
//!    and a band above the rim (default 1 mm) blended so the rim lies on the line; the line's
//!    corners are inserted into the rim ([`rim`]), so no rim edge cuts a corner over the die.
//! 2. **Intaglio** ([`intaglio`]): the die above the margin, cut the same way, coarsened to
//!    about the outer surface's edge length, offset along its angle-weighted normals by the gap
//!    profile (margin gap up to the margin distance, then the cement gap + spacing; the rim
//!    and the vertices within 0.1 mm above it also rise along "up" by a share of the margin
//!    gap, so none lies below the rim), undercuts
//!    blocked out along the insertion axis, folds inherited from the die smoothed out
//!    (`intaglio::untangle`), a lip of the die outside the line within 0.15 mm above it trimmed
//!    (`intaglio::trim_lip`), faces turned toward the die. Without an insertion axis in the
//!    options, the one with the least undercut of the die within 30° of the margin plane's
//!    normal is used (`axis`).
//! 3. **Thicken**: a collar of vertices 0.1 mm above the rim first (`collar`), then the outer
//!    surface is lifted where dense samples of it are nearer than the minimum wall to the
//!    intaglio: the shortfalls source one smooth displacement field applied along smoothed
//!    directions (`thicken`, [`push`]), so the anatomy moves as a whole instead of vertex by
//!    vertex (which crumpled it into facets); then the first 0.8 mm above the rim (at most the
//!    emergence band) is rebuilt
//!    as a structured strip of Hermite profiles from the rim to the surface above, bowed out
//!    where the band's wall asks (`emergence`), and evened (`even_emergence`).
//! 4. **Stitch** ([`stitch`]): one strip joins the two rims by their parameter along the
//!    margin line (the margin face, as wide as the margin gap).
//! 5. **Check** ([`check`]): closed, edge- and vertex-manifold, outward, one component, no
//!    degenerate triangles, no coincident vertices — otherwise a [`FinishError`], never a
//!    silent bad solid. Crossing triangles are counted; where outer faces cross the intaglio,
//!    they are first moved out to the wall (`separate`, also run by adaptation before it
//!    judges a deformed solid), folds of the outer surface itself are smoothed out
//!    (`intaglio::untangle` on the outer surface, kept when it removes crossings), crossings
//!    left at the margin met by opening the margin's wedge (`open_wedge`, the folds it makes
//!    smoothed out, kept likewise), and
//!    the solid checked again; what crossings remain give a
//!    warning (and the count in QA) rather than an error by default, see
//!    [`FinishOptions::reject_self_intersections`].
//!
//! Steps 1 and 2 run side by side (the intaglio only needs the outer surface's edge length);
//! the intaglio's distance index is built once and kept in [`Finished`] for adaptation and QA.
//!
//! # Limitations
//! Undercut block-out works in cylindrical coordinates about the insertion axis through the
//! margin centroid (walls facing the axis direction are left as they are), which suits dies
//! that are star-shaped around that axis, as preparations are. The intaglio is only coarsened
//! (edge collapses), not refined, so a die scan coarser than the outer surface keeps its
//! resolution.

pub(crate) mod axis;
pub mod check;
mod collar;
mod cut;
mod emergence;
mod intaglio;
pub(crate) mod margin;
mod push;
mod relief;
mod remesh;
mod rim;
mod stitch;
mod tent;
mod trim;

use std::collections::HashMap;

use crownsmith_mesh::TriMesh;
use serde::{Deserialize, Serialize};

use crate::linalg::{V3, norm, scale};
pub use check::{SolidReport, solid_report, stl_round_trip_report};
pub(crate) use intaglio::DIE_NEAR_MM;

/// Median edge length of `mesh`, mm.
pub(crate) fn median_edge_of(mesh: &TriMesh) -> f64 {
    intaglio::median_edge(mesh)
}

/// What the finish stage returns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum OutputKind {
    /// One closed solid: outer anatomy + intaglio (default).
    #[default]
    Solid,
    /// Only the outer anatomy trimmed at the margin (open at the margin), for CAD systems that
    /// build their own intaglio.
    OuterShell,
}

/// Finish settings (CAD-style cement gap, margin distance, margin gap, spacing), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FinishOptions {
    /// Intaglio offset from the die above the margin distance, mm (default 0.08, thesis ch. 3).
    pub cement_gap_mm: f64,
    /// Height above the margin where the cement gap starts, mm (default 0.5).
    pub margin_distance_mm: f64,
    /// Offset from the die below the margin distance, mm (default 0.02).
    pub margin_gap_mm: f64,
    /// Extra spacing added to the cement gap, mm (default 0).
    pub spacing_mm: f64,
    /// Insertion axis (any length; normalised): [`finish`] reads it in the model frame,
    /// [`crate::Pipeline::generate`] takes it in the case (scanner) frame and converts it.
    /// `None` = chosen from the die: the model frame's z (the margin plane's normal toward the
    /// antagonist) unless the die above the margin is undercut along it, then the direction
    /// within 30° of it with the least undercut (kept only when its solid has no more crossing
    /// triangles than the normal's; a warning names the tilt). Must be within 72° of that
    /// normal.
    pub insertion_axis: Option<V3>,
    /// Height of the emergence band blended onto the margin, mm (default 1.0); its first 0.8 mm
    /// at most are rebuilt as a designed strip after thickening (none below 0.2 mm).
    pub emergence_band_mm: f64,
    /// Minimum wall the outer surface is pushed out to over the intaglio, mm (default 0.5; 0
    /// turns it off). Within the emergence band it tapers to 0 at the rim (0.6 mm per mm of
    /// height), so the margin stays on the line.
    pub min_thickness_mm: f64,
    /// Refuse a solid whose triangles cross each other ([`FinishError::InvalidSolid`]) instead
    /// of returning it with a warning and the count in QA (default false: folds the intaglio
    /// inherits from a die scan are smoothed out, but where the predicted outer surface runs
    /// through the die, thickening stops short of folding it and the outer surface still
    /// crosses the intaglio).
    pub reject_self_intersections: bool,
    /// Relieve the intaglio between its vertices where dense samples of it come closer to the
    /// die than the gap profile (default true; chord error at sharp edges of the preparation,
    /// smoothing of the die's folds). When the relieved solid has crossing triangles, finishing
    /// falls back to the unrelieved intaglio ([`Finished::relieved`] says which was kept).
    #[serde(default = "relieve_by_default")]
    pub relieve_intaglio: bool,
    /// Solid (default) or outer shell.
    pub output: OutputKind,
}

fn relieve_by_default() -> bool {
    true
}

impl Default for FinishOptions {
    fn default() -> Self {
        FinishOptions {
            cement_gap_mm: 0.08,
            margin_distance_mm: 0.5,
            margin_gap_mm: 0.02,
            spacing_mm: 0.0,
            insertion_axis: None,
            emergence_band_mm: 1.0,
            min_thickness_mm: 0.5,
            reject_self_intersections: false,
            relieve_intaglio: true,
            output: OutputKind::Solid,
        }
    }
}

impl FinishOptions {
    /// Checks ranges; the error names the field.
    ///
    /// # Errors
    /// `(field, reason)` for a value outside its range.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let range = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((name, format!("{v} mm is not in {lo}–{hi} mm")))
            }
        };
        range("cement_gap_mm", self.cement_gap_mm, 0.0, 0.5)?;
        range("margin_distance_mm", self.margin_distance_mm, 0.0, 3.0)?;
        range("margin_gap_mm", self.margin_gap_mm, 0.005, 0.5)?;
        range("spacing_mm", self.spacing_mm, 0.0, 0.5)?;
        range("emergence_band_mm", self.emergence_band_mm, 0.1, 5.0)?;
        range("min_thickness_mm", self.min_thickness_mm, 0.0, 3.0)?;
        if let Some(a) = self.insertion_axis {
            let l = norm(a);
            if !(l.is_finite() && l > 1e-6) {
                return Err(("insertion_axis", format!("{a:?} is not a direction")));
            }
        }
        Ok(())
    }
}

/// Why a crown solid could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FinishError {
    /// The margin line is unusable.
    #[error("margin line: {0}")]
    Margin(String),
    /// The outer surface could not be trimmed along the margin.
    #[error("outer surface: {0}")]
    Outer(String),
    /// The die could not give an intaglio.
    #[error("die: {0}")]
    Die(String),
    /// The rims could not be joined.
    #[error("stitching the margin: {0}")]
    Stitch(String),
    /// The assembled solid failed a validity check.
    #[error("the crown solid is invalid: {0}")]
    InvalidSolid(String),
}

/// The finished crown and what QA needs from finishing.
#[derive(Debug, Clone)]
pub struct Finished {
    /// The crown, model-frame mm: a closed solid (or the open outer shell when asked for).
    pub mesh: TriMesh,
    /// The rim (outer surface's edge on the margin line), model-frame mm, ordered.
    pub rim: Vec<V3>,
    /// Vertices of the outer surface, model-frame mm.
    pub outer: Vec<V3>,
    /// The outer surface (outward faces), model-frame mm.
    pub outer_surface: TriMesh,
    /// The intaglio surface (faces toward the die), model-frame mm; `None` for an outer shell.
    pub intaglio_surface: Option<TriMesh>,
    /// [`Finished::intaglio_surface`] indexed for distance queries (built once: thickening,
    /// adaptation's wall and QA's thickness all measure against it; adaptation moves only the
    /// outer surface). `None` for an outer shell.
    pub intaglio_index: Option<std::sync::Arc<crownsmith_metrics::SurfaceIndex>>,
    /// The die crop's faces from 1 mm below the margin up ([`DIE_NEAR_MM`]: what an intaglio
    /// vertex can be nearest to) on a grid for QA's intaglio-to-die gap; built beside the
    /// intaglio, on the core the outer trim leaves idle. `None` for an outer shell or a
    /// point-cloud die.
    pub die_index: Option<std::sync::Arc<crownsmith_metrics::NearIndex>>,
    /// Per die vertex: on a fold of the die above the margin ([`intaglio::die_folds`]: a
    /// face crossing another, or next to one), where clearance is neither relieved nor
    /// measured. Empty for an outer shell or a point-cloud die.
    pub die_folds: std::sync::Arc<Vec<bool>>,
    /// Validity of [`Finished::mesh`] (`None` for an outer shell).
    pub solid: Option<SolidReport>,
    /// The crossing face pairs of [`Finished::mesh`] counted in [`Finished::solid`] (indices
    /// into its faces, `(lower, higher)`, sorted; empty for an outer shell).
    pub crossing_pairs: Vec<(u32, u32)>,
    /// Findings for the user.
    pub warnings: Vec<String>,
    /// The intaglio was relieved between its vertices ([`FinishOptions::relieve_intaglio`]).
    pub relieved: bool,
    /// Roughness of the model's outer shell as trimmed at the margin, before thickening,
    /// separation and adaptation (metrics-v1 §9, degrees): what QA compares the returned outer
    /// surface with. `None` for too small a shell.
    pub shell_roughness_deg: Option<f64>,
    /// The insertion axis used, model frame (unit): the options' or, when they give none,
    /// the direction with the least undercut of the die above the margin within 30° of the
    /// margin plane's normal (z for an outer shell or when the normal has next to none).
    pub axis: V3,
}

/// Finishes the marching-cubes surface `surface` (model-frame mm) against the resampled margin
/// `margin` and the die crop `die` (both model-frame mm).
///
/// # Errors
/// [`FinishError`] when any step fails or the solid is not valid.
pub fn finish(
    surface: &TriMesh,
    margin: &[V3],
    die: &TriMesh,
    options: &FinishOptions,
) -> Result<Finished, FinishError> {
    let chosen = match options.insertion_axis {
        Some(a) => (scale(a, 1.0 / norm(a)), None),
        None if options.output == OutputKind::Solid && !die.faces.is_empty() => {
            let normal = margin::MarginFrame::new(margin, [0.0, 0.0, 1.0])
                .ok_or_else(|| FinishError::Margin("fewer than 3 distinct points".into()))?;
            let c = {
                let _g = tracing::info_span!("insertion_axis").entered();
                axis::choose(die, &normal)
            };
            (c.axis, (c.tilt_deg > 0.0).then_some(c))
        }
        None => ([0.0, 0.0, 1.0], None),
    };
    let die = DieCrop {
        mesh: die,
        folds: std::sync::OnceLock::new(),
    };
    let die = &die;
    let Some(c) = chosen.1 else {
        return finish_along(surface, margin, die, options, chosen.0, Vec::new());
    };
    // A tilted axis clears the die's undercut, but the outer surface was predicted about the
    // margin plane's normal: where finishing along the tilted axis leaves crossing triangles,
    // the normal is tried too and the solid with fewer crossing pairs kept.
    let note = format!(
        "insertion axis tilted {:.0}° from the margin plane's normal: the die above the margin has {:.1} mm² of undercut along the normal, {:.1} mm² along the axis chosen (set the insertion axis to choose another)",
        c.tilt_deg, c.undercut_normal_mm2, c.undercut_mm2
    );
    fewer_crossings_of(
        finish_along(surface, margin, die, options, c.axis, vec![note]),
        || finish_along(surface, margin, die, options, [0.0, 0.0, 1.0], Vec::new()),
    )
}

/// The die crop as finishing reads it, with its folds found once for all the attempts
/// (insertion axes, untangling, relief) of one [`finish`].
struct DieCrop<'a> {
    mesh: &'a TriMesh,
    folds: std::sync::OnceLock<std::sync::Arc<Vec<bool>>>,
}

impl DieCrop<'_> {
    /// [`intaglio::die_folds`] of the crop, from the heights `h` of the first attempt (a fold
    /// is a fold whichever the axis).
    fn folds(&self, h: &[f64]) -> std::sync::Arc<Vec<bool>> {
        self.folds
            .get_or_init(|| {
                let _g = tracing::info_span!("die_folds").entered();
                std::sync::Arc::new(intaglio::die_folds(self.mesh, h))
            })
            .clone()
    }
}

/// `mesh` (outer faces, then the intaglio's `intaglio` faces on vertices from `base`) with the
/// intaglio's relief taken back around the crossing `pairs`: the corners of crossing intaglio
/// faces and `rings` rings around them to their `unrelieved` positions (per intaglio vertex),
/// the next two rings half and a quarter of the way. `None` when nothing would move.
fn take_back_relief(
    mesh: &TriMesh,
    intaglio: std::ops::Range<usize>,
    base: u32,
    pairs: &[(u32, u32)],
    unrelieved: &[[f32; 3]],
    rings: usize,
) -> Option<TriMesh> {
    let b = base as usize;
    let n = unrelieved.len();
    let faces = &mesh.faces[intaglio.clone()];
    let local = TriMesh {
        positions: mesh.positions[b..b + n].to_vec(),
        faces: faces.iter().map(|f| f.map(|v| v - base)).collect(),
    };
    let nbr = intaglio::vertex_rings(&local);
    let mut weight = vec![0.0f32; n];
    let mut front: Vec<usize> = Vec::new();
    for &(x, y) in pairs {
        for f in [x as usize, y as usize] {
            if intaglio.contains(&f) {
                for &v in &local.faces[f - intaglio.start] {
                    if weight[v as usize] == 0.0 {
                        weight[v as usize] = 1.0;
                        front.push(v as usize);
                    }
                }
            }
        }
    }
    for step in 0..rings + 2 {
        let w = if step < rings {
            1.0
        } else {
            0.5f32.powi((step + 1 - rings) as i32)
        };
        let mut next = Vec::new();
        for &v in &front {
            for &u in &nbr[v] {
                if weight[u as usize] == 0.0 {
                    weight[u as usize] = w;
                    next.push(u as usize);
                }
            }
        }
        front = next;
    }
    let mut out = mesh.clone();
    let mut moved = false;
    for (v, &w) in weight.iter().enumerate() {
        if w > 0.0 && local.positions[v] != unrelieved[v] {
            let (p, q) = (local.positions[v], unrelieved[v]);
            out.positions[b + v] = [0, 1, 2].map(|k| p[k] + w * (q[k] - p[k]));
            moved = true;
        }
    }
    moved.then_some(out)
}

/// `first` when it is a solid without crossing triangles; otherwise the one of `first` and
/// `second()` with fewer crossing pairs (`first` on a tie), or the one that succeeded.
fn fewer_crossings_of(
    first: Result<Finished, FinishError>,
    second: impl FnOnce() -> Result<Finished, FinishError>,
) -> Result<Finished, FinishError> {
    if first.as_ref().is_ok_and(|f| f.crossing_pairs.is_empty()) {
        return first;
    }
    match (first, second()) {
        (Ok(a), Ok(b)) if b.crossing_pairs.len() < a.crossing_pairs.len() => Ok(b),
        (Ok(a), _) => Ok(a),
        (Err(_), Ok(b)) => Ok(b),
        (Err(e), Err(_)) => Err(e),
    }
}

/// [`finish`] along the unit insertion `axis` (model frame), with `warnings` so far: the
/// intaglio's inherited folds smoothed out with volume-keeping steps first (they keep it off the
/// die) and the intaglio relieved between its vertices ([`FinishOptions::relieve_intaglio`]);
/// where that solid has crossing triangles (relief thinned a wall the outer surface then
/// folded over, an outer surface that ran into the die), again without the relief and then
/// with the plain steps, keeping the solid with the fewest crossing pairs.
fn finish_along(
    surface: &TriMesh,
    margin: &[V3],
    die: &DieCrop<'_>,
    options: &FinishOptions,
    axis: V3,
    warnings: Vec<String>,
) -> Result<Finished, FinishError> {
    let attempt = |keep_volume, relieve| {
        let how = intaglio::Untangling {
            keep_volume,
            relieve,
        };
        finish_with(surface, margin, die, options, axis, warnings.clone(), how)
    };
    let unrelieved = || fewer_crossings_of(attempt(true, false), || attempt(false, false));
    if !options.relieve_intaglio {
        return unrelieved();
    }
    fewer_crossings_of(attempt(true, true), unrelieved)
}

/// [`finish_along`] with the intaglio's construction chosen.
fn finish_with(
    surface: &TriMesh,
    margin: &[V3],
    die: &DieCrop<'_>,
    options: &FinishOptions,
    axis: V3,
    mut warnings: Vec<String>,
    how: intaglio::Untangling,
) -> Result<Finished, FinishError> {
    let crop = die;
    let die = crop.mesh;
    if !(axis.iter().all(|v| v.is_finite()) && axis[2] >= 0.3) {
        return Err(FinishError::Margin(format!(
            "insertion axis {axis:?} is more than 72° from the margin plane's normal"
        )));
    }
    let frame = margin::MarginFrame::new(margin, axis)
        .ok_or_else(|| FinishError::Margin("fewer than 3 distinct points".into()))?;
    let gap = intaglio::GapProfile {
        cement_gap: options.cement_gap_mm,
        margin_distance: options.margin_distance_mm,
        margin_gap: options.margin_gap_mm,
        spacing: options.spacing_mm,
        ramp: 0.2,
    };
    // The outer surface's trim and the intaglio are independent (the intaglio only needs the
    // outer surface's edge length): built side by side, one core each, after the die's heights
    // (on both cores; the intaglio is the longer branch).
    let crown = crownsmith_mesh::topology::largest_component(surface);
    let edge = intaglio::median_edge(&crown);
    let parent = tracing::Span::current();
    let solid = options.output == OutputKind::Solid;
    let die_h = if solid && !die.faces.is_empty() {
        let _g = tracing::info_span!("die_heights").entered();
        intaglio::die_heights(die, &frame)
    } else {
        Vec::new()
    };
    let die_folds = if die_h.is_empty() {
        std::sync::Arc::default()
    } else {
        crop.folds(&die_h)
    };
    let ((outer, die_index, shell_roughness_deg), inner) = rayon::join(
        || {
            let outer = {
                let _g = tracing::info_span!(parent: &parent, "trim").entered();
                trim::trim(&crown, edge, &frame, options.emergence_band_mm)
            };
            let shell_roughness = outer.as_ref().ok().and_then(|o| {
                let _g = tracing::info_span!(parent: &parent, "shell_roughness").entered();
                crownsmith_metrics::roughness_deg(&o.mesh, |_| true)
            });
            // The trim is the shorter branch: QA's die index fits in after it.
            let die_index = (!die_h.is_empty()).then(|| {
                let _g = tracing::info_span!(parent: &parent, "die_index").entered();
                let near = intaglio::die_near(die, &die_h);
                std::sync::Arc::new(crownsmith_metrics::NearIndex::new(die, |f| near[f]))
            });
            (outer, die_index, shell_roughness)
        },
        || {
            solid.then(|| {
                let _g = tracing::info_span!(parent: &parent, "intaglio").entered();
                intaglio::build(
                    intaglio::DieView {
                        mesh: die,
                        h: &die_h,
                        folds: &die_folds,
                    },
                    &frame,
                    &gap,
                    edge,
                    how,
                )
            })
        },
    );
    let outer = outer?;
    let to_v3 = |p: &[f32; 3]| p.map(f64::from);
    let rim: Vec<V3> = outer
        .rim
        .iter()
        .map(|&v| to_v3(&outer.mesh.positions[v as usize]))
        .collect();
    let outer_pts: Vec<V3> = outer.mesh.positions.iter().map(to_v3).collect();
    if options.output == OutputKind::OuterShell {
        return Ok(Finished {
            mesh: outer.mesh.clone(),
            rim,
            outer: outer_pts,
            outer_surface: outer.mesh,
            intaglio_surface: None,
            intaglio_index: None,
            die_index: None,
            die_folds: Default::default(),
            solid: None,
            crossing_pairs: Vec::new(),
            warnings,
            relieved: false,
            shell_roughness_deg,
            axis,
        });
    }
    let mut inner = inner.ok_or_else(|| FinishError::Die("no intaglio was built".into()))??;
    if inner.lip_vertices > 0 {
        warnings.push(format!(
            "{} intaglio vertices within {MARGIN_WEDGE_MM} mm above the margin were moved in over a lip of the die outside the margin line (the crown bears on it there; check the margin line is on the die's outer edge)",
            inner.lip_vertices
        ));
    }
    if inner.tent.lifted > 0 {
        let what = if inner.tent.through > 0 {
            format!(
                "the die stood through the intaglio over {:.2} mm²",
                inner.tent.through_area_mm2
            )
        } else {
            "the die came closer to the intaglio than the cement gap along the insertion axis"
                .into()
        };
        warnings.push(format!(
            "{what} more than {} mm above the margin (a peak or fin of the die scan): the intaglio was tented over it along the insertion axis, by up to {:.2} mm; check the die scan there",
            tent::TENT_FLOOR_MM,
            inner.tent.max_lift_mm
        ));
    }
    if inner.blocked_vertices > 0 {
        warnings.push(format!(
            "{} intaglio vertices were blocked out (undercut along the insertion axis)",
            inner.blocked_vertices
        ));
    }
    let mut outer = outer;
    if options.min_thickness_mm > 0.0 {
        let _g = tracing::info_span!("collar").entered();
        collar::refine(&mut outer.mesh, &outer.rim, collar::COLLAR_MM);
    }
    if tracing::enabled!(tracing::Level::DEBUG) {
        let deg = crownsmith_metrics::roughness_deg(&outer.mesh, |_| true);
        tracing::debug!(step = "collar", roughness_deg = ?deg, "outer roughness");
    }
    let mut intaglio_index =
        std::sync::Arc::new(crownsmith_metrics::SurfaceIndex::new(&inner.mesh, |_| true));
    let thickened = {
        let _g = tracing::info_span!("thicken").entered();
        thicken(
            &mut outer.mesh,
            &outer.rim,
            &intaglio_index,
            &frame,
            options.min_thickness_mm,
        )
    };
    // Where finishing roughens the outer surface, step by step (debug logs only: each figure
    // costs a roughness pass).
    let trace_roughness = |step: &str, m: &TriMesh| {
        if tracing::enabled!(tracing::Level::DEBUG) {
            let deg = crownsmith_metrics::roughness_deg(m, |_| true);
            let centroid_h = |f: usize| {
                let t = m.faces[f].map(|v| to_v3(&m.positions[v as usize]));
                frame
                    .locate([0, 1, 2].map(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0))
                    .h
            };
            let low = crownsmith_metrics::roughness_deg(m, |f| centroid_h(f) < 1.0);
            let high = crownsmith_metrics::roughness_deg(m, |f| centroid_h(f) >= 1.0);
            tracing::debug!(step, roughness_deg = ?deg, below_1mm = ?low, above_1mm = ?high, shell_deg = ?shell_roughness_deg, "outer roughness");
        }
    };
    trace_roughness("thickened", &outer.mesh);
    if options.min_thickness_mm > 0.0 {
        let _g = tracing::info_span!("emergence_strip").entered();
        match emergence::rebuild(
            &outer,
            &frame,
            &intaglio_index,
            options.min_thickness_mm,
            options.emergence_band_mm,
        ) {
            Ok((rebuilt, strip)) => {
                tracing::debug!(
                    columns = strip.columns,
                    bowed = strip.bowed,
                    max_bow_mm = strip.max_bow_mm,
                    "emergence strip built"
                );
                outer = rebuilt;
            }
            Err(why) => tracing::debug!(why = why.0, "emergence strip skipped"),
        }
        trace_roughness("strip", &outer.mesh);
    }
    let uneven = outer.mesh.positions.clone();
    if options.min_thickness_mm > 0.0 {
        let _g = tracing::info_span!("even_emergence").entered();
        let moved = even_emergence(
            &mut outer.mesh,
            &outer.rim,
            &intaglio_index,
            &frame,
            options.min_thickness_mm,
        );
        tracing::debug!(moved, "emergence evened");
        trace_roughness("evened", &outer.mesh);
    }
    if thickened.short_vertices > 0 {
        warnings.push(format!(
            "{} outer vertices were short of the {:.2} mm minimum wall over the intaglio: the outer surface was lifted out by a smooth field (up to {:.2} mm)",
            thickened.short_vertices, options.min_thickness_mm, thickened.max_move_mm
        ));
    }
    let outer_pts: Vec<V3> = outer.mesh.positions.iter().map(to_v3).collect();
    let mut mesh = outer.mesh.clone();
    let base = mesh.positions.len() as u32;
    let inner_pos: Vec<V3> = inner.mesh.positions.iter().map(to_v3).collect();
    let strip = {
        let _g = tracing::info_span!("stitch").entered();
        stitch::zip(&frame, &outer.rim, &outer_pts, &inner.rim, &inner_pos, base)?
    };
    mesh.positions.extend_from_slice(&inner.mesh.positions);
    mesh.faces
        .extend(inner.mesh.faces.iter().map(|f| f.map(|i| i + base)));
    mesh.faces.extend(strip);
    // An intaglio its untangling left clean cannot cross itself: only pairs with an outer or
    // margin-strip face are searched.
    let (lo, hi) = (
        outer.mesh.faces.len(),
        outer.mesh.faces.len() + inner.mesh.faces.len(),
    );
    let marked: Vec<bool> = (0..mesh.faces.len())
        .map(|f| inner.crossings_left > 0 || !(lo..hi).contains(&f))
        .collect();
    let (mut report, mut pairs) = {
        let _g = tracing::info_span!("check").entered();
        check::solid_report_and_pairs_among(&mesh, Some(&marked))
    };
    // Evening the emergence moved outer vertices in toward the intaglio by a wall measured at
    // vertices; should an outer face now cut the intaglio between its corners, the solid
    // without the evening is checked too and the one with fewer crossing pairs kept.
    if uneven != outer.mesh.positions
        && pairs
            .iter()
            .any(|&(a, b)| (a as usize) < lo && (lo..hi).contains(&(b as usize)))
    {
        let _g = tracing::info_span!("check_uneven").entered();
        let mut trial = mesh.clone();
        trial.positions[..uneven.len()].copy_from_slice(&uneven);
        let (r, p) = check::solid_report_and_pairs_among(&trial, Some(&marked));
        tracing::debug!(
            evened = pairs.len(),
            uneven = p.len(),
            "emergence evening checked"
        );
        if p.len() < pairs.len() {
            (mesh, report, pairs) = (trial, r, p);
            outer.mesh.positions = uneven;
        }
    }
    // Where the predicted outer surface still runs through the intaglio, the crossing outer
    // faces move out to the wall (as thickening does, from their own closest intaglio points);
    // where the outer surface then crosses itself (a fold where a crown top that sank into the
    // die was pushed out), it is smoothed out as the intaglio's folds are, kept only when the
    // solid has fewer crossing pairs. Up to [`SEPARATION_PASSES`] passes of both.
    for _pass in 0..SEPARATION_PASSES {
        let before = pairs.len();
        if pairs
            .iter()
            .any(|&(a, b)| (a as usize) < lo && (b as usize) >= lo)
            && options.min_thickness_mm > 0.0
        {
            let _g = tracing::info_span!("separate").entered();
            let moved = separate(
                &mut mesh,
                lo,
                &outer.rim,
                &intaglio_index,
                &frame,
                options.min_thickness_mm,
                &pairs,
            );
            if moved > 0 {
                (report, pairs) = check::solid_report_and_pairs_among(&mesh, Some(&marked));
                let n = outer.mesh.positions.len();
                outer.mesh.positions.copy_from_slice(&mesh.positions[..n]);
            }
        }
        if pairs.iter().any(|&(_, b)| (b as usize) < lo) {
            let _g = tracing::info_span!("untangle_outer").entered();
            let mut trial = outer.mesh.clone();
            let mut fixed = vec![false; trial.positions.len()];
            for &v in &outer.rim {
                fixed[v as usize] = true;
            }
            intaglio::untangle(&mut trial, &fixed);
            if let Some((candidate, r, p)) = fewer_crossings(&mesh, &trial, &marked, pairs.len()) {
                (mesh, report, pairs) = (candidate, r, p);
                outer.mesh = trial;
            }
        }
        if pairs.len() >= before || !pairs.iter().any(|&(a, _)| (a as usize) < lo) {
            break;
        }
    }
    // Crossings left at the margin (the intaglio standing outside a steep emergence over a lip
    // of the die): the wedge is opened ([`open_wedge`]), kept only when the solid has fewer
    // crossing pairs.
    let near_rim = |m: &TriMesh, f: u32| {
        let t = m.faces[f as usize].map(|i| to_v3(&m.positions[i as usize]));
        frame
            .locate(scale(
                [0, 1, 2].map(|k| t[0][k] + t[1][k] + t[2][k]),
                1.0 / 3.0,
            ))
            .h
            < 2.0 * MARGIN_WEDGE_MM
    };
    if options.min_thickness_mm > 0.0
        && pairs
            .iter()
            .any(|&(a, b)| (a as usize) < lo && (near_rim(&mesh, a) || near_rim(&mesh, b)))
    {
        let _g = tracing::info_span!("open_wedge").entered();
        let mut trial = outer.mesh.clone();
        let opened = open_wedge(&mut trial, &outer.rim, &frame, options.margin_gap_mm) > 0;
        if opened {
            // Opening the wedge can fold the outer surface over itself where a rim triangle
            // reaches high (held-out tooth 33): those folds are smoothed out as in the passes.
            let mut fixed = vec![false; trial.positions.len()];
            for &v in &outer.rim {
                fixed[v as usize] = true;
            }
            intaglio::untangle(&mut trial, &fixed);
        }
        if opened
            && let Some((candidate, r, p)) = fewer_crossings(&mesh, &trial, &marked, pairs.len())
        {
            (mesh, report, pairs) = (candidate, r, p);
            outer.mesh = trial;
        }
    }
    // Relief can push the intaglio out through the emergence's first faces next to the rim
    // (held-out teeth 11, 12, 32, 42: outer faces 0.1–0.3 mm above the margin across intaglio
    // faces below 0.3 mm), which used to send the whole crown back to the unrelieved intaglio.
    // The relief is taken back only there: on the crossing intaglio faces' corners and their
    // ring fully, faded out over two more rings; kept when the solid has fewer crossing pairs.
    if how.relieve
        && pairs
            .iter()
            .any(|&(a, b)| (lo..hi).contains(&(a as usize)) || (lo..hi).contains(&(b as usize)))
    {
        let _g = tracing::info_span!("take_back_relief").entered();
        for rings in [1usize, 2, 4] {
            let Some(trial) =
                take_back_relief(&mesh, lo..hi, base, &pairs, &inner.unrelieved, rings)
            else {
                break;
            };
            let (r, p) = check::solid_report_and_pairs_among(&trial, Some(&marked));
            if p.len() < pairs.len() {
                (mesh, report, pairs) = (trial, r, p);
                let (b, n) = (base as usize, inner.mesh.positions.len());
                inner
                    .mesh
                    .positions
                    .copy_from_slice(&mesh.positions[b..b + n]);
                intaglio_index =
                    std::sync::Arc::new(crownsmith_metrics::SurfaceIndex::new(&inner.mesh, |_| {
                        true
                    }));
            }
            if pairs.is_empty() {
                break;
            }
        }
        tracing::debug!(
            pairs = pairs.len(),
            "relief taken back where the solid crossed"
        );
    }
    trace_roughness("separated", &outer.mesh);
    let outer_pts: Vec<V3> = outer.mesh.positions.iter().map(to_v3).collect();
    let crossing_only = SolidReport {
        self_intersections: 0,
        ..report
    }
    .is_valid();
    if report.self_intersections > 0 && crossing_only && !options.reject_self_intersections {
        warnings.push(format!(
            "the crown solid has {} self-intersecting triangle pairs (outer surface {}, intaglio {}; the die scan above the margin had {} before the intaglio was untangled): closed and manifold, but check before milling",
            report.self_intersections,
            within(&pairs, 0..outer.mesh.faces.len() as u32),
            within(
                &pairs,
                outer.mesh.faces.len() as u32
                    ..(outer.mesh.faces.len() + inner.mesh.faces.len()) as u32
            ),
            inner.inherited_crossings
        ));
    } else if let Some(problem) = report.problem() {
        let (o, i) = (solid_report(&outer.mesh), solid_report(&inner.mesh));
        return Err(FinishError::InvalidSolid(format!(
            "{problem} (outer surface: {} degenerate, {} self-intersections; intaglio: {} degenerate, {} self-intersections)",
            o.degenerate_faces, o.self_intersections, i.degenerate_faces, i.self_intersections
        )));
    }
    Ok(Finished {
        mesh,
        rim,
        outer: outer_pts,
        outer_surface: outer.mesh,
        intaglio_surface: Some(inner.mesh),
        intaglio_index: Some(intaglio_index),
        die_index,
        die_folds,
        solid: Some(report),
        crossing_pairs: pairs,
        warnings,
        relieved: how.relieve && inner.relief.moved > 0,
        shell_roughness_deg,
        axis,
    })
}

/// The outer vertices around the crossing `pairs` of `finished` that `before` did not have,
/// weighted: 1 on the vertices of those faces and `rings` rings around them, a half and a
/// quarter over two more rings, 0 elsewhere (per outer vertex); `None` when there is no new
/// crossing or the two solids do not share their outer surface's vertices.
fn crossing_region(
    finished: &Finished,
    before: &Finished,
    pairs: &[(u32, u32)],
    rings: usize,
) -> Option<(Vec<f64>, Vec<Vec<u32>>)> {
    let nv = finished.outer_surface.positions.len();
    if before.outer_surface.positions.len() != nv || before.mesh.positions.len() < nv {
        return None;
    }
    let mut old = before.crossing_pairs.clone();
    old.sort_unstable();
    let mut weight = vec![0.0f64; nv];
    let mut front: Vec<usize> = Vec::new();
    for &(a, b) in pairs.iter().filter(|p| old.binary_search(p).is_err()) {
        for f in [a, b] {
            for &v in &finished.mesh.faces[f as usize] {
                let v = v as usize;
                if v < nv && weight[v] == 0.0 {
                    weight[v] = 1.0;
                    front.push(v);
                }
            }
        }
    }
    if front.is_empty() {
        return None;
    }
    let nbr = intaglio::vertex_rings(&finished.outer_surface);
    for step in 0..rings + 2 {
        let w = if step < rings {
            1.0
        } else {
            0.5f64.powi((step + 1 - rings) as i32)
        };
        let mut next = Vec::new();
        for &v in &front {
            for &u in &nbr[v] {
                if weight[u as usize] == 0.0 {
                    weight[u as usize] = w;
                    next.push(u as usize);
                }
            }
        }
        front = next;
    }
    Some((weight, nbr))
}

/// Sets outer vertex `v` of `finished` (mesh, outer surface, outer points) to `r`.
fn set_outer(finished: &mut Finished, v: usize, r: V3) {
    let r32 = r.map(|x| x as f32);
    finished.outer_surface.positions[v] = r32;
    finished.mesh.positions[v] = r32;
    if let Some(o) = finished.outer.get_mut(v) {
        *o = r;
    }
}

/// Takes the moves of the outer surface since `before` (adaptation's) back around the crossing
/// `pairs` of `finished` that `before` did not have ([`crossing_region`] with `rings`), by
/// `share` (0–1) of what is left of them times the region's weight. Returns whether anything
/// moved. A crossing at a steep wall the bite moved is then left (partly) as designed there
/// while the rest of the adaptation stands, instead of the whole crown going back.
pub(crate) fn take_back_moves(
    finished: &mut Finished,
    before: &Finished,
    pairs: &[(u32, u32)],
    rings: usize,
    share: f64,
) -> bool {
    let Some((weight, _)) = crossing_region(finished, before, pairs, rings) else {
        return false;
    };
    let mut moved = false;
    for (v, &w) in weight.iter().enumerate() {
        let (p, q) = (
            finished.outer_surface.positions[v].map(f64::from),
            before.outer_surface.positions[v].map(f64::from),
        );
        if w == 0.0 || p == q {
            continue;
        }
        set_outer(
            finished,
            v,
            [0, 1, 2].map(|k| p[k] + share * w * (q[k] - p[k])),
        );
        moved = true;
    }
    moved
}

/// Smooths the moves of the outer surface since `before` (adaptation's) around the crossing
/// `pairs` of `finished` that `before` did not have ([`crossing_region`] with `rings`):
/// `iterations` Jacobi steps of the displacement toward its neighbours' mean, by the region's
/// weight; the outer surface's boundary (the rim) keeps its own. The surface keeps about the
/// depth adaptation gave it while a fold from too steep a change of the move between
/// neighbours (a cusp wall moved more than the fissure beside it) opens out. A vertex the
/// smoothed move would take nearer the intaglio than `min_wall_mm` (mm, and nearer than the
/// adaptation took it) keeps the adaptation's move. Returns whether anything moved.
pub(crate) fn smooth_moves(
    finished: &mut Finished,
    before: &Finished,
    pairs: &[(u32, u32)],
    rings: usize,
    iterations: usize,
    min_wall_mm: f64,
) -> bool {
    let Some((weight, nbr)) = crossing_region(finished, before, pairs, rings) else {
        return false;
    };
    let nv = weight.len();
    let mut edge_count: HashMap<(u32, u32), u32> = HashMap::new();
    for f in &finished.outer_surface.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *edge_count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut rim = vec![false; nv];
    for (&(a, b), &n) in &edge_count {
        if n == 1 {
            rim[a as usize] = true;
            rim[b as usize] = true;
        }
    }
    let q = |v: usize| before.outer_surface.positions[v].map(f64::from);
    let mut d: Vec<V3> = (0..nv)
        .map(|v| {
            let p = finished.outer_surface.positions[v].map(f64::from);
            let q = q(v);
            [p[0] - q[0], p[1] - q[1], p[2] - q[2]]
        })
        .collect();
    let region: Vec<usize> = (0..nv).filter(|&v| weight[v] > 0.0 && !rim[v]).collect();
    for _ in 0..iterations {
        let prev = d.clone();
        for &v in &region {
            if nbr[v].is_empty() {
                continue;
            }
            let mut m = [0.0; 3];
            for &u in &nbr[v] {
                for k in 0..3 {
                    m[k] += prev[u as usize][k];
                }
            }
            let n = nbr[v].len() as f64;
            for k in 0..3 {
                d[v][k] = prev[v][k] + weight[v] * (m[k] / n - prev[v][k]);
            }
        }
    }
    // Where the smoothed move would take the wall under `min_wall_mm` (and more than the
    // adaptation did), the vertex keeps the adaptation's move: smoothing must not thin.
    let index = finished.intaglio_index.clone();
    let wall = |p: V3| {
        index.as_ref().map_or(f64::INFINITY, |i| {
            i.closest_within(p, min_wall_mm)
                .map_or(f64::INFINITY, |c| c.distance)
        })
    };
    let mut moved = false;
    for &v in &region {
        let q = q(v);
        let r = [q[0] + d[v][0], q[1] + d[v][1], q[2] + d[v][2]];
        let now = wall(r);
        if now < min_wall_mm - 0.01
            && now < wall(finished.outer_surface.positions[v].map(f64::from)) - 0.005
        {
            continue;
        }
        if r.map(|x| x as f32) != finished.outer_surface.positions[v] {
            set_outer(finished, v, r);
            moved = true;
        }
    }
    moved
}

/// [`separate`] on a finished (and adapted) solid whose `pairs` (indices into its faces)
/// include outer faces: the rim is the outer surface's boundary, the frame that of `margin`
/// (model-frame mm) about `axis`. Moves the outer vertices of `finished` (its mesh, outer
/// surface and outer points together) and returns how many moved; the caller checks again.
pub(crate) fn separate_finished(
    finished: &mut Finished,
    margin: &[V3],
    axis: V3,
    min_thickness: f64,
    pairs: &[(u32, u32)],
) -> usize {
    let (Some(idx), Some(frame)) = (
        finished.intaglio_index.clone(),
        margin::MarginFrame::new(margin, axis),
    ) else {
        return 0;
    };
    if min_thickness <= 0.0 {
        return 0;
    }
    let outer_faces = finished.outer_surface.faces.len();
    let rim: Vec<u32> = crownsmith_mesh::topology::boundary_loops(&finished.outer_surface)
        .into_iter()
        .flatten()
        .collect();
    let moved = separate(
        &mut finished.mesh,
        outer_faces,
        &rim,
        &idx,
        &frame,
        min_thickness,
        pairs,
    );
    if moved > 0 {
        let n = finished.outer_surface.positions.len();
        finished
            .outer_surface
            .positions
            .copy_from_slice(&finished.mesh.positions[..n]);
        for (o, p) in finished.outer.iter_mut().zip(&finished.mesh.positions[..n]) {
            *o = p.map(f64::from);
        }
    }
    moved
}

/// A solid checked again: the mesh, its report and its crossing face pairs.
type Checked = (TriMesh, SolidReport, Vec<(u32, u32)>);

/// The solid `mesh` with its outer vertices (the first ones) at those of `trial`, checked
/// again over the `marked` faces: `Some((solid, report, pairs))` when it is still valid but
/// for crossings and has fewer crossing pairs than `now`, else `None`.
fn fewer_crossings(
    mesh: &TriMesh,
    trial: &TriMesh,
    marked: &[bool],
    now: usize,
) -> Option<Checked> {
    let mut candidate = mesh.clone();
    candidate.positions[..trial.positions.len()].copy_from_slice(&trial.positions);
    let (r, p) = check::solid_report_and_pairs_among(&candidate, Some(marked));
    let still_valid = SolidReport {
        self_intersections: 0,
        ..r
    }
    .is_valid();
    (still_valid && p.len() < now).then_some((candidate, r, p))
}

/// Height above the margin of the wedge [`open_wedge`] and the intaglio's lip trim keep open, mm.
pub(crate) const MARGIN_WEDGE_MM: f64 = 0.15;

/// Moves the outer surface's non-rim vertices lower than [`MARGIN_WEDGE_MM`] above the margin
/// out along the line's horizontal normal until they stand at least `gap + 0.6 h` outside the
/// line (`h` their height): the intaglio there stands at most `gap` outside it (the lip trim),
/// so the margin's wedge between the two surfaces opens from the rim up. Returns the vertices
/// moved (an emergence profile that already runs outward that steeply keeps its shape).
fn open_wedge(outer: &mut TriMesh, rim: &[u32], frame: &margin::MarginFrame, gap: f64) -> usize {
    let mut fixed = vec![false; outer.positions.len()];
    for &v in rim {
        fixed[v as usize] = true;
    }
    let old: Vec<V3> = outer.positions.iter().map(|p| p.map(f64::from)).collect();
    let mut new = old.clone();
    let mut moved = vec![false; old.len()];
    for (i, &q) in old.iter().enumerate() {
        if fixed[i] {
            continue;
        }
        let (foot, off, out) = frame.locate_out(q);
        if foot.h <= 0.0 || foot.h >= MARGIN_WEDGE_MM {
            continue;
        }
        let want = gap + 0.6 * foot.h;
        if off < want {
            new[i] = [0, 1, 2].map(|k| q[k] + (want - off) * out[k]);
            moved[i] = true;
        }
    }
    // A move that would turn or collapse a face is halved, at last taken back.
    apply_unfolded(outer, new, &old, &mut moved);
    moved.iter().filter(|&&m| m).count()
}

/// Writes `new` into `outer`'s positions after [`unfold`] over the faces with a `moved` vertex
/// (from `old`); only those faces can fold, and `moved` only shrinks.
fn apply_unfolded(outer: &mut TriMesh, mut new: Vec<V3>, old: &[V3], moved: &mut [bool]) {
    let touched: Vec<[u32; 3]> = outer
        .faces
        .iter()
        .copied()
        .filter(|f| f.iter().any(|&i| moved[i as usize]))
        .collect();
    unfold(&mut new, old, moved, &touched);
    for (p, q) in outer.positions.iter_mut().zip(&new) {
        *p = q.map(|x| x as f32);
    }
}

/// How far a crossing outer vertex already at its wall steps out per round of [`separate`], mm.
const STEP_OUT_MM: f64 = 0.03;
/// Rounds of [`separate`].
const SEPARATE_ROUNDS: usize = 30;
/// Passes of separation and outer untangling in [`finish`].
const SEPARATION_PASSES: usize = 3;
/// Rings of neighbours a [`separate`] move tapers over.
const TAPER_RINGS: usize = 4;

/// Moves the outer vertices of crossing pairs (and their neighbours, tapering over
/// [`TAPER_RINGS`] rings) out to the wall over the intaglio, in up to [`SEPARATE_ROUNDS`] rounds
/// while crossings with outer faces remain: each non-rim vertex of a crossing outer face goes to
/// its closest intaglio point plus the local minimum wall (`min(min_thickness, 0.6 · h)`, at
/// least 0.02 mm) on the material side, or [`STEP_OUT_MM`] farther out than it is when it
/// already has that wall (a face from the rim over a die that bulges between the margin and
/// the vertex). Moves that would turn a face by more than 60° or shrink it under 10 µm² are
/// halved, at last taken back. A round can also make new crossings: the state with the fewest
/// crossing pairs is kept. `mesh` is the solid (its first `outer_faces` faces are the outer
/// surface, whose vertices come first; `rim` stays). Returns the vertices moved.
fn separate(
    mesh: &mut TriMesh,
    outer_faces: usize,
    rim: &[u32],
    intaglio: &crownsmith_metrics::SurfaceIndex,
    frame: &margin::MarginFrame,
    min_thickness: f64,
    pairs: &[(u32, u32)],
) -> usize {
    use crate::linalg::sub;
    let nv = mesh.faces[..outer_faces]
        .iter()
        .flatten()
        .map(|&v| v as usize + 1)
        .max()
        .unwrap_or(0);
    let mut fixed = vec![false; nv];
    for &v in rim {
        if let Some(f) = fixed.get_mut(v as usize) {
            *f = true;
        }
    }
    let mut nbr: Vec<Vec<u32>> = vec![Vec::new(); nv];
    let mut vf: Vec<Vec<u32>> = vec![Vec::new(); nv];
    for (fi, f) in mesh.faces[..outer_faces].iter().enumerate() {
        for k in 0..3 {
            vf[f[k] as usize].push(fi as u32);
            let (a, b) = (f[k], f[(k + 1) % 3]);
            if !nbr[a as usize].contains(&b) {
                nbr[a as usize].push(b);
                nbr[b as usize].push(a);
            }
        }
    }
    let mut pairs = pairs.to_vec();
    let mut ever = vec![false; nv];
    // The state with the fewest crossing pairs is what stays (a round can also make new ones).
    let mut best = (pairs.len(), mesh.positions[..nv].to_vec(), ever.clone());
    for _round in 0..SEPARATE_ROUNDS {
        let mut active = vec![false; nv];
        for &(a, b) in &pairs {
            for f in [a, b] {
                if (f as usize) < outer_faces {
                    for &v in &mesh.faces[f as usize] {
                        active[v as usize] = !fixed[v as usize];
                    }
                }
            }
        }
        let seeds: Vec<usize> = (0..nv).filter(|&v| active[v]).collect();
        if seeds.is_empty() {
            break;
        }
        let old: Vec<V3> = mesh.positions[..nv]
            .iter()
            .map(|p| p.map(f64::from))
            .collect();
        let mut new = old.clone();
        let mut moved = vec![false; nv];
        for &v in &seeds {
            let p = old[v];
            let Some(c) = intaglio.closest(p) else {
                continue;
            };
            let need = min_thickness.min(0.6 * frame.locate(p).h).max(0.02);
            let dd = if c.inside { c.distance } else { -c.distance };
            if c.distance <= 1e-9 {
                continue;
            }
            // A vertex already at its wall whose face still crosses (a face from the rim over
            // a die that bulges between the margin and the vertex) steps out a little more.
            let want = need.max(dd + STEP_OUT_MM);
            let dir = scale(sub(p, c.point), 1.0 / c.distance);
            let dir = if c.inside { dir } else { scale(dir, -1.0) };
            new[v] = [0, 1, 2].map(|k| c.point[k] + want * dir[k]);
            moved[v] = true;
        }
        // The rings around the moved vertices follow with a tapering share; then no fold, no
        // sliver.
        let pushed = moved.clone();
        taper(
            &mut new,
            &old,
            &nbr,
            &fixed,
            &pushed,
            &mut moved,
            TAPER_RINGS,
            0.5,
        );
        let touched: Vec<u32> = {
            let mut t: Vec<u32> = (0..nv)
                .filter(|&v| moved[v])
                .flat_map(|v| vf[v].iter().copied())
                .collect();
            t.sort_unstable();
            t.dedup();
            t
        };
        let touched_faces: Vec<[u32; 3]> =
            touched.iter().map(|&f| mesh.faces[f as usize]).collect();
        unfold(&mut new, &old, &mut moved, &touched_faces);
        if !moved.iter().any(|&m| m) {
            break;
        }
        for v in 0..nv {
            if moved[v] {
                mesh.positions[v] = new[v].map(|x| x as f32);
                ever[v] = true;
            }
        }
        // Pairs between faces that did not move stay as they were; the rest are searched again.
        let mut face_moved = vec![false; mesh.faces.len()];
        for &fi in &touched {
            face_moved[fi as usize] = true;
        }
        let mut next: Vec<(u32, u32)> = pairs
            .iter()
            .copied()
            .filter(|&(a, b)| !face_moved[a as usize] && !face_moved[b as usize])
            .collect();
        next.extend(check::intersecting_pairs_among(mesh, Some(&face_moved)));
        next.sort_unstable();
        next.dedup();
        pairs = next;
        if pairs.len() < best.0 {
            best = (pairs.len(), mesh.positions[..nv].to_vec(), ever.clone());
        }
        if !pairs.iter().any(|&(a, _)| (a as usize) < outer_faces) {
            break;
        }
    }
    mesh.positions[..nv].copy_from_slice(&best.1);
    best.2.iter().filter(|&&m| m).count()
}

/// Crossing pairs with both faces in `faces` (the outer surface's or the intaglio's range of the
/// solid's faces).
fn within(pairs: &[(u32, u32)], faces: std::ops::Range<u32>) -> usize {
    pairs
        .iter()
        .filter(|(i, j)| faces.contains(i) && faces.contains(j))
        .count()
}

/// Rounds of measuring the wall and pushing the outer surface out in [`thicken`].
const THICKEN_ROUNDS: usize = 3;
/// Spacing of the outer surface's samples the wall is measured on, mm.
const WALL_SAMPLE_MM: f64 = 0.1;
/// A wall this close to its minimum counts as there, mm.
const WALL_DONE_MM: f64 = 0.005;
/// The largest need one sample can ask of a vertex in one round, mm.
const PUSH_MAX_MM: f64 = 1.5;
/// The smallest share of a move along its direction counted as gained on the wall (a vertex
/// whose direction is oblique to the intaglio gets the rest in the next round).
const PUSH_MIN_GAIN: f64 = 0.5;

/// What [`thicken`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Thickened {
    /// Outer vertices that were short of the wall in some round (the sources of the field).
    short_vertices: usize,
    /// Largest total move of one vertex, mm.
    max_move_mm: f64,
}

/// Height above the margin up to which [`even_emergence`] evens the outer surface fully, mm.
const EMERGENCE_EVEN_MM: f64 = 0.5;
/// Height above the margin where [`even_emergence`] has faded out, mm.
const EMERGENCE_EVEN_TO_MM: f64 = 1.0;
/// How much farther from the intaglio than thickening left it [`even_emergence`] may take a
/// vertex, mm.
const EMERGENCE_OUT_MM: f64 = 0.03;
/// Taubin steps of [`even_emergence`] (each a smoothing and an inflating half).
const EMERGENCE_EVEN_STEPS: usize = 8;

/// Evens out the emergence band of the thickened outer surface (model-frame mm): the rim stays
/// on the margin line while the collar just above it ([`collar::COLLAR_MM`]) and the next ring
/// went out by their own shortfalls, a crease of slivers along the margin that made the first
/// 0.5 mm of the crown 2–4.6× as rough as the model's shell (metrics-v1 §9). Taubin steps
/// (λ = 0.5, μ = −0.53: smoothing without shrinking) of the one-ring mean, along the vertex
/// normal, on the vertices below
/// [`EMERGENCE_EVEN_TO_MM`], fully below [`EMERGENCE_EVEN_MM`]; the rim is fixed, and a vertex
/// keeps its place where the step would take it under the wall thickening asks there
/// (`min(min_thickness, 0.6 h)` from the intaglio `idx`) or more than [`EMERGENCE_OUT_MM`]
/// farther out than thickening left it (toward a neighbour). Returns the vertices moved.
fn even_emergence(
    outer: &mut TriMesh,
    rim: &[u32],
    idx: &crownsmith_metrics::SurfaceIndex,
    frame: &margin::MarginFrame,
    min_thickness: f64,
) -> usize {
    use rayon::prelude::*;
    if !idx.is_signed() {
        return 0;
    }
    let n = outer.positions.len();
    let mut fixed = vec![false; n];
    for &v in rim {
        fixed[v as usize] = true;
    }
    let nbr = intaglio::vertex_rings(outer);
    let mut pos: Vec<V3> = outer.positions.iter().map(|p| p.map(f64::from)).collect();
    let weight = |h: f64| {
        if h <= 0.0 {
            0.0
        } else {
            let t = ((h - EMERGENCE_EVEN_MM) / (EMERGENCE_EVEN_TO_MM - EMERGENCE_EVEN_MM))
                .clamp(0.0, 1.0);
            1.0 - t * t * (3.0 - 2.0 * t)
        }
    };
    let band: Vec<(usize, f64)> = (0..n)
        .filter(|&v| !fixed[v] && !nbr[v].is_empty())
        .map(|v| (v, weight(frame.locate(pos[v]).h)))
        .filter(|&(_, w)| w > 0.0)
        .collect();
    // The wall at `p` (signed distance to the intaglio, material side positive; `None` over
    // the minimum + 0.5 mm) and the wall wanted there.
    let wall = |p: V3| -> (Option<f64>, f64) {
        let h = frame.locate(p).h;
        let want = min_thickness.min(0.6 * h.max(0.0));
        let dd = idx
            .closest_within(p, min_thickness + 0.5)
            .map(|c| if c.inside { c.distance } else { -c.distance });
        (dd, want)
    };
    let short = |(dd, want): (Option<f64>, f64)| dd.map_or(f64::NEG_INFINITY, |d| want - d);
    // How far out each vertex stood after thickening: evening may take it at most
    // EMERGENCE_OUT_MM farther (out is toward the neighbours, below adaptation's reach).
    let start: Vec<Option<f64>> = band.par_iter().map(|&(v, _)| wall(pos[v]).0).collect();
    let mut moved = vec![false; n];
    for _ in 0..EMERGENCE_EVEN_STEPS {
        // A vertex whose smoothing half was refused skips the inflating half too (alone, it
        // would bulge the surface out).
        let mut took = vec![false; n];
        for lambda in [0.5, -0.53] {
            let normals = {
                let now = TriMesh {
                    positions: pos.iter().map(|p| p.map(|x| x as f32)).collect(),
                    faces: outer.faces.clone(),
                };
                intaglio::vertex_normals(&now)
            };
            let step: Vec<(usize, V3)> = band
                .par_iter()
                .zip(&start)
                .filter(|&(&(v, _), _)| lambda > 0.0 || took[v])
                .filter_map(|(&(v, w), &out0)| {
                    let k = nbr[v].len() as f64;
                    let mut m = [0.0; 3];
                    for &u in &nbr[v] {
                        for (a, b) in m.iter_mut().zip(pos[u as usize]) {
                            *a += b / k;
                        }
                    }
                    // Along the vertex normal only: a tangential step slides the collar up
                    // the emergence toward its far ring, reshaping it.
                    let p = pos[v];
                    let nv = normals[v];
                    let along = crate::linalg::dot(crate::linalg::sub(m, p), nv);
                    let q = [0, 1, 2].map(|i| p[i] + lambda * w * along * nv[i]);
                    let now = wall(q);
                    let too_far = match (now.0, out0) {
                        (Some(d), Some(d0)) => d > d0 + EMERGENCE_OUT_MM,
                        (None, Some(_)) => true,
                        _ => false,
                    };
                    (!too_far && (short(now) <= 0.005 || short(now) <= short(wall(p))))
                        .then_some((v, q))
                })
                .collect();
            took.fill(false);
            for (v, q) in step {
                pos[v] = q;
                moved[v] = true;
                took[v] = true;
            }
        }
    }
    for (o, p) in outer.positions.iter_mut().zip(&pos) {
        *o = p.map(|x| x as f32);
    }
    moved.iter().filter(|&&m| m).count()
}

/// Pushes the outer surface out where it is nearer than the minimum wall to the intaglio (or
/// behind it) until it is that far beyond it; the minimum is `min(min_thickness, 0.6 · h)` at
/// height `h` above the margin (the rim stays on the line). The wall is measured on dense
/// samples of the outer faces (every [`WALL_SAMPLE_MM`], so a face over a sharp edge of the
/// intaglio counts, not only its corners); each short sample asks the corners of its face to go
/// out by its shortfall (divided by the share of the move that gains on the wall), and the
/// surface moves by the smooth field that covers those needs ([`push::envelope`]) along smooth
/// directions ([`push_directions`]), so the anatomy is lifted, not crumpled. Up to
/// [`THICKEN_ROUNDS`] rounds. Where a face would still flip, the moves around it are evened
/// out ([`push::settle`]). `idx` indexes the intaglio.
fn thicken(
    outer: &mut TriMesh,
    rim: &[u32],
    idx: &crownsmith_metrics::SurfaceIndex,
    frame: &margin::MarginFrame,
    min_thickness: f64,
) -> Thickened {
    use crate::linalg::{dot, sub};
    use rayon::prelude::*;
    let mut out = Thickened::default();
    if min_thickness <= 0.0 || !idx.is_signed() {
        return out;
    }
    let mut fixed = vec![false; outer.positions.len()];
    for &v in rim {
        fixed[v as usize] = true;
    }
    let nbr = intaglio::vertex_rings(outer);
    let start: Vec<V3> = outer.positions.iter().map(|p| p.map(f64::from)).collect();
    let mut short_ever = vec![false; start.len()];
    // Per face: the least slack (wall − want, mm) it was last measured with, and how far its
    // corners moved since (mm). The wall is 1-Lipschitz in the point and the want 0.6-Lipschitz
    // in the height, so a face whose slack exceeds twice its move cannot have become short:
    // later rounds measure only the others (the same result, a fraction of the queries).
    let mut slack = vec![f64::NEG_INFINITY; outer.faces.len()];
    let mut drift = vec![0.0f64; outer.faces.len()];
    for round in 0..THICKEN_ROUNDS {
        let _g = tracing::debug_span!("thicken_round", round).entered();
        let old: Vec<V3> = outer.positions.iter().map(|p| p.map(f64::from)).collect();
        let closest = idx.closest_many(&old);
        let corner_dd: Vec<f64> = closest
            .iter()
            .map(|c| {
                c.map_or(f64::INFINITY, |c| {
                    if c.inside { c.distance } else { -c.distance }
                })
            })
            .collect();
        // Only faces with a corner nearer to the intaglio than the wall plus the face's
        // longest edge can have a thin point (the others have at least that slack).
        let mut measure = vec![false; outer.faces.len()];
        for (fi, f) in outer.faces.iter().enumerate() {
            let t = f.map(|i| old[i as usize]);
            let longest = (0..3)
                .map(|k| norm(sub(t[k], t[(k + 1) % 3])))
                .fold(0.0, f64::max);
            let nearest = f
                .iter()
                .map(|&i| corner_dd[i as usize])
                .fold(f64::INFINITY, f64::min);
            if nearest >= min_thickness + longest {
                (slack[fi], drift[fi]) = (nearest - longest - min_thickness, 0.0);
            } else {
                measure[fi] = slack[fi] - 2.0 * drift[fi] <= WALL_DONE_MM;
            }
        }
        let samples =
            crownsmith_mesh::sample::dense_samples(outer, WALL_SAMPLE_MM, 64, |f| measure[f]);
        // Per sample: (face, shortfall (want − wall; ≤ WALL_DONE_MM is not short), the way out
        // of the intaglio on the material side).
        let measured: Vec<(u32, f64, Option<V3>)> = samples
            .par_iter()
            .map(|s| {
                let h = frame.locate(s.point).h;
                let want = min_thickness.min(0.6 * h.max(0.0));
                // Farther than the minimum + 1 mm from the intaglio counts as thick.
                let Some(c) = idx.closest_within(s.point, min_thickness + 1.0) else {
                    return (s.face, want - (min_thickness + 1.0), None);
                };
                let dd = if c.inside { c.distance } else { -c.distance };
                // Below the margin plane nothing is short (the slack still counts).
                let shortfall = if h <= 0.0 {
                    (want - dd).min(0.0)
                } else {
                    want - dd
                };
                let away = (c.distance > 1e-9).then(|| {
                    let d = scale(sub(s.point, c.point), 1.0 / c.distance);
                    if c.inside { d } else { scale(d, -1.0) }
                });
                (s.face, shortfall, away)
            })
            .collect();
        {
            // The measured faces' slack, lowered by that of the faces around their corners
            // (a corner's sample is on one of its faces).
            let mut face_slack = vec![f64::INFINITY; outer.faces.len()];
            for &(f, shortfall, _) in &measured {
                let x = &mut face_slack[f as usize];
                *x = x.min(-shortfall);
            }
            let mut vertex_slack = vec![f64::INFINITY; old.len()];
            for (f, &x) in outer.faces.iter().zip(&face_slack) {
                for &v in f {
                    let y = &mut vertex_slack[v as usize];
                    *y = y.min(x);
                }
            }
            for (fi, f) in outer.faces.iter().enumerate() {
                if measure[fi] {
                    let corners = f
                        .iter()
                        .map(|&v| vertex_slack[v as usize])
                        .fold(f64::INFINITY, f64::min);
                    (slack[fi], drift[fi]) = (face_slack[fi].min(corners), 0.0);
                }
            }
        }
        let short: Vec<(u32, f64, Option<V3>)> = measured
            .into_iter()
            .filter(|m| m.1 > WALL_DONE_MM)
            .collect();
        tracing::debug!(
            short = short.len(),
            samples = samples.len(),
            "wall measured"
        );
        if short.is_empty() {
            break;
        }
        let dirs = {
            let _g = tracing::debug_span!("push_directions").entered();
            push_directions(outer, &old, &nbr, &closest, frame, min_thickness)
        };
        let mut need = vec![0.0f64; old.len()];
        for &(f, shortfall, away) in &short {
            for &v in &outer.faces[f as usize] {
                let v = v as usize;
                if fixed[v] {
                    continue;
                }
                let gain = away.map_or(1.0, |a| dot(dirs[v], a)).max(PUSH_MIN_GAIN);
                need[v] = need[v].max((shortfall / gain).min(PUSH_MAX_MM));
                short_ever[v] = true;
            }
        }
        let h: Vec<f64> = old.par_iter().map(|&p| frame.locate(p).h).collect();
        let d = {
            let _g = tracing::debug_span!("push_envelope").entered();
            push::envelope(&old, &outer.faces, &nbr, &need, &h, &fixed)
        };
        let mut new: Vec<V3> = (0..old.len())
            .map(|i| [0, 1, 2].map(|k| old[i][k] + d[i] * dirs[i][k]))
            .collect();
        let flipped = push::settle(&mut new, &old, &nbr, &outer.faces, &fixed);
        if flipped > 0 {
            tracing::debug!(flipped, "faces still flipped after evening out the moves");
        }
        for (p, q) in outer.positions.iter_mut().zip(&new) {
            *p = q.map(|x| x as f32);
        }
        for (f, d) in outer.faces.iter().zip(drift.iter_mut()) {
            *d += f
                .iter()
                .map(|&v| norm(sub(new[v as usize], old[v as usize])))
                .fold(0.0, f64::max);
        }
    }
    out.short_vertices = short_ever.iter().filter(|&&m| m).count();
    out.max_move_mm = outer
        .positions
        .iter()
        .zip(&start)
        .map(|(p, q)| norm(sub(p.map(f64::from), *q)))
        .fold(0.0, f64::max);
    out
}

/// The directions (unit, per vertex of `outer` at `old`) [`thicken`] moves along:
/// 1. each vertex's way out of the intaglio (from its `closest` intaglio point, on the material
///    side; the vertex normal where the intaglio is farther than the wall + 1 mm), smoothed over
///    [`push::NORMAL_RADIUS_MM`] along the surface — over a flat die top that is "up" for the
///    whole occlusal table, which lifts it as it is;
/// 2. below [`push::RIM_DIRECTION_MM`] above the margin, turned level (the component along the
///    margin frame's "up" faded out: a vertex there moves across the margin line at its own
///    height — lifted, it would stretch the faces from the rim over the intaglio's margin), and
///    smoothed again over [`push::LEVEL_RADIUS_MM`];
/// 3. below [`push::RIM_OWN_MM`], where that smooth direction gains less than
///    [`push::OBLIQUE_GAIN`] on the wall (an intaglio that flares out over the margin, as a
///    relieved one can), blended toward the vertex's own way out: the smooth field alone left
///    the emergence's first faces crossing such an intaglio (held-out teeth 11, 13, 32).
fn push_directions(
    outer: &TriMesh,
    old: &[V3],
    nbr: &[Vec<u32>],
    closest: &[Option<crownsmith_metrics::Closest>],
    frame: &margin::MarginFrame,
    min_thickness: f64,
) -> Vec<V3> {
    use crate::linalg::{dot, sub};
    // `w · a + (1 − w) · b`, normalised (`a` when that vanishes).
    let blend = |a: V3, b: V3, w: f64| {
        let m = [0, 1, 2].map(|k| w * a[k] + (1.0 - w) * b[k]);
        let l = norm(m);
        if l > 1e-9 { scale(m, 1.0 / l) } else { a }
    };
    let smoothstep = |x: f64| {
        let t = x.clamp(0.0, 1.0);
        t * t * (3.0 - 2.0 * t)
    };
    let normals = intaglio::vertex_normals(outer);
    let away: Vec<V3> = (0..old.len())
        .map(|i| match closest[i] {
            Some(c) if c.distance > 1e-9 && c.distance < min_thickness + 1.0 => {
                let d = scale(sub(old[i], c.point), 1.0 / c.distance);
                if c.inside { d } else { scale(d, -1.0) }
            }
            _ => normals[i],
        })
        .collect();
    let feet: Vec<margin::Foot> = old.iter().map(|&p| frame.locate(p)).collect();
    let smooth = push::smooth_directions(old, &outer.faces, nbr, &away, push::NORMAL_RADIUS_MM);
    let level: Vec<V3> = smooth
        .iter()
        .zip(&feet)
        .map(|(&s, foot)| {
            if foot.h >= push::RIM_DIRECTION_MM {
                return s;
            }
            let up = frame.up_at(foot.s);
            let flat = sub(s, scale(up, dot(s, up)));
            blend(s, flat, smoothstep(foot.h / push::RIM_DIRECTION_MM))
        })
        .collect();
    let level = push::smooth_directions(old, &outer.faces, nbr, &level, push::LEVEL_RADIUS_MM);
    level
        .iter()
        .zip(&feet)
        .zip(&away)
        .map(|((&s, foot), &a)| {
            if foot.h >= push::RIM_OWN_MM {
                return s;
            }
            let oblique = ((push::OBLIQUE_GAIN - dot(s, a)) / 0.4).clamp(0.0, 1.0);
            blend(
                s,
                a,
                1.0 - (1.0 - smoothstep(foot.h / push::RIM_OWN_MM)) * oblique,
            )
        })
        .collect()
}

/// Tapers moves into the surrounding surface, so a moved patch does not end in a step (a step
/// turns its faces, and [`unfold`] would take it back): for `rings` rounds every vertex neither
/// `fixed` nor `pinned` (the vertices whose moves are the sources) moves by `share` × the mean
/// displacement of its neighbours `nbr` where that is larger than its own, and is marked in
/// `moved`.
#[allow(clippy::too_many_arguments)]
fn taper(
    new: &mut [V3],
    old: &[V3],
    nbr: &[Vec<u32>],
    fixed: &[bool],
    pinned: &[bool],
    moved: &mut [bool],
    rings: usize,
    share: f64,
) {
    use crate::linalg::sub;
    for _ in 0..rings {
        let disp: Vec<V3> = new.iter().zip(old).map(|(n, o)| sub(*n, *o)).collect();
        for i in 0..old.len() {
            if fixed[i] || pinned[i] || nbr[i].is_empty() {
                continue;
            }
            let mut m = [0.0; 3];
            for &j in &nbr[i] {
                for k in 0..3 {
                    m[k] += disp[j as usize][k];
                }
            }
            let m = scale(m, share / nbr[i].len() as f64);
            if norm(m) > norm(disp[i]) + 1e-6 {
                new[i] = [0, 1, 2].map(|k| old[i][k] + m[k]);
                moved[i] = true;
            }
        }
    }
}

/// Faces smaller than this are slivers to [`unfold`], mm² (10 µm²).
const SLIVER_MM2: f64 = 1e-5;

/// Halves the moves (`old` → `new`) of the vertices of every face of `faces` that would turn by
/// more than 60° (flip, for a sliver under [`SLIVER_MM2`]) or shrink to half its area and under
/// [`SLIVER_MM2`], until none does; a vertex halved 12 times is put back,
/// and whatever still folds after 40 rounds goes back whole (taking a move back whole at once
/// leaves a step that folds the next face, and so on over the whole patch). `moved` is cleared
/// for the vertices put back.
fn unfold(new: &mut [V3], old: &[V3], moved: &mut [bool], faces: &[[u32; 3]]) {
    use crate::linalg::{cross, dot, sub};
    let normal = |t: [V3; 3]| cross(sub(t[1], t[0]), sub(t[2], t[0]));
    let bad_vertices = |new: &[V3], moved: &[bool]| {
        let mut bad = Vec::new();
        for f in faces {
            if !f.iter().any(|&i| moved[i as usize]) {
                continue;
            }
            let n0 = normal(f.map(|i| old[i as usize]));
            let n1 = normal(f.map(|i| new[i as usize]));
            let (l0, l1) = (norm(n0), norm(n1));
            // A sliver's normal means little: it may turn, not flip; a face may not shrink
            // to a sliver (a face that already is one may not shrink further).
            let turned = if 0.5 * l0 >= SLIVER_MM2 {
                dot(n0, n1) < 0.5 * l0 * l1
            } else {
                dot(n0, n1) <= 0.0
            };
            if turned || (0.5 * l1 < SLIVER_MM2 && l1 < 0.5 * l0) {
                bad.extend(f.iter().copied().filter(|&i| moved[i as usize]));
            }
        }
        bad.sort_unstable();
        bad.dedup();
        bad
    };
    let mut halved = vec![0u8; old.len()];
    for _ in 0..40 {
        let bad = bad_vertices(new, moved);
        if bad.is_empty() {
            break;
        }
        for i in bad {
            let i = i as usize;
            halved[i] += 1;
            if halved[i] >= 12 {
                new[i] = old[i];
                moved[i] = false;
            } else {
                new[i] = [0, 1, 2].map(|k| old[i][k] + 0.5 * (new[i][k] - old[i][k]));
            }
        }
    }
    loop {
        let undo = bad_vertices(new, moved);
        if undo.is_empty() {
            break;
        }
        for i in undo {
            new[i as usize] = old[i as usize];
            moved[i as usize] = false;
        }
    }
}

#[cfg(test)]
pub(crate) mod tests;
