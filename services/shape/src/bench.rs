//! The figures of `teleop bench gp`: seeded contact sets on the paper's box, full and
//! incremental updates, per stage, median and p99.

use std::time::Instant;

use serde::Serialize;

use crate::{
    Bounds3, GpConfig, GpSurface, GridSpec, Sampling, SpherePrior, VarianceMode,
    estimator::{StageTimes, reconstruct},
    mc::McWorkspace,
    scene::BoxObject,
};

/// The benchmark's scene: the O1 box on the table z = 0 at the origin, the bounds of the
/// acceptance (30 × 30 × 20 cm above the table), a 12 cm prior sphere centred on the table.
#[derive(Debug, Clone, Copy)]
pub struct BenchScene {
    pub object: BoxObject,
    pub bounds: Bounds3,
    pub prior: SpherePrior,
    pub noise_var: f64,
}

impl BenchScene {
    #[must_use]
    pub fn paper_o1() -> Self {
        Self {
            object: BoxObject::paper_o1([0.0, 0.0], 0.0),
            bounds: Bounds3 { min_m: [-0.15, -0.15, 0.0], max_m: [0.15, 0.15, 0.2] },
            prior: SpherePrior { center_m: [0.0, 0.0, 0.0], radius_m: 0.12 },
            noise_var: 1e-4,
        }
    }

    #[must_use]
    pub fn gp_config(&self) -> GpConfig {
        GpConfig { kernel_radius_m: self.bounds.diagonal_m(), noise_var: self.noise_var, ..GpConfig::default() }
    }

    /// `n` touchable-face contacts, after merging at the configured spacing: the sampler is
    /// asked for more points until `n` survive (what a real exploration produces).
    #[must_use]
    pub fn contacts(&self, n: usize, seed: u64) -> Vec<[f64; 3]> {
        let spacing = self.gp_config().merge_spacing_m;
        let mut kept: Vec<[f64; 3]> = Vec::with_capacity(n);
        let mut round = 0;
        while kept.len() < n && round < 64 {
            for p in self.object.sample_touchable(4 * n, seed.wrapping_add(round)) {
                if kept.len() < n && kept.iter().all(|q| crate::kernel::distance(p, *q) >= spacing) {
                    kept.push(p);
                }
            }
            round += 1;
        }
        kept
    }
}

/// Median and 99th percentile of a set of times (ms).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Summary {
    pub median_ms: f64,
    pub p99_ms: f64,
}

#[must_use]
pub fn summarise(samples: &[f64]) -> Summary {
    if samples.is_empty() {
        return Summary::default();
    }
    let mut v = samples.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
        let i = ((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1);
        v[i]
    };
    Summary { median_ms: at(0.5), p99_ms: at(0.99) }
}

/// One row of the benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub contacts: usize,
    pub grid: usize,
    /// "full" (fit N from nothing + mesh) or "add10" (add 10 to N + mesh).
    pub update: &'static str,
    pub sampling: &'static str,
    pub variance: &'static str,
    pub solve: Summary,
    pub grid_stage: Summary,
    pub mesh: Summary,
    pub variance_stage: Summary,
    pub total: Summary,
    pub vertices: usize,
    pub triangles: usize,
    pub points_evaluated: usize,
    pub iterations: usize,
    /// Approximate variance only: the largest |approx − exact| / exact over the last mesh's
    /// vertices, the exact values computed on the same mesh.
    pub variance_max_rel_error: Option<f64>,
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchPlan {
    pub contacts: Vec<usize>,
    pub grids: Vec<usize>,
    pub iterations: usize,
    pub seed: u64,
    /// Also time dense sampling (the reference the narrow band is proven equal to).
    pub dense: bool,
    /// Also time the approximate (local) vertex variance, and measure its error.
    pub approx_variance: bool,
}

