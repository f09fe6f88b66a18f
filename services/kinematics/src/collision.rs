//! Self-collision and table clearance on capsules.
//!
//! Every collision primitive of the model becomes one or more capsules that enclose it:
//! capsules are kept, spheres are capsules of zero length, a cylinder becomes the capsule of
//! the same axis and radius (its rims are inside), and a box is cut along its middle
//! dimension into slabs of roughly square section, each enclosed by a capsule along the
//! longest dimension. Meshes are ignored (the descriptions in `urdf/` have none).
//!
//! Which pairs are checked is decided once, as a setup assistant does: links on the same
//! rigid body or separated by a single movable joint are never checked; then the model is
//! sampled at random configurations (deterministic seed) and the link pairs that overlap in
//! nearly every sample ("always": structural overlaps) or never come within
//! [`PairOptions::never_distance_m`] ("never") are dropped.
//!
//! Distances are signed (negative: penetration depth) between the capsule surfaces, with
//! the closest points on the two segments; their gradients with respect to the joint vector
//! follow from the point Jacobians at those points.

use nalgebra::{Isometry3, Point3, Unit, Vector3};

use crate::fk::Poses;
use crate::model::{Geometry, LinkId, Model};
use crate::rng::SplitMix64;

/// A capsule rigidly attached to a link: the points within `radius_m` of the segment `a`–`b`
/// (link frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    pub link: LinkId,
    pub a: Point3<f64>,
    pub b: Point3<f64>,
    pub radius_m: f64,
}

impl Capsule {
    /// The capsule's segment in the root frame, for the link pose `pose`.
    #[must_use]
    #[inline]
    pub fn world_segment(&self, pose: &Isometry3<f64>) -> (Point3<f64>, Point3<f64>) {
        (pose * self.a, pose * self.b)
    }
}

/// Signed distance between the capsules of one checked pair, at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairDistance {
    /// Index into [`CollisionModel::pairs`].
    pub pair: usize,
    /// Distance between the surfaces (m); negative when they overlap.
    pub distance_m: f64,
    /// Closest point on the first capsule's segment (root frame).
    pub point_a: Point3<f64>,
    /// Closest point on the second capsule's segment (root frame).
    pub point_b: Point3<f64>,
    /// Unit vector from `point_b` to `point_a`: moving A along it increases the distance.
    pub normal: Vector3<f64>,
}

/// The table as a half-space: points `p` with `normal · p ≥ offset_m` are above it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TablePlane {
    pub normal: Unit<Vector3<f64>>,
    pub offset_m: f64,
}

impl TablePlane {
    /// A horizontal table top at height `height_m` in the root frame (z up).
    #[must_use]
    pub fn horizontal(height_m: f64) -> Self {
        Self { normal: Vector3::z_axis(), offset_m: height_m }
    }

    /// Height of `p` above the plane (m).
    #[must_use]
    #[inline]
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset_m
    }
}

/// How the checked pairs are chosen (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairOptions {
    /// Random configurations sampled.
    pub samples: usize,
    pub seed: u64,
    /// A pair overlapping in at least this fraction of the samples is a structural overlap.
    pub always_fraction: f64,
    /// A pair never closer than this in any sample is not checked (m).
    pub never_distance_m: f64,
}

impl Default for PairOptions {
    fn default() -> Self {
        Self { samples: 2000, seed: 0x5eed_c011_1510, always_fraction: 0.95, never_distance_m: 0.005 }
    }
}

/// The capsules of a model and the pairs worth checking.
#[derive(Debug, Clone)]
pub struct CollisionModel {
    capsules: Vec<Capsule>,
    /// Capsule index pairs (first, second).
    pairs: Vec<(usize, usize)>,
    /// Capsules of links that move relative to the root (candidates for table checks).
    moving: Vec<usize>,
    dof: usize,
}

impl CollisionModel {
    /// Capsules of `model` and the pairs chosen with the default [`PairOptions`].
    #[must_use]
    pub fn new(model: &Model) -> Self {
        Self::with_options(model, PairOptions::default())
    }

    #[must_use]
    pub fn with_options(model: &Model, options: PairOptions) -> Self {
        let capsules = capsules_of(model);
        let moving = (0..capsules.len()).filter(|&c| !model.dof_path(capsules[c].link).is_empty()).collect();
        let mut this = Self { capsules, pairs: Vec::new(), moving, dof: model.dof() };
        this.pairs = this.choose_pairs(model, &options);
        this
    }

    #[must_use]
    pub fn capsules(&self) -> &[Capsule] {
        &self.capsules
    }

