//! GenerateCrown through the gRPC server over 127.0.0.1 (real sockets, real ONNX Runtime):
//! p50/p99 latency for one client with the mean per-stage times reported by the server and the
//! process CPU time per request, then a load generator: for each level of N concurrent clients
//! (each on its own connection, requests sequential per client, a bounded number in all) the
//! requests, OK answers, RESOURCE_EXHAUSTED refusals (the queue bound), other errors by gRPC
//! code, p50/p90/p99 latency of the OK answers, throughput, CPU used and resident memory (VmRSS
//! of this process, server and clients together) at the start, highest and at the end of the
//! level — one markdown table row per level — and RSS over time: sampled every 250 ms during each
//! level and during an idle pause after the last, printed as one line of (seconds, MiB) per level.
//!
//! Run: `cargo bench -p crownsmith-server --bench grpc_latency` (env: `CROWNSMITH_BENCH_MODEL`
//! = model dir, default `models/default`; `CROWNSMITH_BENCH_N` = single-client requests, default
//! 40; `CROWNSMITH_BENCH_RES` = DPSR resolution, default 128; `CROWNSMITH_BENCH_CLIENTS` = the
//! client counts of the load levels, default `1,4,8,16`; `CROWNSMITH_BENCH_REQUESTS` = requests
//! per level, default 32; `CROWNSMITH_BENCH_MAX_QUEUE` = the server's `max_queue`, default 64;
//! `CROWNSMITH_BENCH_IDLE_S` = the idle pause after the levels, default 5;
//! `CROWNSMITH_BENCH_STRICT=1` = exit with status 1 when any level had an error other than
//! RESOURCE_EXHAUSTED, as the short run of `scripts/test.sh` does).
//! "Capacity" = cores / (CPU seconds per request in the single-client phase): the request rate
//! the machine's cores allow; each level's throughput is reported against it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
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

