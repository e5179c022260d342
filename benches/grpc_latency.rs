//! GenerateCrown through the gRPC server over 127.0.0.1 (real sockets, real ONNX Runtime):
//! p50/p99 latency for one client, then throughput with 8 concurrent clients, with the mean
//! per-stage times reported by the server, the process CPU time per request, and peak RSS.
//!
//! Run: `cargo bench -p crownsmith-server --bench grpc_latency` (env: `CROWNSMITH_BENCH_MODEL`
//! = model dir, default `models/default`; `CROWNSMITH_BENCH_N` = single-client requests, default
//! 40; `CROWNSMITH_BENCH_RES` = DPSR resolution, default 128; `CROWNSMITH_BENCH_CLIENTS`
//! default 8). "Capacity" = cores / (CPU seconds per request in the single-client phase): the
//! request rate the machine's cores allow; the 8-client throughput is reported against it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crownsmith_server::proto::{self, crownsmith_client::CrownsmithClient};
use crownsmith_server::{ServerConfig, start};
use tonic::transport::Channel;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn env_usize(k: &str, d: usize) -> usize {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

/// utime + stime of this process, seconds (from /proc/self/stat, clock ticks of 100 Hz).
fn cpu_seconds() -> f64 {
    let Ok(s) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let after = s.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// Threads of this process in state R (running or runnable) right now.
fn runnable_threads() -> usize {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    dir.filter_map(Result::ok)
        .filter(|t| {
            std::fs::read_to_string(t.path().join("stat"))
                .ok()
                .and_then(|s| {
                    s.rsplit(')')
                        .next()
                        .map(|r| r.trim_start().starts_with('R'))
                })
                .unwrap_or(false)
        })
        .count()
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

fn request(res: u32) -> proto::GenerateCrownRequest {
    let dir = root().join("tests/data/sample_case");
    let enc = |f: &str| proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: 0,
            content: std::fs::read(dir.join(f)).expect("sample case file"),
        })),
    };
    let margin =
        crownsmith_pipeline::case::read_margin(&dir.join("margin_line.xyz")).expect("margin");
    proto::GenerateCrownRequest {
        master_arch: Some(enc("master_arch.ply")),
        antagonist_arch: Some(enc("antagonist_arch.ply")),
        die: Some(enc("die.ply")),
        margin_line: margin
            .iter()
            .map(|p| proto::Point3 {
                x: p[0] as f32,
                y: p[1] as f32,
                z: p[2] as f32,
            })
            .collect(),
        tooth_fdi: 36,
        options: Some(proto::GenerateOptions {
            dpsr_resolution: res,
            ..Default::default()
        }),
        request_id: String::new(),
    }
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

async fn call(
    c: &mut CrownsmithClient<Channel>,
    r: proto::GenerateCrownRequest,
) -> Result<(f64, proto::StageTimings), tonic::Status> {
    let t = Instant::now();
    let resp = c.generate_crown(r).await?.into_inner();
    Ok((
        t.elapsed().as_secs_f64() * 1e3,
        resp.timings.unwrap_or_default(),
    ))
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(bench());
}

