//! PNG render of a crown in its context (used by `batch --png` and `generate --png`), and of a
//! die with its detected margin line (`margin --png`).
//!
//! Orthographic view in the model frame (origin at the margin centroid, z toward the
//! antagonist, x along the arch), looking from the buccal side along −y (falls back to +y):
//! image right = +x, image up = +z, 24 mm tall at 1280 × 960 pixels (0.025 mm a pixel, so a
//! fissure shows). Z-buffered triangles, smooth-shaded: Lambert on the per-vertex normals
//! (area-weighted) interpolated across each triangle, so the picture shows the surface rather
//! than its facets; the crown in gold, the master arch in grey, the antagonist in blue; point
//! clouds as dots.

use std::path::Path;

use anyhow::Context;
use crownsmith_mesh::TriMesh;
use crownsmith_pipeline::context::Frame;
use crownsmith_pipeline::{Case, qa::local_crop};

/// Image size, pixels.
pub const WIDTH: usize = 1280;
/// Image size, pixels.
pub const HEIGHT: usize = 960;
const VIEW_MM: f64 = 24.0;

struct Canvas {
    rgb: Vec<u8>,
    depth: Vec<f64>,
}

impl Canvas {
    fn new() -> Canvas {
        Canvas {
            rgb: vec![250; WIDTH * HEIGHT * 3],
            depth: vec![f64::NEG_INFINITY; WIDTH * HEIGHT],
        }
    }

    /// Model-frame mm → (pixel x, pixel y, depth toward the viewer).
    fn project(p: [f32; 3]) -> (f64, f64, f64) {
        let s = HEIGHT as f64 / VIEW_MM;
        let x = WIDTH as f64 / 2.0 + f64::from(p[0]) * s;
        let y = HEIGHT as f64 * 0.55 - f64::from(p[2]) * s;
        (x, y, -f64::from(p[1]))
    }

    fn put(&mut self, x: usize, y: usize, d: f64, c: [u8; 3]) {
        let i = y * WIDTH + x;
        if d > self.depth[i] {
            self.depth[i] = d;
            self.rgb[i * 3..i * 3 + 3].copy_from_slice(&c);
        }
    }

    /// Draws triangle `t` (model-frame mm) in colour `base`, shaded by the normals `n` at its
    /// corners interpolated per pixel (the face normal where `n` is `None`).
    fn triangle(&mut self, t: [[f32; 3]; 3], n: Option<[[f32; 3]; 3]>, base: [f32; 3]) {
        let p = t.map(Canvas::project);
        let face = face_normal(t);
        if face == [0.0; 3] {
            return;
        }
        let n = n.unwrap_or([face; 3]).map(|v| v.map(f64::from));
        let (minx, maxx) = (
            p.iter().map(|q| q.0).fold(f64::INFINITY, f64::min),
            p.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max),
        );
        let (miny, maxy) = (
            p.iter().map(|q| q.1).fold(f64::INFINITY, f64::min),
            p.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max),
        );
        let x0 = minx.floor().max(0.0) as usize;
        let x1 = (maxx.ceil() as i64).clamp(0, WIDTH as i64 - 1) as usize;
        let y0 = miny.floor().max(0.0) as usize;
        let y1 = (maxy.ceil() as i64).clamp(0, HEIGHT as i64 - 1) as usize;
        if maxx < 0.0 || maxy < 0.0 || x0 > x1 || y0 > y1 {
            return;
        }
        let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
        if area.abs() < 1e-12 {
            return;
        }
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = ((p[1].0 - px) * (p[2].1 - py) - (p[2].0 - px) * (p[1].1 - py)) / area;
                let w1 = ((p[2].0 - px) * (p[0].1 - py) - (p[0].0 - px) * (p[2].1 - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                    let m = [0, 1, 2].map(|k| w0 * n[0][k] + w1 * n[1][k] + w2 * n[2][k]);
                    let c = base.map(|v| (v * shade(m) * 255.0) as u8);
                    self.put(x, y, w0 * p[0].2 + w1 * p[1].2 + w2 * p[2].2, c);
                }
            }
        }
    }

    fn mesh(&mut self, m: &TriMesh, base: [f32; 3]) {
        if m.faces.is_empty() {
            let c = base.map(|v| (v * 200.0) as u8);
            for p in &m.positions {
                let (x, y, d) = Canvas::project(*p);
                if x >= 0.0 && y >= 0.0 && (x as usize) < WIDTH && (y as usize) < HEIGHT {
                    self.put(x as usize, y as usize, d, c);
                }
            }
            return;
        }
        let normals = vertex_normals(m);
        for f in &m.faces {
            self.triangle(
                f.map(|i| m.positions[i as usize]),
                Some(f.map(|i| normals[i as usize])),
                base,
            );
        }
    }
}