    /// The checked pairs, as indices into [`CollisionModel::capsules`].
    #[must_use]
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    /// The links of the checked pairs (each link pair once).
    #[must_use]
    pub fn link_pairs(&self) -> Vec<(LinkId, LinkId)> {
        let mut v: Vec<(LinkId, LinkId)> =
            self.pairs.iter().map(|&(a, b)| (self.capsules[a].link, self.capsules[b].link)).collect();
        v.dedup();
        v
    }

    /// Signed distance of every checked pair at `poses`, into `out` (resized once to the
    /// number of pairs, then reused: no allocation in steady state).
    pub fn distances(&self, poses: &Poses, out: &mut Vec<PairDistance>) {
        out.clear();
        for (i, &(a, b)) in self.pairs.iter().enumerate() {
            out.push(self.pair_distance(poses, i, a, b));
        }
    }

    /// The smallest signed distance over the checked pairs, if any pair exists.
    #[must_use]
    pub fn min_distance(&self, poses: &Poses) -> Option<PairDistance> {
        self.pairs
            .iter()
            .enumerate()
            .map(|(i, &(a, b))| self.pair_distance(poses, i, a, b))
            .min_by(|x, y| x.distance_m.total_cmp(&y.distance_m))
    }

    fn pair_distance(&self, poses: &Poses, pair: usize, a: usize, b: usize) -> PairDistance {
        let (ca, cb) = (&self.capsules[a], &self.capsules[b]);
        let (a0, a1) = ca.world_segment(poses.get(ca.link));
        let (b0, b1) = cb.world_segment(poses.get(cb.link));
        let (pa, pb) = closest_points_segments(&a0, &a1, &b0, &b1);
        let d = pa - pb;
        let norm = d.norm();
        let normal = if norm > 1e-12 { d / norm } else { fallback_normal(&(a1 - a0), &(b1 - b0)) };
        PairDistance { pair, distance_m: norm - ca.radius_m - cb.radius_m, point_a: pa, point_b: pb, normal }
    }

    /// Gradient of `d.distance_m` with respect to the joint vector, into `grad` (length
    /// dof). Exact wherever the closest points are unique.
    pub fn distance_gradient(&self, model: &Model, poses: &Poses, d: &PairDistance, grad: &mut [f64]) {
        grad.fill(0.0);
        let (a, b) = self.pairs[d.pair];
        accumulate_point_gradient(model, poses, self.capsules[a].link, &d.point_a, &d.normal, 1.0, grad);
        accumulate_point_gradient(model, poses, self.capsules[b].link, &d.point_b, &d.normal, -1.0, grad);
    }

    /// The smallest height of any moving capsule's surface above `plane` (m; negative:
    /// below it), with the capsule index and the lowest point of its segment.
    #[must_use]
    pub fn table_clearance(&self, poses: &Poses, plane: &TablePlane) -> Option<(f64, usize, Point3<f64>)> {
        self.moving
            .iter()
            .map(|&c| {
                let cap = &self.capsules[c];
                let (p0, p1) = cap.world_segment(poses.get(cap.link));
                let low = if plane.height(&p0) <= plane.height(&p1) { p0 } else { p1 };
                (plane.height(&low) - cap.radius_m, c, low)
            })
            .min_by(|x, y| x.0.total_cmp(&y.0))
    }

    /// Gradient of the table clearance of capsule `capsule` at its lowest point `low`.
    pub fn table_gradient(
        &self,
        model: &Model,
        poses: &Poses,
        plane: &TablePlane,
        capsule: usize,
        low: &Point3<f64>,
        grad: &mut [f64],
    ) {
        grad.fill(0.0);
        accumulate_point_gradient(model, poses, self.capsules[capsule].link, low, &plane.normal, 1.0, grad);
    }

