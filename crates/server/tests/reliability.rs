//! Reliability and security over a real socket on 127.0.0.1 with the real ONNX Runtime (fixture
//! model) and the sample case: hostile meshes cannot wedge the slots, cancelled queue waiters give
//! their places back, a declared format is honoured, bearer tokens, TLS with a self-signed
//! certificate, reflection off by default, idle connections closed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crownsmith_server::proto::{self, crownsmith_client::CrownsmithClient};
use crownsmith_server::{ServerConfig, start};
use tonic::transport::Channel;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn config() -> ServerConfig {
    ServerConfig {
        listen: "127.0.0.1:0".parse().expect("addr"),
        metrics_listen: None,
        model: root().join("crates/model/tests/data"),
        sessions: 1,
        ..ServerConfig::default()
    }
}

fn encoded(content: Vec<u8>, format: proto::MeshFormat) -> proto::Mesh {
    proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: format as i32,
            content,
        })),
    }
}

fn sample_request() -> proto::GenerateCrownRequest {
    let dir = root().join("tests/data/sample_case");
    let margin =
        crownsmith_pipeline::case::read_margin(&dir.join("margin_line.xyz")).expect("margin");
    let file = |n: &str| {
        encoded(
            std::fs::read(dir.join(n)).expect("read"),
            proto::MeshFormat::Unspecified,
        )
    };
    proto::GenerateCrownRequest {
        master_arch: Some(file("master_arch.ply")),
        antagonist_arch: Some(file("antagonist_arch.ply")),
        die: Some(file("die.ply")),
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
            dpsr_resolution: 64,
            ..Default::default()
        }),
        request_id: "sample".into(),
    }
}

async fn started(
    cfg: ServerConfig,
) -> (crownsmith_server::RunningServer, CrownsmithClient<Channel>) {
    let mut s = start(cfg, std::future::pending::<()>())
        .await
        .expect("start");
    s.ready().await.expect("ready");
    let c = crownsmith_server::connect(format!("http://{}", s.grpc_addr), 64 << 20)
        .await
        .expect("client");
    (s, c)
}

