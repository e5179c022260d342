//! `crownsmith health`: a gRPC health probe (`grpc.health.v1.Health/Check`) for container
//! HEALTHCHECKs, Kubernetes exec probes and scripts, so that no extra probe binary is needed.
//! Exit status 0 when the server answers SERVING; non-zero (with the reason on stderr) when it
//! answers anything else, is unreachable, or does not answer within `--timeout`.

use anyhow::{Context, bail};
use std::time::Duration;
use tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus};

/// Options of `crownsmith health`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  crownsmith health --addr 127.0.0.1:50051\n  \
     crownsmith health --addr http://crownsmith:50051 --timeout 2 --service crownsmith.v1.Crownsmith\n\
     Exit status: 0 SERVING; 1 NOT_SERVING, unknown service, unreachable or timed out."
)]
pub struct Args {
    /// Server address: `HOST:PORT` or an `http://HOST:PORT` URL.
    #[arg(long, default_value = "127.0.0.1:50051", value_name = "ADDR")]
    pub addr: String,
    /// Limit for connecting and the check together, seconds.
    #[arg(long, default_value_t = 3.0, value_name = "SECONDS")]
    pub timeout: f64,
    /// Service to check; empty (the default) = the server as a whole. crownsmith also reports
    /// `crownsmith.v1.Crownsmith`.
    #[arg(long, default_value = "", value_name = "NAME")]
    pub service: String,
}

/// The endpoint URL for `addr` (`HOST:PORT` gets `http://`).
fn endpoint_url(addr: &str) -> String {
    if addr.contains("://") {
        addr.to_string()
    } else {
        format!("http://{addr}")
    }
}

/// Run the probe: `Ok` only when the server reports SERVING for `--service`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        bail!(
            "--timeout must be a positive number of seconds, got {}",
            args.timeout
        );
    }
    let limit = Duration::from_secs_f64(args.timeout);
    let url = endpoint_url(&args.addr);
    let endpoint = tonic::transport::Endpoint::from_shared(url.clone())
        .with_context(|| format!("--addr {:?} is not a valid address (HOST:PORT)", args.addr))?
        .connect_timeout(limit)
        .timeout(limit);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let service = args.service.clone();
    let status = rt.block_on(async move {
        let check = async {
            let channel = endpoint
                .connect()
                .await
                .with_context(|| format!("cannot connect to {url}"))?;
            let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
            let resp = client
                .check(HealthCheckRequest {
                    service: service.clone(),
                })
                .await;
            match resp {
                Ok(r) => Ok(r.into_inner().status),
                Err(s) if s.code() == tonic::Code::NotFound => {
                    bail!(
                        "{url}: the server does not know the service {service:?} (SERVICE_UNKNOWN)"
                    )
                }
                Err(s) => bail!(
                    "{url}: health check failed: {:?}: {}",
                    s.code(),
                    s.message()
                ),
            }
        };
        match tokio::time::timeout(limit, check).await {
            Ok(r) => r,
            Err(_) => bail!("{url}: no health answer within {} s", args.timeout),
        }
    })?;
    let name = if args.service.is_empty() {
        "server".to_string()
    } else {
        format!("service {:?}", args.service)
    };
    match ServingStatus::try_from(status) {
        Ok(ServingStatus::Serving) => {
            println!("SERVING");
            Ok(())
        }
        Ok(s) => bail!("{}: {name} is {}", args.addr, s.as_str_name()),
        Err(_) => bail!("{}: {name} answered an unknown status {status}", args.addr),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_host_port_gets_http() {
        assert_eq!(endpoint_url("127.0.0.1:50051"), "http://127.0.0.1:50051");
        assert_eq!(endpoint_url("http://svc:1"), "http://svc:1");
    }

    #[test]
    fn a_non_positive_timeout_is_refused() {
        let args = Args {
            addr: "127.0.0.1:1".into(),
            timeout: 0.0,
            service: String::new(),
        };
        let e = run(&args).unwrap_err().to_string();
        assert!(e.contains("--timeout"), "{e}");
    }
}
