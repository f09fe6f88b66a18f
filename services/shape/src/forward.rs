//! The exact vertex variance's inner loop: |L⁻¹ k|² for many kernel vectors k at once, by
//! forward substitution in register tiles, without storing L⁻¹ k.
//!
//! σ²(x) = 1 − |L⁻¹ k(x)|² costs N²/2 multiply-adds per vertex whatever the method. A blocked
//! triangular solve (faer's) reaches about half of the machine's multiply-add rate on these
//! sizes (N of a few hundred, a few thousand vertices): it writes the solution back to
//! memory, panel by panel, and re-reads it for each update. Here a tile of
//! [`TILE_ROWS`] rows of L × [`TILE_VECTORS`] SIMD vectors of vertices is kept in registers:
//! for each panel of rows the tile's accumulators start from k, take the products with the
//! solution rows already found (the tile's kernel values, overwritten by the solution as it
//! is found: a few tens of kB per tile, in L1 or L2), solve the panel's
//! small diagonal block in registers, and fold the squares of the new rows into each
//! vertex's norm. The arithmetic is the forward substitution's, in the same order within
//! each row (the rounding differs from a blocked solve's only in the order of the sums).
//!
//! L is packed in panels of [`TILE_ROWS`] rows, column by column, negated (so that every
//! update is one fused multiply-add), with the reciprocals of its diagonal. The GP keeps the
//! packing beside its factor and repacks only the panels a change touched (appending
//! contacts: the last panel and the new ones).
//!
//! Measured side by side on this project's 2-core AVX2 machine (the bench's box, 64³,
//! ~3 080 vertices, the kernel vectors' construction included in both): N = 300, faer's
//! blocked solve 7.1–7.4 ms, this kernel 5.5–6.1 ms (×0.79–0.81); N = 1000, 64–79 ms against
//! 50–60 ms (×0.76–0.80). The kernel vectors are built straight into the tiles
//! ([`crate::eval::FieldEvaluator::kernel_tiles`]): against building them vector by vector
//! and transposing, side by side, ×0.89–0.92 at N = 300 and ×0.92–0.95 at N = 1000, the same
//! results to the bit. The inner loop is two loads, six broadcasts and twelve fused
//! multiply-adds per column of a panel, at about 60 % of the cores' multiply-add peak.

use faer::MatRef;
use pulp::{Simd, WithSimd};
use rayon::prelude::*;

/// Rows of L per register tile. With [`TILE_VECTORS`] = 2 the tile holds 12 accumulators:
/// with a broadcast row entry and two solution vectors, 15 of the 16 AVX2 registers.
const TILE_ROWS: usize = 6;
/// SIMD vectors of vertices per register tile.
const TILE_VECTORS: usize = 2;
/// Register tiles per task: the tiles of a task share each panel of L while it is in L1.
const TILES_PER_TASK: usize = 8;

/// L in panels of [`TILE_ROWS`] rows: panel p holds rows p·T..p·T+T over the columns
/// 0..p·T (column by column, the T entries of a column adjacent, negated), then its diagonal
/// block (row by row, the strictly lower entries negated), then the reciprocals of the
/// diagonal. Rows past n are zero, reciprocal included: their solution is 0.
#[derive(Debug, Clone)]
pub struct PackedFactor {
    n: usize,
    panels: Vec<Vec<f64>>,
}

impl PackedFactor {
    /// The packing of an empty factor.
    #[must_use]
    pub fn new() -> Self {
        Self { n: 0, panels: Vec::new() }
    }

    #[must_use]
    pub fn pack(l: MatRef<'_, f64>) -> Self {
        let mut packed = Self::new();
        packed.update(l, 0);
        packed
    }

    /// Follows a change of the factor to `l`, whose rows before `first_changed_row` are those
    /// packed (appending contacts changes only the new rows; removing contact i, the rows
    /// from i): only the panels from the one holding that row are packed again.
    pub fn update(&mut self, l: MatRef<'_, f64>, first_changed_row: usize) {
        let n = l.nrows();
        let keep = (first_changed_row.min(n) / TILE_ROWS).min(self.panels.len());
        self.panels.truncate(keep);
        let fresh: Vec<Vec<f64>> = (keep..n.div_ceil(TILE_ROWS)).into_par_iter().map(|p| pack_panel(l, p)).collect();
        self.panels.extend(fresh);
        self.n = n;
    }

