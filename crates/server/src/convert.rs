//! Request/response conversion between the protobuf messages and the pipeline's plain types,
//! and the mapping of pipeline errors to gRPC status codes.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crownsmith_margin::MarginError;
use crownsmith_mesh::{MeshFormat, ReadLimits, TriMesh, io};
use crownsmith_model::Model;
use crownsmith_pipeline::context::Frame;
use crownsmith_pipeline::{
    AdaptOptions, AdaptReport, Case, ConflictPolicy, Crown, ErrorKind, FinishOptions, MarginSource,
    Material, Options, OutputKind, Pipeline, PipelineError, QaOptions, Side,
};
use tonic::Status;

use crate::AppState;
use crate::config::AdaptConfig;
use crate::proto;

/// The model's name/version/sha256 for responses.
pub(crate) fn model_ref(model: &Model) -> proto::ModelRef {
    proto::ModelRef {
        name: model.manifest().name.clone(),
        version: model.manifest().version.clone(),
        sha256: model.sha256().to_string(),
    }
}

/// Maps a pipeline error to a status whose message names the field.
pub(crate) fn status_of(e: &PipelineError) -> Status {
    match e.kind() {
        ErrorKind::InvalidInput => match e {
            PipelineError::InvalidInput { field, reason } => {
                Status::invalid_argument(format!("field `{field}`: {reason}"))
            }
            other => Status::invalid_argument(other.to_string()),
        },
        ErrorKind::DeadlineExceeded => Status::deadline_exceeded(e.to_string()),
        ErrorKind::Cancelled => Status::cancelled(e.to_string()),
        ErrorKind::Internal => Status::internal(e.to_string()),
    }
}

fn mesh_format(f: i32) -> Option<MeshFormat> {
    match proto::MeshFormat::try_from(f).ok()? {
        proto::MeshFormat::StlBinary => Some(MeshFormat::StlBinary),
        proto::MeshFormat::StlAscii => Some(MeshFormat::StlAscii),
        proto::MeshFormat::PlyBinary => Some(MeshFormat::PlyBinary),
        proto::MeshFormat::PlyAscii => Some(MeshFormat::PlyAscii),
        proto::MeshFormat::Obj => Some(MeshFormat::Obj),
        proto::MeshFormat::Unspecified | proto::MeshFormat::Packed => None,
    }
}

fn decode(
    field: &str,
    mesh: Option<proto::Mesh>,
    limits: &ReadLimits,
) -> Result<TriMesh, PipelineError> {
    match mesh.and_then(|m| m.data) {
        None => Err(PipelineError::invalid(
            field,
            "is missing; send the mesh as encoded bytes or packed arrays",
        )),
        Some(proto::mesh::Data::Encoded(e)) => {
            crownsmith_pipeline::decode_mesh(field, &e.content, mesh_format(e.format), limits)
        }
        Some(proto::mesh::Data::Packed(p)) => {
            crownsmith_pipeline::packed_mesh(field, &p.positions, &p.faces, limits)
        }
    }
}

/// Request → case (stage 1's decoding part).
pub(crate) fn case_of(
    req: &mut proto::GenerateCrownRequest,
    limits: &ReadLimits,
) -> Result<Case, PipelineError> {
    check_input_format("master_arch", req.master_arch.as_ref())?;
    check_input_format("antagonist_arch", req.antagonist_arch.as_ref())?;
    check_input_format("die", req.die.as_ref())?;
    let master = decode("master_arch", req.master_arch.take(), limits)?;
    let antagonist = decode("antagonist_arch", req.antagonist_arch.take(), limits)?;
    let die = decode("die", req.die.take(), limits)?;
    let margin = req
        .margin_line
        .iter()
        .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
        .collect();
    if req.request_id.len() > 128 {
        return Err(PipelineError::invalid(
            "request_id",
            "is longer than 128 bytes",
        ));
    }
    Ok(Case {
        case_id: req.request_id.clone(),
        tooth_fdi: req.tooth_fdi,
        master,
        antagonist,
        die,
        margin,
        margin_source: MarginSource::Given,
        crown_gt: None,
    })
}

