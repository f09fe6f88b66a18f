//! Acceptance 1: forward kinematics from the URDF agrees with the closed-form DH forward
//! kinematics of the UR5 to 1e-9 m and 1e-9 rad on 10,000 random configurations — for the
//! arm alone and for the arm inside the assembly (hand joints random too).

use nalgebra::{Matrix4, Rotation3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_kinematics::{Model, names};

/// UR5 DH parameters (the controller's kinematics): a, d, alpha per joint.
const A: [f64; 6] = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0];
const D: [f64; 6] = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823];
const ALPHA: [f64; 6] =
    [std::f64::consts::FRAC_PI_2, 0.0, 0.0, std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2, 0.0];

/// Flange pose in the controller's base frame: Π Rz(θ) Tz(d) Tx(a) Rx(α).
fn dh_forward(q: &[f64]) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    for i in 0..6 {
        let (st, ct) = q[i].sin_cos();
        let (sa, ca) = ALPHA[i].sin_cos();
        #[rustfmt::skip]
        let ti = Matrix4::new(
            ct, -st * ca,  st * sa, A[i] * ct,
            st,  ct * ca, -ct * sa, A[i] * st,
            0.0,      sa,       ca,      D[i],
            0.0,     0.0,      0.0,       1.0,
        );
        t *= ti;
    }
    t
}

/// Angle of a rotation, well conditioned near zero (acos of the trace is not: it cannot
/// resolve angles below ~1e-8 rad).
fn rotation_angle(r: &Rotation3<f64>) -> f64 {
    let m = r.matrix();
    let s = 0.5 * nalgebra::Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]).norm();
    let c = 0.5 * (m.trace() - 1.0);
    s.atan2(c)
}

fn check(model: &Model, configurations: usize, seed: u64) {
    let base = model.frame(names::CONTROLLER_BASE).expect("base frame");
    let tool0 = model.frame(names::TOOL0).expect("tool0 frame");
    let arm: Vec<usize> = names::ARM_JOINTS.iter().map(|j| model.dof_index(j).expect("arm joint")).collect();
    let limits: Vec<(f64, f64)> = model.limits().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut poses = model.new_poses();
    let mut q = model.reference_configuration();
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    for _ in 0..configurations {
        for (v, &(lo, hi)) in q.iter_mut().zip(&limits) {
            *v = rng.random_range(lo..hi);
        }
        model.forward_kinematics(&q, &mut poses).expect("fk");
        let urdf = poses.relative(base, tool0);
        let q_arm: Vec<f64> = arm.iter().map(|&i| q[i]).collect();
        let dh = dh_forward(&q_arm);
        let dp = (urdf.translation.vector - dh.fixed_view::<3, 1>(0, 3)).norm();
        let r_dh = Rotation3::from_matrix_unchecked(dh.fixed_view::<3, 3>(0, 0).into_owned());
        let dr = rotation_angle(&(urdf.rotation.to_rotation_matrix().inverse() * r_dh));
        worst_m = worst_m.max(dp);
        worst_rad = worst_rad.max(dr);
    }
    assert!(worst_m <= 1e-9, "{}: worst position difference {worst_m:e} m", model.name());
    assert!(worst_rad <= 1e-9, "{}: worst orientation difference {worst_rad:e} rad", model.name());
}

#[test]
fn ur5_urdf_matches_dh_on_10000_random_configurations() {
    check(&Model::ur5().expect("ur5 loads"), 10_000, 1);
}

#[test]
fn assembly_arm_matches_dh_on_10000_random_configurations() {
    check(&Model::ur5_allegro().expect("assembly loads"), 10_000, 2);
}

#[test]
fn zero_configuration_is_the_known_flange_pose() {
    // At q = 0 the DH chain gives the flange at (a2 + a3, −(d4 + d6), d1 − d5) in `base`,
    // i.e. the arm stretched along +x of base_link.
    let model = Model::ur5().expect("ur5 loads");
    let mut poses = model.new_poses();
    model.forward_kinematics(&[0.0; 6], &mut poses).expect("fk");
    let t = poses.get(model.frame("tool0").expect("tool0")).translation.vector;
    let expected = [0.81725, 0.19145, 0.089159 - 0.09465];
    for i in 0..3 {
        assert!((t[i] - expected[i]).abs() < 1e-12, "tool0 {t:?} vs {expected:?}");
    }
}
