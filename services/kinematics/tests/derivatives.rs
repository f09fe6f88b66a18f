//! The Jacobian and the collision gradients of the public API agree with finite differences
//! of forward kinematics and of the distances, on random configurations of the assembly.

use nalgebra::{Matrix3xX, Point3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_kinematics::{CollisionModel, Model, TablePlane, names};

fn random_q(model: &Model, rng: &mut ChaCha8Rng) -> Vec<f64> {
    model.limits().map(|(lo, hi)| rng.random_range(lo.max(-3.0)..hi.min(3.0))).collect()
}

#[test]
fn jacobian_matches_finite_differences() {
    let model = Model::ur5_allegro().expect("model");
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (mut poses, mut plus, mut minus) = (model.new_poses(), model.new_poses(), model.new_poses());
    let mut jac = model.new_jacobian();
    let frames = [names::HAND_TCP, "index_taxel_3", "thumb_tip", names::TOOL0];
    let h = 1e-6;
    for _ in 0..100 {
        let q = random_q(&model, &mut rng);
        model.forward_kinematics(&q, &mut poses).expect("fk");
        for name in frames {
            let f = model.frame(name).expect("frame");
            model.jacobian(&poses, f, &mut jac).expect("jacobian");
            for d in 0..model.dof() {
                let mut qp = q.clone();
                qp[d] += h;
                let mut qm = q.clone();
                qm[d] -= h;
                model.forward_kinematics(&qp, &mut plus).expect("fk");
                model.forward_kinematics(&qm, &mut minus).expect("fk");
                let v = (plus.get(f).translation.vector - minus.get(f).translation.vector) / (2.0 * h);
                let dr: UnitQuaternion<f64> = plus.get(f).rotation * minus.get(f).rotation.inverse();
                let w = dr.scaled_axis() / (2.0 * h);
                let col = jac.column(d);
                assert!((col.fixed_rows::<3>(0) - v).norm() < 1e-6, "{name}, joint {d}: linear column");
                assert!((col.fixed_rows::<3>(3) - w).norm() < 1e-6, "{name}, joint {d}: angular column");
            }
            // The point Jacobian of the frame origin is the linear part.
            let mut pj = Matrix3xX::zeros(model.dof());
            let origin = Point3::from(poses.get(f).translation.vector);
            model.point_jacobian(&poses, f, &origin, &mut pj).expect("point jacobian");
            assert!((pj - jac.fixed_rows::<3>(0)).norm() < 1e-12);
        }
    }
}

#[test]
fn distance_gradients_match_finite_differences() {
    let model = Model::ur5_allegro().expect("model");
    let collision = CollisionModel::new(&model);
    let plane = TablePlane::horizontal(0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let (mut poses, mut shifted) = (model.new_poses(), model.new_poses());
    let (mut all, mut all_shifted) = (Vec::new(), Vec::new());
    let mut grad = vec![0.0; model.dof()];
    let h = 1e-7;
    let mut checked = 0;
    for _ in 0..60 {
        let q = random_q(&model, &mut rng);
        model.forward_kinematics(&q, &mut poses).expect("fk");
        collision.distances(&poses, &mut all);
        assert_eq!(all.len(), collision.pairs().len());
        for d in all.iter().step_by(7) {
            // Crossing segments have no unique closest points: skip the (measure-zero) case.
            if (d.point_a - d.point_b).norm() < 1e-6 {
                continue;
            }
            collision.distance_gradient(&model, &poses, d, &mut grad);
            for j in 0..model.dof() {
                let mut qp = q.clone();
                qp[j] += h;
                model.forward_kinematics(&qp, &mut shifted).expect("fk");
                collision.distances(&shifted, &mut all_shifted);
                let fd = (all_shifted[d.pair].distance_m - d.distance_m) / h;
                assert!((fd - grad[j]).abs() < 1e-4, "pair {}: joint {j}: {fd} vs {}", d.pair, grad[j]);
            }
            checked += 1;
        }
        let (clearance, capsule, low) = collision.table_clearance(&poses, &plane).expect("moving capsules");
        collision.table_gradient(&model, &poses, &plane, capsule, &low, &mut grad);
        for j in 0..model.dof() {
            let mut qp = q.clone();
            qp[j] += h;
            model.forward_kinematics(&qp, &mut shifted).expect("fk");
            let c = &collision.capsules()[capsule];
            let (a, b) = c.world_segment(shifted.get(c.link));
            let fd = (plane.height(&a).min(plane.height(&b)) - c.radius_m - clearance) / h;
            assert!((fd - grad[j]).abs() < 1e-4, "table, joint {j}: {fd} vs {}", grad[j]);
        }
    }
    assert!(checked > 500);
}
