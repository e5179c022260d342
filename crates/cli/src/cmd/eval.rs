//! `crownsmith eval`: generate every case that has a `crown_gt` and compare with it, with the
//! measures of `models-spec/metrics-v1.md`: Chamfer / F-score on outer-surface samples, margin
//! fit, the tooth-frame anatomy (widths, height, cusp-scale relief) of crown and GT, occlusal
//! penetration.

use std::path::PathBuf;

use anyhow::Context;
use crownsmith_mesh::{ReadLimits, TriMesh};
use crownsmith_metrics::{
    Anatomy, AnatomyParams, DistanceStats, ToothFrame, anatomy, masked_vertices, outer_face_mask,
};
use crownsmith_pipeline::context::resample_closed_polyline;
use crownsmith_pipeline::{Options, compare_to_gt, load_case};
use rayon::prelude::*;
use serde::Serialize;

use super::common::{ModelArgs, SurfaceArgs, case_dirs, emit, outln, write_json};

/// Options of `crownsmith eval`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  crownsmith eval --cases tests/data --json eval.json")]
pub struct Args {
    /// A case folder or a folder of case folders; cases without crown_gt are skipped.
    #[arg(long, value_name = "DIR")]
    pub cases: PathBuf,
    /// Also write the per-case rows and the means as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Cases in parallel.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Seed of the surface sampling used for Chamfer / F-score.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub surface: SurfaceArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Crown − GT anatomy in the tooth frame (`models-spec/metrics-v1.md` §6–7), mm.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AnatomyPair {
    /// The generated crown's outer surface.
    crown: Anatomy,
    /// The GT crown's outer surface.
    gt: Anatomy,
    /// Crown − GT mesio-distal width.
    d_md_mm: f64,
    /// Crown − GT bucco-lingual width.
    d_bl_mm: f64,
    /// Crown − GT occlusal height.
    d_height_mm: f64,
    /// Crown relief RMS / GT relief RMS (`None` when either is undefined).
    relief_ratio: Option<f64>,
}

/// One evaluated case (mm); the definitions are `models-spec/metrics-v1.md`.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    case: String,
    fdi: u32,
    cd_l1_mm: f64,
    cd_l2_mm2: f64,
    f_score_0_1: f64,
    f_score_0_3: f64,
    margin_fit: Option<DistanceStats>,
    anatomy: Option<AnatomyPair>,
    occlusal_min_sd_mm: Option<f64>,
    penetration_depth_mm: Option<f64>,
    penetration: Option<bool>,
    watertight: bool,
    total_ms: f64,
    warnings: Vec<String>,
}

/// The faces of `mesh` on its outer surface (spec §6: not facing the die within 1 mm).
fn outer_only(mesh: &TriMesh, die: &[[f32; 3]]) -> TriMesh {
    let mask = outer_face_mask(mesh, die, anatomy::defaults::INTAGLIO_NEAR_MM);
    TriMesh {
        positions: mesh.positions.clone(),
        faces: mesh
            .faces
            .iter()
            .zip(&mask)
            .filter(|(_, m)| **m)
            .map(|(f, _)| *f)
            .collect(),
    }
}

fn anatomy_of(
    mesh: &TriMesh,
    die: &[[f32; 3]],
    frame: &ToothFrame,
    margin: &[[f64; 3]],
) -> Option<Anatomy> {
    let pts: Vec<[f64; 3]> = if mesh.faces.is_empty() {
        mesh.positions.iter().map(|p| p.map(f64::from)).collect()
    } else {
        masked_vertices(
            mesh,
            &outer_face_mask(mesh, die, anatomy::defaults::INTAGLIO_NEAR_MM),
        )
    };
    let pts: Vec<[f64; 3]> = pts.iter().map(|p| frame.to_tooth(*p)).collect();
    anatomy(&pts, margin, &AnatomyParams::default()).ok()
}

