//! Acceptance 2: Allegro fingertip positions at the home pose and at the joint limits match
//! values computed by hand from the URDF chain, and every taxel frame lies on the fingertip
//! surface with its z axis along the outward normal.

use nalgebra::{Matrix3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_kinematics::{Model, collision::closest_points_segments, names};

const SPLAY: f64 = 5.0 * std::f64::consts::PI / 180.0;
/// Knuckle, proximal, medial, distal-to-tip lengths of index/middle/ring (m).
const L: [f64; 4] = [0.0164, 0.054, 0.0384, 0.0267];

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Tip of index (f = 0), middle (1) or ring (2) in the palm frame: the flexion joints bend
/// the finger in the x–z plane of the knuckle frame, a planar chain.
fn finger_tip(f: usize, q: [f64; 4]) -> Vector3<f64> {
    let (base, splay) = match f {
        0 => (Vector3::new(0.0, 0.0435, -0.001542), -SPLAY),
        1 => (Vector3::new(0.0, 0.0, 0.0007), 0.0),
        _ => (Vector3::new(0.0, -0.0435, -0.001542), SPLAY),
    };
    let (a1, a2, a3) = (q[1], q[1] + q[2], q[1] + q[2] + q[3]);
    let planar = Vector3::new(
        L[1] * a1.sin() + L[2] * a2.sin() + L[3] * a3.sin(),
        0.0,
        L[0] + L[1] * a1.cos() + L[2] * a2.cos() + L[3] * a3.cos(),
    );
    base + rx(splay) * rz(q[0]) * planar
}

/// Thumb tip in the palm frame, multiplying out the thumb's chain as the URDF states it.
fn thumb_tip(q: [f64; 4]) -> Vector3<f64> {
    let base = Vector3::new(-0.0182, 0.019333, -0.045987);
    let r_base = rz(-1.5707963259) * ry(-1.65806278) * rx(0.0);
    // Joint 0 turns about −x.
    let r0 = rx(-q[0]);
    let p1 = Vector3::new(-0.027, 0.005, 0.0399);
    let tip_from_1 = rz(q[1])
        * (Vector3::new(0.0, 0.0, 0.0177)
            + ry(q[2]) * (Vector3::new(0.0, 0.0, 0.0514) + ry(q[3]) * Vector3::new(0.0, 0.0, 0.0423)));
    base + r_base * r0 * (p1 + tip_from_1)
}

fn hand_tips(model: &Model, q_hand: &[f64; 16]) -> Vec<Vector3<f64>> {
    let palm = model.frame(names::PALM).expect("palm");
    let mut q = model.reference_configuration();
    for (j, name) in names::HAND_JOINTS.iter().enumerate() {
        q[model.dof_index(name).expect("hand joint")] = q_hand[j];
    }
    let mut poses = model.new_poses();
    model.forward_kinematics(&q, &mut poses).expect("fk");
    names::FINGERTIPS.iter().map(|t| poses.relative(palm, model.frame(t).expect("tip")).translation.vector).collect()
}

fn expected_tips(q: &[f64; 16]) -> Vec<Vector3<f64>> {
    let f = |i: usize| [q[4 * i], q[4 * i + 1], q[4 * i + 2], q[4 * i + 3]];
    vec![finger_tip(0, f(0)), finger_tip(1, f(1)), finger_tip(2, f(2)), thumb_tip(f(3))]
}

fn assert_tips(model: &Model, q: &[f64; 16], what: &str) {
    let got = hand_tips(model, q);
    for (i, (g, e)) in got.iter().zip(expected_tips(q)).enumerate() {
        assert!((g - e).norm() < 1e-12, "{what}: {} tip {g:?} vs hand-computed {e:?}", names::FINGERS[i]);
    }
}

fn limits(model: &Model) -> Vec<(f64, f64)> {
    names::HAND_JOINTS
        .iter()
        .map(|n| {
            model.dof_joint(model.dof_index(n).expect("joint")).limits.map(|l| (l.lower, l.upper)).expect("bounded")
        })
        .collect()
}

#[test]
fn home_pose_fingertips() {
    for model in [Model::allegro_right().expect("hand"), Model::ur5_allegro().expect("assembly")] {
        // Home: every joint at zero, except the thumb's base rotation at its lower limit.
        let mut q = [0.0; 16];
        q[12] = 0.263;
        assert_tips(&model, &q, "home");
        // The straight fingers' tips, worked out on paper: 0.1355 m along the 5°-splayed axis.
        let tips = hand_tips(&model, &q);
        let (s, c) = SPLAY.sin_cos();
        let index = Vector3::new(0.0, 0.0435 + 0.1355 * s, -0.001542 + 0.1355 * c);
        assert!((tips[0] - index).norm() < 1e-12);
        assert!((tips[0] - Vector3::new(0.0, 0.055309597, 0.133442383)).norm() < 1e-6);
        assert!((tips[1] - Vector3::new(0.0, 0.0, 0.1362)).norm() < 1e-12);
        assert!((tips[2] - Vector3::new(0.0, -0.055309597, 0.133442383)).norm() < 1e-6);
    }
}

#[test]
fn fingertips_at_the_joint_limits() {
    let model = Model::ur5_allegro().expect("assembly");
    let lim = limits(&model);
    let lower: [f64; 16] = std::array::from_fn(|j| lim[j].0);
    let upper: [f64; 16] = std::array::from_fn(|j| lim[j].1);
    assert_tips(&model, &lower, "lower limits");
    assert_tips(&model, &upper, "upper limits");
    // Mixed corners: each finger at alternate limits.
    let mixed: [f64; 16] = std::array::from_fn(|j| if j % 2 == 0 { lim[j].0 } else { lim[j].1 });
    assert_tips(&model, &mixed, "mixed limits");
    // Flexion closes the fingers towards the palm side (+x of the palm).
    let mut grasp = [0.0; 16];
    grasp[12] = 0.263;
    for f in 0..3 {
        grasp[4 * f + 1] = 0.8;
        grasp[4 * f + 2] = 0.8;
    }
    let tips = hand_tips(&model, &grasp);
    for tip in &tips[..3] {
        assert!(tip.x > 0.05, "flexed fingertip {tip:?} should be on the palm side");
    }
}

#[test]
fn limits_are_the_vendor_ones() {
    let model = Model::ur5_allegro().expect("assembly");
    let expected = [
        (-0.47, 0.47),
        (-0.196, 1.61),
        (-0.174, 1.709),
        (-0.227, 1.618),
        (-0.47, 0.47),
        (-0.196, 1.61),
        (-0.174, 1.709),
        (-0.227, 1.618),
        (-0.47, 0.47),
        (-0.196, 1.61),
        (-0.174, 1.709),
        (-0.227, 1.618),
        (0.263, 1.396),
        (-0.105, 1.163),
        (-0.189, 1.644),
        (-0.162, 1.719),
    ];
    assert_eq!(limits(&model), expected);
    let arm: Vec<(f64, f64)> = names::ARM_JOINTS
        .iter()
        .map(|n| {
            model.dof_joint(model.dof_index(n).expect("joint")).limits.map(|l| (l.lower, l.upper)).expect("bounded")
        })
        .collect();
    let tau = 2.0 * std::f64::consts::PI;
    let pi = std::f64::consts::PI;
    assert_eq!(arm, vec![(-tau, tau), (-tau, tau), (-pi, pi), (-tau, tau), (-tau, tau), (-tau, tau)]);
    // Joint vector order: arm, then hand in 4·finger + joint order.
    let order: Vec<&str> = model.dof_names().collect();
    let expected_order: Vec<&str> = names::ARM_JOINTS.iter().chain(names::HAND_JOINTS.iter()).copied().collect();
    assert_eq!(order, expected_order);
}

#[test]
fn taxel_frames_lie_on_the_fingertip_surface() {
    let model = Model::ur5_allegro().expect("assembly");
    let collision = teleop_kinematics::CollisionModel::new(&model);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let limits: Vec<(f64, f64)> = model.limits().collect();
    let mut poses = model.new_poses();
    let mut q = model.reference_configuration();
    let mut seen = 0;
    for trial in 0..50 {
        if trial > 0 {
            for (v, &(lo, hi)) in q.iter_mut().zip(&limits) {
                *v = rng.random_range(lo..hi);
            }
        }
        model.forward_kinematics(&q, &mut poses).expect("fk");
        for (f, finger) in names::FINGERS.iter().enumerate() {
            let distal = model.frame(&format!("{finger}_link_3")).expect("distal link");
            let tip = model.frame(names::FINGERTIPS[f]).expect("tip");
            // The fingertip surface: the distal link's collision capsule.
            let caps: Vec<_> = collision.capsules().iter().filter(|c| c.link == distal).collect();
            assert_eq!(caps.len(), 1, "{finger}: one capsule on the distal phalanx");
            let (a, b) = caps[0].world_segment(poses.get(distal));
            for k in 0..4 {
                let name = names::taxel_frame(f, k).expect("finger index");
                let taxel = poses.get(model.frame(&name).expect("taxel frame"));
                let p = Point3::from(taxel.translation.vector);
                let (on_axis, _) = closest_points_segments(&a, &b, &p, &p);
                let radial = p - on_axis;
                assert!((radial.norm() - caps[0].radius_m).abs() < 1e-9, "{name}: {} m from the axis", radial.norm());
                let z = taxel.rotation * Vector3::z();
                assert!((z - radial.normalize()).norm() < 1e-9, "{name}: z is not the outward normal");
                // On the palmar side (+x of the tip frame): where the fingertip touches.
                let local = poses.relative(tip, model.frame(&name).expect("taxel"));
                assert!(local.translation.x > 0.005, "{name} not on the palmar side");
                seen += 1;
            }
        }
    }
    assert_eq!(seen, 50 * 16);
}

#[test]
fn masses_make_a_plausible_body() {
    let model = Model::ur5_allegro().expect("assembly");
    let total: f64 = model.links().iter().filter_map(|l| l.inertial.as_ref()).map(|i| i.mass_kg).sum();
    let arm = 4.0 + 3.7 + 8.393 + 2.275 + 1.219 + 1.219 + 0.1879;
    assert!((total - arm - 1.1 - 0.05).abs() < 1e-6, "total mass {total}");
    for link in model.links() {
        let has_geometry = !link.collisions.is_empty();
        assert_eq!(link.inertial.is_some(), has_geometry, "{}: bodies have mass, frames have none", link.name);
        if let Some(i) = &link.inertial {
            // Positive definite inertia satisfying the triangle inequality.
            let e = i.inertia.symmetric_eigenvalues();
            assert!(e.iter().all(|&v| v > 0.0), "{}: inertia {e:?}", link.name);
            assert!(e[0] + e[1] >= e[2] - 1e-12 && e[1] + e[2] >= e[0] - 1e-12 && e[0] + e[2] >= e[1] - 1e-12);
        }
    }
}