/// A binary PLY whose header declares 2⁶³ − 1 entries of an element without properties: no
/// payload bytes needed, so only a reader that bounds its loops by the bytes present returns.
fn property_less_ply() -> Vec<u8> {
    b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nelement junk 9223372036854775807\nend_header\n".to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_meshes_cannot_wedge_the_slots() {
    let (server, client) = started(config()).await;
    let mut handles = Vec::new();
    for _ in 0..2 {
        let mut c = client.clone();
        let mut r = sample_request();
        r.die = Some(encoded(property_less_ply(), proto::MeshFormat::Unspecified));
        handles.push(tokio::spawn(async move {
            let mut req = tonic::Request::new(r);
            req.set_timeout(Duration::from_secs(5));
            c.generate_crown(req).await.map(|_| ())
        }));
    }
    for h in handles {
        let st = h.await.expect("join").expect_err("hostile mesh refused");
        assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
        assert!(st.message().contains("`die`"), "{}", st.message());
    }
    // Both slots are free again: a good request runs.
    let mut c = client.clone();
    let mut req = tonic::Request::new(sample_request());
    req.set_timeout(Duration::from_secs(60));
    c.generate_crown(req)
        .await
        .expect("a good request after hostile ones");
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queue_places_come_back_when_deadlines_expire_in_the_queue() {
    let cfg = ServerConfig {
        max_concurrent: 1,
        max_queue: 4,
        ..config()
    };
    let (server, client) = started(cfg).await;
    let heavy = || {
        let mut r = sample_request();
        r.options = Some(proto::GenerateOptions {
            dpsr_resolution: 256,
            ..Default::default()
        });
        r
    };
    for _round in 0..2 {
        // One long request holds the only slot …
        let mut c = client.clone();
        let blocker = tokio::spawn(async move { c.generate_crown(heavy()).await.map(|_| ()) });
        tokio::time::sleep(Duration::from_millis(300)).await;
        // … four wait with short deadlines that pass while they are queued …
        let mut short = Vec::new();
        for _ in 0..4 {
            let mut c = client.clone();
            short.push(tokio::spawn(async move {
                let mut req = tonic::Request::new(sample_request());
                req.set_timeout(Duration::from_millis(150));
                c.generate_crown(req).await.map(|_| ())
            }));
        }
        for h in short {
            let st = h.await.expect("join").expect_err("deadline in the queue");
            assert!(
                matches!(
                    st.code(),
                    tonic::Code::DeadlineExceeded | tonic::Code::Cancelled
                ),
                "{st:?}"
            );
        }
        blocker.await.expect("join").expect("the long request");
    }
    // … and their places came back: four more can queue behind a long one (none refused).
    let mut c = client.clone();
    let blocker = tokio::spawn(async move { c.generate_crown(heavy()).await.map(|_| ()) });
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut queued = Vec::new();
    for _ in 0..4 {
        let mut c = client.clone();
        queued.push(tokio::spawn(async move {
            c.generate_crown(sample_request()).await.map(|_| ())
        }));
    }
    blocker.await.expect("join").expect("the long request");
    for h in queued {
        h.await
            .expect("join")
            .expect("queued request admitted and answered");
    }
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn declared_formats_are_honoured_and_unknown_output_formats_refused() {
    let (server, mut client) = started(config()).await;
    let ply = std::fs::read(root().join("tests/data/sample_case/die.ply")).expect("die");
    let mut r = sample_request();
    r.die = Some(encoded(ply, proto::MeshFormat::StlBinary));
    let st = client
        .generate_crown(r)
        .await
        .expect_err("PLY declared as STL");
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    assert!(
        st.message().contains("`die`") && st.message().contains("declares"),
        "{}",
        st.message()
    );
    let mut r = sample_request();
    r.options.as_mut().expect("options").output_format = 42;
    let st = client
        .generate_crown(r)
        .await
        .expect_err("unknown output format");
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    assert!(st.message().contains("output_format"), "{}", st.message());
    server.shutdown().await.expect("drain");
}

async fn health_of(ch: Channel, token: Option<&str>) -> Result<i32, tonic::Status> {
    let mut req = tonic::Request::new(HealthCheckRequest {
        service: String::new(),
    });
    if let Some(t) = token {
        req.metadata_mut().insert(
            "authorization",
            format!("Bearer {t}").parse().expect("ascii"),
        );
    }
    HealthClient::new(ch)
        .check(req)
        .await
        .map(|r| r.into_inner().status)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bearer_token_is_required_on_every_rpc() {
    let dir = tempfile::tempdir().expect("tempdir");
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "correct-horse-battery\n").expect("write");
    let cfg = ServerConfig {
        auth_token_file: Some(token_file),
        ..config()
    };
    let (server, mut client) = started(cfg).await;
    let info = |t: Option<&str>| {
        let mut req = tonic::Request::new(proto::GetModelInfoRequest {});
        if let Some(t) = t {
            req.metadata_mut().insert(
                "authorization",
                format!("Bearer {t}").parse().expect("ascii"),
            );
        }
        req
    };
    for bad in [None, Some("wrong"), Some("correct-horse-batter"), Some("")] {
        let st = client.get_model_info(info(bad)).await.expect_err("refused");
        assert_eq!(st.code(), tonic::Code::Unauthenticated, "{bad:?}: {st:?}");
    }
    client
        .get_model_info(info(Some("correct-horse-battery")))
        .await
        .expect("right token");
    let st = client
        .generate_crown(sample_request())
        .await
        .expect_err("GenerateCrown needs it too");
    assert_eq!(st.code(), tonic::Code::Unauthenticated);
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", server.grpc_addr))
        .expect("endpoint")
        .connect()
        .await
        .expect("connect");
    let st = health_of(ch.clone(), None).await.expect_err("health too");
    assert_eq!(st.code(), tonic::Code::Unauthenticated);
    assert_eq!(
        health_of(ch, Some("correct-horse-battery"))
            .await
            .expect("health with the token"),
        ServingStatus::Serving as i32
    );
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_with_a_self_signed_certificate() {
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_string()])
        .expect("self-signed certificate");
    let dir = tempfile::tempdir().expect("tempdir");
    let (cert_pem, key_pem) = (cert.cert.pem(), cert.signing_key.serialize_pem());
    std::fs::write(dir.path().join("cert.pem"), &cert_pem).expect("write");
    std::fs::write(dir.path().join("key.pem"), &key_pem).expect("write");
    let cfg = ServerConfig {
        tls_cert: Some(dir.path().join("cert.pem")),
        tls_key: Some(dir.path().join("key.pem")),
        ..config()
    };
    let mut server = start(cfg, std::future::pending::<()>())
        .await
        .expect("start");
    server.ready().await.expect("ready");
    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(&cert_pem))
        .domain_name("localhost");
    let ch = tonic::transport::Endpoint::from_shared(format!("https://{}", server.grpc_addr))
        .expect("endpoint")
        .tls_config(tls)
        .expect("tls config")
        .connect()
        .await
        .expect("TLS connect");
    let info = CrownsmithClient::new(ch)
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect("model info over TLS")
        .into_inner();
    assert_eq!(info.model.expect("model").name, "sphere-fixture");
    // A plain-text client gets no answer from a TLS-only server.
    let plain = tonic::transport::Endpoint::from_shared(format!("http://{}", server.grpc_addr))
        .expect("endpoint")
        .connect_timeout(Duration::from_secs(2))
        .timeout(Duration::from_secs(3))
        .connect()
        .await;
    if let Ok(ch) = plain {
        let r = CrownsmithClient::new(ch)
            .get_model_info(proto::GetModelInfoRequest {})
            .await;
        assert!(r.is_err(), "plain text answered by a TLS server");
    }
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_is_off_unless_asked_for() {
    use tonic_reflection::pb::v1::{
        ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest,
    };
    let (server, _c) = started(config()).await;
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", server.grpc_addr))
        .expect("endpoint")
        .connect()
        .await
        .expect("connect");
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let st = ServerReflectionClient::new(ch)
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .expect_err("reflection is off by default");
    assert_eq!(st.code(), tonic::Code::Unimplemented, "{st:?}");
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_connections_are_closed_after_the_idle_timeout() {
    use tokio::io::AsyncReadExt;
    let cfg = ServerConfig {
        idle_timeout_s: 0.5,
        ..config()
    };
    let (server, mut client) = started(cfg).await;
    // Connects and never sends the HTTP/2 preface (nor anything else).
    let mut s = tokio::net::TcpStream::connect(server.grpc_addr)
        .await
        .expect("connect");
    let t0 = Instant::now();
    let mut buf = [0u8; 64];
    let closed = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            match s.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
        }
    })
    .await;
    assert!(closed.is_ok(), "a silent connection stayed open for 10 s");
    assert!(
        t0.elapsed() >= Duration::from_millis(400),
        "{:?}",
        t0.elapsed()
    );
    // A real client still works (keepalive pings keep its connection busy).
    client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect("a live client is served");
    server.shutdown().await.expect("drain");
}

