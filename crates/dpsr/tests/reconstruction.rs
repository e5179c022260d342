//! Reconstruction accuracy on analytic shapes sampled with exact normals, at 128³:
//! mean vertex distance to the analytic surface ≤ 0.5 voxel, watertight, edge-manifold,
//! consistently outward, enclosed volume within 2 % of the analytic one.

use crownsmith_dpsr::{Dpsr, UnitCube, reconstruct_mm};
use crownsmith_mesh::topology::MeshReport;
use std::f64::consts::PI;

/// A deterministic low-discrepancy direction set (Fibonacci sphere).
fn fib_dirs(n: usize) -> Vec<[f64; 3]> {
    let golden = PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let t = golden * i as f64;
            [r * t.cos(), r * t.sin(), z]
        })
        .collect()
}

struct Shape {
    name: &'static str,
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    /// Unsigned distance to the analytic surface, mm (exact or a tight approximation).
    distance: Box<dyn Fn([f64; 3]) -> f64>,
    volume: f64,
}

fn f32v(p: [f64; 3]) -> [f32; 3] {
    p.map(|v| v as f32)
}

fn sphere(c: [f64; 3], r: f64, n: usize) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    fib_dirs(n)
        .into_iter()
        .map(|d| {
            (
                f32v([c[0] + r * d[0], c[1] + r * d[1], c[2] + r * d[2]]),
                f32v(d),
            )
        })
        .unzip()
}

fn shapes() -> Vec<Shape> {
    let mut out = Vec::new();
    // Sphere, radius 6 mm, off-centre.
    let (c, r) = ([0.31, -0.27, 0.18], 6.0);
    let (p, n) = sphere(c, r, 20_000);
    out.push(Shape {
        name: "sphere",
        points: p,
        normals: n,
        distance: Box::new(move |q| {
            ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)).sqrt() - r
        }),
        volume: 4.0 / 3.0 * PI * r * r * r,
    });
    // Ellipsoid with semi-axes 7, 5, 4 mm: points by a dense parametric sampling.
    let ax = [7.0, 5.0, 4.0];
    let (mut p, mut n) = (Vec::new(), Vec::new());
    for d in fib_dirs(30_000) {
        let q = [ax[0] * d[0], ax[1] * d[1], ax[2] * d[2]];
        let g = [
            q[0] / (ax[0] * ax[0]),
            q[1] / (ax[1] * ax[1]),
            q[2] / (ax[2] * ax[2]),
        ];
        let l = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        p.push(f32v(q));
        n.push(f32v([g[0] / l, g[1] / l, g[2] / l]));
    }
    out.push(Shape {
        name: "ellipsoid",
        points: p,
        normals: n,
        // First-order distance |F| / |∇F| for F = Σ (x/a)² − 1 (exact to O(d²) near the surface).
        distance: Box::new(move |q| {
            let f = (q[0] / ax[0]).powi(2) + (q[1] / ax[1]).powi(2) + (q[2] / ax[2]).powi(2) - 1.0;
            let g = [
                2.0 * q[0] / (ax[0] * ax[0]),
                2.0 * q[1] / (ax[1] * ax[1]),
                2.0 * q[2] / (ax[2] * ax[2]),
            ];
            f / (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
        }),
        volume: 4.0 / 3.0 * PI * ax[0] * ax[1] * ax[2],
    });
    // Torus R = 6, r = 2.5 mm around z.
    let (rr, tr) = (6.0, 2.5);
    let (mut p, mut n) = (Vec::new(), Vec::new());
    let (nu, nv) = (300, 120);
    for a in 0..nu {
        for b in 0..nv {
            let u = 2.0 * PI * a as f64 / nu as f64;
            let v = 2.0 * PI * (b as f64 + 0.5 * (a % 2) as f64) / nv as f64;
            let d = [v.cos() * u.cos(), v.cos() * u.sin(), v.sin()];
            p.push(f32v([
                (rr + tr * v.cos()) * u.cos(),
                (rr + tr * v.cos()) * u.sin(),
                tr * v.sin(),
            ]));
            n.push(f32v(d));
        }
    }
    out.push(Shape {
        name: "torus",
        points: p,
        normals: n,
        distance: Box::new(move |q| ((q[0] * q[0] + q[1] * q[1]).sqrt() - rr).hypot(q[2]) - tr),
        volume: 2.0 * PI * PI * rr * tr * tr,
    });
    // Two disjoint spheres, radius 4 mm, 10 mm apart.
    let (c1, c2, r2) = ([-5.0, 0.0, 0.0], [5.0, 0.0, 0.0], 4.0);
    let (mut p, mut n) = sphere(c1, r2, 12_000);
    let (p2, n2) = sphere(c2, r2, 12_000);
    p.extend(p2);
    n.extend(n2);
    out.push(Shape {
        name: "two spheres",
        points: p,
        normals: n,
        distance: Box::new(move |q| {
            let d1 = ((q[0] - c1[0]).powi(2) + (q[1] - c1[1]).powi(2) + (q[2] - c1[2]).powi(2))
                .sqrt()
                - r2;
            let d2 = ((q[0] - c2[0]).powi(2) + (q[1] - c2[1]).powi(2) + (q[2] - c2[2]).powi(2))
                .sqrt()
                - r2;
            if d1.abs() < d2.abs() { d1 } else { d2 }
        }),
        volume: 2.0 * 4.0 / 3.0 * PI * r2 * r2 * r2,
    });
    out
}

#[test]
fn analytic_shapes_at_128() {
    let res = 128;
    let dpsr = Dpsr::new(res, 2.0).unwrap();
    let cube = UnitCube {
        center: [0.0, 0.0, 0.0],
        side: 24.0,
    };
    let voxel = cube.voxel_mm(res);
    for s in shapes() {
        let (mesh, kept, _, _) = reconstruct_mm(&dpsr, &cube, &s.points, &s.normals, 1).unwrap();
        assert_eq!(
            kept,
            s.points.len(),
            "{}: all points inside the cube",
            s.name
        );
        let rep = MeshReport::of(&mesh);
        let mean = mesh
            .positions
            .iter()
            .map(|p| (s.distance)(p.map(f64::from)).abs())
            .sum::<f64>()
            / mesh.positions.len() as f64;
        let vol_err = (rep.signed_volume - s.volume) / s.volume;
        println!(
            "{:<12} vertices {:>6} mean dist {:.4} mm = {:.3} voxel, volume error {:+.3} %, components {}",
            s.name,
            rep.vertices,
            mean,
            mean / voxel,
            100.0 * vol_err,
            rep.components
        );
        assert!(rep.watertight, "{}: not watertight: {rep:?}", s.name);
        assert_eq!(rep.non_manifold_edges, 0, "{}", s.name);
        assert!(
            rep.closed_oriented && rep.signed_volume > 0.0,
            "{}: not outward: {rep:?}",
            s.name
        );
        assert!(
            mean <= 0.5 * voxel,
            "{}: mean distance {mean} mm > half a voxel ({voxel} mm)",
            s.name
        );
        assert!(vol_err.abs() <= 0.02, "{}: volume error {vol_err}", s.name);
    }
}
