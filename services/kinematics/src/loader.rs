//! urdf-rs document → validated [`Model`]. One check per concern, each failing with the
//! [`ModelError`] that names the file, the element and the problem.

use std::collections::{HashMap, HashSet, VecDeque};

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::ModelError;
use crate::model::{Geometry, Inertial, Joint, JointId, JointKind, JointLimits, Link, LinkId, Model, Shape};

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn finite(&self, element: impl FnOnce() -> String, values: &[f64]) -> Result<(), ModelError> {
        match values.iter().find(|v| !v.is_finite()) {
            None => Ok(()),
            Some(&value) => Err(ModelError::NonFinite { file: self.file.to_string(), element: element(), value }),
        }
    }

    fn pose(&self, element: impl Fn() -> String, pose: &urdf_rs::Pose) -> Result<Isometry3<f64>, ModelError> {
        self.finite(|| format!("{} xyz", element()), &pose.xyz.0)?;
        self.finite(|| format!("{} rpy", element()), &pose.rpy.0)?;
        let [x, y, z] = pose.xyz.0;
        let [r, p, yaw] = pose.rpy.0;
        // URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z.
        Ok(Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw)))
    }
}

pub(crate) fn build(robot: urdf_rs::Robot, file: &str) -> Result<Model, ModelError> {
    let cx = Ctx { file };
    let err_file = || file.to_string();
    if robot.links.is_empty() {
        return Err(ModelError::NoLinks { file: err_file() });
    }

    // Names.
    let mut link_index: HashMap<&str, usize> = HashMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        if link_index.insert(l.name.as_str(), i).is_some() {
            return Err(ModelError::DuplicateLink { file: err_file(), name: l.name.clone() });
        }
    }
    let mut joint_names: HashSet<&str> = HashSet::new();
    for j in &robot.joints {
        if !joint_names.insert(j.name.as_str()) {
            return Err(ModelError::DuplicateJoint { file: err_file(), name: j.name.clone() });
        }
    }

    // References, mimic targets and joint types.
    let mut parent_of: Vec<Option<usize>> = vec![None; robot.links.len()]; // link -> joint (document index)
    for (ji, j) in robot.joints.iter().enumerate() {
        let find = |name: &str, role: &'static str| {
            link_index.get(name).copied().ok_or_else(|| ModelError::MissingLink {
                file: err_file(),
                joint: j.name.clone(),
                role,
                link: name.to_string(),
            })
        };
        let p = find(&j.parent.link, "parent")?;
        let c = find(&j.child.link, "child")?;
        if let Some(m) = &j.mimic {
            if !joint_names.contains(m.joint.as_str()) {
                return Err(ModelError::MissingJoint {
                    file: err_file(),
                    joint: j.name.clone(),
                    target: m.joint.clone(),
                });
            }
            return Err(ModelError::Unsupported {
                file: err_file(),
                joint: j.name.clone(),
                what: format!("mimic (of '{}')", m.joint),
            });
        }
        if p == c {
            return Err(ModelError::Loop {
                file: err_file(),
                detail: format!("joint '{}' has link '{}' as both parent and child", j.name, j.parent.link),
                joints: vec![j.name.clone()],
            });
        }
        if let Some(other) = parent_of[c] {
            let other = &robot.joints[other].name;
            return Err(ModelError::Loop {
                file: err_file(),
                detail: format!("link '{}' is the child of both joints '{other}' and '{}'", j.child.link, j.name),
                joints: vec![other.clone(), j.name.clone()],
            });
        }
        parent_of[c] = Some(ji);
    }

    // Tree shape: one root, no cycle, everything reachable.
    let parent_link = |l: usize| parent_of[l].map(|ji| link_index[robot.joints[ji].parent.link.as_str()]);
    for start in 0..robot.links.len() {
        // Walking up from any link ends at a root unless it enters a cycle.
        let mut seen = vec![start];
        let mut at = start;
        while let Some(p) = parent_link(at) {
            if let Some(pos) = seen.iter().position(|&s| s == p) {
                let cycle = &seen[pos..];
                let joints: Vec<String> =
                    cycle.iter().filter_map(|&l| parent_of[l].map(|ji| robot.joints[ji].name.clone())).collect();
                let links: Vec<&str> = cycle.iter().map(|&l| robot.links[l].name.as_str()).collect();
                return Err(ModelError::Loop {
                    file: err_file(),
                    detail: format!("links {} form a cycle through joints {}", links.join(" -> "), joints.join(", ")),
                    joints,
                });
            }
            seen.push(p);
            at = p;
        }
    }
    let roots: Vec<usize> = (0..robot.links.len()).filter(|&l| parent_of[l].is_none()).collect();
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        children[link_index[j.parent.link.as_str()]].push(ji);
    }
    let subtree = |root: usize| {
        let mut n = 0usize;
        let mut stack = vec![root];
        while let Some(l) = stack.pop() {
            n += 1;
            stack.extend(children[l].iter().map(|&ji| link_index[robot.joints[ji].child.link.as_str()]));
        }
        n
    };
    // The root is the parentless link carrying the largest tree; any other is disconnected.
    let root = *roots.iter().max_by_key(|&&r| (subtree(r), std::cmp::Reverse(r))).unwrap_or(&0);
    if let Some(&other) = roots.iter().find(|&&r| r != root) {
        return Err(ModelError::Disconnected {
            file: err_file(),
            link: robot.links[other].name.clone(),
            root: robot.links[root].name.clone(),
        });
    }

    // Topological order (breadth first from the root, children in document order).
    let mut order = Vec::with_capacity(robot.links.len());
    let mut queue = VecDeque::from([root]);
    while let Some(l) = queue.pop_front() {
        order.push(l);
        let mut kids: Vec<usize> = children[l].clone();
        kids.sort_unstable();
        queue.extend(kids.iter().map(|&ji| link_index[robot.joints[ji].child.link.as_str()]));
    }
    let mut new_id = vec![usize::MAX; robot.links.len()];
    for (new, &old) in order.iter().enumerate() {
        new_id[old] = new;
    }

    // Joints.
    let mut joints = Vec::with_capacity(robot.joints.len());
    let mut dofs = Vec::new();
    for (ji, j) in robot.joints.iter().enumerate() {
        let kind = match j.joint_type {
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            urdf_rs::JointType::Revolute => JointKind::Revolute,
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            ref other => {
                return Err(ModelError::Unsupported {
                    file: err_file(),
                    joint: j.name.clone(),
                    what: format!("joint type {other:?}"),
                });
            }
        };
        let origin = cx.pose(|| format!("joint '{}' <origin>", j.name), &j.origin)?;
        let axis_raw = Vector3::from(j.axis.xyz.0);
        cx.finite(|| format!("joint '{}' <axis xyz>", j.name), axis_raw.as_slice())?;
        let axis = if kind.is_movable() {
            Unit::try_new(axis_raw, 1e-9)
                .ok_or_else(|| ModelError::ZeroAxis { file: err_file(), joint: j.name.clone() })?
        } else {
            Unit::try_new(axis_raw, 1e-9).unwrap_or_else(Vector3::x_axis)
        };
        let limits = match kind {
            JointKind::Revolute | JointKind::Prismatic => Some(check_limits(&cx, &j.name, &j.limit)?),
            JointKind::Fixed | JointKind::Continuous => None,
        };
        let dof = kind.is_movable().then(|| {
            dofs.push(JointId(ji));
            dofs.len() - 1
        });
        joints.push(Joint {
            name: j.name.clone(),
            kind,
            parent: LinkId(new_id[link_index[j.parent.link.as_str()]]),
            child: LinkId(new_id[link_index[j.child.link.as_str()]]),
            origin,
            axis,
            limits,
            dof,
        });
    }

    // Links, in topological order.
    let mut links = Vec::with_capacity(order.len());
    for &old in &order {
        let l = &robot.links[old];
        let parent_joint = parent_of[old];
        let mut kids: Vec<usize> = children[old].clone();
        kids.sort_unstable();
        links.push(Link {
            name: l.name.clone(),
            parent: parent_joint.map(|ji| joints[ji].parent),
            parent_joint: parent_joint.map(JointId),
            children: kids.iter().map(|&ji| joints[ji].child).collect(),
            inertial: inertial(&cx, l)?,
            collisions: l
                .collision
                .iter()
                .map(|c| shape(&cx, &l.name, "<collision>", &c.origin, &c.geometry))
                .collect::<Result<_, _>>()?,
            visuals: l
                .visual
                .iter()
                .map(|v| shape(&cx, &l.name, "<visual>", &v.origin, &v.geometry))
                .collect::<Result<_, _>>()?,
        });
    }

    Ok(Model::from_parts(file.to_string(), robot.name.clone(), links, joints, dofs))
}

