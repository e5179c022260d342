//! `crownsmith eval`: generate every case that has a `crown_gt` and compare with it.

use std::path::PathBuf;

use anyhow::Context;
use crownsmith_mesh::ReadLimits;
use crownsmith_pipeline::{Options, compare_to_gt, load_case};
use rayon::prelude::*;
use serde::Serialize;

use super::common::{ModelArgs, SurfaceArgs, case_dirs, emit, outln, write_json};

/// Options of `crownsmith eval`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  crownsmith eval --cases tests/data --json eval.json")]
pub struct Args {
    /// A case folder or a folder of case folders; cases without crown_gt are skipped.
    #[arg(long, value_name = "DIR")]
    pub cases: PathBuf,
    /// Also write the per-case rows and the means as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Cases in parallel.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Seed of the surface sampling used for Chamfer / F-score.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub surface: SurfaceArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// One evaluated case (mm).
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    case: String,
    cd_l1_mm: f64,
    cd_l2_mm2: f64,
    f_score_0_1: f64,
    f_score_0_3: f64,
    margin_mean_mm: Option<f64>,
    margin_max_mm: Option<f64>,
    occlusal_min_sd_mm: Option<f64>,
    penetration: Option<bool>,
    watertight: bool,
    total_ms: f64,
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let dirs = case_dirs(&args.cases)?;
    let pipeline = args.model.pipeline(args.jobs.max(1))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs.max(1))
        .build()?;
    let rows: Vec<anyhow::Result<Option<Row>>> = pool.install(|| {
        dirs.par_iter()
            .map(|d| -> anyhow::Result<Option<Row>> {
                let case = load_case(d, &ReadLimits::default())?;
                let Some(gt) = case.crown_gt.clone() else {
                    return Ok(None);
                };
                let crown = pipeline
                    .generate(
                        &case,
                        &Options {
                            dpsr_resolution: args.surface.res,
                            dpsr_sigma: args.surface.sigma,
                            // The ground truth is the anatomy: compare the outer surface only.
                            finish: crownsmith_pipeline::FinishOptions {
                                output: crownsmith_pipeline::OutputKind::OuterShell,
                                ..Default::default()
                            },
                            ..Options::default()
                        },
                    )
                    .with_context(|| format!("case {}", d.display()))?;
                let m = compare_to_gt(&crown.mesh, &gt, args.seed)?;
                let qa = crown.qa.as_ref();
                Ok(Some(Row {
                    case: d
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                    cd_l1_mm: m.chamfer.l1,
                    cd_l2_mm2: m.chamfer.l2,
                    f_score_0_1: m.f_score_0_1,
                    f_score_0_3: m.f_score_0_3,
                    margin_mean_mm: qa.and_then(|q| q.margin_fit).map(|f| f.mean),
                    margin_max_mm: qa.and_then(|q| q.margin_fit).map(|f| f.max),
                    occlusal_min_sd_mm: qa
                        .and_then(|q| q.occlusal)
                        .map(|o| o.min_signed_distance_mm),
                    penetration: qa.and_then(|q| q.occlusal).map(|o| o.penetration),
                    watertight: qa.is_some_and(|q| q.mesh.watertight),
                    total_ms: crown.timings.total().as_secs_f64() * 1e3,
                }))
            })
            .collect()
    });
    let mut ok = Vec::new();
    for r in rows {
        match r {
            Ok(Some(row)) => ok.push(row),
            Ok(None) => {}
            Err(e) => eprintln!("error: {e:#}"),
        }
    }
    if ok.is_empty() {
        anyhow::bail!(
            "no case with a crown_gt was evaluated under {}",
            args.cases.display()
        );
    }
    let mut out = String::new();
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    outln!(
        out,
        "{:<24} {:>9} {:>10} {:>7} {:>7} {:>9} {:>8} {:>9} {:>5} {:>8}",
        "case",
        "CD-L1 mm",
        "CD-L2 mm²",
        "F@0.1",
        "F@0.3",
        "margin μ",
        "margin↑",
        "occl min",
        "tight",
        "ms"
    );
    for r in &ok {
        outln!(
            out,
            "{:<24} {:>9.4} {:>10.4} {:>7.3} {:>7.3} {:>9} {:>8} {:>9} {:>5} {:>8.0}",
            r.case,
            r.cd_l1_mm,
            r.cd_l2_mm2,
            r.f_score_0_1,
            r.f_score_0_3,
            opt(r.margin_mean_mm),
            opt(r.margin_max_mm),
            opt(r.occlusal_min_sd_mm),
            r.watertight,
            r.total_ms
        );
    }
    let n = ok.len() as f64;
    let mean = |f: &dyn Fn(&Row) -> f64| ok.iter().map(f).sum::<f64>() / n;
    let means = serde_json::json!({
        "cases": ok.len(),
        "cd_l1_mm": mean(&|r| r.cd_l1_mm),
        "cd_l2_mm2": mean(&|r| r.cd_l2_mm2),
        "f_score_0_1": mean(&|r| r.f_score_0_1),
        "f_score_0_3": mean(&|r| r.f_score_0_3),
        "watertight_share": mean(&|r| f64::from(u8::from(r.watertight))),
    });
    outln!(
        out,
        "{:<24} {:>9.4} {:>10.4} {:>7.3} {:>7.3}   ({} cases)",
        "mean",
        means["cd_l1_mm"].as_f64().unwrap_or(0.0),
        means["cd_l2_mm2"].as_f64().unwrap_or(0.0),
        means["f_score_0_1"].as_f64().unwrap_or(0.0),
        means["f_score_0_3"].as_f64().unwrap_or(0.0),
        ok.len()
    );
    if let Some(p) = &args.json {
        write_json(p, &serde_json::json!({ "rows": ok, "mean": means }))?;
    }
    emit(&out)
}
