//! Fast evaluation of the posterior mean for the surface extraction: SIMD over the contacts
//! (run-time CPU dispatch through `pulp`, as faer does), f64 throughout.
//!
//! Every grid sample goes through [`FieldEvaluator::values`], whose result for a point does
//! not depend on which other points are evaluated with it (every choice below is made per
//! point): that is what makes the narrow band bit-identical to dense evaluation.
//! [`FieldEvaluator::block_bounds`] encloses the mean over an axis-aligned box from a
//! second-order Taylor model at its centre with rigorous remainders (see [`crate::narrowband`]).
//!
//! Where a point is within the kernel radius R of every contact (the usual case: R is at
//! least the diagonal of the region), the kernel sum splits into an exact quadratic
//! polynomial and a cubic part:
//! Σ αᵢ k(rᵢ) = Σ αᵢ (1 − 3rᵢ²/R²) + (2/R³) Σ αᵢ rᵢ³,
//! and the first sum is evaluated in O(1) from three moments of the weights. Only rᵢ³ is
//! left per contact. Elsewhere the clamped kernel is summed term by term. Coordinates are
//! taken relative to the contacts' centroid so that the expanded polynomial does not
//! cancel digits.
//!
//! rᵢ = √(rᵢ²) is the cost of every term. On AVX-512 it is computed from the 14-bit
//! reciprocal square root estimate refined by two Newton steps (a few ulp, far below the
//! 1e-9 the results are checked to), elsewhere by the exact square root.

use pulp::{Simd, WithSimd};

use crate::{gp::GpSurface, kernel::norm, prior::SpherePrior};

/// Contacts are padded with zero weights to a multiple of the widest SIMD register.
pub const PAD: usize = 8;

/// Floor of r² before the reciprocal square root (r = 0 exactly gives r = 0, 1/r = 1e150).
const TINY_R2: f64 = 1e-300;

/// Σ αᵢ (1 − 3|x − cᵢ|²/R²) = c0 + b·x + q|x|², x relative to the centroid.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Quadratic {
    c0: f64,
    b: [f64; 3],
    q: f64,
}

impl Quadratic {
    #[inline]
    fn value(&self, x: [f64; 3]) -> f64 {
        let xx = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
        self.c0 + (self.b[0] * x[0] + self.b[1] * x[1] + self.b[2] * x[2]) + self.q * xx
    }

    #[inline]
    fn gradient(&self, x: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|a| self.b[a] + 2.0 * self.q * x[a])
    }
}

#[derive(Debug, Clone)]
pub struct FieldEvaluator {
    /// Contact coordinates relative to `origin`, padded.
    cx: Vec<f64>,
    cy: Vec<f64>,
    cz: Vec<f64>,
    alpha: Vec<f64>,
    /// 2αᵢ/R³: the weights of rᵢ³ in the split form.
    cubic: Vec<f64>,
    abs_alpha: Vec<f64>,
    n: usize,
    origin: [f64; 3],
    quadratic: Quadratic,
    /// Bounding box of the contacts (relative to `origin`); empty when there are none.
    contacts_lo: [f64; 3],
    contacts_hi: [f64; 3],
    prior: SpherePrior,
    radius_m: f64,
    inv_radius: f64,
    sum_abs_alpha: f64,
    arch: pulp::Arch,
    #[cfg(target_arch = "x86_64")]
    v4: Option<pulp::x86::V4>,
}

/// The Taylor model of [`FieldEvaluator::block_bounds_with`]: second order (cheaper per
/// block) or third order for the contacts away from the block (tighter; the band it leaves
/// is about half as wide).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoundOrder {
    Second,
    Third,
}

/// The kernel sum (μ without the prior) over a box: v + g·d + ½dᵀHd + ⅙T[d,d,d] about
/// `centre`, within ± `remainder` at every point of the box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockModel {
    centre: [f64; 3],
    value: f64,
    grad: [f64; 3],
    /// xx xy xz yy yz zz
    hess: [f64; 6],
    /// xxx xxy xxz xyy xyz xzz yyy yyz yzz zzz
    third: [f64; 10],
    remainder: f64,
}

/// Index of the symmetric Hessian component (j, k) in `BlockModel::hess`.
const fn h_index(j: usize, k: usize) -> usize {
    let (a, b) = if j <= k { (j, k) } else { (k, j) };
    [[0, 1, 2], [1, 3, 4], [2, 4, 5]][a][b]
}

/// Index of the symmetric third-derivative component (j, k, l) in `BlockModel::third`.
const fn t_index(j: usize, k: usize, l: usize) -> usize {
    // Sort the three indices.
    let (mut a, mut b, mut c) = (j, k, l);
    if a > b {
        (a, b) = (b, a);
    }
    if b > c {
        (b, c) = (c, b);
    }
    if a > b {
        (a, b) = (b, a);
    }
    match (a, b, c) {
        (0, 0, 0) => 0,
        (0, 0, 1) => 1,
        (0, 0, 2) => 2,
        (0, 1, 1) => 3,
        (0, 1, 2) => 4,
        (0, 2, 2) => 5,
        (1, 1, 1) => 6,
        (1, 1, 2) => 7,
        (1, 2, 2) => 8,
        _ => 9,
    }
}

/// Value, gradient and Hessian of a model's polynomial at a displacement from its centre.
struct Shifted {
    value: f64,
    grad: [f64; 3],
    hess: [f64; 6],
}

impl BlockModel {
    fn shifted(&self, d: [f64; 3]) -> Shifted {
        if d == [0.0; 3] {
            return Shifted { value: self.value, grad: self.grad, hess: self.hess };
        }
        // T[d, ·, ·], then T[d, d, ·], then T[d, d, d].
        let mut td = [0.0; 6];
        for j in 0..3 {
            for k in j..3 {
                td[h_index(j, k)] = (0..3).map(|l| self.third[t_index(j, k, l)] * d[l]).sum();
            }
        }
        let tdd: [f64; 3] = [0, 1, 2].map(|j| (0..3).map(|k| td[h_index(j, k)] * d[k]).sum());
        let tddd: f64 = (0..3).map(|j| tdd[j] * d[j]).sum();
        let hd: [f64; 3] = [0, 1, 2].map(|j| (0..3).map(|k| self.hess[h_index(j, k)] * d[k]).sum());
        let dhd: f64 = (0..3).map(|j| hd[j] * d[j]).sum();
        let gd: f64 = (0..3).map(|j| self.grad[j] * d[j]).sum();
        Shifted {
            value: self.value + gd + 0.5 * dhd + tddd / 6.0,
            grad: [0, 1, 2].map(|j| self.grad[j] + hd[j] + 0.5 * tdd[j]),
            hess: std::array::from_fn(|i| self.hess[i] + td[i]),
        }
    }
}

/// Enclosure of the mean over a box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub lower: f64,
    pub upper: f64,
}

impl FieldEvaluator {
    #[must_use]
    pub fn new(gp: &GpSurface) -> Self {
        Self::from_parts(gp.points(), gp.alpha(), gp.prior(), gp.kernel().radius_m())
    }

