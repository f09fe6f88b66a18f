//! Prints, during the hold of the scripted grasp, where each fingertip is touched and what its
//! taxels read (a tuning aid for the tactile model).

use nalgebra::{Point3, Vector3};
use teleop_sim::math::{pose_to_na, vec_to_na};
use teleop_sim::scripted::{GraspScript, Phase};
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let object: ObjectConfig = std::env::args().nth(1).unwrap_or_else(|| "O1".into()).parse()?;
    let seed: u64 = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut twin = Twin::new(TwinConfig { object, seed, ..TwinConfig::default() })?;
    let mut script = GraspScript::new(&twin)?;
    let z0 = twin.ground_truth().object_pose.translation.z;
    let mut k = 0u64;
    while !script.done(&twin) {
        script.command(&mut twin)?;
        twin.step();
        k += 1;
        let (phase, _) = script.phase(&twin);
        if !k.is_multiple_of(250) || matches!(phase, Phase::Approach) {
            continue;
        }
        let gt = twin.ground_truth();
        println!("t {:.2} {:?} box dz {:.4}", twin.time_s(), phase, gt.object_pose.translation.z - z0);
        let robot = twin.robot().expect("robot");
        let w = twin.physics();
        // Per robot body: contact force with anything not the robot.
        for (bi, b) in robot.bodies.iter().enumerate() {
            let mut total = Vector3::zeros();
            let mut pts = Vec::new();
            for (ch, c) in w.colliders.iter() {
                if c.parent() != Some(*b) {
                    continue;
                }
                for pair in w.narrow_phase.contact_pairs_with(ch) {
                    let first = pair.collider1 == ch;
                    let other = if first { pair.collider2 } else { pair.collider1 };
                    if w.colliders.get(other).and_then(|o| o.parent()).is_some_and(|p| robot.bodies.contains(&p)) {
                        continue;
                    }
                    let c1 = w.colliders.get(pair.collider1).expect("c1");
                    for m in pair.solver_manifolds() {
                        let n = vec_to_na(m.data.normal);
                        for p in &m.points {
                            if p.data.impulse <= 0.0 {
                                continue;
                            }
                            let f = -n * f64::from(p.data.impulse) * 1000.0;
                            let f = if first { f } else { -f };
                            total += f;
                            let wp = pose_to_na(c1.position()) * Point3::from(vec_to_na(p.local_p1));
                            pts.push(wp);
                        }
                    }
                }
            }
            if total.norm() > 0.05 {
                let tipk = robot.fingertips.iter().position(|t| t.body == *b);
                let local: Vec<String> = if let Some(tk) = tipk {
                    let tp = twin.fingertip_poses()[tk];
                    pts.iter()
                        .map(|p| {
                            let l = tp.inverse_transform_point(p);
                            format!("({:.3},{:.3},{:.3})", l.x, l.y, l.z)
                        })
                        .collect()
                } else {
                    vec![]
                };
                println!("  body {bi} tip {tipk:?} |F| {:.2} N  pts {}", total.norm(), local.join(" "));
            }
        }
        let s = twin.tactile();
        for (tk, f) in s.fingertips.iter().enumerate() {
            let rise: Vec<String> = f
                .raw
                .iter()
                .enumerate()
                .map(|(j, r)| {
                    let rest = twin.tactile_array().rest_counts(tk, j).expect("taxel");
                    format!("{:.0}", f64::from(r[2]) - rest[2])
                })
                .collect();
            println!("  tip {tk} force {:.2} taxel dz [{}]", twin.fingertip_force_n(tk), rise.join(","));
        }
    }
    Ok(())
}
