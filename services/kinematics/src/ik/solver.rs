//! The solver behind [`ArmIk`](super::ArmIk): the arm as a six-joint chain with everything
//! else frozen onto its seven bodies, the objective's evaluation with analytic derivatives,
//! and the Levenberg–Marquardt iteration.

use std::sync::Arc;

use nalgebra::{Isometry3, Matrix3, Point3, SMatrix, SVector, Unit, UnitQuaternion, Vector3};

use super::{Clearance, IkConfig, IkError, IkSolution, Obstacle};
use crate::collision::{CollisionModel, closest_points_segments, fallback_normal};
use crate::fk::Poses;
use crate::model::{JointKind, LinkId, Model};
use crate::rng::SplitMix64;

/// Joints solved by the arm IK.
pub const ARM_DOF: usize = 6;
const BODIES: usize = ARM_DOF + 1;

type V6 = SVector<f64, ARM_DOF>;
type M6 = SMatrix<f64, ARM_DOF, ARM_DOF>;

/// A capsule carried by one of the chain's bodies (body k moves with joints 0..k).
#[derive(Debug, Clone, Copy)]
struct BodyCapsule {
    /// Index in the collision model's capsules.
    source: usize,
    link: LinkId,
    body: usize,
    a: Point3<f64>,
    b: Point3<f64>,
    radius_m: f64,
    /// Radius of the sphere around the segment's midpoint enclosing the capsule.
    bound_m: f64,
}

/// A checked pair, ordered so that `a` sits on the higher body: only joints
/// `body(b)..body(a)` change their distance.
#[derive(Debug, Clone, Copy)]
struct BodyPair {
    a: usize,
    b: usize,
}

/// Everything that depends on the arm joints only: poses, the target frame's Jacobian and
/// the barrier terms with their derivatives.
#[derive(Debug, Clone)]
struct Eval {
    x: V6,
    axes: [Vector3<f64>; ARM_DOF],
    origins: [Vector3<f64>; ARM_DOF],
    target: Isometry3<f64>,
    /// Geometric Jacobian of the target frame: rows 0–2 linear, 3–5 angular.
    jac: M6,
    barrier: f64,
    grad: V6,
    hess: M6,
    /// Smallest capsule surface distance among the pairs near enough to be evaluated.
    self_min_m: f64,
    self_pair: Option<usize>,
    table_min_m: f64,
    table_capsule: Option<usize>,
}

impl Eval {
    fn empty() -> Self {
        Self {
            x: V6::zeros(),
            axes: [Vector3::zeros(); ARM_DOF],
            origins: [Vector3::zeros(); ARM_DOF],
            target: Isometry3::identity(),
            jac: M6::zeros(),
            barrier: 0.0,
            grad: V6::zeros(),
            hess: M6::zeros(),
            self_min_m: f64::INFINITY,
            self_pair: None,
            table_min_m: f64::INFINITY,
            table_capsule: None,
        }
    }
}

/// The chain and its frozen attachments: what an evaluation needs.
#[derive(Debug, Clone)]
struct Chain {
    /// Body k frame → joint k frame at zero motion.
    pre: [Isometry3<f64>; ARM_DOF],
    axis: [Unit<Vector3<f64>>; ARM_DOF],
    /// Body 6 frame → target frame.
    tip: Isometry3<f64>,
    lower: V6,
    upper: V6,
    capsules: Vec<BodyCapsule>,
    pairs: Vec<BodyPair>,
    table_capsules: Vec<usize>,
}

/// The relaxed log-barrier `w·(d/δ − 1 − ln(d/δ))` for d < δ, continued by its second-order
/// expansion below `δ·EPS_FRACTION`. Returns value, first and second derivative.
#[inline]
fn barrier(d: f64, activation: f64, weight: f64) -> (f64, f64, f64) {
    const EPS_FRACTION: f64 = 3e-3;
    if d >= activation {
        return (0.0, 0.0, 0.0);
    }
    let eps = activation * EPS_FRACTION;
    let at = |d: f64| {
        let r = d / activation;
        (weight * (r - 1.0 - r.ln()), weight * (1.0 / activation - 1.0 / d), weight / (d * d))
    };
    if d > eps {
        at(d)
    } else {
        let (v, g, h) = at(eps);
        let s = d - eps;
        (v + g * s + 0.5 * h * s * s, g + h * s, h)
    }
}

/// Rotation vector of a unit quaternion (the shorter way round).
#[inline]
fn log_so3(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let s = v.norm();
    if s < 1e-12 {
        return v * 2.0;
    }
    v * (2.0 * s.atan2(w) / s)
}

/// Inverse of the left Jacobian of SO(3) at rotation vector φ: maps an angular velocity to
/// the rate of φ.
#[inline]
fn left_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    let k = phi.cross_matrix();
    let c = if t2 < 1e-8 {
        1.0 / 12.0 + t2 / 720.0
    } else {
        let t = t2.sqrt();
        1.0 / t2 - (1.0 + t.cos()) / (2.0 * t * t.sin())
    };
    Matrix3::identity() - k * 0.5 + k * k * c
}

