//! Error against time of the approximate (local) vertex variance, for a sweep of its knobs:
//! `cargo run --release -p teleop-shape --example variance_sweep [N,N,..] [grid] [iterations] [seed]`.
//! Each row: the knobs, the median time of the local variance and of the exact one on the
//! same mesh (measured alternately in one run), and the largest relative error.

use std::time::Instant;

use teleop_shape::{
    GpSurface, GridSpec, Sampling, VarianceMode,
    bench::{BenchScene, summarise},
    mc::McWorkspace,
    reconstruct,
    variance::{self, LocalParams},
};

fn list(arg: Option<String>, default: &[usize]) -> Vec<usize> {
    arg.map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect()).unwrap_or_else(|| default.to_vec())
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn main() {
    let mut args = std::env::args().skip(1);
    let counts = list(args.next(), &[300, 1000]);
    let grid_n = list(args.next(), &[64]).first().copied().unwrap_or(64);
    let iterations = args.next().and_then(|s| s.parse().ok()).unwrap_or(7);
    let seed: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(1);
    let scene = BenchScene::paper_o1();
    let Ok(grid) = GridSpec::new(scene.bounds, grid_n) else {
        eprintln!("bad grid {grid_n}");
        return;
    };
    let knobs: Vec<LocalParams> = [
        (160, 0, 0.03),
        (160, 48, 0.03),
        (200, 48, 0.03),
        (200, 64, 0.03),
        (200, 96, 0.03),
        (240, 48, 0.03),
        (240, 64, 0.04),
        (280, 64, 0.05),
    ]
    .into_iter()
    .map(|(nearest, anchors, cell_m)| LocalParams { nearest, anchors, cell_m })
    .collect();
    println!("N vertices | nearest anchors cell_m | local ms  exact ms | max rel. error");
    for &n in &counts {
        let Ok(mut gp) = GpSurface::new(scene.gp_config(), scene.prior) else {
            return;
        };
        gp.add_batch(&scene.contacts(n, seed ^ ((n as u64) << 8)));
        let mut ws = McWorkspace::default();
        let rec = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Skip, &mut ws);
        let vertices = &rec.mesh.vertices;
        let exact = gp.variance_at(vertices);
        for p in &knobs {
            let (mut t_local, mut t_exact) = (Vec::new(), Vec::new());
            let mut approx = Vec::new();
            for _ in 0..iterations {
                let t = Instant::now();
                approx = variance::local_variance(&gp, vertices, p);
                t_local.push(ms(t));
                let t = Instant::now();
                std::hint::black_box(gp.variance_at(vertices));
                t_exact.push(ms(t));
            }
            println!(
                "{n:>5} {:>6} | {:>4} {:>3} {:.3} | {:>7.2} {:>7.2} | {:.2e}",
                vertices.len(),
                p.nearest,
                p.anchors,
                p.cell_m,
                summarise(&t_local).median_ms,
                summarise(&t_exact).median_ms,
                variance::max_relative_error(&approx, &exact)
            );
        }
    }
}
