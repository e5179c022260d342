//! The server over a real socket on 127.0.0.1 with the real ONNX Runtime and the fixture model:
//! health, reflection, model info, metrics, UNAVAILABLE before a model, graceful drain.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crownsmith_server::{ServerConfig, proto, start};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

fn fixture_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../model/tests/data")
}

fn config(model: PathBuf) -> ServerConfig {
    ServerConfig {
        listen: "127.0.0.1:0".parse().expect("addr"),
        metrics_listen: Some("127.0.0.1:0".parse().expect("addr")),
        model,
        sessions: 1,
        ..ServerConfig::default()
    }
}

async fn health(addr: std::net::SocketAddr, service: &str) -> i32 {
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("endpoint")
        .connect()
        .await
        .expect("connect");
    HealthClient::new(ch)
        .check(HealthCheckRequest {
            service: service.into(),
        })
        .await
        .expect("health check")
        .into_inner()
        .status
}

async fn http_get(addr: std::net::SocketAddr, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr)
        .await
        .expect("connect metrics");
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .expect("write");
    let mut buf = String::new();
    s.read_to_string(&mut buf).await.expect("read");
    buf
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serving_after_load_with_reflection_model_info_and_metrics() {
    let (_tx, rx) = tokio::sync::oneshot::channel::<()>();
    let cfg = ServerConfig {
        reflection: true,
        ..config(fixture_model())
    };
    let mut server = start(cfg, async {
        let _ = rx.await;
    })
    .await
    .expect("start");
    let addr = server.grpc_addr;
    server.ready().await.expect("model ready");
    assert_eq!(health(addr, "").await, ServingStatus::Serving as i32);
    assert_eq!(
        health(addr, crownsmith_server::SERVICE_NAME).await,
        ServingStatus::Serving as i32
    );

    // Reflection lists the service.
    use tonic_reflection::pb::v1::{
        ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
    };
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("endpoint")
        .connect()
        .await
        .expect("connect");
    let mut refl = ServerReflectionClient::new(ch);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = refl
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .expect("reflection")
        .into_inner();
    let msg = stream
        .message()
        .await
        .expect("stream")
        .expect("one response");
    let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else {
        panic!("unexpected reflection answer {msg:?}");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.iter().any(|n| n == "crownsmith.v1.Crownsmith"),
        "{names:?}"
    );
    assert!(
        names.iter().any(|n| n == "grpc.health.v1.Health"),
        "{names:?}"
    );

    // Model info carries the verified sha256 and the graph signature.
    let mut client = crownsmith_server::connect(format!("http://{addr}"), 64 << 20)
        .await
        .expect("client");
    let info = client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect("model info")
        .into_inner();
    let model = info.model.expect("model ref");
    assert_eq!(model.name, "sphere-fixture");
    assert_eq!(model.sha256.len(), 64);
    let ctx = info
        .inputs
        .iter()
        .find(|t| t.name == "context")
        .expect("context");
    assert_eq!(ctx.shape, vec![-1, 2048, 6]);

    // Metrics: the request above is counted with model labels.
    let text = http_get(server.metrics_addr.expect("metrics on"), "/metrics").await;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        text.contains("crownsmith_requests_total{code=\"Ok\",method=\"GetModelInfo\",model=\"sphere-fixture\",version=\"0.0.1\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("crownsmith_model_loaded{model=\"sphere-fixture\",version=\"0.0.1\"} 1"),
        "{text}"
    );

    // Drain: after shutdown the server exits and the port refuses connections.
    server.shutdown().await.expect("clean drain");
    let again = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .expect("endpoint")
        .connect_timeout(Duration::from_millis(500))
        .connect()
        .await;
    assert!(again.is_err(), "server still accepting after drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn not_serving_and_unavailable_while_no_model_is_loaded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (_tx, rx) = tokio::sync::oneshot::channel::<()>();
    let mut server = start(config(dir.path().to_path_buf()), async {
        let _ = rx.await;
    })
    .await
    .expect("start");
    let addr = server.grpc_addr;
    let err = server
        .ready()
        .await
        .expect_err("load must fail: no manifest");
    assert!(err.contains("manifest.json"), "{err}");
    assert_eq!(health(addr, "").await, ServingStatus::NotServing as i32);
    let mut client = crownsmith_server::connect(format!("http://{addr}"), 64 << 20)
        .await
        .expect("client");
    let st = client
        .generate_crown(proto::GenerateCrownRequest::default())
        .await
        .expect_err("no model");
    assert_eq!(st.code(), tonic::Code::Unavailable, "{st:?}");
    let st = client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect_err("no model");
    assert_eq!(st.code(), tonic::Code::Unavailable);
    server.shutdown().await.expect("drain");
}
