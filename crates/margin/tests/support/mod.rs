//! Synthetic dies with a margin known by construction, for the margin tests.
//!
//! A die is a stack of rows around a vertical axis (+z, occlusal): per angle θ the same 2-D
//! profile (radial offset, height) relative to the margin point `(R(θ), h_m(θ))`, where `R` is an
//! ellipse (mesio-distal × bucco-lingual) and `h_m = scallop · cos 2θ`. The margin row (`s = 0`
//! of the profile) is a row of vertices, so the true margin is exact. Above the preparation an
//! axial wall with a 6° taper rises to a domed occlusal cap closed at a pole; below the margin the
//! unprepared root runs 1.2 mm down to an open base (or a base closed by a fan, or a 6 mm stump).
#![allow(dead_code)]

use crownsmith_mesh::TriMesh;

/// Finish-line style of the preparation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Smooth chamfer: the reduction grows by a smoothstep over 0.8 mm from 0 at the margin.
    Chamfer,
    /// 90° shoulder 1.0 mm wide: a sharp outer corner at the margin.
    Shoulder,
    /// Rounded shoulder: a 0.4 mm quarter circle from the root into a 0.6 mm shelf.
    RoundedShoulder,
    /// Knife-edge (feather-edge): the wall only tilts 20° inward at the margin.
    KnifeEdge,
    /// A lab die ditched below the margin: chamfer above, the die cut 0.5 mm in below.
    Ditched,
}

/// How the base is closed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Base {
    /// Open at the bottom of the root.
    Open,
    /// The bottom row closed by a fan at its centroid.
    Fan,
    /// The bottom row extruded 6 mm down and closed by a fan (a sectioned stump).
    Stump,
    /// A sectioned lab die: walls down to a flat plane 3 mm below the lowest root point, in rows
    /// of the profile step, and a flat bottom meshed in concentric rings at the same step (no
    /// large triangles anywhere).
    FlatSection,
}

/// Generation parameters.
#[derive(Debug, Clone)]
pub struct Params {
    pub style: Style,
    pub base: Base,
    /// Half-axes of the margin ellipse, mm.
    pub radii: (f64, f64),
    /// Amplitude of the interproximal scallop `h_m = scallop · cos 2θ`, mm.
    pub scallop: f64,
    /// Vertices per row.
    pub columns: usize,
    /// Profile sampling step, mm.
    pub step: f64,
}

impl Params {
    pub fn new(style: Style) -> Params {
        Params {
            style,
            base: Base::Open,
            radii: (4.5, 3.8),
            scallop: 0.6,
            columns: 256,
            step: 0.1,
        }
    }
}