/// The (unnormalised) normal of triangle `t`, `[0; 3]` when it has no area.
fn face_normal(t: [[f32; 3]; 3]) -> [f32; 3] {
    let e1 = [t[1][0] - t[0][0], t[1][1] - t[0][1], t[1][2] - t[0][2]];
    let e2 = [t[2][0] - t[0][0], t[2][1] - t[0][1], t[2][2] - t[0][2]];
    [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ]
}

/// Area-weighted vertex normals of `m` (unnormalised; `[0; 3]` at an unused vertex).
fn vertex_normals(m: &TriMesh) -> Vec<[f32; 3]> {
    let mut n = vec![[0.0f32; 3]; m.positions.len()];
    for f in &m.faces {
        let fn_ = face_normal(f.map(|i| m.positions[i as usize]));
        for &i in f {
            for k in 0..3 {
                n[i as usize][k] += fn_[k];
            }
        }
    }
    n
}

/// Lambert shade (0.25 ambient) of a surface with normal `n` (any length) under light from the
/// viewer (−y) and a bit from above; two-sided. 1 where `n` vanishes.
fn shade(n: [f64; 3]) -> f32 {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l <= 0.0 {
        return 1.0;
    }
    (0.25 + 0.75 * ((-n[1] * 0.8 + n[2] * 0.6) / l).abs()).min(1.0) as f32
}

/// Renders `crown` (mm, case frame) over the case's arches to a PNG file.
pub fn render_png(path: &Path, case: &Case, crown: &TriMesh, frame: &Frame) -> anyhow::Result<()> {
    let mut cv = Canvas::new();
    let master = local_crop(&case.master, frame, 16.0);
    let antagonist = local_crop(&case.antagonist, frame, 16.0);
    let local = TriMesh {
        positions: crown
            .positions
            .iter()
            .map(|p| frame.to_local_mm(p.map(f64::from)).map(|v| v as f32))
            .collect(),
        faces: crown.faces.clone(),
    };
    cv.mesh(&master, [0.75, 0.75, 0.75]);
    cv.mesh(&antagonist, [0.55, 0.65, 0.85]);
    cv.mesh(&local, [1.0, 0.8, 0.35]);
    write_rgb(path, &cv.rgb)
}

