//! The approximate (local) vertex variance against the exact one on the same mesh.

use teleop_shape::{
    GpSurface, GridSpec, Sampling, VarianceMode,
    bench::BenchScene,
    mc::McWorkspace,
    reconstruct,
    variance::{self, LOCAL_CONTACTS, LocalParams},
};

#[test]
fn local_variance_is_an_upper_bound_within_two_percent_up_to_1000_contacts() {
    let scene = BenchScene::paper_o1();
    let grid = GridSpec::new(scene.bounds, 48).expect("grid");
    for (n, seed) in [(300, 7u64), (400, 5), (1000, 3)] {
        assert!(n > LocalParams::default().subset_size(), "the case must exercise the approximation");
        let mut gp = GpSurface::new(scene.gp_config(), scene.prior).expect("gp");
        let report = gp.add_batch(&scene.contacts(n, seed));
        assert_eq!(report.added, n);
        let mut ws = McWorkspace::default();
        let rec = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Skip, &mut ws);
        assert!(rec.mesh.vertices.len() > 1000);
        // The approximation itself, whether or not the mode would pick it at this N.
        let approx = variance::local_variance(&gp, &rec.mesh.vertices, &LocalParams::default());
        let exact = gp.variance_at(&rec.mesh.vertices);
        let err = variance::max_relative_error(&approx, &exact);
        assert!(err <= 0.02, "N = {n}: largest relative error {err}");
        assert!(err > 0.0, "N = {n}: the approximation was not exercised");
        // Conditioning on fewer contacts never lowers the variance (up to rounding).
        for (a, e) in approx.iter().zip(&exact) {
            assert!(*a >= e - 1e-9 * (1.0 + e), "{a} < {e}");
        }
        // And it is not the trivial bound: near the contacts the variance is small.
        let lowest = approx.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(lowest < 1e-3, "lowest variance {lowest}");
    }
}

#[test]
fn local_mode_is_exact_where_the_approximation_would_not_be_cheaper() {
    // 300 contacts at 48³: the subset is most of the contacts, so the mode computes exactly.
    let scene = BenchScene::paper_o1();
    let grid = GridSpec::new(scene.bounds, 48).expect("grid");
    let mut gp = GpSurface::new(scene.gp_config(), scene.prior).expect("gp");
    gp.add_batch(&scene.contacts(300, 7));
    let mut ws = McWorkspace::default();
    let local = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Local, &mut ws);
    assert_eq!(local.mesh.variance, gp.variance_at(&local.mesh.vertices));
    // At 1000 it approximates (differs from exact, within the bound).
    let mut gp = GpSurface::new(scene.gp_config(), scene.prior).expect("gp");
    gp.add_batch(&scene.contacts(1000, 3));
    let local = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Local, &mut ws);
    let exact = gp.variance_at(&local.mesh.vertices);
    let err = variance::max_relative_error(&local.mesh.variance, &exact);
    assert!(err > 0.0 && err <= 0.02, "{err}");
}

#[test]
fn local_variance_equals_exact_for_few_contacts() {
    let scene = BenchScene::paper_o1();
    let grid = GridSpec::new(scene.bounds, 32).expect("grid");
    let mut gp = GpSurface::new(scene.gp_config(), scene.prior).expect("gp");
    gp.add_batch(&scene.contacts(LOCAL_CONTACTS / 2, 3));
    let mut ws = McWorkspace::default();
    let local = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Local, &mut ws);
    let exact = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Exact, &mut ws);
    assert_eq!(local.mesh.variance, exact.mesh.variance);
}
