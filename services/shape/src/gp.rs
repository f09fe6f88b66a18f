//! The GP implicit surface: contacts observed with SDF value 0, the spherical prior mean, the
//! normalised thin-plate covariance, and an incrementally maintained Cholesky factor of
//! K + (σ² + jitter)·I.
//!
//! Posterior (the paper's equations (1) and (2), with y = 0 at every contact):
//! μ(x) = m(x) + k(x)ᵀ α,   α = (K + σ²I)⁻¹ (0 − m(X)),
//! σ²(x) = k(x, x) − k(x)ᵀ (K + σ²I)⁻¹ k(x).
//!
//! Adding b contacts extends the factor by a bordered block (O(N²·b)), removing one is a
//! rank-one update of the trailing block (O(N²)); nothing here refactors from scratch except
//! a bulk add into an empty surface. Hygiene: non-finite points are errors, a contact closer
//! than `merge_spacing_m` to a kept one is merged into it (the kept point stays: two touches
//! that close carry the same information up to the sensor noise), a small jitter on the
//! diagonal keeps the factorisation defined when σ² is tiny, and the number of contacts is
//! capped by a [`CapPolicy`].

use faer::{Mat, MatMut, MatRef, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{
    error::ShapeError,
    eval::FieldEvaluator,
    forward::PackedFactor,
    kernel::{ThinPlate, distance, is_finite3},
    prior::SpherePrior,
};

/// What happens to a new contact once `max_contacts` are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CapPolicy {
    /// The oldest contact is removed to make room (a sliding window): the estimate keeps
    /// following the newest touches, e.g. after the object moved.
    #[default]
    DropOldest,
    /// The new contact is refused with [`ShapeError::CapReached`]; the kept set is frozen.
    RejectNew,
}

/// Parameters of the GP (the prior is separate: it changes per trial).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpConfig {
    /// Support radius R of the kernel; must be at least the largest distance of interest.
    pub kernel_radius_m: f64,
    /// Observation noise σ² (relative to k(0) = 1).
    pub noise_var: f64,
    /// Added to the diagonal on top of σ² so the factor exists even for σ² = 0.
    pub jitter: f64,
    /// Contacts closer than this to a kept contact are merged into it.
    pub merge_spacing_m: f64,
    pub max_contacts: usize,
    pub cap_policy: CapPolicy,
}

impl Default for GpConfig {
    fn default() -> Self {
        Self {
            kernel_radius_m: 0.4123,
            noise_var: 1e-4,
            jitter: 1e-10,
            merge_spacing_m: 0.005,
            max_contacts: 2000,
            cap_policy: CapPolicy::DropOldest,
        }
    }
}

impl GpConfig {
    pub fn validate(&self) -> Result<ThinPlate, ShapeError> {
        if !self.noise_var.is_finite() || self.noise_var < 0.0 {
            return Err(ShapeError::InvalidNoise(self.noise_var));
        }
        for (what, value) in [("jitter", self.jitter), ("merge spacing", self.merge_spacing_m)] {
            if !value.is_finite() || value < 0.0 {
                return Err(ShapeError::InvalidParameter { what, value });
            }
        }
        if self.noise_var + self.jitter <= 0.0 {
            return Err(ShapeError::InvalidParameter { what: "noise variance + jitter", value: 0.0 });
        }
        if self.max_contacts == 0 {
            return Err(ShapeError::InvalidParameter { what: "contact cap", value: 0.0 });
        }
        ThinPlate::new(self.kernel_radius_m)
    }
}

/// What became of one offered contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AddOutcome {
    Added,
    /// Merged into the kept contact with this index.
    Merged {
        into: usize,
    },
}

/// Result of offering a batch of contacts.
#[derive(Debug, Default)]
pub struct AddReport {
    pub added: usize,
    pub merged: usize,
    /// Contacts removed by [`CapPolicy::DropOldest`] to make room.
    pub evicted: usize,
    /// Offered contacts that were refused, with their index in the batch.
    pub rejected: Vec<(usize, ShapeError)>,
}

impl AddReport {
    #[must_use]
    pub fn changed(&self) -> bool {
        self.added > 0 || self.evicted > 0
    }
}

/// Below this many new contacts the Schur complement is factored by a plain loop.
const SMALL_BLOCK: usize = 48;

