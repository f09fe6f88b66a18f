//! The operator's knowledge of its own hand: the finger postures it opens and closes between,
//! the top grasp it uses (palm down, fingers wrapping the far long side, thumb on the near
//! one), and where the hand frame and the fingertips sit relative to the palm (from the robot
//! model, as the VR scene draws the hand). Nothing here knows where the object is: every
//! placement is relative to an estimated pose handed in.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use teleop_kinematics::{Model, names};
use teleop_msgs::v1;

use crate::error::AutopilotError;

/// Allegro order: index 0–3, middle 4–7, ring 8–11, thumb 12–15.
#[must_use]
pub fn posture(finger: [f64; 4], thumb: [f64; 4]) -> [f64; 16] {
    let mut q = [0.0; 16];
    for f in 0..3 {
        q[4 * f..4 * f + 4].copy_from_slice(&finger);
    }
    q[12..16].copy_from_slice(&thumb);
    q
}

/// A hand posture as the angles of one finger (all three alike) and of the thumb, rad.
pub type FingersAndThumb = ([f64; 4], [f64; 4]);

/// The thumb's own pre-shape, found by position IK on its chain for the wide O2 box
/// (services/sim/examples/hand_reach.rs): open with its tip 2.4 cm off the near face, 1 cm
/// above the box's centre, closing along a nearly straight horizontal line opposite the middle
/// finger; the fingers close to 0.9 rad per joint so their push about matches what the
/// thumb's joints hold at the torque clamp. The same pre-shape as the twin's scripted grasp of
/// O2 (`teleop_sim::scripted`), which holds O2 with it. The scripted grasp's default for O1
/// and O3 (thumb open at [1.0, 0.2, 0, 0], closing to [1.3, 0.9, 1.0, 1.0], fingers to 1.3
/// rad) sweeps the thumb in low and rising, under the box's near edge: across O2 the fully
/// flexing fingers outpush it and the box slides into the base's near wall and tilts up on
/// it; see [`top_grasp`] for O1 and O3.
pub const WIDE_OPEN: FingersAndThumb = ([0.0, 0.0, 0.0, 0.0], [1.120, 1.163, 0.517, 1.302]);
pub const WIDE_CLOSED: FingersAndThumb = ([0.0, 0.9, 0.9, 0.9], [1.396, 0.481, 0.991, 0.086]);

/// The operator's top grasp of one configuration (the operator is told the configuration,
/// as the paper's operator was): the finger postures it opens and closes between, and where
/// the palm goes relative to the estimated top face's centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopGrasp {
    pub open: FingersAndThumb,
    pub closed: FingersAndThumb,
    /// Palm above the top face (m).
    pub palm_height_m: f64,
    /// Palm behind the centre, towards the robot, along the grasped width (m): the fingers
    /// are longer than the thumb.
    pub palm_back_m: f64,
    /// Palm off the centre along the finger row, towards the little-finger side (m).
    pub palm_side_m: f64,
    /// Index and ring finger turned about their own axes (joint 0) by this much towards the
    /// middle finger (rad): their flexing tips then close nearer it.
    pub spread_in_rad: f64,
    /// Phase 2's closures put the palm this much further out, towards the fingers, than the
    /// grasp (m).
    pub probe_out_m: f64,
}

