//! Finish + QA timing on the sample case with the default model (the issue-8 benchmark):
//! runs the whole pipeline `N` times (default 11) at the given DPSR resolution (default 128)
//! and prints the median of the finish stage, the QA stage and their sum, with the crown's
//! validity and QA figures. Stage times come from the pipeline's own per-stage timings, so
//! inference does not enter the figure.
//!
//! `cargo run --profile test -p crownsmith-pipeline --example finish_timing [-- N RES]`
//! (ORT_DYLIB_PATH must point to ONNX Runtime).

use std::path::Path;
use std::sync::Arc;

use crownsmith_mesh::ReadLimits;
use crownsmith_model::{Model, ModelOptions};
use crownsmith_pipeline::finish::{solid_report, stl_round_trip_report};
use crownsmith_pipeline::{Options, Pipeline, load_case};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(Ok(11), |a| a.parse())?;
    let res: usize = args.next().map_or(Ok(128), |a| a.parse())?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = Model::load(&root.join("models/default"), &ModelOptions::default())?;
    let pipeline = Pipeline::new(Arc::new(model));
    let case = load_case(&root.join("tests/data/sample_case"), &ReadLimits::default())?;
    let opts = Options {
        dpsr_resolution: Some(res),
        ..Options::default()
    };
    let (mut finish, mut qa, mut both) = (Vec::new(), Vec::new(), Vec::new());
    let mut last = None;
    for _ in 0..n {
        let crown = pipeline.generate(&case, &opts)?;
        let (f, q) = (
            crown.timings.finish.as_secs_f64() * 1e3,
            crown.timings.qa.as_secs_f64() * 1e3,
        );
        finish.push(f);
        qa.push(q);
        both.push(f + q);
        last = Some(crown);
    }
    let crown = last.ok_or("no run")?;
    let threads = std::thread::available_parallelism().map_or(1, |p| p.get());
    println!(
        "sample case, {res}³, {n} runs, {threads} threads: finish {:.1} ms, QA {:.1} ms, finish + QA {:.1} ms (median; target ≤ 60 ms on 2 cores)",
        median(finish),
        median(qa),
        median(both)
    );
    let s = solid_report(&crown.mesh);
    let b = stl_round_trip_report(&crown.mesh)?;
    println!(
        "solid valid {} (after STL round trip {}), {} triangles, volume {:.1} mm³",
        s.is_valid(),
        b.is_valid(),
        crown.mesh.faces.len(),
        s.volume_mm3
    );
    if let Some(q) = &crown.qa {
        if let Some(m) = &q.margin_fit {
            println!(
                "margin deviation: max {:.4} mm, mean {:.4} mm",
                m.max, m.mean
            );
        }
        if let Some(g) = &q.intaglio_gap {
            println!(
                "intaglio → die: median {:.4} mm, max {:.4} mm, min {:.4} mm",
                g.median, g.max, g.min
            );
        }
        if let Some(t) = &q.thickness {
            println!(
                "wall thickness: min {:.3} mm at model {:.2?}, median {:.3} mm, {:.1} % below {} mm",
                t.min_mm,
                t.min_location_model_mm,
                t.median_mm,
                100.0 * t.share_below_min,
                t.min_allowed_mm
            );
        }
    }
    for w in &crown.warnings {
        println!("warning: {w}");
    }
    Ok(())
}
