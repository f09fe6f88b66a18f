//! Sampling the posterior mean on the grid: densely, or only in a narrow band around the
//! zero level set with a proof that the skipped cells cannot produce triangles.
//!
//! Marching cubes emits triangles only in cells whose eight corners are not all of one class
//! (inside: μ < 0). The narrow band therefore skips any cell whose eight corners it can prove
//! to be of one class, and evaluates every corner of the remaining cells exactly as dense
//! sampling does (same function, same point formula). The mesh is then the dense mesh, bit
//! for bit.
//!
//! The proof for a block (centre c, half extents e, half diagonal h = |e|) splits
//! μ = m + Σ αᵢ kᵢ and bounds each part over the block:
//! * prior: m(c+d) = m(c) + u·d + ρ with 0 ≤ ρ ≤ min(2h, h²/(2(|c−c₀|−h))) (convexity of |·|);
//! * kernel sum: a Taylor model at c. The quadratic part of the thin-plate kernel (1 − 3s²)
//!   is represented exactly. The cubic part βᵢrᵢ³ (βᵢ = 2αᵢ/R³) of a contact nearer than 2h
//!   to c keeps a second-order model: its third directional derivative is at most 6|βᵢ|, so
//!   its remainder is at most h³|βᵢ|. A farther contact is expanded to third order, and its
//!   fourth directional derivative 9(1 − (u·r̂)²)²/r ≤ 9/(rᵢ − h) bounds the remainder by
//!   (3/8)h⁴|βᵢ|/(rᵢ − h): the third derivatives of the far contacts largely cancel in the
//!   sum, which a per-contact bound cannot see. Where the support edge may cross the block
//!   (R shorter than the region) the clamped kernel keeps the second-order model, with the
//!   slope bound |k'| ≤ 1.5/R for the contacts whose support ends in the block;
//! * the polynomial's terms are bounded exactly over the box: Σ eⱼ|gⱼ|, ½ Σ |Hⱼₖ| eⱼ eₖ and
//!   ⅙ Σ |Tⱼₖₗ| eⱼ eₖ eₗ.
//!
//! A plain Lipschitz bound (|∇μ| ≤ 1 + 1.5/R·Σ|αᵢ|) is useless here: Σ|αᵢ| is 100–200 for a
//! box, so it would prove nothing at any block size. The Taylor model cancels what the
//! weights cancel. Blocks are tested at 8 then 4 cells on a side, each with one pass over
//! the contacts; an 8-cell block's model, re-expanded about its children's centres, first
//! screens them without another pass. A 4-cell block that may cross then proves what it can
//! at its 125 samples, point by point: its polynomial at the sample (a cubic along each grid
//! row), the prior exactly, ± the model's remainder. A point bound has none of the box
//! bound's terms in the half extents, so it proves at least what bounding each cell's box
//! with the same model would (the previous scheme: 2-cell blocks, then cells), for a cubic's
//! evaluation per sample instead of a polynomial shift and a box bound per cell. A cell is
//! visited unless its eight corners are proven of one sign; only the corners of the visited
//! cells are evaluated.
//!
//! Tried and measured against this: giving each 2-cell child with open samples a model of its
//! own (one more pass over the contacts) cuts the samples evaluated by two thirds at N = 1000
//! (28.7 k → 9.5 k; the cells that actually cross have 6.2 k corners), but a third-order model
//! costs about five evaluations of μ, and side by side the grid stage was ×1.2 at N = 300 and
//! ×1.0 at N = 1000. Children modelled from the parent's far part and their near contacts only
//! (no full pass) stay loose: the far part's remainder keeps the parent's h⁴.

use rayon::prelude::*;

use crate::{
    eval::{BlockModel, BoundOrder, FieldEvaluator, PROVEN_NEGATIVE, PROVEN_POSITIVE},
    grid::GridSpec,
};

/// Block sizes (cells per side), coarse to fine: each level's blocks are the children of the
/// blocks the level above could not resolve. The last level's models classify their samples.
const LEVELS: [usize; 2] = [8, 4];

/// Which cells marching cubes must visit: a flag per cell.
#[derive(Debug, Clone)]
pub struct ActiveCells {
    cells: [usize; 3],
    active: Vec<bool>,
}

impl ActiveCells {
    /// Every cell (dense sampling).
    #[must_use]
    pub fn all(grid: &GridSpec) -> Self {
        let cells = grid.cells();
        Self { cells, active: vec![true; cells[0] * cells[1] * cells[2]] }
    }

    #[inline]
    #[must_use]
    pub fn is_active(&self, i: usize, j: usize, k: usize) -> bool {
        self.active[i + self.cells[0] * (j + self.cells[1] * k)]
    }

    #[must_use]
    pub fn active_cells(&self) -> usize {
        self.active.iter().filter(|a| **a).count()
    }
}

