//! Criterion benches: DPSR solve and its four FFTs at 128³ and 256³ with 20,000 oriented points.

use criterion::{Criterion, criterion_group, criterion_main};
use crownsmith_dpsr::Dpsr;

fn sphere(n: usize) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    crownsmith_dpsr::fibonacci_sphere(n, [0.5; 3], 0.3)
}

fn bench(c: &mut Criterion) {
    let (p, n) = sphere(20_000);
    let mut g = c.benchmark_group("dpsr");
    g.sample_size(10);
    for res in [128usize, 256] {
        let d = Dpsr::new(res, 2.0).expect("valid resolution");
        g.bench_function(format!("solve_{res}"), |b| {
            b.iter(|| d.solve(&p, &n).expect("solve"))
        });
        let mut buf = vec![0.25f32; res * res * res];
        g.bench_function(format!("fft4_{res}"), |b| {
            b.iter(|| crownsmith_dpsr::spectral::fft_floor(&d, &mut buf).expect("fft"))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
