//! Prints a model's joints, frames, capsules and the collision pairs chosen for it.
//!
//! `cargo run -p teleop-kinematics --example inspect_model [-- <file.urdf>]` (default: the
//! embedded assembly).

use teleop_kinematics::{CollisionModel, Model};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = match std::env::args().nth(1) {
        Some(path) => Model::from_urdf_file(path)?,
        None => Model::ur5_allegro()?,
    };
    println!("{}: {} links, {} joints, {} dof", model.name(), model.links().len(), model.joints().len(), model.dof());
    for (i, name) in model.dof_names().enumerate() {
        println!("  q[{i:2}] {name}");
    }
    let t0 = std::time::Instant::now();
    let collision = CollisionModel::new(&model);
    println!("collision model built in {:.1} ms", t0.elapsed().as_secs_f64() * 1e3);
    println!("{} capsules:", collision.capsules().len());
    for c in collision.capsules() {
        println!("  {:16} r {:.4} m, length {:.4} m", model.link(c.link).name, c.radius_m, (c.b - c.a).norm());
    }
    let pairs = collision.link_pairs();
    println!("{} link pairs ({} capsule pairs) checked:", pairs.len(), collision.pairs().len());
    for (a, b) in pairs {
        println!("  {} – {}", model.link(a).name, model.link(b).name);
    }
    Ok(())
}