fn evaluate_case(
    d: &std::path::Path,
    args: &Args,
    pipeline: &crownsmith_pipeline::Pipeline,
) -> anyhow::Result<Option<Row>> {
    let case = load_case(d, &ReadLimits::default())?;
    let Some(gt) = case.crown_gt.clone() else {
        return Ok(None);
    };
    let crown = pipeline
        .generate(
            &case,
            &Options {
                dpsr_resolution: args.surface.res,
                dpsr_sigma: args.surface.sigma,
                mesh_step: args.surface.mesh_step,
                ..Options::default()
            },
        )
        .with_context(|| format!("case {}", d.display()))?;
    let mut warnings = Vec::new();
    let die = &case.die.positions;
    let m = compare_to_gt(
        &outer_only(&crown.mesh, die),
        &outer_only(&gt, die),
        args.seed,
    )?;
    let f = &crown.frame;
    let anat = match ToothFrame::from_model_frame(f.origin, f.rotation, case.tooth_fdi) {
        Ok(tf) => {
            let margin: Vec<[f64; 3]> = resample_closed_polyline(&case.margin, 128)
                .map_err(|e| anyhow::anyhow!("case {}: margin_line: {e}", d.display()))?
                .iter()
                .map(|p| tf.to_tooth(*p))
                .collect();
            let c = anatomy_of(&crown.mesh, die, &tf, &margin);
            let g = anatomy_of(&gt, die, &tf, &margin);
            c.zip(g).map(|(crown, gt)| AnatomyPair {
                crown,
                gt,
                d_md_mm: crown.md_width_mm - gt.md_width_mm,
                d_bl_mm: crown.bl_width_mm - gt.bl_width_mm,
                d_height_mm: crown.occlusal_height_mm - gt.occlusal_height_mm,
                relief_ratio: crown
                    .relief_rms_mm
                    .zip(gt.relief_rms_mm)
                    .filter(|(_, g)| *g > 0.0)
                    .map(|(c, g)| c / g),
            })
        }
        Err(e) => {
            warnings.push(format!(
                "{e}: anatomy measures skipped (case.json tooth_fdi)"
            ));
            None
        }
    };
    let qa = crown.qa.as_ref();
    Ok(Some(Row {
        case: d
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        fdi: case.tooth_fdi,
        cd_l1_mm: m.chamfer.l1,
        cd_l2_mm2: m.chamfer.l2,
        f_score_0_1: m.f_score_0_1,
        f_score_0_3: m.f_score_0_3,
        margin_fit: qa.and_then(|q| q.margin_fit),
        anatomy: anat,
        occlusal_min_sd_mm: qa
            .and_then(|q| q.occlusal)
            .map(|o| o.min_signed_distance_mm),
        penetration_depth_mm: qa.and_then(|q| q.occlusal).map(|o| o.penetration_depth_mm),
        penetration: qa.and_then(|q| q.occlusal).map(|o| o.penetration),
        watertight: qa.is_some_and(|q| q.mesh.watertight),
        total_ms: crown.timings.total().as_secs_f64() * 1e3,
        warnings: crown.warnings.iter().cloned().chain(warnings).collect(),
    }))
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let dirs = case_dirs(&args.cases)?;
    let pipeline = args.model.pipeline(args.jobs.max(1))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs.max(1))
        .build()?;
    let rows: Vec<anyhow::Result<Option<Row>>> = pool.install(|| {
        dirs.par_iter()
            .map(|d| evaluate_case(d, args, &pipeline))
            .collect()
    });
    let mut ok = Vec::new();
    for r in rows {
        match r {
            Ok(Some(row)) => ok.push(row),
            Ok(None) => {}
            Err(e) => eprintln!("error: {e:#}"),
        }
    }
    if ok.is_empty() {
        anyhow::bail!(
            "no case with a crown_gt was evaluated under {}",
            args.cases.display()
        );
    }
    let (out, means) = table(&ok);
    if let Some(p) = &args.json {
        write_json(
            p,
            &serde_json::json!({ "spec": "metrics-v1", "rows": ok, "mean": means }),
        )?;
    }
    emit(&out)
}

/// The summary table (one row per case, then the means) and the means as JSON.
fn table(ok: &[Row]) -> (String, serde_json::Value) {
    let mut out = String::new();
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    outln!(
        out,
        "{:<22} {:>3} {:>8} {:>9} {:>6} {:>6} {:>7} {:>7} {:>6} {:>6} {:>6} {:>11} {:>8} {:>6} {:>5} {:>7}",
        "case",
        "fdi",
        "CD-L1mm",
        "CD-L2mm²",
        "F@0.1",
        "F@0.3",
        "margμ",
        "marg↑",
        "ΔMD",
        "ΔBL",
        "ΔH",
        "relief c/gt",
        "occl min",
        "pen",
        "tight",
        "ms"
    );
    for r in ok {
        let a = r.anatomy.as_ref();
        let relief = a.map_or("-".to_string(), |a| {
            format!("{}/{}", opt(a.crown.relief_rms_mm), opt(a.gt.relief_rms_mm))
        });
        outln!(
            out,
            "{:<22} {:>3} {:>8.4} {:>9.4} {:>6.3} {:>6.3} {:>7} {:>7} {:>6} {:>6} {:>6} {:>11} {:>8} {:>6} {:>5} {:>7.0}",
            r.case,
            r.fdi,
            r.cd_l1_mm,
            r.cd_l2_mm2,
            r.f_score_0_1,
            r.f_score_0_3,
            opt(r.margin_fit.map(|m| m.mean)),
            opt(r.margin_fit.map(|m| m.max)),
            opt(a.map(|a| a.d_md_mm)),
            opt(a.map(|a| a.d_bl_mm)),
            opt(a.map(|a| a.d_height_mm)),
            relief,
            opt(r.occlusal_min_sd_mm),
            opt(r.penetration_depth_mm),
            r.watertight,
            r.total_ms
        );
    }
    let means = means_of(ok.iter());
    mean_line(&mut out, "mean", &means, ok.len());
    let mut groups = serde_json::Map::new();
    for g in GROUPS {
        let sel: Vec<&Row> = ok.iter().filter(|r| fdi_group(r.fdi) == Some(g)).collect();
        if !sel.is_empty() {
            let m = means_of(sel.iter().copied());
            mean_line(&mut out, &format!("  {g}"), &m, sel.len());
            groups.insert(g.to_string(), m);
        }
    }
    let mut means = means;
    means["groups"] = serde_json::Value::Object(groups);
    (out, means)
}

