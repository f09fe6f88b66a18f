//! The GP and the surface extraction against direct, dense implementations.

use faer::{Mat, linalg::solvers::Solve};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_shape::{
    Bounds3, CapPolicy, GpConfig, GpSurface, GridSpec, Sampling, SpherePrior, VarianceMode,
    eval::FieldEvaluator,
    mc::{self, McWorkspace},
    narrowband, reconstruct,
    scene::BoxObject,
};

fn config(r: f64, noise: f64) -> GpConfig {
    GpConfig { kernel_radius_m: r, noise_var: noise, jitter: 0.0, merge_spacing_m: 0.0, ..GpConfig::default() }
}

fn k(r_m: f64, d: f64) -> f64 {
    let s = (d / r_m).min(1.0);
    2.0 * s * s * s - 3.0 * s * s + 1.0
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Equations (1) and (2) by the book: build K + σ²I, solve with a full LU.
fn dense_posterior(x: &[[f64; 3]], prior: &SpherePrior, r: f64, noise: f64, at: &[[f64; 3]]) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let kxx = Mat::<f64>::from_fn(n, n, |i, j| k(r, dist(x[i], x[j])) + if i == j { noise } else { 0.0 });
    let lu = kxx.partial_piv_lu();
    let resid = Mat::<f64>::from_fn(n, 1, |i, _| 0.0 - prior.value(x[i]));
    let w = lu.solve(&resid);
    let ks = Mat::<f64>::from_fn(n, at.len(), |i, j| k(r, dist(x[i], at[j])));
    let sol = lu.solve(&ks);
    let mean =
        (0..at.len()).map(|j| prior.value(at[j]) + (0..n).map(|i| ks[(i, j)] * w[(i, 0)]).sum::<f64>()).collect();
    let var = (0..at.len()).map(|j| 1.0 - (0..n).map(|i| ks[(i, j)] * sol[(i, j)]).sum::<f64>()).collect();
    (mean, var)
}

fn random_points(rng: &mut ChaCha8Rng, n: usize, lo: [f64; 3], hi: [f64; 3]) -> Vec<[f64; 3]> {
    (0..n).map(|_| [0, 1, 2].map(|a| lo[a] + rng.random::<f64>() * (hi[a] - lo[a]))).collect()
}

#[test]
fn posterior_matches_equations_1_and_2() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let prior = SpherePrior::new([0.01, -0.02, 0.0], 0.1).expect("prior");
    for (n, noise) in [(1, 1e-4), (5, 1e-2), (40, 1e-4), (120, 1e-3)] {
        let contacts = random_points(&mut rng, n, [-0.08, -0.08, 0.0], [0.08, 0.08, 0.1]);
        let at = random_points(&mut rng, 30, [-0.15, -0.15, -0.05], [0.15, 0.15, 0.15]);
        let r = 0.45;
        let mut gp = GpSurface::new(config(r, noise), prior).expect("gp");
        let report = gp.add_batch(&contacts);
        assert_eq!(report.added, n);
        let (mean, var) = dense_posterior(&contacts, &prior, r, noise, &at);
        let ev = FieldEvaluator::new(&gp);
        let got_var = gp.variance_at(&at);
        for (j, p) in at.iter().enumerate() {
            assert!((gp.mean(*p) - mean[j]).abs() < 1e-9, "n {n}: mean {} vs {}", gp.mean(*p), mean[j]);
            assert!((ev.value(*p) - mean[j]).abs() < 1e-9, "n {n}: fast mean {} vs {}", ev.value(*p), mean[j]);
            assert!((got_var[j] - var[j].max(0.0)).abs() < 1e-9, "n {n}: var {} vs {}", got_var[j], var[j]);
        }
    }
}

