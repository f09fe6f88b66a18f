//! `teleop bench fk` and `teleop bench ik`: the per-call cost of the follower's kinematics.
//!
//! `fk`: forward kinematics of the whole assembly (6 arm + 16 hand joints, every link, tip
//! and taxel frame), the hand frame's Jacobian and all checked collision distances, on seeded
//! configurations taken along a continuous path, measured side by side in one run.
//!
//! `ik`: warm-started solves on fixed, seeded target streams at 500 Hz — the 5 cm circle at
//! 0.1 m/s that RelaxedIK's Rust core was measured on here (median 39.5 µs, p99 109 µs, worst
//! position error 1.4 mm), and a seeded teleoperation-like stream of lines and arcs with
//! wrist turns — with the collision terms on and off, in alternating blocks so that machine
//! noise hits both alike. Every solution's accuracy is re-measured with forward kinematics
//! outside the timed region. Success rate, worst joint step and errors are printed with the
//! timings; runs repeat (`--runs`) because the machine is shared.

use std::{
    hint::black_box,
    path::PathBuf,
    sync::Arc,
    time::{Duration, Instant},
};

use anyhow::{Context as _, bail};
use nalgebra::Isometry3;
use teleop_kinematics::{ArmIk, CollisionModel, IkConfig, Model, PairDistance, names, paths};

use crate::cli::{BenchFkArgs, BenchIkArgs};

const RATE_HZ: f64 = 500.0;

fn load_model(urdf: &Option<PathBuf>) -> anyhow::Result<Model> {
    Ok(match urdf {
        Some(path) => Model::from_urdf_file(path)?,
        None => Model::ur5_allegro()?,
    })
}

/// Median, p99 and max of durations, in µs.
fn summarize(v: &mut [f64]) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let pick = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (pick(0.5), pick(0.99), v[v.len() - 1])
}

fn micros(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

fn median(mut v: Vec<f64>) -> f64 {
    summarize(&mut v).0
}

pub fn run_fk(args: BenchFkArgs) -> anyhow::Result<()> {
    if args.samples == 0 || args.runs == 0 {
        bail!("--samples and --runs must be positive");
    }
    let model = Arc::new(load_model(&args.urdf)?);
    let collision = CollisionModel::new(&model);
    let tcp = model.frame(names::HAND_TCP).context("the model has no hand_tcp frame")?;
    // Configurations along a continuous path: the IK's solutions on the seeded stream, with
    // the fingers opening and closing.
    let mut ik = ArmIk::new(Arc::clone(&model), Arc::new(collision.clone()), IkConfig::default())?;
    let home = ik.target_pose(&paths::HOME_ARM)?;
    let targets = paths::seeded_teleop(&home, args.samples, RATE_HZ, args.seed);
    ik.reset(&paths::HOME_ARM)?;
    let arm = ik.dof_indices();
    let limits: Vec<(f64, f64)> = model.limits().collect();
    let mut configurations = Vec::with_capacity(targets.len());
    let mut q = model.reference_configuration();
    for (i, t) in targets.iter().enumerate() {
        if let Ok(s) = ik.solve(t) {
            for (k, &d) in arm.iter().enumerate() {
                q[d] = s.q[k];
            }
        }
        let grip = 0.5 - 0.5 * (i as f64 * 2.0 * std::f64::consts::PI / 1000.0).cos();
        for (d, v) in q.iter_mut().enumerate() {
            if !arm.contains(&d) {
                let (lo, hi) = limits[d];
                *v = lo + (hi - lo) * (0.2 + 0.6 * grip);
            }
        }
        configurations.push(q.clone());
    }
    let frames = model.links().len();
    let taxels = model.links().iter().filter(|l| l.name.contains("_taxel_")).count();
    println!(
        "bench fk: {} ({} dof, {frames} frames of which {taxels} taxels, {} capsule pairs), {} configurations along a path, {} runs (machine shared: compare medians)",
        model.name(),
        model.dof(),
        collision.pairs().len(),
        configurations.len(),
        args.runs
    );
    let mut poses = model.new_poses();
    let mut jac = model.new_jacobian();
    let mut distances: Vec<PairDistance> = Vec::with_capacity(collision.pairs().len());
    let mut run_medians = [Vec::new(), Vec::new(), Vec::new()];
    for run in 0..args.runs {
        let mut fk_us = Vec::with_capacity(configurations.len());
        let mut jac_us = Vec::with_capacity(configurations.len());
        let mut dist_us = Vec::with_capacity(configurations.len());
        for q in &configurations {
            let t0 = Instant::now();
            model.forward_kinematics(black_box(q), &mut poses)?;
            let t1 = Instant::now();
            model.jacobian(&poses, tcp, &mut jac)?;
            let t2 = Instant::now();
            collision.distances(&poses, &mut distances);
            let t3 = Instant::now();
            black_box((&poses, &jac, &distances));
            fk_us.push(micros(t1 - t0));
            jac_us.push(micros(t2 - t1));
            dist_us.push(micros(t3 - t2));
        }
        let rows = [
            ("FK, whole assembly", &mut fk_us),
            ("Jacobian of hand_tcp", &mut jac_us),
            ("all capsule distances", &mut dist_us),
        ];
        for (i, (what, v)) in rows.into_iter().enumerate() {
            let (m, p99, max) = summarize(v);
            run_medians[i].push(m);
            println!("  run {run}: {what:24} median {m:7.3} µs  p99 {p99:7.3} µs  max {max:8.3} µs");
        }
    }
    let [fk, jac_m, dist] = run_medians.map(median);
    println!("  medians over runs: FK {fk:.3} µs (target ≤ 5 µs), Jacobian {jac_m:.3} µs, distances {dist:.3} µs");
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "bench": "fk", "model": model.name(), "dof": model.dof(), "frames": frames, "taxels": taxels,
                "samples": configurations.len(), "runs": args.runs,
                "fk_median_us": fk, "jacobian_median_us": jac_m, "distances_median_us": dist,
            })
        );
    }
    Ok(())
}