    /// An evaluator of Σ αᵢ k(|x − pᵢ|) + m(x) for any weights (the variance stage uses it
    /// with unit weights to build kernel columns).
    #[must_use]
    pub fn from_parts(points: &[[f64; 3]], alpha: &[f64], prior: SpherePrior, radius_m: f64) -> Self {
        let n = points.len().min(alpha.len());
        let padded = n.div_ceil(PAD) * PAD;
        let mut origin = [0.0; 3];
        for p in &points[..n] {
            for a in 0..3 {
                origin[a] += p[a];
            }
        }
        if n > 0 {
            #[allow(clippy::cast_precision_loss)]
            let inv = 1.0 / n as f64;
            origin = origin.map(|v| v * inv);
        }
        let mut cx = vec![0.0; padded];
        let mut cy = vec![0.0; padded];
        let mut cz = vec![0.0; padded];
        let mut al = vec![0.0; padded];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let inv_r2 = 1.0 / (radius_m * radius_m);
        let (mut sa, mut sb, mut sc) = (0.0, [0.0; 3], 0.0);
        for (i, (p, a)) in points.iter().zip(alpha).take(n).enumerate() {
            let c = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
            cx[i] = c[0];
            cy[i] = c[1];
            cz[i] = c[2];
            al[i] = *a;
            for ax in 0..3 {
                lo[ax] = lo[ax].min(c[ax]);
                hi[ax] = hi[ax].max(c[ax]);
                sb[ax] += a * c[ax];
            }
            sa += a;
            sc += a * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        }
        // Σα(1 − 3(|x|² − 2x·c + |c|²)/R²)
        let quadratic =
            Quadratic { c0: sa - 3.0 * inv_r2 * sc, b: sb.map(|v| 6.0 * inv_r2 * v), q: -3.0 * inv_r2 * sa };
        let cubic: Vec<f64> = al.iter().map(|a| 2.0 * a * inv_r2 / radius_m).collect();
        let abs_alpha: Vec<f64> = al.iter().map(|a| a.abs()).collect();
        let sum_abs_alpha = abs_alpha.iter().sum();
        Self {
            cx,
            cy,
            cz,
            alpha: al,
            cubic,
            abs_alpha,
            n,
            origin,
            quadratic,
            contacts_lo: lo,
            contacts_hi: hi,
            prior,
            radius_m,
            inv_radius: 1.0 / radius_m,
            sum_abs_alpha,
            arch: pulp::Arch::new(),
            #[cfg(target_arch = "x86_64")]
            v4: pulp::x86::V4::try_new(),
        }
    }

    #[must_use]
    pub fn sum_abs_alpha(&self) -> f64 {
        self.sum_abs_alpha
    }

