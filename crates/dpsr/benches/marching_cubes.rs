//! Criterion benches: marching cubes on a DPSR sphere field at 128³ and 256³.

use criterion::{Criterion, criterion_group, criterion_main};
use crownsmith_dpsr::{Grid3, marching_cubes};

fn sphere_field(r: usize) -> Grid3 {
    let mut d = Vec::with_capacity(r * r * r);
    let c = r as f64 * 0.5;
    for i in 0..r {
        for j in 0..r {
            for k in 0..r {
                let q = ((i as f64 - c).powi(2) + (j as f64 - c).powi(2) + (k as f64 - c).powi(2))
                    .sqrt();
                d.push((q / r as f64 - 0.3) as f32);
            }
        }
    }
    Grid3::from_vec(r, d).expect("size")
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("marching_cubes");
    g.sample_size(10);
    for res in [128usize, 256] {
        let f = sphere_field(res);
        g.bench_function(format!("sphere_{res}"), |b| {
            b.iter(|| marching_cubes(&f, 0.0).expect("mc"))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
