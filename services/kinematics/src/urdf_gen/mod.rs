//! The source of the robot descriptions in `urdf/`: published parameters as tables, written
//! out as URDF text.
//!
//! The `.urdf` files are generated so that the parts cannot drift apart: the assembly is the
//! UR5 and the hand written by the same code, the inertias follow from the collision
//! primitives and the masses, and the taxel frames (one per tactile taxel) come from a
//! [`TaxelLayout`]. A test checks that the committed files equal what this module writes;
//! regenerate them with `cargo run -p teleop-kinematics --example generate_urdf -- urdf`.
//!
//! Conventions of the generated files:
//! - capsules are `<capsule radius length>` with the segment (the distance between the centres
//!   of the two caps) along the z axis of the element's origin, as in URDF 1.2 and SDF;
//! - frame-only links (`base`, `tool0`, `hand_tcp`, `*_tip`, `*_taxel_*`) have no inertial
//!   and no geometry: a physics engine merges them into their parent body.

mod allegro;
mod taxels;
mod ur5;

use std::fmt::Write as _;

pub use allegro::{FINGERS, FINGERTIP_RADIUS_M};
pub use taxels::TaxelLayout;

/// A collision/visual primitive in the frame of its `<origin>`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Prim {
    Box { size_m: [f64; 3] },
    Cylinder { radius_m: f64, length_m: f64 },
    Capsule { radius_m: f64, length_m: f64 },
}

impl Prim {
    fn volume_m3(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            Prim::Box { size_m: [a, b, c] } => a * b * c,
            Prim::Cylinder { radius_m: r, length_m: l } => PI * r * r * l,
            Prim::Capsule { radius_m: r, length_m: l } => PI * r * r * l + 4.0 / 3.0 * PI * r * r * r,
        }
    }

    /// Principal inertia (kg·m²) of a solid of this shape and `mass_kg`, about its centre,
    /// in the primitive's own axes. A capsule is taken as a cylinder of its full length
    /// (caps included): a slight overestimate that keeps the formula obvious.
    fn principal_inertia(&self, mass_kg: f64) -> [f64; 3] {
        let m = mass_kg;
        match *self {
            Prim::Box { size_m: [a, b, c] } => {
                [m / 12.0 * (b * b + c * c), m / 12.0 * (a * a + c * c), m / 12.0 * (a * a + b * b)]
            }
            Prim::Cylinder { radius_m: r, length_m: l } => {
                let t = m / 12.0 * (3.0 * r * r + l * l);
                [t, t, 0.5 * m * r * r]
            }
            Prim::Capsule { radius_m: r, length_m: l } => {
                let l = l + 2.0 * r;
                let t = m / 12.0 * (3.0 * r * r + l * l);
                [t, t, 0.5 * m * r * r]
            }
        }
    }
}

/// A primitive placed in a link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Geom {
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    pub prim: Prim,
}

impl Geom {
    pub fn new(xyz: [f64; 3], rpy: [f64; 3], prim: Prim) -> Self {
        Self { xyz, rpy, prim }
    }

    /// A capsule whose segment runs from `a` to `b` (link frame) — the usual way to describe
    /// a limb. The segment must be parallel to a coordinate axis.
    pub fn capsule_between(a: [f64; 3], b: [f64; 3], radius_m: f64) -> Self {
        use std::f64::consts::FRAC_PI_2;
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0, (a[2] + b[2]) / 2.0];
        // Rotate the capsule's z axis onto the segment direction.
        let rpy = if d[0].abs() > 1e-12 {
            [0.0, FRAC_PI_2 * d[0].signum(), 0.0]
        } else if d[1].abs() > 1e-12 {
            [-FRAC_PI_2 * d[1].signum(), 0.0, 0.0]
        } else if d[2] < 0.0 {
            [std::f64::consts::PI, 0.0, 0.0]
        } else {
            [0.0, 0.0, 0.0]
        };
        Self { xyz: mid, rpy, prim: Prim::Capsule { radius_m, length_m: len } }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct LinkSpec {
    pub name: String,
    /// Mass and the primitive whose volume carries it (its centre is the centre of mass).
    pub mass_kg: Option<f64>,
    pub geoms: Vec<Geom>,
    pub color: &'static str,
}

impl LinkSpec {
    pub fn frame(name: impl Into<String>) -> Self {
        Self { name: name.into(), mass_kg: None, geoms: Vec::new(), color: "" }
    }

