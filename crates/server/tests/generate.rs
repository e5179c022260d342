//! GenerateCrown over a real socket on 127.0.0.1 with the real ONNX Runtime (fixture model) and
//! the bundled sample case: a watertight, outward crown with QA; bad inputs answer
//! INVALID_ARGUMENT naming the field; the concurrency bound answers RESOURCE_EXHAUSTED; a short
//! deadline answers DEADLINE_EXCEEDED; the batch stream answers every item.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crownsmith_mesh::io;
use crownsmith_mesh::topology::MeshReport;
use crownsmith_server::proto::{self, crownsmith_client::CrownsmithClient};
use crownsmith_server::{ServerConfig, start};
use tonic::transport::Channel;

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

fn encoded(path: &Path) -> proto::Mesh {
    proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: 0,
            content: std::fs::read(path).expect("read mesh"),
        })),
    }
}

fn packed(positions: Vec<f32>, faces: Vec<u32>) -> proto::Mesh {
    proto::Mesh {
        data: Some(proto::mesh::Data::Packed(proto::PackedMesh {
            positions,
            faces,
        })),
    }
}

fn sample_request() -> proto::GenerateCrownRequest {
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
            dpsr_resolution: 64,
            ..Default::default()
        }),
        request_id: "sample".into(),
    }
}

fn mesh_positions(path: &Path) -> Vec<f32> {
    let m = io::read_path(path, &Default::default()).expect("mesh");
    m.positions.iter().flatten().copied().collect()
}

