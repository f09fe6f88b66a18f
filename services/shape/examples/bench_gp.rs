//! The GP benchmark without the rest of the system: `cargo run --release -p teleop-shape
//! --example bench_gp [N,N,..] [G,G,..] [iterations]`. `teleop bench gp` prints the same rows.

use teleop_shape::bench::{self, BenchPlan};

fn list(arg: Option<String>, default: &[usize]) -> Vec<usize> {
    arg.map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect()).unwrap_or_else(|| default.to_vec())
}

fn main() {
    let mut args = std::env::args().skip(1);
    let contacts = list(args.next(), &[100, 300, 1000]);
    let grids = list(args.next(), &[32, 48, 64]);
    let iterations = args.next().and_then(|s| s.parse().ok()).unwrap_or(15);
    let plan = BenchPlan {
        contacts,
        grids,
        iterations,
        seed: 1,
        dense: false,
        approx_variance: std::env::var_os("APPROX").is_some(),
    };
    println!("N grid update | solve grid mesh variance | total (median / p99 ms) | vertices evals");
    for r in bench::run(&plan) {
        println!(
            "{:>5} {:>3} {:>5} {:>5} | {:.2}/{:.2} {:.2}/{:.2} {:.2}/{:.2} {:.2}/{:.2} | {:.2}/{:.2} | {} {} {}",
            r.contacts,
            r.grid,
            r.update,
            r.variance,
            r.solve.median_ms,
            r.solve.p99_ms,
            r.grid_stage.median_ms,
            r.grid_stage.p99_ms,
            r.mesh.median_ms,
            r.mesh.p99_ms,
            r.variance_stage.median_ms,
            r.variance_stage.p99_ms,
            r.total.median_ms,
            r.total.p99_ms,
            r.vertices,
            r.points_evaluated,
            r.variance_max_rel_error.map(|e| format!("max rel. variance error {e:.2e}")).unwrap_or_default()
        );
    }
}