fn options_of(
    o: &proto::GenerateOptions,
    deadline: Instant,
    cancel: Arc<std::sync::atomic::AtomicBool>,
    server: &AdaptConfig,
) -> Result<Options, PipelineError> {
    let defaults = FinishOptions::default();
    let material = match proto::Material::try_from(o.material) {
        Ok(proto::Material::Unspecified) => server.material,
        Ok(proto::Material::Zirconia) => Material::Zirconia,
        Ok(proto::Material::LithiumDisilicate) => Material::LithiumDisilicate,
        Ok(proto::Material::Pmma) => Material::Pmma,
        Err(_) => {
            return Err(PipelineError::invalid(
                "options.material",
                format!(
                    "{} is not a Material (1 zirconia, 2 lithium disilicate, 3 PMMA)",
                    o.material
                ),
            ));
        }
    };
    let policy = match proto::ConflictPolicy::try_from(o.conflict_policy) {
        Ok(proto::ConflictPolicy::Unspecified) => server.policy,
        Ok(proto::ConflictPolicy::KeepThickness) => ConflictPolicy::KeepThickness,
        Ok(proto::ConflictPolicy::KeepContact) => ConflictPolicy::KeepContact,
        Err(_) => {
            return Err(PipelineError::invalid(
                "options.conflict_policy",
                format!(
                    "{} is not a ConflictPolicy (1 keep thickness, 2 keep contact)",
                    o.conflict_policy
                ),
            ));
        }
    };
    // The request's number, else the server's configured number, else the material's.
    let min_thickness = match (o.min_thickness_mm, o.material) {
        (Some(t), _) => f64::from(t),
        (None, 0) => server.min_thickness_mm(),
        (None, _) => material.min_thickness_mm(),
    };
    let base = server.options();
    let adapt = AdaptOptions {
        enabled: server.enabled && !o.skip_adaptation,
        occlusal_min_mm: o
            .occlusal_target_min_mm
            .map_or(base.occlusal_min_mm, f64::from),
        occlusal_max_mm: o
            .occlusal_target_max_mm
            .map_or(base.occlusal_max_mm, f64::from),
        proximal_min_mm: o
            .proximal_target_min_mm
            .map_or(base.proximal_min_mm, f64::from),
        proximal_max_mm: o
            .proximal_target_max_mm
            .map_or(base.proximal_max_mm, f64::from),
        policy,
        ..base
    };
    let output = match proto::OutputKind::try_from(o.output_kind) {
        Ok(proto::OutputKind::Unspecified | proto::OutputKind::Solid) => OutputKind::Solid,
        Ok(proto::OutputKind::OuterShell) => OutputKind::OuterShell,
        Err(_) => {
            return Err(PipelineError::invalid(
                "options.output_kind",
                format!(
                    "{} is not an OutputKind (1 = solid, 2 = outer shell)",
                    o.output_kind
                ),
            ));
        }
    };
    if proto::MeshFormat::try_from(o.output_format).is_err() {
        return Err(PipelineError::invalid(
            "options.output_format",
            format!(
                "{} is not a MeshFormat (1 STL binary, 2 STL ascii, 3 PLY binary, 4 PLY ascii, 5 OBJ, 6 packed)",
                o.output_format
            ),
        ));
    }
    let finish = FinishOptions {
        cement_gap_mm: o.cement_gap_mm.map_or(defaults.cement_gap_mm, f64::from),
        margin_distance_mm: o
            .margin_distance_mm
            .map_or(defaults.margin_distance_mm, f64::from),
        margin_gap_mm: o.margin_gap_mm.map_or(defaults.margin_gap_mm, f64::from),
        spacing_mm: o.spacing_mm.map_or(defaults.spacing_mm, f64::from),
        insertion_axis: o
            .insertion_axis
            .as_ref()
            .map(|a| [f64::from(a.x), f64::from(a.y), f64::from(a.z)]),
        output,
        min_thickness_mm: min_thickness,
        ..defaults
    };
    let qa = QaOptions {
        min_thickness_mm: min_thickness,
        ..QaOptions::default()
    };
    Ok(Options {
        dpsr_resolution: (o.dpsr_resolution != 0).then_some(o.dpsr_resolution as usize),
        dpsr_sigma: o.dpsr_sigma.map(f64::from),
        mesh_step: (o.mesh_step != 0).then_some(o.mesh_step as usize),
        return_point_cloud: o.return_point_cloud,
        skip_qa: o.skip_qa,
        deadline: Some(deadline),
        finish,
        qa,
        adapt,
        cancel: Some(cancel),
    })
}