fn write_rgb(path: &Path, rgb: &[u8]) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), WIDTH as u32, HEIGHT as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    w.write_image_data(rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Segments where the plane `y = 0` (model frame) cuts the triangles of `m`, as (x, z) pairs.
fn section(m: &TriMesh) -> Vec<[(f64, f64); 2]> {
    let mut out = Vec::new();
    for f in &m.faces {
        let p = f.map(|i| m.positions[i as usize].map(f64::from));
        let mut pts = Vec::with_capacity(2);
        for k in 0..3 {
            let (a, b) = (p[k], p[(k + 1) % 3]);
            if (a[1] > 0.0) != (b[1] > 0.0) {
                let t = a[1] / (a[1] - b[1]);
                pts.push((a[0] + t * (b[0] - a[0]), a[2] + t * (b[2] - a[2])));
            }
        }
        if pts.len() == 2 {
            out.push([pts[0], pts[1]]);
        }
    }
    out
}

/// Renders the mesio-distal cross-section (the model frame's x–z plane through the margin
/// centroid) of `crown` (mm, case frame) over its die: the crown's material filled in gold
/// (even–odd rule on the closed section), the die's section in dark grey, the margin-plane
/// level (z = 0) as a thin line; 12 mm tall, image right = +x, up = +z.
pub fn render_section_png(
    path: &Path,
    case: &Case,
    crown: &TriMesh,
    frame: &Frame,
) -> anyhow::Result<()> {
    const SECTION_MM: f64 = 12.0;
    let s = HEIGHT as f64 / SECTION_MM;
    let to_px = |x: f64, z: f64| (WIDTH as f64 / 2.0 + x * s, HEIGHT as f64 * 0.7 - z * s);
    let mut rgb = vec![250u8; WIDTH * HEIGHT * 3];
    let local = TriMesh {
        positions: crown
            .positions
            .iter()
            .map(|p| frame.to_local_mm(p.map(f64::from)).map(|v| v as f32))
            .collect(),
        faces: crown.faces.clone(),
    };
    let crown_seg = section(&local);
    // Fill: for each pixel row, the crossings of the section's segments, paired.
    for py in 0..HEIGHT {
        let yc = py as f64 + 0.5;
        let mut xs: Vec<f64> = crown_seg
            .iter()
            .filter_map(|[a, b]| {
                let (pa, pb) = (to_px(a.0, a.1), to_px(b.0, b.1));
                ((pa.1 > yc) != (pb.1 > yc))
                    .then(|| pa.0 + (yc - pa.1) / (pb.1 - pa.1) * (pb.0 - pa.0))
            })
            .collect();
        xs.sort_by(f64::total_cmp);
        for pair in xs.chunks_exact(2) {
            let x0 = pair[0].max(0.0).round() as usize;
            let x1 = (pair[1].round() as i64).clamp(0, WIDTH as i64) as usize;
            for px in x0..x1 {
                rgb[(py * WIDTH + px) * 3..(py * WIDTH + px) * 3 + 3]
                    .copy_from_slice(&[235, 190, 80]);
            }
        }
    }
    let line = |a: (f64, f64), b: (f64, f64), c: [u8; 3], rgb: &mut [u8]| {
        let (pa, pb) = (to_px(a.0, a.1), to_px(b.0, b.1));
        let n = ((pb.0 - pa.0).abs().max((pb.1 - pa.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (pa.0 + t * (pb.0 - pa.0), pa.1 + t * (pb.1 - pa.1));
            if x >= 0.0 && y >= 0.0 && (x as usize) < WIDTH && (y as usize) < HEIGHT {
                let i = (y as usize * WIDTH + x as usize) * 3;
                rgb[i..i + 3].copy_from_slice(&c);
            }
        }
    };
    line((-12.0, 0.0), (12.0, 0.0), [200, 200, 200], &mut rgb);
    for [a, b] in &crown_seg {
        line(*a, *b, [120, 80, 10], &mut rgb);
    }
    let die = local_crop(&case.die, frame, 16.0);
    for [a, b] in section(&die) {
        line(a, b, [40, 40, 40], &mut rgb);
    }
    write_rgb(path, &rgb)
}

/// Colour of a signed distance crown → antagonist, mm (the usual contact-map scale): red inside
/// the antagonist, orange in the planned-contact band (0 … 0.02), yellow to 0.1, green to 0.3,
/// blue to 0.5, the crown's gold beyond.
fn contact_colour(d: f64) -> [f32; 3] {
    if d < 0.0 {
        [0.9, 0.1, 0.1]
    } else if d <= 0.02 {
        [1.0, 0.5, 0.0]
    } else if d <= 0.1 {
        [1.0, 0.95, 0.2]
    } else if d <= 0.3 {
        [0.3, 0.8, 0.3]
    } else if d <= 0.5 {
        [0.35, 0.6, 0.95]
    } else {
        [1.0, 0.85, 0.55]
    }
}

/// Renders the occlusal contact map of `crown` (mm, case frame): the crown seen from the
/// antagonist (model frame +z looking down, image right = +x along the arch, up = +y), each
/// triangle coloured by the smallest signed distance of its vertices to the antagonist (see
/// [`contact_colour`]: red = penetration, orange = planned contact 0–0.02 mm, yellow ≤ 0.1,
/// green ≤ 0.3, blue ≤ 0.5 mm), 24 mm tall.
pub fn render_contact_png(
    path: &Path,
    case: &Case,
    crown: &TriMesh,
    frame: &Frame,
) -> anyhow::Result<()> {
    let antagonist = local_crop(&case.antagonist, frame, 16.0);
    // As QA measures it: −z leads out of the antagonist (metrics-v1 §4.3).
    let index =
        crownsmith_metrics::SurfaceIndex::new(&antagonist, |_| true).with_way_out([0.0, 0.0, -1.0]);
    let local: Vec<[f64; 3]> = crown
        .positions
        .iter()
        .map(|p| frame.to_local_mm(p.map(f64::from)))
        .collect();
    let d: Vec<f64> = local.iter().map(|p| index.signed_distance(*p)).collect();
    // (x, y, z) → (x, −z, y): the buccal projection of `Canvas` then shows the occlusal view.
    let view = |p: [f64; 3]| [p[0] as f32, -p[2] as f32, p[1] as f32];
    let viewed = TriMesh {
        positions: local.iter().map(|&p| view(p)).collect(),
        faces: crown.faces.clone(),
    };
    let normals = vertex_normals(&viewed);
    let mut cv = Canvas::new();
    for f in &crown.faces {
        let dmin = f
            .iter()
            .map(|&i| d[i as usize])
            .fold(f64::INFINITY, f64::min);
        cv.triangle(
            f.map(|i| viewed.positions[i as usize]),
            Some(f.map(|i| normals[i as usize])),
            contact_colour(dmin),
        );
    }
    write_rgb(path, &cv.rgb)
}

/// Renders `die` (mm, any frame) with a margin line drawn on it (`margin`: `#N × 3` mm, the die's
/// frame, implicitly closed) to a PNG file, for `crownsmith margin --png`.
///
/// The view: the die seen from 40° above the margin plane (`axis`: unit, die frame, pointing
/// occlusally; image up ≈ `axis`), orthographic, zoomed to fit (at most 2× the 24 mm view of
/// [`render_png`]); the die in grey, the margin in red where it is visible and in pale red where
/// the die hides it.
pub fn render_margin_png(
    path: &Path,
    die: &TriMesh,
    margin: &[[f64; 3]],
    axis: [f64; 3],
) -> anyhow::Result<()> {
    let norm = |v: [f64; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if l > 0.0 {
            v.map(|c| c / l)
        } else {
            [0.0, 0.0, 1.0]
        }
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let z = norm(axis);
    let helper = if z[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let x = norm(cross(helper, z));
    let y = cross(z, x);
    let n = margin.len().max(1) as f64;
    let c = margin.iter().fold([0.0; 3], |a, p| {
        [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
    });
    // Local (x, y, z = axis) coordinates tilted so that the canvas's viewer at −y looks down at
    // 40°: (y, z) → (y cos θ − z sin θ, y sin θ + z cos θ).
    let (st, ct) = 40f64.to_radians().sin_cos();
    let tilt = |p: [f64; 3]| {
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        let (lx, ly, lz) = (dot(d, x), dot(d, y), dot(d, z));
        [lx, ly * ct - lz * st, ly * st + lz * ct]
    };
    let tilted: Vec<[f64; 3]> = die
        .positions
        .iter()
        .map(|p| tilt(p.map(f64::from)))
        .collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let tilted_margin: Vec<[f64; 3]> = margin.iter().map(|p| tilt(*p)).collect();
    for p in tilted.iter().chain(&tilted_margin) {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !lo[0].is_finite() {
        anyhow::bail!("the die has no vertices to render");
    }
    let extent = (hi[0] - lo[0]).max(hi[2] - lo[2]).max(1e-3);
    let zoom = (0.8 * VIEW_MM / extent).min(2.0);
    let mid = [(lo[0] + hi[0]) / 2.0, 0.0, (lo[2] + hi[2]) / 2.0];
    // Canvas coordinates: the box centre at the image centre (z = 0 sits at 0.55 of the height).
    let to_canvas = |p: [f64; 3]| {
        [
            ((p[0] - mid[0]) * zoom) as f32,
            (p[1] * zoom) as f32,
            ((p[2] - mid[2]) * zoom + 0.05 * VIEW_MM) as f32,
        ]
    };
    let local = TriMesh {
        positions: tilted.iter().map(|p| to_canvas(*p)).collect(),
        faces: die.faces.clone(),
    };
    let mut cv = Canvas::new();
    cv.mesh(&local, [0.78, 0.78, 0.76]);
    // The line: visible where it is no deeper than 0.15 mm behind the die's surface there.
    let tol = 0.15 * zoom;
    let pts: Vec<(f64, f64, f64)> = tilted_margin
        .iter()
        .map(|p| Canvas::project(to_canvas(*p)))
        .collect();
    let mut line = vec![0u8; WIDTH * HEIGHT]; // 0 none, 1 hidden, 2 visible
    for k in 0..pts.len() {
        let (a, b) = (pts[k], pts[(k + 1) % pts.len()]);
        let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (px, py, d) = (
                a.0 + t * (b.0 - a.0),
                a.1 + t * (b.1 - a.1),
                a.2 + t * (b.2 - a.2),
            );
            if px < 0.0 || py < 0.0 || px as usize >= WIDTH || py as usize >= HEIGHT {
                continue;
            }
            let (cx, cy) = (px as usize, py as usize);
            let visible = d + tol >= cv.depth[cy * WIDTH + cx];
            let mark = if visible { 2 } else { 1 };
            for yy in cy.saturating_sub(1)..=(cy + 1).min(HEIGHT - 1) {
                for xx in cx.saturating_sub(1)..=(cx + 1).min(WIDTH - 1) {
                    let m = &mut line[yy * WIDTH + xx];
                    *m = (*m).max(mark);
                }
            }
        }
    }
    for (i, &m) in line.iter().enumerate() {
        let c: [u8; 3] = match m {
            2 => [215, 25, 25],
            1 => [240, 160, 160],
            _ => continue,
        };
        cv.rgb[i * 3..i * 3 + 3].copy_from_slice(&c);
    }
    write_rgb(path, &cv.rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A UV sphere of radius `r` mm about the origin, `n` segments around, outward faces.
    fn sphere(r: f32, n: usize) -> TriMesh {
        let rows = n / 2;
        let mut positions = vec![[0.0, 0.0, -r]];
        for j in 1..rows {
            let phi = std::f32::consts::PI * (j as f32 / rows as f32 - 0.5);
            for i in 0..n {
                let t = std::f32::consts::TAU * i as f32 / n as f32;
                positions.push([
                    r * phi.cos() * t.cos(),
                    r * phi.cos() * t.sin(),
                    r * phi.sin(),
                ]);
            }
        }
        positions.push([0.0, 0.0, r]);
        let top = (positions.len() - 1) as u32;
        let at = |j: usize, i: usize| (1 + (j - 1) * n + i % n) as u32;
        let mut faces = Vec::new();
        for i in 0..n {
            faces.push([0, at(1, i + 1), at(1, i)]);
            faces.push([top, at(rows - 1, i), at(rows - 1, i + 1)]);
        }
        for j in 1..rows - 1 {
            for i in 0..n {
                let (a, b, c, d) = (at(j, i), at(j, i + 1), at(j + 1, i + 1), at(j + 1, i));
                faces.push([a, b, c]);
                faces.push([a, c, d]);
            }
        }
        TriMesh { positions, faces }
    }

    /// Sum of the squared intensity steps between neighbouring pixels on the object (a ramp and a
    /// staircase climb the same total; the staircase's steps are the larger).
    fn steps(cv: &Canvas) -> f64 {
        let mut sum = 0.0;
        for y in 0..HEIGHT {
            for x in 1..WIDTH {
                let (i, j) = (y * WIDTH + x, y * WIDTH + x - 1);
                if cv.depth[i].is_finite() && cv.depth[j].is_finite() {
                    sum += (f64::from(cv.rgb[i * 3]) - f64::from(cv.rgb[j * 3])).powi(2);
                }
            }
        }
        sum
    }

    #[test]
    fn smooth_shading_hides_the_facets_of_a_coarse_sphere() {
        let m = sphere(8.0, 24);
        let mut flat = Canvas::new();
        for f in &m.faces {
            flat.triangle(f.map(|i| m.positions[i as usize]), None, [1.0, 1.0, 1.0]);
        }
        let mut smooth = Canvas::new();
        smooth.mesh(&m, [1.0, 1.0, 1.0]);
        // The same pixels are covered either way; the smooth picture has no facet edges, only
        // the gradual fall-off of the light.
        eprintln!(
            "squared intensity steps: smooth {}, flat {}",
            steps(&smooth),
            steps(&flat)
        );
        let covered = |cv: &Canvas| cv.depth.iter().filter(|d| d.is_finite()).count();
        assert_eq!(covered(&flat), covered(&smooth));
        let (f, s) = (steps(&flat), steps(&smooth));
        assert!(
            s < 0.25 * f,
            "squared intensity steps: smooth {s}, flat {f}"
        );
    }
}