    fn choose_pairs(&self, model: &Model, options: &PairOptions) -> Vec<(usize, usize)> {
        // Candidate link pairs: both have capsules, more than one movable joint apart.
        let mut links: Vec<LinkId> = self.capsules.iter().map(|c| c.link).collect();
        links.dedup();
        let caps_of = |l: LinkId| (0..self.capsules.len()).filter(move |&c| self.capsules[c].link == l);
        let mut candidates = Vec::new();
        for (i, &la) in links.iter().enumerate() {
            for &lb in &links[i + 1..] {
                if joints_between(model, la, lb) > 1 {
                    candidates.push((la, lb));
                }
            }
        }
        if options.samples == 0 {
            return candidates
                .iter()
                .flat_map(|&(la, lb)| caps_of(la).flat_map(move |a| caps_of(lb).map(move |b| (a, b))))
                .collect();
        }
        let mut rng = SplitMix64::new(options.seed);
        let limits: Vec<(f64, f64)> = model
            .limits()
            .map(|(lo, hi)| (lo.max(-std::f64::consts::PI * 2.0), hi.min(std::f64::consts::PI * 2.0)))
            .collect();
        let mut poses = model.new_poses();
        let mut q = vec![0.0; model.dof()];
        let mut overlaps = vec![0usize; candidates.len()];
        let mut closest = vec![f64::INFINITY; candidates.len()];
        for _ in 0..options.samples {
            for (v, &(lo, hi)) in q.iter_mut().zip(&limits) {
                *v = rng.range(lo, hi);
            }
            model.forward_unchecked(&q, poses.world_mut());
            for (k, &(la, lb)) in candidates.iter().enumerate() {
                let mut d_min = f64::INFINITY;
                for a in caps_of(la) {
                    for b in caps_of(lb) {
                        d_min = d_min.min(self.pair_distance(&poses, 0, a, b).distance_m);
                    }
                }
                if d_min < 0.0 {
                    overlaps[k] += 1;
                }
                closest[k] = closest[k].min(d_min);
            }
        }
        let always = (options.always_fraction * options.samples as f64).ceil() as usize;
        candidates
            .iter()
            .enumerate()
            .filter(|&(k, _)| overlaps[k] < always && closest[k] <= options.never_distance_m)
            .flat_map(|(_, &(la, lb))| caps_of(la).flat_map(move |a| caps_of(lb).map(move |b| (a, b))))
            .collect()
    }

    pub(crate) fn dof(&self) -> usize {
        self.dof
    }
}

/// Number of movable joints on the path between two links.
fn joints_between(model: &Model, a: LinkId, b: LinkId) -> usize {
    let (pa, pb) = (model.dof_path(a), model.dof_path(b));
    let common = pa.iter().zip(pb).take_while(|(x, y)| x == y).count();
    pa.len() + pb.len() - 2 * common
}

/// Adds `sign · direction · ∂p/∂q` for a point `p` fixed to `link`.
fn accumulate_point_gradient(
    model: &Model,
    poses: &Poses,
    link: LinkId,
    p: &Point3<f64>,
    direction: &Vector3<f64>,
    sign: f64,
    grad: &mut [f64],
) {
    for &dof in model.dof_path(link) {
        let (axis, origin, revolute) = model.world_axis(poses, dof);
        let v = if revolute { axis.cross(&(p.coords - origin)) } else { axis };
        grad[dof] += sign * direction.dot(&v);
    }
}

/// A normal for segments that touch: perpendicular to both if they cross, else any
/// perpendicular to the first.
pub(crate) fn fallback_normal(da: &Vector3<f64>, db: &Vector3<f64>) -> Vector3<f64> {
    let c = da.cross(db);
    if c.norm() > 1e-12 {
        return c.normalize();
    }
    let t = if da.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let c = da.cross(&t);
    if c.norm() > 1e-12 { c.normalize() } else { Vector3::z() }
}