/// Counters of one sampling.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SamplingStats {
    /// Blocks of the first level (8 cells on a side), and those that may cross.
    pub coarse_blocks: usize,
    pub coarse_unresolved: usize,
    /// Blocks of the last level (4 cells on a side) that got a model, and those that may cross.
    pub fine_blocks_tested: usize,
    pub fine_active: usize,
    /// Cells of the active fine blocks whose corners their models could not prove of one
    /// sign: the cells marching cubes visits, whose corners are the samples evaluated.
    pub cells_active: usize,
    pub points_evaluated: usize,
}

/// Samples of μ on the grid: exact where evaluated, NaN elsewhere (never read by marching
/// cubes, which visits only active cells).
#[derive(Debug, Clone)]
pub struct SampledField {
    pub values: Vec<f64>,
    pub active: ActiveCells,
    pub stats: SamplingStats,
}

/// Points per rayon task: large enough to amortise the dispatch, small enough to balance.
const CHUNK: usize = 256;

fn evaluate_indices(ev: &FieldEvaluator, grid: &GridSpec, indices: &[usize], values: &mut [f64]) {
    let mut out = vec![0.0; indices.len()];
    out.par_chunks_mut(CHUNK).zip(indices.par_chunks(CHUNK)).for_each(|(o, idx)| {
        let pts: Vec<[f64; 3]> = idx
            .iter()
            .map(|&n| {
                let [i, j, k] = grid.coords(n);
                grid.point(i, j, k)
            })
            .collect();
        ev.values(&pts, o);
    });
    for (&n, v) in indices.iter().zip(out) {
        values[n] = v;
    }
}

/// Every sample.
#[must_use]
pub fn sample_dense(ev: &FieldEvaluator, grid: &GridSpec) -> SampledField {
    let mut values = vec![f64::NAN; grid.len()];
    let indices: Vec<usize> = (0..grid.len()).collect();
    evaluate_indices(ev, grid, &indices, &mut values);
    SampledField {
        values,
        active: ActiveCells::all(grid),
        stats: SamplingStats { points_evaluated: grid.len(), ..SamplingStats::default() },
    }
}

/// Cell range [lo, hi) per axis of block `b` with `size` cells per side.
fn block_cells(grid: &GridSpec, b: [usize; 3], size: usize) -> ([usize; 3], [usize; 3]) {
    let cells = grid.cells();
    let lo = [0, 1, 2].map(|a| b[a] * size);
    let hi = [0, 1, 2].map(|a| (b[a] * size + size).min(cells[a]));
    (lo, hi)
}

/// Centre and half extents of the box of the samples of a cell range, a hair wider than
/// the samples' box: the grid points are computed with rounding.
fn sample_box(grid: &GridSpec, lo: [usize; 3], hi: [usize; 3]) -> ([f64; 3], [f64; 3]) {
    let a = grid.point(lo[0], lo[1], lo[2]);
    let b = grid.point(hi[0], hi[1], hi[2]);
    let centre = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])];
    let half = [0, 1, 2].map(|i| 0.5 * (b[i] - a[i]) * (1.0 + 1e-12) + 1e-15);
    (centre, half)
}

/// Whether μ may change class over the box (inside the model's): false only when proven.
fn may_cross_in(ev: &FieldEvaluator, model: &BlockModel, centre: [f64; 3], half: [f64; 3]) -> bool {
    let bounds = ev.bounds_in(model, centre, half);
    !(bounds.lower > 0.0 || bounds.upper < 0.0)
}

/// Only the samples of cells where the zero level set may pass.
#[must_use]
pub fn sample_narrow_band(ev: &FieldEvaluator, grid: &GridSpec) -> SampledField {
    sample_narrow_band_with(ev, grid, true)
}

