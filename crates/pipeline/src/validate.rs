//! Stage 1, validate: inputs in millimetres, finite, within limits, margin closed; decoding of
//! mesh bytes with the read limits checked before allocation. Every error names its field.

use crownsmith_mesh::{MeshFormat, ReadLimits, TriMesh, io};

use crate::linalg::dist2;
use crate::{Case, PipelineError};

/// Plausible size of an arch scan (largest bounding-box side), mm; outside it the scan is taken
/// as not being in millimetres (a metre-scaled arch is 0.05 across, an inch-scaled one ~2).
pub const ARCH_EXTENT_MM: (f64, f64) = (5.0, 300.0);
/// Plausible size of a die or crown, mm.
pub const TOOTH_EXTENT_MM: (f64, f64) = (1.0, 300.0);
/// Fewest margin-line points.
pub const MIN_MARGIN_POINTS: usize = 16;
/// The closing segment of the margin longer than this × the median of the others = not closed.
pub const MAX_CLOSING_SEGMENT_RATIO: f64 = 5.0;

/// Decodes mesh file bytes for the request field `field`. A declared `format` is honoured: when
/// the content is recognisably another format the request is refused (a client that says STL
/// and sends PLY has mixed up its files); when the content has no signature the declared
/// format is used. `None` = detect from the content.
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming `field`: declared format contradicted by the content,
/// unknown format, truncated, over the limits (checked from the header before allocating),
/// non-finite coordinates, bad indices, empty.
pub fn decode_mesh(
    field: &str,
    bytes: &[u8],
    format: Option<MeshFormat>,
    limits: &ReadLimits,
) -> Result<TriMesh, PipelineError> {
    if let (Some(declared), Some(found)) = (format, MeshFormat::sniff(bytes)) {
        // PLY ascii/binary is decided by its header, so both PLY values match any PLY.
        let same = declared == found
            || matches!(
                (declared, found),
                (
                    MeshFormat::PlyAscii | MeshFormat::PlyBinary,
                    MeshFormat::PlyAscii | MeshFormat::PlyBinary
                )
            );
        if !same {
            return Err(PipelineError::invalid(
                field,
                format!(
                    "the request declares {declared:?} but the content is {found:?}; send the matching format value, or 0 to detect it"
                ),
            ));
        }
    }
    let data = io::read_bytes(bytes, format, field, limits).map_err(|e| mesh_error(field, e))?;
    Ok(data.into_mesh())
}

/// Builds a mesh from packed arrays (`3·V` coordinates, `3·F` indices) for the field `field`.
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming `field` when a length is not a multiple of 3, the
/// counts exceed `limits`, a coordinate is non-finite or an index is out of range.
pub fn packed_mesh(
    field: &str,
    positions: &[f32],
    faces: &[u32],
    limits: &ReadLimits,
) -> Result<TriMesh, PipelineError> {
    if positions.len() % 3 != 0 || faces.len() % 3 != 0 {
        return Err(PipelineError::invalid(
            field,
            format!(
                "packed arrays must hold whole triples: positions has {} values, faces {}",
                positions.len(),
                faces.len()
            ),
        ));
    }
    let (nv, nf) = ((positions.len() / 3) as u64, (faces.len() / 3) as u64);
    if nv > limits.max_vertices || nf > limits.max_faces {
        return Err(PipelineError::invalid(
            field,
            format!(
                "{nv} vertices / {nf} faces exceed the limits of {} / {}; decimate the mesh",
                limits.max_vertices, limits.max_faces
            ),
        ));
    }
    let pos: Vec<[f32; 3]> = positions
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let fcs: Vec<[u32; 3]> = faces.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let mesh = TriMesh {
        positions: pos,
        faces: fcs,
    };
    mesh.validate(field).map_err(|e| mesh_error(field, e))?;
    Ok(mesh)
}

fn mesh_error(field: &str, e: crownsmith_mesh::MeshError) -> PipelineError {
    let msg = e.to_string();
    // MeshError messages start with the source name (= the field); don't repeat it.
    let reason = msg
        .strip_prefix(&format!("{field}: "))
        .map(str::to_string)
        .unwrap_or(msg);
    PipelineError::invalid(field, reason)
}

fn check_mesh(field: &str, mesh: &TriMesh, extent: (f64, f64)) -> Result<(), PipelineError> {
    if mesh.positions.is_empty() {
        return Err(PipelineError::invalid(
            field,
            "the mesh is empty (no vertices); send a non-empty mesh",
        ));
    }
    mesh.validate(field).map_err(|e| mesh_error(field, e))?;
    let Some(b) = mesh.aabb() else {
        return Err(PipelineError::invalid(field, "the mesh has no extent"));
    };
    let ext = b.extent();
    let size = ext[0].max(ext[1]).max(ext[2]);
    if !(extent.0..=extent.1).contains(&size) {
        return Err(PipelineError::invalid(
            field,
            format!(
                "size {size:.4} across (largest bounding-box side) is outside {}–{} mm, so it is not in millimetres; convert it to mm (e.g. ×1000 for metres)",
                extent.0, extent.1
            ),
        ));
    }
    Ok(())
}

