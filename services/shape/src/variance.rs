//! Posterior variance at the mesh vertices (equation (2)), and its colour map.
//!
//! Exact: σ²(x) = 1 − |L⁻¹ k(x)|² with the factor of all N contacts, N² flops per vertex
//! ([`crate::forward`]).
//! Approximate ([`VarianceMode::Local`]): the vertices are grouped in cubes of
//! [`LOCAL_CELL_M`]; each cube conditions on the [`LOCAL_CONTACTS`] contacts nearest its
//! centre plus [`LOCAL_ANCHORS`] contacts spread over the whole set (farthest-point order,
//! the same for every cube), with its own small Cholesky factor. Conditioning on fewer
//! observations can only raise the variance, so the approximation is an upper bound of the
//! exact value. The anchors are what makes it hold up as N grows: with R as long as the
//! region the kernel is smooth on the object's scale, and the nearest contacts alone leave
//! the smooth part of the field under-determined (their largest relative error on the
//! bench's box was 25 % at N = 1000). `teleop bench gp --approx-variance` and the
//! `variance_sweep` example measure the largest relative error against the exact variance
//! on the same mesh; tests bound it at 2 % for N = 300, 400 and 1000.

use faer::{Mat, Par, Side};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{eval::FieldEvaluator, gp::GpSurface, kernel::distance};

/// How vertex variances are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VarianceMode {
    /// One forward substitution per vertex (N²/2 multiply-adds each), in register tiles
    /// ([`crate::forward`]).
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

/// Nearest contacts each cube of vertices conditions on in [`VarianceMode::Local`].
pub const LOCAL_CONTACTS: usize = 200;
/// Contacts spread over the whole set (farthest-point order) that every cube also
/// conditions on.
pub const LOCAL_ANCHORS: usize = 64;
/// Edge of the cubes vertices are grouped in (m).
pub const LOCAL_CELL_M: f64 = 0.03;

/// The knobs of [`VarianceMode::Local`]: each cube of `cell_m` conditions on its `nearest`
/// contacts plus `anchors` contacts shared by all cubes. The anchors carry what the near
/// contacts cannot: with R as long as the region, the kernel's smooth (polynomial) part is
/// pinned by contacts all over the object. Measured at N = 1000, 64³ (three contact sets):
/// 160 nearest alone 23–26 %; 160 + 48 anchors 4–5 %; 200 + 64 (the default) 0.7–1.1 %.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalParams {
    pub nearest: usize,
    pub anchors: usize,
    pub cell_m: f64,
}

impl Default for LocalParams {
    fn default() -> Self {
        Self { nearest: LOCAL_CONTACTS, anchors: LOCAL_ANCHORS, cell_m: LOCAL_CELL_M }
    }
}

impl LocalParams {
    /// Contacts each cube conditions on at most: at or below it, the local mode is exact.
    #[must_use]
    pub fn subset_size(&self) -> usize {
        self.nearest + self.anchors
    }
}

/// Variance of the latent surface function at each vertex.
#[must_use]
pub fn vertex_variance(gp: &GpSurface, vertices: &[[f64; 3]], mode: VarianceMode) -> Vec<f64> {
    match mode {
        VarianceMode::Exact => gp.variance_at(vertices),
        VarianceMode::Local => {
            let params = LocalParams::default();
            if local_is_cheaper(gp.len(), vertices, &params) {
                local_variance(gp, vertices, &params)
            } else {
                gp.variance_at(vertices)
            }
        }
        VarianceMode::Skip => vec![1.0; vertices.len()],
    }
}

/// Whether [`local_variance`] is expected to cost less than the exact variance, by
/// multiply-add counts: per cube a Cholesky factor of the subset (s³/3) and its kernel
/// matrix, per vertex s²/2, against N²/2 per vertex exactly. At the bench's N = 300 the
/// subset is most of the contacts and the per-cube factors make the local mode about twice as
/// slow as the exact one; from N ≈ 500 it wins.
fn local_is_cheaper(n: usize, vertices: &[[f64; 3]], params: &LocalParams) -> bool {
    if n <= params.subset_size() || params.cell_m.is_nan() || params.cell_m <= 0.0 {
        return false;
    }
    let cell = params.cell_m;
    let mut keys: Vec<[i64; 3]> = vertices
        .iter()
        .map(|v| {
            #[allow(clippy::cast_possible_truncation)]
            v.map(|c| (c / cell).floor() as i64)
        })
        .collect();
    keys.sort_unstable();
    keys.dedup();
    #[allow(clippy::cast_precision_loss)]
    let (cubes, v, n, s) = (keys.len() as f64, vertices.len() as f64, n as f64, params.subset_size() as f64);
    let local = cubes * (s * s * s / 3.0 + 4.0 * s * s + 2.0 * n) + v * (0.5 * s * s + 2.0 * s);
    let exact = v * (0.5 * n * n + 2.0 * n);
    local < exact
}

