//! Parity of the Rust DPSR with the numpy reference (`tests/fixtures/dpsr_reference.py`) on the
//! golden fixtures in `tests/data/dpsr/`: max |Δψ| / max |ψ| ≤ 1e−4.

mod common;

use common::{read_npy_f32, repo_root, rows3};
use crownsmith_dpsr::Dpsr;

fn check(res: usize, sigma: f64) {
    let dir = repo_root().join("tests/data/dpsr");
    let (_, p) = read_npy_f32(&dir.join("points.npy"));
    let (_, n) = read_npy_f32(&dir.join("normals.npy"));
    let (shape, golden) = read_npy_f32(&dir.join(format!("psi_r{res}_s{}.npy", sigma as i64)));
    assert_eq!(shape, vec![res, res, res]);
    let psi = Dpsr::new(res, sigma)
        .unwrap()
        .solve(&rows3(&p), &rows3(&n))
        .unwrap();
    let max_abs = golden.iter().fold(0f32, |m, v| m.max(v.abs()));
    let max_err = psi
        .data()
        .iter()
        .zip(&golden)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    let rel = max_err / max_abs;
    println!("r={res} sigma={sigma}: max |Δψ| / max |ψ| = {rel:.2e}");
    assert!(
        rel <= 1e-4,
        "r={res} σ={sigma}: relative error {rel:e} > 1e-4"
    );
    assert!((psi.at(0, 0, 0) - 0.5).abs() < 1e-6);
}

#[test]
fn parity_r32_sigma0() {
    check(32, 0.0);
}

#[test]
fn parity_r32_sigma2() {
    check(32, 2.0);
}

#[test]
fn parity_r64_sigma0() {
    check(64, 0.0);
}

#[test]
fn parity_r64_sigma2() {
    check(64, 2.0);
}
