//! Stage 7, adapt (model-frame mm: origin at the margin centroid, z toward the antagonist):
//! deform the finished crown's outer anatomy so that it meets the antagonist and the
//! neighbours at clinical target distances, within the material's minimum wall.
//!
//! The network only learns to avoid penetration (the thesis's best variant still penetrates in
//! 37.5 % of cases); CAD systems adapt the designed anatomy afterwards. This stage does that
//! deterministically on the outer surface only — the rim (on the margin line), the margin face
//! and the intaglio never move.
//!
//! # Method
//! For each surface (antagonist, then each neighbour) with a target band `[lo, hi]` of signed
//! distances (crown vertex → surface; negative = inside it):
//! 1. the outer vertices closer than `lo` are *violators*, each needing a move `e = t − d` away
//!    from the surface (`t` = the band's middle);
//! 2. the displacement field is `f(x) = max_j e_j · K(|x − x_j| / R_j)` with a compact C¹
//!    kernel that is flat (1) up to 0.4 R and falls to 0 at R as a biweight, and a radius
//!    that grows with the move, `R_j = 1.5 mm + 3 · e_j`: the cusp around a violator is
//!    *lowered* as a whole (its shape kept) rather than cut flat, and anatomy farther than
//!    `R_j` from every violator does not move;
//! 3. vertices move along one direction per target — the move-weighted mean of the first
//!    violators' ways out of the surface (kept horizontal for neighbours; −z or ∓x when they
//!    cancel) — weighted by a smoothstep of their height above the margin (0 below 0.5 mm, 1
//!    above 1.5 mm) so the rim stays on the margin line;
//! 4. distances are re-measured and each violator's amplitude grows by what it still lacks (at
//!    most [`MAX_ITERATIONS`] passes, at most 1.5 × the deepest violation and the move limit);
//!    every pass recomputes the field from the positions at entry, so nothing accumulates.
//!
//! An *open* contact (nearest vertex farther than `hi`) within the reach option is closed: an
//! open occlusal surface by scaling the outer anatomy's height about the margin until its
//! closest cusp meets the antagonist ([`height`]; every cusp keeps its shape), an open proximal
//! contact by a single kernel bump toward the neighbour at the nearest vertex; both are then
//! re-checked for penetration. Farther gaps are reported, not bridged. An overlap deeper than
//! [`AdaptOptions::max_move_mm`] anywhere (the rim band included) is not bent into place: that
//! target is left as designed and reported. A crown that sinks that deep into the antagonist
//! has its height scaled down to fit the bite first (at most to 0.6×, only when the wall keeps
//! its minimum), then is adapted; when that is not possible it is not adapted at all.
//!
//! Inside answers of the pseudo-normal test are confirmed by a ray along the target's way out
//! ([`SurfaceIndex::ray_leaves`]): open scans put crown vertices a few mm below an
//! antagonist's slope "inside" it, which a 0.05 mm move flips back to outside; unconfirmed,
//! they made good crowns look 2.5–3.5 mm deep in the bite.
//!
//! The wall under a moved vertex (outer → intaglio) is re-measured; where it would fall below
//! the material's minimum, the [`ConflictPolicy`] decides: keep the thickness (the move is cut
//! back and the violator frozen at what it got, the remaining penetration is reported) or keep
//! the contact (the thin spot is reported). A wall is never made thinner than
//! [`HARD_FLOOR_MM`]. The pipeline re-checks the moved solid and keeps the crown as designed
//! (with a warning) should adaptation have added crossing triangles on the outer surface.

use std::collections::{BTreeMap, BTreeSet};

use crownsmith_metrics::{OcclusalClass, ProximalClass, SurfaceIndex};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::finish::Finished;
use crate::finish::margin::MarginFrame;
use crate::linalg::{V3, dist2, dot, norm, sub};
use crate::qa::Side;

/// Passes of measure → move per surface.
pub const MAX_ITERATIONS: usize = 12;
/// Rounds of (bump toward an open contact, push out of the band's lower end) per target: a
/// round ends open above the band when the push-out overshoots, or short of it when the
/// contact lies low on the crown (1–1.5 mm above the margin, where the height weight lets the
/// bump move it by half or so); the next bumps again. 8 (2026-12-21; 3 left 4 of 46 proximal
/// contacts of held-out set v2 open by 0.007–0.04 mm with model 2.4.0).
pub const CLOSE_ROUNDS: usize = 8;

/// The thinnest wall the stage ever leaves under a vertex it moved, mm (either policy).
pub const HARD_FLOOR_MM: f64 = 0.1;

/// Inside a scan deeper than this counts as outside, mm: the stage looks deeper than QA's
/// 1.5 mm (metrics-v1 §4) because generated crowns can sink up to ~3 mm into the antagonist.
const SIGN_TRUST_MM: f64 = 3.5;

/// Length of the ray that confirms an inside answer, mm (past the deepest trusted depth).
const RAY_MM: f64 = 2.0 * SIGN_TRUST_MM;

/// Kernel radius `R = R0 + GROWTH · e`, mm. A growth of 2 (it was 3) keeps the field of a
/// large proximal move (1–1.5 mm) off the emergence band and the far side of the crown: on
/// the real held-out set, 3 folded 3 of 27 crowns when closing such contacts (the solid
/// crossed itself and the reaches had to be cut back), 2 folds none of them.
const R0_MM: f64 = 1.5;
const GROWTH: f64 = 2.0;

/// Height band of the margin weight (0 below, 1 above), mm.
const WEIGHT_FROM_MM: f64 = 0.5;
const WEIGHT_TO_MM: f64 = 1.5;

/// Smallest weight a violator's need is divided by (see `solve`).
const MIN_SOURCE_WEIGHT: f64 = 0.5;

/// Share of the kernel radius over which the kernel is flat.
const PLATEAU: f64 = 0.4;

/// Crown materials with a manufacturer-style minimum wall.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Material {
    /// Monolithic zirconia: 0.5 mm (default).
    #[default]
    Zirconia,
    /// Lithium disilicate (e.g. IPS e.max CAD): 1.0 mm.
    LithiumDisilicate,
    /// Temporary PMMA: 1.0 mm.
    Pmma,
}

impl Material {
    /// The material's minimum wall thickness, mm.
    pub fn min_thickness_mm(self) -> f64 {
        match self {
            Material::Zirconia => 0.5,
            Material::LithiumDisilicate | Material::Pmma => 1.0,
        }
    }