fn check_limits(cx: &Ctx<'_>, joint: &str, l: &urdf_rs::JointLimit) -> Result<JointLimits, ModelError> {
    let file = || cx.file.to_string();
    cx.finite(|| format!("joint '{joint}' <limit lower>"), &[l.lower])?;
    cx.finite(|| format!("joint '{joint}' <limit upper>"), &[l.upper])?;
    for (what, v) in [("effort", l.effort), ("velocity", l.velocity)] {
        if v.is_nan() {
            return Err(ModelError::NonFinite {
                file: file(),
                element: format!("joint '{joint}' <limit {what}>"),
                value: v,
            });
        }
        if v < 0.0 {
            return Err(ModelError::NegativeLimit { file: file(), joint: joint.to_string(), what, value: v });
        }
    }
    if l.lower > l.upper {
        return Err(ModelError::ReversedLimits {
            file: file(),
            joint: joint.to_string(),
            lower: l.lower,
            upper: l.upper,
        });
    }
    if l.lower == l.upper {
        return Err(ModelError::EmptyLimits { file: file(), joint: joint.to_string(), value: l.lower });
    }
    Ok(JointLimits { lower: l.lower, upper: l.upper, effort: l.effort, velocity: l.velocity })
}

fn inertial(cx: &Ctx<'_>, l: &urdf_rs::Link) -> Result<Option<Inertial>, ModelError> {
    let i = &l.inertial;
    let origin = cx.pose(|| format!("link '{}' <inertial><origin>", l.name), &i.origin)?;
    let t = &i.inertia;
    let values = [i.mass.value, t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz];
    cx.finite(|| format!("link '{}' <inertial>", l.name), &values)?;
    let bad =
        |problem: String| ModelError::InvalidInertial { file: cx.file.to_string(), link: l.name.clone(), problem };
    if i.mass.value < 0.0 {
        return Err(bad(format!("negative mass {}", i.mass.value)));
    }
    if t.ixx < 0.0 || t.iyy < 0.0 || t.izz < 0.0 {
        return Err(bad("negative principal moment".into()));
    }
    if i.mass.value == 0.0 {
        return Ok(None);
    }
    let inertia = Matrix3::new(t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz);
    Ok(Some(Inertial { mass_kg: i.mass.value, origin, inertia }))
}