impl Chain {
    /// Evaluates poses, Jacobian and barriers at `x`; `world` is scratch, one segment per
    /// capsule.
    fn evaluate(&self, config: &IkConfig, x: &V6, world: &mut [(Point3<f64>, Point3<f64>)], out: &mut Eval) {
        let w = &config.weights;
        out.x = *x;
        let mut bodies = [Isometry3::identity(); BODIES];
        let mut pose = Isometry3::identity();
        for k in 0..ARM_DOF {
            let joint_frame = pose * self.pre[k];
            out.axes[k] = joint_frame.rotation * self.axis[k].into_inner();
            out.origins[k] = joint_frame.translation.vector;
            pose = Isometry3::from_parts(
                joint_frame.translation,
                joint_frame.rotation * UnitQuaternion::from_axis_angle(&self.axis[k], x[k]),
            );
            bodies[k + 1] = pose;
        }
        out.target = pose * self.tip;
        let p = out.target.translation.vector;
        for k in 0..ARM_DOF {
            let lin = out.axes[k].cross(&(p - out.origins[k]));
            out.jac.fixed_view_mut::<3, 1>(0, k).copy_from(&lin);
            out.jac.fixed_view_mut::<3, 1>(3, k).copy_from(&out.axes[k]);
        }

        out.barrier = 0.0;
        out.grad.fill(0.0);
        out.hess.fill(0.0);
        // Joint limits.
        let act = config.joint_limit_activation_rad;
        for k in 0..ARM_DOF {
            if self.lower[k].is_finite() {
                let (v, g, h) = barrier(x[k] - self.lower[k], act, w.joint_limits);
                out.barrier += v;
                out.grad[k] += g;
                out.hess[(k, k)] += h;
            }
            if self.upper[k].is_finite() {
                let (v, g, h) = barrier(self.upper[k] - x[k], act, w.joint_limits);
                out.barrier += v;
                out.grad[k] -= g;
                out.hess[(k, k)] += h;
            }
        }

        for (c, seg) in self.capsules.iter().zip(world.iter_mut()) {
            let body = &bodies[c.body];
            *seg = (body * c.a, body * c.b);
        }

        // Self-collision.
        out.self_min_m = f64::INFINITY;
        out.self_pair = None;
        if let Some(Clearance { margin_m, activation_m }) = config.self_collision {
            let reach = margin_m + activation_m;
            for (i, pair) in self.pairs.iter().enumerate() {
                let (ca, cb) = (&self.capsules[pair.a], &self.capsules[pair.b]);
                let (a0, a1) = world[pair.a];
                let (b0, b1) = world[pair.b];
                // Bounding spheres first: most pairs are far apart.
                let mid = nalgebra::center(&a0, &a1) - nalgebra::center(&b0, &b1);
                let bound = ca.bound_m + cb.bound_m + reach;
                if mid.norm_squared() > bound * bound {
                    continue;
                }
                let (pa, pb) = closest_points_segments(&a0, &a1, &b0, &b1);
                let delta = pa - pb;
                let dist = delta.norm();
                let surface = dist - ca.radius_m - cb.radius_m;
                if surface < out.self_min_m {
                    out.self_min_m = surface;
                    out.self_pair = Some(i);
                }
                let d = surface - margin_m;
                if d >= activation_m {
                    continue;
                }
                let n = if dist > 1e-12 { delta / dist } else { fallback_normal(&(a1 - a0), &(b1 - b0)) };
                let mut gd = V6::zeros();
                for k in cb.body..ca.body {
                    gd[k] = n.dot(&out.axes[k].cross(&(pa.coords - out.origins[k])));
                }
                let (v, g, h) = barrier(d, activation_m, w.self_collision);
                out.barrier += v;
                out.grad.axpy(g, &gd, 1.0);
                out.hess.ger(h, &gd, &gd, 1.0);
            }
        }

        // Table.
        out.table_min_m = f64::INFINITY;
        out.table_capsule = None;
        if let Some(table) = config.table {
            let plane = &table.plane;
            let Clearance { margin_m, activation_m } = table.clearance;
            for &ci in &self.table_capsules {
                let c = &self.capsules[ci];
                let (p0, p1) = world[ci];
                let (h0, h1) = (plane.height(&p0), plane.height(&p1));
                let (low, h) = if h0 <= h1 { (p0, h0) } else { (p1, h1) };
                let clearance = h - c.radius_m;
                if clearance < out.table_min_m {
                    out.table_min_m = clearance;
                    out.table_capsule = Some(ci);
                }
                let d = clearance - margin_m;
                if d >= activation_m {
                    continue;
                }
                let mut gd = V6::zeros();
                for k in 0..c.body {
                    gd[k] = plane.normal.dot(&out.axes[k].cross(&(low.coords - out.origins[k])));
                }
                let (v, g, h) = barrier(d, activation_m, w.table);
                out.barrier += v;
                out.grad.axpy(g, &gd, 1.0);
                out.hess.ger(h, &gd, &gd, 1.0);
            }
        }
    }
}

