//! The Allegro right hand (v4): joint origins, axes and limits of the vendor's description,
//! phalanges as capsules, the palm and thumb base as boxes, a `*_tip` frame at the centre of
//! each fingertip's hemisphere and, in the assembly, one frame per taxel.

use super::{Geom, JointKindSpec, JointSpec, LinkSpec, Prim, RobotSpec, TaxelLayout};

pub(super) const COMMENT: &str = "Allegro Hand v4, right: joint origins, axes and limits of the vendor's description.
Frames: hand_root (wrist face, on the flange), palm (knuckle plane; z towards the fingers, x out of the palm),
hand_tcp (centre of the palm's front face, palm axes: the IK target), <finger>_link_0..3, <finger>_tip (centre of
the fingertip hemisphere). Joints <finger>_joint_0..3 in the hand's order 4 * finger + joint
(index, middle, ring, thumb). Phalanges are capsules of radius 0.012 m; the palm mass is raised from the vendor's
0.4154 kg so that the hand weighs 1.1 kg (motors and electronics).";

/// Finger names, in the hand's order (joint = 4 · finger + j).
pub const FINGERS: [&str; 4] = ["index", "middle", "ring", "thumb"];

/// Radius of the phalanx capsules and of the fingertip hemisphere (m).
pub const FINGERTIP_RADIUS_M: f64 = 0.012;

/// Hand mass including the tactile fingertips (kg).
const HAND_MASS_KG: f64 = 1.1;
/// Height of the palm from the wrist face to the knuckle plane (m).
const PALM_HEIGHT_M: f64 = 0.095;
/// Joint effort bound (N·m): the firmware's PWM clamp of 1200 at 1200 PWM per N·m.
const EFFORT_NM: f64 = 1.0;
/// Joint speed bound (rad/s): (unconfirmed) the vendor description's value.
const VELOCITY_RAD_S: f64 = 7.0;

struct Finger {
    /// Base joint origin in the palm frame (xyz, rpy).
    base: ([f64; 3], [f64; 3]),
    base_axis: [f64; 3],
    /// Limits of joints 0..3 (rad).
    limits: [(f64, f64); 4],
    /// Lengths from each joint to the next (the last: distal joint to tip centre) (m).
    lengths_m: [f64; 4],
    /// Link masses (kg), distal including its tactile fingertip.
    masses_kg: [f64; 4],
}

const FINGER_LIMITS: [(f64, f64); 4] = [(-0.47, 0.47), (-0.196, 1.61), (-0.174, 1.709), (-0.227, 1.618)];
const FINGER_LENGTHS_M: [f64; 4] = [0.0164, 0.054, 0.0384, 0.0267];
const FINGER_MASSES_KG: [f64; 4] = [0.0119, 0.065, 0.0355, 0.0264];
const SPLAY_RAD: f64 = 0.087_266_462_599_716_48; // 5°

fn fingers() -> [Finger; 4] {
    [
        Finger {
            base: ([0.0, 0.0435, -0.001542], [-SPLAY_RAD, 0.0, 0.0]),
            base_axis: [0.0, 0.0, 1.0],
            limits: FINGER_LIMITS,
            lengths_m: FINGER_LENGTHS_M,
            masses_kg: FINGER_MASSES_KG,
        },
        Finger {
            base: ([0.0, 0.0, 0.0007], [0.0, 0.0, 0.0]),
            base_axis: [0.0, 0.0, 1.0],
            limits: FINGER_LIMITS,
            lengths_m: FINGER_LENGTHS_M,
            masses_kg: FINGER_MASSES_KG,
        },
        Finger {
            base: ([0.0, -0.0435, -0.001542], [SPLAY_RAD, 0.0, 0.0]),
            base_axis: [0.0, 0.0, 1.0],
            limits: FINGER_LIMITS,
            lengths_m: FINGER_LENGTHS_M,
            masses_kg: FINGER_MASSES_KG,
        },
        Finger {
            base: ([-0.0182, 0.019333, -0.045987], [0.0, -1.65806278, -1.5707963259]),
            base_axis: [-1.0, 0.0, 0.0],
            limits: [(0.263, 1.396), (-0.105, 1.163), (-0.189, 1.644), (-0.162, 1.719)],
            // Thumb joint 0 -> 1 is an offset, not a length along z: see below.
            lengths_m: [0.0, 0.0177, 0.0514, 0.0423],
            masses_kg: [0.0176, 0.0119, 0.038, 0.0556],
        },
    ]
}

