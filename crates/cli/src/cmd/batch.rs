//! `crownsmith batch`: a folder of cases → one crown + report per case, in parallel, resumable.
//!
//! Layout of `--out`: `cases/<case>/crown.stl` + `cases/<case>/report.json` per finished case,
//! written into `cases/.<case>.partial/` and renamed into place when complete, so a kill never
//! leaves a half-written case that looks finished; a rerun skips every case whose folder exists
//! (failed cases too, unless `--retry-failed`) and removes stale partial folders. At the end,
//! `report.json` and `report.csv` summarise every case.
//!
//! `--shard INDEX/COUNT` keeps only the cases at positions `INDEX, INDEX+COUNT, …` of the sorted
//! case list, so COUNT machines (e.g. a Kubernetes Indexed Job, INDEX = the completion index)
//! split one case folder without overlap; each shard writes its own `--out`.
//!
//! Exit status: 0 when every case is ok; non-zero (1) when any case failed — in this run or a
//! resumed earlier one — after both summaries are written, so scripts and CI notice failures.
//! Case folders may only name regular files inside themselves (see `crownsmith_pipeline::case`).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Context;
use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::write_mesh;
use crownsmith_pipeline::{Options, load_case};
use rayon::prelude::*;

use super::common::{
    CaseReport, FinishArgs, MarginReport, ModelArgs, ModelId, SurfaceArgs, case_dirs, timings_json,
    write_json,
};

/// Options of `crownsmith batch`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  crownsmith batch --cases cases/ --out runs/batch1 --jobs 2\n  (kill it and run the same command again: finished cases are kept and skipped)"
)]
pub struct Args {
    /// Folder of case folders (each with case.json). A case without a "margin_line" entry has
    /// its margin detected on the die; its report's `margin` says so, with the confidence.
    #[arg(long, value_name = "DIR")]
    pub cases: PathBuf,
    /// Output folder (created).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Cases processed in parallel (each with its own ONNX Runtime session).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Run again the cases that failed in an earlier run.
    #[arg(long)]
    pub retry_failed: bool,
    /// No progress bar (for logs).
    #[arg(long)]
    pub quiet: bool,
    /// Also write `crown.png`, a render of each crown in its context (buccal view), and
    /// `section.png`, its mesio-distal cross-section over the die; the summary report names
    /// the first case's section as `section_png`.
    #[arg(long)]
    pub png: bool,
    /// Only this shard of the sorted case list: `INDEX/COUNT` (0 ≤ INDEX < COUNT) keeps the cases
    /// at positions INDEX, INDEX+COUNT, INDEX+2·COUNT, … (for splitting a batch over machines).
    #[arg(long, value_name = "INDEX/COUNT", value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// Time limit of one case, seconds: a case still running then stops at its next stage and
    /// is reported failed (deadline exceeded), the batch goes on.
    #[arg(long, value_name = "S", default_value_t = 600.0, value_parser = parse_timeout)]
    pub case_timeout_s: f64,
    #[command(flatten)]
    pub surface: SurfaceArgs,
    #[command(flatten)]
    pub finish: FinishArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

fn parse_timeout(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 86_400.0 => Ok(v),
        _ => Err(format!(
            "{s:?} is not a number of seconds in (0, 86400]; e.g. --case-timeout-s 600"
        )),
    }
}

/// One shard of a case list: positions `index, index + count, …` of the sorted list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based shard number, below `count`.
    pub index: usize,
    /// Number of shards (≥ 1).
    pub count: usize,
}

impl Shard {
    /// The cases of this shard, in the order given.
    pub fn select<T: Clone>(&self, all: &[T]) -> Vec<T> {
        all.iter()
            .skip(self.index)
            .step_by(self.count)
            .cloned()
            .collect()
    }
}

/// Parses `INDEX/COUNT` for `--shard`.
fn parse_shard(s: &str) -> Result<Shard, String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard wants INDEX/COUNT (e.g. 3/10), got {s:?}"))?;
    let index: usize = i
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s:?}: INDEX {i:?} is not a non-negative integer"))?;
    let count: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("--shard {s:?}: COUNT {n:?} is not a positive integer"))?;
    if count == 0 || index >= count {
        return Err(format!(
            "--shard {s:?}: needs 0 ≤ INDEX < COUNT (INDEX {index}, COUNT {count})"
        ));
    }
    Ok(Shard { index, count })
}

