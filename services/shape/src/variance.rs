//! Posterior variance at the mesh vertices (equation (2)), and its colour map.
//!
//! Exact: σ²(x) = 1 − |L⁻¹ k(x)|² with the factor of all N contacts, N² flops per vertex.
//! Approximate ([`VarianceMode::Local`]): the vertices are grouped in cubes of
//! [`LOCAL_CELL_M`]; each cube conditions on the [`LOCAL_CONTACTS`] contacts nearest its
//! centre only (its own small Cholesky factor). Conditioning on fewer observations can only
//! raise the variance, so the approximation is an upper bound of the exact value.
//! `teleop bench gp --approx-variance` measures its largest relative error against the
//! exact variance on the same mesh. Measured on the bench's box: about 0.5 % at N = 300,
//! but about 25 % at N = 1000, where the nearest contacts cover too small a part of the
//! surface (distant contacts are not screened well enough by the near ones); a test bounds
//! the error at 2 % for N = 400.

use faer::{Mat, Par, Side};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{eval::FieldEvaluator, gp::GpSurface, kernel::distance};

/// How vertex variances are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VarianceMode {
    /// One triangular solve per vertex (N² flops each), batched as BLAS-3.
    #[default]
    Exact,
    /// Conditioned, per cube of vertices, on the nearest [`LOCAL_CONTACTS`] contacts: an
    /// upper bound of the exact variance (error measured by the bench; see the module doc).
    Local,
    /// No variance (all vertices report k(0) = 1): for tools that need only the surface.
    Skip,
}

impl VarianceMode {
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Self::Exact => "exact",
            Self::Local => "local",
            Self::Skip => "skip",
        }
    }
}

/// Contacts each cube of vertices conditions on in [`VarianceMode::Local`].
pub const LOCAL_CONTACTS: usize = 160;
/// Edge of the cubes vertices are grouped in (m).
pub const LOCAL_CELL_M: f64 = 0.03;

/// Variance of the latent surface function at each vertex.
#[must_use]
pub fn vertex_variance(gp: &GpSurface, vertices: &[[f64; 3]], mode: VarianceMode) -> Vec<f64> {
    match mode {
        VarianceMode::Exact => gp.variance_at(vertices),
        VarianceMode::Local if gp.len() <= LOCAL_CONTACTS => gp.variance_at(vertices),
        VarianceMode::Local => local_variance(gp, vertices),
        VarianceMode::Skip => vec![1.0; vertices.len()],
    }
}

/// Largest |approx − exact| / exact over the vertices (exact values of 0 are skipped).
#[must_use]
pub fn max_relative_error(approx: &[f64], exact: &[f64]) -> f64 {
    approx.iter().zip(exact).filter(|(_, e)| **e > 0.0).map(|(a, e)| (a - e).abs() / e).fold(0.0, f64::max)
}

fn local_variance(gp: &GpSurface, vertices: &[[f64; 3]]) -> Vec<f64> {
    // Group vertex indices by cube.
    let mut keyed: Vec<([i64; 3], u32)> = vertices
        .iter()
        .enumerate()
        .map(|(i, v)| {
            #[allow(clippy::cast_possible_truncation)]
            let key = v.map(|c| (c / LOCAL_CELL_M).floor() as i64);
            #[allow(clippy::cast_possible_truncation)]
            (key, i as u32)
        })
        .collect();
    keyed.sort_unstable();
    let mut groups: Vec<&[([i64; 3], u32)]> = Vec::new();
    let mut start = 0;
    for i in 1..=keyed.len() {
        if i == keyed.len() || keyed[i].0 != keyed[start].0 {
            groups.push(&keyed[start..i]);
            start = i;
        }
    }
    let points = gp.points();
    let kernel = gp.kernel();
    let diag = gp.diagonal_noise();
    let per_group: Vec<Vec<(u32, f64)>> = groups
        .par_iter()
        .map(|g| {
            #[allow(clippy::cast_precision_loss)]
            let centre = g[0].0.map(|c| (c as f64 + 0.5) * LOCAL_CELL_M);
            let mut order: Vec<(f64, u32)> = points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    #[allow(clippy::cast_possible_truncation)]
                    (distance(*p, centre), i as u32)
                })
                .collect();
            let m = LOCAL_CONTACTS.min(order.len());
            order.select_nth_unstable_by(m - 1, |a, b| a.0.total_cmp(&b.0));
            let subset: Vec<[f64; 3]> = order[..m].iter().map(|(_, i)| points[*i as usize]).collect();
            let xs: Vec<[f64; 3]> = g.iter().map(|(_, v)| vertices[*v as usize]).collect();
            let vars = conditioned_variance(&subset, &xs, kernel, diag);
            g.iter().map(|(_, v)| *v).zip(vars).collect()
        })
        .collect();
    let mut out = vec![1.0; vertices.len()];
    for (v, var) in per_group.into_iter().flatten() {
        out[v as usize] = var;
    }
    out
}

/// Variance at `xs` given observations at `subset` only.
fn conditioned_variance(subset: &[[f64; 3]], xs: &[[f64; 3]], kernel: crate::kernel::ThinPlate, diag: f64) -> Vec<f64> {
    let m = subset.len();
    let ones = vec![1.0; m];
    let prior = crate::prior::SpherePrior { center_m: [0.0; 3], radius_m: 1.0 };
    let ev = FieldEvaluator::from_parts(subset, &ones, prior, kernel.radius_m());
    let stride = ev.column_stride();
    let mut kss = vec![0.0; stride * m];
    ev.kernel_columns(subset, &mut kss);
    let mut k = Mat::<f64>::from_fn(m, m, |i, j| kss[j * stride + i]);
    for i in 0..m {
        k[(i, i)] += diag;
    }
    let Ok(llt) = k.as_ref().llt(Side::Lower) else {
        // Numerically singular subset (duplicates beyond the merge spacing): no reduction.
        return vec![1.0; xs.len()];
    };
    let mut buf = vec![0.0; stride * xs.len()];
    ev.kernel_columns(xs, &mut buf);
    let ks = faer::MatMut::from_column_major_slice_with_stride_mut(&mut buf, m, xs.len(), stride);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(llt.L(), ks, Par::Seq);
    buf.chunks_exact(stride).map(|col| (1.0 - col[..m].iter().map(|w| w * w).sum::<f64>()).max(0.0)).collect()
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
