//! `crownsmith model info`: the model's manifest, verified against its ONNX file.

use super::common::{ModelArgs, emit, outln};

/// `crownsmith model …`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: ModelCommand,
}

/// Model subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum ModelCommand {
    /// Load the model (checks sha256 and the I/O signature against the manifest) and describe it.
    Info(InfoArgs),
}

/// Options of `crownsmith model info`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  crownsmith model info --model models/default --json")]
pub struct InfoArgs {
    /// Print the whole manifest as JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let ModelCommand::Info(a) = &args.command;
    let m = a.model.load(1)?;
    let man = m.manifest();
    let mut out = String::new();
    if a.json {
        outln!(out, "{}", serde_json::to_string_pretty(man)?);
        return emit(&out);
    }
    outln!(out, "model      {} {}", man.name, man.version);
    outln!(out, "contract   {}", man.contract);
    outln!(out, "created    {}", man.created);
    outln!(
        out,
        "onnx       {} (opset {})",
        m.onnx_path().display(),
        man.onnx.opset
    );
    outln!(out, "sha256     {} (verified)", m.sha256());
    for t in m.inputs() {
        outln!(out, "input      {} {} {:?}", t.name, t.dtype, t.shape);
    }
    for t in m.outputs() {
        outln!(out, "output     {} {} {:?}", t.name, t.dtype, t.shape);
    }
    outln!(
        out,
        "frame      margin {} pts, antagonist k {}, scale {}/mm",
        man.frame.margin_points,
        man.frame.antagonist_nearest_k,
        man.frame.scale_per_mm
    );
    outln!(
        out,
        "context    crop {} mm, master {} + die {} + antagonist {} pts",
        man.context.crop_radius_mm,
        man.context.master_points,
        man.context.die_points,
        man.context.antagonist_points
    );
    outln!(
        out,
        "dpsr       cube {} mm at {:?} (model units), {}³, σ {}",
        man.dpsr.cube_side_mm,
        man.dpsr.cube_center_model,
        man.dpsr.resolution,
        man.dpsr.sigma
    );
    outln!(out, "runtime    {}", m.runtime_library().display());
    emit(&out)
}
