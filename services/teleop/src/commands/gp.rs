//! `teleop gp reconstruct`: contacts CSV → GP mesh (PLY), offline.

use std::{fs::File, io::BufWriter, time::Instant};

use anyhow::{Context as _, bail};
use teleop_shape::{
    Bounds3, ColourMap, GpConfig, GridSpec, ShapeEstimator, SpherePrior, VarianceMode, contacts_csv, ply,
};

use crate::cli::{GpCommand, GpReconstructArgs};

pub fn run(cmd: GpCommand) -> anyhow::Result<()> {
    match cmd {
        GpCommand::Reconstruct(args) => reconstruct(&args),
    }
}

/// Parses `n` comma-separated finite numbers.
pub fn parse_list(text: &str, n: usize, what: &str) -> anyhow::Result<Vec<f64>> {
    let values: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>().with_context(|| format!("{what}: '{s}' is not a number")))
        .collect::<Result<_, _>>()?;
    if values.len() != n {
        bail!("{what}: expected {n} comma-separated numbers, got {}", values.len());
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        bail!("{what}: {v} is not finite");
    }
    Ok(values)
}

/// Everything `reconstruct` needs, validated.
#[derive(Debug)]
pub struct Validated {
    pub config: GpConfig,
    pub prior: SpherePrior,
    pub grid: GridSpec,
}

pub fn validate(args: &GpReconstructArgs) -> anyhow::Result<Validated> {
    let c = parse_list(&args.prior_center, 3, "--prior-center")?;
    let prior = SpherePrior::new([c[0], c[1], c[2]], args.prior_radius).context("--prior-radius")?;
    let b = parse_list(&args.bounds, 6, "--bounds")?;
    let bounds = Bounds3::new([b[0], b[1], b[2]], [b[3], b[4], b[5]]).context("--bounds")?;
    let n = usize::try_from(args.grid)
        .map_err(|_| anyhow::anyhow!("--grid: grid must have at least 2 samples per axis, got {}", args.grid))?;
    let grid = GridSpec::new(bounds, n).context("--grid")?;
    let config = GpConfig {
        kernel_radius_m: args.kernel_radius.unwrap_or_else(|| bounds.diagonal_m()),
        noise_var: args.noise_var,
        ..GpConfig::default()
    };
    config.validate().context(if args.kernel_radius.is_some() {
        "--kernel-radius / --noise-var"
    } else {
        "--noise-var"
    })?;
    Ok(Validated { config, prior, grid })
}

fn reconstruct(args: &GpReconstructArgs) -> anyhow::Result<()> {
    let v = validate(args)?;
    let contacts = contacts_csv::read_contacts(&args.contacts)?;
    contacts_csv::check_contact_set(&contacts).with_context(|| format!("{}", args.contacts.display()))?;
    let t = Instant::now();
    let mode = if args.approx_variance { VarianceMode::Local } else { VarianceMode::Exact };
    let mut estimator = ShapeEstimator::new(v.config, v.prior, v.grid)?.with_variance_mode(mode);
    let report = estimator.add_contacts(&contacts);
    if let Some((i, e)) = report.rejected.first() {
        bail!("contact {} of {}: {e}", i + 1, args.contacts.display());
    }
    let rec = estimator.update();
    let total_ms = t.elapsed().as_secs_f64() * 1e3;
    let file = File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut out = BufWriter::new(file);
    ply::write_ply(&mut out, &rec.mesh, &ColourMap::default())
        .with_context(|| format!("writing {}", args.out.display()))?;
    std::io::Write::flush(&mut out).with_context(|| format!("writing {}", args.out.display()))?;
    let t = rec.times;
    if args.json {
        let line = serde_json::json!({
            "vertices": rec.mesh.vertices.len(),
            "faces": rec.mesh.triangles.len(),
            "contacts": rec.contact_count,
            "merged": report.merged,
            "stage_ms": { "solve": t.solve_ms, "grid": t.grid_ms, "mesh": t.mesh_ms, "variance": t.variance_ms },
            "total_ms": total_ms,
        });
        println!("{line}");
    } else {
        println!(
            "{} vertices, {} faces from {} contacts ({} merged) -> {}",
            rec.mesh.vertices.len(),
            rec.mesh.triangles.len(),
            rec.contact_count,
            report.merged,
            args.out.display()
        );
        println!(
            "solve {:.2} ms, grid {:.2} ms, mesh {:.2} ms, variance {:.2} ms, total {total_ms:.2} ms",
            t.solve_ms, t.grid_ms, t.mesh_ms, t.variance_ms
        );
    }
    Ok(())
}
