//! `crownsmith health` against the real `crownsmith serve` over 127.0.0.1: exit 0 once the
//! server is SERVING (whole server and the crownsmith service), non-zero naming the reason for an
//! unknown service, a server that is gone, and a peer that never answers within `--timeout`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_crownsmith"));
    c.current_dir(root());
    c
}

fn health(addr: &str, extra: &[&str]) -> Output {
    bin()
        .args(["health", "--addr", addr, "--timeout", "2"])
        .args(extra)
        .output()
        .expect("run crownsmith health")
}

/// Starts `crownsmith serve` on a free port with the fixture model; returns it and its address.
fn start_server() -> (Child, String) {
    let model = root().join("crates/model/tests/data");
    let mut child = bin()
        .args([
            "--log",
            "info",
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "off",
            "--sessions",
            "1",
            "--model",
        ])
        .arg(&model)
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn serve");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.split("gRPC on ").nth(1) {
                let addr = rest.split_whitespace().next().unwrap_or("").to_string();
                let _ = tx.send(addr);
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("server printed its address");
    (child, addr)
}

#[test]
fn health_follows_the_server_state() {
    let (mut server, addr) = start_server();
    let t0 = Instant::now();
    let serving = loop {
        let out = health(&addr, &[]);
        if out.status.success() {
            break out;
        }
        assert!(
            server.try_wait().expect("wait").is_none(),
            "server exited before SERVING"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "not SERVING after 60 s: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(String::from_utf8_lossy(&serving.stdout).trim(), "SERVING");

    let svc = health(&addr, &["--service", "crownsmith.v1.Crownsmith"]);
    assert!(
        svc.status.success(),
        "{}",
        String::from_utf8_lossy(&svc.stderr)
    );

    let unknown = health(&addr, &["--service", "no.such.Service"]);
    assert!(!unknown.status.success());
    let err = String::from_utf8_lossy(&unknown.stderr);
    assert!(
        err.contains("SERVICE_UNKNOWN") && err.contains("no.such.Service"),
        "{err}"
    );

    // SIGTERM: the server drains and exits 0; afterwards the probe fails naming the address.
    let st = Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
    let code = server.wait().expect("wait");
    assert!(code.success(), "server exit after SIGTERM: {code:?}");
    let gone = health(&addr, &[]);
    assert!(!gone.status.success());
    let err = String::from_utf8_lossy(&gone.stderr);
    assert!(
        err.contains("cannot connect") && err.contains(&addr),
        "{err}"
    );
}

#[test]
fn a_peer_that_never_answers_fails_within_the_timeout() {
    // A TCP listener that accepts connections (backlog) but never speaks HTTP/2.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    let t0 = Instant::now();
    let out = bin()
        .args(["health", "--addr", &addr, "--timeout", "1"])
        .output()
        .expect("run");
    let took = t0.elapsed();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&addr), "{err}");
    assert!(
        took < Duration::from_secs(10),
        "probe took {took:?} with --timeout 1"
    );
    drop(listener);
}

#[test]
fn a_bad_address_is_refused_with_the_flag_named() {
    let out = health("not an address", &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--addr"), "{err}");
}
