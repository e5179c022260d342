//! Issue 22 over a real socket on 127.0.0.1 (real ONNX Runtime, fixture model, the bundled
//! sample case): DetectMargin returns a closed line on the die with its axis and confidence;
//! GenerateCrown with an empty margin line detects it first and returns it; a die without a
//! margin loop answers FAILED_PRECONDITION naming why, an unusable die INVALID_ARGUMENT.

use std::path::{Path, PathBuf};

use crownsmith_mesh::io;
use crownsmith_mesh::topology::MeshReport;
use crownsmith_server::proto::{self, crownsmith_client::CrownsmithClient};
use crownsmith_server::{ServerConfig, start};
use tonic::transport::Channel;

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

async fn started() -> (crownsmith_server::RunningServer, CrownsmithClient<Channel>) {
    let cfg = ServerConfig {
        listen: "127.0.0.1:0".parse().expect("addr"),
        metrics_listen: None,
        model: root().join("crates/model/tests/data"),
        sessions: 1,
        ..ServerConfig::default()
    };
    let (_tx, rx) = tokio::sync::oneshot::channel::<()>();
    let mut s = start(cfg, async move {
        let _ = rx.await;
        std::future::pending::<()>().await
    })
    .await
    .expect("start");
    s.ready().await.expect("ready");
    let c = crownsmith_server::connect(format!("http://{}", s.grpc_addr), 64 << 20)
        .await
        .expect("client");
    (s, c)
}

/// A smooth ball of radius 4 mm (a UV sphere, 48 × 24 quads): valid, but without a margin crest.
fn ball() -> proto::Mesh {
    let (nu, nv) = (48u32, 24u32);
    let mut positions = vec![0.0, 0.0, 4.0];
    for j in 1..nv {
        let th = std::f32::consts::PI * j as f32 / nv as f32;
        for i in 0..nu {
            let ph = std::f32::consts::TAU * i as f32 / nu as f32;
            positions.extend([
                4.0 * th.sin() * ph.cos(),
                4.0 * th.sin() * ph.sin(),
                4.0 * th.cos(),
            ]);
        }
    }
    positions.extend([0.0, 0.0, -4.0]);
    let bottom = 1 + (nv - 1) * nu;
    let at = |j: u32, i: u32| 1 + (j - 1) * nu + i % nu;
    let mut faces = Vec::new();
    for i in 0..nu {
        faces.extend([0, at(1, i), at(1, i + 1)]);
        faces.extend([bottom, at(nv - 1, i + 1), at(nv - 1, i)]);
    }
    for j in 1..nv - 1 {
        for i in 0..nu {
            faces.extend([at(j, i), at(j + 1, i), at(j + 1, i + 1)]);
            faces.extend([at(j, i), at(j + 1, i + 1), at(j, i + 1)]);
        }
    }
    proto::Mesh {
        data: Some(proto::mesh::Data::Packed(proto::PackedMesh {
            positions,
            faces,
        })),
    }
}

fn to_f64(p: &[proto::Point3]) -> Vec<[f64; 3]> {
    p.iter()
        .map(|q| [f64::from(q.x), f64::from(q.y), f64::from(q.z)])
        .collect()
}

