//! Runs the scripted grasp once and prints how it goes (a tuning aid).

#[path = "common/plan_env.rs"]
mod plan_env;

use teleop_sim::scripted::{GraspScript, Phase};
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let object: ObjectConfig = std::env::args().nth(1).unwrap_or_else(|| "O1".into()).parse()?;
    let seed: u64 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut twin = Twin::new(TwinConfig { object, seed, ..TwinConfig::default() })?;
    let mut plan = teleop_sim::scripted::GraspPlan::for_twin(&twin);
    plan_env::apply(&mut plan);
    let mut script = GraspScript::with_plan(&twin, plan)?;
    let z0 = twin.ground_truth().object_pose.translation.z;
    let mut last = Phase::Approach;
    let mut k = 0u64;
    while !script.done(&twin) {
        script.command(&mut twin)?;
        twin.step();
        k += 1;
        let (phase, _) = script.phase(&twin);
        if std::env::var_os("PROBE_CONTACTS").is_some() && twin.arm_state().protective_stop.is_some() && k % 500 == 1 {
            let w = twin.physics();
            for (si, sc) in twin.static_colliders().iter().enumerate() {
                for pair in w.narrow_phase.contact_pairs_with(*sc) {
                    let other = if pair.collider1 == *sc { pair.collider2 } else { pair.collider1 };
                    let Some(c) = w.colliders.get(other) else {
                        continue;
                    };
                    let depth = pair
                        .solver_manifolds()
                        .iter()
                        .flat_map(|m| m.points.iter())
                        .map(|p| -p.dist)
                        .fold(f32::MIN, f32::max);
                    let imp: f32 =
                        pair.solver_manifolds().iter().flat_map(|m| m.points.iter()).map(|p| p.data.impulse).sum();
                    println!(
                        "   static {} touches collider at {:?} (body {:?}) depth {depth} impulse {imp}",
                        twin.scene().statics[si].name,
                        c.position().translation,
                        c.parent()
                    );
                }
            }
        }
        if phase != last || k.is_multiple_of(500) {
            last = phase;
            let gt = twin.ground_truth();
            let a = twin.arm_state();
            let h = twin.hand_state();
            let tips = twin.fingertip_poses();
            let mut dz = Vec::new();
            for (i, tip) in twin.tactile().fingertips.iter().enumerate() {
                let m = tip
                    .raw
                    .iter()
                    .enumerate()
                    .map(|(j, r)| {
                        (f64::from(r[2]) - twin.tactile_array().rest_counts(i, j).map_or(0.0, |x| x[2])).abs()
                    })
                    .fold(0.0, f64::max);
                dz.push(m.round());
            }
            println!(
                "t {:.2} {:?} box dz {:+.4} at ({:.3},{:.3},{:.3}) stop {:?} F {:.0}\n   hand {:?}\n   tips rel box (mm) z {:?} x {:?} y {:?}\n   tactile max|dz| {:?}",
                twin.time_s(),
                phase,
                gt.object_pose.translation.z - z0,
                gt.object_pose.translation.x,
                gt.object_pose.translation.y,
                gt.object_pose.translation.z,
                a.protective_stop,
                a.scene_force_n,
                h.q_rad.iter().map(|q| (q * 100.0).round() / 100.0).collect::<Vec<_>>(),
                tips.iter()
                    .map(|p| ((p.translation.z - gt.object_pose.translation.z) * 1000.0).round())
                    .collect::<Vec<_>>(),
                tips.iter()
                    .map(|p| ((p.translation.x - gt.object_pose.translation.x) * 1000.0).round())
                    .collect::<Vec<_>>(),
                tips.iter()
                    .map(|p| ((p.translation.y - gt.object_pose.translation.y) * 1000.0).round())
                    .collect::<Vec<_>>(),
                dz
            );
        }
    }
    Ok(())
}