/// [`sample_narrow_band`], optionally without the last step (every cell of a last-level
/// block that may cross visited, none proven by its samples): the benchmark's side-by-side
/// reference.
#[must_use]
pub fn sample_narrow_band_with(ev: &FieldEvaluator, grid: &GridSpec, prove_samples: bool) -> SampledField {
    let cells = grid.cells();
    let nt = cells.map(|c| c.div_ceil(LEVELS[0]));
    let mut candidates: Vec<[usize; 3]> =
        (0..nt[2]).flat_map(|k| (0..nt[1]).flat_map(move |j| (0..nt[0]).map(move |i| [i, j, k]))).collect();
    let mut tested = [0; LEVELS.len()];
    let mut unresolved_counts = [0; LEVELS.len()];
    let last = LEVELS.len() - 1;
    for level in 0..last {
        let (size, child) = (LEVELS[level], LEVELS[level + 1]);
        tested[level] = candidates.len();
        let per = size / child;
        let nb = cells.map(|c| c.div_ceil(child));
        let children = |b: [usize; 3]| {
            (0..per)
                .flat_map(move |dk| {
                    (0..per)
                        .flat_map(move |dj| (0..per).map(move |di| [b[0] * per + di, b[1] * per + dj, b[2] * per + dk]))
                })
                .filter(move |f| (0..3).all(|a| f[a] < nb[a]))
        };
        // Each block's model also screens its children (re-expanded, no pass over the
        // contacts): only the children it cannot resolve go on, to be tested with their own
        // model at the next level.
        let per_block: Vec<Option<Vec<[usize; 3]>>> = candidates
            .par_iter()
            .map(|b| {
                let (lo, hi) = block_cells(grid, *b, size);
                let (centre, half) = sample_box(grid, lo, hi);
                let model = ev.block_model(centre, half, BoundOrder::Third);
                if !may_cross_in(ev, &model, centre, half) {
                    return None;
                }
                Some(
                    children(*b)
                        .filter(|f| {
                            let (lo, hi) = block_cells(grid, *f, child);
                            let (centre, half) = sample_box(grid, lo, hi);
                            may_cross_in(ev, &model, centre, half)
                        })
                        .collect(),
                )
            })
            .collect();
        unresolved_counts[level] = per_block.iter().filter(|u| u.is_some()).count();
        candidates = per_block.into_iter().flatten().flatten().collect();
    }
    // Last level: each block that may cross proves the sign of μ at its samples with its own
    // model; marching cubes visits the cells whose eight corners are not proven of one sign.
    tested[last] = candidates.len();
    let per_block: Vec<Option<Vec<[usize; 3]>>> = candidates
        .par_iter()
        .map(|b| {
            let (lo, hi) = block_cells(grid, *b, LEVELS[last]);
            let (centre, half) = sample_box(grid, lo, hi);
            let model = ev.block_model(centre, half, BoundOrder::Third);
            if !may_cross_in(ev, &model, centre, half) {
                return None;
            }
            Some(if prove_samples { unproven_cells(ev, grid, &model, lo, hi) } else { cells_of(lo, hi) })
        })
        .collect();
    unresolved_counts[last] = per_block.iter().filter(|u| u.is_some()).count();
    let active_cells: Vec<[usize; 3]> = per_block.into_iter().flatten().flatten().collect();
    let mut active = vec![false; cells[0] * cells[1] * cells[2]];
    let mut needed = vec![false; grid.len()];
    for c in &active_cells {
        active[c[0] + cells[0] * (c[1] + cells[1] * c[2])] = true;
        for k in c[2]..=c[2] + 1 {
            for j in c[1]..=c[1] + 1 {
                for i in c[0]..=c[0] + 1 {
                    needed[grid.index(i, j, k)] = true;
                }
            }
        }
    }
    let indices: Vec<usize> = needed.iter().enumerate().filter_map(|(n, &x)| x.then_some(n)).collect();
    let mut values = vec![f64::NAN; grid.len()];
    evaluate_indices(ev, grid, &indices, &mut values);
    SampledField {
        values,
        active: ActiveCells { cells, active },
        stats: SamplingStats {
            coarse_blocks: tested[0],
            coarse_unresolved: unresolved_counts[0],
            fine_blocks_tested: tested[last],
            fine_active: unresolved_counts[last],
            cells_active: active_cells.len(),
            points_evaluated: indices.len(),
        },
    }
}

/// Every cell of the cell range [lo, hi).
fn cells_of(lo: [usize; 3], hi: [usize; 3]) -> Vec<[usize; 3]> {
    (lo[2]..hi[2]).flat_map(|k| (lo[1]..hi[1]).flat_map(move |j| (lo[0]..hi[0]).map(move |i| [i, j, k]))).collect()
}

/// The cells of [lo, hi) whose eight corners `model` (built for the box of their samples)
/// does not prove of one sign: those where marching cubes may emit triangles.
fn unproven_cells(
    ev: &FieldEvaluator,
    grid: &GridSpec,
    model: &BlockModel,
    lo: [usize; 3],
    hi: [usize; 3],
) -> Vec<[usize; 3]> {
    let axis = |a: usize| -> Vec<f64> {
        (lo[a]..=hi[a])
            .map(|i| {
                let mut ijk = [0; 3];
                ijk[a] = i;
                grid.point(ijk[0], ijk[1], ijk[2])[a]
            })
            .collect()
    };
    let (xs, ys, zs) = (axis(0), axis(1), axis(2));
    let (nx, ny) = (xs.len(), ys.len());
    let mut classes = vec![0u8; nx * ny * zs.len()];
    ev.classify_samples(model, &xs, &ys, &zs, &mut classes);
    let at = |i: usize, j: usize, k: usize| classes[i + nx * (j + ny * k)];
    let mut out = Vec::new();
    for k in 0..zs.len() - 1 {
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let (mut all_pos, mut all_neg) = (true, true);
                for c in 0..8 {
                    let class = at(i + (c & 1), j + (c >> 1 & 1), k + (c >> 2));
                    all_pos &= class == PROVEN_POSITIVE;
                    all_neg &= class == PROVEN_NEGATIVE;
                }
                if !(all_pos || all_neg) {
                    out.push([lo[0] + i, lo[1] + j, lo[2] + k]);
                }
            }
        }
    }
    out
}
