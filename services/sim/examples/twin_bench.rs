//! The twin's benchmark without the CLI (the same `bench::run` that `teleop sim --bench` calls).

use teleop_sim::{ObjectConfig, TwinConfig, bench};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let object: ObjectConfig = std::env::args().nth(1).unwrap_or_else(|| "O1".into()).parse()?;
    let blocks: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let steps: usize = std::env::args().nth(3).and_then(|s| s.parse().ok()).unwrap_or(2000);
    // TWIN_SOLVER_ITERATIONS: the physics' substeps per step (what the step time scales with).
    let mut config = TwinConfig::default();
    if let Some(n) = std::env::var("TWIN_SOLVER_ITERATIONS").ok().and_then(|s| s.parse().ok()) {
        config.solver_iterations = n;
    }
    let r = bench::run(config, object, blocks, steps)?;
    println!(
        "{}: {} blocks x {} steps: step {:.1} us median (min {:.1}, max {:.1}), RTF median {:.2} worst {:.2}",
        r.object,
        r.blocks,
        r.steps_per_block,
        r.step_us_median,
        r.step_us_min,
        r.step_us_max,
        r.real_time_factor_median,
        r.real_time_factor_worst
    );
    Ok(())
}
