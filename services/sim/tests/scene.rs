//! The box on its base: left alone it stays; pushed over its edge it topples, and the ground
//! truth says so. Simulated time only.

use nalgebra::{Point3, Vector3};
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

fn twin(object: ObjectConfig, seed: u64) -> Twin {
    Twin::new(TwinConfig { object, seed, ..TwinConfig::default() }).expect("twin builds")
}

#[test]
fn a_box_left_alone_moves_less_than_a_millimetre_in_ten_seconds() {
    for object in ObjectConfig::ALL {
        let mut t = twin(object, 11);
        let start = t.ground_truth().object_pose;
        t.step_n(10_000);
        let end = t.ground_truth();
        let moved = (end.object_pose.translation.vector - start.translation.vector).norm();
        let turned = end.object_pose.rotation.angle_to(&start.rotation);
        assert!(moved < 1e-3, "{object}: moved {moved} m");
        assert!(turned < 1e-2, "{object}: turned {turned} rad");
        assert!((end.time_s - 10.0).abs() < 1e-9);
    }
}

#[test]
fn the_box_rests_on_the_base_plate_inside_the_raised_edge() {
    for object in ObjectConfig::ALL {
        let mut t = twin(object, 2);
        t.step_n(500);
        let gt = t.ground_truth();
        let half = object.world_half_extent_m();
        let bottom = gt.object_pose.translation.z - half.z;
        assert!((bottom - 0.01).abs() < 1e-3, "{object}: bottom at {bottom}");
        let d = (gt.target_pose.translation.vector.xy() - t.scene().box_start.translation.vector.xy()).norm();
        assert!((d - 0.22).abs() < 1e-9);
    }
}

#[test]
fn pushed_over_its_edge_the_standing_box_topples_and_the_ground_truth_shows_it() {
    let mut t = twin(ObjectConfig::O3, 5);
    t.step_n(200);
    let start = t.ground_truth().object_pose;
    // A push near the top, across the narrow side: the box pivots over the base's 3 cm edge.
    let top = start.translation.vector + Vector3::new(0.0, 0.0, 0.07);
    t.push_object(Vector3::new(0.0, 4.0, 0.0), Point3::from(top), 0.25).expect("push accepted");
    t.step_n(6000);
    let gt = t.ground_truth();
    let tilt = gt.tilt_from(&start.rotation);
    assert!(tilt > 1.2, "tilt {tilt} rad: the box should lie on its side");
    assert!(
        gt.object_pose.translation.z < start.translation.z - 0.03,
        "centre dropped: {}",
        gt.object_pose.translation.z
    );
    assert!(gt.linear_velocity_m_s.norm() < 0.05, "settled: {} m/s", gt.linear_velocity_m_s.norm());
}

#[test]
fn a_gentle_push_does_not_topple_the_lying_box() {
    let mut t = twin(ObjectConfig::O2, 5);
    t.step_n(200);
    let start = t.ground_truth().object_pose;
    let top = start.translation.vector + Vector3::new(0.0, 0.0, 0.02);
    t.push_object(Vector3::new(0.0, 1.0, 0.0), Point3::from(top), 0.1).expect("push accepted");
    t.step_n(2000);
    let gt = t.ground_truth();
    assert!(gt.tilt_from(&start.rotation) < 0.05);
}

#[test]
fn bad_pushes_are_refused() {
    let mut t = twin(ObjectConfig::O1, 0);
    assert!(t.push_object(Vector3::new(f64::NAN, 0.0, 0.0), Point3::origin(), 0.1).is_err());
    assert!(t.push_object(Vector3::zeros(), Point3::origin(), -1.0).is_err());
    assert_eq!(t.rejected_commands, 2);
}