    /// Parses `zirconia`, `lithium-disilicate` (or `emax`), `pmma`.
    ///
    /// # Errors
    /// A message naming the accepted values.
    pub fn parse(s: &str) -> Result<Material, String> {
        match s.to_ascii_lowercase().as_str() {
            "zirconia" => Ok(Material::Zirconia),
            "lithium-disilicate" | "lithium_disilicate" | "emax" => Ok(Material::LithiumDisilicate),
            "pmma" => Ok(Material::Pmma),
            _ => Err(format!(
                "{s:?} is not a material (zirconia = 0.5 mm, lithium-disilicate = 1.0 mm, pmma = 1.0 mm)"
            )),
        }
    }
}

/// What wins when a contact target and the minimum wall cannot both be met.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConflictPolicy {
    /// Keep the minimum wall; the contact stays closer than its target and is reported
    /// (default: a crown that fractures is worse than one that needs a grind).
    #[default]
    KeepThickness,
    /// Reach the contact target; the wall may go below the minimum (never below
    /// [`HARD_FLOOR_MM`]) and the thin spot is reported.
    KeepContact,
}

/// Whether FDI tooth `fdi` is an incisor or a canine (position 1–3); 0 (unknown) is not.
pub fn is_anterior(fdi: u32) -> bool {
    fdi != 0 && (1..=3).contains(&(fdi % 10))
}

/// Adaptation settings; distances are signed (negative = inside the other surface), mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdaptOptions {
    /// Run the stage (default true).
    pub enabled: bool,
    /// Occlusal target band, mm (default 0 … +0.02: the thesis's "planned contact").
    pub occlusal_min_mm: f64,
    /// Upper end of the occlusal band, mm.
    pub occlusal_max_mm: f64,
    /// Proximal target band, mm (default −0.02 … 0: the thesis's "optimal" contact).
    pub proximal_min_mm: f64,
    /// Upper end of the proximal band, mm.
    pub proximal_max_mm: f64,
    /// An open occlusal contact at most this far beyond the band is raised into contact (the
    /// crown's height scaled up, see `height`; a bump where `fit_height` is off), mm (default
    /// 1.5, as the proximal reach: model 2.x crowns come out 0.5–1 mm low on its own synthetic
    /// held-out set, and one left a millimetre out of occlusion is of no use to a lab; 0 = never
    /// raise).
    pub occlusal_reach_mm: f64,
    /// The occlusal reach for an anterior tooth (FDI position 1–3), mm (default 0: an open
    /// anterior bite is reported, not raised). Incisors and canines meet their antagonist on the
    /// lingual slope, with an overjet and overbite the lab sets; raising the crown until its
    /// incisal edge meets the antagonist along the axis makes it too long (measured on the real
    /// held-out set v2 with model 2.4.0: +0.66 … +1.92 mm against the real crowns). The smaller
    /// of this and `occlusal_reach_mm` applies; a case without `tooth_fdi` uses
    /// `occlusal_reach_mm`.
    pub anterior_occlusal_reach_mm: f64,
    /// An open proximal contact at most this far beyond the band is closed, mm (default 1.5).
    pub proximal_reach_mm: f64,
    /// Largest move of the anatomy, mm (default 2.5, issue 23's real bites; 1.0 before
    /// 2026-12-22): a crown that sinks deeper into the antagonist or a neighbour does not fit
    /// the bite and is reported, not bent into place.
    pub max_move_mm: f64,
    /// Thickness vs contact.
    pub policy: ConflictPolicy,
    /// A crown deeper in the antagonist than `max_move_mm` has its outer anatomy scaled in
    /// height about the margin to fit the bite, then is adapted (default true; see `height`).
    pub fit_height: bool,
}

impl Default for AdaptOptions {
    fn default() -> Self {
        AdaptOptions {
            enabled: true,
            occlusal_min_mm: 0.0,
            occlusal_max_mm: 0.02,
            proximal_min_mm: -0.02,
            proximal_max_mm: 0.0,
            occlusal_reach_mm: 1.5,
            anterior_occlusal_reach_mm: 0.0,
            proximal_reach_mm: 1.5,
            max_move_mm: 2.5,
            policy: ConflictPolicy::KeepThickness,
            fit_height: true,
        }
    }
}

impl AdaptOptions {
    /// The cautious variant the pipeline falls back to when these options gave an invalid
    /// solid: reaches of at most 0.3 mm (occlusal) and 0.5 mm (proximal), no height fit.
    pub fn cautious(&self) -> AdaptOptions {
        AdaptOptions {
            occlusal_reach_mm: self.occlusal_reach_mm.min(0.3),
            proximal_reach_mm: self.proximal_reach_mm.min(0.5),
            fit_height: false,
            ..*self
        }
    }

    /// The options for tooth `fdi` (0 = unknown): an anterior tooth (FDI position 1–3) gets the
    /// smaller of the two occlusal reaches.
    pub fn for_tooth(&self, fdi: u32) -> AdaptOptions {
        if is_anterior(fdi) {
            AdaptOptions {
                occlusal_reach_mm: self.occlusal_reach_mm.min(self.anterior_occlusal_reach_mm),
                ..*self
            }
        } else {
            *self
        }
    }

    /// Checks ranges; the error names the field.
    ///
    /// # Errors
    /// `(field, reason)` for a value outside its range or an empty band.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let range = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((name, format!("{v} mm is not in {lo}–{hi} mm")))
            }
        };
        range("occlusal_min_mm", self.occlusal_min_mm, -0.3, 0.5)?;
        range("occlusal_max_mm", self.occlusal_max_mm, -0.3, 0.5)?;
        range("proximal_min_mm", self.proximal_min_mm, -0.3, 0.5)?;
        range("proximal_max_mm", self.proximal_max_mm, -0.3, 0.5)?;
        range("occlusal_reach_mm", self.occlusal_reach_mm, 0.0, 2.0)?;
        range(
            "anterior_occlusal_reach_mm",
            self.anterior_occlusal_reach_mm,
            0.0,
            2.0,
        )?;
        range("proximal_reach_mm", self.proximal_reach_mm, 0.0, 2.0)?;
        range("max_move_mm", self.max_move_mm, 0.0, 3.0)?;
        // A band needs some width: the stage aims at its middle and accepts either end.
        if self.occlusal_max_mm - self.occlusal_min_mm < 0.005 {
            return Err((
                "occlusal_max_mm",
                format!(
                    "the occlusal band {}…{} mm is narrower than 0.005 mm",
                    self.occlusal_min_mm, self.occlusal_max_mm
                ),
            ));
        }
        if self.proximal_max_mm - self.proximal_min_mm < 0.005 {
            return Err((
                "proximal_max_mm",
                format!(
                    "the proximal band {}…{} mm is narrower than 0.005 mm",
                    self.proximal_min_mm, self.proximal_max_mm
                ),
            ));
        }
        Ok(())
    }
}

