//! SIGTERM under load, end to end: the real `crownsmith serve` (fixture model, real ONNX Runtime)
//! on a free port of 127.0.0.1, GenerateCrown requests in flight over a real gRPC connection when
//! the process gets SIGTERM. Every in-flight request must still be answered OK, the process must
//! exit with status 0 within the drain timeout (after draining, not by the timeout), and the port
//! must refuse connections afterwards. With a drain timeout shorter than the work in flight, the
//! process must still exit soon after the timeout (the work is cancelled and abandoned), every
//! client must get an answer, and the port must close.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crownsmith_server::proto;

/// Drain timeout given to the server, seconds: long enough for the in-flight work at 256³.
const DRAIN_S: u64 = 60;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn encoded(path: &Path) -> proto::Mesh {
    proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: 0,
            content: std::fs::read(path).expect("read mesh"),
        })),
    }
}

/// The sample case at DPSR 256³: slow enough (seconds) that it is surely still running when the
/// signal arrives a moment after it was sent.
fn slow_request(id: &str) -> proto::GenerateCrownRequest {
    let dir = root().join("tests/data/sample_case");
    let margin =
        crownsmith_pipeline::case::read_margin(&dir.join("margin_line.xyz")).expect("margin");
    proto::GenerateCrownRequest {
        master_arch: Some(encoded(&dir.join("master_arch.ply"))),
        antagonist_arch: Some(encoded(&dir.join("antagonist_arch.ply"))),
        die: Some(encoded(&dir.join("die.ply"))),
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
            dpsr_resolution: 256,
            ..Default::default()
        }),
        request_id: id.into(),
    }
}

/// Starts `crownsmith serve` with the fixture model, 2 slots and a drain of `drain_s` seconds;
/// waits until it is SERVING. Returns the child, its address and the channel of its later stderr
/// lines.
fn start_server(drain_s: f64) -> (Child, String, mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_crownsmith"))
        .current_dir(root())
        .args([
            "--log",
            "info",
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "off",
            "--sessions",
            "2",
            "--max-concurrent",
            "2",
            "--drain-timeout-s",
            &drain_s.to_string(),
            "--model",
        ])
        .arg(root().join("crates/model/tests/data"))
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn serve");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let t0 = Instant::now();
    let mut addr = None;
    loop {
        let left = Duration::from_secs(120).saturating_sub(t0.elapsed());
        let line = rx
            .recv_timeout(left)
            .expect("server printed its address and SERVING within 120 s");
        if let Some(rest) = line.split("gRPC on ").nth(1) {
            addr = rest.split_whitespace().next().map(str::to_string);
        }
        if line.contains("crownsmith: SERVING") {
            break;
        }
    }
    (child, addr.expect("address line before SERVING"), rx)
}

#[test]
fn sigterm_drains_in_flight_requests_then_exits_zero_and_the_port_closes() {
    let (mut server, addr, log) = start_server(DRAIN_S as f64);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let url = format!("http://{addr}");

    // Two requests (one per slot) on one connection, then SIGTERM while they run.
    let client = rt
        .block_on(crownsmith_server::connect(url, 64 << 20))
        .expect("connect");
    let calls: Vec<_> = ["drain-a", "drain-b"]
        .into_iter()
        .map(|id| {
            let mut c = client.clone();
            rt.spawn(async move {
                let r = c.generate_crown(slow_request(id)).await;
                (r.map(|r| r.into_inner()), Instant::now())
            })
        })
        .collect();
    // Long enough for both requests (a few MB each) to reach the server even on a loaded
    // machine — a stream that has not arrived when the listener stops is reset, as it should
    // be — and well under the seconds each 256³ request then runs.
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        server.try_wait().expect("wait").is_none(),
        "server exited before SIGTERM"
    );
    let killed = Instant::now();
    let st = Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());

    for h in calls {
        let (r, answered) = rt.block_on(h).expect("join");
        let resp = match r {
            Ok(resp) => resp,
            Err(s) => panic!("in-flight request failed during the drain: {s:?}"),
        };
        assert!(
            answered > killed,
            "answered before SIGTERM was sent: the request was not in flight (make it slower)"
        );
        assert!(
            resp.crown.is_some(),
            "OK answer without a crown: {:?}",
            resp.warnings
        );
    }

    // The process exits 0 by draining, well before the drain timeout.
    let exit = loop {
        if let Some(s) = server.try_wait().expect("wait") {
            break s;
        }
        assert!(
            killed.elapsed() < Duration::from_secs(DRAIN_S),
            "still running {DRAIN_S} s after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let lines: Vec<String> = log.try_iter().collect();
    assert!(
        exit.success(),
        "exit after SIGTERM: {exit:?}\n{}",
        lines.join("\n")
    );
    assert!(
        lines.iter().any(|l| l.contains("drained, bye"))
            && !lines.iter().any(|l| l.contains("drain timeout")),
        "expected a clean drain, not the timeout:\n{}",
        lines.join("\n")
    );

    assert_port_closed(&addr);
}

fn assert_port_closed(addr: &str) {
    let err = std::net::TcpStream::connect_timeout(
        &addr.parse().expect("socket address"),
        Duration::from_secs(2),
    )
    .expect_err("the port still accepts connections after exit");
    assert_eq!(err.kind(), std::io::ErrorKind::ConnectionRefused, "{err}");
}

/// Drain timeout shorter than the work in flight: six 256³ requests on two slots (two running,
/// four queued), SIGTERM, a 0.5 s drain. The server must cancel what runs, answer every client
/// (OK for a request that happened to finish, an error otherwise — never a hang) and exit within
/// the drain timeout + the 2 s it gives cancelled work + a margin, and the port must close.
#[test]
fn sigterm_exits_after_the_drain_timeout_while_work_is_still_running() {
    const DRAIN: f64 = 0.5;
    let (mut server, addr, log) = start_server(DRAIN);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let client = rt
        .block_on(crownsmith_server::connect(
            format!("http://{addr}"),
            64 << 20,
        ))
        .expect("connect");
    let calls: Vec<_> = (0..6)
        .map(|i| {
            let mut c = client.clone();
            rt.spawn(async move {
                c.generate_crown(slow_request(&format!("timeout-{i}")))
                    .await
                    .map(|_| ())
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        server.try_wait().expect("wait").is_none(),
        "server exited before SIGTERM"
    );
    let killed = Instant::now();
    let st = Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());

    let bound = Duration::from_secs_f64(DRAIN + 2.0 + 5.0);
    let exit = loop {
        if let Some(s) = server.try_wait().expect("wait") {
            break s;
        }
        if killed.elapsed() > bound {
            let _ = server.kill();
            panic!("still running {bound:?} after SIGTERM with a {DRAIN} s drain");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let exited_after = killed.elapsed();
    let lines: Vec<String> = log.try_iter().collect();
    assert!(
        lines.iter().any(|l| l.contains("drain timeout")),
        "expected the drain timeout (the work in flight outlasts {DRAIN} s), exit {exit:?} after {exited_after:?}:\n{}",
        lines.join("\n")
    );
    // Every client has its answer (the connection closed with the process at worst).
    let answered = rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(10), async {
            let mut n = 0;
            for h in calls {
                // OK (finished in time) or an error status: either is an answer.
                let _answer = h.await.expect("join");
                n += 1;
            }
            n
        })
        .await
    });
    assert_eq!(
        answered.ok(),
        Some(6),
        "a client was left waiting after the exit"
    );
    assert_port_closed(&addr);
}