/// Checks the margin line (`#N × 3`, mm): ≥ 16 points, finite, closed (closing segment ≤ 5 ×
/// the median segment), not degenerate.
///
/// # Errors
/// [`PipelineError::InvalidInput`] naming `margin_line`.
pub fn check_margin(margin: &[[f64; 3]]) -> Result<(), PipelineError> {
    let field = "margin_line";
    if margin.len() < MIN_MARGIN_POINTS {
        return Err(PipelineError::invalid(
            field,
            format!(
                "has {} points, at least {MIN_MARGIN_POINTS} are needed (an ordered, closed polyline around the preparation)",
                margin.len()
            ),
        ));
    }
    if let Some(i) = margin.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(PipelineError::invalid(
            field,
            format!("point {i} has a non-finite coordinate"),
        ));
    }
    let n = margin.len();
    let seg: Vec<f64> = (0..n)
        .map(|i| dist2(margin[(i + 1) % n], margin[i]).sqrt())
        .collect();
    let mut others: Vec<f64> = seg[..n - 1].to_vec();
    others.sort_by(f64::total_cmp);
    let m = others.len();
    let median = if m % 2 == 1 {
        others[m / 2]
    } else {
        0.5 * (others[m / 2 - 1] + others[m / 2])
    };
    let length: f64 = seg.iter().sum();
    if length.is_nan() || length <= 0.0 {
        return Err(PipelineError::invalid(
            field,
            "all points coincide (zero length)",
        ));
    }
    let closing = seg[n - 1];
    if closing > MAX_CLOSING_SEGMENT_RATIO * median {
        return Err(PipelineError::invalid(
            field,
            format!(
                "not closed: closing segment {closing:.3} mm is more than {MAX_CLOSING_SEGMENT_RATIO}× the median segment {median:.3} mm; send the whole loop around the preparation"
            ),
        ));
    }
    let lo = margin.iter().fold([f64::INFINITY; 3], |a, p| {
        [a[0].min(p[0]), a[1].min(p[1]), a[2].min(p[2])]
    });
    let hi = margin.iter().fold([f64::NEG_INFINITY; 3], |a, p| {
        [a[0].max(p[0]), a[1].max(p[1]), a[2].max(p[2])]
    });
    let size = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    if !(1.0..=60.0).contains(&size) {
        return Err(PipelineError::invalid(
            field,
            format!(
                "size {size:.4} across is outside 1–60 mm, so it is not a margin line in millimetres"
            ),
        ));
    }
    Ok(())
}

/// Stage 1: checks a whole case (see [`validate_case_with`]; warnings are dropped).
///
/// # Errors
/// The first problem found, naming its field (`master_arch`, `antagonist_arch`, `die`,
/// `margin_line`, `tooth_fdi`).
pub fn validate_case(case: &Case) -> Result<(), PipelineError> {
    validate_case_with(case, &crate::Options::default()).map(|_| ())
}

/// Stage 1: checks a whole case — each mesh and the margin on their own, then whether they
/// make a plausible crown case together ([`crate::plausibility`]); stops early when
/// `options` is cancelled or past its deadline.
///
/// Returns the warnings for the user (findings that do not stop the run).
///
/// # Errors
/// The first problem found, naming its field (`master_arch`, `antagonist_arch`, `die`,
/// `margin_line`, `tooth_fdi`), or [`PipelineError::Cancelled`] /
/// [`PipelineError::DeadlineExceeded`].
pub fn validate_case_with(
    case: &Case,
    options: &crate::Options,
) -> Result<Vec<String>, PipelineError> {
    check_mesh("master_arch", &case.master, ARCH_EXTENT_MM)?;
    options.check("validate")?;
    check_mesh("antagonist_arch", &case.antagonist, ARCH_EXTENT_MM)?;
    options.check("validate")?;
    check_mesh("die", &case.die, TOOTH_EXTENT_MM)?;
    check_margin(&case.margin)?;
    let fdi = case.tooth_fdi;
    if fdi != 0 && !((11..=48).contains(&fdi) && (1..=8).contains(&(fdi % 10))) {
        return Err(PipelineError::invalid(
            "tooth_fdi",
            format!("{fdi} is not an FDI tooth number 11–48 (or 0 = unknown)"),
        ));
    }
    options.check("validate")?;
    crate::plausibility::check_case(case, options)
}
