//! Posterior variance at the mesh vertices (equation (2)), and its colour map.

use serde::{Deserialize, Serialize};

use crate::gp::GpSurface;

/// How vertex variances are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VarianceMode {
    /// One triangular solve per vertex (N² flops each), batched as BLAS-3.
    #[default]
    Exact,
    /// No variance (all vertices report k(0) = 1): for tools that need only the surface.
    Skip,
}

/// Variance of the latent surface function at each vertex.
#[must_use]
pub fn vertex_variance(gp: &GpSurface, vertices: &[[f64; 3]], mode: VarianceMode) -> Vec<f64> {
    match mode {
        VarianceMode::Exact => gp.variance_at(vertices),
        VarianceMode::Skip => vec![1.0; vertices.len()],
    }
}

/// Blue (low variance) → red (high), on a log scale between `low` and `high`: vertex
/// variances span decades (σ² ≈ 1e-5 near a touch, 1 for the untouched prior).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ColourMap {
    pub low: f64,
    pub high: f64,
}

impl Default for ColourMap {
    fn default() -> Self {
        Self { low: 1e-5, high: 1.0 }
    }
}

impl ColourMap {
    /// 0 at `low` (or below), 1 at `high` (or above).
    #[must_use]
    pub fn position(&self, variance: f64) -> f64 {
        if variance.is_nan() || variance <= self.low {
            return 0.0;
        }
        let t = (variance.ln() - self.low.ln()) / (self.high.ln() - self.low.ln());
        t.clamp(0.0, 1.0)
    }

    /// RGB in 0..=255.
    #[must_use]
    pub fn rgb(&self, variance: f64) -> [u8; 3] {
        let t = self.position(variance);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let red = (255.0 * t).round() as u8;
        [red, 0, 255 - red]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_runs_blue_to_red() {
        let map = ColourMap::default();
        assert_eq!(map.rgb(1e-7), [0, 0, 255]);
        assert_eq!(map.rgb(1.0), [255, 0, 0]);
        assert_eq!(map.rgb(f64::NAN), [0, 0, 255]);
        let mid = map.rgb(map.low.sqrt() * map.high.sqrt());
        assert!(mid[0] > 100 && mid[2] > 100);
        let mut last = 0.0;
        for e in -6..=1 {
            let p = map.position(10f64.powi(e));
            assert!(p >= last);
            last = p;
        }
    }
}