#[derive(Debug, Clone)]
pub struct GpSurface {
    config: GpConfig,
    kernel: ThinPlate,
    prior: SpherePrior,
    points: Vec<[f64; 3]>,
    /// Lower Cholesky factor in the top-left n×n block of a capacity-sized matrix.
    chol: Mat<f64>,
    /// L⁻¹ (−m(X)), so that α = L⁻ᵀ z.
    z: Vec<f64>,
    alpha: Vec<f64>,
    revision: u64,
    /// The factor packed for the variance kernel, and the first row changed since it was
    /// packed (`usize::MAX`: up to date); repacked from that row with the weights.
    packed: PackedFactor,
    packed_from: usize,
}

impl GpSurface {
    pub fn new(config: GpConfig, prior: SpherePrior) -> Result<Self, ShapeError> {
        let kernel = config.validate()?;
        Ok(Self {
            config,
            kernel,
            prior,
            points: Vec::new(),
            chol: Mat::zeros(0, 0),
            z: Vec::new(),
            alpha: Vec::new(),
            revision: 0,
            packed: PackedFactor::new(),
            packed_from: usize::MAX,
        })
    }

    #[must_use]
    pub fn config(&self) -> &GpConfig {
        &self.config
    }
    #[must_use]
    pub fn kernel(&self) -> ThinPlate {
        self.kernel
    }
    #[must_use]
    pub fn prior(&self) -> SpherePrior {
        self.prior
    }
    #[must_use]
    pub fn len(&self) -> usize {
        self.points.len()
    }
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
    #[must_use]
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }
    /// The weights α of equation (1).
    #[must_use]
    pub fn alpha(&self) -> &[f64] {
        &self.alpha
    }
    /// Σ|αᵢ|: the scale of the kernel sum, used by error and block bounds.
    #[must_use]
    pub fn sum_abs_alpha(&self) -> f64 {
        self.alpha.iter().map(|a| a.abs()).sum()
    }
    /// Increments whenever the posterior changes (contacts or prior).
    #[must_use]
    pub fn revision(&self) -> u64 {
        self.revision
    }
    /// σ² + jitter: what is on the diagonal of the factored matrix.
    #[must_use]
    pub fn diagonal_noise(&self) -> f64 {
        self.config.noise_var + self.config.jitter
    }
    /// The lower Cholesky factor of K + (σ² + jitter)·I.
    #[must_use]
    pub fn factor(&self) -> MatRef<'_, f64> {
        let n = self.len();
        self.chol.as_ref().submatrix(0, 0, n, n)
    }

    /// Removes every contact (the prior stays).
    pub fn reset(&mut self) {
        self.packed_from = 0;
        self.points.clear();
        self.z.clear();
        self.alpha.clear();
        self.revision += 1;
    }

    /// Replaces the prior. K does not depend on it: only α is recomputed (O(N²)).
    pub fn set_prior(&mut self, prior: SpherePrior) {
        self.prior = prior;
        self.refresh_weights();
        self.revision += 1;
    }

    /// Index of a kept contact within the merge spacing of `p`, if any.
    #[must_use]
    pub fn nearest_within_spacing(&self, p: [f64; 3]) -> Option<usize> {
        let spacing = self.config.merge_spacing_m;
        let mut best: Option<(usize, f64)> = None;
        for (i, q) in self.points.iter().enumerate() {
            if !within_spacing_hint(p, *q, spacing) {
                continue;
            }
            let d = distance(p, *q);
            if d < spacing && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((i, d));
            }
        }
        best.map(|(i, _)| i)
    }

    /// Offers one contact.
    pub fn add(&mut self, p: [f64; 3]) -> Result<AddOutcome, ShapeError> {
        let mut report = self.add_batch(&[p]);
        if let Some((_, e)) = report.rejected.pop() {
            return Err(e);
        }
        Ok(if report.added == 1 {
            AddOutcome::Added
        } else {
            AddOutcome::Merged { into: self.nearest_within_spacing(p).unwrap_or(0) }
        })
    }

    /// Offers a batch of contacts: validated and merged one by one (also against each
    /// other), then the factor is extended once for all of them.
    pub fn add_batch(&mut self, batch: &[[f64; 3]]) -> AddReport {
        let mut report = AddReport::default();
        let mut accepted: Vec<(usize, [f64; 3])> = Vec::with_capacity(batch.len());
        let spacing = self.config.merge_spacing_m;
        for (idx, &p) in batch.iter().enumerate() {
            if !is_finite3(p) {
                report.rejected.push((idx, ShapeError::NonFinite { what: "contact", value: p }));
                continue;
            }
            if self.nearest_within_spacing(p).is_some()
                || accepted.iter().any(|(_, q)| within_spacing_hint(p, *q, spacing) && distance(p, *q) < spacing)
            {
                report.merged += 1;
                continue;
            }
            accepted.push((idx, p));
        }
        let cap = self.config.max_contacts;
        match self.config.cap_policy {
            CapPolicy::RejectNew => {
                let room = cap.saturating_sub(self.len());
                if accepted.len() > room {
                    for (idx, _) in accepted.drain(room..) {
                        report.rejected.push((idx, ShapeError::CapReached(cap)));
                    }
                }
            }
            CapPolicy::DropOldest => {
                if accepted.len() > cap {
                    // Only the newest `cap` of this batch can stay; the rest would be evicted at once.
                    let extra = accepted.len() - cap;
                    accepted.drain(..extra);
                    report.evicted += extra;
                }
                let overflow = (self.len() + accepted.len()).saturating_sub(cap);
                if overflow > 0 {
                    self.remove_front(overflow);
                    report.evicted += overflow;
                }
            }
        }
        if accepted.is_empty() {
            if report.evicted > 0 {
                self.refresh_weights();
                self.revision += 1;
            }
            return report;
        }
        let points: Vec<[f64; 3]> = accepted.iter().map(|(_, p)| *p).collect();
        match self.extend(&points) {
            Ok(()) => report.added += points.len(),
            Err(_) => {
                // A block that does not factor (only possible with σ² + jitter tiny against
                // rounding): add one at a time and refuse the ones whose pivot vanishes.
                for &(idx, p) in &accepted {
                    match self.extend(&[p]) {
                        Ok(()) => report.added += 1,
                        Err(e) => report.rejected.push((idx, e)),
                    }
                }
            }
        }
        self.refresh_weights();
        self.revision += 1;
        report
    }

    fn ensure_capacity(&mut self, n: usize) {
        let cap = self.chol.nrows();
        if n <= cap {
            return;
        }
        // Headroom beyond n: the first adds after a bulk fit must not regrow (and copy) the
        // factor; later growth doubles, so its cost is amortised over the adds.
        let new_cap = (n + n / 4 + 16).max(2 * cap).max(64);
        let old = self.len();
        let mut grown = Mat::<f64>::zeros(new_cap, new_cap);
        grown.as_mut().submatrix_mut(0, 0, old, old).copy_from(self.chol.as_ref().submatrix(0, 0, old, old));
        self.chol = grown;
    }

    /// Bordered extension of the factor by `new` (already validated and merged).
    fn extend(&mut self, new: &[[f64; 3]]) -> Result<(), ShapeError> {
        let n = self.len();
        let b = new.len();
        let kernel = self.kernel;
        let diag = self.diagonal_noise();
        self.ensure_capacity(n + b);
        // W = L11⁻¹ K12 (n × b): the new rows of the factor, transposed.
        let mut w = kernel_block(&self.points, new, kernel);
        if n > 0 {
            let par = if n * b > 64 * 64 { Par::rayon(0) } else { Par::Seq };
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                self.chol.as_ref().submatrix(0, 0, n, n),
                w.as_mut(),
                par,
            );
        }
        // Schur complement S = K22 + dI − WᵀW, built and factored where the new diagonal
        // block will stay: rows n..n+b of the capacity matrix are past the factor, so a
        // failure leaves the factor as it was.
        let mut block = self.chol.as_mut().submatrix_mut(n, n, b, b);
        kernel_block_into(new, new, kernel, block.as_mut());
        for i in 0..b {
            block[(i, i)] += diag;
        }
        if n > 0 {
            faer::linalg::matmul::matmul(block.as_mut(), faer::Accum::Add, w.transpose(), w.as_ref(), -1.0, Par::Seq);
        }
        factor_in_place(block, new, diag)?;
        // Commit: rows n..n+b (column-major copies; the upper triangle stays zero).
        self.chol.as_mut().submatrix_mut(n, 0, b, n).copy_from(w.transpose());
        self.chol.as_mut().submatrix_mut(0, n, n, b).fill(0.0);
        self.points.extend_from_slice(new);
        self.packed_from = self.packed_from.min(n);
        Ok(())
    }

    /// Removes the contact at `index` (O(N²)).
    pub fn remove(&mut self, index: usize) -> Result<(), ShapeError> {
        if index >= self.len() {
            return Err(ShapeError::NoSuchContact { index, count: self.len() });
        }
        self.remove_unrefreshed(index);
        self.refresh_weights();
        self.revision += 1;
        Ok(())
    }

    fn remove_front(&mut self, count: usize) {
        for _ in 0..count.min(self.len()) {
            self.remove_unrefreshed(0);
        }
    }

    /// Deletes row and column `i` of the factor: the trailing block absorbs the removed
    /// column by a rank-one update, L₃₃' L₃₃'ᵀ = L₃₃ L₃₃ᵀ + l₃₂ l₃₂ᵀ.
    fn remove_unrefreshed(&mut self, i: usize) {
        let n = self.len();
        let m = n - i - 1;
        let mut x: Vec<f64> = (0..m).map(|r| self.chol[(i + 1 + r, i)]).collect();
        for k in 0..m {
            let kk = i + 1 + k;
            let lkk = self.chol[(kk, kk)];
            let r = lkk.hypot(x[k]);
            let c = r / lkk;
            let s = x[k] / lkk;
            self.chol[(kk, kk)] = r;
            // j indexes both the factor (row i + 1 + j) and the update vector.
            #[allow(clippy::needless_range_loop)]
            for j in k + 1..m {
                let jj = i + 1 + j;
                let v = (self.chol[(jj, kk)] + s * x[j]) / c;
                self.chol[(jj, kk)] = v;
                x[j] = c * x[j] - s * v;
            }
        }
        // Shift rows and columns past i up/left by one (ascending order is safe in place).
        for jj in 0..n - 1 {
            let src_j = jj + usize::from(jj >= i);
            for ii in jj..n - 1 {
                let src_i = ii + usize::from(ii >= i);
                self.chol[(ii, jj)] = self.chol[(src_i, src_j)];
            }
        }
        for k in 0..n {
            self.chol[(n - 1, k)] = 0.0;
            self.chol[(k, n - 1)] = 0.0;
        }
        self.points.remove(i);
        self.packed_from = self.packed_from.min(i);
    }

    /// z = L⁻¹(−m(X)), α = L⁻ᵀ z; and the packed factor brought up to date.
    fn refresh_weights(&mut self) {
        let n = self.len();
        if self.packed_from != usize::MAX {
            let l = self.chol.as_ref().submatrix(0, 0, n, n);
            self.packed.update(l, self.packed_from);
            self.packed_from = usize::MAX;
        }
        let mut rhs = Mat::<f64>::from_fn(n, 1, |i, _| -self.prior.value(self.points[i]));
        if n > 0 {
            let l = self.chol.as_ref().submatrix(0, 0, n, n);
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, rhs.as_mut(), Par::Seq);
            self.z = (0..n).map(|i| rhs[(i, 0)]).collect();
            faer::linalg::triangular_solve::solve_upper_triangular_in_place(l.transpose(), rhs.as_mut(), Par::Seq);
        } else {
            self.z.clear();
        }
        self.alpha = (0..n).map(|i| rhs[(i, 0)]).collect();
    }

    /// Posterior mean μ(x), equation (1), evaluated directly.
    #[must_use]
    pub fn mean(&self, x: [f64; 3]) -> f64 {
        let mut acc = self.prior.value(x);
        for (p, a) in self.points.iter().zip(&self.alpha) {
            acc += a * self.kernel.between(x, *p);
        }
        acc
    }

    /// ∇μ(x): points outward (towards positive SDF).
    #[must_use]
    pub fn mean_gradient(&self, x: [f64; 3]) -> [f64; 3] {
        let mut g = self.prior.gradient(x);
        for (p, a) in self.points.iter().zip(&self.alpha) {
            let kg = self.kernel.gradient(x, *p);
            for axis in 0..3 {
                g[axis] += a * kg[axis];
            }
        }
        g
    }

    /// Posterior variance, equation (2), at many points: σ²(x) = 1 − |L⁻¹ k(x)|², by forward
    /// substitution in register tiles ([`crate::forward`]); each task's kernel vectors are
    /// built (SIMD) right before its solve, while they are in cache. Rounding can push the
    /// exact value 0 slightly negative; results are clamped at 0.
    #[must_use]
    pub fn variance_at(&self, xs: &[[f64; 3]]) -> Vec<f64> {
        let n = self.len();
        if n == 0 {
            return vec![1.0; xs.len()];
        }
        let ones = vec![1.0; n];
        let ev = FieldEvaluator::from_parts(&self.points, &ones, self.prior, self.kernel.radius_m());
        // The packing follows every change of the factor (see `refresh_weights`); a fresh
        // one if that ever lagged.
        let fresh;
        let packed = if self.packed_from == usize::MAX && self.packed.len() == n {
            &self.packed
        } else {
            fresh = PackedFactor::pack(self.factor());
            &fresh
        };
        let norms = packed.squared_norms(xs.len(), |first, count, tile, rows, out| {
            ev.kernel_tiles(&xs[first..first + count], tile, rows, out);
        });
        norms.into_iter().map(|s| (1.0 - s).max(0.0)).collect()
    }
}

