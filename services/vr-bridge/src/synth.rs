//! A synthetic follower scene for the bridge's tests, its benchmark and `teleop demo
//! --synthetic-scene`: what the VR page needs from the follower, published on the follower's
//! keys at the devices' rates, until the real follower (or its digital twin) publishes them.
//!
//! It runs the paper's trial: the prior hemisphere; a first contact; 20 s of contacts
//! (a mesh per contact that morphs from the hemisphere toward the hidden box, with a variance
//! that is low near the contacts); then the 2 min pick-and-place countdown; then a reset.
//! The mesh is *not* the GP estimate (that is the shape crate's job): it only has the GP
//! mesh's form (vertices, normals, per-vertex variance, counts, revisions).

use std::{
    path::PathBuf,
    time::{Duration, Instant},
};

use rand::{Rng, SeedableRng, rngs::StdRng};
use teleop_bus::{Bus, Service, Shutdown, keys, service::ServiceError};
use teleop_msgs::{convert, v1};

use crate::{meshgen, robot::RobotModel};

pub const SERVICE: &str = "scene-synth";

#[derive(Debug, Clone)]
pub struct SynthConfig {
    /// URDF for the tool pose the arm state reports (`tcp_pose`); none without it.
    pub urdf: PathBuf,
    pub arm_joints: Vec<String>,
    pub mesh_triangles: usize,
    pub prior_center_m: [f64; 3],
    pub prior_radius_m: f64,
    /// The hidden object: box half extents (m), standing on the table at the prior's centre.
    pub object_half_m: [f64; 3],
    pub explore_s: f64,
    pub refine_s: f64,
    pub pick_place_s: f64,
    pub contact_period_s: f64,
    pub seed: u64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        let vr = crate::VrBridgeConfig::default();
        Self {
            urdf: vr.urdf,
            arm_joints: vr.arm_joints,
            mesh_triangles: 4_000,
            prior_center_m: [0.55, 0.0, 0.0],
            prior_radius_m: 0.12,
            // O1: lying on its lateral face, 15.5 × 5.5 cm footprint, 8.25 cm high.
            object_half_m: [0.0775, 0.0275, 0.04125],
            explore_s: 4.0,
            refine_s: 20.0,
            pick_place_s: 120.0,
            contact_period_s: 0.5,
            seed: 7,
        }
    }
}

#[derive(Debug)]
pub struct SyntheticScene {
    config: SynthConfig,
}

impl SyntheticScene {
    #[must_use]
    pub fn new(config: SynthConfig) -> Self {
        Self { config }
    }
}

/// Where the ray from the box's bottom centre along unit `n` (n.z ≥ 0) leaves the box.
fn box_exit(n: [f64; 3], half: [f64; 3]) -> f64 {
    let bounds = [half[0], half[1], 2.0 * half[2]];
    (0..3).filter(|&i| n[i].abs() > 1e-9).map(|i| bounds[i] / n[i].abs()).fold(f64::INFINITY, f64::min)
}

/// The displayed mesh after `contacts`: hemisphere blended toward the box by `alpha`.
pub fn morphed_mesh(
    base: &meshgen::TriMesh,
    cfg: &SynthConfig,
    contacts: &[[f64; 3]],
    alpha: f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = cfg.prior_center_m;
    let r = cfg.prior_radius_m;
    let nv = base.vertex_count();
    let (mut verts, mut normals, mut var) =
        (Vec::with_capacity(nv * 3), Vec::with_capacity(nv * 3), Vec::with_capacity(nv));
    let length_scale_m = 0.03;
    for i in 0..nv {
        let n = [
            f64::from(base.normals[3 * i]),
            f64::from(base.normals[3 * i + 1]),
            f64::from(base.normals[3 * i + 2]).max(0.0),
        ];
        let t = box_exit(n, cfg.object_half_m).min(3.0 * r);
        let d = (1.0 - alpha) * r + alpha * t;
        let p = [c[0] + d * n[0], c[1] + d * n[1], c[2] + d * n[2]];
        verts.extend(p.map(|x| x as f32));
        normals.extend(n.map(|x| x as f32));
        // The variance is that of the vertex's destination on the box, not of where the morph
        // has got to: a GP mesh passes through its contacts at once, so a contact shows a low-
        // variance patch from the first mesh on (measured at `p`, the patch only appeared once
        // the morph was ~80 % of the way, i.e. after ~16 contacts, when little red was left).
        let s = [c[0] + t * n[0], c[1] + t * n[1], c[2] + t * n[2]];
        let near = contacts
            .iter()
            .map(|q| {
                ((s[0] - q[0]).powi(2) + (s[1] - q[1]).powi(2) + (s[2] - q[2]).powi(2))
                    / (2.0 * length_scale_m * length_scale_m)
            })
            .map(|e| (-e).exp())
            .fold(0.0, f64::max);
        var.push((1.0 - near).clamp(0.02, 1.0) as f32);
    }
    (verts, normals, var)
}