    pub fn body(name: impl Into<String>, mass_kg: f64, geoms: Vec<Geom>, color: &'static str) -> Self {
        Self { name: name.into(), mass_kg: Some(mass_kg), geoms, color }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum JointKindSpec {
    Fixed,
    Revolute { lower_rad: f64, upper_rad: f64, effort_nm: f64, velocity_rad_s: f64 },
}

#[derive(Debug, Clone)]
pub(crate) struct JointSpec {
    pub name: String,
    pub parent: String,
    pub child: String,
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    pub axis: [f64; 3],
    pub kind: JointKindSpec,
}

impl JointSpec {
    pub fn fixed(name: impl Into<String>, parent: &str, child: &str, xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Self {
            name: name.into(),
            parent: parent.into(),
            child: child.into(),
            xyz,
            rpy,
            axis: [1.0, 0.0, 0.0],
            kind: JointKindSpec::Fixed,
        }
    }
}

/// A robot description under construction, written out by [`RobotSpec::to_urdf`].
#[derive(Debug, Clone, Default)]
pub(crate) struct RobotSpec {
    pub links: Vec<LinkSpec>,
    pub joints: Vec<JointSpec>,
}

impl RobotSpec {
    pub fn link(&mut self, link: LinkSpec) {
        self.links.push(link);
    }

    pub fn joint(&mut self, joint: JointSpec) {
        self.joints.push(joint);
    }

    #[cfg(test)]
    pub fn total_mass_kg(&self) -> f64 {
        self.links.iter().filter_map(|l| l.mass_kg).sum()
    }

    pub fn to_urdf(&self, name: &str, comment: &str) -> String {
        let mut s = String::new();
        s.push_str("<?xml version=\"1.0\"?>\n");
        // (No double hyphen may appear inside an XML comment, so no command line here.)
        s.push_str(
            "<!-- Generated by teleop-kinematics (src/urdf_gen, example generate_urdf); do not edit by hand. -->\n",
        );
        for line in comment.lines().filter(|l| !l.trim().is_empty()) {
            let _ = writeln!(s, "<!-- {line} -->");
        }
        let _ = writeln!(s, "<robot name=\"{name}\">");
        for c in ["grey", "blue", "black", "white"] {
            let rgba = match c {
                "grey" => "0.7 0.7 0.72 1",
                "blue" => "0.25 0.45 0.75 1",
                "black" => "0.15 0.15 0.15 1",
                _ => "0.92 0.92 0.92 1",
            };
            let _ = writeln!(s, "  <material name=\"{c}\"><color rgba=\"{rgba}\"/></material>");
        }
        // Joints are written in the order they were added: that order is the joint order of
        // the model (arm 0–5, then hand 4·finger + joint).
        for link in &self.links {
            write_link(&mut s, link);
        }
        for joint in &self.joints {
            write_joint(&mut s, joint);
        }
        s.push_str("</robot>\n");
        s
    }
}

fn fmt3(v: [f64; 3]) -> String {
    let v = v.map(|x| clean((x * 1e12).round() / 1e12));
    format!("{} {} {}", v[0], v[1], v[2])
}

/// A float as printed: rounding residue below 1e-15 (and negative zero) becomes 0, so that
/// the files stay readable (Rust prints floats without exponents).
fn clean(x: f64) -> f64 {
    if x.abs() < 1e-15 { 0.0 } else { x }
}

fn write_prim(s: &mut String, prim: &Prim) {
    match *prim {
        Prim::Box { size_m } => {
            let _ = write!(s, "<box size=\"{}\"/>", fmt3(size_m));
        }
        Prim::Cylinder { radius_m, length_m } => {
            let _ = write!(s, "<cylinder radius=\"{radius_m}\" length=\"{length_m}\"/>");
        }
        Prim::Capsule { radius_m, length_m } => {
            let _ = write!(s, "<capsule radius=\"{radius_m}\" length=\"{length_m}\"/>");
        }
    }
}

fn write_link(s: &mut String, link: &LinkSpec) {
    if link.mass_kg.is_none() && link.geoms.is_empty() {
        let _ = writeln!(s, "  <link name=\"{}\"/>", link.name);
        return;
    }
    let _ = writeln!(s, "  <link name=\"{}\">", link.name);
    if let Some(mass) = link.mass_kg.filter(|_| !link.geoms.is_empty()) {
        // The mass is spread over the link's primitives by volume; the inertia of each part
        // is moved to the link's centre of mass (parallel axes) and summed.
        let (com, inertia) = composite_inertia(mass, &link.geoms);
        let _ = writeln!(s, "    <inertial>");
        let _ = writeln!(s, "      <origin xyz=\"{}\" rpy=\"0 0 0\"/>", fmt3(round_vec(com)));
        let _ = writeln!(s, "      <mass value=\"{}\"/>", (mass * 1e9).round() / 1e9);
        let scale = inertia[0].max(inertia[3]).max(inertia[5]);
        let i = inertia.map(|x| if x.abs() < 1e-9 * scale { 0.0 } else { round_sig(x, 6) });
        let _ = writeln!(
            s,
            "      <inertia ixx=\"{}\" ixy=\"{}\" ixz=\"{}\" iyy=\"{}\" iyz=\"{}\" izz=\"{}\"/>",
            clean(i[0]),
            clean(i[1]),
            clean(i[2]),
            clean(i[3]),
            clean(i[4]),
            clean(i[5])
        );
        let _ = writeln!(s, "    </inertial>");
    }
    for tag in ["visual", "collision"] {
        for g in &link.geoms {
            let _ = writeln!(s, "    <{tag}>");
            let _ = writeln!(s, "      <origin xyz=\"{}\" rpy=\"{}\"/>", fmt3(g.xyz), fmt3(g.rpy));
            s.push_str("      <geometry>");
            write_prim(s, &g.prim);
            s.push_str("</geometry>\n");
            if tag == "visual" && !link.color.is_empty() {
                let _ = writeln!(s, "      <material name=\"{}\"/>", link.color);
            }
            let _ = writeln!(s, "    </{tag}>");
        }
    }
    let _ = writeln!(s, "  </link>");
}

fn write_joint(s: &mut String, j: &JointSpec) {
    let kind = match j.kind {
        JointKindSpec::Fixed => "fixed",
        JointKindSpec::Revolute { .. } => "revolute",
    };
    let _ = writeln!(s, "  <joint name=\"{}\" type=\"{kind}\">", j.name);
    let _ = writeln!(s, "    <parent link=\"{}\"/>", j.parent);
    let _ = writeln!(s, "    <child link=\"{}\"/>", j.child);
    let _ = writeln!(s, "    <origin xyz=\"{}\" rpy=\"{}\"/>", fmt3(j.xyz), fmt3(j.rpy));
    if let JointKindSpec::Revolute { lower_rad, upper_rad, effort_nm, velocity_rad_s } = j.kind {
        let _ = writeln!(s, "    <axis xyz=\"{}\"/>", fmt3(j.axis));
        let _ = writeln!(
            s,
            "    <limit lower=\"{lower_rad}\" upper=\"{upper_rad}\" effort=\"{effort_nm}\" velocity=\"{velocity_rad_s}\"/>"
        );
    }
    let _ = writeln!(s, "  </joint>");
}

fn round_sig(x: f64, digits: i32) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

fn round_vec(v: [f64; 3]) -> [f64; 3] {
    v.map(|x| (x * 1e9).round() / 1e9)
}

/// Centre of mass and inertia tensor (ixx ixy ixz iyy iyz izz, about the centre of mass, link
/// axes) of `mass_kg` spread uniformly over the union of `geoms` (overlaps ignored).
fn composite_inertia(mass_kg: f64, geoms: &[Geom]) -> ([f64; 3], [f64; 6]) {
    use nalgebra::{Matrix3, Rotation3, Vector3};
    let total_volume: f64 = geoms.iter().map(|g| g.prim.volume_m3()).sum();
    let parts: Vec<(f64, Vector3<f64>, Matrix3<f64>)> = geoms
        .iter()
        .map(|g| {
            let m = mass_kg * g.prim.volume_m3() / total_volume;
            let r = Rotation3::from_euler_angles(g.rpy[0], g.rpy[1], g.rpy[2]);
            let p = g.prim.principal_inertia(m);
            let local = Matrix3::from_diagonal(&Vector3::new(p[0], p[1], p[2]));
            (m, Vector3::from(g.xyz), r.matrix() * local * r.matrix().transpose())
        })
        .collect();
    let com = parts.iter().fold(Vector3::zeros(), |acc, (m, c, _)| acc + c * *m) / mass_kg;
    let mut total = Matrix3::zeros();
    for (m, c, i) in &parts {
        let d = c - com;
        total += i + (Matrix3::identity() * d.dot(&d) - d * d.transpose()) * *m;
    }
    ([com.x, com.y, com.z], [total[(0, 0)], total[(0, 1)], total[(0, 2)], total[(1, 1)], total[(1, 2)], total[(2, 2)]])
}

/// `urdf/ur5.urdf`: the UR5 alone.
#[must_use]
pub fn ur5_urdf() -> String {
    let mut spec = RobotSpec::default();
    ur5::add(&mut spec);
    spec.to_urdf("ur5", ur5::COMMENT)
}

/// `urdf/allegro_right.urdf`: the Allegro right hand alone, rooted at its wrist face
/// (`hand_root`), without tactile frames.
#[must_use]
pub fn allegro_right_urdf() -> String {
    let mut spec = RobotSpec::default();
    allegro::add(&mut spec, None);
    spec.to_urdf("allegro_right", allegro::COMMENT)
}

/// Thickness of the plate between the UR5 tool flange and the hand's wrist face (m). Our
/// assumption of a typical adapter; change it here and regenerate if yours differs.
pub const HAND_ADAPTER_THICKNESS_M: f64 = 0.01;

/// `urdf/ur5_allegro.urdf`: the UR5 with the Allegro right hand on its tool flange and one
/// frame per tactile taxel on each fingertip.
#[must_use]
pub fn ur5_allegro_urdf(layout: &TaxelLayout) -> String {
    let mut spec = RobotSpec::default();
    ur5::add(&mut spec);
    let t = HAND_ADAPTER_THICKNESS_M;
    spec.joint(JointSpec::fixed("tool0-hand_adapter", "tool0", "hand_adapter", [0.0; 3], [0.0; 3]));
    spec.link(LinkSpec::body(
        "hand_adapter",
        0.05,
        vec![Geom::new([0.0, 0.0, t / 2.0], [0.0; 3], Prim::Cylinder { radius_m: 0.0315, length_m: t })],
        "black",
    ));
    spec.joint(JointSpec::fixed("hand_adapter-hand_root", "hand_adapter", "hand_root", [0.0, 0.0, t], [0.0; 3]));
    allegro::add(&mut spec, Some(layout));
    let comment = format!(
        "{}\n\n{}\n\nAssembly: tool0 -> hand_adapter ({t} m plate) -> hand_root (the hand's wrist face); \
the hand's z axis is tool0's z axis.\nTactile frames: {}",
        ur5::COMMENT,
        allegro::COMMENT,
        layout.describe()
    );
    spec.to_urdf("ur5_allegro", &comment)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_urdfs_are_the_generated_ones() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../urdf");
        for (file, text) in [
            ("ur5.urdf", ur5_urdf()),
            ("allegro_right.urdf", allegro_right_urdf()),
            ("ur5_allegro.urdf", ur5_allegro_urdf(&TaxelLayout::mlx90393_2x2())),
        ] {
            let committed = std::fs::read_to_string(dir.join(file)).expect("urdf file readable");
            assert!(
                committed == text,
                "urdf/{file} differs from the generator: run `cargo run -p teleop-kinematics --example generate_urdf -- urdf`"
            );
        }
    }

    #[test]
    fn hand_mass_is_the_datasheet_mass() {
        let mut spec = RobotSpec::default();
        allegro::add(&mut spec, None);
        let m = spec.total_mass_kg();
        assert!((m - 1.1).abs() < 0.02, "hand mass {m} kg");
    }

    #[test]
    fn ur5_masses_are_the_official_ones() {
        let mut spec = RobotSpec::default();
        ur5::add(&mut spec);
        let m = spec.total_mass_kg();
        let official = 4.0 + 3.7 + 8.393 + 2.275 + 1.219 + 1.219 + 0.1879;
        assert!((m - official).abs() < 1e-9, "arm mass {m} kg");
    }

    #[test]
    fn inertia_of_a_single_box_is_the_textbook_one() {
        let (com, i) =
            composite_inertia(2.0, &[Geom::new([0.1, 0.0, 0.0], [0.0; 3], Prim::Box { size_m: [0.1, 0.2, 0.3] })]);
        assert_eq!(com, [0.1, 0.0, 0.0]);
        assert!((i[0] - 2.0 / 12.0 * (0.04 + 0.09)).abs() < 1e-15);
        assert!((i[3] - 2.0 / 12.0 * (0.01 + 0.09)).abs() < 1e-15);
        assert!(i[1].abs() < 1e-15 && i[2].abs() < 1e-15 && i[4].abs() < 1e-15);
    }
}