/// Closest points of segments `p0`–`p1` and `q0`–`q1`. Minimises |P(s) − Q(t)|² over the
/// unit square: the unconstrained minimiser clamped on s, then t recomputed and clamped,
/// then s recomputed for the clamped t (the minimum lies on that edge when t was clamped).
#[must_use]
#[inline]
pub fn closest_points_segments(
    p0: &Point3<f64>,
    p1: &Point3<f64>,
    q0: &Point3<f64>,
    q1: &Point3<f64>,
) -> (Point3<f64>, Point3<f64>) {
    const EPS: f64 = 1e-18;
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let (s, t) = if a <= EPS && e <= EPS {
        (0.0, 0.0)
    } else if a <= EPS {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            // Parallel segments (denom ≈ 0): any s works; start from the first end.
            let mut s = if denom > EPS * a * e { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    (p0 + d1 * s, q0 + d2 * t)
}

/// The capsules enclosing every collision primitive of `model`, in link order.
fn capsules_of(model: &Model) -> Vec<Capsule> {
    let mut out = Vec::new();
    for (i, link) in model.links().iter().enumerate() {
        for shape in &link.collisions {
            let o = &shape.origin;
            let id = LinkId(i);
            let along_z = |half: f64, radius_m: f64| Capsule {
                link: id,
                a: o * Point3::new(0.0, 0.0, -half),
                b: o * Point3::new(0.0, 0.0, half),
                radius_m,
            };
            match &shape.geometry {
                Geometry::Capsule { radius_m, length_m } => out.push(along_z(length_m / 2.0, *radius_m)),
                Geometry::Cylinder { radius_m, length_m } => out.push(along_z(length_m / 2.0, *radius_m)),
                Geometry::Sphere { radius_m } => out.push(along_z(0.0, *radius_m)),
                Geometry::Box { half_extents_m } => box_capsules(id, o, half_extents_m, &mut out),
                Geometry::Mesh { .. } => {}
            }
        }
    }
    out
}

/// Capsules enclosing a box: slabs cut across the middle dimension, each enclosed by a
/// capsule along the longest one whose radius is the slab's half section diagonal.
fn box_capsules(link: LinkId, origin: &Isometry3<f64>, half: &Vector3<f64>, out: &mut Vec<Capsule>) {
    let mut axes = [0usize, 1, 2];
    axes.sort_by(|&i, &j| half[j].total_cmp(&half[i]));
    let [long, mid, short] = axes;
    let slabs = ((half[mid] / half[short]).round() as usize).max(1);
    let slab_half = half[mid] / slabs as f64;
    let radius_m = (half[short] * half[short] + slab_half * slab_half).sqrt();
    for i in 0..slabs {
        let mut centre = Vector3::zeros();
        centre[mid] = -half[mid] + slab_half * (2 * i + 1) as f64;
        let mut end = Vector3::zeros();
        end[long] = half[long];
        out.push(Capsule {
            link,
            a: origin * Point3::from(centre - end),
            b: origin * Point3::from(centre + end),
            radius_m,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    /// Reference distance: the distance from P(s) to the segment Q is convex in s, so a
    /// ternary search over s finds the minimum to machine precision.
    fn reference(p0: &Point3<f64>, p1: &Point3<f64>, q0: &Point3<f64>, q1: &Point3<f64>) -> f64 {
        let d2 = q1 - q0;
        let e = d2.dot(&d2);
        let g = |s: f64| {
            let a = p0 + (p1 - p0) * s;
            let t = if e > 0.0 { ((a - q0).dot(&d2) / e).clamp(0.0, 1.0) } else { 0.0 };
            (a - (q0 + d2 * t)).norm()
        };
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..200 {
            let (m1, m2) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
            if g(m1) <= g(m2) { hi = m2 } else { lo = m1 }
        }
        g(0.5 * (lo + hi)).min(g(0.0)).min(g(1.0))
    }

    #[test]
    fn segment_distances_match_a_reference_search() {
        let mut rng = SplitMix64::new(7);
        let mut r = || rng.range(-1.0, 1.0);
        for i in 0..2000 {
            let (p0, q0) = (p(r(), r(), r()), p(r(), r(), r()));
            let mut p1 = p(r(), r(), r());
            let mut q1 = p(r(), r(), r());
            match i % 5 {
                0 => q1 = q0 + (p1 - p0) * 0.7, // parallel
                1 => p1 = p0,                   // point vs segment
                2 => {
                    p1 = p0;
                    q1 = q0;
                } // point vs point
                _ => {}
            }
            let (a, b) = closest_points_segments(&p0, &p1, &q0, &q1);
            let d = (a - b).norm();
            let reference = reference(&p0, &p1, &q0, &q1);
            assert!((d - reference).abs() < 1e-9, "case {i}: {d} vs reference {reference}");
        }
    }

    #[test]
    fn crossing_segments_touch() {
        let (a, b) =
            closest_points_segments(&p(-1.0, 0.0, 0.0), &p(1.0, 0.0, 0.0), &p(0.0, -1.0, 0.0), &p(0.0, 1.0, 0.0));
        assert!((a - b).norm() < 1e-15);
        let (a, b) =
            closest_points_segments(&p(-1.0, 0.0, 0.0), &p(1.0, 0.0, 0.0), &p(0.5, -1.0, 0.3), &p(0.5, 1.0, 0.3));
        assert!(((a - b).norm() - 0.3).abs() < 1e-15);
        assert!((a - p(0.5, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn box_capsules_enclose_the_box() {
        let half = Vector3::new(0.0204, 0.0565, 0.0475);
        let origin = Isometry3::translation(-0.0093, 0.0, -0.0475);
        let mut caps = Vec::new();
        box_capsules(LinkId(0), &origin, &half, &mut caps);
        assert_eq!(caps.len(), 2);
        let mut rng = SplitMix64::new(3);
        for _ in 0..20_000 {
            // Points on the box surface (the interior then is enclosed too: capsules are convex
            // unions covering every slab).
            let mut local = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
            let axis = (rng.next_u64() % 3) as usize;
            local[axis] = local[axis].signum();
            let point = origin * Point3::from(local.component_mul(&half));
            let inside = caps.iter().any(|c| {
                let (a, b) = closest_points_segments(&point, &point, &c.a, &c.b);
                (a - b).norm() <= c.radius_m + 1e-12
            });
            assert!(inside, "box point {point} outside every capsule");
        }
    }
}