/// The watchdog end to end: with one slot and a grace of 20 ms, a 256³ request whose deadline
/// passes inside a long stage (the pipeline only stops at its next stage boundary) keeps its
/// slot past deadline + grace — the slot is stuck, every slot is stuck, and health must read
/// NOT_SERVING; once the stage ends the cancelled run frees the slot, health is SERVING again
/// and the next request is answered OK. Deadlines are tried from short to long until one lands
/// inside a long stage (most do: the stages at 256³ last tens to hundreds of ms).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_is_not_serving_while_every_slot_is_stuck_and_serving_after() {
    let (server, client) = started(ServerConfig {
        max_concurrent: 1,
        watchdog_grace_s: 0.02,
        ..config()
    })
    .await;
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", server.grpc_addr))
        .expect("endpoint")
        .connect()
        .await
        .expect("health channel");
    let mut seen_not_serving = false;
    for deadline_ms in [300u64, 600, 150, 900, 450, 1200] {
        let mut c = client.clone();
        let call = tokio::spawn(async move {
            let mut r = sample_request();
            r.options.as_mut().expect("options").dpsr_resolution = 256;
            r.request_id = format!("stuck-{deadline_ms}");
            let mut req = tonic::Request::new(r);
            req.set_timeout(Duration::from_millis(deadline_ms));
            c.generate_crown(req).await
        });
        // Poll health until the request's run has ended (SERVING and the call answered).
        let t0 = Instant::now();
        loop {
            let h = health_of(ch.clone(), None).await.expect("health");
            if h == ServingStatus::NotServing as i32 {
                seen_not_serving = true;
            }
            if call.is_finished() && h == ServingStatus::Serving as i32 {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "health did not come back to SERVING within 60 s"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let st = call
            .await
            .expect("join")
            .expect_err("the deadline passes mid-run");
        // The server answers DEADLINE_EXCEEDED a little before the deadline, but with both cores
        // busy in the 256³ run its answer can lose the race against tonic's client-side timer
        // (CANCELLED "Timeout expired"); both mean the deadline was honoured.
        let client_timer = st.code() == tonic::Code::Cancelled && st.message() == "Timeout expired";
        assert!(
            st.code() == tonic::Code::DeadlineExceeded || client_timer,
            "{st:?}"
        );
        if seen_not_serving {
            break;
        }
    }
    assert!(
        seen_not_serving,
        "health never read NOT_SERVING while the only slot ran past deadline + grace"
    );
    // The slot came back: a request with room to finish is answered.
    let mut c = client.clone();
    let mut req = tonic::Request::new(sample_request());
    req.set_timeout(Duration::from_secs(60));
    let resp = c
        .generate_crown(req)
        .await
        .expect("a request after the stuck one");
    assert!(resp.into_inner().crown.is_some());
    server.shutdown().await.expect("drain");
}

/// `seed` is documented as unused because no stage draws random numbers: two requests that
/// differ only in their seed (and a repeat) give the same crown bytes and the same QA report.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_crown_does_not_depend_on_the_seed_and_repeats_exactly() {
    let (server, client) = started(config()).await;
    let mut answers = Vec::new();
    for seed in [0u64, 12_345, 0] {
        let mut r = sample_request();
        r.options.as_mut().expect("options").seed = seed;
        let resp = client
            .clone()
            .generate_crown(r)
            .await
            .expect("generate")
            .into_inner();
        let crown = resp.crown.expect("crown");
        answers.push((format!("{crown:?}"), format!("{:?}", resp.qa)));
    }
    assert!(answers[0].0.len() > 1000, "a crown was returned");
    for (i, a) in answers.iter().enumerate().skip(1) {
        assert!(
            a.0 == answers[0].0,
            "crown of request {i} differs from the first"
        );
        assert_eq!(
            a.1, answers[0].1,
            "QA of request {i} differs from the first"
        );
    }
    server.shutdown().await.expect("drain");
}

/// The message budget over the real transport: a budget of one largest message, three clients
/// at once — the requests wait for each other's bytes but all are answered OK (the reservation
/// is read from the real gRPC prefix and given back with each response).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_budget_of_one_message_serialises_requests_without_losing_any() {
    let (server, client) = started(ServerConfig {
        max_message_bytes: 16 << 20,
        max_buffered_bytes: 16 << 20,
        max_concurrent: 2,
        ..config()
    })
    .await;
    let calls: Vec<_> = (0..3)
        .map(|i| {
            let mut c = client.clone();
            tokio::spawn(async move {
                let mut r = sample_request();
                r.request_id = format!("budget-{i}");
                c.generate_crown(r).await
            })
        })
        .collect();
    for h in calls {
        let resp = h.await.expect("join").expect("answered within the budget");
        assert!(resp.into_inner().crown.is_some());
    }
    server.shutdown().await.expect("drain");
}
