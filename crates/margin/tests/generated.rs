//! Margin detection on the generated case sets with a known margin (`generated/heldout-real-v2`,
//! `generated/stress-v1`; `scripts/test.sh` and `crownsmith-train stress-data` write them). Each
//! test skips with a message when its folder is absent.

mod support;

use std::path::{Path, PathBuf};

use crownsmith_margin::{DetectOptions, detect_margin};
use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::read_mesh;

fn cases_dir(name: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../generated")
        .join(name);
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "skipping: {} is absent (generate it: see README, `scripts/test.sh`)",
            dir.display()
        );
        None
    }
}

fn read_xyz(path: &Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect()
}

/// Distances (mm) of the detected margin from the true one, per case of `dir`.
fn run_set(dir: &Path) -> Vec<(String, f64)> {
    let mut folders: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("margin_line.xyz").is_file() && p.join("die.ply").is_file())
        .collect();
    folders.sort();
    folders
        .iter()
        .map(|f| {
            let name = f.file_name().unwrap().to_string_lossy().into_owned();
            let die = read_mesh(&f.join("die.ply"), &ReadLimits::default()).unwrap();
            let truth = read_xyz(&f.join("margin_line.xyz"));
            let det = detect_margin(&die, None, &DetectOptions::default())
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            let d = support::mean_symmetric_distance(&det.points, &truth);
            assert_winds_once(&name, &det.points, det.axis);
            println!("{name}: {d:.3} mm, confidence {:.2}", det.confidence);
            (name, d)
        })
        .collect()
}

/// The loop projected on the plane across `axis` is a simple polygon (no two non-adjacent
/// segments cross) and winds once around its centroid.
fn assert_winds_once(name: &str, points: &[[f64; 3]], axis: [f64; 3]) {
    let n = points.len();
    let (e1, e2) = {
        let h = if axis[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        let c = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let e1 = c(h, axis);
        let l = (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]).sqrt();
        let e1 = [e1[0] / l, e1[1] / l, e1[2] / l];
        (e1, c(axis, e1))
    };
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let q: Vec<(f64, f64)> = points.iter().map(|&p| (dot(p, e1), dot(p, e2))).collect();
    let orient = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| {
        (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
    };
    for i in 0..n {
        let (a, b) = (q[i], q[(i + 1) % n]);
        for j in i + 2..n {
            if (j + 1) % n == i {
                continue;
            }
            let (c, d) = (q[j], q[(j + 1) % n]);
            let crosses =
                orient(a, b, c) * orient(a, b, d) < 0.0 && orient(c, d, a) * orient(c, d, b) < 0.0;
            assert!(
                !crosses,
                "{name}: segments {i} and {j} of the loop cross (seen along the axis)"
            );
        }
    }
    let cx = q.iter().map(|p| p.0).sum::<f64>() / n as f64;
    let cy = q.iter().map(|p| p.1).sum::<f64>() / n as f64;
    let turned: f64 = (0..n)
        .map(|k| {
            let (a, b) = (q[k], q[(k + 1) % n]);
            let (ax, ay, bx, by) = (a.0 - cx, a.1 - cy, b.0 - cx, b.1 - cy);
            (ax * by - ay * bx).atan2(ax * bx + ay * by)
        })
        .sum();
    assert!(
        (turned - std::f64::consts::TAU).abs() < 1e-6,
        "{name}: the loop winds {turned} rad around its centroid"
    );
}

fn check(rows: &[(String, f64)], min_share_0_1: f64) {
    let n = rows.len() as f64;
    let within = rows.iter().filter(|r| r.1 <= 0.1).count() as f64;
    for (name, d) in rows {
        assert!(
            *d <= 0.2,
            "{name}: detected margin {d:.3} mm from the true one (bound 0.2)"
        );
    }
    assert!(
        within / n >= min_share_0_1,
        "only {within}/{n} cases within 0.1 mm (need {:.0} %)",
        100.0 * min_share_0_1
    );
}

#[test]
fn heldout_real_v2_margins_within_0_2_mm() {
    let Some(dir) = cases_dir("heldout-real-v2") else {
        return;
    };
    let rows = run_set(&dir);
    assert!(!rows.is_empty(), "no cases under {}", dir.display());
    check(&rows, 0.9);
}

#[test]
fn stress_v1_margins_within_0_2_mm() {
    let Some(dir) = cases_dir("stress-v1") else {
        return;
    };
    let rows = run_set(&dir);
    assert!(!rows.is_empty(), "no cases under {}", dir.display());
    check(&rows, 0.9);
}
