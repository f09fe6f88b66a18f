//! The UR5 (CB3): joint origins, axes and limits of the official description; link masses of
//! the official description; collision primitives (capsules around each link's housing and
//! tube) chosen to enclose the real links.

use std::f64::consts::{FRAC_PI_2, PI};

use super::{Geom, JointKindSpec, JointSpec, LinkSpec, Prim, RobotSpec};

pub(super) const COMMENT: &str = "UR5 (CB3): joint origins and limits of the official description \
(DH d1 = 0.089159, a2 = -0.425, a3 = -0.39225, d4 = 0.10915, d5 = 0.09465, d6 = 0.0823 m).
Frames: base_link (root, REP 103), base (the controller's base frame: base_link turned by pi about z;
RTDE's TCP pose is expressed in it), tool0 (the tool flange, as the controller's TCP with zero offset).
Link masses as the official description; inertias of solid primitives; collision primitives enclose the links.";

const TWO_PI: f64 = 2.0 * PI;
const SHOULDER_EFFORT_NM: f64 = 150.0;
const WRIST_EFFORT_NM: f64 = 28.0;
const VELOCITY_RAD_S: f64 = 3.15;

/// A revolute joint with symmetric limits; `origin` is (xyz, rpy).
fn revolute(
    name: &str,
    (parent, child): (&str, &str),
    (xyz, rpy): ([f64; 3], [f64; 3]),
    axis: [f64; 3],
    limit_rad: f64,
    effort_nm: f64,
) -> JointSpec {
    JointSpec {
        name: name.into(),
        parent: parent.into(),
        child: child.into(),
        xyz,
        rpy,
        axis,
        kind: JointKindSpec::Revolute {
            lower_rad: -limit_rad,
            upper_rad: limit_rad,
            effort_nm,
            velocity_rad_s: VELOCITY_RAD_S,
        },
    }
}

pub(super) fn add(spec: &mut RobotSpec) {
    const Y: [f64; 3] = [0.0, 1.0, 0.0];
    const Z: [f64; 3] = [0.0, 0.0, 1.0];
    spec.link(LinkSpec::body(
        "base_link",
        4.0,
        vec![Geom::new([0.0, 0.0, 0.043], [0.0; 3], Prim::Cylinder { radius_m: 0.076, length_m: 0.086 })],
        "grey",
    ));
    spec.joint(JointSpec::fixed("base_link-base_fixed_joint", "base_link", "base", [0.0; 3], [0.0, 0.0, PI]));
    spec.link(LinkSpec::frame("base"));
    spec.joint(revolute(
        "shoulder_pan_joint",
        ("base_link", "shoulder_link"),
        ([0.0, 0.0, 0.089159], [0.0; 3]),
        Z,
        TWO_PI,
        SHOULDER_EFFORT_NM,
    ));
    // Pan motor housing, extended towards the lift motor.
    spec.link(LinkSpec::body(
        "shoulder_link",
        3.7,
        vec![Geom::capsule_between([0.0, 0.0, 0.0], [0.0, 0.06, 0.0], 0.06)],
        "blue",
    ));
    spec.joint(revolute(
        "shoulder_lift_joint",
        ("shoulder_link", "upper_arm_link"),
        ([0.0, 0.13585, 0.0], [0.0, FRAC_PI_2, 0.0]),
        Y,
        TWO_PI,
        SHOULDER_EFFORT_NM,
    ));
    // Lift motor housing and the upper arm tube up to the elbow.
    spec.link(LinkSpec::body(
        "upper_arm_link",
        8.393,
        vec![Geom::capsule_between([0.0, 0.0, 0.0], [0.0, 0.0, 0.425], 0.06)],
        "grey",
    ));
    spec.joint(revolute(
        "elbow_joint",
        ("upper_arm_link", "forearm_link"),
        ([0.0, -0.1197, 0.425], [0.0; 3]),
        Y,
        PI,
        SHOULDER_EFFORT_NM,
    ));
    spec.link(LinkSpec::body(
        "forearm_link",
        2.275,
        vec![Geom::capsule_between([0.0, 0.0, 0.0], [0.0, 0.0, 0.39225], 0.05)],
        "grey",
    ));
    spec.joint(revolute(
        "wrist_1_joint",
        ("forearm_link", "wrist_1_link"),
        ([0.0, 0.0, 0.39225], [0.0, FRAC_PI_2, 0.0]),
        Y,
        TWO_PI,
        WRIST_EFFORT_NM,
    ));
    spec.link(LinkSpec::body(
        "wrist_1_link",
        1.219,
        vec![Geom::capsule_between([0.0, 0.0, 0.0], [0.0, 0.05, 0.0], 0.045)],
        "blue",
    ));
    spec.joint(revolute(
        "wrist_2_joint",
        ("wrist_1_link", "wrist_2_link"),
        ([0.0, 0.093, 0.0], [0.0; 3]),
        Z,
        TWO_PI,
        WRIST_EFFORT_NM,
    ));
    spec.link(LinkSpec::body(
        "wrist_2_link",
        1.219,
        vec![Geom::capsule_between([0.0, 0.0, 0.0], [0.0, 0.0, 0.05], 0.045)],
        "blue",
    ));
    spec.joint(revolute(
        "wrist_3_joint",
        ("wrist_2_link", "wrist_3_link"),
        ([0.0, 0.0, 0.09465], [0.0; 3]),
        Y,
        TWO_PI,
        WRIST_EFFORT_NM,
    ));
    spec.link(LinkSpec::body(
        "wrist_3_link",
        0.1879,
        vec![Geom::capsule_between([0.0, 0.0, 0.0], [0.0, 0.045, 0.0], 0.04)],
        "grey",
    ));
    spec.joint(JointSpec::fixed(
        "wrist_3_link-tool0_fixed_joint",
        "wrist_3_link",
        "tool0",
        [0.0, 0.0823, 0.0],
        [-FRAC_PI_2, 0.0, 0.0],
    ));
    spec.link(LinkSpec::frame("tool0"));
}