/// A die and its true margin (mm).
pub struct Die {
    pub mesh: TriMesh,
    pub margin: Vec<[f64; 3]>,
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The profile above the margin as a dense polyline of (radial offset, height) from (0, 0).
fn upper_profile(style: Style) -> Vec<(f64, f64)> {
    let mut p = vec![(0.0, 0.0)];
    let dense = 200;
    match style {
        Style::Chamfer | Style::Ditched => {
            for i in 1..=dense {
                let y = 0.8 * i as f64 / dense as f64;
                p.push((-smoothstep(y / 0.8), y)); // 1.0 mm of reduction
            }
        }
        Style::Shoulder => {
            p.push((-1.0, 0.0));
            p.push((-1.0, 0.05));
        }
        Style::RoundedShoulder => {
            for i in 1..=dense {
                let a = std::f64::consts::FRAC_PI_2 * i as f64 / dense as f64;
                p.push((-0.4 * (1.0 - a.cos()), 0.4 * a.sin()));
            }
            p.push((-1.0, 0.4));
            p.push((-1.0, 0.45));
        }
        Style::KnifeEdge => {
            let t = 20f64.to_radians().tan();
            p.push((-0.8, 0.8 / t));
        }
    }
    p
}

fn lower_profile(style: Style) -> Vec<(f64, f64)> {
    // from the margin downward
    match style {
        Style::Ditched => vec![(0.0, 0.0), (-0.5, -0.35), (-0.55, -0.6), (-0.6, -1.6)],
        _ => vec![(0.0, 0.0), (-0.12, -1.2)],
    }
}

/// Resample an open polyline at about `step` (first and last points kept).
fn resample(poly: &[(f64, f64)], step: f64) -> Vec<(f64, f64)> {
    let mut cum = vec![0.0];
    for w in poly.windows(2) {
        let l = ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt();
        cum.push(cum.last().unwrap() + l);
    }
    let total = *cum.last().unwrap();
    let n = ((total / step).round() as usize).max(1);
    let mut out = Vec::with_capacity(n + 1);
    let mut seg = 0;
    for i in 0..=n {
        let t = total * i as f64 / n as f64;
        while seg + 2 < cum.len() && cum[seg + 1] < t {
            seg += 1;
        }
        let l = cum[seg + 1] - cum[seg];
        let f = if l > 0.0 {
            ((t - cum[seg]) / l).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (a, b) = (poly[seg], poly[seg + 1]);
        out.push((a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f));
    }
    out
}

/// Build the die of `p`.
pub fn build(p: &Params) -> Die {
    let tan6 = 6f64.to_radians().tan();
    let wall_top = 4.5;
    // profile rows: root (bottom first), margin, preparation, wall
    let mut lower = resample(&lower_profile(p.style), p.step);
    lower.reverse(); // bottom first, ends at the margin
    let mut upper = upper_profile(p.style);
    let last = *upper.last().unwrap();
    upper.push((last.0 - tan6 * (wall_top - last.1), wall_top));
    let upper = resample(&upper, p.step);
    let margin_row = lower.len() - 1;
    let mut prof: Vec<(f64, f64)> = lower;
    prof.extend_from_slice(&upper[1..]);
    let (x_top, y_top) = *prof.last().unwrap();
    let nc = p.columns;
    let mut rows: Vec<Vec<[f64; 3]>> = Vec::new();
    let rad = |th: f64| -> f64 {
        let (a, b) = p.radii;
        a * b / ((b * th.cos()).powi(2) + (a * th.sin()).powi(2)).sqrt()
    };
    let ths: Vec<f64> = (0..nc)
        .map(|k| std::f64::consts::TAU * k as f64 / nc as f64)
        .collect();
    for &(x, y) in &prof {
        rows.push(
            ths.iter()
                .map(|&th| {
                    let r = rad(th) + x;
                    let h = p.scallop * (2.0 * th).cos() + y;
                    [r * th.cos(), r * th.sin(), h]
                })
                .collect(),
        );
    }
    // occlusal dome: quarter ellipse from the wall top to near the pole, height 1.5 mm
    let dome_rows = 12;
    for j in 1..dome_rows {
        let phi = std::f64::consts::FRAC_PI_2 * j as f64 / dome_rows as f64;
        rows.push(
            ths.iter()
                .map(|&th| {
                    let r = (rad(th) + x_top) * phi.cos();
                    let h = p.scallop * (2.0 * th).cos() * phi.cos() + y_top + 1.5 * phi.sin();
                    [r * th.cos(), r * th.sin(), h]
                })
                .collect(),
        );
    }
    let pole = [0.0, 0.0, y_top + 1.5];
    let mut positions: Vec<[f32; 3]> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut row_start = Vec::new();
    for row in &rows {
        row_start.push(positions.len() as u32);
        positions.extend(row.iter().map(|q| [q[0] as f32, q[1] as f32, q[2] as f32]));
    }
    let nc32 = nc as u32;
    for i in 0..rows.len() - 1 {
        let (r0, r1) = (row_start[i], row_start[i + 1]);
        for k in 0..nc32 {
            let k1 = (k + 1) % nc32;
            faces.push([r0 + k, r0 + k1, r1 + k1]);
            faces.push([r0 + k, r1 + k1, r1 + k]);
        }
    }
    let top = *row_start.last().unwrap();
    let pole_i = positions.len() as u32;
    positions.push([pole[0] as f32, pole[1] as f32, pole[2] as f32]);
    for k in 0..nc32 {
        faces.push([top + k, top + (k + 1) % nc32, pole_i]);
    }
    let bottom: Vec<[f64; 3]> = rows[0].clone();
    match p.base {
        Base::Open | Base::FlatSection => {}
        Base::Fan | Base::Stump => {
            let mut ring = 0u32; // start of the lowest ring
            if p.base == Base::Stump {
                ring = positions.len() as u32;
                positions.extend(
                    bottom
                        .iter()
                        .map(|q| [q[0] as f32, q[1] as f32, (q[2] - 6.0) as f32]),
                );
                for k in 0..nc32 {
                    let k1 = (k + 1) % nc32;
                    faces.push([ring + k, ring + k1, k1]);
                    faces.push([ring + k, k1, k]);
                }
            }
            let n = bottom.len() as f64;
            let c = bottom.iter().fold([0.0; 3], |a, q| {
                [a[0] + q[0] / n, a[1] + q[1] / n, a[2] + q[2] / n]
            });
            let cz = if p.base == Base::Stump {
                c[2] - 6.0
            } else {
                c[2]
            };
            let ci = positions.len() as u32;
            positions.push([c[0] as f32, c[1] as f32, cz as f32]);
            for k in 0..nc32 {
                faces.push([ring + (k + 1) % nc32, ring + k, ci]);
            }
        }
    }
    if p.base == Base::FlatSection {
        let zmin = bottom.iter().map(|q| q[2]).fold(f64::INFINITY, f64::min) - 3.0;
        let mut prev: Vec<u32> = (0..nc32).collect();
        // walls: from the bottom row straight down to the plane
        let drop = bottom.iter().map(|q| q[2] - zmin).fold(0.0, f64::max);
        let nwall = (drop / p.step).ceil() as usize;
        let mut ring: Vec<[f64; 3]> = bottom.clone();
        for w in 1..=nwall {
            let f = w as f64 / nwall as f64;
            let start = positions.len() as u32;
            let row: Vec<[f64; 3]> = bottom
                .iter()
                .map(|q| [q[0], q[1], q[2] + (zmin - q[2]) * f])
                .collect();
            positions.extend(row.iter().map(|q| [q[0] as f32, q[1] as f32, q[2] as f32]));
            let cur: Vec<u32> = (start..start + nc32).collect();
            for k in 0..nc {
                let k1 = (k + 1) % nc;
                // `cur` is below `prev`
                faces.push([cur[k], cur[k1], prev[k1]]);
                faces.push([cur[k], prev[k1], prev[k]]);
            }
            prev = cur;
            ring = row;
        }
        // flat bottom: concentric rings shrinking to the centre
        let r_out = ring.iter().map(|q| q[0].hypot(q[1])).fold(0.0, f64::max);
        let nring = ((r_out / p.step).ceil() as usize).max(2);
        for r in 1..nring {
            let f = 1.0 - r as f64 / nring as f64;
            let start = positions.len() as u32;
            positions.extend(
                ring.iter()
                    .map(|q| [(q[0] * f) as f32, (q[1] * f) as f32, zmin as f32]),
            );
            let cur: Vec<u32> = (start..start + nc32).collect();
            for k in 0..nc {
                let k1 = (k + 1) % nc;
                // `cur` is inside `prev`; seen from below the rings run clockwise
                faces.push([prev[k1], prev[k], cur[k]]);
                faces.push([prev[k1], cur[k], cur[k1]]);
            }
            prev = cur;
        }
        let ci = positions.len() as u32;
        positions.push([0.0, 0.0, zmin as f32]);
        for k in 0..nc {
            faces.push([prev[(k + 1) % nc], prev[k], ci]);
        }
    }
    let margin = rows[margin_row].clone();
    Die {
        mesh: TriMesh::new(positions, faces).expect("valid synthetic die"),
        margin,
    }
}

/// Each triangle split in four at its edge midpoints (same surface, 4× the faces).
pub fn subdivide(mesh: &TriMesh) -> TriMesh {
    use std::collections::HashMap;
    let mut pos = mesh.positions.clone();
    let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut m = |a: u32, b: u32, pos: &mut Vec<[f32; 3]>| -> u32 {
        *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
            let (p, q) = (pos[a as usize], pos[b as usize]);
            pos.push([
                (p[0] + q[0]) / 2.0,
                (p[1] + q[1]) / 2.0,
                (p[2] + q[2]) / 2.0,
            ]);
            (pos.len() - 1) as u32
        })
    };
    let mut faces = Vec::with_capacity(mesh.faces.len() * 4);
    for &[a, b, c] in &mesh.faces {
        let ab = m(a, b, &mut pos);
        let bc = m(b, c, &mut pos);
        let ca = m(c, a, &mut pos);
        faces.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    TriMesh {
        positions: pos,
        faces,
    }
}

/// A small deterministic generator (xorshift64*), uniform in [0, 1) and normal.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-12);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A random proper rotation (unit quaternion from 4 normals) and translation (±40 mm).
pub fn random_motion(rng: &mut Rng) -> ([[f64; 3]; 3], [f64; 3]) {
    let q: Vec<f64> = (0..4).map(|_| rng.normal()).collect();
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    let r = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    let t = [0.0, 1.0, 2.0].map(|_| 80.0 * rng.uniform() - 40.0);
    (r, t)
}

pub fn apply(r: &[[f64; 3]; 3], t: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
        r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
        r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
    ]
}

