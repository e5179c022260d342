//! Timing probe used by `benches/compare_anchors.py`: runs DPSR, its four FFTs alone, and
//! marching cubes on oriented points on a sphere, and prints one JSON line of median times (ms)
//! and the peak resident memory of the process.
//!
//! Usage: `dpsr_timing RES [POINTS=20000] [REPEATS=7] [--only-solve]`
//! (set `RAYON_NUM_THREADS` to fix the thread count).

use std::time::Instant;

use crownsmith_dpsr::{Dpsr, marching_cubes};

fn sphere(n: usize) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    crownsmith_dpsr::fibonacci_sphere(n, [0.5; 3], 0.3)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let res: usize = args
        .get(1)
        .ok_or("usage: dpsr_timing RES [POINTS] [REPEATS] [--only-solve]")?
        .parse()?;
    let n: usize = args.get(2).map_or(Ok(20_000), |s| s.parse())?;
    let reps: usize = args.get(3).map_or(Ok(7), |s| s.parse())?;
    let only_solve = args.iter().any(|a| a == "--only-solve");
    let (p, nr) = sphere(n);
    let dpsr = Dpsr::new(res, 2.0)?;
    let psi = dpsr.solve(&p, &nr)?; // warm-up (page faults, plans)
    let solve = median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                let g = dpsr.solve(&p, &nr);
                let e = t.elapsed().as_secs_f64() * 1e3;
                drop(g);
                e
            })
            .collect(),
    );
    let rss_solve = peak_rss_mb();
    let (mut fft, mut mc, mut tris) = (f64::NAN, f64::NAN, 0usize);
    if !only_solve {
        let mut buf = psi.data().to_vec();
        fft = median(
            (0..reps)
                .map(|_| {
                    let t = Instant::now();
                    crownsmith_dpsr::spectral::fft_floor(&dpsr, &mut buf).ok();
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect(),
        );
        mc = median(
            (0..reps)
                .map(|_| {
                    let t = Instant::now();
                    let m = marching_cubes(&psi, 0.0)
                        .map(|m| m.faces.len())
                        .unwrap_or(0);
                    tris = m;
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect(),
        );
    }
    println!(
        "{{\"res\": {res}, \"points\": {n}, \"threads\": {}, \"dpsr_ms\": {solve:.3}, \"fft4_ms\": {fft:.3}, \"mc_ms\": {mc:.3}, \"mc_triangles\": {tris}, \"peak_rss_mb_after_solve\": {rss_solve:.1}}}",
        rayon::current_num_threads()
    );
    Ok(())
}
