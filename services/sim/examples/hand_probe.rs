//! Prints where the fingertips are in the palm's frame for a few hand postures (a design aid
//! for scripted grasps).

use teleop_sim::chain::Chain;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../urdf/ur5_allegro.urdf");
    let urdf = urdf_rs::read_file(path)?;
    let palm = Chain::new(&urdf, "palm")?;
    let tcp = Chain::new(&urdf, "hand_tcp")?;
    let arm_q = [0.0; 6];
    let palm_pose = palm.forward(&arm_q);
    println!("hand_tcp in palm: {}", palm_pose.inverse() * tcp.forward(&arm_q));
    let postures: [(&str, [f64; 4], [f64; 4]); 4] = [
        ("open", [0.0, 0.0, 0.0, 0.0], [0.9, 0.3, 0.0, 0.0]),
        ("half", [0.0, 0.6, 0.6, 0.6], [1.2, 0.4, 0.4, 0.4]),
        ("closed", [0.0, 1.2, 1.2, 1.0], [1.3, 0.6, 0.8, 0.8]),
        ("hook", [0.0, 0.3, 1.2, 1.2], [1.3, 0.3, 0.6, 0.6]),
    ];
    for (name, finger, thumb) in postures {
        println!("-- {name}");
        for f in ["index", "middle", "ring", "thumb"] {
            let chain = Chain::new(&urdf, &format!("{f}_tip"))?;
            let mut q = arm_q.to_vec();
            q.extend_from_slice(if f == "thumb" { &thumb } else { &finger });
            let p = palm_pose.inverse() * chain.forward(&q);
            let pad = p.rotation * nalgebra::Vector3::x();
            println!(
                "{f:>7}: tip {:>8.4} {:>8.4} {:>8.4}   pad normal {:>6.2} {:>6.2} {:>6.2}",
                p.translation.x, p.translation.y, p.translation.z, pad.x, pad.y, pad.z
            );
        }
    }
    Ok(())
}
