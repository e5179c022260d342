//! Times `SurfaceIndex` (build, bounded and unbounded closest-point queries) on a mesh file:
//! `cargo run --release -p crownsmith-metrics --example closest_timing -- MESH.ply`.
use std::time::Instant;

use crownsmith_mesh::{ReadLimits, io::read_mesh, sample::dense_samples};
use crownsmith_metrics::{NearIndex, SurfaceIndex};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: closest_timing MESH")?;
    let mesh = read_mesh(std::path::Path::new(&path), &ReadLimits::default())?;
    let t = Instant::now();
    let idx = SurfaceIndex::new(&mesh, |_| true);
    let build = t.elapsed().as_secs_f64() * 1e3;
    let samples = dense_samples(&mesh, 0.1, 64, |_| true);
    let mut queries = Vec::with_capacity(samples.len());
    for (i, s) in samples.iter().enumerate() {
        let f = mesh.faces[s.face as usize];
        let t = f.map(|v| mesh.positions[v as usize].map(f64::from));
        let e1 = [0, 1, 2].map(|k| t[1][k] - t[0][k]);
        let e2 = [0, 1, 2].map(|k| t[2][k] - t[0][k]);
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
        let off = ((i * 7919) % 601) as f64 / 1000.0 - 0.3;
        queries.push([0, 1, 2].map(|k| s.point[k] + off * n[k] / l));
    }
    let t = Instant::now();
    let mut inside = 0usize;
    for q in &queries {
        if idx.closest_within(*q, 1.5).is_some_and(|c| c.inside) {
            inside += 1;
        }
    }
    let bounded = t.elapsed().as_secs_f64() * 1e6 / queries.len() as f64;
    let t = Instant::now();
    for q in queries.iter().step_by(10) {
        let _ = idx.closest(*q);
    }
    let unbounded = t.elapsed().as_secs_f64() * 1e6 / (queries.len() / 10) as f64;
    let exact: Vec<f64> = queries
        .iter()
        .map(|q| idx.closest(*q).map_or(1.0, |c| c.distance))
        .collect();
    let t = Instant::now();
    let mut hits = 0usize;
    for (q, d) in queries.iter().zip(&exact) {
        if idx.closest_within(*q, d * 1.02 + 1e-3).is_some() {
            hits += 1;
        }
    }
    let tight = t.elapsed().as_secs_f64() * 1e6 / queries.len() as f64;
    println!("tight bound: {tight:.2} µs/query ({hits} hits)");
    let t = Instant::now();
    let near = NearIndex::new(&mesh, |_| true);
    let near_build = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let mut near_inside = 0usize;
    for q in &queries {
        if near.closest_within(*q, 1.5).is_some_and(|c| c.inside) {
            near_inside += 1;
        }
    }
    let near_q = t.elapsed().as_secs_f64() * 1e6 / queries.len() as f64;
    println!(
        "grid: build {near_build:.1} ms, closest_within(1.5) {near_q:.2} µs/query, inside {near_inside}"
    );
    println!(
        "faces {} build {build:.1} ms; {} queries: closest_within(1.5) {bounded:.2} µs/query, closest {unbounded:.2} µs/query; inside {inside}",
        mesh.faces.len(),
        queries.len()
    );
    Ok(())
}
