//! Steps the twin a little and prints the robot's state (a debugging aid).

use teleop_sim::{Twin, TwinConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut twin = Twin::new(TwinConfig::default())?;
    for k in 0..5 {
        let a = twin.arm_state();
        let h = twin.hand_state();
        println!(
            "step {k}: arm q {:?}\n  tcp {:?}\n  hand q {:?}",
            a.q_rad,
            a.tcp_pose.translation.vector.as_slice(),
            &h.q_rad[..4]
        );
        twin.step();
    }
    Ok(())
}
