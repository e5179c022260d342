//! ONNX Runtime inference of the default model on the sample case's context (issue 7's latency
//! target: ≤ 60 ms median on 2 threads): builds the model input once, then times `N` runs
//! (default 21, after a warm-up) of [`Model::infer`] with 1 and with 2 intra-op threads, and
//! prints each median, its ratio to the 60 ms target (≤ 1 meets it) and the load average (the
//! figure is only comparable on an otherwise idle machine).
//!
//! `cargo bench -p crownsmith-pipeline --bench inference` (env: `CROWNSMITH_BENCH_N` runs;
//! ORT_DYLIB_PATH must point to ONNX Runtime).

use std::path::Path;
use std::time::Instant;

use crownsmith_mesh::ReadLimits;
use crownsmith_model::{Model, ModelInput, ModelOptions};
use crownsmith_pipeline::context::build_context;
use crownsmith_pipeline::load_case;

/// Issue 7's target for one inference on 2 threads, ms.
const TARGET_MS: f64 = 60.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::var("CROWNSMITH_BENCH_N").map_or(Ok(21), |v| v.parse())?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let case = load_case(&root.join("tests/data/sample_case"), &ReadLimits::default())?;
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_owned))
        .unwrap_or_else(|| "?".into());
    println!("default model, sample case, {n} runs per setting, load average {load}");
    for threads in [1, 2] {
        let options = ModelOptions {
            intra_threads: threads,
            ..ModelOptions::default()
        };
        let model = Model::load(&root.join("models/default"), &options)?;
        let ctx = build_context(&case, model.manifest())?;
        let input = ModelInput {
            batch: 1,
            context: ctx.context.clone(),
            margin: ctx.margin.clone(),
            fdi: vec![i64::from(case.tooth_fdi)],
        };
        model.infer(&input)?;
        let mut ms = Vec::with_capacity(n);
        for _ in 0..n.max(1) {
            let t = Instant::now();
            model.infer(&input)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let m = median(ms);
        println!(
            "{threads} thread(s): inference median {m:.1} ms; ratio to the {TARGET_MS} ms target {:.2} ({})",
            m / TARGET_MS,
            if m <= TARGET_MS { "met" } else { "not met" }
        );
    }
    Ok(())
}
