//! Writes the robot descriptions of `urdf/` from the tables in `teleop_kinematics::urdf_gen`.
//!
//! `cargo run -p teleop-kinematics --example generate_urdf -- <dir> [--taxels mlx90393_2x2|uskin_4x4]`
//!
//! With the default layout it rewrites `ur5.urdf`, `allegro_right.urdf` and
//! `ur5_allegro.urdf` in `<dir>`; with another layout it writes only
//! `ur5_allegro_<layout>.urdf`, leaving the committed files alone.

use std::path::PathBuf;

use teleop_kinematics::urdf_gen::{self, TaxelLayout};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut dir: Option<PathBuf> = None;
    let mut layout = TaxelLayout::mlx90393_2x2();
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--taxels" => {
                layout = match args.next().as_deref() {
                    Some("mlx90393_2x2") => TaxelLayout::mlx90393_2x2(),
                    Some("uskin_4x4") => TaxelLayout::uskin_4x4(),
                    other => return Err(format!("unknown taxel layout {other:?}").into()),
                }
            }
            _ if dir.is_none() => dir = Some(PathBuf::from(arg)),
            _ => return Err(format!("unexpected argument {arg}").into()),
        }
    }
    let dir = dir.ok_or("usage: generate_urdf <dir> [--taxels mlx90393_2x2|uskin_4x4]")?;
    if layout == TaxelLayout::mlx90393_2x2() {
        std::fs::write(dir.join("ur5.urdf"), urdf_gen::ur5_urdf())?;
        std::fs::write(dir.join("allegro_right.urdf"), urdf_gen::allegro_right_urdf())?;
        std::fs::write(dir.join("ur5_allegro.urdf"), urdf_gen::ur5_allegro_urdf(&layout))?;
        println!("wrote ur5.urdf, allegro_right.urdf, ur5_allegro.urdf in {}", dir.display());
    } else {
        let file = dir.join(format!("ur5_allegro_{}.urdf", layout.name()));
        std::fs::write(&file, urdf_gen::ur5_allegro_urdf(&layout))?;
        println!("wrote {}", file.display());
    }
    Ok(())
}
