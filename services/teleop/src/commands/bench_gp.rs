//! `teleop bench gp`: the GP shape estimator's update times per stage (and, with
//! `--reference`, the numpy reference on the same contacts, side by side).

use std::{io::Write as _, process::Command};

use anyhow::{Context as _, bail};
use teleop_shape::bench::{self, BenchPlan, BenchRow, BenchScene};

use crate::cli::BenchGpArgs;

fn print_rows(rows: &[BenchRow]) {
    println!(
        "{:>5} {:>4} {:>6} {:>6} {:>5} | {:>13} {:>13} {:>13} {:>13} | {:>15} | {:>6} {:>7} | {:>9}",
        "N",
        "grid",
        "update",
        "sample",
        "var",
        "solve",
        "grid",
        "mesh",
        "variance",
        "total",
        "verts",
        "evals",
        "var error"
    );
    println!(
        "{:>35} | {:>13} {:>13} {:>13} {:>13} | {:>15} |",
        "", "med / p99", "med / p99", "med / p99", "med / p99", "median / p99 ms"
    );
    for r in rows {
        let s = |x: &bench::Summary| format!("{:>6.2}/{:<6.2}", x.median_ms, x.p99_ms);
        println!(
            "{:>5} {:>3}³ {:>6} {:>6} {:>5} | {} {} {} {} | {:>7.2}/{:<7.2} | {:>6} {:>7} | {:>9}",
            r.contacts,
            r.grid,
            r.update,
            r.sampling,
            r.variance,
            s(&r.solve),
            s(&r.grid_stage),
            s(&r.mesh),
            s(&r.variance_stage),
            r.total.median_ms,
            r.total.p99_ms,
            r.vertices,
            r.points_evaluated,
            r.variance_max_rel_error.map(|e| format!("{:.3}%", 100.0 * e)).unwrap_or_default()
        );
    }
}

/// Median total of the numpy reference on the same contacts as the Rust full update.
fn reference_ms(
    args: &BenchGpArgs,
    script: &std::path::Path,
    n: usize,
    grid: usize,
) -> anyhow::Result<serde_json::Value> {
    let scene = BenchScene::paper_o1();
    let contacts = scene.contacts(n + 10, args.seed ^ ((n as u64) << 8));
    let dir = std::env::temp_dir().join(format!("teleop-bench-gp-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let csv = dir.join(format!("contacts-{n}.csv"));
    let mut f = std::fs::File::create(&csv)?;
    for p in &contacts[..n.min(contacts.len())] {
        writeln!(f, "{},{},{}", p[0], p[1], p[2])?;
    }
    drop(f);
    let b = scene.bounds;
    let centre = scene.prior.center_m;
    let out = Command::new(&args.python)
        .arg(script)
        .arg("--contacts")
        .arg(&csv)
        .arg(format!("--prior-center={},{},{}", centre[0], centre[1], centre[2]))
        .arg(format!("--prior-radius={}", scene.prior.radius_m))
        .arg(format!(
            "--bounds={},{},{},{},{},{}",
            b.min_m[0], b.min_m[1], b.min_m[2], b.max_m[0], b.max_m[1], b.max_m[2]
        ))
        .arg(format!("--grid={grid}"))
        .arg(format!("--noise-var={}", scene.noise_var))
        .arg(format!("--repeat={}", args.reference_repeat))
        .output()
        .with_context(|| format!("running {} {}", args.python, script.display()))?;
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        bail!("reference failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or("")).context("reference output is not JSON")
}

pub fn run(args: BenchGpArgs) -> anyhow::Result<()> {
    if args.iterations == 0 {
        bail!("--iterations must be at least 1");
    }
    let plan = BenchPlan {
        contacts: args.contacts.clone(),
        grids: args.grids.clone(),
        iterations: args.iterations,
        seed: args.seed,
        dense: args.dense,
        approx_variance: args.approx_variance,
    };
    println!(
        "GP shape estimator: O1 box, 30x30x20 cm, sigma^2 = 1e-4, R = bounds diagonal, exact vertex variance (and, with --approx-variance, rows of the local approximation with its largest relative error against exact on the same mesh); {} iterations per row, {} threads",
        plan.iterations,
        rayon::current_num_threads()
    );
    let rows = bench::run(&plan);
    print_rows(&rows);
    let mut reference = Vec::new();
    if let Some(script) = &args.reference {
        let grid = plan.grids.iter().copied().max().unwrap_or(64);
        println!("\nside by side with the numpy reference ({}), full update at {grid}³:", script.display());
        for &n in &plan.contacts {
            let ours = rows
                .iter()
                .find(|r| {
                    r.contacts == n
                        && r.grid == grid
                        && r.update == "full"
                        && r.sampling == "narrow"
                        && r.variance == "exact"
                })
                .map(|r| r.total.median_ms);
            match (reference_ms(&args, script, n, grid), ours) {
                (Ok(v), Some(ours)) => {
                    let theirs = v["total_ms"].as_f64().unwrap_or(f64::NAN);
                    println!(
                        "  N = {n:>4}: reference {theirs:>8.1} ms (grid {:.1}, variance {:.1}), ours {ours:>6.2} ms: {:.0}x faster",
                        v["grid_ms"].as_f64().unwrap_or(f64::NAN),
                        v["variance_ms"].as_f64().unwrap_or(f64::NAN),
                        theirs / ours
                    );
                    reference.push(serde_json::json!({"contacts": n, "grid": grid, "reference_ms": theirs, "ours_ms": ours, "ratio": theirs / ours}));
                }
                (Err(e), _) => println!("  N = {n:>4}: reference not run: {e:#}"),
                (_, None) => {}
            }
        }
    }
    if args.json {
        println!("{}", serde_json::json!({ "rows": rows, "reference": reference }));
    }
    Ok(())
}
