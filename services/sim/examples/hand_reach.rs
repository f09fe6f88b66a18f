//! Where the fingertips are, in the box's grasp frame, with the arm at the scripted grasp pose
//! and the hand in a given posture (forward kinematics only, no physics): a tuning aid for the
//! grasp's pre-shapes. `hand_reach O2 [height] [x]` prints a sweep of thumb and finger postures.

use teleop_sim::chain::Chain;
use teleop_sim::scripted::{GraspPlan, GraspScript};
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let object: ObjectConfig = std::env::args().nth(1).unwrap_or_else(|| "O2".into()).parse()?;
    let seed = std::env::var("SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let twin = Twin::new(TwinConfig { object, seed, ..TwinConfig::default() })?;
    let mut plan = GraspPlan::for_twin(&twin);
    if let Some(h) = std::env::args().nth(2).and_then(|s| s.parse().ok()) {
        plan.palm_offset_m.z = h;
    }
    if let Some(x) = std::env::args().nth(3).and_then(|s| s.parse().ok()) {
        plan.palm_offset_m.x = x;
    }
    let frame = plan.target.frame();
    let half = plan.target.half_extent_m;
    println!("box half extents (grasp frame) {:.4} {:.4} {:.4}", half.x, half.y, half.z);
    let script = GraspScript::with_plan(&twin, plan)?;
    let grasp = script.waypoints()[2];
    if std::env::var_os("WAYPOINTS").is_some() {
        println!("yaw {:.4} centre {:.4?}", script.plan.target.yaw_rad, script.plan.target.centre_m);
        for (name, q) in ["home", "approach", "grasp", "lift"].iter().zip(script.waypoints()) {
            println!("  {name:9} {q:.3?}");
        }
    }
    let urdf = twin.urdf().ok_or("no robot")?;
    let base = twin.base_pose();
    // Each tip's chain, read from the description once.
    let chains: Vec<(&str, Chain)> = ["thumb_tip", "index_tip", "middle_tip", "ring_tip"]
        .into_iter()
        .map(|n| Chain::new(urdf, n).map(|c| (n, c)))
        .collect::<Result<_, _>>()?;
    let tip = |name: &str, hand: [f64; 4]| -> Result<[f64; 3], Box<dyn std::error::Error>> {
        let chain = &chains.iter().find(|(n, _)| *n == name).ok_or_else(|| format!("no chain to {name}"))?.1;
        let mut q = grasp.to_vec();
        q.extend_from_slice(&hand);
        let p = frame.inverse() * (base * chain.forward(&q));
        Ok([p.translation.x * 1e3, p.translation.y * 1e3, p.translation.z * 1e3])
    };
    // THUMB_IK="x,y,z;x,y,z;...": thumb postures (within the joint limits) that put its tip at
    // each point of the grasp frame (mm), by damped least squares on a numeric Jacobian.
    if let Ok(points) = std::env::var("THUMB_IK") {
        // The thumb joints' limits of the description.
        let mut lo = [0.0; 4];
        let mut hi = [0.0; 4];
        for (j, (l, h)) in lo.iter_mut().zip(hi.iter_mut()).enumerate() {
            let joint = urdf
                .joints
                .iter()
                .find(|x| x.name == format!("thumb_joint_{j}"))
                .ok_or_else(|| format!("no thumb_joint_{j}"))?;
            (*l, *h) = (joint.limit.lower, joint.limit.upper);
        }
        let mut q = [1.2, 1.0, 0.7, 1.0];
        for point in points.split(';') {
            let t: Vec<f64> = point.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            for _ in 0..200 {
                let p = tip("thumb_tip", q)?;
                let e = [t[0] - p[0], t[1] - p[1], t[2] - p[2]];
                let mut jac = [[0.0; 4]; 3];
                for j in 0..4 {
                    let mut dq = q;
                    dq[j] += 1e-5;
                    let pj = tip("thumb_tip", dq)?;
                    for r in 0..3 {
                        jac[r][j] = (pj[r] - p[r]) / 1e-5;
                    }
                }
                // dq = Jᵀ (J Jᵀ + λ²I)⁻¹ e
                let jjt = nalgebra::Matrix3::from_fn(|r, c| (0..4).map(|k| jac[r][k] * jac[c][k]).sum::<f64>())
                    + nalgebra::Matrix3::identity() * 1.0;
                let y = jjt.try_inverse().ok_or("singular")? * nalgebra::Vector3::new(e[0], e[1], e[2]);
                for j in 0..4 {
                    q[j] = (q[j] + (0..3).map(|r| jac[r][j] * y[r]).sum::<f64>()).clamp(lo[j], hi[j]);
                }
            }
            let p = tip("thumb_tip", q)?;
            println!(
                "  target {t:?} -> [{:.3}, {:.3}, {:.3}, {:.3}] at x {:6.1} y {:6.1} z {:6.1}",
                q[0], q[1], q[2], q[3], p[0], p[1], p[2]
            );
        }
        return Ok(());
    }
    // HAND_PATH="thumb|finger;a,b,c,d;a,b,c,d": the tip along the straight joint-space path
    // from the first posture to the second (what the script's closing does).
    if let Ok(path) = std::env::var("HAND_PATH") {
        let parts: Vec<&str> = path.split(';').collect();
        let parse = |s: &str| -> [f64; 4] {
            let v: Vec<f64> = s.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            [v[0], v[1], v[2], v[3]]
        };
        let (link, a, b) = (format!("{}_tip", parts[0]), parse(parts[1]), parse(parts[2]));
        for k in 0..=8 {
            let s = f64::from(k) / 8.0;
            let q: [f64; 4] = std::array::from_fn(|i| a[i] + s * (b[i] - a[i]));
            let p = tip(&link, q)?;
            println!("  {s:.3} {q:.2?} -> x {:6.1} y {:6.1} z {:6.1}", p[0], p[1], p[2]);
        }
        return Ok(());
    }
    println!("thumb tip (mm, grasp frame: x across, z up from the centre)");
    for j0 in [0.8, 1.0, 1.2, 1.396] {
        for j1 in [0.0, 0.3, 0.6, 0.9, 1.163] {
            for j2 in [0.0, 0.4, 0.8] {
                for j3 in [0.0, 0.5, 1.0] {
                    let p = tip("thumb_tip", [j0, j1, j2, j3])?;
                    println!(
                        "  thumb [{j0:.2} {j1:.2} {j2:.2} {j3:.2}] -> x {:6.1} y {:6.1} z {:6.1}",
                        p[0], p[1], p[2]
                    );
                }
            }
        }
    }
    println!("index tip");
    for j1 in [0.0, 0.5, 0.9, 1.3] {
        for j2 in [0.0, 0.5, 0.9, 1.3] {
            for j3 in [0.0, 0.6, 1.3] {
                let p = tip("index_tip", [0.0, j1, j2, j3])?;
                println!("  finger [0 {j1:.2} {j2:.2} {j3:.2}] -> x {:6.1} y {:6.1} z {:6.1}", p[0], p[1], p[2]);
            }
        }
    }
    Ok(())
}
