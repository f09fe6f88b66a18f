//! The scripted grasp through the public API (PD torques on the fingers, servo targets for the
//! arm): close around the box, lift 10 cm, hold 5 s, on 20 seeds per configuration. The
//! touching fingertips' readings rise clearly above rest while the others stay in the noise.
//! And determinism: same seed and commands, same trajectory. Simulated time only.

use teleop_sim::scripted::{GraspPlan, GraspScript, Phase};
use teleop_sim::{ObjectConfig, SceneLayout, Twin, TwinConfig};

const RUNS: u64 = 20;

/// The box is in the hand when it rose at least this much with the hand's 10 cm lift and slid
/// less than 1 cm in it during the 5 s hold. The fingers are PD-controlled at their torque
/// clamps, so they give a little under the box's weight as the lift takes it off the base: the
/// wide O2 box ends 2.1-2.4 cm lower in the hand than where it was grasped (O1 and O3 less),
/// and then holds. 6 cm is three times the base's edge: off the base, carried, not dragged.
const MIN_LIFT_M: f64 = 0.06;

struct Outcome {
    held: bool,
    lift_m: f64,
    /// Per fingertip: largest |normal − rest| during the hold, in counts.
    tip_rise: Vec<f64>,
    /// Per fingertip: the largest contact force the physics put on it during the hold, N.
    tip_force: Vec<f64>,
    /// Per fingertip: the mean force pressing on its sensorised skin during the hold, N.
    tip_skin_force: Vec<f64>,
}

fn normal_deviation(twin: &Twin, tip: usize) -> f64 {
    let s = &twin.tactile().fingertips[tip];
    s.raw
        .iter()
        .enumerate()
        .map(|(j, r)| (f64::from(r[2]) - twin.tactile_array().rest_counts(tip, j).map_or(0.0, |x| x[2])).abs())
        .fold(0.0, f64::max)
}

fn run(object: ObjectConfig, seed: u64) -> Outcome {
    run_with(TwinConfig { object, seed, ..TwinConfig::default() })
}

fn run_with(config: TwinConfig) -> Outcome {
    let mut twin = Twin::new(config).expect("twin");
    let mut script = GraspScript::new(&twin).expect("plan");
    let z0 = twin.ground_truth().object_pose.translation.z;
    let tips = twin.tactile().fingertips.len();
    let mut rise = vec![0.0_f64; tips];
    let mut force = vec![0.0_f64; tips];
    let mut skin = vec![0.0_f64; tips];
    let mut hold_steps = 0_u32;
    let mut hold_start = None;
    while !script.done(&twin) {
        script.command(&mut twin).expect("commands accepted");
        twin.step();
        if script.phase(&twin).0 == Phase::Hold {
            let gt = twin.ground_truth().object_pose.translation.vector;
            hold_start.get_or_insert(gt);
            for (k, r) in rise.iter_mut().enumerate() {
                *r = r.max(normal_deviation(&twin, k));
            }
            for (k, f) in force.iter_mut().enumerate() {
                *f = f.max(twin.fingertip_force_n(k));
            }
            for (k, f) in skin.iter_mut().enumerate() {
                *f += twin.fingertip_skin_force_n(k);
            }
            hold_steps += 1;
        }
    }
    let end = twin.ground_truth().object_pose.translation.vector;
    let slip = hold_start.map_or(f64::INFINITY, |h| (end - h).norm());
    let lift = end.z - z0;
    Outcome {
        held: lift > MIN_LIFT_M && slip < 0.01 && twin.arm_state().protective_stop.is_none(),
        lift_m: lift,
        tip_rise: rise,
        tip_force: force,
        tip_skin_force: skin.iter().map(|f| f / f64::from(hold_steps.max(1))).collect(),
    }
}