async fn bench() {
    let model = std::env::var("CROWNSMITH_BENCH_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root().join("models/default"));
    let n = env_usize("CROWNSMITH_BENCH_N", 40);
    let res = env_usize("CROWNSMITH_BENCH_RES", 128) as u32;
    let clients = env_usize("CROWNSMITH_BENCH_CLIENTS", 8);
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let cfg = ServerConfig {
        listen: "127.0.0.1:0".parse().expect("addr"),
        metrics_listen: None,
        model: model.clone(),
        sessions: 2,
        intra_threads: 1,
        max_concurrent: 2,
        max_queue: 64,
        ..ServerConfig::default()
    };
    let (_tx, rx) = tokio::sync::oneshot::channel::<()>();
    let mut server = start(cfg, async move {
        let _ = rx.await;
    })
    .await
    .expect("server start");
    server.ready().await.expect("model ready");
    let url = format!("http://{}", server.grpc_addr);
    let mut c = crownsmith_server::connect(url.clone(), 64 << 20)
        .await
        .expect("client");
    let req = request(res);
    for _ in 0..3 {
        call(&mut c, req.clone()).await.expect("warm-up request");
    }

    // One client, sequential.
    let cpu0 = cpu_seconds();
    let mut lat = Vec::with_capacity(n);
    let mut stages = [0.0f64; 9];
    for _ in 0..n {
        let (ms, t) = call(&mut c, req.clone()).await.expect("request");
        lat.push(ms);
        for (acc, v) in stages.iter_mut().zip([
            t.validate_ms,
            t.context_ms,
            t.queue_ms,
            t.infer_ms,
            t.dpsr_ms,
            t.mesh_ms,
            t.finish_ms,
            t.adapt_ms,
            t.qa_ms,
        ]) {
            *acc += v / n as f64;
        }
    }
    let cpu_per_req = (cpu_seconds() - cpu0) / n as f64;
    lat.sort_by(f64::total_cmp);
    let (p50, p99) = (pct(&lat, 50.0), pct(&lat, 99.0));
    let capacity = cores as f64 / cpu_per_req.max(1e-9);

    // Eight clients, concurrent.
    let per_client = (n / 2).max(4);
    let cpu1 = cpu_seconds();
    let sampling = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let sampler = {
        let on = std::sync::Arc::clone(&sampling);
        std::thread::spawn(move || {
            let (mut sum, mut k) = (0usize, 0usize);
            while on.load(std::sync::atomic::Ordering::Relaxed) {
                sum += runnable_threads().saturating_sub(1); // minus the sampler itself
                k += 1;
                std::thread::sleep(Duration::from_millis(10));
            }
            sum as f64 / k.max(1) as f64
        })
    };
    let t0 = Instant::now();
    let mut handles = Vec::new();
    for _ in 0..clients {
        let mut c = crownsmith_server::connect(url.clone(), 64 << 20)
            .await
            .expect("client");
        let r = req.clone();
        handles.push(tokio::spawn(async move {
            let mut v = Vec::new();
            let mut errors = 0usize;
            for _ in 0..per_client {
                match call(&mut c, r.clone()).await {
                    Ok((ms, _)) => v.push(ms),
                    Err(_) => errors += 1,
                }
            }
            (v, errors)
        }));
    }
    let mut all = Vec::new();
    let mut errors = 0;
    for h in handles {
        let (v, e) = h.await.expect("join");
        all.extend(v);
        errors += e;
    }
    let wall = t0.elapsed().as_secs_f64();
    let cores_used = (cpu_seconds() - cpu1) / wall;
    sampling.store(false, std::sync::atomic::Ordering::Relaxed);
    let runnable = sampler.join().unwrap_or(0.0);
    let throughput = all.len() as f64 / wall;
    all.sort_by(f64::total_cmp);

    println!(
        "# GenerateCrown over gRPC (127.0.0.1), model {}, DPSR {res}³, {cores} cores",
        model.display()
    );
    println!();
    println!("| measure | value |");
    println!("|---|---|");
    println!("| 1 client: requests | {n} |");
    println!(
        "| 1 client: p50 latency | {p50:.0} ms ({:.2}× the 250 ms target of finish + adapt end to end) |",
        p50 / 250.0
    );
    println!("| 1 client: p99 latency | {p99:.0} ms |");
    println!(
        "| 1 client: mean | {:.0} ms |",
        lat.iter().sum::<f64>() / lat.len() as f64
    );
    println!("| CPU time per request | {:.0} ms |", cpu_per_req * 1e3);
    println!("| capacity = cores / CPU per request | {capacity:.2} req/s |");
    println!(
        "| {clients} clients: requests | {} ({errors} errors) |",
        all.len()
    );
    println!(
        "| {clients} clients: throughput | {throughput:.2} req/s ({:.0}% of capacity) |",
        100.0 * throughput / capacity
    );
    println!("| {clients} clients: CPU used by the process | {cores_used:.2} of {cores} cores |");
    println!("| {clients} clients: mean runnable threads of the process | {runnable:.2} |");
    println!(
        "| machine load average at the end | {} |",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    println!(
        "| {clients} clients: p50 / p99 latency | {:.0} / {:.0} ms |",
        pct(&all, 50.0),
        pct(&all, 99.0)
    );
    println!(
        "| peak RSS (server + clients) | {:.0} MiB |",
        peak_rss_mib()
    );
    println!();
    println!("| stage (1 client, server-side mean) | ms |");
    println!("|---|---|");
    for (name, v) in [
        "validate+decode",
        "context",
        "queue",
        "infer",
        "dpsr",
        "mesh",
        "finish",
        "adapt",
        "qa",
    ]
    .iter()
    .zip(stages)
    {
        // Targets: finish + QA ≤ 60 ms, adaptation ≤ 50 ms (median; here the mean).
        let target = match *name {
            "adapt" => format!(" ({:.2}× the 50 ms target)", v / 50.0),
            _ => String::new(),
        };
        println!("| {name} | {v:.1}{target} |");
    }
    let _ = server.shutdown().await;
}
