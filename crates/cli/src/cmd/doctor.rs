//! `crownsmith doctor`: checks the runtime library, the model, the config and a sample crown,
//! and says what to fix.

use std::path::PathBuf;

use crownsmith_mesh::ReadLimits;
use crownsmith_model::locate_library;
use crownsmith_pipeline::{Options, Pipeline, load_case};

use super::common::ModelArgs;

/// Options of `crownsmith doctor`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  crownsmith doctor --config deploy/crownsmith.toml")]
pub struct Args {
    /// A server config file (TOML) to check.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// A case to generate as the end-to-end check.
    #[arg(long, value_name = "DIR", default_value = "tests/data/sample_case")]
    pub case: PathBuf,
    #[command(flatten)]
    pub model: ModelArgs,
}

fn report(ok: bool, what: &str, detail: &str) -> bool {
    println!("[{}] {what}: {detail}", if ok { " ok " } else { "FAIL" });
    ok
}

/// Run the command; fails when any check fails.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let mut all = true;
    match locate_library(args.model.ort_lib.as_deref()) {
        Ok(loc) => {
            all &= report(
                true,
                "ONNX Runtime library",
                &format!("{} (from {:?})", loc.path.display(), loc.source),
            );
        }
        Err(e) => {
            all &= report(false, "ONNX Runtime library", &format!("{e}"));
        }
    }
    let model = match args.model.load(1) {
        Ok(m) => {
            report(
                true,
                "model",
                &format!(
                    "{} {} at {} (sha256 {} verified, I/O signature matches the manifest, warm-up ran)",
                    m.manifest().name,
                    m.manifest().version,
                    args.model.model.display(),
                    &m.sha256()[..12]
                ),
            );
            Some(m)
        }
        Err(e) => {
            all &= report(
                false,
                "model",
                &format!(
                    "{e:#}; fix: run scripts/setup-ort.sh, or pass --model DIR with manifest.json + model.onnx"
                ),
            );
            None
        }
    };
    if let Some(c) = &args.config {
        match crownsmith_server::ServerConfig::from_file(c) {
            Ok(cfg) => {
                report(
                    true,
                    "config",
                    &format!(
                        "{} (listen {}, model {})",
                        c.display(),
                        cfg.listen,
                        cfg.model.display()
                    ),
                );
            }
            Err(e) => all &= report(false, "config", &e.to_string()),
        }
    }
    if let Some(m) = model {
        if args.case.join("case.json").is_file() {
            let p = Pipeline::new(m);
            let r = load_case(&args.case, &ReadLimits::default()).and_then(|c| {
                p.generate(
                    &c,
                    &Options {
                        dpsr_resolution: Some(64),
                        ..Options::default()
                    },
                )
            });
            match r {
                Ok(crown) => {
                    let tight = crown.qa.as_ref().is_some_and(|q| q.mesh.watertight);
                    all &= report(
                        tight,
                        "sample crown",
                        &format!(
                            "{} → {} triangles, watertight {tight}, {:.0} ms at 64³",
                            args.case.display(),
                            crown.mesh.faces.len(),
                            crown.timings.total().as_secs_f64() * 1e3
                        ),
                    );
                }
                Err(e) => all &= report(false, "sample crown", &format!("{e}")),
            }
        } else {
            report(
                true,
                "sample crown",
                &format!("skipped ({} has no case.json)", args.case.display()),
            );
        }
    }
    if !all {
        anyhow::bail!("some checks failed; see the FAIL lines above for what to fix");
    }
    println!("all checks passed");
    Ok(())
}
