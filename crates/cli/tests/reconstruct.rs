//! `crownsmith reconstruct` run as a process on real files.

use std::process::Command;

use crownsmith_mesh::io::{read_mesh, write_point_cloud};
use crownsmith_mesh::topology::MeshReport;
use crownsmith_mesh::{PointCloud, ReadLimits};

fn sphere_cloud(with_normals: bool) -> PointCloud {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let n = 8000;
    let (mut p, mut nr) = (Vec::new(), Vec::new());
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let t = golden * i as f64;
        let d = [r * t.cos(), r * t.sin(), z];
        p.push([
            (10.0 + 5.0 * d[0]) as f32,
            (-3.0 + 5.0 * d[1]) as f32,
            (2.0 + 5.0 * d[2]) as f32,
        ]);
        nr.push(d.map(|v| v as f32));
    }
    PointCloud {
        positions: p,
        normals: with_normals.then_some(nr),
    }
}

#[test]
fn reconstructs_a_sphere_to_stl() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("pts.ply");
    write_point_cloud(&input, &sphere_cloud(true)).unwrap();
    let out = dir.path().join("sphere.stl");
    let o = Command::new(env!("CARGO_BIN_EXE_crownsmith"))
        .args(["reconstruct", "--points"])
        .arg(&input)
        .args(["--res", "64", "--sigma", "2", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for step in [
        "rasterize",
        "forward FFT",
        "inverse FFT",
        "march cubes",
        "total",
    ] {
        assert!(stdout.contains(step), "missing timing {step}: {stdout}");
    }
    let mesh = read_mesh(&out, &ReadLimits::default()).unwrap();
    let rep = MeshReport::of(&mesh);
    assert!(
        rep.watertight && rep.closed_oriented && rep.signed_volume > 0.0,
        "{rep:?}"
    );
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 125.0;
    assert!(
        (rep.signed_volume - exact).abs() / exact < 0.03,
        "{}",
        rep.signed_volume
    );
}

#[test]
fn missing_normals_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("pts.ply");
    write_point_cloud(&input, &sphere_cloud(false)).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_crownsmith"))
        .args(["reconstruct", "--points"])
        .arg(&input)
        .args(["-o", "x.stl"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no normals") && err.contains("pts.ply"),
        "{err}"
    );
}

#[test]
fn bad_resolution_and_output_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("pts.ply");
    write_point_cloud(&input, &sphere_cloud(true)).unwrap();
    let run = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_crownsmith"))
            .args(["reconstruct", "--points"])
            .arg(&input)
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&["--res", "63", "-o", "x.stl"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("resolution 63"));
    let o = run(&["-o", &dir.path().join("x.vtk").display().to_string()]);
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains(".ply, .stl or .obj")
    );
}