#[test]
fn incremental_adds_and_removals_equal_a_fresh_fit() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let prior = SpherePrior::new([0.0, 0.0, 0.0], 0.12).expect("prior");
    let contacts = random_points(&mut rng, 90, [-0.08, -0.03, 0.0], [0.08, 0.03, 0.08]);
    let at = random_points(&mut rng, 20, [-0.15, -0.15, 0.0], [0.15, 0.15, 0.2]);
    let mut inc = GpSurface::new(config(0.41, 1e-4), prior).expect("gp");
    // One by one, then in uneven batches (both go through the bordered extension).
    for p in &contacts[..30] {
        inc.add(*p).expect("adds");
    }
    inc.add_batch(&contacts[30..37]);
    inc.add_batch(&contacts[37..90]);
    // Remove a few from the front, middle and end.
    let mut kept: Vec<[f64; 3]> = contacts.clone();
    for idx in [0usize, 40, 87, 10] {
        inc.remove(idx).expect("removes");
        kept.remove(idx);
    }
    let mut fresh = GpSurface::new(config(0.41, 1e-4), prior).expect("gp");
    fresh.add_batch(&kept);
    assert_eq!(inc.points(), fresh.points());
    // A bulk fit (86 contacts: the blocked factorisation, in place) leaves zeros above the
    // diagonal, as the incremental one does.
    for l in [inc.factor(), fresh.factor()] {
        for j in 0..l.ncols() {
            for i in 0..j {
                assert_eq!(l[(i, j)], 0.0, "factor ({i}, {j}) above the diagonal");
            }
        }
    }
    let (va, vb) = (inc.variance_at(&at), fresh.variance_at(&at));
    for (j, p) in at.iter().enumerate() {
        assert!((inc.mean(*p) - fresh.mean(*p)).abs() < 1e-9);
        assert!((va[j] - vb[j]).abs() < 1e-9);
    }
    let (mean, _) = dense_posterior(&kept, &prior, 0.41, 1e-4, &at);
    for (j, p) in at.iter().enumerate() {
        assert!((inc.mean(*p) - mean[j]).abs() < 1e-9);
    }
    // After a reset the factor (and its packing for the variance) starts again.
    inc.reset();
    inc.add_batch(&kept[50..70]);
    let mut fresh = GpSurface::new(config(0.41, 1e-4), prior).expect("gp");
    fresh.add_batch(&kept[50..70]);
    let (va, vb) = (inc.variance_at(&at), fresh.variance_at(&at));
    let (_, var) = dense_posterior(&kept[50..70], &prior, 0.41, 1e-4, &at);
    for j in 0..at.len() {
        assert!(
            (va[j] - vb[j]).abs() < 1e-9 && (va[j] - var[j]).abs() < 1e-9,
            "point {j}: {} {} {}",
            va[j],
            vb[j],
            var[j]
        );
    }
}

#[test]
fn hygiene_merges_rejects_and_caps() {
    let prior = SpherePrior::new([0.0, 0.0, 0.0], 0.12).expect("prior");
    let cfg =
        GpConfig { merge_spacing_m: 0.005, max_contacts: 3, cap_policy: CapPolicy::RejectNew, ..GpConfig::default() };
    let mut gp = GpSurface::new(cfg, prior).expect("gp");
    let r = gp.add_batch(&[[0.0, 0.0, 0.1], [0.0, 0.0, 0.101], [f64::NAN, 0.0, 0.0], [0.0, f64::INFINITY, 0.0]]);
    assert_eq!((r.added, r.merged, r.rejected.len()), (1, 1, 2));
    // Identical contacts never reach the factor.
    for _ in 0..100 {
        gp.add_batch(&[[0.0, 0.0, 0.1]]);
    }
    assert_eq!(gp.len(), 1);
    let r = gp.add_batch(&[[0.05, 0.0, 0.1], [0.0, 0.05, 0.1], [0.0, -0.05, 0.1]]);
    assert_eq!((r.added, r.rejected.len()), (2, 1));
    assert_eq!(gp.len(), 3);

    let cfg = GpConfig { max_contacts: 3, cap_policy: CapPolicy::DropOldest, ..cfg };
    let mut gp = GpSurface::new(cfg, prior).expect("gp");
    let pts = [[0.05, 0.0, 0.1], [0.0, 0.05, 0.1], [0.0, -0.05, 0.1], [-0.05, 0.0, 0.1]];
    gp.add_batch(&pts);
    assert_eq!(gp.points(), &pts[1..]);
    let mut fresh = GpSurface::new(cfg, prior).expect("gp");
    fresh.add_batch(&pts[1..]);
    assert!((gp.mean([0.0, 0.0, 0.0]) - fresh.mean([0.0, 0.0, 0.0])).abs() < 1e-12);

    // With σ² = 0 and only jitter, near-duplicates beyond the merge spacing still factor.
    let cfg = GpConfig { noise_var: 0.0, jitter: 1e-10, merge_spacing_m: 1e-4, ..GpConfig::default() };
    let mut gp = GpSurface::new(cfg, prior).expect("gp");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let base = random_points(&mut rng, 50, [-0.05, -0.05, 0.0], [0.05, 0.05, 0.05]);
    let near: Vec<[f64; 3]> = base.iter().map(|p| [p[0] + 2e-4, p[1], p[2]]).collect();
    gp.add_batch(&base);
    let r = gp.add_batch(&near);
    assert!(r.added + r.rejected.len() == 50);
    assert!(gp.alpha().iter().all(|a| a.is_finite()));
    assert!(gp.mean([0.0, 0.0, 0.2]).is_finite());
}

