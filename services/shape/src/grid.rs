//! The regular sampling grid over the reconstruction bounds.

use serde::{Deserialize, Serialize};

use crate::{error::ShapeError, kernel::is_finite3};

/// Largest number of samples per axis accepted (512³ values are 1 GiB of f64).
pub const MAX_GRID: usize = 512;

/// Axis-aligned box of the reconstruction (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds3 {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl Bounds3 {
    pub fn new(min_m: [f64; 3], max_m: [f64; 3]) -> Result<Self, ShapeError> {
        if !is_finite3(min_m) {
            return Err(ShapeError::NonFinite { what: "bounds minimum", value: min_m });
        }
        if !is_finite3(max_m) {
            return Err(ShapeError::NonFinite { what: "bounds maximum", value: max_m });
        }
        if (0..3).any(|a| max_m[a] <= min_m[a]) {
            return Err(ShapeError::InvalidBounds { min: min_m, max: max_m });
        }
        Ok(Self { min_m, max_m })
    }

    #[must_use]
    pub fn diagonal_m(&self) -> f64 {
        crate::kernel::distance(self.min_m, self.max_m)
    }

    #[must_use]
    pub fn size_m(&self) -> [f64; 3] {
        [self.max_m[0] - self.min_m[0], self.max_m[1] - self.min_m[1], self.max_m[2] - self.min_m[2]]
    }
}

/// `dims[a]` samples per axis from `min` to `max` inclusive; index x fastest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    pub bounds: Bounds3,
    pub dims: [usize; 3],
    spacing: [f64; 3],
}

impl GridSpec {
    /// `n` samples on every axis.
    pub fn new(bounds: Bounds3, n: usize) -> Result<Self, ShapeError> {
        Self::with_dims(bounds, [n; 3])
    }

    pub fn with_dims(bounds: Bounds3, dims: [usize; 3]) -> Result<Self, ShapeError> {
        for &n in &dims {
            if n < 2 {
                return Err(ShapeError::GridTooSmall(n));
            }
            if n > MAX_GRID {
                return Err(ShapeError::GridTooLarge(n, MAX_GRID));
            }
        }
        let size = bounds.size_m();
        #[allow(clippy::cast_precision_loss)]
        let spacing = [0, 1, 2].map(|a| size[a] / (dims[a] - 1) as f64);
        Ok(Self { bounds, dims, spacing })
    }

    #[must_use]
    pub fn spacing_m(&self) -> [f64; 3] {
        self.spacing
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    #[must_use]
    pub fn cells(&self) -> [usize; 3] {
        [self.dims[0] - 1, self.dims[1] - 1, self.dims[2] - 1]
    }

    #[inline]
    #[must_use]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// Sample position; the one formula every evaluation path uses.
    #[inline]
    #[must_use]
    #[allow(clippy::cast_precision_loss)]
    pub fn point(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        let min = self.bounds.min_m;
        [min[0] + i as f64 * self.spacing[0], min[1] + j as f64 * self.spacing[1], min[2] + k as f64 * self.spacing[2]]
    }

    /// (i, j, k) of a linear index.
    #[inline]
    #[must_use]
    pub fn coords(&self, index: usize) -> [usize; 3] {
        let i = index % self.dims[0];
        let rest = index / self.dims[0];
        [i, rest % self.dims[1], rest / self.dims[1]]
    }
}
