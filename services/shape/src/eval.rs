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

    /// Rows per column of [`Self::kernel_columns`]: the contact count padded.
    #[must_use]
    pub fn column_stride(&self) -> usize {
        self.cx.len()
    }

    /// Encloses μ over the box `centre ± half_extent` (per axis).
    #[must_use]
    pub fn block_bounds(&self, centre: [f64; 3], half_extent: [f64; 3]) -> Bounds {
        let h = norm(half_extent);
        let c = self.relative(centre);
        let lo = [0, 1, 2].map(|a| c[a] - half_extent[a]);
        let hi = [0, 1, 2].map(|a| c[a] + half_extent[a]);
        let r = self.radius_m;
        let (t, cubic) = if self.within_support(lo, hi) {
            let t = self.taylor_split(c);
            // The cubic part's third directional derivative is at most 6·|2αᵢ/R³|.
            (t, 2.0 / (r * r * r) * h * h * h * self.sum_abs_alpha)
        } else {
            let t = self.taylor_clamped(c, h);
            (t, 2.0 / (r * r * r) * h * h * h * t.abs_smooth + 1.5 / r * h * t.abs_far)
        };
        let dist = norm(crate::kernel::sub(centre, self.prior.center_m));
        let u = self.prior.gradient(centre);
        let g = [u[0] + t.grad[0], u[1] + t.grad[1], u[2] + t.grad[2]];
        let e = half_extent;
        let lin = e[0] * g[0].abs() + e[1] * g[1].abs() + e[2] * g[2].abs();
        let hs = &t.hess; // xx xy xz yy yz zz
        let quad = 0.5
            * (hs[0].abs() * e[0] * e[0]
                + hs[3].abs() * e[1] * e[1]
                + hs[5].abs() * e[2] * e[2]
                + 2.0 * (hs[1].abs() * e[0] * e[1] + hs[2].abs() * e[0] * e[2] + hs[4].abs() * e[1] * e[2]));
        // m(c + d) − m(c) − u·d lies in [0, prior_rem] (convexity of the norm).
        let prior_rem = if dist > h { (2.0 * h).min(h * h / (2.0 * (dist - h))) } else { 2.0 * h };
        let centre_value = self.prior.value(centre) + t.value;
        let margin = self.margin();
        Bounds {
            lower: centre_value - lin - quad - cubic - margin,
            upper: centre_value + lin + quad + cubic + prior_rem + margin,
        }
    }

    /// Taylor model of the kernel sum at `c` (relative) in the split form: the quadratic
    /// polynomial exactly, the cubic part to second order.
    fn taylor_split(&self, c: [f64; 3]) -> Taylor {
        #[cfg(target_arch = "x86_64")]
        let mut t = if let Some(simd) = self.v4 {
            simd.vectorize(
                #[inline(always)]
                || {
                    taylor_split_impl(
                        simd,
                        self,
                        c,
                        #[inline(always)]
                        |r2| v4_root(simd, r2),
                    )
                },
            )
        } else {
            self.arch.dispatch(TaylorSplitOp { ev: self, c })
        };
        #[cfg(not(target_arch = "x86_64"))]
        let mut t = self.arch.dispatch(TaylorSplitOp { ev: self, c });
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
}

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
    let one = simd.splat_f64s(1.0);
    let two = simd.splat_f64s(2.0);
    let minus_three = simd.splat_f64s(-3.0);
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
                let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
                let (r, _) = root(r2);
                let s = simd.min_f64s(simd.mul_f64s(r, inv_r), one);
                let k = simd.mul_add_f64s(simd.mul_f64s(s, s), simd.mul_add_f64s(two, s, minus_three), one);
                acc = simd.mul_add_f64s(ai, k, acc);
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
    let one = simd.splat_f64s(1.0);
    let two = simd.splat_f64s(2.0);
    let minus_three = simd.splat_f64s(-3.0);
    let inv_r = simd.splat_f64s(ev.inv_radius);
    for (x, col) in xs.iter().zip(out.chunks_exact_mut(stride)) {
        let p = ev.relative(*x);
        let px = simd.splat_f64s(p[0]);
        let py = simd.splat_f64s(p[1]);
        let pz = simd.splat_f64s(p[2]);
        let (col, _) = S::as_mut_simd_f64s(col);
        for (((&xc, &yc), &zc), slot) in cx.iter().zip(cy).zip(cz).zip(col.iter_mut()) {
            let dx = simd.sub_f64s(px, xc);
            let dy = simd.sub_f64s(py, yc);
            let dz = simd.sub_f64s(pz, zc);
            let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
            let (r, _) = root(r2);
            let s = simd.min_f64s(simd.mul_f64s(r, inv_r), one);
            *slot = simd.mul_add_f64s(simd.mul_f64s(s, s), simd.mul_add_f64s(two, s, minus_three), one);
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

/// Value, gradient and Hessian of the kernel sum at a block centre, and the weight mass of
/// the contacts whose support covers the whole block (smooth) or may end inside it (far).
#[derive(Debug, Clone, Copy, Default)]
struct Taylor {
    value: f64,
    grad: [f64; 3],
    hess: [f64; 6],
    abs_smooth: f64,
    abs_far: f64,
}

/// The cubic part (2/R³) Σ αᵢ rᵢ³ at `c`: value, gradient 3·rᵢ·dᵢ and Hessian
/// 3(rᵢ I + dᵢdᵢᵀ/rᵢ), each weighted by 2αᵢ/R³.
#[inline(always)]
fn taylor_split_impl<S: Simd>(
    simd: S,
    ev: &FieldEvaluator,
    c: [f64; 3],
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
    let mut val = zero;
    let (mut gx, mut gy, mut gz) = (zero, zero, zero);
    let (mut hxx, mut hxy, mut hxz, mut hyy, mut hyz, mut hzz) = (zero, zero, zero, zero, zero, zero);
    for (((&xc, &yc), &zc), &ci) in cx.iter().zip(cy).zip(cz).zip(cu) {
        let dx = simd.sub_f64s(px, xc);
        let dy = simd.sub_f64s(py, yc);
        let dz = simd.sub_f64s(pz, zc);
        let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
        let (r, inv) = root(r2);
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
    }
}

struct TaylorSplitOp<'a> {
    ev: &'a FieldEvaluator,
    c: [f64; 3],
}

impl WithSimd for TaylorSplitOp<'_> {
    type Output = Taylor;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Taylor {
        taylor_split_impl(
            simd,
            self.ev,
            self.c,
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
        }
    }
}