#[test]
fn bad_parameters_are_errors() {
    let prior = SpherePrior::new([0.0; 3], 0.1).expect("prior");
    assert!(GpSurface::new(GpConfig { kernel_radius_m: 0.0, ..GpConfig::default() }, prior).is_err());
    assert!(GpSurface::new(GpConfig { kernel_radius_m: -1.0, ..GpConfig::default() }, prior).is_err());
    assert!(GpSurface::new(GpConfig { noise_var: f64::NAN, ..GpConfig::default() }, prior).is_err());
    assert!(GpSurface::new(GpConfig { noise_var: -1e-3, ..GpConfig::default() }, prior).is_err());
    assert!(SpherePrior::new([0.0; 3], 0.0).is_err());
    assert!(SpherePrior::new([f64::NAN, 0.0, 0.0], 0.1).is_err());
    let zero = Bounds3::new([0.0, 0.0, 0.0], [1.0, 0.0, 1.0]);
    assert!(zero.is_err());
    let b = Bounds3::new([0.0; 3], [1.0; 3]).expect("bounds");
    assert!(GridSpec::new(b, 1).is_err());
    assert!(GridSpec::new(b, 0).is_err());
    assert!(GridSpec::new(b, 2).is_ok());
}

fn mesh_pair(gp: &GpSurface, grid: &GridSpec) -> (teleop_shape::Reconstruction, teleop_shape::Reconstruction) {
    let mut ws = McWorkspace::default();
    let narrow = reconstruct(gp, grid, Sampling::NarrowBand, VarianceMode::Skip, &mut ws);
    let dense = reconstruct(gp, grid, Sampling::Dense, VarianceMode::Skip, &mut ws);
    (narrow, dense)
}