/// Refuses an `output_format` that is not a known enum value (proto3 keeps unknown values).
fn check_output_format(format: i32) -> Result<(), Status> {
    if proto::MeshFormat::try_from(format).is_err() {
        return Err(Status::invalid_argument(format!(
            "field `options.output_format`: {format} is not a MeshFormat value (0 = binary STL, 1–6); use one of the values in crownsmith.proto"
        )));
    }
    Ok(())
}

/// Refuses an encoded mesh whose `format` is not a known enum value, or is PACKED (packed
/// meshes go in the `packed` field).
fn check_input_format(field: &str, mesh: Option<&proto::Mesh>) -> Result<(), PipelineError> {
    if let Some(proto::mesh::Data::Encoded(e)) = mesh.and_then(|m| m.data.as_ref()) {
        match proto::MeshFormat::try_from(e.format) {
            Err(_) => {
                return Err(PipelineError::invalid(
                    format!("{field}.encoded.format"),
                    format!(
                        "{} is not a MeshFormat value; use 0 (detect) or 1–5",
                        e.format
                    ),
                ));
            }
            Ok(proto::MeshFormat::Packed) => {
                return Err(PipelineError::invalid(
                    format!("{field}.encoded.format"),
                    "MESH_FORMAT_PACKED is for the `packed` field; encoded bytes need a file format (or 0 = detect)",
                ));
            }
            Ok(_) => {}
        }
    }
    Ok(())
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn encode_crown(mesh: &TriMesh, format: i32) -> proto::Mesh {
    let fmt = proto::MeshFormat::try_from(format).unwrap_or(proto::MeshFormat::Unspecified);
    let data = match fmt {
        proto::MeshFormat::Packed => proto::mesh::Data::Packed(proto::PackedMesh {
            positions: mesh.positions.iter().flatten().copied().collect(),
            faces: mesh.faces.iter().flatten().copied().collect(),
        }),
        other => {
            let (mf, pf) = match mesh_format(other as i32) {
                Some(f) => (f, other),
                None => (MeshFormat::StlBinary, proto::MeshFormat::StlBinary),
            };
            proto::mesh::Data::Encoded(proto::EncodedMesh {
                format: pf as i32,
                content: io::write_bytes(mesh, None, mf),
            })
        }
    };
    proto::Mesh { data: Some(data) }
}

/// A model-frame point (mm) in the request's frame.
fn scanner_point(frame: &Frame, p: [f64; 3]) -> proto::Point3 {
    let q = frame.local_mm_to_scanner(p);
    proto::Point3 {
        x: q[0] as f32,
        y: q[1] as f32,
        z: q[2] as f32,
    }
}

fn qa_of(qa: &crownsmith_pipeline::Qa, frame: &Frame) -> proto::QaReport {
    proto::QaReport {
        margin_fit: qa.margin_fit.map(|f| proto::MarginFit {
            max_mm: f.max,
            min_mm: f.min,
            mean_mm: f.mean,
            std_mm: f.std,
            median_mm: f.median,
        }),
        occlusal: qa.occlusal.map(|o| proto::OcclusalReport {
            min_signed_distance_mm: o.min_signed_distance_mm,
            contact_class: occlusal_class(o.class) as i32,
            penetration: o.penetration,
            penetration_depth_mm: o.penetration_depth_mm,
            contact_share: o.contact_share,
        }),
        proximal: qa
            .proximal
            .iter()
            .map(|p| proto::ProximalReport {
                side: proximal_side(p.side) as i32,
                min_signed_distance_mm: p.min_signed_distance_mm,
                contact_class: proximal_class(p.class) as i32,
            })
            .collect(),
        mesh: Some(proto::MeshValidity {
            watertight: qa.mesh.watertight,
            manifold: qa.mesh.manifold,
            components: qa.mesh.components as u32,
            volume_mm3: qa.mesh.volume_mm3,
            vertices: qa.mesh.vertices as u32,
            faces: qa.mesh.faces as u32,
            boundary_loops: qa.mesh.boundary_loops as u32,
            non_manifold_vertices: qa.solid.map_or(0, |s| s.non_manifold_vertices as u32),
            self_intersections: qa.solid.map_or(0, |s| s.self_intersections as u32),
            degenerate_faces: qa.solid.map_or(0, |s| s.degenerate_faces as u32),
        }),
        thickness: qa.thickness.map(|t| proto::WallThickness {
            min_mm: t.min_mm,
            min_location: Some(scanner_point(frame, t.min_location_model_mm)),
            median_mm: t.median_mm,
            share_below_min: t.share_below_min,
            min_allowed_mm: t.min_allowed_mm,
        }),
        intaglio_gap: qa.intaglio_gap.map(|g| proto::IntaglioGap {
            median_mm: g.median,
            max_mm: g.max,
            min_mm: g.min,
        }),
        die_clearance: qa.die_clearance.map(|c| proto::DieClearance {
            min_mm: c.min_mm,
            min_location: Some(scanner_point(frame, c.min_location_model_mm)),
            min_height_mm: c.min_height_mm,
            median_mm: c.median_mm,
            share_inside: c.share_inside,
            share_below_required: c.share_below_required,
            area_mm2: c.area_mm2,
            spacing_mm: c.spacing_mm,
            folded_area_mm2: c.folded_area_mm2,
            folded_min_mm: c.folded_min_mm,
        }),
        outer_roughness: qa.outer_roughness.map(|r| proto::Roughness {
            finished_deg: r.finished_deg,
            shell_deg: r.shell_deg,
            ratio: r.ratio,
        }),
        preparation: qa.preparation.map(|p| proto::PreparationReport {
            required_mm: p.required_mm,
            min_room_mm: p.min_room_mm,
            short_area_mm2: p.short_area_mm2,
            deepest_short_mm: p.deepest_short_mm,
            deepest_location: Some(scanner_point(frame, p.deepest_location_model_mm)),
            deepest_height_mm: p.deepest_height_mm,
        }),
    }
}

fn points(p: &[[f32; 3]]) -> Vec<proto::Point3> {
    p.iter()
        .map(|v| proto::Point3 {
            x: v[0],
            y: v[1],
            z: v[2],
        })
        .collect()
}

/// Runs one request through the pipeline (blocking; call from `spawn_blocking`).
pub(crate) fn generate(
    state: &Arc<AppState>,
    pipeline: &Pipeline,
    mut req: proto::GenerateCrownRequest,
    deadline: Instant,
    queue_wait: Duration,
    cancel: Arc<std::sync::atomic::AtomicBool>,
) -> Result<proto::GenerateCrownResponse, Status> {
    let started = Instant::now();
    let limits = ReadLimits {
        max_vertices: state.config.max_mesh_vertices as u64,
        max_faces: state.config.max_mesh_faces as u64,
        max_bytes: state.config.max_message_bytes as u64,
    };
    let opts = req.options.unwrap_or_default();
    check_output_format(opts.output_format)?;
    let decode_t = Instant::now();
    let mut case = case_of(&mut req, &limits).map_err(|e| status_of(&e))?;
    // Issue 22: no margin line in the request → detected on the die first.
    if case.margin.is_empty() {
        case.detect_margin().map_err(|e| {
            margin_status(
                "field `margin_line` is empty and no margin line could be detected on `die`",
                &e,
            )
        })?;
    }
    let decode_ms = ms(decode_t.elapsed());
    let crown: Crown = pipeline
        .generate(
            &case,
            &options_of(&opts, deadline, cancel, &state.config.adapt).map_err(|e| status_of(&e))?,
        )
        .map_err(|e| status_of(&e))?;
    let enc = Instant::now();
    let mesh = encode_crown(&crown.mesh, opts.output_format);
    let encode = enc.elapsed();
    let t = crown.timings;
    let total = queue_wait + started.elapsed();
    let model = pipeline.model();
    let labels = [
        model.manifest().name.as_str(),
        model.manifest().version.as_str(),
    ];
    for (stage, d) in [
        ("validate", t.validate),
        ("context", t.context),
        ("queue", queue_wait + t.queue),
        ("infer", t.infer),
        ("dpsr", t.dpsr),
        ("mesh", t.mesh),
        ("finish", t.finish),
        ("adapt", t.adapt),
        ("qa", t.qa),
        ("encode", encode),
        ("total", total),
    ] {
        state
            .metrics
            .stages
            .with_label_values(&[stage, labels[0], labels[1]])
            .observe(d.as_secs_f64());
    }
    let (pp, pn) = match &crown.predicted {
        Some(pc) => (
            points(&pc.positions),
            pc.normals.as_deref().map(points).unwrap_or_default(),
        ),
        None => (Vec::new(), Vec::new()),
    };
    Ok(proto::GenerateCrownResponse {
        crown: Some(mesh),
        qa: crown.qa.as_ref().map(|q| qa_of(q, &crown.frame)),
        timings: Some(proto::StageTimings {
            validate_ms: decode_ms + ms(t.validate),
            context_ms: ms(t.context),
            queue_ms: ms(queue_wait + t.queue),
            infer_ms: ms(t.infer),
            dpsr_ms: ms(t.dpsr),
            mesh_ms: ms(t.mesh),
            finish_ms: ms(t.finish),
            qa_ms: ms(t.qa),
            adapt_ms: ms(t.adapt),
            encode_ms: ms(encode),
            total_ms: ms(total),
        }),
        model: Some(model_ref(model)),
        warnings: crown.warnings,
        predicted_points: pp,
        predicted_normals: pn,
        request_id: req.request_id,
        adaptation: crown
            .adaptation
            .as_ref()
            .map(|a| adaptation_of(a, &crown.frame)),
        detected_margin: detected_margin_of(&case.margin, &case.margin_source),
    })
}

/// The response's `detected_margin` (`None` when the margin was given).
fn detected_margin_of(margin: &[[f64; 3]], source: &MarginSource) -> Option<proto::DetectedMargin> {
    let MarginSource::Detected {
        confidence,
        axis,
        reason,
    } = source
    else {
        return None;
    };
    Some(proto::DetectedMargin {
        margin_line: margin
            .iter()
            .map(|p| proto::Point3 {
                x: p[0] as f32,
                y: p[1] as f32,
                z: p[2] as f32,
            })
            .collect(),
        axis: Some(proto::Point3 {
            x: axis[0] as f32,
            y: axis[1] as f32,
            z: axis[2] as f32,
        }),
        confidence: *confidence,
        reason: reason.clone().unwrap_or_default(),
    })
}

/// Maps a margin-detection error to a status: FAILED_PRECONDITION when the die holds no margin
/// loop (too flat, no crest around its axis), INVALID_ARGUMENT when the die itself is unusable
/// (invalid, a point cloud, too few or too many triangles, not a single tooth in mm).
pub(crate) fn margin_status(context: &str, e: &MarginError) -> Status {
    match e {
        MarginError::DieTooSmall { .. } | MarginError::NoCrest { .. } => {
            Status::failed_precondition(format!("{context}: {e}"))
        }
        _ => Status::invalid_argument(format!("{context}: {e}")),
    }
}

/// Runs one DetectMargin request (blocking; call from `spawn_blocking`).
pub(crate) fn detect(
    state: &AppState,
    req: proto::DetectMarginRequest,
) -> Result<proto::DetectMarginResponse, Status> {
    let started = Instant::now();
    let limits = ReadLimits {
        max_vertices: state.config.max_mesh_vertices as u64,
        max_faces: state.config.max_mesh_faces as u64,
        max_bytes: state.config.max_message_bytes as u64,
    };
    if req.request_id.len() > 128 {
        return Err(Status::invalid_argument(
            "field `request_id`: is longer than 128 bytes",
        ));
    }
    let fdi = req.tooth_fdi;
    if fdi != 0 && !((11..=48).contains(&fdi) && (1..=8).contains(&(fdi % 10))) {
        return Err(Status::invalid_argument(format!(
            "field `tooth_fdi`: {fdi} is not an FDI tooth number 11–48 (or 0 = unknown)"
        )));
    }
    check_input_format("die", req.die.as_ref()).map_err(|e| status_of(&e))?;
    let die = decode("die", req.die, &limits).map_err(|e| status_of(&e))?;
    if die.faces.is_empty() {
        return Err(Status::invalid_argument(
            "field `die`: has no triangles (a point cloud); margin detection needs the die as a triangle mesh",
        ));
    }
    let d = crownsmith_margin::detect_margin(
        &die,
        u8::try_from(fdi).ok().filter(|&f| f != 0),
        &crownsmith_margin::DetectOptions::default(),
    )
    .map_err(|e| margin_status("field `die`: no margin line detected", &e))?;
    let margin = detected_margin_of(
        &d.points,
        &MarginSource::Detected {
            confidence: d.confidence,
            axis: d.axis,
            reason: d.reason,
        },
    );
    Ok(proto::DetectMarginResponse {
        margin,
        request_id: req.request_id,
        detect_ms: ms(started.elapsed()),
    })
}

fn contact_of(c: &crownsmith_pipeline::adapt::ContactChange) -> proto::ContactChange {
    proto::ContactChange {
        before_mm: c.before_mm,
        after_mm: c.after_mm,
        penetration_after_mm: c.penetration_after_mm,
        target_min_mm: c.target_mm[0],
        target_max_mm: c.target_mm[1],
        met: c.met,
        contact_area_mm2: c.contact_area_mm2,
        closest_height_mm: c.closest_height_mm,
    }
}

fn adaptation_of(a: &AdaptReport, frame: &Frame) -> proto::AdaptationReport {
    proto::AdaptationReport {
        occlusal: a.occlusal.as_ref().map(contact_of),
        occlusal_class: a.occlusal_class.map_or(0, |c| occlusal_class(c) as i32),
        proximal: a
            .proximal
            .iter()
            .map(|p| proto::ProximalChange {
                side: proximal_side(p.side) as i32,
                contact: Some(contact_of(&p.contact)),
                contact_class: proximal_class(p.class) as i32,
            })
            .collect(),
        max_displacement_mm: a.max_displacement_mm,
        moved_area_mm2: a.moved_area_mm2,
        min_thickness_required_mm: a.min_thickness_required_mm,
        min_thickness_moved_mm: a.min_thickness_moved_mm,
        min_thickness_location: a.min_thickness_location_model_mm.map(|p| {
            let q = frame.local_mm_to_scanner(p);
            proto::Point3 {
                x: q[0] as f32,
                y: q[1] as f32,
                z: q[2] as f32,
            }
        }),
        thickness_limited_vertices: a.thickness_limited_vertices as u32,
        thin_vertices: a.thin_vertices as u32,
        height_scale: a.height_scale,
        policy: match a.policy {
            ConflictPolicy::KeepThickness => proto::ConflictPolicy::KeepThickness,
            ConflictPolicy::KeepContact => proto::ConflictPolicy::KeepContact,
        } as i32,
        conflicts: a.conflicts.clone(),
    }
}

fn occlusal_class(c: crownsmith_metrics::OcclusalClass) -> proto::OcclusalClass {
    use crownsmith_metrics::OcclusalClass as O;
    match c {
        O::NoContact => proto::OcclusalClass::NoContact,
        O::Planned => proto::OcclusalClass::Planned,
        O::LightPremature => proto::OcclusalClass::LightPremature,
        O::HeavyPremature => proto::OcclusalClass::HeavyPremature,
    }
}

fn proximal_class(c: crownsmith_metrics::ProximalClass) -> proto::ProximalClass {
    use crownsmith_metrics::ProximalClass as P;
    match c {
        P::Open => proto::ProximalClass::Open,
        P::Optimal => proto::ProximalClass::Optimal,
        P::Heavy => proto::ProximalClass::Heavy,
    }
}

fn proximal_side(s: Side) -> proto::ProximalSide {
    match s {
        Side::NegativeX => proto::ProximalSide::NegativeX,
        Side::PositiveX => proto::ProximalSide::PositiveX,
    }
}