/// What the other surfaces are, model-frame mm, prepared for distance queries.
pub struct Surroundings {
    /// The antagonist crop (`None` without triangles near the crown).
    pub antagonist: Option<SurfaceIndex>,
    /// The neighbours found, by side (triangle meshes only).
    pub neighbours: Vec<(Side, SurfaceIndex)>,
}

/// One contact before and after adaptation, mm (signed: negative = inside the other surface).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactChange {
    /// Minimum signed distance before, mm.
    pub before_mm: f64,
    /// Minimum signed distance after, mm.
    pub after_mm: f64,
    /// Deepest penetration after, mm (≥ 0).
    pub penetration_after_mm: f64,
    /// The target band, mm.
    pub target_mm: [f64; 2],
    /// `after_mm` lies in the band.
    pub met: bool,
    /// Outer-surface area within 0.01 mm of the band's upper end or closer (the contact
    /// patches), mm².
    pub contact_area_mm2: f64,
    /// Height above the margin of the vertex closest to (or deepest in) the surface after
    /// adaptation, mm: below 0.5 mm the crown does not move (the rim stays on the line).
    pub closest_height_mm: f64,
}

/// A proximal contact by side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProximalChange {
    /// Which neighbour.
    pub side: Side,
    /// Before/after.
    pub contact: ContactChange,
    /// Class after adaptation.
    pub class: ProximalClass,
}

/// What adaptation changed, model-frame mm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptReport {
    /// Against the antagonist (`None` when there was none near the crown).
    pub occlusal: Option<ContactChange>,
    /// Occlusal class after adaptation.
    pub occlusal_class: Option<OcclusalClass>,
    /// One per neighbour found.
    pub proximal: Vec<ProximalChange>,
    /// Largest vertex displacement, mm.
    pub max_displacement_mm: f64,
    /// Outer-surface area whose vertices moved more than 0.005 mm, mm².
    pub moved_area_mm2: f64,
    /// The minimum wall applied, mm.
    pub min_thickness_required_mm: f64,
    /// Thinnest wall under a moved vertex after adaptation, mm (`None`: nothing moved or no
    /// intaglio).
    pub min_thickness_moved_mm: Option<f64>,
    /// Where, model-frame mm.
    pub min_thickness_location_model_mm: Option<V3>,
    /// Vertices whose move the minimum wall cut back (policy keep-thickness).
    pub thickness_limited_vertices: usize,
    /// Vertices left below the minimum wall (policy keep-contact).
    pub thin_vertices: usize,
    /// The policy applied.
    pub policy: ConflictPolicy,
    /// Targets that were not met, and the height fit when one was made, in words.
    pub conflicts: Vec<String>,
    /// The height scale of the outer anatomy about the margin when the crown was fitted to the
    /// bite (`None`: not needed or not possible).
    pub height_scale: Option<f64>,
}

/// Thickness guard: the intaglio index and the minimum wall.
struct Wall<'a> {
    intaglio: Option<&'a SurfaceIndex>,
    min: f64,
    policy: ConflictPolicy,
}

impl Wall<'_> {
    /// Required wall at height `h` above the margin (as the finish stage's thickening).
    fn required(&self, h: f64) -> f64 {
        self.min.min(0.6 * h.max(0.0))
    }

    /// Wall under `p`, mm (`+∞` without an intaglio).
    fn at(&self, p: V3) -> f64 {
        match self.intaglio {
            // The intaglio faces the die: the crown material is its "inside".
            Some(i) => -i.signed_distance_unbounded(p),
            None => f64::INFINITY,
        }
    }
}

/// One adaptation target.
struct Target<'a> {
    surface: &'a SurfaceIndex,
    /// Unit move direction away from the surface.
    dir: V3,
    lo: f64,
    hi: f64,
    reach: f64,
    /// Which outer vertices face this surface.
    select: &'a (dyn Fn(V3) -> bool + Sync),
    /// Moves stay in the occlusal plane (neighbours).
    horizontal: bool,
    /// Largest amplitude, mm.
    max_move: f64,
    /// The outer surface's faces (indices into the positions adapted): contacts are judged on
    /// their interiors too, as QA judges them ([`deepen`]).
    faces: &'a [[u32; 3]],
    /// The faces of each vertex ([`vertex_faces`] of `faces`, built once per adaptation).
    vertex_faces: &'a (Vec<usize>, Vec<u32>),
}