/// K(a, b) as an |a| × |b| matrix, built column by column with the SIMD evaluator.
fn kernel_block(a: &[[f64; 3]], b: &[[f64; 3]], kernel: ThinPlate) -> Mat<f64> {
    let mut out = Mat::zeros(a.len(), b.len());
    kernel_block_into(a, b, kernel, out.as_mut());
    out
}

/// Columns of [`kernel_block_into`] per task: a task's kernel columns (1000 contacts: 0.5 MB)
/// stay in L2 until copied into place.
const KERNEL_BLOCK_COLUMNS: usize = 64;

/// K(a, b) written into `out` (|a| × |b|, e.g. a block of the factor's storage, so that a
/// bulk fit builds its kernel matrix where it is factored instead of in a copy).
fn kernel_block_into(a: &[[f64; 3]], b: &[[f64; 3]], kernel: ThinPlate, out: MatMut<'_, f64>) {
    let m = a.len();
    if m == 0 || b.is_empty() {
        return;
    }
    let ones = vec![1.0; m];
    // The prior is irrelevant to kernel columns.
    let prior = SpherePrior { center_m: [0.0; 3], radius_m: 1.0 };
    let ev = FieldEvaluator::from_parts(a, &ones, prior, kernel.radius_m());
    let stride = ev.column_stride();
    out.par_col_chunks_mut(KERNEL_BLOCK_COLUMNS).zip(b.par_chunks(KERNEL_BLOCK_COLUMNS)).for_each(|(mut dst, x)| {
        let mut buf = vec![0.0; stride * x.len()];
        ev.kernel_columns(x, &mut buf);
        for (j, column) in buf.chunks_exact(stride).enumerate() {
            dst.as_mut().col_mut(j).copy_from(faer::ColRef::from_slice(&column[..m]));
        }
    });
}