/// The top grasp of configuration `object`.
///
/// All three close with the thumb's own pre-shape ([`WIDE_OPEN`]); the palm sits where that
/// thumb meets the near face 1 cm above the middle of the grasp: 7.6 cm above O2's top (5.5 cm
/// tall), 6.2 cm above O1's and O3's top and 6.7 mm further back, their grasped width being
/// 2.75 cm narrower. The default thumb (see [`WIDE_OPEN`]) closes opposite the gap between
/// index and middle finger, about 3 cm up the row, and came in under the fingers' push: on O1
/// (lying) the middle and ring finger let go as the lift began and the box hung on index and
/// thumb and toppled (blind runs: 1 of 6 placed; with this grasp 12 of 12); on O3 (standing)
/// 3 of 6 against 6 of 6. O1's palm also sits 1.2 cm towards the ring finger: its squeeze then
/// turns the 15.5 cm box less in the hand (placed yaw error 1.5–4.3° in 10 of 12 runs, against
/// 7–14° centred); O3's 8.25 cm footprint is shorter than the finger row and takes no shift
/// (±1.2 cm made its error larger). O3's index and ring finger also turn 0.3 rad towards the
/// middle finger (joint 0; the flexing tips close 1.8 cm nearer it): straight, they closed
/// beyond the ends of its 8.25 cm far face, the box was held between middle finger and thumb
/// and the squeeze turned it (placed yaw error 8.6–11.2° in 6 blind runs); with the turn
/// 0.2–3.3° in 6, but the box sits 1.8 cm towards the index in the hand and the opening
/// fingers push it 1.7 cm further, so it is placed 3.6–4.6 cm off (against 1.4–2.6); 0.2 rad
/// changed nothing, the palm 1.2 cm along the row either way traded the yaw back.
#[must_use]
pub fn top_grasp(object: v1::ObjectConfig) -> TopGrasp {
    let (open, closed) = (WIDE_OPEN, WIDE_CLOSED);
    match object {
        // O2's thumb meets the near face first and pushes the box into the fingers; a probe's
        // closure stops on the first finger, and from the grasp's place it often felt the far
        // face with one finger only (5-6 contacts by the end of phase 2, the estimate 0.7-1.5
        // cm off); 1 cm further out: 7-11 contacts, 0.07-0.69 cm (4 blind runs).
        v1::ObjectConfig::O2 => TopGrasp {
            open,
            closed,
            palm_height_m: 0.076,
            palm_back_m: 0.02,
            palm_side_m: 0.0,
            spread_in_rad: 0.0,
            probe_out_m: 0.01,
        },
        v1::ObjectConfig::O1 => TopGrasp {
            open,
            closed,
            palm_height_m: 0.062,
            palm_back_m: 0.027,
            palm_side_m: 0.012,
            spread_in_rad: 0.0,
            probe_out_m: 0.0,
        },
        _ => TopGrasp {
            open,
            closed,
            palm_height_m: 0.062,
            palm_back_m: 0.027,
            palm_side_m: 0.0,
            spread_in_rad: 0.3,
            probe_out_m: 0.0,
        },
    }
}

/// The thumb laid beside the palm, its tip bent in (joint 0 at its lower limit): for the
/// search with the flat open hand. Opposed (as in [`WIDE_OPEN`]) the thumb hangs about 9 cm
/// below the fingertips of a palm-down hand, so a descent onto a low box would put it on the
/// table first; tucked it stays within 2 cm of the fingertips' height, beside the hand.
pub const THUMB_TUCKED: [f64; 4] = [0.263, 0.0, 0.5, 0.5];

/// Finger joint targets for a closure between 0 (open) and 1 (closed) of `object`'s grasp.
#[must_use]
pub fn closure_posture(object: v1::ObjectConfig, c: f64) -> [f64; 16] {
    let g = top_grasp(object);
    let (o, k) = (posture(g.open.0, g.open.1), posture(g.closed.0, g.closed.1));
    let c = c.clamp(0.0, 1.0);
    let mut q: [f64; 16] = std::array::from_fn(|i| o[i] + c * (k[i] - o[i]));
    // Joint 0 turns the index towards the middle finger when negative, the ring when positive.
    q[0] -= g.spread_in_rad;
    q[8] += g.spread_in_rad;
    q
}

/// [`closure_posture`] with the thumb moved towards [`THUMB_TUCKED`] by `tuck` (0: as the
/// closure has it, 1: tucked).
#[must_use]
pub fn hand_posture(object: v1::ObjectConfig, closure: f64, tuck: f64) -> [f64; 16] {
    let mut q = closure_posture(object, closure);
    let t = tuck.clamp(0.0, 1.0);
    for (v, tucked) in q[12..16].iter_mut().zip(THUMB_TUCKED) {
        *v += t * (tucked - *v);
    }
    q
}

/// The yaw of a footprint's long axis, taken modulo the half turn nearest `reference`.
#[must_use]
pub fn unwrap_half_turn(yaw: f64, reference: f64) -> f64 {
    let d =
        (yaw - reference + std::f64::consts::FRAC_PI_2).rem_euclid(std::f64::consts::PI) - std::f64::consts::FRAC_PI_2;
    reference + d
}