#[test]
fn narrow_band_mesh_equals_dense_mesh() {
    let object = BoxObject::paper_o1([0.0, 0.0], 0.0);
    let prior = SpherePrior::new([0.0, 0.0, 0.0], 0.12).expect("prior");
    type Case = (usize, [f64; 3], [f64; 3], [usize; 3], u64);
    let cases: Vec<Case> = vec![
        (0, [-0.15, -0.15, 0.0], [0.15, 0.15, 0.2], [33, 33, 33], 1),
        (1, [-0.15, -0.15, -0.05], [0.15, 0.15, 0.15], [40, 31, 27], 2),
        (30, [-0.15, -0.15, 0.0], [0.15, 0.15, 0.2], [48, 48, 48], 3),
        (150, [-0.15, -0.15, 0.0], [0.15, 0.15, 0.2], [64, 64, 64], 4),
        (80, [-0.1, -0.1, -0.02], [0.1, 0.12, 0.12], [37, 23, 50], 5),
        (60, [-0.15, -0.15, 0.0], [0.15, 0.15, 0.2], [3, 5, 2], 6),
    ];
    let mut compared_triangles = 0;
    for (n, lo, hi, dims, seed) in cases {
        let bounds = Bounds3::new(lo, hi).expect("bounds");
        let grid = GridSpec::with_dims(bounds, dims).expect("grid");
        let cfg = GpConfig { kernel_radius_m: bounds.diagonal_m(), ..GpConfig::default() };
        let mut gp = GpSurface::new(cfg, prior).expect("gp");
        gp.add_batch(&object.sample_touchable(n, seed));
        let (narrow, dense) = mesh_pair(&gp, &grid);
        assert_eq!(narrow.mesh.vertices, dense.mesh.vertices, "case n={n} dims={dims:?}");
        assert_eq!(narrow.mesh.triangles, dense.mesh.triangles, "case n={n} dims={dims:?}");
        assert_eq!(narrow.mesh.normals, dense.mesh.normals);
        assert!(narrow.sampling.points_evaluated <= dense.sampling.points_evaluated);
        compared_triangles += dense.mesh.triangles.len();
        if dims[0] >= 48 {
            // The band must actually skip most of the grid at working resolution.
            assert!(narrow.sampling.points_evaluated * 3 < grid.len(), "{:?}", narrow.sampling);
        }
    }
    assert!(compared_triangles > 10_000);
}

#[test]
fn visiting_only_unproven_cells_keeps_the_mesh_and_evaluates_less() {
    let object = BoxObject::paper_o1([0.0, 0.0], 0.0);
    let prior = SpherePrior::new([0.0, 0.0, 0.0], 0.12).expect("prior");
    let bounds = Bounds3::new([-0.15, -0.15, 0.0], [0.15, 0.15, 0.2]).expect("bounds");
    let grid = GridSpec::new(bounds, 48).expect("grid");
    let cfg = GpConfig { kernel_radius_m: bounds.diagonal_m(), ..GpConfig::default() };
    let mut gp = GpSurface::new(cfg, prior).expect("gp");
    gp.add_batch(&object.sample_touchable(200, 11));
    let ev = FieldEvaluator::new(&gp);
    let whole = narrowband::sample_narrow_band_with(&ev, &grid, false);
    let proven = narrowband::sample_narrow_band_with(&ev, &grid, true);
    let mut ws = McWorkspace::default();
    let (a, b) = (mc::extract(&grid, &whole, &mut ws), mc::extract(&grid, &proven, &mut ws));
    assert!(a.triangles.len() > 1000);
    assert_eq!(a.vertices, b.vertices);
    assert_eq!(a.triangles, b.triangles);
    assert!(proven.stats.cells_active < whole.stats.cells_active, "{:?} / {:?}", proven.stats, whole.stats);
    assert!(proven.stats.points_evaluated < whole.stats.points_evaluated);
}

#[test]
fn narrow_band_handles_a_short_kernel_radius_and_random_contacts() {
    // R shorter than the region: the support edge crosses blocks (the "far" bound).
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let prior = SpherePrior::new([0.0, 0.0, 0.05], 0.07).expect("prior");
    let bounds = Bounds3::new([-0.12, -0.12, -0.05], [0.12, 0.12, 0.15]).expect("bounds");
    let grid = GridSpec::new(bounds, 41).expect("grid");
    for r in [0.08, 0.15] {
        let mut gp =
            GpSurface::new(GpConfig { kernel_radius_m: r, noise_var: 1e-3, ..GpConfig::default() }, prior).expect("gp");
        gp.add_batch(&random_points(&mut rng, 40, [-0.06, -0.06, 0.0], [0.06, 0.06, 0.1]));
        let (narrow, dense) = mesh_pair(&gp, &grid);
        assert!(!dense.mesh.triangles.is_empty());
        assert_eq!(narrow.mesh.vertices, dense.mesh.vertices, "R = {r}");
        assert_eq!(narrow.mesh.triangles, dense.mesh.triangles, "R = {r}");
    }
}