    /// Rows of the factor.
    #[must_use]
    pub fn len(&self) -> usize {
        self.n
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// |L⁻¹ k|² for `m` kernel vectors. `tiles(first, count, tile, rows, out)` writes the
    /// vectors first..first + count into `out` (zeroed) in tiles of `tile` vectors: entry i of
    /// vector first + j at `(j / tile)·rows·tile + i·tile + j % tile`, for i below the factor's
    /// n (`rows` is n padded; slots past `count` in the last tile may hold anything finite).
    /// The vectors are shared out over the threads in tasks of [`TILES_PER_TASK`] tiles.
    #[must_use]
    pub fn squared_norms(&self, m: usize, tiles: impl Fn(usize, usize, usize, usize, &mut [f64]) + Sync) -> Vec<f64> {
        let arch = pulp::Arch::new();
        let tile = TILE_VECTORS * arch.dispatch(Lanes);
        let task = tile * TILES_PER_TASK;
        let padded = self.n.div_ceil(TILE_ROWS) * TILE_ROWS;
        let mut out = vec![0.0; m];
        out.par_chunks_mut(task).enumerate().for_each(|(t, o)| {
            let task_tiles = o.len().div_ceil(tile);
            let mut kt = vec![0.0; task_tiles * padded * tile];
            tiles(t * task, o.len(), tile, padded, &mut kt);
            let mut norms = vec![0.0; task_tiles * tile];
            arch.dispatch(TaskNorms { factor: self, kt: &mut kt, tile_len: padded * tile, norms: &mut norms });
            o.copy_from_slice(&norms[..o.len()]);
        });
        out
    }
}

impl Default for PackedFactor {
    fn default() -> Self {
        Self::new()
    }
}

/// Panel `p` of the factor `l` (see [`PackedFactor`]).
fn pack_panel(l: MatRef<'_, f64>, p: usize) -> Vec<f64> {
    let n = l.nrows();
    let top = p * TILE_ROWS;
    let mut data = Vec::with_capacity(top * TILE_ROWS + TILE_ROWS * TILE_ROWS + TILE_ROWS);
    for c in 0..top {
        for r in 0..TILE_ROWS {
            let row = top + r;
            data.push(if row < n { -l[(row, c)] } else { 0.0 });
        }
    }
    for r in 0..TILE_ROWS {
        for c in 0..TILE_ROWS {
            let (row, col) = (top + r, top + c);
            data.push(if row < n && c < r { -l[(row, col)] } else { 0.0 });
        }
    }
    for r in 0..TILE_ROWS {
        let row = top + r;
        data.push(if row < n { 1.0 / l[(row, row)] } else { 0.0 });
    }
    data
}

struct Lanes;

impl WithSimd for Lanes {
    type Output = usize;

    #[inline(always)]
    fn with_simd<S: Simd>(self, _simd: S) -> usize {
        S::F64_LANES
    }
}

/// The tiles of one task: `kt` holds each tile's kernel values (`tile_len` per tile, row by
/// row) and is overwritten by the solution rows as they are found; `norms` receives one per
/// vertex slot. Panel-major, so that a panel of L stays in L1 while every tile passes.
struct TaskNorms<'a> {
    factor: &'a PackedFactor,
    kt: &'a mut [f64],
    tile_len: usize,
    norms: &'a mut [f64],
}

