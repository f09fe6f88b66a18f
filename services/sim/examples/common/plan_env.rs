//! The grasp tuning aids' overrides of a [`GraspPlan`] from the environment (shared by the
//! examples that include this file): `GRASP_HEIGHT` and `GRASP_X` (palm offset, m),
//! `GRASP_KP` (N·m/rad), and postures as four comma-separated angles (rad):
//! `GRASP_THUMB_OPEN`, `GRASP_THUMB` (closed) and `GRASP_FINGERS` (closed, every finger).

use teleop_sim::scripted::GraspPlan;

fn number(var: &str) -> Option<f64> {
    std::env::var(var).ok()?.parse().ok()
}

fn angles(var: &str) -> Option<[f64; 4]> {
    let v: Vec<f64> = std::env::var(var).ok()?.split(',').filter_map(|x| x.trim().parse().ok()).collect();
    v.try_into().ok()
}

pub fn apply(plan: &mut GraspPlan) {
    if let Some(h) = number("GRASP_HEIGHT") {
        plan.palm_offset_m.z = h;
    }
    if let Some(x) = number("GRASP_X") {
        plan.palm_offset_m.x = x;
    }
    if let Some(k) = number("GRASP_KP") {
        plan.kp_nm_rad = k;
    }
    if let Some(t) = angles("GRASP_THUMB_OPEN") {
        plan.open_rad[12..16].copy_from_slice(&t);
    }
    if let Some(t) = angles("GRASP_THUMB") {
        plan.closed_rad[12..16].copy_from_slice(&t);
    }
    if let Some(t) = angles("GRASP_FINGERS") {
        for f in 0..3 {
            plan.closed_rad[4 * f..4 * f + 4].copy_from_slice(&t);
        }
    }
}