    /// Number of contacts.
    #[must_use]
    pub fn len(&self) -> usize {
        self.n
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Safety margin for sign decisions: far above the rounding error of a kernel sum.
    #[must_use]
    pub fn margin(&self) -> f64 {
        1e-9 * (1.0 + self.sum_abs_alpha)
    }

    #[inline]
    fn relative(&self, x: [f64; 3]) -> [f64; 3] {
        [x[0] - self.origin[0], x[1] - self.origin[1], x[2] - self.origin[2]]
    }

    /// Whether every point of the box [lo, hi] (relative coordinates) is within R of every
    /// contact, so that no term of the kernel sum is clamped there. Slightly conservative.
    #[inline]
    fn within_support(&self, lo: [f64; 3], hi: [f64; 3]) -> bool {
        if self.n == 0 {
            return true;
        }
        let mut far2 = 0.0;
        for a in 0..3 {
            let m = (hi[a] - self.contacts_lo[a]).abs().max((self.contacts_hi[a] - lo[a]).abs());
            far2 += m * m;
        }
        far2 <= self.radius_m * self.radius_m * (1.0 - 1e-9)
    }

    /// μ at each point of `xs` (single thread; callers split the work).
    pub fn values(&self, xs: &[[f64; 3]], out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = self.v4 {
            return simd.vectorize(
                #[inline(always)]
                || {
                    values_impl(
                        simd,
                        self,
                        xs,
                        out,
                        #[inline(always)]
                        |r2| v4_root(simd, r2),
                    )
                },
            );
        }
        self.arch.dispatch(ValuesOp { ev: self, xs, out });
    }

    #[must_use]
    pub fn value(&self, x: [f64; 3]) -> f64 {
        let mut out = [0.0];
        self.values(&[x], &mut out);
        out[0]
    }

    /// ∇μ at each point.
    pub fn gradients(&self, xs: &[[f64; 3]], out: &mut [[f64; 3]]) {
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = self.v4 {
            return simd.vectorize(
                #[inline(always)]
                || {
                    gradients_impl(
                        simd,
                        self,
                        xs,
                        out,
                        #[inline(always)]
                        |r2| v4_root(simd, r2),
                    )
                },
            );
        }
        self.arch.dispatch(GradientsOp { ev: self, xs, out });
    }

    /// k(|x − pᵢ|) for every contact i and every x of `xs`: column j of `out` (stride
    /// [`Self::column_stride`]) holds the kernel vector of `xs[j]`; the padding rows hold
    /// values that belong to no contact.
    pub fn kernel_columns(&self, xs: &[[f64; 3]], out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = self.v4 {
            return simd.vectorize(
                #[inline(always)]
                || {
                    columns_impl(
                        simd,
                        self,
                        xs,
                        out,
                        #[inline(always)]
                        |r2| v4_root(simd, r2),
                    )
                },
            );
        }
        self.arch.dispatch(ColumnsOp { ev: self, xs, out });
    }

    /// The kernel vectors of `xs` in the tile layout of the variance kernel
    /// ([`crate::forward`]): the points in tiles of `tile` (a multiple of the SIMD width; the
    /// last tile padded with its last point), and per tile, row i (contact i, i < `rows`)
    /// holding k(|x − pᵢ|) for the tile's points side by side: `out[t·rows·tile + i·tile + v]`.
    /// Rows from the contact count up to `rows` are left as they are (zero for the caller).
    pub fn kernel_tiles(&self, xs: &[[f64; 3]], tile: usize, rows: usize, out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if let Some(simd) = self.v4 {
            return simd.vectorize(
                #[inline(always)]
                || {
                    tiles_impl(
                        simd,
                        self,
                        xs,
                        (tile, rows),
                        out,
                        #[inline(always)]
                        |r2| v4_root(simd, r2),
                    )
                },
            );
        }
        self.arch.dispatch(TilesOp { ev: self, xs, tile, rows, out });
    }

    /// Rows per column of [`Self::kernel_columns`]: the contact count padded.
    #[must_use]
    pub fn column_stride(&self) -> usize {
        self.cx.len()
    }

    /// Encloses μ over the box `centre ± half_extent` (per axis), with the tighter
    /// third-order model ([`BoundOrder::Third`]).
    #[must_use]
    pub fn block_bounds(&self, centre: [f64; 3], half_extent: [f64; 3]) -> Bounds {
        self.block_bounds_with(centre, half_extent, BoundOrder::Third)
    }

    /// Encloses μ over the box `centre ± half_extent` (per axis).
    #[must_use]
    pub fn block_bounds_with(&self, centre: [f64; 3], half_extent: [f64; 3], order: BoundOrder) -> Bounds {
        let model = self.block_model(centre, half_extent, order);
        self.bounds_in(&model, centre, half_extent)
    }

    /// Taylor model of the kernel sum over the box `centre ± half_extent`: a cubic
    /// polynomial about the centre and a bound of the remainder anywhere in the box. One pass
    /// over the contacts; [`Self::bounds_in`] then encloses μ over the box or any box inside
    /// it without another.
    #[must_use]
    pub fn block_model(&self, centre: [f64; 3], half_extent: [f64; 3], order: BoundOrder) -> BlockModel {
        let h = norm(half_extent);
        let c = self.relative(centre);
        let lo = [0, 1, 2].map(|a| c[a] - half_extent[a]);
        let hi = [0, 1, 2].map(|a| c[a] + half_extent[a]);
        let r = self.radius_m;
        let (t, remainder) = if self.within_support(lo, hi) {
            let t = match order {
                BoundOrder::Second => self.taylor_split::<false>(c, h),
                BoundOrder::Third => self.taylor_split::<true>(c, h),
            };
            // Near contacts: |D³(r³)[u³]| ≤ 6. Far ones (r ≥ 2h at the centre): the
            // third-order term of the polynomial, and |D⁴(r³)[u⁴]| = 9(1 − (u·r̂)²)²/r ≤
            // 9/(r − h) on the block.
            let rem = h * h * h * t.near_abs_cubic + 0.375 * h * h * h * h * t.far_cubic_over_dist;
            (t, rem * (1.0 + 1e-9))
        } else {
            let t = self.taylor_clamped(c, h);
            (t, 2.0 / (r * r * r) * h * h * h * t.abs_smooth + 1.5 / r * h * t.abs_far)
        };
        BlockModel { centre, value: t.value, grad: t.grad, hess: t.hess, third: t.third, remainder }
    }

    /// Encloses μ over the box `centre ± half_extent`, which must lie inside the box
    /// `model` was built for: the model's polynomial re-expanded about `centre` (exact for a
    /// cubic) is bounded term by term over the box, the model's remainder added, and the
    /// prior bounded directly.
    #[must_use]
    pub fn bounds_in(&self, model: &BlockModel, centre: [f64; 3], half_extent: [f64; 3]) -> Bounds {
        let h = norm(half_extent);
        let delta = crate::kernel::sub(centre, model.centre);
        let shifted = model.shifted(delta);
        let dist = norm(crate::kernel::sub(centre, self.prior.center_m));
        let u = self.prior.gradient(centre);
        let g = [u[0] + shifted.grad[0], u[1] + shifted.grad[1], u[2] + shifted.grad[2]];
        let e = half_extent;
        let lin = e[0] * g[0].abs() + e[1] * g[1].abs() + e[2] * g[2].abs();
        let hs = &shifted.hess; // xx xy xz yy yz zz
        let quad = 0.5
            * (hs[0].abs() * e[0] * e[0]
                + hs[3].abs() * e[1] * e[1]
                + hs[5].abs() * e[2] * e[2]
                + 2.0 * (hs[1].abs() * e[0] * e[1] + hs[2].abs() * e[0] * e[2] + hs[4].abs() * e[1] * e[2]));
        let th = &model.third;
        // Σ |T_jkl| e_j e_k e_l over all 27 index triples (symmetric: multiplicities 1, 3, 6).
        let third_range = th[0].abs() * e[0] * e[0] * e[0]
            + th[6].abs() * e[1] * e[1] * e[1]
            + th[9].abs() * e[2] * e[2] * e[2]
            + 3.0
                * (th[1].abs() * e[0] * e[0] * e[1]
                    + th[2].abs() * e[0] * e[0] * e[2]
                    + th[3].abs() * e[0] * e[1] * e[1]
                    + th[5].abs() * e[0] * e[2] * e[2]
                    + th[7].abs() * e[1] * e[1] * e[2]
                    + th[8].abs() * e[1] * e[2] * e[2])
            + 6.0 * th[4].abs() * e[0] * e[1] * e[2];
        let cubic = third_range / 6.0 + model.remainder;
        // m(c + d) − m(c) − u·d lies in [0, prior_rem] (convexity of the norm).
        let prior_rem = if dist > h { (2.0 * h).min(h * h / (2.0 * (dist - h))) } else { 2.0 * h };
        let centre_value = self.prior.value(centre) + shifted.value;
        let margin = self.margin();
        Bounds {
            lower: centre_value - lin - quad - cubic - margin,
            upper: centre_value + lin + quad + cubic + prior_rem + margin,
        }
    }

    /// Taylor model of the kernel sum at `c` (relative) in the split form: the quadratic
    /// polynomial exactly, the cubic part to second order.
    fn taylor_split<const THIRD: bool>(&self, c: [f64; 3], h: f64) -> Taylor {
        #[cfg(target_arch = "x86_64")]
        let mut t = if let Some(simd) = self.v4 {
            simd.vectorize(
                #[inline(always)]
                || {
                    taylor_split_impl::<_, THIRD>(
                        simd,
                        self,
                        c,
                        h,
                        #[inline(always)]
                        |r2| v4_root(simd, r2),
                    )
                },
            )
        } else {
            self.arch.dispatch(TaylorSplitOp::<THIRD> { ev: self, c, h })
        };
        #[cfg(not(target_arch = "x86_64"))]
        let mut t = self.arch.dispatch(TaylorSplitOp::<THIRD> { ev: self, c, h });
        let q = &self.quadratic;
        t.value += q.value(c);
        let g = q.gradient(c);
        for (tg, qg) in t.grad.iter_mut().zip(g) {
            *tg += qg;
        }
        for d in [0, 3, 5] {
            t.hess[d] += 2.0 * q.q;
        }
        t
    }

    fn taylor_clamped(&self, c: [f64; 3], h: f64) -> Taylor {
        self.arch.dispatch(TaylorOp { ev: self, c, h })
    }

    /// Proves the sign of μ at the grid samples (xs\[i\], ys\[j\], zs\[k\]), which must lie in the
    /// box `model` was built for: the model's polynomial at each sample (row by row along x,
    /// where it is a cubic in one variable), plus the exact prior, ± the model's remainder and
    /// the rounding margin. Writes, at `i + xs.len()·(j + ys.len()·k)` of `out`,
    /// [`PROVEN_POSITIVE`], [`PROVEN_NEGATIVE`] or 0 (not proven).
    ///
    /// A point bound has none of the box bound's terms in the half extents
    /// ([`Self::bounds_in`]): it proves at least as much at every sample of the box, for the
    /// price of a cubic's evaluation and a square root.
    pub fn classify_samples(&self, model: &BlockModel, xs: &[f64], ys: &[f64], zs: &[f64], out: &mut [u8]) {
        let slack = model.remainder + self.margin();
        let (c, g, h, t) = (model.centre, model.grad, model.hess, model.third);
        let (pc, rho) = (self.prior.center_m, self.prior.radius_m);
        // P(d) = a0 + a1·dx + a2·dx² + a3·dx³ on a row of fixed (dy, dz); hess: xx xy xz yy
        // yz zz; third: xxx xxy xxz xyy xyz xzz yyy yyz yzz zzz.
        let a3 = t[0] / 6.0;
        let mut slots = out.iter_mut();
        for &z in zs {
            let (dz, pz) = (z - c[2], z - pc[2]);
            for &y in ys {
                let (dy, py) = (y - c[1], y - pc[1]);
                let a2 = 0.5 * (h[0] + t[1] * dy + t[2] * dz);
                let a1 = g[0] + h[1] * dy + h[2] * dz + 0.5 * (t[3] * dy * dy + 2.0 * t[4] * dy * dz + t[5] * dz * dz);
                let a0 = model.value
                    + g[1] * dy
                    + g[2] * dz
                    + 0.5 * (h[3] * dy * dy + 2.0 * h[4] * dy * dz + h[5] * dz * dz)
                    + (t[6] * dy * dy * dy
                        + 3.0 * t[7] * dy * dy * dz
                        + 3.0 * t[8] * dy * dz * dz
                        + t[9] * dz * dz * dz)
                        / 6.0;
                let yz2 = py * py + pz * pz;
                for (&x, slot) in xs.iter().zip(slots.by_ref()) {
                    let (dx, px) = (x - c[0], x - pc[0]);
                    let kernel_sum = ((a3 * dx + a2) * dx + a1) * dx + a0;
                    let mean = kernel_sum + (px * px + yz2).sqrt() - rho;
                    *slot = if mean - slack > 0.0 {
                        PROVEN_POSITIVE
                    } else if mean + slack < 0.0 {
                        PROVEN_NEGATIVE
                    } else {
                        0
                    };
                }
            }
        }
    }
}

/// [`FieldEvaluator::classify_samples`]: μ > 0 proven at the sample.
pub const PROVEN_POSITIVE: u8 = 1;
/// [`FieldEvaluator::classify_samples`]: μ < 0 proven at the sample.
pub const PROVEN_NEGATIVE: u8 = 2;

/// r = √(r²) on AVX-512: 14-bit estimate of 1/√(r²), two Newton steps (relative error a few
/// ulp), then r = r²·(1/r). Returns (r, 1/r); r² = 0 gives (0, 1e150).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn v4_root(simd: pulp::x86::V4, r2: pulp::f64x8) -> (pulp::f64x8, pulp::f64x8) {
    use pulp::bytemuck::cast;
    let x = simd.max_f64s(r2, simd.splat_f64s(TINY_R2));
    let mut y: pulp::f64x8 = cast(simd.avx512f._mm512_rsqrt14_pd(cast(x)));
    let minus_half_x = simd.mul_f64s(x, simd.splat_f64s(-0.5));
    let three_halves = simd.splat_f64s(1.5);
    for _ in 0..2 {
        let yy = simd.mul_f64s(y, y);
        y = simd.mul_f64s(y, simd.mul_add_f64s(minus_half_x, yy, three_halves));
    }
    (simd.mul_f64s(r2, y), y)
}

