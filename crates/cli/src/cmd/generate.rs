//! `crownsmith generate`: one case → crown mesh + JSON report.

use std::path::PathBuf;

use anyhow::{Context, bail};
use crownsmith_mesh::ReadLimits;
use crownsmith_mesh::io::{read_path, write_mesh, write_point_cloud};
use crownsmith_pipeline::{Case, MarginSource, Options, case::read_margin, load_case};

use super::common::{
    CaseReport, FinishArgs, MarginReport, ModelArgs, ModelId, SurfaceArgs, timings_json, write_json,
};

/// Options of `crownsmith generate`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  crownsmith generate --case tests/data/sample_case -o crown.stl\n  crownsmith generate --master m.ply --antagonist a.ply --die d.ply --margin margin.xyz --tooth 36 -o crown.ply"
)]
pub struct Args {
    /// A case folder (case.json + meshes + margin line; see CASE_FORMAT.md). Without a
    /// "margin_line" entry in case.json the margin is detected on the die (see `crownsmith margin`).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["master", "antagonist", "die", "margin"])]
    pub case: Option<PathBuf>,
    /// Master arch mesh (.ply/.stl/.obj, mm), instead of --case.
    #[arg(long, value_name = "FILE", requires_all = ["antagonist", "die"])]
    pub master: Option<PathBuf>,
    /// Antagonist arch mesh, instead of --case.
    #[arg(long, value_name = "FILE")]
    pub antagonist: Option<PathBuf>,
    /// Die mesh, instead of --case.
    #[arg(long, value_name = "FILE")]
    pub die: Option<PathBuf>,
    /// Margin line (.xyz: one "x y z" per line, mm), with explicit files; without it the margin
    /// is detected on the die (the report says so, with its confidence; below 0.7 a warning).
    #[arg(long, value_name = "FILE")]
    pub margin: Option<PathBuf>,
    /// FDI tooth number (11–48; 0 = unknown), with explicit files.
    #[arg(long, default_value_t = 0)]
    pub tooth: u32,
    /// Output crown; the format follows the extension (.stl binary, .ply, .obj).
    #[arg(short = 'o', long, value_name = "OUT.{stl,ply,obj}")]
    pub output: PathBuf,
    /// The JSON report [default: OUT with extension .report.json].
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Also write a PNG render of the crown in its context (buccal view).
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
    /// Also write a PNG of the crown's mesio-distal cross-section over the die.
    #[arg(long, value_name = "FILE.png")]
    pub section_png: Option<PathBuf>,
    /// Also write the occlusal contact map (crown seen from the antagonist, coloured by
    /// clearance: red < 0, orange 0–0.02, yellow ≤ 0.1, green ≤ 0.3, blue ≤ 0.5 mm).
    #[arg(long, value_name = "FILE.png")]
    pub contact_png: Option<PathBuf>,
    /// Also write the model's predicted oriented points (PLY, mm, case frame).
    #[arg(long, value_name = "FILE.ply")]
    pub points: Option<PathBuf>,
    #[command(flatten)]
    pub surface: SurfaceArgs,
    #[command(flatten)]
    pub finish: FinishArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

fn read_case(args: &Args) -> anyhow::Result<Case> {
    let limits = ReadLimits::default();
    if let Some(dir) = &args.case {
        return Ok(load_case(dir, &limits)?);
    }
    let (Some(m), Some(a), Some(d)) = (&args.master, &args.antagonist, &args.die) else {
        bail!(
            "give --case DIR, or all of --master, --antagonist and --die (and --margin, else the margin is detected on the die)"
        );
    };
    let mesh = |p: &PathBuf| -> anyhow::Result<_> { Ok(read_path(p, &limits)?.into_mesh()) };
    let mut case = Case {
        case_id: args
            .output
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
        tooth_fdi: args.tooth,
        master: mesh(m)?,
        antagonist: mesh(a)?,
        die: mesh(d)?,
        margin: Vec::new(),
        margin_source: MarginSource::Given,
        crown_gt: None,
    };
    match &args.margin {
        Some(l) => case.margin = read_margin(l)?,
        None => case.detect_margin().with_context(|| {
            format!(
                "no --margin given and the margin could not be detected on {}; give --margin FILE.xyz",
                d.display()
            )
        })?,
    }
    Ok(case)
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let case = read_case(args)?;
    let pipeline = args.model.pipeline(1)?;
    let crown = pipeline
        .generate(
            &case,
            &Options {
                dpsr_resolution: args.surface.res,
                dpsr_sigma: args.surface.sigma,
                mesh_step: args.surface.mesh_step,
                finish: args.finish.options().0,
                qa: args.finish.options().1,
                adapt: args.finish.options().2,
                return_point_cloud: args.points.is_some(),
                ..Options::default()
            },
        )
        .with_context(|| format!("generating the crown of case {:?}", case.case_id))?;
    write_mesh(&args.output, &crown.mesh)
        .with_context(|| format!("writing {}", args.output.display()))?;
    if let Some(p) = &args.png {
        super::render::render_png(p, &case, &crown.mesh, &crown.frame)?;
    }
    if let Some(p) = &args.contact_png {
        super::render::render_contact_png(p, &case, &crown.mesh, &crown.frame)?;
    }
    if let Some(p) = &args.section_png {
        super::render::render_section_png(p, &case, &crown.mesh, &crown.frame)?;
    }
    if let (Some(p), Some(pc)) = (&args.points, &crown.predicted) {
        write_point_cloud(p, pc).with_context(|| format!("writing {}", p.display()))?;
    }
    let report_path = args
        .report
        .clone()
        .unwrap_or_else(|| args.output.with_extension("report.json"));
    let report = CaseReport {
        case: case.case_id.clone(),
        status: "ok".into(),
        error: None,
        model: ModelId::of(pipeline.model()),
        qa: crown.qa.clone(),
        adaptation: crown.adaptation.clone(),
        timings_ms: Some(timings_json(&crown)),
        warnings: crown.warnings.clone(),
        margin: Some(MarginReport::of(&crown.margin_source)),
        crown: args
            .output
            .file_name()
            .map(|n| n.to_string_lossy().into_owned()),
    };
    write_json(&report_path, &report)?;
    let total = crown.timings.total().as_secs_f64() * 1e3;
    if crown.margin_source != MarginSource::Given {
        eprintln!("{}", crown.margin_source.summary());
    }
    eprintln!(
        "crown: {} ({} triangles, {:.0} ms); report: {}",
        args.output.display(),
        crown.mesh.faces.len(),
        total,
        report_path.display()
    );
    if let Some(a) = &crown.adaptation {
        let contact = |c: &crownsmith_pipeline::adapt::ContactChange| {
            format!("{:+.3} → {:+.3} mm", c.before_mm, c.after_mm)
        };
        let occ = a.occlusal.as_ref().map_or("none".into(), contact);
        let prox: Vec<String> = a
            .proximal
            .iter()
            .map(|p| format!("{:?} {}", p.side, contact(&p.contact)))
            .collect();
        eprintln!(
            "adaptation: antagonist {occ}; neighbours {}; max move {:.3} mm over {:.1} mm²",
            if prox.is_empty() {
                "none".into()
            } else {
                prox.join(", ")
            },
            a.max_displacement_mm,
            a.moved_area_mm2
        );
    }
    for w in &crown.warnings {
        eprintln!("warning: {w}");
    }
    Ok(())
}