fn row(
    contacts: usize,
    grid: usize,
    update: &'static str,
    sampling: Sampling,
    variance: VarianceMode,
    times: &[StageTimes],
    last: &crate::Reconstruction,
) -> BenchRow {
    let pick = |f: fn(&StageTimes) -> f64| summarise(&times.iter().map(f).collect::<Vec<_>>());
    BenchRow {
        contacts,
        grid,
        update,
        sampling: match sampling {
            Sampling::NarrowBand => "narrow",
            Sampling::Dense => "dense",
        },
        variance: variance.name(),
        solve: pick(|t| t.solve_ms),
        grid_stage: pick(|t| t.grid_ms),
        mesh: pick(|t| t.mesh_ms),
        variance_stage: pick(|t| t.variance_ms),
        total: pick(StageTimes::total_ms),
        vertices: last.mesh.vertices.len(),
        triangles: last.mesh.triangles.len(),
        points_evaluated: last.sampling.points_evaluated,
        iterations: times.len(),
        variance_max_rel_error: None,
    }
}

/// Times one configuration: `iterations` full updates, then `iterations` incremental ones.
#[must_use]
pub fn bench_case(
    scene: &BenchScene,
    n: usize,
    grid_n: usize,
    sampling: Sampling,
    variance: VarianceMode,
    plan: &BenchPlan,
) -> Vec<BenchRow> {
    let Ok(grid) = GridSpec::new(scene.bounds, grid_n) else {
        return Vec::new();
    };
    let all = scene.contacts(n + 10, plan.seed ^ ((n as u64) << 8));
    let (base, extra) = all.split_at(n.min(all.len()));
    let mut ws = McWorkspace::default();
    let mut full = Vec::with_capacity(plan.iterations);
    let mut last = None;
    for _ in 0..plan.iterations {
        let Ok(mut gp) = GpSurface::new(scene.gp_config(), scene.prior) else {
            return Vec::new();
        };
        let t = Instant::now();
        gp.add_batch(base);
        let solve_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut rec = reconstruct(&gp, &grid, sampling, variance, &mut ws);
        rec.times.solve_ms = solve_ms;
        full.push(rec.times);
        last = Some(rec);
    }
    let Some(last_full) = last else {
        return Vec::new();
    };
    let mut first = row(n, grid_n, "full", sampling, variance, &full, &last_full);
    first.variance_max_rel_error = approx_error(&last_full, variance, scene, base);
    let mut rows = vec![first];
    let Ok(mut base_gp) = GpSurface::new(scene.gp_config(), scene.prior) else {
        return rows;
    };
    base_gp.add_batch(base);
    let mut incr = Vec::with_capacity(plan.iterations);
    let mut last = None;
    for _ in 0..plan.iterations {
        let mut gp = base_gp.clone();
        let t = Instant::now();
        gp.add_batch(extra);
        let solve_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut rec = reconstruct(&gp, &grid, sampling, variance, &mut ws);
        rec.times.solve_ms = solve_ms;
        incr.push(rec.times);
        last = Some(rec);
    }
    if let Some(l) = last {
        let mut r = row(n, grid_n, "add10", sampling, variance, &incr, &l);
        r.variance_max_rel_error = approx_error(&l, variance, scene, &[base, extra].concat());
        rows.push(r);
    }
    rows
}

/// For an approximate mode: the exact variance on the same mesh, compared.
fn approx_error(
    rec: &crate::Reconstruction,
    mode: VarianceMode,
    scene: &BenchScene,
    contacts: &[[f64; 3]],
) -> Option<f64> {
    if mode != VarianceMode::Local {
        return None;
    }
    let mut gp = GpSurface::new(scene.gp_config(), scene.prior).ok()?;
    gp.add_batch(contacts);
    let exact = gp.variance_at(&rec.mesh.vertices);
    Some(crate::variance::max_relative_error(&rec.mesh.variance, &exact))
}

/// Every configuration of `plan`.
#[must_use]
pub fn run(plan: &BenchPlan) -> Vec<BenchRow> {
    let scene = BenchScene::paper_o1();
    let mut rows = Vec::new();
    for &n in &plan.contacts {
        for &g in &plan.grids {
            rows.extend(bench_case(&scene, n, g, Sampling::NarrowBand, VarianceMode::Exact, plan));
            if plan.approx_variance {
                rows.extend(bench_case(&scene, n, g, Sampling::NarrowBand, VarianceMode::Local, plan));
            }
            if plan.dense {
                rows.extend(bench_case(&scene, n, g, Sampling::Dense, VarianceMode::Exact, plan));
            }
        }
    }
    rows
}
