//! The thin-plate covariance, normalised so that k(0) = 1.
//!
//! k(r) = 2(r/R)³ − 3(r/R)² + 1 for r ≤ R and 0 beyond. It is C¹ at r = R (value and slope
//! vanish) and its derivatives are bounded, which is what the narrow band's block bounds
//! rely on: |k'| ≤ 1.5/R, and along any line the third derivative of the cubic term is
//! bounded by 12/R³.

use crate::error::ShapeError;

/// Normalised thin-plate kernel of support radius `radius_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThinPlate {
    radius_m: f64,
    inv_radius: f64,
}

impl ThinPlate {
    pub fn new(radius_m: f64) -> Result<Self, ShapeError> {
        if !radius_m.is_finite() || radius_m <= 0.0 {
            return Err(ShapeError::InvalidKernelRadius(radius_m));
        }
        Ok(Self { radius_m, inv_radius: 1.0 / radius_m })
    }

    #[must_use]
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }

    #[must_use]
    pub fn inv_radius(&self) -> f64 {
        self.inv_radius
    }

    /// k(r) for a distance r ≥ 0.
    #[inline]
    #[must_use]
    pub fn of_distance(&self, r: f64) -> f64 {
        let s = (r * self.inv_radius).min(1.0);
        1.0 + s * s * (2.0 * s - 3.0)
    }

    /// k between two points.
    #[inline]
    #[must_use]
    pub fn between(&self, a: [f64; 3], b: [f64; 3]) -> f64 {
        self.of_distance(distance(a, b))
    }

    /// ∇ₐ k(|a − b|): (6/R²)(s − 1)(a − b) inside the support, 0 outside.
    #[inline]
    #[must_use]
    pub fn gradient(&self, a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        let d = sub(a, b);
        let s = norm(d) * self.inv_radius;
        if s >= 1.0 {
            return [0.0; 3];
        }
        let f = 6.0 * self.inv_radius * self.inv_radius * (s - 1.0);
        [f * d[0], f * d[1], f * d[2]]
    }
}

#[inline]
#[must_use]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
#[must_use]
pub fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

#[inline]
#[must_use]
pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    norm(sub(a, b))
}

#[inline]
#[must_use]
pub fn is_finite3(a: [f64; 3]) -> bool {
    a.iter().all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_and_compact() {
        let k = ThinPlate::new(0.4).expect("valid");
        assert_eq!(k.of_distance(0.0), 1.0);
        assert!(k.of_distance(0.4).abs() < 1e-15);
        assert_eq!(k.of_distance(1.0), 0.0);
        // Monotone decreasing on [0, R].
        let mut last = 1.0;
        for i in 1..=100 {
            let v = k.of_distance(0.004 * f64::from(i));
            assert!(v <= last);
            last = v;
        }
    }

    #[test]
    fn gradient_matches_finite_differences_and_slope_bound() {
        let k = ThinPlate::new(0.3).expect("valid");
        let b = [0.01, -0.02, 0.03];
        let mut max_slope: f64 = 0.0;
        for i in 0..50 {
            let t = f64::from(i) * 0.007;
            let a = [0.05 + t, 0.02 - 0.5 * t, 0.01 + 0.3 * t];
            let g = k.gradient(a, b);
            let h = 1e-6;
            for axis in 0..3 {
                let mut ap = a;
                let mut am = a;
                ap[axis] += h;
                am[axis] -= h;
                let fd = (k.between(ap, b) - k.between(am, b)) / (2.0 * h);
                assert!((fd - g[axis]).abs() < 1e-6, "axis {axis}: {fd} vs {}", g[axis]);
            }
            max_slope = max_slope.max(norm(g));
        }
        assert!(max_slope <= 1.5 / 0.3 + 1e-12);
    }

    #[test]
    fn rejects_bad_radius() {
        for r in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(ThinPlate::new(r), Err(ShapeError::InvalidKernelRadius(_))));
        }
    }
}