/// Largest |approx − exact| / exact over the vertices (exact values of 0 are skipped).
#[must_use]
pub fn max_relative_error(approx: &[f64], exact: &[f64]) -> f64 {
    approx.iter().zip(exact).filter(|(_, e)| **e > 0.0).map(|(a, e)| (a - e).abs() / e).fold(0.0, f64::max)
}

/// `count` contact indices in farthest-point order, from the contact farthest from the
/// centroid: a deterministic spread over the whole set (O(count · N)).
fn farthest_point_anchors(points: &[[f64; 3]], count: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 || count == 0 {
        return Vec::new();
    }
    #[allow(clippy::cast_precision_loss)]
    let inv = 1.0 / n as f64;
    let centroid = [0, 1, 2].map(|a| points.iter().map(|p| p[a]).sum::<f64>() * inv);
    let first = (0..n).max_by(|&a, &b| distance(points[a], centroid).total_cmp(&distance(points[b], centroid)));
    let Some(first) = first else {
        return Vec::new();
    };
    let mut chosen = vec![first];
    let mut gap: Vec<f64> = points.iter().map(|p| distance(*p, points[first])).collect();
    while chosen.len() < count.min(n) {
        let Some(next) = (0..n).max_by(|&a, &b| gap[a].total_cmp(&gap[b])) else {
            break;
        };
        if gap[next] <= 0.0 {
            break;
        }
        chosen.push(next);
        for (g, p) in gap.iter_mut().zip(points) {
            *g = g.min(distance(*p, points[next]));
        }
    }
    chosen
}

/// The local approximation with explicit knobs (the sweep varies them), whatever its cost
/// against the exact variance ([`VarianceMode::Local`] picks the cheaper of the two). Exact
/// when the GP has no more than [`LocalParams::subset_size`] contacts.
#[must_use]
pub fn local_variance(gp: &GpSurface, vertices: &[[f64; 3]], params: &LocalParams) -> Vec<f64> {
    if gp.len() <= params.subset_size() || params.cell_m.is_nan() || params.cell_m <= 0.0 {
        return gp.variance_at(vertices);
    }
    // Group vertex indices by cube.
    let cell = params.cell_m;
    let mut keyed: Vec<([i64; 3], u32)> = vertices
        .iter()
        .enumerate()
        .map(|(i, v)| {
            #[allow(clippy::cast_possible_truncation)]
            let key = v.map(|c| (c / cell).floor() as i64);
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
    let anchors = farthest_point_anchors(points, params.anchors);
    let mut is_anchor = vec![false; points.len()];
    for &a in &anchors {
        is_anchor[a] = true;
    }
    let per_group: Vec<Vec<(u32, f64)>> = groups
        .par_iter()
        .map(|g| {
            #[allow(clippy::cast_precision_loss)]
            let centre = g[0].0.map(|c| (c as f64 + 0.5) * cell);
            let mut order: Vec<(f64, u32)> = points
                .iter()
                .enumerate()
                .filter(|(i, _)| !is_anchor[*i])
                .map(|(i, p)| {
                    #[allow(clippy::cast_possible_truncation)]
                    (distance(*p, centre), i as u32)
                })
                .collect();
            let m = params.nearest.min(order.len());
            if m > 0 {
                order.select_nth_unstable_by(m - 1, |a, b| a.0.total_cmp(&b.0));
            }
            let subset: Vec<[f64; 3]> =
                anchors.iter().map(|&a| points[a]).chain(order[..m].iter().map(|(_, i)| points[*i as usize])).collect();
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
    fn anchors_are_distinct_and_spread() {
        // A line of contacts 1 cm apart: farthest-point order starts at an end, then the
        // other end, then the middle.
        let points: Vec<[f64; 3]> = (0..21).map(|i| [f64::from(i) * 0.01, 0.0, 0.0]).collect();
        let a = farthest_point_anchors(&points, 3);
        assert_eq!(a.len(), 3);
        assert!(matches!((a[0], a[1]), (0, 20) | (20, 0)), "{a:?}");
        assert_eq!(a[2], 10);
        let all = farthest_point_anchors(&points, 100);
        let mut sorted = all.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), points.len());
        assert!(farthest_point_anchors(&[], 4).is_empty());
        // Identical points: one anchor, no repeats.
        assert_eq!(farthest_point_anchors(&[[0.1; 3]; 5], 3).len(), 1);
    }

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