/// Geometry of the hand from the robot model.
#[derive(Debug, Clone)]
pub struct HandGeometry {
    /// The hand frame (`hand_tcp`, the IK's target) in the palm frame.
    pub tcp_in_palm: Isometry3<f64>,
    /// Fingertip centres of the open hand in the hand frame.
    pub open_tips_in_tcp: [Point3<f64>; 4],
}

impl HandGeometry {
    pub fn from_model(model: &Model) -> Result<Self, AutopilotError> {
        let err = |e: &dyn std::fmt::Display| AutopilotError::Model(e.to_string());
        let mut q = model.reference_configuration();
        // The fingers open the same way for every configuration.
        let open = closure_posture(v1::ObjectConfig::O1, 0.0);
        for (n, v) in names::HAND_JOINTS.iter().zip(open) {
            q[model.dof_index(n).map_err(|e| err(&e))?] = v;
        }
        let mut poses = model.new_poses();
        model.forward_kinematics(&q, &mut poses).map_err(|e| err(&e))?;
        let palm = *poses.get(model.frame(names::PALM).map_err(|e| err(&e))?);
        let tcp = *poses.get(model.frame(names::HAND_TCP).map_err(|e| err(&e))?);
        let mut tips = [Point3::origin(); 4];
        for (t, n) in tips.iter_mut().zip(names::FINGERTIPS) {
            let p = poses.get(model.frame(n).map_err(|e| err(&e))?);
            *t = tcp.inverse_transform_point(&Point3::from(p.translation.vector));
        }
        Ok(Self { tcp_in_palm: palm.inverse() * tcp, open_tips_in_tcp: tips })
    }

