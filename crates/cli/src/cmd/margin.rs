//! `crownsmith margin`: detect the margin line on a die mesh and write it as `.xyz` (issue 22).
//!
//! The line is what `generate --margin` and a case folder's `margin_line.xyz` read: one
//! `x y z` per line, mm, the die's frame, ordered and implicitly closed. The detector is
//! `crownsmith_margin::detect_margin` (geometric, no model).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use crownsmith_margin::{DetectOptions, MarginDetection, detect_margin};
use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::read_path;
use crownsmith_pipeline::LOW_MARGIN_CONFIDENCE;
use crownsmith_pipeline::case::parse_margin;
use crownsmith_pipeline::validate::check_margin;

use super::common::emit;

/// Options of `crownsmith margin`.
#[derive(Debug, clap::Args)]
#[command(
    long_about = "Detect the margin line on a die (the prepared tooth) and write it as .xyz: one \"x y z\" per line, mm, in the die's frame, ordered, implicitly closed, points at most 0.1 mm apart — the format of a case's margin_line.xyz and of `generate --margin`.\n\nPrints the number of points, the confidence (0 = a guess … 1 = a clear crest all the way round; below 0.7 it also says why), and the insertion axis the detector assumed. The detection is geometric (no model): it looks for the closed convex crest around the insertion axis where the preparation meets the unprepared tooth.",
    after_help = "Examples:\n  crownsmith margin --die tests/data/sample_case/die.ply -o margin.xyz\n  crownsmith margin --die die.stl --tooth 36 -o margin.xyz --png margin.png\n\nLimits: the die must be a triangle mesh of the prepared tooth alone (crop gingiva and neighbours away), in mm, 200–400,000 triangles; the margin must be a single height over the angle around the axis. A die with no crest around its axis (a smooth stump) gives an error: mark the margin by hand.\n\nExit status: 0 when a line was written (also at low confidence: read the confidence), 1 when no line could be detected or an input was unusable."
)]
pub struct Args {
    /// The die mesh (.ply, .stl or .obj; mm): the prepared tooth, a triangle mesh, open or
    /// closed base, any orientation.
    #[arg(long, value_name = "DIE.{ply,stl,obj}")]
    pub die: PathBuf,
    /// FDI tooth number (11–48), when known: anterior teeth (x1–x3) allow the steeper
    /// interproximal scallop of their margin. Omit when unknown.
    #[arg(long, value_name = "FDI", value_parser = parse_fdi)]
    pub tooth: Option<u8>,
    /// The master arch scan. Accepted for the CLI's symmetry with `generate` and ignored: the
    /// detector uses the die alone for now (the file must exist).
    #[arg(long, value_name = "M.{ply,stl,obj}")]
    pub master: Option<PathBuf>,
    /// Output margin line (.xyz, one "x y z" per line, mm, the die's frame).
    #[arg(short = 'o', long, value_name = "MARGIN.xyz")]
    pub output: PathBuf,
    /// Also write a PNG of the die seen from 40° above the margin plane, the detected line in
    /// red (pale red where the die hides it).
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
}

/// Parses `--tooth`: an FDI number 11–48 (quadrant 1–4, position 1–8).
fn parse_fdi(s: &str) -> Result<u8, String> {
    match s.trim().parse::<u8>() {
        Ok(f) if (1..=4).contains(&(f / 10)) && (1..=8).contains(&(f % 10)) => Ok(f),
        _ => Err(format!(
            "{s:?} is not an FDI tooth number 11–48 (e.g. 36 = lower left first molar); omit --tooth when unknown"
        )),
    }
}

/// The line as `.xyz` text: one `x y z` per line, µm resolution.
fn xyz_text(points: &[[f64; 3]]) -> String {
    let mut out = String::with_capacity(points.len() * 32);
    for p in points {
        let _ = writeln!(out, "{:.6} {:.6} {:.6}", p[0], p[1], p[2]);
    }
    out
}

/// Length of the closed line, mm.
fn loop_length(points: &[[f64; 3]]) -> f64 {
    (0..points.len())
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % points.len()]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        })
        .sum()
}

/// What `margin` prints.
fn summary(d: &MarginDetection, output: &Path) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "margin: {} points, {:.1} mm around → {}",
        d.points.len(),
        loop_length(&d.points),
        output.display()
    );
    let _ = writeln!(o, "confidence: {:.2}", d.confidence);
    let _ = writeln!(
        o,
        "axis: {:.4} {:.4} {:.4} (unit insertion axis, die frame, toward occlusal)",
        d.axis[0], d.axis[1], d.axis[2]
    );
    if d.confidence < LOW_MARGIN_CONFIDENCE {
        let _ = writeln!(
            o,
            "low confidence (below {LOW_MARGIN_CONFIDENCE}): {}; check the line (--png) before using it",
            d.reason.as_deref().unwrap_or("no single reason")
        );
    }
    o
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    if let Some(m) = args.master.as_ref().filter(|m| !m.is_file()) {
        bail!(
            "--master {}: no such file (it is ignored by the detector for now; leave it out)",
            m.display()
        );
    }
    let die = read_path(&args.die, &ReadLimits::default())
        .with_context(|| format!("reading the die {}", args.die.display()))?
        .into_mesh();
    if die.faces.is_empty() {
        bail!(
            "{}: the die has no triangles (a point cloud); margin detection needs the die as a triangle mesh (PLY/STL/OBJ with faces)",
            args.die.display()
        );
    }
    let d = detect_margin(&die, args.tooth, &DetectOptions::default())
        .with_context(|| format!("detecting the margin on {}", args.die.display()))?;
    let text = xyz_text(&d.points);
    // What generate and case folders read back must accept it.
    let back = parse_margin(text.as_bytes(), &args.output)?;
    check_margin(&back).with_context(|| {
        format!(
            "the detected line of {} is not a usable margin line (please report this)",
            args.die.display()
        )
    })?;
    std::fs::write(&args.output, &text)
        .with_context(|| format!("writing {}", args.output.display()))?;
    if let Some(p) = &args.png {
        super::render::render_margin_png(p, &die, &d.points, d.axis)?;
    }
    emit(&summary(&d, &args.output))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fdi_numbers_are_checked() {
        assert_eq!(parse_fdi("36"), Ok(36));
        assert_eq!(parse_fdi("11"), Ok(11));
        for bad in ["0", "10", "19", "49", "51", "x", "-3", "360"] {
            assert!(parse_fdi(bad).unwrap_err().contains("FDI"), "{bad}");
        }
    }

    #[test]
    fn xyz_reads_back_as_a_margin_line() {
        let pts: Vec<[f64; 3]> = (0..32)
            .map(|i| {
                let a = i as f64 / 32.0 * std::f64::consts::TAU;
                [4.0 * a.cos(), 4.0 * a.sin(), 0.25 * (2.0 * a).cos()]
            })
            .collect();
        let back = parse_margin(xyz_text(&pts).as_bytes(), Path::new("m.xyz")).expect("parse");
        assert_eq!(back.len(), pts.len());
        for (a, b) in pts.iter().zip(&back) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6));
        }
        check_margin(&back).expect("a closed line");
    }
}
