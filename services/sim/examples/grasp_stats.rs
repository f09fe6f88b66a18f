//! Runs the scripted grasp on many seeds and prints how many keep the box in the hand.

#[path = "common/plan_env.rs"]
mod plan_env;

use teleop_sim::scripted::{GraspScript, Phase};
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let object: ObjectConfig = std::env::args().nth(1).unwrap_or_else(|| "O1".into()).parse()?;
    let runs: u64 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let mut ok = 0;
    let first: u64 = std::env::var("GRASP_FIRST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    for seed in first..first + runs {
        let mut twin = Twin::new(TwinConfig { object, seed, ..TwinConfig::default() })?;
        let mut plan = teleop_sim::scripted::GraspPlan::for_twin(&twin);
        plan_env::apply(&mut plan);
        let mut script = GraspScript::with_plan(&twin, plan)?;
        let z0 = twin.ground_truth().object_pose.translation.z;
        let mut hold_start = None;
        while !script.done(&twin) {
            script.command(&mut twin)?;
            twin.step();
            if hold_start.is_none() && script.phase(&twin).0 == Phase::Hold {
                hold_start = Some(twin.ground_truth().object_pose.translation.vector);
            }
        }
        let end = twin.ground_truth().object_pose.translation.vector;
        let lift = end.z - z0;
        let slip = hold_start.map_or(f64::NAN, |h| (end - h).norm());
        // The criterion of tests/grasp.rs.
        let good = lift > 0.06 && slip < 0.01;
        ok += u32::from(good);
        println!(
            "{object} seed {seed}: lift {lift:.4} m, slip during hold {slip:.4} m, stop {:?} {}",
            twin.arm_state().protective_stop,
            if good { "ok" } else { "FAIL" }
        );
    }
    println!("{object}: {ok}/{runs}");
    Ok(())
}