    /// The palm-down orientation whose fingers point across a footprint whose long axis has
    /// yaw `long_yaw` (the fingers point away from the robot for a long axis along world y).
    #[must_use]
    pub fn palm_rotation(long_yaw: f64) -> UnitQuaternion<f64> {
        // Palm x (out of the palm's face) down, palm z (towards the fingers) along world +x,
        // palm y along world +y, for a long axis along world y.
        let r0 = Matrix3::new(
            0.0, 0.0, 1.0, //
            0.0, 1.0, 0.0, //
            -1.0, 0.0, 0.0,
        );
        let r0 = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r0));
        let yaw = unwrap_half_turn(long_yaw, std::f64::consts::FRAC_PI_2) - std::f64::consts::FRAC_PI_2;
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * r0
    }

    /// The flat hand palm down with its fingers pointing along `fingers_yaw` (rad, from
    /// world +x), any way round. [`Self::palm_rotation`] has them point across a long axis,
    /// away from the robot, which is the same rotation for a long axis turned by π.
    #[must_use]
    pub fn flat_rotation(fingers_yaw: f64) -> UnitQuaternion<f64> {
        // For a long axis along world y the fingers point along world +x.
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), fingers_yaw)
            * Self::palm_rotation(std::f64::consts::FRAC_PI_2)
    }

    /// The open hand with its palm (and the fingertips' pads) facing along `facing` and the
    /// fingers pointing along `fingers` (its part perpendicular to `facing`): the posture that
    /// feels a face with the pads, where the fingertips' taxels are (the end of a straight
    /// finger carries none). The end touches' fingers point down and away from the robot
    /// (see `Autopilot::plan_end_touch` for why).
    #[must_use]
    pub fn facing_rotation(facing: &Vector3<f64>, fingers: &Vector3<f64>) -> UnitQuaternion<f64> {
        let x = facing.normalize();
        let z = (fingers - x * fingers.dot(&x)).normalize();
        let m = Matrix3::from_columns(&[x, z.cross(&x), z]);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
    }

    /// The hand frame's world pose for the palm at `palm`.
    #[must_use]
    pub fn tcp_for_palm(&self, palm: &Isometry3<f64>) -> Isometry3<f64> {
        palm * self.tcp_in_palm
    }

    /// The hand frame's world pose for the top grasp of a box whose top face centre is
    /// `top_centre` and whose footprint long axis has yaw `long_yaw`.
    #[must_use]
    pub fn grasp_tcp(&self, top_centre: &Point3<f64>, long_yaw: f64, object: v1::ObjectConfig) -> Isometry3<f64> {
        self.top_tcp(top_centre, long_yaw, object, 0.0)
    }

    /// The hand frame's world pose for a closure of phase 2 at the same place: the grasp's,
    /// [`TopGrasp::probe_out_m`] further out along the grasped width.
    #[must_use]
    pub fn probe_tcp(&self, top_centre: &Point3<f64>, long_yaw: f64, object: v1::ObjectConfig) -> Isometry3<f64> {
        self.top_tcp(top_centre, long_yaw, object, top_grasp(object).probe_out_m)
    }

    /// The top grasp's hand frame with the palm `out_m` further out along the grasped width.
    fn top_tcp(&self, top_centre: &Point3<f64>, long_yaw: f64, object: v1::ObjectConfig, out_m: f64) -> Isometry3<f64> {
        let rot = Self::palm_rotation(long_yaw);
        let grasp = top_grasp(object);
        // Along the grasped width (the palm's z, horizontal) back towards the robot, along the
        // finger row (the palm's y points from the ring finger towards the index), and up.
        let across = rot * Vector3::z();
        let row = rot * Vector3::y();
        let palm_at = top_centre.coords - (grasp.palm_back_m - out_m) * across - grasp.palm_side_m * row
            + Vector3::new(0.0, 0.0, grasp.palm_height_m);
        self.tcp_for_palm(&Isometry3::from_parts(Translation3::from(palm_at), rot))
    }

    /// The hand frame's pose that puts the open fingertips' centroid at `tips_at`, with
    /// orientation `rot`.
    #[must_use]
    pub fn tcp_for_tips(&self, tips_at: &Point3<f64>, rot: UnitQuaternion<f64>, fingers: &[usize]) -> Isometry3<f64> {
        let n = fingers.len().max(1) as f64;
        let c: Vector3<f64> = fingers.iter().map(|f| self.open_tips_in_tcp[*f].coords).sum::<Vector3<f64>>() / n;
        Isometry3::from_parts(Translation3::from(tips_at.coords - rot * c), rot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grasp_points_the_fingers_across_the_long_axis_and_down() {
        let model = Model::ur5_allegro().expect("model");
        let g = HandGeometry::from_model(&model).expect("geometry");
        for yaw in [std::f64::consts::FRAC_PI_2, 1.4, -1.6, 1.75] {
            let rot = HandGeometry::palm_rotation(yaw);
            let fingers = rot * Vector3::z();
            let long = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
            assert!(fingers.dot(&long).abs() < 1e-9, "fingers across the long axis");
            assert!(fingers.x > 0.5, "fingers point away from the robot: {fingers}");
            assert!((rot * Vector3::x()).z < -0.999, "palm faces down");
        }
        // The open fingertips are ahead of the hand frame, along the fingers.
        let tips = g.open_tips_in_tcp;
        let palm_z_in_tcp = g.tcp_in_palm.inverse_transform_vector(&Vector3::z());
        assert!(tips.iter().take(3).all(|t| t.coords.dot(&palm_z_in_tcp) > 0.05), "{tips:?}");
        let top = Point3::new(0.45, -0.11, 0.09);
        let tcp = g.grasp_tcp(&top, std::f64::consts::FRAC_PI_2, v1::ObjectConfig::O2);
        let palm = tcp * g.tcp_in_palm.inverse();
        assert!((palm.translation.z - 0.166).abs() < 1e-9 && (palm.translation.x - 0.43).abs() < 1e-9);
    }

    #[test]
    fn the_facing_posture_turns_the_pads_to_the_face() {
        let facing = Vector3::new(0.0, 1.0, 0.0);
        let fingers = Vector3::new(0.7, 0.0, -0.7);
        let rot = HandGeometry::facing_rotation(&facing, &fingers);
        assert!(((rot * Vector3::x()) - facing).norm() < 1e-12, "palm x along the facing");
        assert!(((rot * Vector3::z()) - fingers.normalize()).norm() < 1e-12, "palm z along the fingers");
        assert!((rot.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
        // A finger direction not perpendicular to the facing keeps only its perpendicular part.
        let rot2 = HandGeometry::facing_rotation(&facing, &(fingers + facing * 0.3));
        assert!(rot2.angle_to(&rot) < 1e-12);
    }

    #[test]
    fn the_tucked_thumb_stays_near_the_fingertips_height() {
        let model = Model::ur5_allegro().expect("model");
        let tips = |q: [f64; 16]| {
            let mut full = model.reference_configuration();
            for (n, v) in names::HAND_JOINTS.iter().zip(q) {
                full[model.dof_index(n).expect("joint")] = v;
            }
            let mut poses = model.new_poses();
            model.forward_kinematics(&full, &mut poses).expect("fk");
            let palm = *poses.get(model.frame(names::PALM).expect("palm"));
            // Height below the palm's face (along its outward normal, palm x), m.
            names::FINGERTIPS.map(|n| {
                let p = poses.get(model.frame(n).expect("tip")).translation.vector;
                palm.inverse_transform_point(&Point3::from(p)).x
            })
        };
        let o1 = v1::ObjectConfig::O1;
        let opposed = tips(hand_posture(o1, 0.0, 0.0));
        let tucked = tips(hand_posture(o1, 0.0, 1.0));
        assert!(opposed[3] - opposed[1] > 0.08, "opposed thumb hangs below: {opposed:?}");
        assert!((tucked[3] - tucked[1]).abs() < 0.025, "tucked thumb near the tips' height: {tucked:?}");
        assert_eq!(&tucked[..3], &opposed[..3], "the fingers do not move");
        assert_eq!(hand_posture(o1, 0.7, 0.0), closure_posture(o1, 0.7));
        let wide = tips(hand_posture(v1::ObjectConfig::O2, 0.0, 1.0));
        assert!((wide[3] - tucked[3]).abs() < 1e-12, "tucked is tucked whatever the grasp: {wide:?}");
    }

    #[test]
    fn closures_interpolate_between_open_and_closed() {
        for object in [v1::ObjectConfig::O1, v1::ObjectConfig::O2, v1::ObjectConfig::O3] {
            let g = top_grasp(object);
            // Index and ring turned in by the grasp's spread, the middle finger not.
            let spread = |mut q: [f64; 16]| {
                q[0] -= g.spread_in_rad;
                q[8] += g.spread_in_rad;
                q
            };
            assert_eq!(closure_posture(object, 0.0), spread(posture(g.open.0, g.open.1)));
            let closed = spread(posture(g.closed.0, g.closed.1));
            assert!(closure_posture(object, 2.0).iter().zip(&closed).all(|(a, b)| (a - b).abs() < 1e-12));
            let half = closure_posture(object, 0.5);
            assert!((half[1] - 0.45).abs() < 1e-12 && (half[12] - 1.258).abs() < 1e-12, "{half:?}");
            assert!(half[4].abs() < 1e-12 && (half[0] + half[8]).abs() < 1e-12);
        }
        assert!(top_grasp(v1::ObjectConfig::O3).spread_in_rad > 0.0);
    }

    #[test]
    fn the_palm_goes_back_up_and_along_the_row_as_each_grasp_says() {
        let model = Model::ur5_allegro().expect("model");
        let g = HandGeometry::from_model(&model).expect("geometry");
        let top = Point3::new(0.45, -0.11, 0.09);
        // Long axis along world y: the grasped width along world x, the finger row along y.
        for object in [v1::ObjectConfig::O1, v1::ObjectConfig::O2, v1::ObjectConfig::O3] {
            let grasp = top_grasp(object);
            let palm = g.grasp_tcp(&top, std::f64::consts::FRAC_PI_2, object) * g.tcp_in_palm.inverse();
            let row = palm.rotation * Vector3::y();
            let expected =
                top.coords - Vector3::new(grasp.palm_back_m, 0.0, -grasp.palm_height_m) - grasp.palm_side_m * row;
            assert!((palm.translation.vector - expected).norm() < 1e-9, "{object:?}: {palm}");
            let probe = g.probe_tcp(&top, std::f64::consts::FRAC_PI_2, object) * g.tcp_in_palm.inverse();
            let out = probe.translation.vector - palm.translation.vector;
            assert!((out - Vector3::new(grasp.probe_out_m, 0.0, 0.0)).norm() < 1e-9, "{object:?}: {out}");
        }
    }
}
