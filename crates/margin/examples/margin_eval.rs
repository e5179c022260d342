//! Run margin detection over a folder of case folders and compare with their `margin_line.xyz`.
//!
//! ```sh
//! cargo run --release -p crownsmith-margin --example margin_eval -- --cases generated/stress-v1
//! ```
//!
//! Per case: die faces, mean symmetric distance (mm) between the detected and the true line (both
//! resampled at 0.02 mm; the mean of the two directed mean point-to-polyline distances), the
//! largest of those distances, time (ms, detection only, not reading), confidence. Then the share
//! of cases ≤ 0.1 mm and ≤ 0.2 mm and the median time, overall and per stress variant (the text
//! after `--` in the case name).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crownsmith_margin::{DetectOptions, detect_margin};
use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::read_mesh;

fn read_xyz(path: &Path) -> Result<Vec<[f64; 3]>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|t| {
                    t.parse::<f64>()
                        .map_err(|e| format!("{}: {e}", path.display()))
                })
                .collect::<Result<_, _>>()?;
            if v.len() < 3 {
                return Err(format!(
                    "{}: a line with fewer than 3 numbers",
                    path.display()
                ));
            }
            Ok([v[0], v[1], v[2]])
        })
        .collect()
}

fn resample(points: &[[f64; 3]], spacing: f64) -> Vec<[f64; 3]> {
    let n = points.len();
    let mut out = Vec::new();
    for k in 0..n {
        let a = points[k];
        let b = points[(k + 1) % n];
        let d = dist(a, b);
        let m = ((d / spacing).ceil() as usize).max(1);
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

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Mean and max of the nearest-point distances from `a` to `b` (both densely sampled).
fn directed(a: &[[f64; 3]], b: &[[f64; 3]]) -> (f64, f64) {
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    for &p in a {
        let d = b.iter().map(|&q| dist(p, q)).fold(f64::INFINITY, f64::min);
        sum += d;
        max = max.max(d);
    }
    (sum / a.len() as f64, max)
}

/// Mean signed offset along `axis` of the nearest point of `det` from each point of `truth`, mm
/// (positive: the detected line runs occlusal of the true one).
fn height_offset(truth: &[[f64; 3]], det: &[[f64; 3]], axis: [f64; 3]) -> f64 {
    let mut sum = 0.0;
    for &p in truth {
        let q = det
            .iter()
            .copied()
            .min_by(|a, b| dist(p, *a).total_cmp(&dist(p, *b)))
            .unwrap_or(p);
        sum += (q[0] - p[0]) * axis[0] + (q[1] - p[1]) * axis[1] + (q[2] - p[2]) * axis[2];
    }
    sum / truth.len().max(1) as f64
}

fn fdi_of(case: &Path) -> Option<u8> {
    let text = std::fs::read_to_string(case.join("case.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("tooth_fdi")?
        .as_u64()
        .and_then(|f| u8::try_from(f).ok())
}

struct Row {
    variant: String,
    dist: Option<f64>,
    ms: f64,
}

fn summary(label: &str, rows: &[&Row]) {
    let n = rows.len();
    let le = |t: f64| {
        rows.iter()
            .filter(|r| r.dist.is_some_and(|d| d <= t))
            .count()
    };
    let mut times: Vec<f64> = rows.iter().map(|r| r.ms).collect();
    times.sort_by(f64::total_cmp);
    let med = if times.is_empty() {
        0.0
    } else {
        times[times.len() / 2]
    };
    let mut dists: Vec<f64> = rows.iter().filter_map(|r| r.dist).collect();
    dists.sort_by(f64::total_cmp);
    let dmed = if dists.is_empty() {
        f64::NAN
    } else {
        dists[dists.len() / 2]
    };
    println!(
        "{label:<10} n={n:>3}  <=0.1mm {:>3}/{n} ({:>5.1} %)  <=0.2mm {:>3}/{n} ({:>5.1} %)  median dist {dmed:.3} mm  median time {med:.0} ms",
        le(0.1),
        100.0 * le(0.1) as f64 / n.max(1) as f64,
        le(0.2),
        100.0 * le(0.2) as f64 / n.max(1) as f64,
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut cases: Option<PathBuf> = None;
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--cases" => {
                cases = args.get(i + 1).map(PathBuf::from);
                i += 2;
            }
            "-h" | "--help" => {
                println!(
                    "usage: margin_eval --cases DIR   (DIR holds case folders with die.* and margin_line.xyz)"
                );
                return;
            }
            other => {
                eprintln!("error: unknown argument {other:?}; try --help");
                std::process::exit(2);
            }
        }
    }
    let Some(root) = cases else {
        eprintln!("error: --cases DIR is required; try --help");
        std::process::exit(2);
    };
    let mut folders: Vec<PathBuf> = match std::fs::read_dir(&root) {
        Ok(rd) => rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("margin_line.xyz").is_file())
            .collect(),
        Err(e) => {
            eprintln!(
                "error: {}: {e}; generate the cases first (see README)",
                root.display()
            );
            std::process::exit(2);
        }
    };
    folders.sort();
    let opts = DetectOptions::default();
    let mut rows = Vec::new();
    println!(
        "{:<28} {:>7} {:>9} {:>9} {:>8} {:>8} {:>6}  reason",
        "case", "faces", "mean mm", "max mm", "dh mm", "ms", "conf"
    );
    for f in &folders {
        let name = f
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let variant = name.split("--").nth(1).unwrap_or("-").to_string();
        let die_path = ["die.ply", "die.stl", "die.obj"]
            .iter()
            .map(|d| f.join(d))
            .find(|p| p.is_file());
        let Some(die_path) = die_path else {
            println!("{name:<28} no die file");
            continue;
        };
        let die = match read_mesh(&die_path, &ReadLimits::default()) {
            Ok(d) => d,
            Err(e) => {
                println!("{name:<28} unreadable die: {e}");
                continue;
            }
        };
        let truth = match read_xyz(&f.join("margin_line.xyz")) {
            Ok(t) => t,
            Err(e) => {
                println!("{name:<28} unreadable margin: {e}");
                continue;
            }
        };
        let t0 = Instant::now();
        let res = detect_margin(&die, fdi_of(f), &opts);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        match res {
            Ok(det) => {
                let a = resample(&det.points, 0.02);
                let b = resample(&truth, 0.02);
                let (m1, x1) = directed(&a, &b);
                let (m2, x2) = directed(&b, &a);
                let d = 0.5 * (m1 + m2);
                let dh = height_offset(&b, &a, det.axis);
                println!(
                    "{name:<28} {:>7} {d:>9.3} {:>9.3} {dh:>8.3} {ms:>8.0} {:>6.2}  {}",
                    die.faces.len(),
                    x1.max(x2),
                    det.confidence,
                    det.reason.unwrap_or_default()
                );
                rows.push(Row {
                    variant,
                    dist: Some(d),
                    ms,
                });
            }
            Err(e) => {
                println!(
                    "{name:<28} {:>7} {:>9} {:>9} {:>8} {ms:>8.0} {:>6}  error: {e}",
                    die.faces.len(),
                    "-",
                    "-",
                    "-",
                    "-"
                );
                rows.push(Row {
                    variant,
                    dist: None,
                    ms,
                });
            }
        }
    }
    println!();
    let mut by: BTreeMap<String, Vec<&Row>> = BTreeMap::new();
    for r in &rows {
        by.entry(r.variant.clone()).or_default().push(r);
    }
    if by.len() > 1 {
        for (v, rs) in &by {
            summary(v, rs);
        }
    }
    summary("all", &rows.iter().collect::<Vec<_>>());
}