async fn started(
    cfg: ServerConfig,
) -> (crownsmith_server::RunningServer, CrownsmithClient<Channel>) {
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sample_case_gives_a_watertight_outward_crown_with_qa() {
    let (server, mut client) = started(config()).await;
    let resp = client
        .generate_crown(sample_request())
        .await
        .expect("GenerateCrown")
        .into_inner();
    assert_eq!(resp.request_id, "sample");
    let model = resp.model.expect("model");
    assert_eq!(model.name, "sphere-fixture");
    assert_eq!(model.sha256.len(), 64);
    let Some(proto::mesh::Data::Encoded(e)) = resp.crown.and_then(|m| m.data) else {
        panic!("crown must be encoded bytes by default");
    };
    assert_eq!(e.format, proto::MeshFormat::StlBinary as i32);
    let crown = io::read_bytes(&e.content, None, "crown", &Default::default())
        .expect("STL parses")
        .into_mesh();
    let r = MeshReport::of(&crown);
    assert!(
        r.watertight && r.closed_oriented && r.signed_volume > 0.0,
        "{r:?}"
    );
    let qa = resp.qa.expect("qa");
    let mesh = qa.mesh.expect("mesh validity");
    assert!(mesh.watertight && mesh.manifold && mesh.volume_mm3 > 0.0 && mesh.components == 1);
    let fit = qa.margin_fit.expect("margin fit");
    assert!(fit.max_mm >= fit.mean_mm && fit.mean_mm >= fit.min_mm && fit.min_mm >= 0.0);
    let occ = qa
        .occlusal
        .expect("occlusal report (the sample antagonist is a mesh)");
    assert_ne!(occ.contact_class, proto::OcclusalClass::Unspecified as i32);
    assert!((0.0..=1.0).contains(&occ.contact_share));
    let t = resp.timings.expect("timings");
    assert!(t.infer_ms > 0.0 && t.dpsr_ms > 0.0 && t.total_ms >= t.infer_ms + t.dpsr_ms);
    // The crown sits on the die: its bounding box overlaps the die's.
    let die = io::read_path(
        &root().join("tests/data/sample_case/die.ply"),
        &Default::default(),
    )
    .expect("die")
    .into_mesh();
    let (a, b) = (crown.aabb().expect("aabb"), die.aabb().expect("aabb"));
    assert!(
        (0..3).all(|k| a.min[k] < b.max[k] + 1.0 && b.min[k] < a.max[k] + 1.0),
        "{a:?} vs die {b:?}"
    );
    server.shutdown().await.expect("drain");
}

async fn expect_invalid(
    client: &mut CrownsmithClient<Channel>,
    req: proto::GenerateCrownRequest,
    field: &str,
) {
    let st = client
        .generate_crown(req)
        .await
        .expect_err("must be refused");
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    assert!(
        st.message().contains(&format!("`{field}`")),
        "message must name `{field}`: {}",
        st.message()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_are_invalid_argument_naming_the_field() {
    let (server, mut client) = started(config()).await;
    let dir = root().join("tests/data/sample_case");

    // NaN coordinates in packed arrays.
    let mut pos = mesh_positions(&dir.join("die.ply"));
    pos[4] = f32::NAN;
    let mut r = sample_request();
    r.die = Some(packed(pos, vec![]));
    expect_invalid(&mut client, r, "die").await;

    // A binary STL whose header announces 10⁸ triangles (and holds none): refused from the
    // header, nothing allocated.
    let mut stl = vec![0u8; 80];
    stl.extend_from_slice(&100_000_000u32.to_le_bytes());
    let mut r = sample_request();
    r.master_arch = Some(proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: proto::MeshFormat::StlBinary as i32,
            content: stl,
        })),
    });
    expect_invalid(&mut client, r, "master_arch").await;
    // The same with a PLY header.
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 100000000\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    let mut r = sample_request();
    r.antagonist_arch = Some(proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: 0,
            content: ply,
        })),
    });
    expect_invalid(&mut client, r, "antagonist_arch").await;

    // Metres instead of millimetres.
    let pos: Vec<f32> = mesh_positions(&dir.join("master_arch.ply"))
        .iter()
        .map(|v| v / 1000.0)
        .collect();
    let mut r = sample_request();
    r.master_arch = Some(packed(pos, vec![]));
    expect_invalid(&mut client, r, "master_arch").await;

    // Empty die (packed and encoded).
    let mut r = sample_request();
    r.die = Some(packed(vec![], vec![]));
    expect_invalid(&mut client, r, "die").await;
    let mut r = sample_request();
    r.die = Some(proto::Mesh {
        data: Some(proto::mesh::Data::Encoded(proto::EncodedMesh {
            format: 0,
            content: vec![],
        })),
    });
    expect_invalid(&mut client, r, "die").await;
    let mut r = sample_request();
    r.die = None;
    expect_invalid(&mut client, r, "die").await;

    // A 3-point margin line.
    let mut r = sample_request();
    r.margin_line.truncate(3);
    expect_invalid(&mut client, r, "margin_line").await;

    // Die far from the arch (translated 100 mm).
    let pos: Vec<f32> = mesh_positions(&dir.join("die.ply"))
        .chunks(3)
        .flat_map(|p| [p[0] + 100.0, p[1], p[2]])
        .collect();
    let mut r = sample_request();
    r.die = Some(packed(pos, vec![]));
    expect_invalid(&mut client, r, "die").await;

    // Out-of-range face index.
    let mut r = sample_request();
    r.die = Some(packed(
        vec![0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 5.0, 0.0],
        vec![0, 1, 7],
    ));
    expect_invalid(&mut client, r, "die").await;

    // Bad option.
    let mut r = sample_request();
    r.options = Some(proto::GenerateOptions {
        dpsr_resolution: 1000,
        ..Default::default()
    });
    expect_invalid(&mut client, r, "options.dpsr_resolution").await;
    let mut r = sample_request();
    r.options = Some(proto::GenerateOptions {
        mesh_step: 9,
        ..Default::default()
    });
    expect_invalid(&mut client, r, "options.mesh_step").await;

    // The server is still healthy after all of that.
    client
        .generate_crown(sample_request())
        .await
        .expect("still serving");
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_the_queue_bound_is_resource_exhausted_and_short_deadline_is_deadline_exceeded() {
    let cfg = ServerConfig {
        max_concurrent: 1,
        max_queue: 0,
        ..config()
    };
    let (server, client) = started(cfg).await;
    let heavy = || {
        let mut r = sample_request();
        r.options = Some(proto::GenerateOptions {
            dpsr_resolution: 192,
            ..Default::default()
        });
        r
    };
    let mut handles = Vec::new();
    for _ in 0..4 {
        let mut c = client.clone();
        let r = heavy();
        handles.push(tokio::spawn(async move {
            c.generate_crown(r).await.map(|_| ()).map_err(|s| s.code())
        }));
    }
    let mut codes = Vec::new();
    for h in handles {
        codes.push(h.await.expect("join"));
    }
    assert!(codes.iter().any(|c| c.is_ok()), "{codes:?}");
    assert!(
        codes.contains(&Err(tonic::Code::ResourceExhausted)),
        "{codes:?}"
    );

    let mut c = client.clone();
    let mut req = tonic::Request::new(heavy());
    req.set_timeout(Duration::from_millis(30));
    let st = c.generate_crown(req).await.expect_err("deadline");
    // tonic's client enforces the deadline itself too (CANCELLED "Timeout expired") and usually
    // wins the race against the server's DEADLINE_EXCEEDED; both mean the deadline was honoured.
    assert!(
        matches!(
            st.code(),
            tonic::Code::DeadlineExceeded | tonic::Code::Cancelled
        ),
        "{st:?}"
    );
    server.shutdown().await.expect("drain");

    // The server's own limit (no client deadline): DEADLINE_EXCEEDED from the server.
    let cfg = ServerConfig {
        request_timeout_s: 0.03,
        ..config()
    };
    let (server, mut c) = started(cfg).await;
    let st = c
        .generate_crown(heavy())
        .await
        .expect_err("server-side deadline");
    assert_eq!(st.code(), tonic::Code::DeadlineExceeded, "{st:?}");
    assert!(st.message().contains("deadline"), "{}", st.message());
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_stream_answers_every_item_including_failures() {
    let (server, mut client) = started(config()).await;
    let mut bad = sample_request();
    bad.margin_line.truncate(3);
    let items = vec![
        proto::BatchItemRequest {
            request_id: "a".into(),
            request: Some(sample_request()),
        },
        proto::BatchItemRequest {
            request_id: "b".into(),
            request: Some(bad),
        },
        proto::BatchItemRequest {
            request_id: "c".into(),
            request: Some(sample_request()),
        },
    ];
    let mut stream = client
        .generate_crown_batch(tokio_stream::iter(items))
        .await
        .expect("batch")
        .into_inner();
    let mut seen = std::collections::BTreeMap::new();
    while let Some(item) = stream.message().await.expect("stream") {
        seen.insert(item.request_id.clone(), item.result);
    }
    assert_eq!(seen.len(), 3);
    assert!(matches!(
        seen["a"],
        Some(proto::batch_item_response::Result::Response(_))
    ));
    assert!(matches!(
        seen["c"],
        Some(proto::batch_item_response::Result::Response(_))
    ));
    match &seen["b"] {
        Some(proto::batch_item_response::Result::Error(e)) => {
            assert_eq!(e.code, tonic::Code::InvalidArgument as i32);
            assert!(e.message.contains("margin_line"), "{}", e.message);
        }
        other => panic!("item b must fail: {other:?}"),
    }
    server.shutdown().await.expect("drain");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn message_over_the_size_limit_is_refused_with_the_limit_named() {
    let cfg = ServerConfig {
        max_message_bytes: 1 << 20,
        ..config()
    };
    let (server, mut client) = started(cfg).await;
    // The sample request is ~1.5 MB: over a 1 MiB server limit.
    let st = client
        .generate_crown(sample_request())
        .await
        .expect_err("too large");
    // tonic answers an oversized message with OUT_OF_RANGE (gRPC C-core uses RESOURCE_EXHAUSTED).
    assert!(
        matches!(
            st.code(),
            tonic::Code::OutOfRange | tonic::Code::ResourceExhausted
        ),
        "{st:?}"
    );
    assert!(st.message().contains("1048576"), "{}", st.message());
    server.shutdown().await.expect("drain");
}

/// Adaptation over gRPC with the default model on the sample case at 128³: on by default,
/// reported, consistent with QA; `skip_adaptation` returns the crown as designed; the material
/// sets the minimum wall; an unknown material is refused naming the field.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn adaptation_is_on_by_default_reported_and_can_be_turned_off() {
    let cfg = ServerConfig {
        model: root().join("models/default"),
        ..config()
    };
    let (server, mut client) = started(cfg).await;
    let request = |o: proto::GenerateOptions| proto::GenerateCrownRequest {
        options: Some(proto::GenerateOptions {
            dpsr_resolution: 128,
            ..o
        }),
        ..sample_request()
    };
    let adapted = client
        .generate_crown(request(Default::default()))
        .await
        .expect("GenerateCrown")
        .into_inner();
    let a = adapted.adaptation.expect("adaptation report by default");
    let occ = a.occlusal.expect("the sample antagonist is a mesh");
    let qa = adapted.qa.expect("qa").occlusal.expect("occlusal");
    assert!(
        (qa.min_signed_distance_mm - occ.after_mm).abs() < 1e-6,
        "{qa:?} vs {occ:?}"
    );
    if occ.met {
        assert!(qa.penetration_depth_mm <= 0.005, "{qa:?}");
        assert_eq!(qa.contact_class, proto::OcclusalClass::Planned as i32);
    } else {
        assert!(
            a.conflicts.iter().any(|c| c.contains("occlusal")),
            "unmet target without a conflict: {a:?}"
        );
    }
    assert!(adapted.timings.expect("timings").adapt_ms > 0.0);
    for c in &a.conflicts {
        assert!(
            adapted.warnings.iter().any(|w| w.ends_with(c.as_str())),
            "{c}"
        );
    }

    let designed = client
        .generate_crown(request(proto::GenerateOptions {
            skip_adaptation: true,
            ..Default::default()
        }))
        .await
        .expect("GenerateCrown")
        .into_inner();
    assert!(designed.adaptation.is_none());
    let before = designed
        .qa
        .expect("qa")
        .occlusal
        .expect("occlusal")
        .min_signed_distance_mm;
    assert!((before - occ.before_mm).abs() < 1e-6, "{before} vs {occ:?}");

    let emax = client
        .generate_crown(request(proto::GenerateOptions {
            material: proto::Material::LithiumDisilicate as i32,
            ..Default::default()
        }))
        .await
        .expect("GenerateCrown")
        .into_inner();
    let t = emax.qa.expect("qa").thickness.expect("thickness");
    assert_eq!(t.min_allowed_mm, 1.0);
    assert_eq!(
        emax.adaptation
            .expect("adaptation")
            .min_thickness_required_mm,
        1.0
    );

    let err = client
        .generate_crown(request(proto::GenerateOptions {
            material: 9,
            ..Default::default()
        }))
        .await
        .expect_err("unknown material");
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    assert!(
        err.message().contains("options.material"),
        "{}",
        err.message()
    );
    server.shutdown().await.expect("drain");
}