fn smoothstep(x: f64) -> f64 {
    let t = x.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The kernel of the squared relative distance `s2 = (|x − x_j| / R)²`: 1 up to
/// [`PLATEAU`], then a biweight falling to 0 at 1 (C¹ at both ends).
fn kernel(s2: f64) -> f64 {
    if s2 >= 1.0 {
        return 0.0;
    }
    let s = s2.sqrt();
    if s <= PLATEAU {
        return 1.0;
    }
    let u = (s - PLATEAU) / (1.0 - PLATEAU);
    (1.0 - u * u) * (1.0 - u * u)
}

fn signed(surface: &SurfaceIndex, p: V3, max: f64, out: V3) -> Option<f64> {
    signed_away(surface, p, max, out).map(|(d, _)| d)
}

/// Signed distance and the unit direction that leads away from the surface (out of it for a
/// point inside, further from it for a point outside; `None` at the surface itself).
///
/// An inside answer of the pseudo-normal test is confirmed by a ray along `out` (the target's
/// way out, e.g. −z away from the antagonist): the point is inside only if that ray leaves the
/// surface ([`SurfaceIndex::ray_leaves`]). Open scans fool the pseudo-normal test a few mm from
/// their surface (a crown vertex under an antagonist's cusp slope read as 2.5–3.5 mm "inside",
/// flipping to outside with a 0.05 mm move); such points count as outside.
fn signed_away(surface: &SurfaceIndex, p: V3, max: f64, out: V3) -> Option<(f64, Option<V3>)> {
    let c = surface.closest_within(p, max)?;
    let inside =
        c.inside && c.distance <= SIGN_TRUST_MM && surface.ray_leaves(p, out, RAY_MM) == Some(true);
    let v = if inside {
        sub(c.point, p)
    } else {
        sub(p, c.point)
    };
    let l = norm(v);
    let dir = (l > 1e-9).then(|| [v[0] / l, v[1] / l, v[2] / l]);
    Some((if inside { -c.distance } else { c.distance }, dir))
}

/// Adapts `finished` in place (its outer vertices in `mesh`, `outer` and `outer_surface`).
/// `margin` is the resampled margin and `axis` the insertion axis (unit), model-frame mm;
/// `min_thickness_mm` the material's minimum wall.
pub(crate) fn adapt(
    finished: &mut Finished,
    margin: &[V3],
    axis: V3,
    surroundings: &Surroundings,
    min_thickness_mm: f64,
    options: &AdaptOptions,
) -> AdaptReport {
    let n = finished.outer_surface.positions.len();
    let mut pos: Vec<V3> = finished
        .outer_surface
        .positions
        .iter()
        .map(|p| p.map(f64::from))
        .collect();
    let start = pos.clone();
    let faces = finished.outer_surface.faces.clone();
    let vf = vertex_faces(&faces, pos.len());
    let span = tracing::debug_span!("adapt_setup").entered();
    let frame = MarginFrame::new(margin, axis);
    let heights: Vec<f64> = pos
        .par_iter()
        .map(|p| frame.as_ref().map_or(f64::INFINITY, |f| f.locate(*p).h))
        .collect();
    let weight: Vec<f64> = heights
        .iter()
        .map(|h| smoothstep((h - WEIGHT_FROM_MM) / (WEIGHT_TO_MM - WEIGHT_FROM_MM)))
        .collect();
    let intaglio = finished.intaglio_index.clone();
    drop(span);
    let wall = Wall {
        intaglio: intaglio.as_deref().filter(|i| i.is_signed()),
        min: min_thickness_mm,
        policy: options.policy,
    };
    let mut report = AdaptReport {
        occlusal: None,
        occlusal_class: None,
        proximal: Vec::new(),
        max_displacement_mm: 0.0,
        moved_area_mm2: 0.0,
        min_thickness_required_mm: min_thickness_mm,
        min_thickness_moved_mm: None,
        min_thickness_location_model_mm: None,
        thickness_limited_vertices: 0,
        thin_vertices: 0,
        policy: options.policy,
        conflicts: Vec::new(),
        height_scale: None,
    };
    let mut limited = vec![false; n];
    let mut thin = vec![false; n];
    let all = |_: V3| true;
    // The occlusal distances after the first occlusal pass, with the positions they belong to.
    let mut occlusal_cache: Option<(Vec<V3>, Vec<Option<f64>>)> = None;
    let mut unfit = false;
    if let Some(ant) = surroundings.antagonist.as_ref().filter(|a| !a.is_empty()) {
        let t = Target {
            surface: ant,
            dir: [0.0, 0.0, -1.0],
            lo: options.occlusal_min_mm,
            hi: options.occlusal_max_mm,
            reach: options.occlusal_reach_mm,
            select: &all,
            horizontal: false,
            max_move: options.max_move_mm,
            faces: &faces,
            vertex_faces: &vf,
        };
        let _g = tracing::debug_span!("adapt_occlusal").entered();
        let mut d0 = distances(&t, &pos, None);
        let before = min_of(&d0);
        // The same contact as QA reads it (face interiors too), for the report.
        let before_reported = min_of(&reported(&t, &pos, &d0));
        let mid = 0.5 * (t.lo + t.hi);
        // A crown that sinks deeper than the move limit into the antagonist does not fit the
        // bite as it is: its height is scaled to fit (see `height`) when that keeps the wall;
        // otherwise nothing is adapted (moving the neighbours' sides could push it deeper).
        unfit = before.is_some_and(|m| mid - m > t.max_move);
        if unfit && options.fit_height {
            let _h = tracing::debug_span!("adapt_height_fit").entered();
            match height::fit(ant, &mut pos, &heights, &wall, mid, 0.5 * t.max_move) {
                Ok(f) => {
                    report.height_scale = Some(f.scale);
                    report.conflicts.push(format!(
                        "occlusal: the crown sank {:.2} mm into the antagonist, more than the {:.2} mm adaptation limit; its anatomy was lowered by scaling its height above the margin ×{:.3} (deepest {:.2} mm after), then adapted",
                        -f.before_mm, t.max_move, f.scale, -f.after_mm
                    ));
                    d0 = distances(&t, &pos, None);
                    unfit = false;
                }
                Err(height::NoFit::TooDeep(after)) => report.conflicts.push(format!(
                    "occlusal: even scaled to ×{:.2} of its height the crown would sink {:.2} mm into the antagonist",
                    height::MIN_SCALE, -after
                )),
                Err(height::NoFit::Wall(s)) => report.conflicts.push(format!(
                    "occlusal: fitting the bite needs the crown's height scaled ×{s:.3}, which would thin the wall under the {:.2} mm minimum",
                    wall.min
                )),
            }
        }
        // An open occlusal surface within reach is raised the same way: its height scaled up
        // until the closest cusp meets the antagonist (no bump on one cusp).
        if options.fit_height
            && !unfit
            && before.is_some_and(|m| m > t.hi)
            && let Some(s) = height::raise(ant, &mut pos, &d0, &heights, &wall, mid, t.reach)
        {
            report.height_scale = Some(s);
            d0 = distances(&t, &pos, None);
        }
        let entry = pos.clone();
        solve(
            &t,
            &d0,
            &mut pos,
            &weight,
            &heights,
            &wall,
            &mut limited,
            &mut thin,
        );
        let d1 = distances(&t, &pos, Some((&entry, &d0)));
        // `before` is the contact as predicted, ahead of any height fit.
        let c = change(
            &t,
            &reported(&t, &pos, &d1),
            &heights,
            &finished.outer_surface,
            before_reported,
        );
        report.occlusal = c.after_mm.is_finite().then_some(c);
        occlusal_cache = Some((pos.clone(), d1));
    }
    let pos_x = |p: V3| p[0] > 0.0;
    let neg_x = |p: V3| p[0] <= 0.0;
    for (side, surf) in &surroundings.neighbours {
        let _g = tracing::debug_span!("adapt_proximal").entered();
        let (dir, select): (V3, &(dyn Fn(V3) -> bool + Sync)) = match side {
            Side::PositiveX => ([-1.0, 0.0, 0.0], &pos_x),
            Side::NegativeX => ([1.0, 0.0, 0.0], &neg_x),
        };
        let t = Target {
            surface: surf,
            dir,
            lo: options.proximal_min_mm,
            hi: options.proximal_max_mm,
            reach: options.proximal_reach_mm,
            select,
            horizontal: true,
            max_move: options.max_move_mm,
            faces: &faces,
            vertex_faces: &vf,
        };
        let d0 = distances(&t, &pos, None);
        let entry = pos.clone();
        if !unfit {
            solve(
                &t,
                &d0,
                &mut pos,
                &weight,
                &heights,
                &wall,
                &mut limited,
                &mut thin,
            );
        }
        // A neighbour out of reach is still reported (an open contact, with its gap).
        let d1 = distances(&t, &pos, Some((&entry, &d0)));
        let contact = change(
            &t,
            &reported(&t, &pos, &d1),
            &heights,
            &finished.outer_surface,
            min_of(&reported(&t, &entry, &d0)),
        );
        if contact.after_mm.is_finite() {
            report.proximal.push(ProximalChange {
                side: *side,
                contact,
                class: ProximalClass::of(contact.after_mm),
            });
        }
    }
    // The proximal moves run along x and may have brought a cusp slope back down onto the
    // antagonist: one more occlusal pass, and the final occlusal figures.
    if let Some(ant) = surroundings.antagonist.as_ref().filter(|a| !a.is_empty()) {
        let t = Target {
            surface: ant,
            dir: [0.0, 0.0, -1.0],
            lo: options.occlusal_min_mm,
            hi: options.occlusal_max_mm,
            reach: 0.0,
            select: &all,
            horizontal: false,
            max_move: options.max_move_mm,
            faces: &faces,
            vertex_faces: &vf,
        };
        let cached = |pos: &[V3], cache: &Option<(Vec<V3>, Vec<Option<f64>>)>| match cache {
            Some((p, d)) => distances(&t, pos, Some((p, d))),
            None => distances(&t, pos, None),
        };
        let mut d = cached(&pos, &occlusal_cache);
        if !report.proximal.is_empty() && !unfit {
            let entry = pos.clone();
            solve(
                &t,
                &d,
                &mut pos,
                &weight,
                &heights,
                &wall,
                &mut limited,
                &mut thin,
            );
            d = distances(&t, &pos, Some((&entry, &d)));
        }
        if let Some(o) = report.occlusal.as_mut() {
            let after = change(
                &t,
                &reported(&t, &pos, &d),
                &heights,
                &finished.outer_surface,
                Some(o.before_mm),
            );
            *o = after;
            report.occlusal_class = Some(OcclusalClass::of(after.after_mm));
        }
    }
    // Report and write back.
    let moved: Vec<f64> = pos
        .iter()
        .zip(&start)
        .map(|(a, b)| norm(sub(*a, *b)))
        .collect();
    report.max_displacement_mm = moved.iter().copied().fold(0.0, f64::max);
    report.moved_area_mm2 = vertex_area(&finished.outer_surface, |i| moved[i] > 0.005);
    report.thickness_limited_vertices = limited.iter().filter(|&&l| l).count();
    report.thin_vertices = thin.iter().filter(|&&l| l).count();
    if wall.intaglio.is_some() {
        // Over the vertices that really moved, above the rim band (the rim itself has no wall).
        let thinnest = (0..n)
            .filter(|&i| moved[i] > 0.005 && heights[i] >= WEIGHT_FROM_MM)
            .map(|i| (wall.at(pos[i]), pos[i]))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((t, p)) = thinnest {
            report.min_thickness_moved_mm = Some(t);
            report.min_thickness_location_model_mm = Some(p);
        }
    }
    conflicts(&mut report, options);
    for (i, p) in pos.iter().enumerate() {
        let q = p.map(|v| v as f32);
        finished.outer_surface.positions[i] = q;
        finished.mesh.positions[i] = q;
        finished.outer[i] = *p;
    }
    report
}

/// Runs one target to convergence; returns the minimum signed distance before (`None` when no
/// selected vertex is within reach of the surface). `deepest` is the minimum over every
/// selected vertex, movable or not: a target deeper than the move limit is left alone.
///
/// Every pass recomputes the whole field from the positions at entry (`base`), with one
/// amplitude per violator that grows by its remaining violation: a vertex never moves more
/// than the largest amplitude, however many passes run. A violator whose move the wall cut back
/// is frozen (its neighbourhood must not keep moving for a vertex that cannot).
#[allow(clippy::too_many_arguments)]
fn solve(
    t: &Target<'_>,
    d0: &[Option<f64>],
    pos: &mut [V3],
    weight: &[f64],
    heights: &[f64],
    wall: &Wall<'_>,
    limited: &mut [bool],
    thin: &mut [bool],
) -> Option<f64> {
    let mid = 0.5 * (t.lo + t.hi);
    // Vertices that can be involved: selected, movable, and near the surface (or inside it,
    // as deep as a penetration is believed).
    let horizon = (t.hi + t.reach + 1.0).max(SIGN_TRUST_MM);
    let deepest = min_of(d0).unwrap_or(f64::INFINITY);
    let cand: Vec<usize> = (0..pos.len())
        .filter(|&i| weight[i] > 0.0 && d0[i].is_some_and(|d| d.abs() <= horizon))
        .collect();
    let measure = |pos: &[V3]| -> Vec<(usize, f64, Option<V3>)> {
        let mut m: Vec<(usize, f64, Option<V3>)> = cand
            .par_iter()
            .filter_map(|&i| signed_away(t.surface, pos[i], horizon, t.dir).map(|(d, a)| (i, d, a)))
            .collect();
        deepen(t, pos, &mut m, horizon, t.lo);
        m
    };
    let m0 = measure(pos);
    let &(argmin, before, way_min) = m0.iter().min_by(|a, b| a.1.total_cmp(&b.1))?;
    if mid - deepest.min(before) > t.max_move {
        // Deeper than adaptation may move: left as designed and reported (see `conflicts`).
        return Some(before);
    }
    // Bump toward an open contact, push out of the lower end of the band; on a coarse mesh
    // the push-out can overshoot past the band's upper end (the contact vertex's neighbours
    // follow it), so an open result within reach gets up to CLOSE_ROUNDS − 1 more rounds.
    let mut now = (argmin, before, way_min);
    for round in 0..CLOSE_ROUNDS {
        // An open contact within reach: one bump toward the surface at the nearest vertex first.
        let (argmin, current, way_min) = now;
        if current > t.hi && t.reach > 0.0 && current - mid <= t.reach {
            let e = mid - current;
            let dir = way_min.filter(|a| dot(*a, t.dir) > 0.3).unwrap_or(t.dir);
            let base = pos.to_vec();
            apply(
                dir,
                &[(base[argmin], e, radius(e))],
                &base,
                &walls_at(base.len()),
                pos,
                weight,
                heights,
                wall,
                limited,
                thin,
            );
        } else if round > 0 {
            break;
        }
        // Then push everything closer than the band's lower end out to its middle.
        let base = pos.to_vec();
        let base_walls = walls_at(base.len());
        let mut amp: BTreeMap<usize, f64> = BTreeMap::new();
        let mut frozen: BTreeSet<usize> = BTreeSet::new();
        let mut dir: Option<V3> = None;
        let mut pending = false;
        let cap = (1.5 * (mid - current.min(t.lo)).max(0.0) + 1e-3).min(t.max_move + 1e-3);
        for _ in 0..MAX_ITERATIONS {
            let m = measure(pos);
            let viol: Vec<(usize, f64, Option<V3>)> =
                m.into_iter().filter(|x| x.1 < t.lo).collect();
            if viol.is_empty() && !pending {
                break;
            }
            // One direction for the target: the move-weighted mean of the first violators' ways
            // out of the surface (the stage's axis when they cancel or point sideways).
            let dir = *dir.get_or_insert_with(|| {
                let mut way = [0.0; 3];
                for &(_, d, a) in &viol {
                    if let Some(a) = a {
                        for k in 0..3 {
                            way[k] += (mid - d) * a[k];
                        }
                    }
                }
                if t.horizontal {
                    // A neighbour is pushed against along the arch, never up into the bite.
                    way[2] = 0.0;
                }
                let l = norm(way);
                if l > 1e-9 && dot(way, t.dir) / l > 0.5 {
                    [way[0] / l, way[1] / l, way[2] / l]
                } else {
                    t.dir
                }
            });
            let mut grew = false;
            for &(i, d, _) in &viol {
                if frozen.contains(&i) {
                    continue;
                }
                // What the vertex still needs, in field units (the weight scales its move; near
                // the rim the weight is small and the vertex is left short rather than the field
                // blown up around it). No amplitude exceeds 1.5 × the deepest violation at entry.
                let w = weight[i].max(MIN_SOURCE_WEIGHT);
                let need = (mid - d) / w;
                let done = dot(sub(pos[i], base[i]), dir) / w;
                let a = amp.entry(i).or_insert(done.max(0.0));
                let next = (*a + need).min(cap);
                grew |= next > *a + 1e-6;
                *a = next;
            }
            if !grew && !pending {
                break;
            }
            tracing::debug!(
                min = viol.iter().map(|v| v.1).fold(f64::INFINITY, f64::min),
                violators = viol.len(),
                frozen = frozen.len(),
                "adapt pass"
            );
            let sources = cover(&amp, &base);
            pos.copy_from_slice(&base);
            let clamped = apply(
                dir,
                &sources,
                &base,
                &base_walls,
                pos,
                weight,
                heights,
                wall,
                limited,
                thin,
            );
            // A violator the wall held back keeps the move it got, and so does its neighbourhood
            // (no crease around a vertex that cannot follow); the next pass re-applies.
            pending = false;
            for i in clamped {
                if let Some(a) = amp.get_mut(&i)
                    && frozen.insert(i)
                {
                    *a = dot(sub(pos[i], base[i]), dir).max(0.0) / weight[i].max(MIN_SOURCE_WEIGHT);
                    pending = true;
                }
            }
        }
        let Some(&m) = measure(pos).iter().min_by(|a, b| a.1.total_cmp(&b.1)) else {
            break;
        };
        now = m;
        if now.1 <= t.hi {
            break;
        }
    }
    Some(before)
}

/// Spacing of the lattice [`deepen`] measures a face's interior on, mm (QA's).
const FACE_SPACING_MM: f64 = crate::qa::DEFAULT_SAMPLE_SPACING_MM;
/// Most lattice steps along a face's longest edge in [`deepen`].
const MAX_FACE_STEPS: usize = 6;

/// The faces of each vertex (CSR: `(start, faces)`, `faces[start[v]..start[v + 1]]`).
fn vertex_faces(faces: &[[u32; 3]], n: usize) -> (Vec<usize>, Vec<u32>) {
    let mut start = vec![0usize; n + 1];
    for f in faces {
        for &v in f {
            if (v as usize) < n {
                start[v as usize + 1] += 1;
            }
        }
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut out = vec![0u32; start[n]];
    for (fi, f) in faces.iter().enumerate() {
        for &v in f {
            if (v as usize) < n {
                out[fill[v as usize]] = fi as u32;
                fill[v as usize] += 1;
            }
        }
    }
    (start, out)
}

/// Judges contacts between the vertices too: a face of measured vertices (`m`: vertex, signed
/// distance, way out) whose interior can come below `below` (the band's lower end while
/// solving, its upper end for the figures reported) — its lowest corner within its longest edge
/// of it (a distance changes by at most the distance moved) — is
/// measured on a lattice of [`FACE_SPACING_MM`], and each of its measured corners takes the
/// face's deepest value and way out where that is deeper than its own. So a face that dips into
/// the other surface between its corners makes them violators, and the push moves the face out
/// as a whole (QA measures the same lattice).
fn deepen(
    t: &Target<'_>,
    pos: &[V3],
    m: &mut [(usize, f64, Option<V3>)],
    horizon: f64,
    below: f64,
) {
    let vf = t.vertex_faces;
    let mut slot = std::collections::HashMap::with_capacity(m.len());
    for (k, x) in m.iter().enumerate() {
        slot.insert(x.0, k);
    }
    let mut faces: Vec<u32> = Vec::new();
    for x in m.iter() {
        let (a, b) = (vf.0[x.0], vf.0[x.0 + 1]);
        faces.extend_from_slice(&vf.1[a..b]);
    }
    faces.sort_unstable();
    faces.dedup();
    let lowest = |f: &[u32; 3]| {
        f.iter()
            .filter_map(|v| slot.get(&(*v as usize)).map(|&k| m[k].1))
            .fold(f64::INFINITY, f64::min)
    };
    let deepest: Vec<(u32, f64, Option<V3>)> = faces
        .par_iter()
        .filter_map(|&fi| {
            let f = t.faces[fi as usize];
            let p = f.map(|v| pos[v as usize]);
            let longest = (0..3)
                .map(|k| norm(sub(p[(k + 1) % 3], p[k])))
                .fold(0.0f64, f64::max);
            if lowest(&f) - longest >= below {
                return None;
            }
            let n = ((longest / FACE_SPACING_MM).ceil() as usize).clamp(1, MAX_FACE_STEPS);
            let nf = n as f64;
            let mut best: Option<(f64, Option<V3>)> = None;
            for i in 0..n {
                for j in 0..n - i {
                    for (u, w) in [
                        (i as f64 + 1.0 / 3.0, j as f64 + 1.0 / 3.0),
                        (i as f64 + 2.0 / 3.0, j as f64 + 2.0 / 3.0),
                    ] {
                        if u + w > nf {
                            continue;
                        }
                        let (u, w) = (u / nf, w / nf);
                        let q =
                            [0, 1, 2].map(|k| (1.0 - u - w) * p[0][k] + u * p[1][k] + w * p[2][k]);
                        if let Some((d, a)) = signed_away(t.surface, q, horizon, t.dir)
                            && best.is_none_or(|b| d < b.0)
                        {
                            best = Some((d, a));
                        }
                    }
                }
            }
            best.map(|(d, a)| (fi, d, a))
        })
        .collect();
    for (fi, d, a) in deepest {
        for v in t.faces[fi as usize] {
            if let Some(&k) = slot.get(&(v as usize))
                && d < m[k].1
            {
                m[k].1 = d;
                m[k].2 = a;
            }
        }
    }
}

/// Kernel radius for a move `e`, mm.
fn radius(e: f64) -> f64 {
    R0_MM + GROWTH * e.abs()
}

/// The violators that matter: sorted by amplitude, each kept only when the kept ones do not
/// already ask at least as much at its place. Returns (position, amplitude, radius).
fn cover(amp: &BTreeMap<usize, f64>, pos: &[V3]) -> Vec<(V3, f64, f64)> {
    let mut m: Vec<(usize, f64)> = amp.iter().map(|(&i, &e)| (i, e)).collect();
    m.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
    let mut kept: Vec<(V3, f64, f64)> = Vec::new();
    for (i, e) in m {
        let p = pos[i];
        let covered = kept.iter().any(|&(q, ek, r)| {
            ek.signum() == e.signum() && (ek * kernel(dist2(p, q) / (r * r))).abs() >= e.abs()
        });
        if !covered {
            kept.push((p, e, radius(e)));
        }
    }
    kept
}

/// Lazily computed walls under the `base` positions of one field (see [`apply`]).
fn walls_at(n: usize) -> Vec<std::sync::OnceLock<f64>> {
    (0..n).map(|_| std::sync::OnceLock::new()).collect()
}

/// Sets every vertex to its `base` position moved by the kernel field of `sources` (position,
/// amplitude, radius; all of one sign) along `dir`, within the wall policy. Returns the
/// vertices whose move the wall cut back. `base_walls` caches the wall under each `base`
/// position across the passes over one base. Vertices run in parallel (each is independent).
#[allow(clippy::too_many_arguments)]
fn apply(
    dir: V3,
    sources: &[(V3, f64, f64)],
    base: &[V3],
    base_walls: &[std::sync::OnceLock<f64>],
    pos: &mut [V3],
    weight: &[f64],
    heights: &[f64],
    wall: &Wall<'_>,
    limited: &mut [bool],
    thin: &mut [bool],
) -> Vec<usize> {
    let rmax = sources.iter().map(|s| s.2).fold(0.0, f64::max);
    let (lo_box, hi_box) = sources.iter().fold(
        ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
        |(lo, hi), (p, _, _)| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1]), lo[2].min(p[2])],
                [hi[0].max(p[0]), hi[1].max(p[1]), hi[2].max(p[2])],
            )
        },
    );
    /// A vertex's new position and whether the wall cut it back (`limited` under
    /// keep-thickness) or it stays thin (keep-contact).
    struct Moved {
        to: V3,
        clamped: bool,
        limited: bool,
        thin: bool,
    }
    let moves: Vec<Option<Moved>> = (0..pos.len())
        .into_par_iter()
        .map(|i| {
            let p = base[i];
            if weight[i] <= 0.0
                || (0..3).any(|k| p[k] < lo_box[k] - rmax || p[k] > hi_box[k] + rmax)
            {
                return None;
            }
            let f = sources
                .iter()
                .map(|&(q, e, r)| e * kernel(dist2(p, q) / (r * r)))
                .max_by(|a, b| a.abs().total_cmp(&b.abs()))
                .unwrap_or(0.0);
            let s = f * weight[i];
            if s.abs() < 1e-7 {
                return None;
            }
            let moved = |s: f64| [p[0] + s * dir[0], p[1] + s * dir[1], p[2] + s * dir[2]];
            let mut m = Moved {
                to: moved(s),
                clamped: false,
                limited: false,
                thin: false,
            };
            if wall.intaglio.is_some() {
                let need = wall.required(heights[i]);
                let floor = match wall.policy {
                    ConflictPolicy::KeepThickness => need,
                    ConflictPolicy::KeepContact => need.min(HARD_FLOOR_MM),
                };
                let start = *base_walls[i].get_or_init(|| wall.at(p));
                let after = wall.at(m.to);
                if after < floor && after < start {
                    // Cut the move back to where the wall is `floor` (bisection on the step).
                    let (mut a, mut b) = (0.0, 1.0);
                    for _ in 0..12 {
                        let h = 0.5 * (a + b);
                        if wall.at(moved(s * h)) >= floor {
                            a = h;
                        } else {
                            b = h;
                        }
                    }
                    m.to = moved(s * a);
                    m.clamped = true;
                    m.limited = wall.policy == ConflictPolicy::KeepThickness;
                }
                m.thin = wall.policy == ConflictPolicy::KeepContact && wall.at(m.to) < need;
            }
            Some(m)
        })
        .collect();
    let mut clamped = Vec::new();
    for (i, m) in moves.into_iter().enumerate() {
        let Some(m) = m else { continue };
        if m.clamped {
            clamped.push(i);
        }
        limited[i] |= m.limited;
        thin[i] |= m.thin;
        pos[i] = m.to;
    }
    clamped
}