/// One scenario's figures for one run.
#[derive(Debug, Default, Clone)]
struct IkFigures {
    times_us: Vec<f64>,
    solved: usize,
    failed: usize,
    failures: Vec<String>,
    worst_position_m: f64,
    worst_orientation_rad: f64,
    worst_step_rad: f64,
    evaluations: u64,
}

fn ik_solver(model: &Arc<Model>, collision: &Arc<CollisionModel>, collisions_on: bool) -> anyhow::Result<ArmIk> {
    let mut config = IkConfig::default();
    if !collisions_on {
        config.self_collision = None;
        config.table = None;
    }
    Ok(ArmIk::new(Arc::clone(model), Arc::clone(collision), config)?)
}

/// Warm solves along `targets`, timed one by one, accuracy re-measured afterwards.
fn track(ik: &mut ArmIk, targets: &[Isometry3<f64>], figures: &mut IkFigures) -> anyhow::Result<()> {
    let start = ik.solve_cold(&targets[0], &paths::HOME_ARM).context("the path's first target is not reachable")?;
    ik.reset(&start.q)?;
    let mut previous = start.q;
    for target in targets {
        let t0 = Instant::now();
        let result = ik.solve(black_box(target));
        let elapsed = t0.elapsed();
        figures.times_us.push(micros(elapsed));
        match result {
            Ok(s) => {
                figures.solved += 1;
                figures.evaluations += u64::from(s.evaluations);
                let reached = ik.target_pose(&s.q)?;
                figures.worst_position_m =
                    figures.worst_position_m.max((reached.translation.vector - target.translation.vector).norm());
                figures.worst_orientation_rad =
                    figures.worst_orientation_rad.max(reached.rotation.angle_to(&target.rotation));
                let step = s.q.iter().zip(&previous).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                figures.worst_step_rad = figures.worst_step_rad.max(step);
                previous = s.q;
            }
            Err(e) => {
                figures.failed += 1;
                if figures.failures.len() < 3 {
                    figures.failures.push(e.to_string());
                }
            }
        }
    }
    Ok(())
}