fn check(object: ObjectConfig, needed: u64) {
    let mut held = 0;
    let noise_bound = 60.0;
    for seed in 0..RUNS {
        let o = run(object, seed);
        if o.held {
            held += 1;
            // The tactile check: a fingertip whose sensorised skin presses on the box (≥ 1 N
            // on average over the hold) reads clearly above rest; one that touches nothing
            // stays within the noise and drift of its rest. A contact on the back of a tip or
            // on the phalanx below the pad is a real contact that the pads barely feel, so it
            // is neither.
            assert!(
                o.tip_force.iter().filter(|f| **f >= 1.0).count() >= 2,
                "{object} seed {seed}: fewer than two tips on the box: {:?}",
                o.tip_force
            );
            assert!(
                o.tip_skin_force.iter().any(|f| *f >= 1.0),
                "{object} seed {seed}: no fingertip presses the box with its skin: {:?}",
                o.tip_skin_force
            );
            for (k, ((rise, force), skin)) in o.tip_rise.iter().zip(&o.tip_force).zip(&o.tip_skin_force).enumerate() {
                if *skin >= 1.0 {
                    assert!(
                        *rise > 150.0,
                        "{object} seed {seed}: tip {k} pressed its skin with {skin:.2} N reads only {rise} counts above rest"
                    );
                } else if *force == 0.0 {
                    assert!(*rise < noise_bound, "{object} seed {seed}: free tip {k} moved {rise} counts");
                }
            }
        } else {
            eprintln!("{object} seed {seed}: dropped (lift {:.3} m)", o.lift_m);
        }
    }
    eprintln!("{object}: box held in {held}/{RUNS} runs");
    assert!(held >= needed, "{object}: held in {held}/{RUNS} runs, needed {needed}");
}

#[test]
fn o1_grasp_lift_hold_keeps_the_box_in_19_of_20_runs() {
    check(ObjectConfig::O1, 19);
}

#[test]
fn o2_grasp_lift_hold_keeps_the_box_in_19_of_20_runs() {
    check(ObjectConfig::O2, 19);
}

#[test]
fn o3_grasp_lift_hold_keeps_the_box_in_19_of_20_runs() {
    check(ObjectConfig::O3, 19);
}

#[test]
fn a_box_yawed_by_20_degrees_either_way_is_grasped_along_its_yaw_and_held() {
    for object in ObjectConfig::ALL {
        for yaw_deg in [-20.0_f64, 20.0] {
            let config = TwinConfig {
                object,
                seed: 3,
                scene: SceneLayout { base_yaw_rad: yaw_deg.to_radians(), ..SceneLayout::default() },
                ..TwinConfig::default()
            };
            let twin = Twin::new(config.clone()).expect("twin");
            let plan = GraspPlan::for_twin(&twin);
            let jitter = twin.config().scene.start_jitter_yaw_rad;
            assert!(
                (plan.target.yaw_rad - yaw_deg.to_radians()).abs() <= jitter + 1e-9,
                "{object} {yaw_deg}°: the plan sees the box at {:.2}°",
                plan.target.yaw_rad.to_degrees()
            );
            let o = run_with(config);
            eprintln!("{object} yawed {yaw_deg}°: held {} (lift {:.3} m)", o.held, o.lift_m);
            assert!(o.held, "{object} yawed {yaw_deg}°: dropped (lift {:.3} m)", o.lift_m);
        }
    }
}

fn trajectory(seed: u64, steps: usize) -> Vec<[f64; 13]> {
    let mut twin = Twin::new(TwinConfig { object: ObjectConfig::O1, seed, ..TwinConfig::default() }).expect("twin");
    let mut script = GraspScript::new(&twin).expect("plan");
    let mut out = Vec::new();
    for k in 0..steps {
        script.command(&mut twin).expect("commands");
        twin.step();
        if k % 50 == 0 {
            let gt = twin.ground_truth();
            let p = gt.object_pose.translation.vector;
            let q = gt.object_pose.rotation.coords;
            let h = twin.hand_state();
            let raw = twin.tactile().fingertips[0].raw[0];
            out.push([
                p.x,
                p.y,
                p.z,
                q.x,
                q.y,
                q.z,
                q.w,
                twin.arm_state().q_rad[1],
                h.q_rad[1],
                h.q_rad[13],
                f64::from(raw[0]),
                f64::from(raw[1]),
                f64::from(raw[2]),
            ]);
        }
    }
    out
}

#[test]
fn same_seed_and_commands_give_the_same_trajectory_bit_for_bit() {
    // Through the approach, the closing and the start of the lift: contacts, friction, tactile.
    let a = trajectory(7, 6000);
    let b = trajectory(7, 6000);
    assert_eq!(a, b);
    let c = trajectory(8, 6000);
    assert_ne!(a, c, "another seed gives another run");
}
