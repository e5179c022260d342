//! Finish + QA on the sample case with the default model (the issue-8 benchmark): runs the
//! whole pipeline `N` times (default 11) at the given DPSR resolution (default 128) and prints
//! the median of the finish stage, the QA stage and their sum, and the sum's ratio to the
//! 60 ms target (≤ 1 meets it; the target is for 2 cores), the adaptation stage's median against its
//! 50 ms target (issue 9), with the crown's validity and QA
//! figures. Stage times come from the pipeline's own per-stage timings, so inference does not
//! enter the figure; the load average is printed because the figure is only comparable on an
//! otherwise idle machine.
//!
//! `cargo bench -p crownsmith-pipeline --bench finish_qa` (env: `CROWNSMITH_BENCH_N` runs,
//! default 11; `CROWNSMITH_BENCH_RES` DPSR resolution, default 128; `CROWNSMITH_BENCH_SPANS`
//! set: one more run printing each span's time; `CROWNSMITH_BENCH_CASE` another case folder —
//! the targets are for the sample case; ORT_DYLIB_PATH must point to ONNX Runtime).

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
    let env = |k: &str, d: usize| -> Result<usize, Box<dyn std::error::Error>> {
        std::env::var(k).map_or(Ok(d), |v| Ok(v.parse()?))
    };
    let n = env("CROWNSMITH_BENCH_N", 11)?.max(1);
    let res = env("CROWNSMITH_BENCH_RES", 128)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = Model::load(&root.join("models/default"), &ModelOptions::default())?;
    let pipeline = Pipeline::new(Arc::new(model));
    let case_dir = std::env::var_os("CROWNSMITH_BENCH_CASE").map_or_else(
        || root.join("tests/data/sample_case"),
        std::path::PathBuf::from,
    );
    let case = load_case(&case_dir, &ReadLimits::default())?;
    let opts = Options {
        dpsr_resolution: Some(res),
        ..Options::default()
    };
    let (mut finish, mut qa, mut both) = (Vec::new(), Vec::new(), Vec::new());
    let mut adapt = Vec::new();
    let mut last = None;
    for _ in 0..n {
        let crown = pipeline.generate(&case, &opts)?;
        let (f, q) = (
            crown.timings.finish.as_secs_f64() * 1e3,
            crown.timings.qa.as_secs_f64() * 1e3,
        );
        adapt.push(crown.timings.adapt.as_secs_f64() * 1e3);
        finish.push(f);
        qa.push(q);
        both.push(f + q);
        last = Some(crown);
    }
    let crown = last.ok_or("no run")?;
    if std::env::var_os("CROWNSMITH_BENCH_SPANS").is_some() {
        // One more run with every span's busy time on stderr (the profile of the figure); a
        // global subscriber, so spans on rayon's worker threads (trim ∥ intaglio, QA's
        // thickness ∥ die index) are printed too.
        let sub = tracing_subscriber::fmt()
            .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
            .with_env_filter("crownsmith_pipeline=debug")
            .with_writer(std::io::stderr)
            .finish();
        tracing::subscriber::set_global_default(sub)?;
        pipeline.generate(&case, &opts)?;
    }
    let threads = std::thread::available_parallelism().map_or(1, |p| p.get());
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load = load.split_whitespace().next().unwrap_or("?");
    const TARGET_MS: f64 = 60.0;
    const ADAPT_TARGET_MS: f64 = 50.0;
    let adapt = median(adapt);
    let total = median(both);
    println!(
        "{}, {res}³, {n} runs, {threads} threads, load average {load}: finish {:.1} ms, QA {:.1} ms (medians)",
        if std::env::var_os("CROWNSMITH_BENCH_CASE").is_some() {
            format!("case {}", case_dir.display())
        } else {
            "sample case".to_string()
        },
        median(finish),
        median(qa),
    );
    println!(
        "finish + QA median {total:.1} ms; ratio to the {TARGET_MS} ms target {:.2} ({})",
        total / TARGET_MS,
        if total <= TARGET_MS { "met" } else { "not met" }
    );
    println!(
        "adaptation median {adapt:.1} ms; ratio to the {ADAPT_TARGET_MS} ms target {:.2} ({})",
        adapt / ADAPT_TARGET_MS,
        if adapt <= ADAPT_TARGET_MS {
            "met"
        } else {
            "not met"
        }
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
