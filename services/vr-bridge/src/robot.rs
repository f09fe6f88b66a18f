//! The robot as the page draws it: links, the joint tree, and the URDF's primitive shapes
//! (capsules, cylinders, boxes, spheres), read from the URDF once at start and sent to every
//! page. The page poses the links from the joint states with the same forward kinematics as
//! [`RobotModel::link_poses`] (joint origin, then rotation about or translation along the axis).
//!
//! Mesh geometry in the URDF is skipped (and counted): the page has no mesh files, and the
//! collision primitives are what the arm's safety reasons about anyway.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::error::RobotError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JointKind {
    Fixed,
    Revolute,
    Prismatic,
}

/// Which live stream moves a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JointSource {
    Arm,
    Hand,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    pub axis: [f64; 3],
    /// Stream and index of its position; `None` for fixed joints and unmapped ones (drawn at 0).
    pub source: Option<(JointSource, usize)>,
    /// Mimic: position = multiplier · position of joint `mimic.0` + offset.
    pub mimic: Option<(usize, f64, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum Shape {
    Box { size: [f64; 3] },
    Cylinder { radius: f64, length: f64 },
    Capsule { radius: f64, length: f64 },
    Sphere { radius: f64 },
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinkShape {
    pub link: usize,
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    #[serde(flatten)]
    pub shape: Shape,
}

/// Everything the page needs to draw the robot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotModel {
    pub name: String,
    pub links: Vec<String>,
    /// Topological order: a joint's parent link is posed before it.
    pub joints: Vec<Joint>,
    pub shapes: Vec<LinkShape>,
    pub root: usize,
    /// Where it was read from (for the panel and logs).
    pub source: String,
    /// Mesh geometries that were skipped.
    pub skipped_meshes: usize,
    /// Configured joint names that the URDF does not have.
    pub unmapped: Vec<String>,
}

/// Finds `path`: as given, else relative to the source tree's root (for running from a
/// checkout without a config file).
#[must_use]
pub fn resolve(path: &Path) -> PathBuf {
    if path.is_absolute() || path.exists() {
        return path.to_path_buf();
    }
    let in_tree = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(path);
    if in_tree.exists() { in_tree } else { path.to_path_buf() }
}

fn pose_of(p: &urdf_rs::Pose) -> ([f64; 3], [f64; 3]) {
    (p.xyz.0, p.rpy.0)
}

fn shape_of(g: &urdf_rs::Geometry) -> Option<Shape> {
    Some(match g {
        urdf_rs::Geometry::Box { size } => Shape::Box { size: size.0 },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder { radius: *radius, length: *length },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule { radius: *radius, length: *length },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
        urdf_rs::Geometry::Mesh { .. } => return None,
    })
}

/// A configured joint name in the URDF: exact, else the one joint whose name ends with it
/// (assemblies often prefix the hand's joints).
fn find_joint(urdf: &urdf_rs::Robot, name: &str) -> Option<String> {
    if urdf.joints.iter().any(|j| j.name == name) {
        return Some(name.to_owned());
    }
    let mut hits = urdf.joints.iter().filter(|j| j.name.ends_with(name));
    match (hits.next(), hits.next()) {
        (Some(j), None) => Some(j.name.clone()),
        _ => None,
    }
}

impl RobotModel {
    pub fn from_file(path: &Path, arm_joints: &[String], hand_joints: &[String]) -> Result<Self, RobotError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| RobotError::Read { path: path.to_path_buf(), source })?;
        let mut model = Self::from_urdf_str(&text, arm_joints, hand_joints)?;
        model.source = path.display().to_string();
        Ok(model)
    }

    pub fn from_urdf_str(text: &str, arm_joints: &[String], hand_joints: &[String]) -> Result<Self, RobotError> {
        let urdf = urdf_rs::read_from_string(text).map_err(|e| RobotError::Parse(e.to_string()))?;
        let links: Vec<String> = urdf.links.iter().map(|l| l.name.clone()).collect();
        let link_index = |name: &str, joint: &str| {
            links
                .iter()
                .position(|l| l == name)
                .ok_or_else(|| RobotError::UnknownLink { joint: joint.into(), link: name.into() })
        };
        let mut source_of = std::collections::HashMap::new();
        let mut unmapped = Vec::new();
        for (src, names) in [(JointSource::Arm, arm_joints), (JointSource::Hand, hand_joints)] {
            for (i, n) in names.iter().enumerate() {
                match find_joint(&urdf, n) {
                    Some(found) => {
                        source_of.insert(found, (src, i));
                    }
                    None => unmapped.push(n.clone()),
                }
            }
        }
        let mut raw = Vec::with_capacity(urdf.joints.len());
        for j in &urdf.joints {
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => JointKind::Revolute,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                // Floating, planar and spherical joints have no single position: drawn fixed.
                _ => JointKind::Fixed,
            };
            let (xyz, rpy) = pose_of(&j.origin);
            raw.push(Joint {
                name: j.name.clone(),
                kind,
                parent: link_index(&j.parent.link, &j.name)?,
                child: link_index(&j.child.link, &j.name)?,
                xyz,
                rpy,
                axis: j.axis.xyz.0,
                source: if kind == JointKind::Fixed { None } else { source_of.get(&j.name).copied() },
                mimic: None,
            });
        }
        let is_child: Vec<bool> = (0..links.len()).map(|l| raw.iter().any(|j| j.child == l)).collect();
        let root = is_child.iter().position(|c| !c).ok_or(RobotError::NoRoot)?;
        // Breadth-first from the root, so every joint comes after the joint that poses its parent.
        let mut order = Vec::with_capacity(raw.len());
        let mut frontier = vec![root];
        while let Some(link) = frontier.pop() {
            for (i, j) in raw.iter().enumerate() {
                if j.parent == link && !order.contains(&i) {
                    order.push(i);
                    frontier.push(j.child);
                }
            }
        }
        let mut joints: Vec<Joint> = order.iter().map(|&i| raw[i].clone()).collect();
        for (k, j) in urdf.joints.iter().enumerate() {
            if let Some(m) = &j.mimic
                && let Some(pos) = order.iter().position(|&i| i == k)
                && let Some(target) = joints.iter().position(|x| x.name == m.joint)
            {
                joints[pos].mimic = Some((target, m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0)));
            }
        }
        let mut shapes = Vec::new();
        let mut skipped_meshes = 0;
        for (li, l) in urdf.links.iter().enumerate() {
            let collision: Vec<_> = l.collision.iter().map(|c| (&c.origin, &c.geometry)).collect();
            // Visual primitives only where a link has no collision geometry at all.
            let geometry = if collision.is_empty() {
                l.visual.iter().map(|v| (&v.origin, &v.geometry)).collect()
            } else {
                collision
            };
            for (origin, g) in geometry {
                match shape_of(g) {
                    Some(shape) => {
                        let (xyz, rpy) = pose_of(origin);
                        shapes.push(LinkShape { link: li, xyz, rpy, shape });
                    }
                    None => skipped_meshes += 1,
                }
            }
        }
        Ok(Self { name: urdf.name, links, joints, shapes, root, source: String::new(), skipped_meshes, unmapped })
    }

    /// Number of joints driven by each stream.
    #[must_use]
    pub fn mapped(&self, src: JointSource) -> usize {
        self.joints.iter().filter(|j| matches!(j.source, Some((s, _)) if s == src)).count()
    }

    /// Pose of every link in the root frame for these joint positions (missing values are 0).
    #[must_use]
    pub fn link_poses(&self, arm_rad: &[f64], hand_rad: &[f64]) -> Vec<Isometry3<f64>> {
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        let mut values = vec![0.0; self.joints.len()];
        for (k, j) in self.joints.iter().enumerate() {
            values[k] = match j.source {
                Some((JointSource::Arm, i)) => arm_rad.get(i).copied().unwrap_or(0.0),
                Some((JointSource::Hand, i)) => hand_rad.get(i).copied().unwrap_or(0.0),
                None => 0.0,
            };
        }
        for (k, j) in self.joints.iter().enumerate() {
            if let Some((m, mult, off)) = j.mimic {
                values[k] = mult * values[m] + off;
            }
            let origin = Isometry3::from_parts(
                Translation3::new(j.xyz[0], j.xyz[1], j.xyz[2]),
                UnitQuaternion::from_euler_angles(j.rpy[0], j.rpy[1], j.rpy[2]),
            );
            let axis = Vector3::from(j.axis);
            let motion = match j.kind {
                JointKind::Fixed => Isometry3::identity(),
                JointKind::Revolute => match Unit::try_new(axis, 1e-9) {
                    Some(a) => {
                        Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&a, values[k]))
                    }
                    None => Isometry3::identity(),
                },
                JointKind::Prismatic => {
                    Isometry3::from_parts(Translation3::from(axis * values[k]), UnitQuaternion::identity())
                }
            };
            poses[j.child] = poses[j.parent] * origin * motion;
        }
        poses
    }

    #[must_use]
    pub fn link(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l == name)
    }

    /// The description the page receives (JSON inside a binary frame; sent once).
    #[must_use]
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINK: &str = r#"<robot name="t">
      <link name="base"><collision><geometry><cylinder radius="0.06" length="0.1"/></geometry></collision></link>
      <link name="upper"><collision><origin xyz="0 0 0.2"/><geometry><capsule radius="0.05" length="0.4"/></geometry></collision>
        <visual><geometry><mesh filename="package://x/upper.dae"/></geometry></visual></link>
      <link name="tool"><visual><geometry><mesh filename="package://x/tool.dae"/></geometry></visual></link>
      <link name="finger"><visual><geometry><box size="0.02 0.02 0.05"/></geometry></visual></link>
      <joint name="tool_joint" type="fixed"><parent link="upper"/><child link="tool"/><origin xyz="0 0 0.4"/></joint>
      <joint name="shoulder_pan_joint" type="revolute"><parent link="base"/><child link="upper"/>
        <origin xyz="0 0 0.1"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="hand_joint_0.0" type="revolute"><parent link="tool"/><child link="finger"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>"#;

    #[test]
    fn reads_tree_shapes_and_mapping() {
        let arm = vec!["shoulder_pan_joint".to_string(), "missing_joint".to_string()];
        let hand = vec!["joint_0.0".to_string()];
        let m = RobotModel::from_urdf_str(TWO_LINK, &arm, &hand).expect("parses");
        assert_eq!(m.links[m.root], "base");
        assert_eq!(m.joints[0].name, "shoulder_pan_joint", "topological order");
        assert_eq!(m.shapes.len(), 3, "collision primitives, visual box where no collision");
        assert_eq!(m.skipped_meshes, 1, "the tool's visual mesh (upper's visual is shadowed by its collision)");
        assert_eq!(m.mapped(JointSource::Arm), 1);
        assert_eq!(m.mapped(JointSource::Hand), 1, "suffix match of a prefixed hand joint");
        assert_eq!(m.unmapped, vec!["missing_joint".to_string()]);
    }

    #[test]
    fn forward_kinematics_rotates_about_the_axis() {
        let arm = vec!["shoulder_pan_joint".to_string()];
        let m = RobotModel::from_urdf_str(TWO_LINK, &arm, &[]).expect("parses");
        let tool = m.link("tool").expect("tool");
        let p0 = m.link_poses(&[0.0], &[])[tool].translation.vector;
        assert!((p0 - Vector3::new(0.0, 0.0, 0.5)).norm() < 1e-12, "{p0}");
        // +90° about y swings the 0.4 m link from +z to +x.
        let p1 = m.link_poses(&[std::f64::consts::FRAC_PI_2], &[])[tool].translation.vector;
        assert!((p1 - Vector3::new(0.4, 0.0, 0.1)).norm() < 1e-9, "{p1}");
    }

    #[test]
    fn broken_urdf_is_an_error() {
        assert!(matches!(RobotModel::from_urdf_str("<robot", &[], &[]), Err(RobotError::Parse(_))));
        let bad = r#"<robot name="b"><link name="a"/><joint name="j" type="fixed"><parent link="a"/><child link="zz"/></joint></robot>"#;
        assert!(matches!(RobotModel::from_urdf_str(bad, &[], &[]), Err(RobotError::UnknownLink { .. })));
    }
}