/// Signed distances of the selected vertices to the target's surface (`None`: not selected;
/// `+∞`: farther than the bound below, when any vertex is nearer). With `previous` (positions
/// and their distances), only the vertices that moved since are measured again.
fn distances(
    t: &Target<'_>,
    pos: &[V3],
    previous: Option<(&[V3], &[Option<f64>])>,
) -> Vec<Option<f64>> {
    // Bounded queries (the BVH descent stops early): past the bound a vertex takes part in
    // nothing — not a candidate of `solve` (|d| ≤ its horizon), not a contact, not a height
    // raise's candidate (≤ nearest + reach + 0.5 with nearest ≤ hi + reach) — so it gets +∞;
    // only when no vertex is that near are all measured exactly (the minimum is reported).
    let bound = (t.hi + 2.0 * t.reach + 1.0).max(SIGN_TRUST_MM) + 1.0;
    let run = |bound: f64| -> Vec<Option<f64>> {
        (0..pos.len())
            .into_par_iter()
            .map(|i| {
                let p = pos[i];
                if let Some((q, d)) = previous
                    && q[i] == p
                    && d[i].is_some() == (t.select)(p)
                    && d[i].is_some_and(|d| d.is_finite())
                {
                    return d[i];
                }
                if (t.select)(p) {
                    Some(signed(t.surface, p, bound, t.dir).unwrap_or(f64::INFINITY))
                } else {
                    None
                }
            })
            .collect()
    };
    let d = run(bound);
    if d.iter().flatten().all(|v| v.is_infinite()) && d.iter().any(Option::is_some) {
        return run(f64::INFINITY);
    }
    d
}

