//! `crownsmith`: the command line of crownsmith (one module per subcommand under `cmd/`).

mod cmd;

use clap::{Parser, Subcommand};

/// Dental crown generation: reconstruct surfaces, generate crowns, run batches, serve gRPC.
#[derive(Debug, Parser)]
#[command(name = "crownsmith", version, about, long_about = None)]
struct Cli {
    /// Log filter (e.g. `info`, `crownsmith=debug`); the `RUST_LOG` variable overrides it.
    #[arg(long, global = true, default_value = "warn")]
    log: String,
    /// Log as JSON lines instead of text.
    #[arg(long, global = true)]
    log_json: bool,
    /// Also log when each stage span closes, with its busy and idle time (profiling a case:
    /// `--log crownsmith_pipeline=debug --log-spans`).
    #[arg(long, global = true)]
    log_spans: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Oriented points (PLY with normals) → watertight mesh via DPSR and marching cubes.
    Reconstruct(cmd::reconstruct::Args),
    /// One case → crown mesh (mm, case frame) + JSON QA report.
    Generate(cmd::generate::Args),
    /// Run the gRPC server (health, reflection, Prometheus metrics; drains on SIGTERM).
    Serve(cmd::serve::Args),
    /// A folder of cases → crowns + report.json/report.csv; parallel and resumable.
    Batch(cmd::batch::Args),
    /// Generate cases that have crown_gt and compare (Chamfer, F-score, margin fit).
    Eval(cmd::eval::Args),
    /// Detect the margin line on a die mesh → .xyz (with its confidence; optional PNG).
    Margin(cmd::margin::Args),
    /// Model commands (`model info`).
    Model(cmd::model::Args),
    /// Check the runtime library, the model, the config and a sample crown; say what to fix.
    Doctor(cmd::doctor::Args),
    /// gRPC health probe of a running server: exit 0 when SERVING (container/Kubernetes probes).
    Health(cmd::health::Args),
}

fn init_logging(filter: &str, json: bool, spans: bool) {
    let env = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(filter));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(env)
        .with_writer(std::io::stderr)
        .with_span_events(if spans {
            tracing_subscriber::fmt::format::FmtSpan::CLOSE
        } else {
            tracing_subscriber::fmt::format::FmtSpan::NONE
        });
    if json {
        builder.json().init();
    } else {
        builder.init();
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_logging(&cli.log, cli.log_json, cli.log_spans);
    let result = match cli.command {
        Command::Reconstruct(args) => cmd::reconstruct::run(&args),
        Command::Generate(args) => cmd::generate::run(&args),
        Command::Serve(args) => cmd::serve::run(&args),
        Command::Batch(args) => cmd::batch::run(&args),
        Command::Eval(args) => cmd::eval::run(&args),
        Command::Margin(args) => cmd::margin::run(&args),
        Command::Model(args) => cmd::model::run(&args),
        Command::Doctor(args) => cmd::doctor::run(&args),
        Command::Health(args) => cmd::health::run(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_valid() {
        Cli::command().debug_assert();
    }

    #[test]
    fn reconstruct_flags_parse() {
        let cli = Cli::try_parse_from([
            "crownsmith",
            "reconstruct",
            "--points",
            "a.ply",
            "--res",
            "64",
            "--sigma",
            "0",
            "-o",
            "b.stl",
        ])
        .unwrap();
        let Command::Reconstruct(a) = cli.command else {
            panic!("expected reconstruct");
        };
        assert_eq!(a.res, 64);
        assert_eq!(a.sigma, 0.0);
        assert!(
            Cli::try_parse_from(["crownsmith", "reconstruct", "--points", "a.ply"]).is_err(),
            "-o is required"
        );
    }

    #[test]
    fn margin_flags_parse() {
        let cli = Cli::try_parse_from([
            "crownsmith",
            "margin",
            "--die",
            "d.ply",
            "--tooth",
            "36",
            "--master",
            "m.ply",
            "-o",
            "m.xyz",
            "--png",
            "m.png",
        ])
        .unwrap();
        let Command::Margin(a) = cli.command else {
            panic!("expected margin");
        };
        assert_eq!(a.tooth, Some(36));
        assert_eq!(a.output, std::path::PathBuf::from("m.xyz"));
        assert!(a.png.is_some() && a.master.is_some());
        assert!(
            Cli::try_parse_from(["crownsmith", "margin", "--die", "d.ply"]).is_err(),
            "-o is required"
        );
        assert!(
            Cli::try_parse_from([
                "crownsmith",
                "margin",
                "--die",
                "d",
                "-o",
                "m",
                "--tooth",
                "9"
            ])
            .is_err(),
            "--tooth is an FDI number"
        );
    }
}
