//! The spherical prior mean: the signed distance to the red hemisphere's sphere,
//! m(x) = |x − c| − ρ (negative inside).

use crate::{
    error::ShapeError,
    kernel::{is_finite3, norm, sub},
};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpherePrior {
    pub center_m: [f64; 3],
    pub radius_m: f64,
}

impl SpherePrior {
    pub fn new(center_m: [f64; 3], radius_m: f64) -> Result<Self, ShapeError> {
        if !is_finite3(center_m) {
            return Err(ShapeError::NonFinite { what: "prior centre", value: center_m });
        }
        if !radius_m.is_finite() || radius_m <= 0.0 {
            return Err(ShapeError::InvalidPriorRadius(radius_m));
        }
        Ok(Self { center_m, radius_m })
    }

    #[inline]
    #[must_use]
    pub fn value(&self, x: [f64; 3]) -> f64 {
        norm(sub(x, self.center_m)) - self.radius_m
    }

    /// Unit vector away from the centre (zero at the centre, where m is not differentiable).
    #[inline]
    #[must_use]
    pub fn gradient(&self, x: [f64; 3]) -> [f64; 3] {
        let d = sub(x, self.center_m);
        let n = norm(d);
        if n > 0.0 { [d[0] / n, d[1] / n, d[2] / n] } else { [0.0; 3] }
    }
}