#[test]
fn closed_level_sets_are_watertight_with_outward_normals() {
    let prior = SpherePrior::new([0.003, -0.002, 0.001], 0.07).expect("prior");
    let bounds = Bounds3::new([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1]).expect("bounds");
    for n in [17, 32, 45] {
        let grid = GridSpec::new(bounds, n).expect("grid");
        let mut gp = GpSurface::new(GpConfig { kernel_radius_m: bounds.diagonal_m(), ..GpConfig::default() }, prior)
            .expect("gp");
        // A lumpy closed surface: contacts on an ellipsoid inside the sphere.
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let pts: Vec<[f64; 3]> = (0..60)
            .map(|_| {
                let (u, v): (f64, f64) = (rng.random::<f64>() * std::f64::consts::TAU, rng.random::<f64>() * 2.0 - 1.0);
                let s = (1.0 - v * v).sqrt();
                [0.06 * s * u.cos(), 0.04 * s * u.sin(), 0.05 * v]
            })
            .collect();
        gp.add_batch(&pts);
        let mut ws = McWorkspace::default();
        let rec = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Exact, &mut ws);
        let mesh = &rec.mesh;
        let topo = mesh.topology();
        assert!(topo.is_watertight(), "grid {n}: {topo:?}");
        assert!(mesh.triangles.len() > 100);
        // Outward: the face normal points away from the inside (μ increases along it).
        let ev = FieldEvaluator::new(&gp);
        let mut agree = 0;
        for t in 0..mesh.triangles.len() {
            let fnorm = mesh.face_normal(t);
            let len = fnorm.iter().map(|x| x * x).sum::<f64>().sqrt();
            if len < 1e-12 {
                continue;
            }
            let c = mesh.triangles[t].map(|i| mesh.vertices[i as usize]);
            let centroid = [0, 1, 2].map(|a| (c[0][a] + c[1][a] + c[2][a]) / 3.0);
            let h = 1e-3;
            let outside = [0, 1, 2].map(|a| centroid[a] + h * fnorm[a] / len);
            let inside = [0, 1, 2].map(|a| centroid[a] - h * fnorm[a] / len);
            if ev.value(outside) > ev.value(inside) {
                agree += 1;
            }
            let vn = mesh.normals[mesh.triangles[t][0] as usize];
            assert!(vn.iter().zip(&fnorm).map(|(a, b)| a * b).sum::<f64>() > -0.5 * len);
        }
        assert!(agree * 100 >= mesh.triangles.len() * 99, "grid {n}: {agree}/{}", mesh.triangles.len());
        // Variance: low near contacts, finite, in [0, 1].
        assert!(mesh.variance.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}

#[test]
fn prior_alone_is_the_hemisphere() {
    let prior = SpherePrior::new([0.0, 0.0, 0.0], 0.12).expect("prior");
    let bounds = Bounds3::new([-0.15, -0.15, 0.0], [0.15, 0.15, 0.2]).expect("bounds");
    let grid = GridSpec::new(bounds, 40).expect("grid");
    let gp = GpSurface::new(GpConfig::default(), prior).expect("gp");
    let mut ws = McWorkspace::default();
    let rec = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Exact, &mut ws);
    assert!(rec.is_prior);
    assert!(!rec.mesh.triangles.is_empty());
    for v in &rec.mesh.vertices {
        let r = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((r - 0.12).abs() < 2e-3, "{v:?}");
        assert!(v[2] >= 0.0);
    }
    assert!(rec.mesh.variance.iter().all(|v| *v == 1.0));
    // Open only along the table: boundary edges all lie on z = 0.
    let topo = rec.mesh.topology();
    assert!(topo.boundary_edges > 0 && topo.non_manifold_edges == 0 && topo.misoriented_edges == 0);
    let area = rec.mesh.area_m2();
    let hemisphere = 2.0 * std::f64::consts::PI * 0.12 * 0.12;
    assert!((area - hemisphere).abs() < 0.02 * hemisphere, "{area} vs {hemisphere}");
}