pub fn run_ik(args: BenchIkArgs) -> anyhow::Result<()> {
    if args.solves == 0 || args.runs == 0 || args.blocks == 0 {
        bail!("--solves, --runs and --blocks must be positive");
    }
    let model = Arc::new(load_model(&args.urdf)?);
    let collision = Arc::new(CollisionModel::new(&model));
    let mut probe = ik_solver(&model, &collision, true)?;
    let home = probe.target_pose(&paths::HOME_ARM)?;
    let scenarios: Vec<(&str, Vec<Isometry3<f64>>)> = vec![
        ("circle r 5 cm, 0.1 m/s", {
            let turns = args.solves as f64 / (2.0 * std::f64::consts::PI * 0.05 / 0.1 * RATE_HZ);
            let mut c = paths::circle(&home, 0.05, 0.1, RATE_HZ, turns.max(0.01));
            c.truncate(args.solves);
            c
        }),
        ("seeded teleop lines+arcs", paths::seeded_teleop(&home, args.solves, RATE_HZ, args.seed)),
    ];
    println!(
        "bench ik: {} ({} checked capsule pairs), warm solves at {RATE_HZ} Hz, {} solves per scenario in {} alternating blocks, {} runs (machine shared: compare medians)",
        model.name(),
        collision.pairs().len(),
        args.solves,
        args.blocks,
        args.runs
    );
    println!(
        "  reference, RelaxedIK Rust core on the circle, collisions on: median 39.5 µs, p99 109 µs, worst position error 1.4 mm"
    );
    let mut summary = Vec::new();
    for (name, targets) in &scenarios {
        let mut per_mode_medians: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        let mut per_mode_p99: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        let mut last = [IkFigures::default(), IkFigures::default()];
        for run in 0..args.runs {
            let mut figures = [IkFigures::default(), IkFigures::default()];
            let mut solvers = [ik_solver(&model, &collision, true)?, ik_solver(&model, &collision, false)?];
            let block = targets.len().div_ceil(args.blocks);
            for chunk in targets.chunks(block) {
                for mode in 0..2 {
                    track(&mut solvers[mode], chunk, &mut figures[mode])?;
                }
            }
            for (mode, f) in figures.iter_mut().enumerate() {
                let (m, p99, max) = summarize(&mut f.times_us);
                per_mode_medians[mode].push(m);
                per_mode_p99[mode].push(p99);
                let total = f.solved + f.failed;
                println!(
                    "  run {run}: {name:26} collisions {:3}: median {m:6.2} µs  p99 {p99:6.2} µs  max {max:7.1} µs  solved {:6.2}%  worst pos {:.4} mm  rot {:.5} rad  step {:.5} rad  evals/solve {:.2}",
                    if mode == 0 { "on" } else { "off" },
                    100.0 * f.solved as f64 / total as f64,
                    f.worst_position_m * 1e3,
                    f.worst_orientation_rad,
                    f.worst_step_rad,
                    f.evaluations as f64 / f.solved.max(1) as f64,
                );
                for failure in &f.failures {
                    println!("      failure: {failure}");
                }
            }
            last = figures;
        }
        let on_m = median(per_mode_medians[0].clone());
        let on_p99 = median(per_mode_p99[0].clone());
        let off_m = median(per_mode_medians[1].clone());
        let off_p99 = median(per_mode_p99[1].clone());
        println!(
            "  {name}: medians over runs, collisions on {on_m:.2} µs (p99 {on_p99:.2} µs), off {off_m:.2} µs (p99 {off_p99:.2} µs), collision terms cost ×{:.2}",
            on_m / off_m
        );
        let f = &last[0];
        summary.push(serde_json::json!({
            "scenario": name, "solves": targets.len(),
            "collisions_on": { "median_us": on_m, "p99_us": on_p99 },
            "collisions_off": { "median_us": off_m, "p99_us": off_p99 },
            "success_rate": f.solved as f64 / (f.solved + f.failed) as f64,
            "worst_position_m": f.worst_position_m, "worst_orientation_rad": f.worst_orientation_rad,
            "worst_step_rad": f.worst_step_rad,
        }));
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "bench": "ik", "model": model.name(), "runs": args.runs, "scenarios": summary })
        );
    }
    Ok(())
}