pub fn transform_mesh(mesh: &TriMesh, r: &[[f64; 3]; 3], t: [f64; 3]) -> TriMesh {
    let positions = mesh
        .positions
        .iter()
        .map(|p| {
            let q = apply(r, t, [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]);
            [q[0] as f32, q[1] as f32, q[2] as f32]
        })
        .collect();
    TriMesh {
        positions,
        faces: mesh.faces.clone(),
    }
}

/// Vertices moved along their (area-weighted) normals by N(0, σ) mm.
pub fn add_noise(mesh: &TriMesh, sigma: f64, rng: &mut Rng) -> TriMesh {
    let mut n = vec![[0.0f64; 3]; mesh.positions.len()];
    for f in &mesh.faces {
        let p: Vec<[f64; 3]> = f
            .iter()
            .map(|&i| mesh.positions[i as usize].map(f64::from))
            .collect();
        let u = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
        let v = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
        let c = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for &i in f {
            for d in 0..3 {
                n[i as usize][d] += c[d];
            }
        }
    }
    let positions = mesh
        .positions
        .iter()
        .zip(&n)
        .map(|(p, nn)| {
            let l = (nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2])
                .sqrt()
                .max(1e-12);
            let e = sigma * rng.normal() / l;
            [
                p[0] + (nn[0] * e) as f32,
                p[1] + (nn[1] * e) as f32,
                p[2] + (nn[2] * e) as f32,
            ]
        })
        .collect();
    TriMesh {
        positions,
        faces: mesh.faces.clone(),
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn densify(points: &[[f64; 3]], spacing: f64) -> Vec<[f64; 3]> {
    let n = points.len();
    let mut out = Vec::new();
    for k in 0..n {
        let (a, b) = (points[k], points[(k + 1) % n]);
        let m = ((dist(a, b) / spacing).ceil() as usize).max(1);
        for i in 0..m {
            let f = i as f64 / m as f64;
            out.push([
                a[0] + (b[0] - a[0]) * f,
                a[1] + (b[1] - a[1]) * f,
                a[2] + (b[2] - a[2]) * f,
            ]);
        }
    }
    out
}

/// Mean symmetric distance (mm) between two closed polylines, both resampled at 0.02 mm: the
/// mean of the two directed mean nearest-point distances.
pub fn mean_symmetric_distance(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let da = densify(a, 0.02);
    let db = densify(b, 0.02);
    let directed = |x: &[[f64; 3]], y: &[[f64; 3]]| -> f64 {
        x.iter()
            .map(|&p| y.iter().map(|&q| dist(p, q)).fold(f64::INFINITY, f64::min))
            .sum::<f64>()
            / x.len() as f64
    };
    0.5 * (directed(&da, &db) + directed(&db, &da))
}
