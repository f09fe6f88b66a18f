//! The grid stage side by side: the narrow band visiting every cell of its fine blocks that
//! may cross against visiting only the cells whose corners are not proven of one sign (the
//! default), measured alternately in one run, with the time of the point evaluations alone.
//! `cargo run --release -p teleop-shape --example grid_phases [N] [grid] [iterations]`.

use std::time::Instant;

use rayon::prelude::*;
use teleop_shape::{
    GpSurface, GridSpec,
    bench::{BenchScene, summarise},
    eval::FieldEvaluator,
    narrowband,
};

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(300);
    let g: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(64);
    let iterations: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(15);
    let scene = BenchScene::paper_o1();
    let Ok(grid) = GridSpec::new(scene.bounds, g) else { return };
    let Ok(mut gp) = GpSurface::new(scene.gp_config(), scene.prior) else { return };
    gp.add_batch(&scene.contacts(n, 1 ^ ((n as u64) << 8)));
    let ev = FieldEvaluator::new(&gp);
    let (mut t_nb, mut t_eval, mut t_blocks) = (Vec::new(), Vec::new(), Vec::new());
    let mut evals = [0, 0];
    for _ in 0..iterations {
        let t = Instant::now();
        let b = narrowband::sample_narrow_band_with(&ev, &grid, false);
        t_blocks.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let f = narrowband::sample_narrow_band(&ev, &grid);
        t_nb.push(t.elapsed().as_secs_f64() * 1e3);
        evals = [b.stats.points_evaluated, f.stats.points_evaluated];
        let pts: Vec<[f64; 3]> = (0..grid.len())
            .filter(|&i| !f.values[i].is_nan())
            .map(|i| {
                let [a, b, c] = grid.coords(i);
                grid.point(a, b, c)
            })
            .collect();
        let mut out = vec![0.0; pts.len()];
        let t = Instant::now();
        out.par_chunks_mut(256).zip(pts.par_chunks(256)).for_each(|(o, p)| ev.values(p, o));
        t_eval.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(&out);
    }
    println!(
        "N {n} grid {g}: fine blocks visited whole {:.2} ms ({} samples); unproven cells only {:.2} ms ({} samples), \
         of which point evaluation about {:.2} ms",
        summarise(&t_blocks).median_ms,
        evals[0],
        summarise(&t_nb).median_ms,
        evals[1],
        summarise(&t_eval).median_ms
    );
}