fn shape(
    cx: &Ctx<'_>,
    link: &str,
    element: &'static str,
    origin: &urdf_rs::Pose,
    g: &urdf_rs::Geometry,
) -> Result<Shape, ModelError> {
    let origin = cx.pose(|| format!("link '{link}' {element}<origin>"), origin)?;
    let bad = |problem: String| ModelError::InvalidGeometry {
        file: cx.file.to_string(),
        link: link.to_string(),
        element,
        problem,
    };
    let positive = |what: &str, v: f64| {
        if v.is_finite() && v > 0.0 { Ok(v) } else { Err(bad(format!("{what} must be positive and finite, is {v}"))) }
    };
    let geometry = match g {
        urdf_rs::Geometry::Box { size } => Geometry::Box {
            half_extents_m: Vector3::new(
                positive("box size x", size[0])? / 2.0,
                positive("box size y", size[1])? / 2.0,
                positive("box size z", size[2])? / 2.0,
            ),
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Geometry::Cylinder {
            radius_m: positive("cylinder radius", *radius)?,
            length_m: positive("cylinder length", *length)?,
        },
        urdf_rs::Geometry::Capsule { radius, length } => {
            // A capsule of zero length is a sphere: allowed.
            if !(length.is_finite() && *length >= 0.0) {
                return Err(bad(format!("capsule length must be finite and not negative, is {length}")));
            }
            Geometry::Capsule { radius_m: positive("capsule radius", *radius)?, length_m: *length }
        }
        urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius_m: positive("sphere radius", *radius)? },
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let s = scale.map_or([1.0; 3], |s| s.0);
            for v in s {
                positive("mesh scale", v)?;
            }
            Geometry::Mesh { filename: filename.clone(), scale: Vector3::from(s) }
        }
    };
    Ok(Shape { origin, geometry })
}