/// The vertex distances `d` (from [`distances`], at `pos`) as QA would read the contact: where
/// a face's interior comes within the band or below it, its corners take its deepest value
/// ([`deepen`]). For the figures reported; `d` itself stays per vertex (it is cached between
/// calls by position, which a face's value does not follow).
fn reported(t: &Target<'_>, pos: &[V3], d: &[Option<f64>]) -> Vec<Option<f64>> {
    let bound = (t.hi + 2.0 * t.reach + 1.0).max(SIGN_TRUST_MM) + 1.0;
    let mut m: Vec<(usize, f64, Option<V3>)> = d
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.filter(|x| x.is_finite()).map(|x| (i, x, None)))
        .collect();
    deepen(t, pos, &mut m, bound, t.hi);
    let mut out = d.to_vec();
    for (i, v, _) in m {
        out[i] = Some(v);
    }
    out
}

fn min_of(d: &[Option<f64>]) -> Option<f64> {
    let m = d.iter().flatten().copied().fold(f64::INFINITY, f64::min);
    m.is_finite().then_some(m)
}

/// The contact after, from the distances `d` at the final positions (see [`distances`]):
/// penetration, band check and contact area; `before` = the minimum before (`None` when
/// nothing was selected: then it equals the minimum after).
fn change(
    t: &Target<'_>,
    d: &[Option<f64>],
    heights: &[f64],
    surface: &crownsmith_mesh::TriMesh,
    before: Option<f64>,
) -> ContactChange {
    let (after, deepest) = d
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.map(|v| (v, i)))
        .fold(
            (f64::INFINITY, usize::MAX),
            |a, b| if b.0 < a.0 { b } else { a },
        );
    let before = before.unwrap_or(after);
    ContactChange {
        before_mm: before,
        after_mm: after,
        penetration_after_mm: (-after).max(0.0),
        target_mm: [t.lo, t.hi],
        met: (t.lo..=t.hi).contains(&after),
        contact_area_mm2: vertex_area(surface, |i| d[i].is_some_and(|v| v <= t.hi + 0.01)),
        closest_height_mm: heights.get(deepest).copied().unwrap_or(f64::NAN),
    }
}

