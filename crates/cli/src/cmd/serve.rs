//! `crownsmith serve`: the gRPC server (see crates/server).

use anyhow::Context;
use crownsmith_server::ServeArgs;

/// Options of `crownsmith serve` (flags > environment > `--config` file > defaults).
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  crownsmith --log info serve --listen 0.0.0.0:50051 --metrics-listen 0.0.0.0:9090 --model models/default"
)]
pub struct Args {
    #[command(flatten)]
    pub serve: ServeArgs,
}

/// Run the command: serve until SIGTERM/SIGINT, then drain.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let config = args.serve.resolve()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let mut server =
            crownsmith_server::start(config, crownsmith_server::shutdown_signal()).await?;
        eprintln!(
            "crownsmith: gRPC on {} (metrics: {}); loading the model…",
            server.grpc_addr,
            server
                .metrics_addr
                .map_or("off".to_string(), |a| format!("http://{a}/metrics"))
        );
        if let Err(e) = server.ready().await {
            let _ = server.shutdown().await;
            anyhow::bail!("the model could not be loaded: {e}");
        }
        eprintln!("crownsmith: SERVING");
        server.wait().await?;
        eprintln!("crownsmith: drained, bye");
        Ok(())
    })
}
