//! Target streams like a teleoperator's: a pose sampled at the command rate along lines,
//! circles and arcs at a given speed. Used by the IK tests and `teleop bench ik`, so that
//! both exercise the same motions.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A UR5 configuration with the hand above the table, fingers pointing down, well away from
/// singularities and joint limits: the start of the standard paths.
pub const HOME_ARM: [f64; 6] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

/// Samples of a path at `rate_hz`: poses in the root frame.
pub type Samples = Vec<Isometry3<f64>>;

fn steps(length_m: f64, speed_m_s: f64, rate_hz: f64) -> usize {
    ((length_m / speed_m_s) * rate_hz).ceil().max(1.0) as usize
}

/// A horizontal circle of `radius_m` around `centre` (whose orientation is kept), starting at
/// `centre + radius·x`, traced `turns` times at `speed_m_s`.
#[must_use]
pub fn circle(centre: &Isometry3<f64>, radius_m: f64, speed_m_s: f64, rate_hz: f64, turns: f64) -> Samples {
    let n = steps(2.0 * std::f64::consts::PI * radius_m * turns, speed_m_s, rate_hz);
    let omega = speed_m_s / radius_m / rate_hz;
    (0..=n)
        .map(|i| {
            let a = omega * i as f64;
            let offset = Vector3::new(radius_m * a.cos(), radius_m * a.sin(), 0.0);
            Isometry3::from_parts(Translation3::from(centre.translation.vector + offset), centre.rotation)
        })
        .collect()
}

/// From `start` to `start + displacement_m` and back, at `speed_m_s`, orientation kept.
#[must_use]
pub fn line_there_and_back(
    start: &Isometry3<f64>,
    displacement_m: Vector3<f64>,
    speed_m_s: f64,
    rate_hz: f64,
) -> Samples {
    let n = steps(displacement_m.norm(), speed_m_s, rate_hz);
    let there = (0..=n).map(|i| i as f64 / n as f64);
    let back = (0..n).rev().map(|i| i as f64 / n as f64);
    there
        .chain(back)
        .map(|s| {
            Isometry3::from_parts(Translation3::from(start.translation.vector + displacement_m * s), start.rotation)
        })
        .collect()
}

/// A horizontal arc of `angle_rad` around the vertical through `pivot` (in the root frame),
/// starting at `start`, at `speed_m_s` along the arc, while the orientation turns about the
/// vertical by the same angle scaled by `wrist_ratio` (0: kept, 1: turns with the arc).
#[must_use]
pub fn arc(
    start: &Isometry3<f64>,
    pivot: Vector3<f64>,
    angle_rad: f64,
    speed_m_s: f64,
    rate_hz: f64,
    wrist_ratio: f64,
) -> Samples {
    let r = start.translation.vector - pivot;
    let radius = Vector3::new(r.x, r.y, 0.0).norm();
    let n = steps(radius * angle_rad.abs(), speed_m_s, rate_hz);
    (0..=n)
        .map(|i| {
            let a = angle_rad * i as f64 / n as f64;
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
            let p = pivot + turn * r;
            let orientation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a * wrist_ratio) * start.rotation;
            Isometry3::from_parts(Translation3::from(p), orientation)
        })
        .collect()
}

/// Turning the hand in place about `axis` (root frame) by ± `angle_rad` at `rate_rad_s`.
#[must_use]
pub fn wrist_turn(
    start: &Isometry3<f64>,
    axis: Vector3<f64>,
    angle_rad: f64,
    rate_rad_s: f64,
    rate_hz: f64,
) -> Samples {
    let axis = nalgebra::Unit::new_normalize(axis);
    let n = steps(angle_rad, rate_rad_s, rate_hz);
    let profile = (0..=n).map(|i| i as f64 / n as f64).chain((0..n).rev().map(|i| i as f64 / n as f64));
    profile
        .map(|s| {
            let turn = UnitQuaternion::from_axis_angle(&axis, angle_rad * s);
            Isometry3::from_parts(start.translation, turn * start.rotation)
        })
        .collect()
}

/// A seeded, teleoperation-like stream of `samples` targets at `rate_hz`: straight moves and
/// arcs between random points of a box around `start` (±15 cm forward, ±20 cm sideways,
/// ±10 cm up and down), at speeds of 0.05–0.4 m/s, while the hand turns to random
/// orientations within 0.5 rad of the start's. Continuous in position and orientation (the
/// speed changes at the corners, as an operator's hand does).
#[must_use]
pub fn seeded_teleop(start: &Isometry3<f64>, samples: usize, rate_hz: f64, seed: u64) -> Samples {
    let mut rng = crate::rng::SplitMix64::new(seed);
    let centre = start.translation.vector;
    let half = Vector3::new(0.15, 0.2, 0.1);
    let mut out = Vec::with_capacity(samples);
    let mut p = centre;
    let mut r = start.rotation;
    while out.len() < samples {
        let goal = centre
            + Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)).component_mul(&half);
        let tilt = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
        let tilt = if tilt.norm() > 1.0 { tilt.normalize() } else { tilt } * 0.5;
        let goal_r = UnitQuaternion::from_scaled_axis(tilt) * start.rotation;
        let speed = rng.range(0.05, 0.4);
        // Half of the moves bow out sideways into an arc.
        let bow = if rng.unit() < 0.5 { rng.range(-0.5, 0.5) } else { 0.0 };
        let chord = goal - p;
        let side = chord.cross(&Vector3::z()).try_normalize(1e-9).unwrap_or_else(Vector3::x) * (bow * chord.norm());
        let length = chord.norm() * (1.0 + 2.7 * bow * bow); // arc length of the bowed path, approximately
        let n = steps(length.max(1e-3), speed, rate_hz);
        for i in 1..=n {
            let s = i as f64 / n as f64;
            let pos = p + chord * s + side * (4.0 * s * (1.0 - s));
            out.push(Isometry3::from_parts(Translation3::from(pos), r.slerp(&goal_r, s)));
            if out.len() == samples {
                break;
            }
        }
        p = goal;
        r = goal_r;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_move_at_the_requested_speed() {
        let start = Isometry3::translation(0.5, 0.1, 0.4);
        for (samples, speed) in [
            (circle(&start, 0.05, 0.1, 500.0, 1.0), 0.1),
            (line_there_and_back(&start, Vector3::new(0.3, 0.0, 0.0), 0.25, 500.0), 0.25),
            (arc(&start, Vector3::zeros(), 1.0, 0.3, 500.0, 1.0), 0.3),
        ] {
            for w in samples.windows(2) {
                let step = (w[1].translation.vector - w[0].translation.vector).norm();
                assert!(step <= speed / 500.0 * 1.01, "step {step} m at {speed} m/s");
            }
        }
        let teleop = seeded_teleop(&start, 5000, 500.0, 3);
        assert_eq!(teleop.len(), 5000);
        assert_eq!(teleop, seeded_teleop(&start, 5000, 500.0, 3), "seeded: reproducible");
        for w in teleop.windows(2) {
            let step = (w[1].translation.vector - w[0].translation.vector).norm();
            // Bowed moves go up to ~1.8× faster at mid-arc than their nominal speed.
            assert!(step <= 0.4 * 1.8 / 500.0, "teleop step {step} m");
            assert!(w[1].rotation.angle_to(&w[0].rotation) < 0.01);
        }
    }
}