/// Area of `mesh` carried by the vertices where `keep` holds (a third of each face's area per
/// vertex), mm².
fn vertex_area(mesh: &crownsmith_mesh::TriMesh, keep: impl Fn(usize) -> bool) -> f64 {
    let mut a = 0.0;
    for f in &mesh.faces {
        let k = f.iter().filter(|&&v| keep(v as usize)).count();
        if k == 0 {
            continue;
        }
        let p = f.map(|v| mesh.positions[v as usize].map(f64::from));
        let area = 0.5 * norm(crate::linalg::cross(sub(p[1], p[0]), sub(p[2], p[0])));
        a += area * k as f64 / 3.0;
    }
    a
}

fn conflicts(report: &mut AdaptReport, options: &AdaptOptions) {
    let limited = report.thickness_limited_vertices;
    if let Some(o) = report.occlusal
        && !o.met
    {
        let why = if o.before_mm < o.target_mm[0] - options.max_move_mm
            && report.height_scale.is_none()
        {
            format!(
                " (it sank {:.2} mm into the antagonist, more than the {:.2} mm adaptation limit: the crown does not fit the bite and was left as designed)",
                -o.before_mm, options.max_move_mm
            )
        } else if o.after_mm < o.target_mm[0] && o.closest_height_mm < WEIGHT_TO_MM {
            format!(
                " (deepest {:.2} mm above the margin, where the crown stays on the margin line)",
                o.closest_height_mm
            )
        } else if o.after_mm < o.target_mm[0] && limited > 0 {
            format!(
                " ({limited} vertices kept at the {:.2} mm minimum wall: policy keep-thickness)",
                report.min_thickness_required_mm
            )
        } else if o.after_mm > o.target_mm[1] && options.occlusal_reach_mm == 0.0 {
            format!(
                " (open by {:.3} mm beyond the band, not raised: the occlusal reach is 0 mm, the default for incisors and canines)",
                o.after_mm - o.target_mm[1]
            )
        } else if o.after_mm > o.target_mm[1] {
            format!(
                " (open by {:.3} mm beyond the band, more than the {:.2} mm reach)",
                o.after_mm - o.target_mm[1],
                options.occlusal_reach_mm
            )
        } else {
            String::new()
        };
        report.conflicts.push(format!(
            "occlusal contact {:.3} mm is outside the target {:.3}…{:.3} mm{why}",
            o.after_mm, o.target_mm[0], o.target_mm[1]
        ));
    }
    let unfit = report.height_scale.is_none()
        && report.occlusal.is_some_and(|o| {
            o.before_mm < 0.5 * (o.target_mm[0] + o.target_mm[1]) - options.max_move_mm
        });
    for p in &report.proximal {
        let c = p.contact;
        if !c.met {
            let why = if unfit {
                " (not adapted: the crown does not fit the bite, see the occlusal contact)"
                    .to_string()
            } else if c.after_mm > c.target_mm[1] {
                format!(" (gap {:.3} mm: open contact)", c.after_mm)
            } else if c.before_mm < c.target_mm[0] - options.max_move_mm {
                format!(
                    " (it overlapped the neighbour by {:.2} mm, more than the {:.2} mm adaptation limit; left as designed)",
                    -c.before_mm, options.max_move_mm
                )
            } else if c.closest_height_mm < WEIGHT_TO_MM {
                format!(
                    " (deepest {:.2} mm above the margin, where the crown stays on the margin line: the emergence profile overlaps the neighbour)",
                    c.closest_height_mm
                )
            } else if limited > 0 {
                " (minimum wall kept: policy keep-thickness)".to_string()
            } else {
                String::new()
            };
            report.conflicts.push(format!(
                "{:?} proximal contact {:.3} mm is outside the target {:.3}…{:.3} mm{why}",
                p.side, c.after_mm, c.target_mm[0], c.target_mm[1]
            ));
        }
    }
    if report.thin_vertices > 0 {
        report.conflicts.push(format!(
            "{} outer vertices are thinner than the {:.2} mm minimum wall after adaptation (policy keep-contact; thinnest {:.3} mm)",
            report.thin_vertices,
            report.min_thickness_required_mm,
            report.min_thickness_moved_mm.unwrap_or(f64::NAN)
        ));
    }
}

#[cfg(test)]
mod tests;

mod height;
pub(crate) mod retry;
