//! The twin's benchmark: the world at its physics rate with robot, box and tactile model,
//! stepped as fast as possible through a scripted grasp (contacts, sensors and the arm all
//! active). Prints the step time and the real-time factor; measured in blocks so the median
//! says more than one run on a loaded machine.

use std::time::Instant;

use serde::Serialize;

use crate::error::SimError;
use crate::scene::ObjectConfig;
use crate::scripted::GraspScript;
use crate::world::{Twin, TwinConfig};

/// Figures of one benchmark run.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub object: String,
    pub physics_hz: f64,
    pub steps_per_block: usize,
    pub blocks: usize,
    /// Per-block mean step time, µs: median, min, max.
    pub step_us_median: f64,
    pub step_us_min: f64,
    pub step_us_max: f64,
    /// Simulated time over wall time, per block: median and worst.
    pub real_time_factor_median: f64,
    pub real_time_factor_worst: f64,
    /// Where the box ended (z, m), as a check that the scenario ran.
    pub box_lift_m: f64,
}

/// Runs `blocks` blocks of `steps_per_block` steps of a scripted grasp on `object`.
pub fn run(
    config: TwinConfig,
    object: ObjectConfig,
    blocks: usize,
    steps_per_block: usize,
) -> Result<BenchReport, SimError> {
    let mut config = config;
    config.object = object;
    let mut twin = Twin::new(config)?;
    let mut script = GraspScript::new(&twin)?;
    let z0 = twin.ground_truth().object_pose.translation.vector.z;
    let mut per_block = Vec::with_capacity(blocks);
    for _ in 0..blocks.max(1) {
        let t0 = Instant::now();
        for _ in 0..steps_per_block.max(1) {
            script.command(&mut twin)?;
            twin.step();
            if script.done(&twin) {
                script.restart(&mut twin)?;
            }
        }
        #[allow(clippy::cast_precision_loss)]
        per_block.push(t0.elapsed().as_secs_f64() / steps_per_block.max(1) as f64);
    }
    let mut sorted = per_block.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let dt = twin.dt_s();
    Ok(BenchReport {
        object: object.to_string(),
        physics_hz: 1.0 / dt,
        steps_per_block,
        blocks: per_block.len(),
        step_us_median: median * 1e6,
        step_us_min: sorted[0] * 1e6,
        step_us_max: sorted[sorted.len() - 1] * 1e6,
        real_time_factor_median: dt / median,
        real_time_factor_worst: dt / sorted[sorted.len() - 1],
        box_lift_m: twin.ground_truth().object_pose.translation.vector.z - z0,
    })
}