/// The portable root: exact square root and a division.
#[inline(always)]
fn exact_root<S: Simd>(simd: S, r2: S::f64s) -> (S::f64s, S::f64s) {
    let r = simd.sqrt_f64s(r2);
    let inv = simd.div_f64s(simd.splat_f64s(1.0), simd.max_f64s(r, simd.splat_f64s(1e-150)));
    (r, inv)
}

#[inline(always)]
fn values_impl<S: Simd>(
    simd: S,
    ev: &FieldEvaluator,
    xs: &[[f64; 3]],
    out: &mut [f64],
    root: impl Fn(S::f64s) -> (S::f64s, S::f64s),
) {
    let (cx, _) = S::as_simd_f64s(&ev.cx);
    let (cy, _) = S::as_simd_f64s(&ev.cy);
    let (cz, _) = S::as_simd_f64s(&ev.cz);
    let (al, _) = S::as_simd_f64s(&ev.alpha);
    let (cu, _) = S::as_simd_f64s(&ev.cubic);
    let inv_r = simd.splat_f64s(ev.inv_radius);
    for (x, o) in xs.iter().zip(out.iter_mut()) {
        let p = ev.relative(*x);
        let px = simd.splat_f64s(p[0]);
        let py = simd.splat_f64s(p[1]);
        let pz = simd.splat_f64s(p[2]);
        let mut acc = simd.splat_f64s(0.0);
        let sum = if ev.within_support(p, p) {
            for (((&xc, &yc), &zc), &ci) in cx.iter().zip(cy).zip(cz).zip(cu) {
                let dx = simd.sub_f64s(px, xc);
                let dy = simd.sub_f64s(py, yc);
                let dz = simd.sub_f64s(pz, zc);
                let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
                let (r, _) = root(r2);
                acc = simd.mul_add_f64s(ci, simd.mul_f64s(r2, r), acc);
            }
            ev.quadratic.value(p) + simd.reduce_sum_f64s(acc)
        } else {
            for (((&xc, &yc), &zc), &ai) in cx.iter().zip(cy).zip(cz).zip(al) {
                let dx = simd.sub_f64s(px, xc);
                let dy = simd.sub_f64s(py, yc);
                let dz = simd.sub_f64s(pz, zc);
                acc = simd.mul_add_f64s(ai, kernel_of_offsets(simd, (dx, dy, dz), inv_r, &root), acc);
            }
            simd.reduce_sum_f64s(acc)
        };
        *o = ev.prior.value(*x) + sum;
    }
}

struct ValuesOp<'a> {
    ev: &'a FieldEvaluator,
    xs: &'a [[f64; 3]],
    out: &'a mut [f64],
}

impl WithSimd for ValuesOp<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        values_impl(
            simd,
            self.ev,
            self.xs,
            self.out,
            #[inline(always)]
            |r2| exact_root(simd, r2),
        );
    }
}