/// A cheap necessary condition for |p − q| < spacing (squared distances, a hair wide), so
/// that the exact test runs only for the few candidates.
#[inline]
fn within_spacing_hint(p: [f64; 3], q: [f64; 3], spacing: f64) -> bool {
    let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < spacing * spacing * (1.0 + 1e-9)
}

/// Cholesky, in place, of the Schur complement held in the lower triangle of `s` (the upper
/// triangle is ignored, and zero on success); errors name the offending contact. Small
/// blocks (the usual few contacts) by the textbook loop, large ones (a bulk fit) by faer's
/// blocked factorisation.
fn factor_in_place(mut s: MatMut<'_, f64>, new: &[[f64; 3]], diag: f64) -> Result<(), ShapeError> {
    let b = s.nrows();
    // A pivot below this is rounding noise: the point is (numerically) already explained.
    let min_pivot_sq = 0.5 * diag;
    if b > SMALL_BLOCK {
        use faer::linalg::cholesky::llt::factor::{LltRegularization, cholesky_in_place, cholesky_in_place_scratch};
        let par = faer::get_global_parallelism();
        let mut mem = faer::dyn_stack::MemBuffer::new(cholesky_in_place_scratch::<f64>(b, par, Default::default()));
        let stack = faer::dyn_stack::MemStack::new(&mut mem);
        cholesky_in_place(s.as_mut(), LltRegularization::default(), par, stack, Default::default())
            .map_err(|_| ShapeError::IllConditioned { point: new[0], pivot: 0.0 })?;
        // The blocked factorisation uses the upper triangle as scratch: the factor is zero
        // there.
        for j in 1..b {
            s.as_mut().col_mut(j).subrows_mut(0, j).fill(0.0);
        }
        for j in 0..b {
            if s[(j, j)] * s[(j, j)] < min_pivot_sq {
                return Err(ShapeError::IllConditioned { point: new[j], pivot: s[(j, j)] });
            }
        }
        return Ok(());
    }
    for j in 0..b {
        let mut d = s[(j, j)];
        for k in 0..j {
            d -= s[(j, k)] * s[(j, k)];
        }
        if d.is_nan() || d < min_pivot_sq {
            return Err(ShapeError::IllConditioned { point: new[j], pivot: d.max(0.0).sqrt() });
        }
        let d = d.sqrt();
        s[(j, j)] = d;
        for i in j + 1..b {
            let mut v = s[(i, j)];
            for k in 0..j {
                v -= s[(i, k)] * s[(j, k)];
            }
            s[(i, j)] = v / d;
        }
    }
    for j in 1..b {
        s.as_mut().col_mut(j).subrows_mut(0, j).fill(0.0);
    }
    Ok(())
}