fn case_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "case".into())
}

fn is_failed(done: &Path) -> bool {
    std::fs::read_to_string(done.join("report.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| v["status"] != "ok")
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let mut dirs = case_dirs(&args.cases)?;
    if let Some(shard) = args.shard {
        let all = dirs.len();
        dirs = shard.select(&dirs);
        eprintln!(
            "shard {}/{}: {} of {all} cases",
            shard.index,
            shard.count,
            dirs.len()
        );
    }
    let cases_out = args.out.join("cases");
    std::fs::create_dir_all(&cases_out)
        .with_context(|| format!("creating {}", cases_out.display()))?;
    // Stale partial folders from a killed run.
    for e in std::fs::read_dir(&cases_out)?.filter_map(Result::ok) {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with('.') && n.ends_with(".partial") {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    let todo: Vec<&PathBuf> = dirs
        .iter()
        .filter(|d| {
            let done = cases_out.join(case_name(d));
            !done.is_dir() || (args.retry_failed && is_failed(&done))
        })
        .collect();
    eprintln!(
        "{} cases, {} already done, {} to run",
        dirs.len(),
        dirs.len() - todo.len(),
        todo.len()
    );
    if !todo.is_empty() {
        let jobs = args.jobs.max(1);
        let pipeline = args.model.pipeline(jobs)?;
        let model_id = ModelId::of(pipeline.model());
        let bar = if args.quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(todo.len() as u64)
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} cases, {elapsed} elapsed, eta {eta} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let failed = AtomicUsize::new(0);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build()?;
        pool.install(|| {
            todo.par_iter().try_for_each(|dir| -> anyhow::Result<()> {
                let name = case_name(dir);
                let partial = cases_out.join(format!(".{name}.partial"));
                let _ = std::fs::remove_dir_all(&partial);
                std::fs::create_dir_all(&partial)?;
                let result = load_case(dir, &ReadLimits::default()).and_then(|case| {
                    pipeline
                        .generate(
                            &case,
                            &Options {
                                dpsr_resolution: args.surface.res,
                                dpsr_sigma: args.surface.sigma,
                                mesh_step: args.surface.mesh_step,
                                finish: args.finish.options().0,
                                qa: args.finish.options().1,
                                adapt: args.finish.options().2,
                                deadline: Some(
                                    std::time::Instant::now()
                                        + std::time::Duration::from_secs_f64(args.case_timeout_s),
                                ),
                                ..Options::default()
                            },
                        )
                        .map(|crown| (case, crown))
                });
                let report = match result {
                    Ok((case, crown)) => {
                        write_mesh(&partial.join("crown.stl"), &crown.mesh)?;
                        if args.png {
                            super::render::render_png(
                                &partial.join("crown.png"),
                                &case,
                                &crown.mesh,
                                &crown.frame,
                            )?;
                            super::render::render_section_png(
                                &partial.join("section.png"),
                                &case,
                                &crown.mesh,
                                &crown.frame,
                            )?;
                        }
                        CaseReport {
                            case: name.clone(),
                            status: "ok".into(),
                            error: None,
                            model: model_id.clone(),
                            qa: crown.qa.clone(),
                            adaptation: crown.adaptation.clone(),
                            timings_ms: Some(timings_json(&crown)),
                            warnings: crown.warnings.clone(),
                            margin: Some(MarginReport::of(&crown.margin_source)),
                            crown: Some("crown.stl".into()),
                        }
                    }
                    Err(e) => {
                        failed.fetch_add(1, Ordering::Relaxed);
                        bar.println(format!("{name}: {e}"));
                        CaseReport {
                            case: name.clone(),
                            status: "failed".into(),
                            error: Some(e.to_string()),
                            model: model_id.clone(),
                            qa: None,
                            adaptation: None,
                            timings_ms: None,
                            warnings: Vec::new(),
                            margin: None,
                            crown: None,
                        }
                    }
                };
                write_json(&partial.join("report.json"), &report)?;
                let done = cases_out.join(&name);
                let _ = std::fs::remove_dir_all(&done);
                std::fs::rename(&partial, &done)
                    .with_context(|| format!("finishing {}", done.display()))?;
                bar.inc(1);
                Ok(())
            })
        })?;
        bar.finish_and_clear();
        let f = failed.load(Ordering::Relaxed);
        if f > 0 {
            eprintln!("{f} cases failed (see their report.json; rerun with --retry-failed)");
        }
    }
    summarise(&dirs, &cases_out, &args.out)
}

/// Writes `out/report.json` (every case's report) and `out/report.csv` (one row per case).
fn summarise(dirs: &[PathBuf], cases_out: &Path, out: &Path) -> anyhow::Result<()> {
    let mut reports = Vec::new();
    let mut csv = String::from(
        "case,status,margin_mean_mm,margin_max_mm,occlusal_min_sd_mm,occlusal_class,penetration,contact_share,watertight,volume_mm3,thickness_min_mm,intaglio_gap_median_mm,total_ms,error\n",
    );
    let num = |v: &serde_json::Value| v.as_f64().map_or(String::new(), |x| format!("{x:.4}"));
    for d in dirs {
        let name = case_name(d);
        let path = cases_out.join(&name).join("report.json");
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))?;
        let qa = &v["qa"];
        let err = v["error"].as_str().unwrap_or("").replace(['"', '\n'], " ");
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},\"{}\"\n",
            name,
            v["status"].as_str().unwrap_or(""),
            num(&qa["margin_fit"]["mean"]),
            num(&qa["margin_fit"]["max"]),
            num(&qa["occlusal"]["min_signed_distance_mm"]),
            qa["occlusal"]["class"].as_str().unwrap_or(""),
            qa["occlusal"]["penetration"]
                .as_bool()
                .map_or(String::new(), |b| b.to_string()),
            num(&qa["occlusal"]["contact_share"]),
            qa["mesh"]["watertight"]
                .as_bool()
                .map_or(String::new(), |b| b.to_string()),
            num(&qa["mesh"]["volume_mm3"]),
            num(&qa["thickness"]["min_mm"]),
            num(&qa["intaglio_gap"]["median"]),
            num(&v["timings_ms"]["total"]),
            err
        ));
        reports.push(v);
    }
    let ok = reports.iter().filter(|r| r["status"] == "ok").count();
    // One crown's cross-section over its die, for the report reader.
    let section_png = dirs
        .iter()
        .map(|d| cases_out.join(case_name(d)).join("section.png"))
        .find(|p| p.is_file())
        .and_then(|p| p.strip_prefix(out).ok().map(|r| r.display().to_string()));
    let failed = reports.len() - ok;
    let summary = serde_json::json!({ "cases": reports.len(), "ok": ok, "failed": failed, "section_png": section_png, "reports": reports });
    write_json(&out.join("report.json"), &summary)?;
    std::fs::write(out.join("report.csv"), csv)?;
    eprintln!(
        "{ok}/{} cases ok; {} and {}",
        dirs.len(),
        out.join("report.json").display(),
        out.join("report.csv").display()
    );
    if failed > 0 {
        anyhow::bail!(
            "{failed} of {} cases failed (see report.json; rerun with --retry-failed)",
            reports.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_list() {
        let all: Vec<usize> = (0..10).collect();
        let mut seen = Vec::new();
        for index in 0..3 {
            seen.extend(Shard { index, count: 3 }.select(&all));
        }
        seen.sort_unstable();
        assert_eq!(seen, all);
        assert_eq!(Shard { index: 1, count: 3 }.select(&all), vec![1, 4, 7]);
        assert!(Shard { index: 4, count: 5 }.select(&[0, 1]).is_empty());
    }

    #[test]
    fn shard_spec_is_checked() {
        assert_eq!(parse_shard("2/5"), Ok(Shard { index: 2, count: 5 }));
        for bad in ["5/5", "1/0", "x/2", "3", "-1/4"] {
            let e = parse_shard(bad).unwrap_err();
            assert!(e.contains("--shard"), "{bad}: {e}");
        }
    }
}