/// Mean distance from each point of `a` to the nearest point of `b`, mm.
fn mean_nearest(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / a.len() as f64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn issue_22_detect_margin_and_generate_crown_without_a_margin_line() {
    let (server, mut client) = started().await;
    let dir = root().join("tests/data/sample_case");
    let truth =
        crownsmith_pipeline::case::read_margin(&dir.join("margin_line.xyz")).expect("margin");

    // DetectMargin: a closed line near the sample's own margin, a unit axis, a confidence.
    let resp = client
        .detect_margin(proto::DetectMarginRequest {
            die: Some(encoded(&dir.join("die.ply"))),
            tooth_fdi: 36,
            request_id: "die-36".into(),
        })
        .await
        .expect("DetectMargin")
        .into_inner();
    assert_eq!(resp.request_id, "die-36");
    assert!(resp.detect_ms > 0.0);
    let m = resp.margin.expect("margin");
    let line = to_f64(&m.margin_line);
    assert!(line.len() >= 16, "{} points", line.len());
    crownsmith_pipeline::validate::check_margin(&line).expect("a usable margin line");
    let d = mean_nearest(&line, &truth);
    assert!(d < 0.2, "detected line {d:.3} mm from the sample's");
    let a = m.axis.expect("axis");
    let len = (a.x * a.x + a.y * a.y + a.z * a.z).sqrt();
    assert!((len - 1.0).abs() < 1e-4, "{a:?}");
    assert!((0.0..=1.0).contains(&m.confidence));
    assert_eq!(m.reason.is_empty(), m.confidence >= 0.7, "{m:?}");

    // GenerateCrown with no margin line: detected first, returned, the crown trimmed on it.
    let req = proto::GenerateCrownRequest {
        master_arch: Some(encoded(&dir.join("master_arch.ply"))),
        antagonist_arch: Some(encoded(&dir.join("antagonist_arch.ply"))),
        die: Some(encoded(&dir.join("die.ply"))),
        margin_line: Vec::new(),
        tooth_fdi: 36,
        options: Some(proto::GenerateOptions {
            dpsr_resolution: 64,
            ..Default::default()
        }),
        request_id: "no-margin".into(),
    };
    let resp = client
        .generate_crown(req.clone())
        .await
        .expect("GenerateCrown without a margin line")
        .into_inner();
    let det = resp.detected_margin.expect("detected_margin is returned");
    assert_eq!(
        to_f64(&det.margin_line),
        line,
        "the same line as DetectMargin"
    );
    assert_eq!(det.confidence, m.confidence);
    let Some(proto::mesh::Data::Encoded(e)) = resp.crown.and_then(|c| c.data) else {
        panic!("crown must be encoded bytes by default");
    };
    let crown = io::read_bytes(&e.content, None, "crown", &Default::default())
        .expect("decode")
        .into_mesh();
    let r = MeshReport::of(&crown);
    assert!(r.watertight && r.signed_volume > 0.0, "{r:?}");
    assert!(resp.qa.and_then(|q| q.margin_fit).is_some());
    let low = resp
        .warnings
        .iter()
        .any(|w| w.contains("margin detected on the die with low confidence"));
    assert_eq!(low, det.confidence < 0.7, "{:?}", resp.warnings);

    // A given margin line: nothing detected, nothing returned.
    let mut given = req.clone();
    given.margin_line = m.margin_line.clone();
    let resp = client
        .generate_crown(given)
        .await
        .expect("GenerateCrown with a margin line")
        .into_inner();
    assert!(resp.detected_margin.is_none());

    // No margin loop on the die: FAILED_PRECONDITION naming why, for both RPCs.
    let st = client
        .detect_margin(proto::DetectMarginRequest {
            die: Some(ball()),
            ..Default::default()
        })
        .await
        .expect_err("a ball has no margin");
    assert_eq!(st.code(), tonic::Code::FailedPrecondition, "{st:?}");
    assert!(st.message().contains("field `die`"), "{}", st.message());
    assert!(st.message().contains("crest"), "{}", st.message());
    let mut on_ball = req.clone();
    on_ball.die = Some(ball());
    let st = client
        .generate_crown(on_ball)
        .await
        .expect_err("a ball has no margin");
    assert_eq!(st.code(), tonic::Code::FailedPrecondition, "{st:?}");
    assert!(st.message().contains("margin_line"), "{}", st.message());

    // An unusable die: INVALID_ARGUMENT naming the field.
    let st = client
        .detect_margin(proto::DetectMarginRequest::default())
        .await
        .expect_err("no die");
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    assert!(st.message().contains("die"), "{}", st.message());
    let st = client
        .detect_margin(proto::DetectMarginRequest {
            die: Some(encoded(&dir.join("master_arch.ply"))),
            tooth_fdi: 36,
            ..Default::default()
        })
        .await
        .expect_err("an arch is not a die");
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    let st = client
        .detect_margin(proto::DetectMarginRequest {
            die: Some(encoded(&dir.join("die.ply"))),
            tooth_fdi: 59,
            ..Default::default()
        })
        .await
        .expect_err("59 is no tooth");
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    assert!(st.message().contains("tooth_fdi"), "{}", st.message());
    server.shutdown().await.expect("drain");
}