#[inline(always)]
fn gradients_impl<S: Simd>(
    simd: S,
    ev: &FieldEvaluator,
    xs: &[[f64; 3]],
    out: &mut [[f64; 3]],
    root: impl Fn(S::f64s) -> (S::f64s, S::f64s),
) {
    let (cx, _) = S::as_simd_f64s(&ev.cx);
    let (cy, _) = S::as_simd_f64s(&ev.cy);
    let (cz, _) = S::as_simd_f64s(&ev.cz);
    let (al, _) = S::as_simd_f64s(&ev.alpha);
    let one = simd.splat_f64s(1.0);
    let inv_r = simd.splat_f64s(ev.inv_radius);
    let c6 = simd.splat_f64s(6.0 * ev.inv_radius * ev.inv_radius);
    for (x, o) in xs.iter().zip(out.iter_mut()) {
        let p = ev.relative(*x);
        let px = simd.splat_f64s(p[0]);
        let py = simd.splat_f64s(p[1]);
        let pz = simd.splat_f64s(p[2]);
        let mut gx = simd.splat_f64s(0.0);
        let mut gy = gx;
        let mut gz = gx;
        for (((&xc, &yc), &zc), &ai) in cx.iter().zip(cy).zip(cz).zip(al) {
            let dx = simd.sub_f64s(px, xc);
            let dy = simd.sub_f64s(py, yc);
            let dz = simd.sub_f64s(pz, zc);
            let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
            let (r, _) = root(r2);
            let s = simd.min_f64s(simd.mul_f64s(r, inv_r), one);
            // (6/R²)(s − 1) vanishes beyond the support because s is clamped at 1.
            let f = simd.mul_f64s(ai, simd.mul_f64s(c6, simd.sub_f64s(s, one)));
            gx = simd.mul_add_f64s(f, dx, gx);
            gy = simd.mul_add_f64s(f, dy, gy);
            gz = simd.mul_add_f64s(f, dz, gz);
        }
        let u = ev.prior.gradient(*x);
        *o = [u[0] + simd.reduce_sum_f64s(gx), u[1] + simd.reduce_sum_f64s(gy), u[2] + simd.reduce_sum_f64s(gz)];
    }
}

struct GradientsOp<'a> {
    ev: &'a FieldEvaluator,
    xs: &'a [[f64; 3]],
    out: &'a mut [[f64; 3]],
}

impl WithSimd for GradientsOp<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        gradients_impl(
            simd,
            self.ev,
            self.xs,
            self.out,
            #[inline(always)]
            |r2| exact_root(simd, r2),
        );
    }
}

#[inline(always)]
fn columns_impl<S: Simd>(
    simd: S,
    ev: &FieldEvaluator,
    xs: &[[f64; 3]],
    out: &mut [f64],
    root: impl Fn(S::f64s) -> (S::f64s, S::f64s),
) {
    let stride = ev.cx.len();
    if stride == 0 {
        return;
    }
    let (cx, _) = S::as_simd_f64s(&ev.cx);
    let (cy, _) = S::as_simd_f64s(&ev.cy);
    let (cz, _) = S::as_simd_f64s(&ev.cz);
    let inv_r = simd.splat_f64s(ev.inv_radius);
    for (x, col) in xs.iter().zip(out.chunks_exact_mut(stride)) {
        let p = ev.relative(*x);
        let px = simd.splat_f64s(p[0]);
        let py = simd.splat_f64s(p[1]);
        let pz = simd.splat_f64s(p[2]);
        let (col, _) = S::as_mut_simd_f64s(col);
        for (((&xc, &yc), &zc), slot) in cx.iter().zip(cy).zip(cz).zip(col.iter_mut()) {
            let d = (simd.sub_f64s(px, xc), simd.sub_f64s(py, yc), simd.sub_f64s(pz, zc));
            *slot = kernel_of_offsets(simd, d, inv_r, &root);
        }
    }
}

struct ColumnsOp<'a> {
    ev: &'a FieldEvaluator,
    xs: &'a [[f64; 3]],
    out: &'a mut [f64],
}

impl WithSimd for ColumnsOp<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        columns_impl(
            simd,
            self.ev,
            self.xs,
            self.out,
            #[inline(always)]
            |r2| exact_root(simd, r2),
        );
    }
}

/// k(|d|) for a SIMD vector of offsets d = x − p: 1 + s²(2s − 3), s = min(|d|/R, 1)
/// (`inv_r` = 1/R splatted): the one formula of the kernel values, the grid's clamped sum and
/// the variance's kernel vectors.
#[inline(always)]
fn kernel_of_offsets<S: Simd>(
    simd: S,
    (dx, dy, dz): (S::f64s, S::f64s, S::f64s),
    inv_r: S::f64s,
    root: &impl Fn(S::f64s) -> (S::f64s, S::f64s),
) -> S::f64s {
    let one = simd.splat_f64s(1.0);
    let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
    let (r, _) = root(r2);
    let s = simd.min_f64s(simd.mul_f64s(r, inv_r), one);
    simd.mul_add_f64s(simd.mul_f64s(s, s), simd.mul_add_f64s(simd.splat_f64s(2.0), s, simd.splat_f64s(-3.0)), one)
}

#[inline(always)]
fn tiles_impl<S: Simd>(
    simd: S,
    ev: &FieldEvaluator,
    xs: &[[f64; 3]],
    (tile, rows): (usize, usize),
    out: &mut [f64],
    root: impl Fn(S::f64s) -> (S::f64s, S::f64s),
) {
    if xs.is_empty() || ev.n.min(rows) == 0 || tile == 0 {
        return;
    }
    if tile % S::F64_LANES == 0 {
        tiles_in_lanes(simd, ev, xs, (tile, rows), out, root);
    } else {
        // A tile narrower than the SIMD width (never the variance kernel's): one lane.
        let scalar = pulp::Scalar::new();
        tiles_in_lanes(scalar, ev, xs, (tile, rows), out, |r2| exact_root(scalar, r2));
    }
}

/// [`tiles_impl`] for a tile that is a whole number of SIMD vectors.
#[inline(always)]
fn tiles_in_lanes<S: Simd>(
    simd: S,
    ev: &FieldEvaluator,
    xs: &[[f64; 3]],
    (tile, rows): (usize, usize),
    out: &mut [f64],
    root: impl Fn(S::f64s) -> (S::f64s, S::f64s),
) {
    let n = ev.n.min(rows);
    let inv_r = simd.splat_f64s(ev.inv_radius);
    let (mut vx, mut vy, mut vz) = (vec![0.0; tile], vec![0.0; tile], vec![0.0; tile]);
    for (t, points) in xs.chunks(tile).enumerate() {
        for v in 0..tile {
            let p = ev.relative(points[v.min(points.len() - 1)]);
            (vx[v], vy[v], vz[v]) = (p[0], p[1], p[2]);
        }
        let (px, _) = S::as_simd_f64s(&vx);
        let (py, _) = S::as_simd_f64s(&vy);
        let (pz, _) = S::as_simd_f64s(&vz);
        let tile_out = &mut out[t * rows * tile..(t + 1) * rows * tile];
        for (i, row) in tile_out.chunks_exact_mut(tile).take(n).enumerate() {
            let (cx, cy, cz) = (simd.splat_f64s(ev.cx[i]), simd.splat_f64s(ev.cy[i]), simd.splat_f64s(ev.cz[i]));
            let (row, _) = S::as_mut_simd_f64s(row);
            for (((slot, &x), &y), &z) in row.iter_mut().zip(px).zip(py).zip(pz) {
                let d = (simd.sub_f64s(x, cx), simd.sub_f64s(y, cy), simd.sub_f64s(z, cz));
                *slot = kernel_of_offsets(simd, d, inv_r, &root);
            }
        }
    }
}

struct TilesOp<'a> {
    ev: &'a FieldEvaluator,
    xs: &'a [[f64; 3]],
    tile: usize,
    rows: usize,
    out: &'a mut [f64],
}