/// Tooth groups of the per-group means, in print order.
const GROUPS: [&str; 4] = ["incisors", "canines", "premolars", "molars"];

/// The group of an FDI number by its position digit (1–2 incisors, 3 canines, 4–5 premolars,
/// 6–8 molars); `None` for a position outside 1–8.
fn fdi_group(fdi: u32) -> Option<&'static str> {
    match fdi % 10 {
        1 | 2 => Some(GROUPS[0]),
        3 => Some(GROUPS[1]),
        4 | 5 => Some(GROUPS[2]),
        6..=8 => Some(GROUPS[3]),
        _ => None,
    }
}

/// The means over `rows` (mm; shares in 0–1) as JSON, `null` where no row has the value.
fn means_of<'a>(rows: impl Iterator<Item = &'a Row> + Clone) -> serde_json::Value {
    let n = rows.clone().count() as f64;
    let mean = |f: &dyn Fn(&Row) -> f64| rows.clone().map(f).sum::<f64>() / n;
    let mean_opt = |f: &dyn Fn(&Row) -> Option<f64>| {
        let v: Vec<f64> = rows.clone().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    serde_json::json!({
        "cases": rows.clone().count(),
        "cd_l1_mm": mean(&|r| r.cd_l1_mm),
        "cd_l2_mm2": mean(&|r| r.cd_l2_mm2),
        "f_score_0_1": mean(&|r| r.f_score_0_1),
        "f_score_0_3": mean(&|r| r.f_score_0_3),
        "margin_mean_mm": mean_opt(&|r| r.margin_fit.map(|m| m.mean)),
        "margin_max_mm": mean_opt(&|r| r.margin_fit.map(|m| m.max)),
        "abs_d_md_mm": mean_opt(&|r| r.anatomy.map(|a| a.d_md_mm.abs())),
        "abs_d_bl_mm": mean_opt(&|r| r.anatomy.map(|a| a.d_bl_mm.abs())),
        "abs_d_height_mm": mean_opt(&|r| r.anatomy.map(|a| a.d_height_mm.abs())),
        "relief_rms_mm": mean_opt(&|r| r.anatomy.and_then(|a| a.crown.relief_rms_mm)),
        "gt_relief_rms_mm": mean_opt(&|r| r.anatomy.and_then(|a| a.gt.relief_rms_mm)),
        "relief_ratio": mean_opt(&|r| r.anatomy.and_then(|a| a.relief_ratio)),
        "penetration_share": mean_opt(&|r| r.penetration.map(|p| f64::from(u8::from(p)))),
        "penetration_depth_mm": mean_opt(&|r| r.penetration_depth_mm),
        "watertight_share": mean(&|r| f64::from(u8::from(r.watertight))),
    })
}

/// One line of means under the per-case columns.
fn mean_line(out: &mut String, label: &str, means: &serde_json::Value, cases: usize) {
    let f = |k: &str| {
        means[k]
            .as_f64()
            .map_or("-".to_string(), |x| format!("{x:.3}"))
    };
    outln!(
        out,
        "{:<22} {:>3} {:>8} {:>9} {:>6} {:>6} {:>7} {:>7} {:>6} {:>6} {:>6} {:>11} {:>8} {:>6}   ({} cases; Δ columns: mean |Δ|)",
        label,
        "",
        f("cd_l1_mm"),
        f("cd_l2_mm2"),
        f("f_score_0_1"),
        f("f_score_0_3"),
        f("margin_mean_mm"),
        f("margin_max_mm"),
        f("abs_d_md_mm"),
        f("abs_d_bl_mm"),
        f("abs_d_height_mm"),
        format!("{}/{}", f("relief_rms_mm"), f("gt_relief_rms_mm")),
        "",
        f("penetration_depth_mm"),
        cases
    );
}

#[cfg(test)]
mod tests {
    use super::fdi_group;

    #[test]
    fn groups_follow_the_position_digit() {
        let got: Vec<Option<&str>> = [11, 22, 13, 34, 45, 16, 27, 38, 19, 40]
            .into_iter()
            .map(fdi_group)
            .collect();
        assert_eq!(
            got,
            [
                Some("incisors"),
                Some("incisors"),
                Some("canines"),
                Some("premolars"),
                Some("premolars"),
                Some("molars"),
                Some("molars"),
                Some("molars"),
                None,
                None
            ]
        );
    }
}