fn trial_msg(
    cfg: &SynthConfig,
    index: u32,
    phase: v1::TrialPhase,
    remaining_s: f64,
    duration_s: f64,
) -> v1::TrialState {
    let c = cfg.prior_center_m;
    v1::TrialState {
        trial_id: format!("synthetic-{index}"),
        day: 1,
        session: 1,
        repetition: index,
        index,
        total: 15,
        object: v1::ObjectConfig::O1 as i32,
        phase: phase as i32,
        phase_remaining_s: remaining_s.max(0.0),
        phase_duration_s: duration_s,
        // The target marker 22 cm from the object's centre, same orientation.
        target_pose: Some(v1::Pose {
            position_m: Some(v1::Vector3 { x: c[0], y: c[1] + 0.22, z: c[2] }),
            orientation: Some(v1::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        }),
        target_footprint_m: Some(v1::Vector3 { x: 2.0 * cfg.object_half_m[0], y: 2.0 * cfg.object_half_m[1], z: 0.0 }),
        prior_center_m: Some(v1::Vector3 { x: c[0], y: c[1], z: c[2] }),
        prior_radius_m: cfg.prior_radius_m,
        ..Default::default()
    }
}

impl Service for SyntheticScene {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let cfg = self.config;
        let model = RobotModel::from_file(&crate::robot::resolve(&cfg.urdf), &cfg.arm_joints, &[]).ok();
        let tool = model.as_ref().and_then(|m| m.link("tool0").or_else(|| m.link("flange")));
        let arm_pub = bus.publisher(&keys::ARM_STATE, SERVICE).await?;
        let hand_pub = bus.publisher(&keys::HAND_STATE, SERVICE).await?;
        let mesh_pub = bus.publisher(&keys::SHAPE_MESH, SERVICE).await?;
        let trial_pub = bus.publisher(&keys::TRIAL_STATE, SERVICE).await?;
        let forces_pub = bus.publisher(&keys::FINGER_FORCES, SERVICE).await?;
        let _presence = bus.declare_presence(SERVICE).await?;
        let base =
            meshgen::hemisphere(cfg.mesh_triangles, cfg.prior_center_m.map(|x| x as f32), cfg.prior_radius_m as f32);
        let mut rng = StdRng::seed_from_u64(cfg.seed);
        // Device rates: UR5 CB3 RTDE 125 Hz, Allegro 333 Hz, tactile 100 Hz, trial 10 Hz.
        let mut arm_tick = tokio::time::interval(Duration::from_millis(8));
        let mut hand_tick = tokio::time::interval(Duration::from_micros(3_003));
        let mut forces_tick = tokio::time::interval(Duration::from_millis(10));
        let mut trial_tick = tokio::time::interval(Duration::from_millis(100));
        for t in [&mut arm_tick, &mut hand_tick, &mut forces_tick, &mut trial_tick] {
            t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        }
        let start = Instant::now();
        let mut trial_start = start;
        let mut index = 1u32;
        let mut revision = 0u64;
        let mut contacts: Vec<[f64; 3]> = Vec::new();
        let mut last_contact = start;
        let mut force_n = 0.0f64;
        let mut mesh_due = true;
        let home = [0.0, -1.9, 1.9, -1.57, -1.57, 0.0];
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = arm_tick.tick() => {
                    let t = start.elapsed().as_secs_f64();
                    let q: Vec<f64> = home.iter().enumerate().map(|(i, h)| h + 0.15 * (0.4 * t + i as f64).sin()).collect();
                    let tcp_pose = match (&model, tool) {
                        (Some(m), Some(l)) => Some(convert::pose(&m.link_poses(&q, &[])[l])),
                        _ => None,
                    };
                    let mut m = v1::ArmState {
                        joint_velocities_rad_s: home.iter().enumerate().map(|(i, _)| 0.06 * (0.4 * t + i as f64).cos()).collect(),
                        joint_targets_rad: q.clone(),
                        joint_positions_rad: q,
                        tcp_pose,
                        mode: v1::ArmMode::Running as i32,
                        ..Default::default()
                    };
                    arm_pub.put(&mut m).await?;
                }
                _ = hand_tick.tick() => {
                    let t = start.elapsed().as_secs_f64();
                    let closure = 0.5 + 0.5 * (0.3 * t).sin();
                    let closed = crate::config::ControllerConfig::default().hand_closed_rad;
                    let mut m = v1::HandState {
                        joint_positions_rad: closed.iter().map(|c| c * closure).collect(),
                        mode: v1::HandMode::Running as i32,
                        ..Default::default()
                    };
                    hand_pub.put(&mut m).await?;
                }
                _ = forces_tick.tick() => {
                    force_n *= 0.9;
                    let mut m = v1::FingerForces {
                        normal_force_n: vec![force_n, 0.5 * force_n, 0.0, 0.8 * force_n],
                        in_contact: vec![force_n > 0.5, force_n > 1.0, false, force_n > 0.6],
                        ..Default::default()
                    };
                    forces_pub.put(&mut m).await?;
                }
                _ = trial_tick.tick() => {
                    let e = trial_start.elapsed().as_secs_f64();
                    let (phase, remaining, duration) = if e < cfg.explore_s {
                        (v1::TrialPhase::Explore, 0.0, 0.0)
                    } else if e < cfg.explore_s + cfg.refine_s {
                        (v1::TrialPhase::Refine, cfg.explore_s + cfg.refine_s - e, cfg.refine_s)
                    } else if e < cfg.explore_s + cfg.refine_s + cfg.pick_place_s {
                        (v1::TrialPhase::PickPlace, cfg.explore_s + cfg.refine_s + cfg.pick_place_s - e, cfg.pick_place_s)
                    } else {
                        // Reset: the next trial starts from the prior again.
                        index += 1;
                        trial_start = Instant::now();
                        contacts.clear();
                        mesh_due = true;
                        (v1::TrialPhase::Resetting, 0.0, 0.0)
                    };
                    if phase == v1::TrialPhase::Refine && last_contact.elapsed().as_secs_f64() >= cfg.contact_period_s {
                        last_contact = Instant::now();
                        let theta: f64 = rng.random_range(0.0..1.4);
                        // Only the box's far half (from the default viewpoint, which looks along
                        // +x) is touched, as an exploration in progress leaves part of the object
                        // unknown: the near end keeps its high variance in every mesh of the
                        // phase, so a picture shows both colours whichever revision it catches
                        // (contacts all over left the near side blue and the red behind it after
                        // ~50, which a slow machine's screenshots reached).
                        let phi: f64 = rng.random_range(-std::f64::consts::FRAC_PI_2..std::f64::consts::FRAC_PI_2);
                        let n = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
                        let d = box_exit(n, cfg.object_half_m);
                        let c = cfg.prior_center_m;
                        contacts.push([c[0] + d * n[0], c[1] + d * n[1], c[2] + d * n[2]]);
                        force_n = 4.0;
                        mesh_due = true;
                    }
                    if mesh_due {
                        mesh_due = false;
                        revision += 1;
                        let alpha = (contacts.len() as f64 / 20.0).min(1.0);
                        let (vertices_m, normals, variance) = morphed_mesh(&base, &cfg, &contacts, alpha);
                        let mut m = v1::ShapeMesh {
                            vertices_m,
                            indices: base.indices.clone(),
                            variance,
                            normals,
                            is_prior: contacts.is_empty(),
                            contact_count: contacts.len() as u32,
                            revision,
                            prior_center_m: Some(convert::vec3(&nalgebra::Vector3::from(cfg.prior_center_m))),
                            prior_radius_m: cfg.prior_radius_m,
                            ..Default::default()
                        };
                        mesh_pub.put(&mut m).await?;
                    }
                    let mut m = trial_msg(&cfg, index, phase, remaining, duration);
                    trial_pub.put(&mut m).await?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morph_goes_from_hemisphere_to_box_and_variance_drops_near_contacts() {
        let cfg = SynthConfig::default();
        let base = meshgen::hemisphere(2_000, cfg.prior_center_m.map(|x| x as f32), cfg.prior_radius_m as f32);
        let (v0, _, var0) = morphed_mesh(&base, &cfg, &[], 0.0);
        assert!(var0.iter().all(|v| *v == 1.0), "no contact: maximal variance");
        let c = cfg.prior_center_m;
        let radius = |v: &[f32]| {
            ((f64::from(v[0]) - c[0]).powi(2) + (f64::from(v[1]) - c[1]).powi(2) + (f64::from(v[2]) - c[2]).powi(2))
                .sqrt()
        };
        assert!(v0.chunks(3).all(|p| (radius(p) - cfg.prior_radius_m).abs() < 1e-4));
        let top = [c[0], c[1], c[2] + 2.0 * cfg.object_half_m[2]];
        let (v1, _, var1) = morphed_mesh(&base, &cfg, &[top], 1.0);
        let max_z = v1.chunks(3).map(|p| f64::from(p[2])).fold(f64::MIN, f64::max);
        assert!((max_z - top[2]).abs() < 1e-3, "the box's top: {max_z}");
        let lo = var1.iter().copied().fold(f32::MAX, f32::min);
        let hi = var1.iter().copied().fold(f32::MIN, f32::max);
        assert!(lo < 0.1 && hi > 0.9, "variance spans {lo}..{hi}");
        // The first mesh after a contact, barely morphed, already has its low-variance patch
        // (and much of it is still high).
        let (_, _, var2) = morphed_mesh(&base, &cfg, &[top], 0.05);
        let lo = var2.iter().copied().fold(f32::MAX, f32::min);
        let high_share = var2.iter().filter(|v| **v > 0.9).count() as f64 / var2.len() as f64;
        assert!(lo < 0.1 && high_share > 0.3, "first mesh: variance from {lo}, {high_share} of it > 0.9");
    }
}