impl WithSimd for TilesOp<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        tiles_impl(
            simd,
            self.ev,
            self.xs,
            (self.tile, self.rows),
            self.out,
            #[inline(always)]
            |r2| exact_root(simd, r2),
        );
    }
}

/// Value, gradient and Hessian of the kernel sum at a block centre, and the weight mass of
/// the contacts whose support covers the whole block (smooth) or may end inside it (far).
#[derive(Debug, Clone, Copy, Default)]
struct Taylor {
    value: f64,
    grad: [f64; 3],
    hess: [f64; 6],
    abs_smooth: f64,
    abs_far: f64,
    /// Split form only: third derivatives of the cubic part over the far contacts
    /// (xxx, xxy, xxz, xyy, xyz, xzz, yyy, yyz, yzz, zzz).
    third: [f64; 10],
    /// Split form only: Σ|βᵢ| over the near contacts, Σ|βᵢ|/(rᵢ − h) over the far ones.
    near_abs_cubic: f64,
    far_cubic_over_dist: f64,
}

/// Contacts closer than κ·h to a block centre keep the third-order bound.
const NEAR_FACTOR: f64 = 2.0;

/// The cubic part Σ βᵢ rᵢ³ (βᵢ = 2αᵢ/R³) at `c`: value, gradient 3·rᵢ·dᵢ, Hessian
/// 3(rᵢ I + dᵢdᵢᵀ/rᵢ), and, over the contacts at least κh from `c` (outside the block of
/// half diagonal h), the third derivatives 3(uₗδⱼₖ + uⱼδₖₗ + uₖδⱼₗ − uⱼuₖuₗ) with u = dᵢ/rᵢ
/// and the fourth-order remainder weights |βᵢ|/(rᵢ − h); the nearer contacts keep the
/// third-order bound (their |βᵢ| summed).
#[inline(always)]
fn taylor_split_impl<S: Simd, const THIRD: bool>(
    simd: S,
    ev: &FieldEvaluator,
    c: [f64; 3],
    h: f64,
    root: impl Fn(S::f64s) -> (S::f64s, S::f64s),
) -> Taylor {
    let (cx, _) = S::as_simd_f64s(&ev.cx);
    let (cy, _) = S::as_simd_f64s(&ev.cy);
    let (cz, _) = S::as_simd_f64s(&ev.cz);
    let (cu, _) = S::as_simd_f64s(&ev.cubic);
    let zero = simd.splat_f64s(0.0);
    let three = simd.splat_f64s(3.0);
    let px = simd.splat_f64s(c[0]);
    let py = simd.splat_f64s(c[1]);
    let pz = simd.splat_f64s(c[2]);
    let offsets = |xc, yc, zc| (simd.sub_f64s(px, xc), simd.sub_f64s(py, yc), simd.sub_f64s(pz, zc));
    // Three passes over the contacts, so that no loop carries more accumulators than the
    // registers hold and the roots (a square root and a division, the longest latencies)
    // are not on the path of the sums: the roots first, into a buffer in L1; then value,
    // gradient and Hessian; then the third-order terms.
    let mut roots = vec![(zero, zero); cx.len()];
    for (((&xc, &yc), &zc), slot) in cx.iter().zip(cy).zip(cz).zip(roots.iter_mut()) {
        let (dx, dy, dz) = offsets(xc, yc, zc);
        let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
        *slot = root(r2);
    }
    let mut val = zero;
    let (mut gx, mut gy, mut gz) = (zero, zero, zero);
    let (mut hxx, mut hxy, mut hxz, mut hyy, mut hyz, mut hzz) = (zero, zero, zero, zero, zero, zero);
    for ((((&xc, &yc), &zc), &ci), &(r, inv)) in cx.iter().zip(cy).zip(cz).zip(cu).zip(&roots) {
        let (dx, dy, dz) = offsets(xc, yc, zc);
        let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
        val = simd.mul_add_f64s(ci, simd.mul_f64s(r2, r), val);
        let c3 = simd.mul_f64s(three, ci);
        let f = simd.mul_f64s(c3, r);
        gx = simd.mul_add_f64s(f, dx, gx);
        gy = simd.mul_add_f64s(f, dy, gy);
        gz = simd.mul_add_f64s(f, dz, gz);
        let w = simd.mul_f64s(c3, inv);
        let wx = simd.mul_f64s(w, dx);
        let wy = simd.mul_f64s(w, dy);
        hxx = simd.add_f64s(hxx, simd.mul_add_f64s(wx, dx, f));
        hxy = simd.mul_add_f64s(wx, dy, hxy);
        hxz = simd.mul_add_f64s(wx, dz, hxz);
        hyy = simd.add_f64s(hyy, simd.mul_add_f64s(wy, dy, f));
        hyz = simd.mul_add_f64s(wy, dz, hyz);
        hzz = simd.add_f64s(hzz, simd.mul_add_f64s(simd.mul_f64s(w, dz), dz, f));
    }
    let mut t = [zero; 10];
    let (mut near_abs, mut far_rem) = (zero, zero);
    if THIRD {
        let near_r = simd.splat_f64s(NEAR_FACTOR * h);
        let hv = simd.splat_f64s(h);
        for ((((&xc, &yc), &zc), &ci), &(r, inv)) in cx.iter().zip(cy).zip(cz).zip(cu).zip(&roots) {
            let (dx, dy, dz) = offsets(xc, yc, zc);
            let is_near = simd.less_than_f64s(r, near_r);
            let ab = simd.abs_f64s(ci);
            near_abs = simd.add_f64s(near_abs, simd.select_f64s(is_near, ab, zero));
            // 1/(r − h) = (1/r)/(1 − q) = (1/r)(1 + q + q²/(1 − q)) ≤ (1/r)(1 + q + q²/(1 − 1/κ))
            // for q = h/r ≤ 1/κ (no division).
            let q = simd.mul_f64s(hv, inv);
            let series = simd.mul_add_f64s(
                q,
                simd.mul_add_f64s(q, simd.splat_f64s(NEAR_FACTOR / (NEAR_FACTOR - 1.0)), simd.splat_f64s(1.0)),
                simd.splat_f64s(1.0),
            );
            let over = simd.mul_f64s(ab, simd.mul_f64s(inv, series));
            far_rem = simd.add_f64s(far_rem, simd.select_f64s(is_near, zero, over));
            let cf = simd.select_f64s(is_near, zero, simd.mul_f64s(three, ci));
            let (a, b, e) = (simd.mul_f64s(dx, inv), simd.mul_f64s(dy, inv), simd.mul_f64s(dz, inv));
            let (ca, cb, ce) = (simd.mul_f64s(cf, a), simd.mul_f64s(cf, b), simd.mul_f64s(cf, e));
            // With weight cf = 3βᵢ: xxx = cf(3a − a³), xxy = cf·b(1 − a²), xyz = −cf·abe, …
            let aa = simd.mul_f64s(a, a);
            let bb = simd.mul_f64s(b, b);
            let ee = simd.mul_f64s(e, e);
            let three_minus = |q: S::f64s| simd.sub_f64s(three, q);
            let one_minus = |q: S::f64s| simd.sub_f64s(simd.splat_f64s(1.0), q);
            t[0] = simd.mul_add_f64s(ca, three_minus(aa), t[0]);
            t[1] = simd.mul_add_f64s(cb, one_minus(aa), t[1]);
            t[2] = simd.mul_add_f64s(ce, one_minus(aa), t[2]);
            t[3] = simd.mul_add_f64s(ca, one_minus(bb), t[3]);
            t[4] = simd.mul_add_f64s(simd.mul_f64s(ca, b), simd.neg_f64s(e), t[4]);
            t[5] = simd.mul_add_f64s(ca, one_minus(ee), t[5]);
            t[6] = simd.mul_add_f64s(cb, three_minus(bb), t[6]);
            t[7] = simd.mul_add_f64s(ce, one_minus(bb), t[7]);
            t[8] = simd.mul_add_f64s(cb, one_minus(ee), t[8]);
            t[9] = simd.mul_add_f64s(ce, three_minus(ee), t[9]);
        }
    }
    Taylor {
        value: simd.reduce_sum_f64s(val),
        grad: [simd.reduce_sum_f64s(gx), simd.reduce_sum_f64s(gy), simd.reduce_sum_f64s(gz)],
        hess: [
            simd.reduce_sum_f64s(hxx),
            simd.reduce_sum_f64s(hxy),
            simd.reduce_sum_f64s(hxz),
            simd.reduce_sum_f64s(hyy),
            simd.reduce_sum_f64s(hyz),
            simd.reduce_sum_f64s(hzz),
        ],
        abs_smooth: ev.sum_abs_alpha,
        abs_far: 0.0,
        third: t.map(|v| simd.reduce_sum_f64s(v)),
        // Second order only: every contact is "near" (|D³(r³)[u³]| ≤ 6).
        near_abs_cubic: if THIRD {
            simd.reduce_sum_f64s(near_abs)
        } else {
            2.0 * ev.sum_abs_alpha * ev.inv_radius.powi(3)
        },
        far_cubic_over_dist: simd.reduce_sum_f64s(far_rem),
    }
}

