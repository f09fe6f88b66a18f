//! Fast evaluation of the posterior mean for the surface extraction: SIMD over the contacts
//! (run-time CPU dispatch through `pulp`, as faer does), f64 throughout.
//!
//! Every grid sample goes through [`FieldEvaluator::values`], whose result for a point does
//! not depend on which other points are evaluated with it: that is what makes the narrow
//! band bit-identical to dense evaluation. [`FieldEvaluator::block_bounds`] encloses the mean
//! over an axis-aligned box from a second-order Taylor model at its centre with rigorous
//! remainders (see [`crate::narrowband`]).

use pulp::{Simd, WithSimd};

use crate::{gp::GpSurface, kernel::norm, prior::SpherePrior};

/// Contacts are padded with zero weights to a multiple of the widest SIMD register.
const PAD: usize = 8;

#[derive(Debug, Clone)]
pub struct FieldEvaluator {
    cx: Vec<f64>,
    cy: Vec<f64>,
    cz: Vec<f64>,
    alpha: Vec<f64>,
    abs_alpha: Vec<f64>,
    prior: SpherePrior,
    radius_m: f64,
    inv_radius: f64,
    sum_abs_alpha: f64,
    arch: pulp::Arch,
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
        let n = gp.len();
        let padded = n.div_ceil(PAD) * PAD;
        let mut cx = vec![0.0; padded];
        let mut cy = vec![0.0; padded];
        let mut cz = vec![0.0; padded];
        let mut alpha = vec![0.0; padded];
        for (i, (p, a)) in gp.points().iter().zip(gp.alpha()).enumerate() {
            cx[i] = p[0];
            cy[i] = p[1];
            cz[i] = p[2];
            alpha[i] = *a;
        }
        let abs_alpha: Vec<f64> = alpha.iter().map(|a| a.abs()).collect();
        let sum_abs_alpha = abs_alpha.iter().sum();
        let radius_m = gp.kernel().radius_m();
        Self {
            cx,
            cy,
            cz,
            alpha,
            abs_alpha,
            prior: gp.prior(),
            radius_m,
            inv_radius: 1.0 / radius_m,
            sum_abs_alpha,
            arch: pulp::Arch::new(),
        }
    }

    #[must_use]
    pub fn sum_abs_alpha(&self) -> f64 {
        self.sum_abs_alpha
    }

    /// Safety margin for sign decisions: far above the rounding error of a kernel sum.
    #[must_use]
    pub fn margin(&self) -> f64 {
        1e-9 * (1.0 + self.sum_abs_alpha)
    }

    /// μ at each point of `xs` (single thread; callers split the work).
    pub fn values(&self, xs: &[[f64; 3]], out: &mut [f64]) {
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
        self.arch.dispatch(GradientsOp { ev: self, xs, out });
    }

    /// Encloses μ over the box `centre ± half_extent` (per axis).
    #[must_use]
    pub fn block_bounds(&self, centre: [f64; 3], half_extent: [f64; 3]) -> Bounds {
        let h = norm(half_extent);
        let t = self.arch.dispatch(TaylorOp { ev: self, c: centre, h });
        let r = self.radius_m;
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
        let cubic = 2.0 / (r * r * r) * h * h * h * t.abs_smooth + 1.5 / r * h * t.abs_far;
        // m(c + d) − m(c) − u·d lies in [0, prior_rem] (convexity of the norm).
        let prior_rem = if dist > h { (2.0 * h).min(h * h / (2.0 * (dist - h))) } else { 2.0 * h };
        let centre_value = self.prior.value(centre) + t.value;
        let margin = self.margin();
        Bounds {
            lower: centre_value - lin - quad - cubic - margin,
            upper: centre_value + lin + quad + cubic + prior_rem + margin,
        }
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
        let ev = self.ev;
        let (cx, _) = S::as_simd_f64s(&ev.cx);
        let (cy, _) = S::as_simd_f64s(&ev.cy);
        let (cz, _) = S::as_simd_f64s(&ev.cz);
        let (al, _) = S::as_simd_f64s(&ev.alpha);
        let one = simd.splat_f64s(1.0);
        let two = simd.splat_f64s(2.0);
        let minus_three = simd.splat_f64s(-3.0);
        let inv_r = simd.splat_f64s(ev.inv_radius);
        for (x, o) in self.xs.iter().zip(self.out.iter_mut()) {
            let px = simd.splat_f64s(x[0]);
            let py = simd.splat_f64s(x[1]);
            let pz = simd.splat_f64s(x[2]);
            let mut acc = simd.splat_f64s(0.0);
            for (((&xc, &yc), &zc), &ai) in cx.iter().zip(cy).zip(cz).zip(al) {
                let dx = simd.sub_f64s(px, xc);
                let dy = simd.sub_f64s(py, yc);
                let dz = simd.sub_f64s(pz, zc);
                let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
                let s = simd.min_f64s(simd.mul_f64s(simd.sqrt_f64s(r2), inv_r), one);
                let k = simd.mul_add_f64s(simd.mul_f64s(s, s), simd.mul_add_f64s(two, s, minus_three), one);
                acc = simd.mul_add_f64s(ai, k, acc);
            }
            *o = ev.prior.value(*x) + simd.reduce_sum_f64s(acc);
        }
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
        let ev = self.ev;
        let (cx, _) = S::as_simd_f64s(&ev.cx);
        let (cy, _) = S::as_simd_f64s(&ev.cy);
        let (cz, _) = S::as_simd_f64s(&ev.cz);
        let (al, _) = S::as_simd_f64s(&ev.alpha);
        let one = simd.splat_f64s(1.0);
        let inv_r = simd.splat_f64s(ev.inv_radius);
        let c6 = simd.splat_f64s(6.0 * ev.inv_radius * ev.inv_radius);
        for (x, o) in self.xs.iter().zip(self.out.iter_mut()) {
            let px = simd.splat_f64s(x[0]);
            let py = simd.splat_f64s(x[1]);
            let pz = simd.splat_f64s(x[2]);
            let mut gx = simd.splat_f64s(0.0);
            let mut gy = gx;
            let mut gz = gx;
            for (((&xc, &yc), &zc), &ai) in cx.iter().zip(cy).zip(cz).zip(al) {
                let dx = simd.sub_f64s(px, xc);
                let dy = simd.sub_f64s(py, yc);
                let dz = simd.sub_f64s(pz, zc);
                let r2 = simd.mul_add_f64s(dx, dx, simd.mul_add_f64s(dy, dy, simd.mul_f64s(dz, dz)));
                let s = simd.min_f64s(simd.mul_f64s(simd.sqrt_f64s(r2), inv_r), one);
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
}

/// Value, gradient and Hessian of the kernel sum at a block centre, and the weight mass of
/// the contacts whose support covers the whole block (smooth) or may end inside it (far).
struct Taylor {
    value: f64,
    grad: [f64; 3],
    hess: [f64; 6],
    abs_smooth: f64,
    abs_far: f64,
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