fn revolute(
    name: String,
    parent: &str,
    child: &str,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    limits: (f64, f64),
) -> JointSpec {
    JointSpec {
        name,
        parent: parent.into(),
        child: child.into(),
        xyz,
        rpy,
        axis,
        kind: JointKindSpec::Revolute {
            lower_rad: limits.0,
            upper_rad: limits.1,
            effort_nm: EFFORT_NM,
            velocity_rad_s: VELOCITY_RAD_S,
        },
    }
}

pub(super) fn add(spec: &mut RobotSpec, taxels: Option<&TaxelLayout>) {
    let r = FINGERTIP_RADIUS_M;
    let fingers = fingers();
    let finger_mass: f64 = fingers.iter().flat_map(|f| f.masses_kg).sum();
    spec.link(LinkSpec::frame("hand_root"));
    spec.joint(JointSpec::fixed("hand_root-palm", "hand_root", "palm", [0.0, 0.0, PALM_HEIGHT_M], [0.0; 3]));
    spec.link(LinkSpec::body(
        "palm",
        HAND_MASS_KG - finger_mass,
        vec![Geom::new([-0.0093, 0.0, -0.0475], [0.0; 3], Prim::Box { size_m: [0.0408, 0.113, 0.095] })],
        "black",
    ));
    spec.joint(JointSpec::fixed("palm-hand_tcp", "palm", "hand_tcp", [0.0111, 0.0, -0.0475], [0.0; 3]));
    spec.link(LinkSpec::frame("hand_tcp"));

    for (f, (name, finger)) in crate::urdf_gen::FINGERS.iter().zip(&fingers).enumerate() {
        let link = |j: usize| format!("{name}_link_{j}");
        let is_thumb = f == 3;
        for j in 0..4 {
            let parent = if j == 0 { "palm".to_string() } else { link(j - 1) };
            let (xyz, rpy, axis) = if j == 0 {
                (finger.base.0, finger.base.1, finger.base_axis)
            } else if is_thumb && j == 1 {
                ([-0.027, 0.005, 0.0399], [0.0; 3], [0.0, 0.0, 1.0])
            } else {
                ([0.0, 0.0, finger.lengths_m[j - 1]], [0.0; 3], [0.0, 1.0, 0.0])
            };
            spec.joint(revolute(format!("{name}_joint_{j}"), &parent, &link(j), xyz, rpy, axis, finger.limits[j]));
            let geom = if is_thumb && j == 0 {
                Geom::new([-0.0179, 0.009, 0.0145], [0.0; 3], Prim::Box { size_m: [0.0358, 0.034, 0.0455] })
            } else {
                Geom::capsule_between([0.0; 3], [0.0, 0.0, finger.lengths_m[j]], r)
            };
            let color = if j == 3 { "white" } else { "black" };
            spec.link(LinkSpec::body(link(j), finger.masses_kg[j], vec![geom], color));
        }
        let tip = format!("{name}_tip");
        spec.joint(JointSpec::fixed(
            format!("{name}_tip_joint"),
            &link(3),
            &tip,
            [0.0, 0.0, finger.lengths_m[3]],
            [0.0; 3],
        ));
        spec.link(LinkSpec::frame(&tip));
        if let Some(layout) = taxels {
            for k in 0..layout.count() {
                let (p, rot) = layout.taxel_in_tip(k);
                let (roll, pitch, yaw) = rot.euler_angles();
                let taxel = format!("{name}_taxel_{k}");
                spec.joint(JointSpec::fixed(
                    format!("{taxel}_joint"),
                    &tip,
                    &taxel,
                    [p.x, p.y, p.z],
                    [roll, pitch, yaw],
                ));
                spec.link(LinkSpec::frame(&taxel));
            }
        }
    }
}