/// Whether `e` keeps the configured margins (capsule pairs and table).
fn feasible(config: &IkConfig, e: &Eval) -> bool {
    config.self_collision.is_none_or(|c| e.self_min_m >= c.margin_m)
        && config.table.is_none_or(|t| e.table_min_m >= t.clearance.margin_m)
}

/// What the joint-space regularisation pulls towards.
#[derive(Debug, Clone, Copy)]
enum Smoothing {
    /// Velocity, acceleration and jerk against the last three solutions (newest first).
    History([V6; 3]),
    /// A weak pull towards a seed (cold solves).
    Towards(V6),
}

/// The objective at one evaluation: value, gradient, Gauss–Newton Hessian, pose errors.
#[derive(Debug, Clone, Copy)]
struct Objective {
    value: f64,
    grad: V6,
    hess: M6,
    position_error_m: f64,
    orientation_error_rad: f64,
}

fn objective(config: &IkConfig, e: &Eval, target: &Isometry3<f64>, smoothing: &Smoothing) -> Objective {
    let w = &config.weights;
    let ep = e.target.translation.vector - target.translation.vector;
    let eo = log_so3(&(e.target.rotation * target.rotation.inverse()));
    let jl = left_jacobian_inverse(&eo);
    let mut jr = M6::zeros();
    jr.fixed_view_mut::<3, 6>(0, 0).copy_from(&(e.jac.fixed_view::<3, 6>(0, 0) * w.position));
    jr.fixed_view_mut::<3, 6>(3, 0).copy_from(&(jl * e.jac.fixed_view::<3, 6>(3, 0) * w.orientation));
    let mut r = V6::zeros();
    r.fixed_view_mut::<3, 1>(0, 0).copy_from(&(ep * w.position));
    r.fixed_view_mut::<3, 1>(3, 0).copy_from(&(eo * w.orientation));
    let mut value = 0.5 * r.norm_squared() + e.barrier;
    let mut grad = jr.tr_mul(&r) + e.grad;
    let mut hess = jr.tr_mul(&jr) + e.hess;
    let x = &e.x;
    match smoothing {
        Smoothing::History([h1, h2, h3]) => {
            let (wv, wa, wj) = (w.velocity * w.velocity, w.acceleration * w.acceleration, w.jerk * w.jerk);
            let v = x - h1;
            let a = x - h1 * 2.0 + h2;
            let j = x - h1 * 3.0 + h2 * 3.0 - h3;
            value += 0.5 * (wv * v.norm_squared() + wa * a.norm_squared() + wj * j.norm_squared());
            grad += v * wv + a * wa + j * wj;
            for k in 0..ARM_DOF {
                hess[(k, k)] += wv + wa + wj;
            }
        }
        Smoothing::Towards(seed) => {
            // Only enough to keep the Hessian definite: the damping does the rest.
            const PULL: f64 = 1e-6;
            let d = x - seed;
            value += 0.5 * PULL * d.norm_squared();
            grad += d * PULL;
            for k in 0..ARM_DOF {
                hess[(k, k)] += PULL;
            }
        }
    }
    Objective { value, grad, hess, position_error_m: ep.norm(), orientation_error_rad: eo.norm() }
}

#[derive(Debug, Clone)]
pub(crate) struct Solver {
    model: Arc<Model>,
    collision: Arc<CollisionModel>,
    config: IkConfig,
    /// `config` without the obstacle terms: tells "unreachable" from "blocked".
    free_config: IkConfig,
    dofs: [usize; ARM_DOF],
    target_link: LinkId,
    chain: Chain,
    /// Full joint vector holding the frozen joints' values.
    frozen: Vec<f64>,
    poses: Poses,
    world: Vec<(Point3<f64>, Point3<f64>)>,
    history: Option<[V6; 3]>,
    /// Evaluation at the last solution, reused by the next warm solve.
    cache: Option<Eval>,
    cur: Eval,
    trial: Eval,
    rng: SplitMix64,
}

/// Bounds of one Levenberg–Marquardt run.
#[derive(Debug, Clone, Copy)]
struct RunLimits {
    max_iterations: usize,
    /// Largest change of any joint in one iteration (rad).
    max_step: f64,
    /// Initial damping.
    lambda0: f64,
}

/// What a run's end state means.
#[derive(Debug)]
enum Outcome {
    Ok(IkSolution),
    Fail(IkError),
    /// Missed the target with an obstacle barrier active: collision or out of reach,
    /// decided by [`Solver::explain_blocked`].
    Blocked {
        collide: IkError,
        unreachable: IkError,
    },
}

/// The best failed cold attempt, kept for the report.
#[derive(Debug)]
struct Failure {
    error: IkError,
    blocked: Option<(IkError, V6, Smoothing, RunLimits)>,
}