struct TaylorSplitOp<'a, const THIRD: bool> {
    ev: &'a FieldEvaluator,
    c: [f64; 3],
    h: f64,
}

impl<const THIRD: bool> WithSimd for TaylorSplitOp<'_, THIRD> {
    type Output = Taylor;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Taylor {
        taylor_split_impl::<_, THIRD>(
            simd,
            self.ev,
            self.c,
            self.h,
            #[inline(always)]
            |r2| exact_root(simd, r2),
        )
    }
}

struct TaylorOp<'a> {
    ev: &'a FieldEvaluator,
    c: [f64; 3],
    h: f64,
}

impl WithSimd for TaylorOp<'_> {
    type Output = Taylor;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Taylor {
        let ev = self.ev;
        let (cx, _) = S::as_simd_f64s(&ev.cx);
        let (cy, _) = S::as_simd_f64s(&ev.cy);
        let (cz, _) = S::as_simd_f64s(&ev.cz);
        let (al, _) = S::as_simd_f64s(&ev.alpha);
        let (ab, _) = S::as_simd_f64s(&ev.abs_alpha);
        let zero = simd.splat_f64s(0.0);
        let one = simd.splat_f64s(1.0);
        let two = simd.splat_f64s(2.0);
        let minus_three = simd.splat_f64s(-3.0);
        let inv_r = simd.splat_f64s(ev.inv_radius);
        let c6r2 = simd.splat_f64s(6.0 * ev.inv_radius * ev.inv_radius);
        let c6r3 = simd.splat_f64s(6.0 * ev.inv_radius * ev.inv_radius * ev.inv_radius);
        let tiny = simd.splat_f64s(1e-300);
        let reach = simd.splat_f64s(ev.radius_m - self.h);
        let px = simd.splat_f64s(self.c[0]);
        let py = simd.splat_f64s(self.c[1]);
        let pz = simd.splat_f64s(self.c[2]);
        let mut val = zero;
        let (mut gx, mut gy, mut gz) = (zero, zero, zero);
        let (mut hxx, mut hxy, mut hxz, mut hyy, mut hyz, mut hzz) = (zero, zero, zero, zero, zero, zero);
        let (mut smooth, mut far) = (zero, zero);
        for ((((&xc, &yc), &zc), &ai), &bi) in cx.iter().zip(cy).zip(cz).zip(al).zip(ab) {
            let dx = simd.sub_f64s(px, xc);
            let dy = simd.sub_f64s(py, yc);
            let dz = simd.sub_f64s(pz, zc);
            let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
            let r = simd.sqrt_f64s(r2);
            let s = simd.min_f64s(simd.mul_f64s(r, inv_r), one);
            let k = simd.mul_add_f64s(simd.mul_f64s(s, s), simd.mul_add_f64s(two, s, minus_three), one);
            val = simd.mul_add_f64s(ai, k, val);
            // Far: the support boundary may cross the block, where the Taylor model fails.
            let is_far = simd.greater_than_or_equal_f64s(r, reach);
            let a = simd.select_f64s(is_far, zero, ai);
            smooth = simd.add_f64s(smooth, simd.select_f64s(is_far, zero, bi));
            far = simd.add_f64s(far, simd.select_f64s(is_far, bi, zero));
            // ∇k = (6/R²)(s−1) d,  ∇²k = (6/(R³ r)) d dᵀ + (6/R²)(s−1) I.
            let f = simd.mul_f64s(a, simd.mul_f64s(c6r2, simd.sub_f64s(s, one)));
            gx = simd.mul_add_f64s(f, dx, gx);
            gy = simd.mul_add_f64s(f, dy, gy);
            gz = simd.mul_add_f64s(f, dz, gz);
            let w = simd.mul_f64s(a, simd.div_f64s(c6r3, simd.max_f64s(r, tiny)));
            let wx = simd.mul_f64s(w, dx);
            let wy = simd.mul_f64s(w, dy);
            hxx = simd.add_f64s(hxx, simd.mul_add_f64s(wx, dx, f));
            hxy = simd.mul_add_f64s(wx, dy, hxy);
            hxz = simd.mul_add_f64s(wx, dz, hxz);
            hyy = simd.add_f64s(hyy, simd.mul_add_f64s(wy, dy, f));
            hyz = simd.mul_add_f64s(wy, dz, hyz);
            hzz = simd.add_f64s(hzz, simd.mul_add_f64s(simd.mul_f64s(w, dz), dz, f));
        }
        Taylor {
            value: simd.reduce_sum_f64s(val),
            grad: [simd.reduce_sum_f64s(gx), simd.reduce_sum_f64s(gy), simd.reduce_sum_f64s(gz)],
            hess: [
                simd.reduce_sum_f64s(hxx),
                simd.reduce_sum_f64s(hxy),
                simd.reduce_sum_f64s(hxz),
                simd.reduce_sum_f64s(hyy),
                simd.reduce_sum_f64s(hyz),
                simd.reduce_sum_f64s(hzz),
            ],
            abs_smooth: simd.reduce_sum_f64s(smooth),
            abs_far: simd.reduce_sum_f64s(far),
            ..Taylor::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::{bench::BenchScene, gp::GpSurface};

    /// The tile layout holds the kernel vectors `kernel_columns` gives, for tiles of the SIMD
    /// width and others, the last tile partial.
    #[test]
    fn kernel_tiles_hold_the_kernel_columns() {
        let scene = BenchScene::paper_o1();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let contacts = scene.contacts(37, 2);
        let ones = vec![1.0; contacts.len()];
        let ev = FieldEvaluator::from_parts(&contacts, &ones, scene.prior, 0.4);
        let xs: Vec<[f64; 3]> = (0..45).map(|_| [0, 1, 2].map(|_| rng.random_range(-0.15..0.15))).collect();
        let stride = ev.column_stride();
        let mut cols = vec![0.0; stride * xs.len()];
        ev.kernel_columns(&xs, &mut cols);
        for (tile, rows) in [(8, 42), (16, 37), (3, 40)] {
            let mut out = vec![0.0; xs.len().div_ceil(tile) * rows * tile];
            ev.kernel_tiles(&xs, tile, rows, &mut out);
            for j in 0..xs.len() {
                for i in 0..rows {
                    let got = out[(j / tile) * rows * tile + i * tile + j % tile];
                    let want = if i < contacts.len() { cols[j * stride + i] } else { 0.0 };
                    assert!((got - want).abs() <= 1e-15, "tile {tile}, point {j}, contact {i}: {got} against {want}");
                }
            }
        }
    }

    /// The enclosure holds at every sampled point of many boxes, near and far from the
    /// contacts, of the sizes the narrow band uses and larger.
    #[test]
    fn block_bounds_enclose_the_mean() {
        let scene = BenchScene::paper_o1();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (n, radius) in [(60usize, None), (300, None), (120, Some(0.12))] {
            let mut config = scene.gp_config();
            if let Some(r) = radius {
                config.kernel_radius_m = r;
            }
            let mut gp = GpSurface::new(config, scene.prior).expect("gp");
            gp.add_batch(&scene.contacts(n, n as u64));
            let ev = FieldEvaluator::new(&gp);
            let (lo, hi) = (scene.bounds.min_m, scene.bounds.max_m);
            let mut tight = 0;
            let (mut proven, mut sampled) = (0, 0);
            for b in 0..400 {
                let centre: [f64; 3] = [0, 1, 2].map(|a| rng.random_range(lo[a]..hi[a]));
                let size = [0.002, 0.005, 0.01, 0.03][b % 4];
                let half = [0, 1, 2].map(|_| rng.random_range(0.3 * size..size));
                let bounds = ev.block_bounds(centre, half);
                let mut samples = Vec::new();
                for _ in 0..200 {
                    samples.push([0, 1, 2].map(|a| centre[a] + rng.random_range(-1.0..=1.0) * half[a]));
                }
                for i in 0..8 {
                    samples.push([0, 1, 2].map(|a| centre[a] + if i >> a & 1 == 1 { half[a] } else { -half[a] }));
                }
                let mut vals = vec![0.0; samples.len()];
                ev.values(&samples, &mut vals);
                for (x, v) in samples.iter().zip(&vals) {
                    assert!(
                        bounds.lower <= *v && *v <= bounds.upper,
                        "N = {n}, box {centre:?} ± {half:?}: μ({x:?}) = {v} outside [{}, {}]",
                        bounds.lower,
                        bounds.upper
                    );
                }
                // A sub-box (a child block) bounded from the parent's model.
                let model = ev.block_model(centre, half, BoundOrder::Third);
                let sub_half = half.map(|v| 0.5 * v);
                let sub_centre: [f64; 3] =
                    [0, 1, 2].map(|a| centre[a] + rng.random_range(-1.0..=1.0) * (half[a] - sub_half[a]));
                let sub = ev.bounds_in(&model, sub_centre, sub_half);
                let inner: Vec<[f64; 3]> = (0..100)
                    .map(|_| [0, 1, 2].map(|a| sub_centre[a] + rng.random_range(-1.0..=1.0) * sub_half[a]))
                    .collect();
                let mut inner_vals = vec![0.0; inner.len()];
                ev.values(&inner, &mut inner_vals);
                for v in &inner_vals {
                    assert!(sub.lower <= *v && *v <= sub.upper, "N = {n}: sub-box value {v} outside {sub:?}");
                }
                // Samples on a 5 × 5 × 5 grid of the box, classified by the same model: every
                // proven sign is μ's sign there, and where the box bound proves a sign the point
                // bounds prove it at every sample.
                #[allow(clippy::cast_precision_loss)]
                let axis = |a: usize| -> Vec<f64> {
                    (0..5).map(|i| centre[a] + half[a] * 0.999 * (0.5 * i as f64 - 1.0)).collect()
                };
                let (xs, ys, zs) = (axis(0), axis(1), axis(2));
                let mut classes = vec![0u8; 125];
                ev.classify_samples(&model, &xs, &ys, &zs, &mut classes);
                let (xr, yr) = (&xs, &ys);
                let grid_points: Vec<[f64; 3]> =
                    zs.iter().flat_map(|&z| yr.iter().flat_map(move |&y| xr.iter().map(move |&x| [x, y, z]))).collect();
                let mut grid_vals = vec![0.0; grid_points.len()];
                ev.values(&grid_points, &mut grid_vals);
                for ((class, v), x) in classes.iter().zip(&grid_vals).zip(&grid_points) {
                    match *class {
                        PROVEN_POSITIVE => assert!(*v > 0.0, "N = {n}: μ({x:?}) = {v} proven positive"),
                        PROVEN_NEGATIVE => assert!(*v < 0.0, "N = {n}: μ({x:?}) = {v} proven negative"),
                        other => assert_eq!(other, 0),
                    }
                }
                let model_bounds = ev.bounds_in(&model, centre, half);
                if model_bounds.lower > 1e-12 {
                    assert!(classes.iter().all(|c| *c == PROVEN_POSITIVE), "N = {n}: the box bound proves more");
                }
                if model_bounds.upper < -1e-12 {
                    assert!(classes.iter().all(|c| *c == PROVEN_NEGATIVE), "N = {n}: the box bound proves more");
                }
                proven += classes.iter().filter(|c| **c != 0).count();
                sampled += classes.len();
                let spread = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                    - vals.iter().copied().fold(f64::INFINITY, f64::min);
                if bounds.upper - bounds.lower < 3.0 * spread + 1e-6 {
                    tight += 1;
                }
            }
            // Not the trivial enclosure: in the split form (every contact within R, the
            // third-order model) many boxes are bounded within a few times the actual spread
            // of the samples. (A short R takes the clamped, second-order path.)
            if radius.is_none() {
                assert!(tight > 100, "N = {n}: only {tight} of 400 enclosures tight");
                // Most samples of these boxes are far from the surface: the point bounds
                // prove them.
                assert!(2 * proven > sampled, "N = {n}: {proven} of {sampled} samples proven");
            }
        }
    }
}