/// A memory figure of this process from /proc/self/status (`VmRSS:`, `VmHWM:`), MiB.
fn status_mib(key: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with(key)).and_then(|l| {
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

/// A comma-separated list of counts (`1,4,8,16`), or `default` when unset or unreadable.
fn env_list(k: &str, default: &[usize]) -> Vec<usize> {
    std::env::var(k)
        .ok()
        .map(|v| {
            v.split(',')
                .filter_map(|x| x.trim().parse().ok())
                .filter(|&x: &usize| x > 0)
                .collect::<Vec<_>>()
        })
        .filter(|v| !v.is_empty())
        .unwrap_or_else(|| default.to_vec())
}

/// One load level: its figures, printed as one markdown table row.
struct Level {
    clients: usize,
    requests: usize,
    /// Latencies of the requests answered OK, ms, sorted.
    ok: Vec<f64>,
    /// Refusals by the queue bound (expected once the queue is full).
    exhausted: usize,
    /// The other failures, by gRPC code.
    other: BTreeMap<String, usize>,
    wall_s: f64,
    capacity: f64,
    cores_used: f64,
    cores: usize,
    runnable: f64,
    /// VmRSS samples during the level: (seconds since its start, MiB).
    rss: Vec<(f64, f64)>,
}

impl Level {
    fn markdown(&self) -> String {
        let other = if self.other.is_empty() {
            "0".to_string()
        } else {
            self.other
                .iter()
                .map(|(c, n)| format!("{c}: {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let throughput = self.ok.len() as f64 / self.wall_s.max(1e-9);
        let first = self.rss.first().map_or(f64::NAN, |r| r.1);
        let last = self.rss.last().map_or(f64::NAN, |r| r.1);
        let high = self.rss.iter().map(|r| r.1).fold(f64::NAN, f64::max);
        format!(
            "| {} | {} | {} | {} | {other} | {:.0} | {:.0} | {:.0} | {throughput:.2} | {:.0}% | {:.2} of {} | {:.2} | {first:.0} / {high:.0} / {last:.0} |",
            self.clients,
            self.requests,
            self.ok.len(),
            self.exhausted,
            pct(&self.ok, 50.0),
            pct(&self.ok, 90.0),
            pct(&self.ok, 99.0),
            100.0 * throughput / self.capacity,
            self.cores_used,
            self.cores,
            self.runnable,
        )
    }
}

/// Runs `f` while a thread samples the runnable threads every 10 ms and VmRSS every 250 ms;
/// returns `f`'s value, the mean runnable count and the RSS series (seconds, MiB).
async fn sampled<T>(f: impl std::future::Future<Output = T>) -> (T, f64, Vec<(f64, f64)>) {
    let on = Arc::new(AtomicBool::new(true));
    let sampler = {
        let on = Arc::clone(&on);
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let (mut sum, mut k) = (0usize, 0usize);
            let mut rss = vec![(0.0, status_mib("VmRSS:"))];
            while on.load(Ordering::Relaxed) {
                sum += runnable_threads().saturating_sub(1); // minus the sampler itself
                k += 1;
                std::thread::sleep(Duration::from_millis(10));
                let t = t0.elapsed().as_secs_f64();
                if t - rss.last().map_or(0.0, |r: &(f64, f64)| r.0) >= 0.25 {
                    rss.push((t, status_mib("VmRSS:")));
                }
            }
            rss.push((t0.elapsed().as_secs_f64(), status_mib("VmRSS:")));
            (sum as f64 / k.max(1) as f64, rss)
        })
    };
    let out = f.await;
    on.store(false, Ordering::Relaxed);
    let (runnable, rss) = sampler.join().unwrap_or((0.0, Vec::new()));
    (out, runnable, rss)
}

/// At most `n` points of `series`, evenly spaced (first and last kept), as `t s: MiB` pairs.
fn series_line(series: &[(f64, f64)], n: usize) -> String {
    if series.is_empty() {
        return String::new();
    }
    let step = (series.len() as f64 / n.max(2) as f64).max(1.0);
    let mut idx: Vec<usize> = (0..n)
        .map(|i| ((i as f64 * step) as usize).min(series.len() - 1))
        .collect();
    idx.push(series.len() - 1);
    idx.dedup();
    idx.iter()
        .map(|&i| format!("{:.1} s: {:.0}", series[i].0, series[i].1))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `clients` concurrent clients, each on its own connection, sending `requests` GenerateCrown
/// calls in all (split as evenly as possible), each client sequentially.
async fn level(
    url: &str,
    req: &proto::GenerateCrownRequest,
    clients: usize,
    requests: usize,
    capacity: f64,
    cores: usize,
) -> Level {
    let cpu0 = cpu_seconds();
    let mut conns = Vec::with_capacity(clients);
    for _ in 0..clients {
        conns.push(
            crownsmith_server::connect(url.to_string(), 64 << 20)
                .await
                .expect("client"),
        );
    }
    let t0 = Instant::now();
    let ((ok, exhausted, other), runnable, rss) = sampled(run_clients(conns, req, requests)).await;
    let wall_s = t0.elapsed().as_secs_f64();
    let cores_used = (cpu_seconds() - cpu0) / wall_s.max(1e-9);
    Level {
        clients,
        requests,
        ok,
        exhausted,
        other,
        wall_s,
        capacity,
        cores_used,
        cores,
        runnable,
        rss,
    }
}

/// Every connection sends its share of `requests`, sequentially; the OK latencies (ms, sorted),
/// the RESOURCE_EXHAUSTED count and the other errors by code.
async fn run_clients(
    conns: Vec<CrownsmithClient<Channel>>,
    req: &proto::GenerateCrownRequest,
    requests: usize,
) -> (Vec<f64>, usize, BTreeMap<String, usize>) {
    let clients = conns.len();
    let mut handles = Vec::new();
    for (i, mut c) in conns.into_iter().enumerate() {
        let mine = requests / clients + usize::from(i < requests % clients);
        let r = req.clone();
        handles.push(tokio::spawn(async move {
            let mut out = Vec::with_capacity(mine);
            for _ in 0..mine {
                out.push(call(&mut c, r.clone()).await.map(|(ms, _)| ms));
            }
            out
        }));
    }
    let mut ok = Vec::new();
    let mut exhausted = 0;
    let mut other = BTreeMap::new();
    for h in handles {
        for r in h.await.expect("join") {
            match r {
                Ok(ms) => ok.push(ms),
                Err(s) if s.code() == tonic::Code::ResourceExhausted => exhausted += 1,
                Err(s) => *other.entry(format!("{:?}", s.code())).or_insert(0) += 1,
            }
        }
    }
    ok.sort_by(f64::total_cmp);
    (ok, exhausted, other)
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
    let max_queue = env_usize("CROWNSMITH_BENCH_MAX_QUEUE", 64);
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let cfg = ServerConfig {
        listen: "127.0.0.1:0".parse().expect("addr"),
        metrics_listen: None,
        model: model.clone(),
        sessions: 2,
        intra_threads: 1,
        max_concurrent: 2,
        max_queue,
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

    // The load levels: N concurrent clients, each on its own connection.
    let levels = env_list("CROWNSMITH_BENCH_CLIENTS", &[1, 4, 8, 16]);
    let per_level = env_usize("CROWNSMITH_BENCH_REQUESTS", 32);
    let mut rows = Vec::with_capacity(levels.len());
    for &clients in &levels {
        rows.push(level(&url, &req, clients, per_level, capacity, cores).await);
    }
    // Idle after the load: does the memory come back down?
    let idle_s = env_usize("CROWNSMITH_BENCH_IDLE_S", 5) as u64;
    let ((), _, idle_rss) = sampled(tokio::time::sleep(Duration::from_secs(idle_s))).await;

    println!(
        "# GenerateCrown over gRPC (127.0.0.1), model {}, DPSR {res}³, {cores} cores",
        model.strip_prefix(root()).unwrap_or(&model).display()
    );
    println!();
    println!(
        "Server: 2 sessions × 1 intra-op thread, max_concurrent 2, max_queue {max_queue}. \
         Machine load average at the end: {}.",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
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
    println!();
    println!(
        "| clients | requests | ok | RESOURCE_EXHAUSTED | other errors | p50 ms | p90 ms | p99 ms | \
         throughput req/s | % of capacity | CPU cores used | runnable threads | RSS MiB start / high / end |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!("{}", r.markdown());
    }
    println!();
    println!(
        "RSS over time (VmRSS of the bench process, server and clients together; seconds since the level's start: MiB; peak VmHWM {:.0} MiB):",
        status_mib("VmHWM:")
    );
    println!();
    for r in &rows {
        println!("- {} clients: {}", r.clients, series_line(&r.rss, 12));
    }
    println!("- idle {idle_s} s after: {}", series_line(&idle_rss, 6));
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
    let failed: usize = rows.iter().map(|r| r.other.values().sum::<usize>()).sum();
    if failed > 0 && std::env::var("CROWNSMITH_BENCH_STRICT").is_ok_and(|v| v == "1") {
        eprintln!("{failed} requests failed with an error other than RESOURCE_EXHAUSTED");
        std::process::exit(1);
    }
}
