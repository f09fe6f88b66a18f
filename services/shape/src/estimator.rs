//! The whole update: contacts → GP → sampled mean → marching cubes → normals and variance.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{
    error::ShapeError,
    eval::FieldEvaluator,
    gp::{AddReport, GpConfig, GpSurface},
    grid::GridSpec,
    mc::{self, McWorkspace},
    mesh::Mesh,
    narrowband::{self, SamplingStats},
    prior::SpherePrior,
    variance::{self, VarianceMode},
};

/// How the mean is sampled on the grid. Both give the same mesh; dense exists as the
/// reference the narrow band is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    #[default]
    NarrowBand,
    Dense,
}

/// Wall time of each stage of an update (ms), in the wire order solve, grid, mesh, variance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    /// Factor extension and weights (accumulated over the adds since the last update).
    pub solve_ms: f64,
    /// Sampling the mean (block bounds + evaluations).
    pub grid_ms: f64,
    /// Marching cubes and normals.
    pub mesh_ms: f64,
    pub variance_ms: f64,
}

impl StageTimes {
    #[must_use]
    pub fn total_ms(&self) -> f64 {
        self.solve_ms + self.grid_ms + self.mesh_ms + self.variance_ms
    }

    #[must_use]
    pub fn as_array(&self) -> [f64; 4] {
        [self.solve_ms, self.grid_ms, self.mesh_ms, self.variance_ms]
    }
}

/// One mesh of the estimate.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    pub mesh: Mesh,
    /// No contact yet: the mesh is the prior's sphere clipped to the bounds.
    pub is_prior: bool,
    pub contact_count: usize,
    pub gp_revision: u64,
    pub times: StageTimes,
    pub sampling: SamplingStats,
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Builds the mesh of the current posterior of `gp` on `grid`.
pub fn reconstruct(
    gp: &GpSurface,
    grid: &GridSpec,
    sampling: Sampling,
    variance_mode: VarianceMode,
    ws: &mut McWorkspace,
) -> Reconstruction {
    let t0 = Instant::now();
    let ev = FieldEvaluator::new(gp);
    let field = match sampling {
        Sampling::NarrowBand => narrowband::sample_narrow_band(&ev, grid),
        Sampling::Dense => narrowband::sample_dense(&ev, grid),
    };
    let grid_ms = ms_since(t0);
    let t1 = Instant::now();
    let level_set = mc::extract(grid, &field, ws);
    let mut mesh = Mesh { vertices: level_set.vertices, triangles: level_set.triangles, ..Mesh::default() };
    mesh.normals = vertex_normals(&ev, &mesh);
    let mesh_ms = ms_since(t1);
    let t2 = Instant::now();
    mesh.variance = variance::vertex_variance(gp, &mesh.vertices, variance_mode);
    let variance_ms = ms_since(t2);
    Reconstruction {
        mesh,
        is_prior: gp.is_empty(),
        contact_count: gp.len(),
        gp_revision: gp.revision(),
        times: StageTimes { solve_ms: 0.0, grid_ms, mesh_ms, variance_ms },
        sampling: field.stats,
    }
}

/// Unit ∇μ at each vertex (outward); where the gradient vanishes, the mean of the adjacent
/// face normals.
fn vertex_normals(ev: &FieldEvaluator, mesh: &Mesh) -> Vec<[f64; 3]> {
    let mut grads = vec![[0.0; 3]; mesh.vertices.len()];
    grads.par_chunks_mut(128).zip(mesh.vertices.par_chunks(128)).for_each(|(g, v)| ev.gradients(v, g));
    let mut fallback: Option<Vec<[f64; 3]>> = None;
    for (i, g) in grads.iter_mut().enumerate() {
        let n = crate::kernel::norm(*g);
        if n > 1e-12 {
            *g = g.map(|x| x / n);
        } else {
            let faces = fallback.get_or_insert_with(|| face_normal_sums(mesh));
            let f = faces[i];
            let fnorm = crate::kernel::norm(f);
            *g = if fnorm > 0.0 { f.map(|x| x / fnorm) } else { [0.0, 0.0, 1.0] };
        }
    }
    grads
}

fn face_normal_sums(mesh: &Mesh) -> Vec<[f64; 3]> {
    let mut sums = vec![[0.0; 3]; mesh.vertices.len()];
    for t in 0..mesh.triangles.len() {
        let n = mesh.face_normal(t);
        for &v in &mesh.triangles[t] {
            for a in 0..3 {
                sums[v as usize][a] += n[a];
            }
        }
    }
    sums
}

/// A GP surface with its grid and reusable buffers: what the service and the CLI drive.
#[derive(Debug)]
pub struct ShapeEstimator {
    gp: GpSurface,
    grid: GridSpec,
    sampling: Sampling,
    variance_mode: VarianceMode,
    ws: McWorkspace,
    solve_ms_since_update: f64,
}

impl ShapeEstimator {
    pub fn new(config: GpConfig, prior: SpherePrior, grid: GridSpec) -> Result<Self, ShapeError> {
        Ok(Self {
            gp: GpSurface::new(config, prior)?,
            grid,
            sampling: Sampling::NarrowBand,
            variance_mode: VarianceMode::Exact,
            ws: McWorkspace::default(),
            solve_ms_since_update: 0.0,
        })
    }

    #[must_use]
    pub fn with_sampling(mut self, sampling: Sampling) -> Self {
        self.sampling = sampling;
        self
    }

    #[must_use]
    pub fn with_variance_mode(mut self, mode: VarianceMode) -> Self {
        self.variance_mode = mode;
        self
    }

    #[must_use]
    pub fn gp(&self) -> &GpSurface {
        &self.gp
    }

    #[must_use]
    pub fn grid(&self) -> &GridSpec {
        &self.grid
    }

    /// Offers contacts to the GP (timed into the next update's solve stage).
    pub fn add_contacts(&mut self, points: &[[f64; 3]]) -> AddReport {
        let t = Instant::now();
        let report = self.gp.add_batch(points);
        self.solve_ms_since_update += ms_since(t);
        report
    }

    pub fn reset(&mut self) {
        self.gp.reset();
        self.solve_ms_since_update = 0.0;
    }

    pub fn set_prior(&mut self, prior: SpherePrior) {
        let t = Instant::now();
        self.gp.set_prior(prior);
        self.solve_ms_since_update += ms_since(t);
    }

    /// The mesh of the current posterior.
    pub fn update(&mut self) -> Reconstruction {
        let mut rec = reconstruct(&self.gp, &self.grid, self.sampling, self.variance_mode, &mut self.ws);
        rec.times.solve_ms = std::mem::take(&mut self.solve_ms_since_update);
        rec
    }
}