impl WithSimd for TaskNorms<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let zero = simd.splat_f64s(0.0);
        let (norms, _) = S::as_mut_simd_f64s(self.norms);
        for (p, panel) in self.factor.panels.iter().enumerate() {
            let top = p * TILE_ROWS;
            let (off, rest) = panel.split_at(top * TILE_ROWS);
            let (diag, inv) = rest.split_at(TILE_ROWS * TILE_ROWS);
            for (kt, norm) in self.kt.chunks_exact_mut(self.tile_len).zip(norms.chunks_exact_mut(TILE_VECTORS)) {
                let (kv, _) = S::as_mut_simd_f64s(kt);
                let (solved, current) = kv.split_at_mut(top * TILE_VECTORS);
                let mut acc = [[zero; TILE_VECTORS]; TILE_ROWS];
                for r in 0..TILE_ROWS {
                    for c in 0..TILE_VECTORS {
                        acc[r][c] = current[r * TILE_VECTORS + c];
                    }
                }
                for (lc, yc) in off.chunks_exact(TILE_ROWS).zip(solved.chunks_exact(TILE_VECTORS)) {
                    for r in 0..TILE_ROWS {
                        let l = simd.splat_f64s(lc[r]);
                        for c in 0..TILE_VECTORS {
                            acc[r][c] = simd.mul_add_f64s(l, yc[c], acc[r][c]);
                        }
                    }
                }
                // The panel's diagonal block, row by row.
                for r in 0..TILE_ROWS {
                    for q in 0..r {
                        let l = simd.splat_f64s(diag[r * TILE_ROWS + q]);
                        let solved_row = acc[q];
                        for (a, y) in acc[r].iter_mut().zip(solved_row) {
                            *a = simd.mul_add_f64s(l, y, *a);
                        }
                    }
                    let d = simd.splat_f64s(inv[r]);
                    for c in 0..TILE_VECTORS {
                        acc[r][c] = simd.mul_f64s(acc[r][c], d);
                        norm[c] = simd.mul_add_f64s(acc[r][c], acc[r][c], norm[c]);
                        current[r * TILE_VECTORS + c] = acc[r][c];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use faer::{Mat, Par};

    use super::*;

    fn random_factor(n: usize, seed: u64) -> Mat<f64> {
        let mut s = seed;
        let mut next = || {
            s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            #[allow(clippy::cast_precision_loss)]
            let u = (s >> 11) as f64 / (1_u64 << 53) as f64;
            u - 0.5
        };
        let a = Mat::<f64>::from_fn(n, n, |_, _| next());
        let mut spd = &a * a.transpose();
        for i in 0..n {
            #[allow(clippy::cast_precision_loss)]
            let d = n as f64;
            spd[(i, i)] += d;
        }
        spd.llt(faer::Side::Lower).expect("spd").L().to_owned()
    }

    /// Packing a growing factor panel by panel, and again from a changed row, gives what
    /// packing it whole gives.
    #[test]
    fn updates_equal_a_fresh_packing() {
        let full = random_factor(61, 3);
        let mut packed = PackedFactor::new();
        let mut previous = 0;
        for n in [5, 6, 17, 40, 61] {
            packed.update(full.as_ref().submatrix(0, 0, n, n), previous);
            previous = n;
            assert_eq!(packed.panels, PackedFactor::pack(full.as_ref().submatrix(0, 0, n, n)).panels, "n = {n}");
        }
        // Rows from 23 on change (a removal there), and the factor shrinks by one.
        let other = random_factor(60, 4);
        let mut changed = full.as_ref().submatrix(0, 0, 60, 60).to_owned();
        for i in 23..60 {
            for j in 0..=i {
                changed[(i, j)] = other[(i, j)];
            }
        }
        packed.update(changed.as_ref(), 23);
        assert_eq!(packed.panels, PackedFactor::pack(changed.as_ref()).panels);
        assert_eq!(packed.len(), 60);
        packed.update(changed.as_ref().submatrix(0, 0, 0, 0), 0);
        assert!(packed.is_empty() && packed.panels.is_empty());
    }

    /// Against faer's triangular solve, for sizes around the tile edges and vertex counts
    /// that leave partial tiles and tasks.
    #[test]
    fn matches_the_triangular_solve() {
        for (n, m) in [(1, 1), (5, 3), (6, 17), (7, 64), (13, 65), (40, 129), (61, 200)] {
            let l = random_factor(n, 7 + n as u64);
            let packed = PackedFactor::pack(l.as_ref());
            let stride = n + 3;
            let mut k = vec![0.0; stride * m];
            for (i, v) in k.iter_mut().enumerate() {
                #[allow(clippy::cast_precision_loss)]
                let x = ((i * 7919) % 113) as f64 / 113.0 - 0.3;
                *v = x;
            }
            let got = packed.squared_norms(m, |first, count, tile, rows, out| {
                for j in 0..count {
                    for i in 0..n {
                        out[(j / tile) * rows * tile + i * tile + j % tile] = k[(first + j) * stride + i];
                    }
                }
            });
            for j in 0..m {
                let mut col = Mat::<f64>::from_fn(n, 1, |i, _| k[j * stride + i]);
                faer::linalg::triangular_solve::solve_lower_triangular_in_place(l.as_ref(), col.as_mut(), Par::Seq);
                let want: f64 = (0..n).map(|i| col[(i, 0)] * col[(i, 0)]).sum();
                assert!(
                    (got[j] - want).abs() <= 1e-12 * (1.0 + want),
                    "n = {n}, vector {j}: {} against {want}",
                    got[j]
                );
            }
        }
    }
}
