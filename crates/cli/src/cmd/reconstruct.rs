//! `crownsmith reconstruct`: oriented points → mesh (DPSR + marching cubes), with step timings.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use crownsmith_dpsr::{Dpsr, UnitCube, reconstruct_mm};
use crownsmith_mesh::io::{read_point_cloud, write_mesh};
use crownsmith_mesh::topology::MeshReport;
use crownsmith_mesh::{Aabb, ReadLimits};

/// Options of `crownsmith reconstruct`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  crownsmith reconstruct --points crown_points.ply --res 128 --sigma 2 -o crown.stl"
)]
pub struct Args {
    /// Oriented points: a PLY file with `x y z nx ny nz` vertex properties (mm).
    #[arg(long, value_name = "IN.ply")]
    pub points: PathBuf,
    /// Output mesh; the format follows the extension (.stl binary, .ply binary, .obj).
    #[arg(short = 'o', long, value_name = "OUT.{stl,ply,obj}")]
    pub output: PathBuf,
    /// DPSR grid resolution (even, 64–384 in practice; memory ≈ 400 MB at 256).
    #[arg(long, default_value_t = 128)]
    pub res: usize,
    /// Gaussian smoothing σ in SAP units (2 for predicted points, 0 for dense clean samples).
    #[arg(long, default_value_t = 2.0)]
    pub sigma: f64,
    /// Marching cubes on every N-th grid node, vertices snapped onto the full grid's surface
    /// (1–4; 1 = every node).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub mesh_step: usize,
    /// Side of the reconstruction cube, mm (default: 1.25 × the largest extent of the points).
    #[arg(long, value_name = "MM")]
    pub cube: Option<f64>,
    /// Maximum number of points read from the file.
    #[arg(long, default_value_t = 5_000_000)]
    pub max_points: u64,
}

/// Run the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let limits = ReadLimits {
        max_vertices: args.max_points,
        ..ReadLimits::default()
    };
    let cloud = read_point_cloud(&args.points, &limits)?;
    let Some(normals) = cloud.normals.as_ref() else {
        bail!(
            "{}: the file has no normals (vertex properties nx, ny, nz); reconstruct needs oriented points — \
             estimate normals first or export them with the points",
            args.points.display()
        );
    };
    if normals.iter().all(|n| *n == [0.0; 3]) {
        bail!(
            "{}: every normal is zero; reconstruct needs oriented points",
            args.points.display()
        );
    }
    let read_time = t0.elapsed();
    let bbox = Aabb::from_points(&cloud.positions).context("no points")?;
    let extent = bbox.extent().into_iter().fold(0.0, f64::max);
    let side = args.cube.unwrap_or(1.25 * extent.max(1e-3));
    if side <= extent {
        bail!(
            "--cube {side} mm is smaller than the extent of the points ({extent:.3} mm); use a cube of at least {:.3} mm",
            extent * 1.1
        );
    }
    let cube = UnitCube {
        center: bbox.center(),
        side,
    };
    let dpsr = Dpsr::new(args.res, args.sigma)?;
    let (mut mesh, kept, t, mc_time) =
        reconstruct_mm(&dpsr, &cube, &cloud.positions, normals, args.mesh_step)?;
    if mesh.faces.is_empty() {
        bail!(
            "the reconstruction is empty: the points do not enclose a volume at this resolution (try a higher --res or a smaller --sigma)"
        );
    }
    let t1 = Instant::now();
    // Keep the outward orientation explicit even for inverted input normals.
    let report = MeshReport::of(&mesh);
    if report.signed_volume < 0.0 {
        mesh.flip();
    }
    write_mesh(&args.output, &mesh)?;
    let write_time = t1.elapsed();
    let report = MeshReport::of(&mesh);
    // Write the summary through a handle, so that a closed pipe (`| head`) is not a panic.
    let summary = || -> std::io::Result<()> {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "points        {} read, {} inside the {:.2} mm cube",
            cloud.len(),
            kept,
            side
        )?;
        writeln!(out, "read          {:>8.1} ms", ms(read_time))?;
        writeln!(out, "rasterize     {:>8.1} ms", ms(t.rasterize))?;
        writeln!(
            out,
            "forward FFT   {:>8.1} ms  (3 transforms + divergence)",
            ms(t.forward_fft)
        )?;
        writeln!(
            out,
            "inverse FFT   {:>8.1} ms  (Poisson filter + 1 transform)",
            ms(t.inverse_fft)
        )?;
        writeln!(out, "normalize     {:>8.1} ms", ms(t.normalize))?;
        writeln!(out, "march cubes   {:>8.1} ms", ms(mc_time))?;
        writeln!(out, "write         {:>8.1} ms", ms(write_time))?;
        writeln!(out, "total         {:>8.1} ms", ms(t0.elapsed()))?;
        writeln!(
            out,
            "mesh          {} vertices, {} triangles, watertight {}, components {}, volume {:.2} mm³ -> {}",
            report.vertices,
            report.faces,
            report.watertight,
            report.components,
            report.signed_volume,
            args.output.display()
        )?;
        Ok(())
    };
    match summary() {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