/// Result of one Levenberg–Marquardt run.
#[derive(Debug, Clone, Copy)]
struct Run {
    objective: Objective,
    evaluations: u32,
    iterations: u32,
}

impl Solver {
    pub(crate) fn new(model: Arc<Model>, collision: Arc<CollisionModel>, config: IkConfig) -> Result<Self, IkError> {
        let setup = |m: String| IkError::Setup(m);
        if collision.dof() != model.dof() {
            return Err(setup("collision model was built for another model".into()));
        }
        let mut dofs = [0usize; ARM_DOF];
        for (slot, name) in dofs.iter_mut().zip(&config.joints) {
            *slot = model.dof_index(name).map_err(|e| setup(e.to_string()))?;
        }
        let target_link = model.frame(&config.target_frame).map_err(|e| setup(e.to_string()))?;
        let on_path: Vec<usize> = model.dof_path(target_link).iter().copied().filter(|d| dofs.contains(d)).collect();
        if on_path != dofs {
            return Err(setup(format!(
                "joints {:?} are not all on the path from '{}' to '{}', in order",
                config.joints,
                model.link(model.root()).name,
                config.target_frame
            )));
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let checks = [
            ("position_tolerance_m", config.position_tolerance_m),
            ("orientation_tolerance_rad", config.orientation_tolerance_rad),
            ("max_joint_step_rad", config.max_joint_step_rad),
            ("joint_limit_activation_rad", config.joint_limit_activation_rad),
        ];
        if let Some((name, v)) = checks.iter().find(|(_, v)| !positive(*v)) {
            return Err(setup(format!("{name} must be positive and finite, is {v}")));
        }
        for c in [config.self_collision, config.table.map(|t| t.clearance)].into_iter().flatten() {
            if !(c.margin_m.is_finite() && c.margin_m >= 0.0 && positive(c.activation_m)) {
                return Err(setup(format!("clearance {c:?}: margin must be ≥ 0, activation > 0")));
            }
        }

        let mut lower = V6::zeros();
        let mut upper = V6::zeros();
        for (k, &d) in dofs.iter().enumerate() {
            let j = model.dof_joint(d);
            if j.kind == JointKind::Prismatic {
                return Err(setup(format!("joint '{}' is prismatic; the arm IK expects revolute joints", j.name)));
            }
            let (lo, hi) = j.limits.map_or((f64::NEG_INFINITY, f64::INFINITY), |l| (l.lower, l.upper));
            lower[k] = lo;
            upper[k] = hi;
        }

        // Which body carries each capsule: one past the deepest IK joint above its link.
        let body_of = |link: LinkId| {
            let path = model.dof_path(link);
            (0..ARM_DOF).rev().find(|&k| path.contains(&dofs[k])).map_or(0, |k| k + 1)
        };
        let all = collision.capsules();
        let mut used: Vec<Option<usize>> = vec![None; all.len()];
        let mut capsules: Vec<BodyCapsule> = Vec::new();
        let mut take = |i: usize, capsules: &mut Vec<BodyCapsule>| -> usize {
            *used[i].get_or_insert_with(|| {
                let c = &all[i];
                capsules.push(BodyCapsule {
                    source: i,
                    link: c.link,
                    body: body_of(c.link),
                    a: c.a,
                    b: c.b,
                    radius_m: c.radius_m,
                    bound_m: 0.5 * (c.b - c.a).norm() + c.radius_m,
                });
                capsules.len() - 1
            })
        };
        let mut pairs = Vec::new();
        if config.self_collision.is_some() {
            for &(a, b) in collision.pairs() {
                let (ba, bb) = (body_of(all[a].link), body_of(all[b].link));
                if ba == bb {
                    continue; // the arm cannot change their distance
                }
                let (hi, lo) = if ba > bb { (a, b) } else { (b, a) };
                let (hi, lo) = (take(hi, &mut capsules), take(lo, &mut capsules));
                pairs.push(BodyPair { a: hi, b: lo });
            }
        }
        let mut table_capsules = Vec::new();
        if config.table.is_some() {
            for (i, c) in all.iter().enumerate() {
                if body_of(c.link) > 0 {
                    table_capsules.push(take(i, &mut capsules));
                }
            }
        }
        let world = vec![(Point3::origin(), Point3::origin()); capsules.len()];
        let chain = Chain {
            pre: [Isometry3::identity(); ARM_DOF],
            axis: dofs.map(|d| model.dof_joint(d).axis),
            tip: Isometry3::identity(),
            lower,
            upper,
            capsules,
            pairs,
            table_capsules,
        };
        let frozen = model.reference_configuration();
        let poses = model.new_poses();
        let rng = SplitMix64::new(config.seed);
        let free_config = IkConfig { self_collision: None, table: None, ..config.clone() };
        let mut solver = Self {
            model,
            collision,
            config,
            free_config,
            dofs,
            target_link,
            chain,
            frozen,
            poses,
            world,
            history: None,
            cache: None,
            cur: Eval::empty(),
            trial: Eval::empty(),
            rng,
        };
        solver.attach();
        Ok(solver)
    }

    pub(crate) fn config(&self) -> &IkConfig {
        &self.config
    }

    pub(crate) fn model(&self) -> &Arc<Model> {
        &self.model
    }

    pub(crate) fn dof_indices(&self) -> [usize; ARM_DOF] {
        self.dofs
    }

    pub(crate) fn current(&self) -> Option<[f64; ARM_DOF]> {
        self.history.map(|h| h[0].into())
    }

    /// Recomputes the chain's fixed transforms and the capsules' attachment from the frozen
    /// joint values.
    fn attach(&mut self) {
        let model = Arc::clone(&self.model);
        model.forward_unchecked(&self.frozen, self.poses.world_mut());
        let poses = &self.poses;
        let mut body_pose = [Isometry3::identity(); BODIES];
        for k in 0..ARM_DOF {
            let joint = model.dof_joint(self.dofs[k]);
            self.chain.pre[k] = body_pose[k].inv_mul(&(poses.get(joint.parent) * joint.origin));
            body_pose[k + 1] = *poses.get(joint.child);
        }
        self.chain.tip = body_pose[ARM_DOF].inv_mul(poses.get(self.target_link));
        let all = self.collision.capsules();
        for c in &mut self.chain.capsules {
            let original = &all[c.source];
            let to_body = body_pose[c.body].inv_mul(poses.get(c.link));
            c.a = to_body * original.a;
            c.b = to_body * original.b;
        }
        self.cache = None;
    }

    pub(crate) fn set_frozen(&mut self, q_full: &[f64]) -> Result<(), IkError> {
        self.model.check_configuration(q_full)?;
        let changed = q_full
            .iter()
            .zip(&self.frozen)
            .enumerate()
            .any(|(i, (a, b))| !self.dofs.contains(&i) && (a - b).abs() > 1e-9);
        if changed {
            for (i, v) in q_full.iter().enumerate() {
                if !self.dofs.contains(&i) {
                    self.frozen[i] = *v;
                }
            }
            self.attach();
        }
        Ok(())
    }

    fn check_arm(&self, q: &[f64; ARM_DOF]) -> Result<V6, IkError> {
        if let Some(k) = q.iter().position(|v| !v.is_finite()) {
            let name = self.model.dof_joint(self.dofs[k]).name.clone();
            return Err(IkError::InvalidJoints(crate::error::KinematicsError::NonFiniteJoint {
                index: self.dofs[k],
                name,
                value: q[k],
            }));
        }
        Ok(V6::from_column_slice(q))
    }

    pub(crate) fn reset(&mut self, q: &[f64; ARM_DOF]) -> Result<(), IkError> {
        let x = self.check_arm(q)?;
        self.history = Some([x; 3]);
        let mut e = Eval::empty();
        self.chain.evaluate(&self.config, &x, &mut self.world, &mut e);
        self.cache = Some(e);
        Ok(())
    }

    pub(crate) fn target_pose(&mut self, q: &[f64; ARM_DOF]) -> Result<Isometry3<f64>, IkError> {
        let x = self.check_arm(q)?;
        let mut e = Eval::empty();
        self.chain.evaluate(&self.config, &x, &mut self.world, &mut e);
        Ok(e.target)
    }

    /// Levenberg–Marquardt from `self.cur` (already evaluated).
    fn run(&mut self, target: &Isometry3<f64>, smoothing: &Smoothing, limits: RunLimits, obstacles: bool) -> Run {
        const STEP_TOLERANCE_RAD: f64 = 1e-7;
        let RunLimits { max_iterations, max_step, lambda0 } = limits;
        let config = if obstacles { &self.config } else { &self.free_config };
        let mut obj = objective(config, &self.cur, target, smoothing);
        let mut lambda = lambda0;
        let mut evaluations = 0;
        let mut iterations = 0;
        while (iterations as usize) < max_iterations {
            iterations += 1;
            let mut a = obj.hess;
            for k in 0..ARM_DOF {
                a[(k, k)] += lambda * (obj.hess[(k, k)] + 1e-9);
            }
            let Some(chol) = a.cholesky() else {
                lambda = (lambda * 10.0).max(1e-6);
                continue;
            };
            let mut step = -chol.solve(&obj.grad);
            let biggest = step.amax();
            if !biggest.is_finite() {
                break;
            }
            if biggest < STEP_TOLERANCE_RAD {
                break;
            }
            if biggest > max_step {
                step *= max_step / biggest;
            }
            let mut x = self.cur.x + step;
            for k in 0..ARM_DOF {
                x[k] = x[k].clamp(self.chain.lower[k] + 1e-9, self.chain.upper[k] - 1e-9);
            }
            self.chain.evaluate(config, &x, &mut self.world, &mut self.trial);
            evaluations += 1;
            let trial = objective(config, &self.trial, target, smoothing);
            // Interior-point safeguard: from a configuration that keeps every clearance, never
            // step to one that does not, however hard the target pulls.
            let keeps_clearance = feasible(config, &self.trial) || !feasible(config, &self.cur);
            if trial.value < obj.value && keeps_clearance {
                std::mem::swap(&mut self.cur, &mut self.trial);
                let converged = obj.value - trial.value <= 1e-15 * obj.value.max(1e-300);
                obj = trial;
                lambda = (lambda / 3.0).max(1e-12);
                if converged {
                    break;
                }
            } else {
                lambda *= 4.0;
                if lambda > 1e10 {
                    break;
                }
            }
        }
        Run { objective: obj, evaluations, iterations }
    }

    /// Turns the state after a run into a solution, a failure, or "blocked": the target was
    /// missed while an obstacle barrier was holding the arm back.
    fn classify(&self, run: &Run, previous: Option<&V6>) -> Outcome {
        let e = &self.cur;
        let o = &run.objective;
        let cfg = &self.config;
        let table_clearance = cfg.table.map(|t| t.clearance);
        let violated = |min: f64, c: Option<Clearance>| c.is_some_and(|c| min < c.margin_m - 1e-9);
        let near = |min: f64, c: Option<Clearance>| c.is_some_and(|c| min < c.margin_m + 0.5 * c.activation_m);
        let collide = |prefer_self: bool| {
            let self_hit = e.self_pair.map(|i| {
                let p = self.chain.pairs[i];
                (
                    Obstacle::SelfCollision { a: self.chain.capsules[p.a].link, b: self.chain.capsules[p.b].link },
                    e.self_min_m,
                )
            });
            let table_hit =
                e.table_capsule.map(|i| (Obstacle::Table { link: self.chain.capsules[i].link }, e.table_min_m));
            let (obstacle, clearance_m) = if prefer_self { self_hit.or(table_hit) } else { table_hit.or(self_hit) }
                .unwrap_or((Obstacle::Table { link: self.target_link }, f64::INFINITY));
            IkError::WouldCollide {
                obstacle,
                clearance_m,
                position_error_m: o.position_error_m,
                orientation_error_rad: o.orientation_error_rad,
            }
        };
        if violated(e.self_min_m, cfg.self_collision) {
            return Outcome::Fail(collide(true));
        }
        if violated(e.table_min_m, table_clearance) {
            return Outcome::Fail(collide(false));
        }
        if o.position_error_m > cfg.position_tolerance_m || o.orientation_error_rad > cfg.orientation_tolerance_rad {
            let unreachable = IkError::Unreachable {
                position_error_m: o.position_error_m,
                orientation_error_rad: o.orientation_error_rad,
            };
            let self_near = near(e.self_min_m, cfg.self_collision);
            if self_near || near(e.table_min_m, table_clearance) {
                return Outcome::Blocked { collide: collide(self_near), unreachable };
            }
            return Outcome::Fail(unreachable);
        }
        let mut max_step_rad = 0.0;
        if let Some(prev) = previous {
            let d = e.x - prev;
            let (joint, step) =
                d.iter().enumerate().fold((0, 0.0f64), |acc, (k, v)| if v.abs() > acc.1 { (k, v.abs()) } else { acc });
            if step > cfg.max_joint_step_rad {
                return Outcome::Fail(IkError::WouldJump { joint, step_rad: step, limit_rad: cfg.max_joint_step_rad });
            }
            max_step_rad = step;
        }
        Outcome::Ok(IkSolution {
            q: e.x.into(),
            position_error_m: o.position_error_m,
            orientation_error_rad: o.orientation_error_rad,
            self_clearance_m: e.self_min_m,
            table_clearance_m: e.table_min_m,
            max_step_rad,
            evaluations: run.evaluations,
            iterations: run.iterations,
        })
    }

    /// After a blocked run from `start`: would the target be reached without the obstacle
    /// terms? Then the obstacle is the reason; otherwise the target is out of reach anyway.
    fn explain_blocked(
        &mut self,
        start: &V6,
        target: &Isometry3<f64>,
        smoothing: &Smoothing,
        limits: RunLimits,
        collide: IkError,
        unreachable: IkError,
    ) -> IkError {
        self.chain.evaluate(&self.free_config, start, &mut self.world, &mut self.cur);
        let run = self.run(target, smoothing, limits, false);
        let o = run.objective;
        if o.position_error_m <= self.config.position_tolerance_m
            && o.orientation_error_rad <= self.config.orientation_tolerance_rad
        {
            collide
        } else {
            unreachable
        }
    }

    pub(crate) fn solve_warm(&mut self, target: &Isometry3<f64>) -> Result<IkSolution, IkError> {
        let history = self.history.ok_or(IkError::NotInitialized)?;
        let mut extra = 0;
        match &self.cache {
            Some(c) => self.cur.clone_from(c),
            None => {
                self.chain.evaluate(&self.config, &history[0], &mut self.world, &mut self.cur);
                extra = 1;
            }
        }
        let smoothing = Smoothing::History(history);
        let limits = RunLimits { max_iterations: self.config.warm_iterations, max_step: 0.2, lambda0: 1e-4 };
        let mut run = self.run(target, &smoothing, limits, true);
        run.evaluations += extra;
        let result = match self.classify(&run, Some(&history[0])) {
            Outcome::Ok(solution) => Ok(solution),
            Outcome::Fail(e) => Err(e),
            Outcome::Blocked { collide, unreachable } => {
                Err(self.explain_blocked(&history[0], target, &smoothing, limits, collide, unreachable))
            }
        };
        if result.is_ok() {
            self.history = Some([self.cur.x, history[0], history[1]]);
            self.cache = Some(self.cur.clone());
        }
        result
    }

    pub(crate) fn reseed(&mut self, seed: u64) {
        self.rng = SplitMix64::new(seed);
    }

    pub(crate) fn solve_cold(&mut self, target: &Isometry3<f64>, seed: &[f64; ARM_DOF]) -> Result<IkSolution, IkError> {
        let seed = self.check_arm(seed)?;
        const EXTRA_ATTEMPTS_FOR_PRECISION: usize = 4;
        let mut best: Option<Failure> = None;
        let mut best_error = f64::INFINITY;
        let mut candidate: Option<(f64, IkSolution)> = None;
        let mut retries_left = usize::MAX;
        let mut evaluations = 0;
        for attempt in 0..self.config.cold_attempts.max(1) {
            let start = if attempt == 0 {
                let mut s = seed;
                for k in 0..ARM_DOF {
                    s[k] = s[k].clamp(self.chain.lower[k] + 1e-9, self.chain.upper[k] - 1e-9);
                }
                s
            } else {
                let mut s = V6::zeros();
                for k in 0..ARM_DOF {
                    let lo = self.chain.lower[k].max(-std::f64::consts::PI);
                    let hi = self.chain.upper[k].min(std::f64::consts::PI);
                    s[k] = self.rng.range(lo, hi);
                }
                s
            };
            self.chain.evaluate(&self.config, &start, &mut self.world, &mut self.cur);
            evaluations += 1;
            let smoothing = Smoothing::Towards(start);
            let limits = RunLimits { max_iterations: self.config.cold_iterations, max_step: 0.5, lambda0: 1e-2 };
            let mut run = self.run(target, &smoothing, limits, true);
            evaluations += run.evaluations;
            run.evaluations = evaluations;
            let failure = match self.classify(&run, None) {
                Outcome::Ok(solution) => {
                    // Within tolerance but not converged (pressed against an obstacle or a
                    // singularity on this branch): a few more starts may find a clean branch.
                    let precise = solution.position_error_m <= 0.1 * self.config.position_tolerance_m
                        && solution.orientation_error_rad <= 0.1 * self.config.orientation_tolerance_rad;
                    if precise {
                        return Ok(solution);
                    }
                    let score = solution.position_error_m / self.config.position_tolerance_m
                        + solution.orientation_error_rad / self.config.orientation_tolerance_rad;
                    if candidate.is_none_or(|(best, _)| score < best) {
                        candidate = Some((score, solution));
                    }
                    retries_left = retries_left.min(EXTRA_ATTEMPTS_FOR_PRECISION);
                    if retries_left == 0 {
                        break;
                    }
                    retries_left -= 1;
                    continue;
                }
                Outcome::Fail(e) => Failure { error: e, blocked: None },
                Outcome::Blocked { collide, unreachable } => {
                    Failure { error: unreachable, blocked: Some((collide, start, smoothing, limits)) }
                }
            };
            let err = run.objective.position_error_m + 0.1 * run.objective.orientation_error_rad;
            if err < best_error {
                best_error = err;
                best = Some(failure);
            }
        }
        if let Some((_, mut solution)) = candidate {
            solution.evaluations = evaluations;
            return Ok(solution);
        }
        Err(match best {
            None => IkError::Unreachable { position_error_m: f64::INFINITY, orientation_error_rad: f64::INFINITY },
            Some(Failure { error, blocked: None }) => error,
            Some(Failure { error, blocked: Some((collide, start, smoothing, limits)) }) => {
                self.explain_blocked(&start, target, &smoothing, limits, collide, error)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::names;

    fn solver() -> Solver {
        let model = Arc::new(Model::ur5_allegro().expect("model"));
        let collision = Arc::new(CollisionModel::new(&model));
        Solver::new(model, collision, IkConfig::default()).expect("solver")
    }

    fn random_arm(rng: &mut SplitMix64) -> V6 {
        V6::from_fn(|_, _| rng.range(-3.0, 3.0))
    }

    #[test]
    fn chain_matches_full_forward_kinematics() {
        let mut s = solver();
        let mut rng = SplitMix64::new(11);
        let model = Arc::clone(&s.model);
        let target = model.frame(names::HAND_TCP).expect("frame");
        let mut poses = model.new_poses();
        let mut q_full = model.reference_configuration();
        for _ in 0..200 {
            // Random fingers too: the frozen joints must be carried along.
            for v in q_full.iter_mut().skip(6) {
                *v = rng.range(0.0, 0.3);
            }
            s.set_frozen(&q_full).expect("frozen");
            let x = random_arm(&mut rng);
            for k in 0..ARM_DOF {
                q_full[s.dofs[k]] = x[k];
            }
            model.forward_kinematics(&q_full, &mut poses).expect("fk");
            let mut e = Eval::empty();
            s.chain.evaluate(&s.config, &x, &mut s.world, &mut e);
            let full = poses.get(target);
            assert!((full.translation.vector - e.target.translation.vector).norm() < 1e-12);
            assert!(full.rotation.angle_to(&e.target.rotation) < 1e-7);
            for (c, seg) in s.chain.capsules.iter().zip(&s.world) {
                let original = &s.collision.capsules()[c.source];
                let (a, b) = original.world_segment(poses.get(original.link));
                assert!((a - seg.0).norm() < 1e-12 && (b - seg.1).norm() < 1e-12, "{:?}", model.link(c.link).name);
            }
            let mut jac = model.new_jacobian();
            model.jacobian(&poses, target, &mut jac).expect("jacobian");
            for k in 0..ARM_DOF {
                let col = jac.column(s.dofs[k]);
                assert!((col - e.jac.column(k)).norm() < 1e-12);
            }
        }
    }

    /// The analytic gradient of the full objective (pose, smoothness, every barrier) agrees
    /// with central differences, including near obstacles.
    #[test]
    fn objective_gradient_matches_finite_differences() {
        let mut s = solver();
        let mut rng = SplitMix64::new(12);
        let mut checked_barrier = 0;
        for _ in 0..400 {
            let x = random_arm(&mut rng);
            let mut e = Eval::empty();
            s.chain.evaluate(&s.config, &x, &mut s.world, &mut e);
            if e.barrier > 1e3 {
                continue; // deep in the quadratic continuation: still smooth, but stiff
            }
            if e.barrier > 0.0 {
                checked_barrier += 1;
            }
            let target = Isometry3::new(Vector3::new(0.4, 0.1, 0.3), Vector3::new(0.3, -2.0, 0.5));
            let smoothing = Smoothing::History([x * 0.99, x * 0.97, x * 0.96]);
            let o = objective(&s.config, &e, &target, &smoothing);
            let h = 1e-6;
            for k in 0..ARM_DOF {
                let mut xp = x;
                xp[k] += h;
                let mut xm = x;
                xm[k] -= h;
                let mut ep = Eval::empty();
                let mut em = Eval::empty();
                s.chain.evaluate(&s.config, &xp, &mut s.world, &mut ep);
                s.chain.evaluate(&s.config, &xm, &mut s.world, &mut em);
                let fd = (objective(&s.config, &ep, &target, &smoothing).value
                    - objective(&s.config, &em, &target, &smoothing).value)
                    / (2.0 * h);
                let tol = 1e-4 * (1.0 + fd.abs().max(o.grad[k].abs()));
                assert!((fd - o.grad[k]).abs() < tol, "joint {k}: analytic {} vs numeric {fd} at {x:?}", o.grad[k]);
            }
        }
        assert!(checked_barrier > 20, "too few configurations near an obstacle ({checked_barrier})");
    }

    #[test]
    fn rotation_log_and_its_jacobian() {
        let mut rng = SplitMix64::new(13);
        for _ in 0..1000 {
            let phi = Vector3::new(rng.range(-1.5, 1.5), rng.range(-1.5, 1.5), rng.range(-1.5, 1.5));
            let q = UnitQuaternion::from_scaled_axis(phi);
            assert!((log_so3(&q) - phi).norm() < 1e-12);
            // d log(exp(ω dt) R)/dt = J_l⁻¹(φ) ω
            let omega = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
            let dt = 1e-7;
            let fd = (log_so3(&(UnitQuaternion::from_scaled_axis(omega * dt) * q))
                - log_so3(&(UnitQuaternion::from_scaled_axis(-omega * dt) * q)))
                / (2.0 * dt);
            assert!((fd - left_jacobian_inverse(&phi) * omega).norm() < 1e-6);
        }
    }

    #[test]
    fn barrier_is_smooth_and_grows_towards_zero() {
        let (act, w) = (0.03, 1.0);
        assert_eq!(barrier(act, act, w), (0.0, 0.0, 0.0));
        let mut last = 0.0;
        for i in 1..1000 {
            let d = act * (1.0 - i as f64 / 1000.0);
            let (v, g, h) = barrier(d, act, w);
            assert!(v > last && g < 0.0 && h > 0.0);
            last = v;
            let e = 1e-9;
            let fd = (barrier(d + e, act, w).0 - barrier(d - e, act, w).0) / (2.0 * e);
            assert!((fd - g).abs() < 1e-4 * (1.0 + g.abs()), "d {d}: {fd} vs {g}");
        }
        // Continued below the threshold: finite and still pushing out.
        let (v, g, _) = barrier(-0.01, act, w);
        assert!(v.is_finite() && v > last && g < 0.0);
    }
}
