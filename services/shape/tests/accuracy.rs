//! Accuracy on the paper's box O1 (15.5 × 5.5 cm footprint, 8.25 cm tall) at 64³ over a
//! 30 × 30 × 20 cm region above the table, contacts on the five touchable faces. Chamfer
//! distance as defined in `teleop_shape::scene` (mean of both directions, mesh clipped to
//! the half space above the table).

use teleop_shape::{
    GpSurface, GridSpec, Sampling, VarianceMode, bench::BenchScene, mc::McWorkspace, reconstruct, scene::chamfer_to_box,
};

fn chamfer_mm(n: usize, seed: u64) -> f64 {
    let scene = BenchScene::paper_o1();
    let grid = GridSpec::new(scene.bounds, 64).expect("grid");
    let mut gp = GpSurface::new(scene.gp_config(), scene.prior).expect("gp");
    let report = gp.add_batch(&scene.contacts(n, seed));
    assert_eq!(report.added, n);
    let mut ws = McWorkspace::default();
    let rec = reconstruct(&gp, &grid, Sampling::NarrowBand, VarianceMode::Skip, &mut ws);
    let c = chamfer_to_box(&rec.mesh, &scene.object, 20_000, seed);
    eprintln!(
        "N = {n}, seed {seed}: chamfer {:.2} mm (mesh→box {:.2}, box→mesh {:.2}), {} vertices",
        1e3 * c.mean_m(),
        1e3 * c.mesh_to_truth_m,
        1e3 * c.truth_to_mesh_m,
        rec.mesh.vertices.len()
    );
    1e3 * c.mean_m()
}

#[test]
fn box_o1_chamfer_within_3_mm_at_100_and_2_5_mm_at_200_contacts() {
    for seed in [1, 2, 3] {
        let c100 = chamfer_mm(100, seed);
        assert!(c100 <= 3.0, "100 contacts, seed {seed}: {c100:.2} mm");
        let c200 = chamfer_mm(200, seed);
        assert!(c200 <= 2.5, "200 contacts, seed {seed}: {c200:.2} mm");
    }
}

#[test]
fn more_contacts_do_not_make_it_worse() {
    let few = chamfer_mm(20, 4);
    let many = chamfer_mm(400, 4);
    assert!(many < few, "{many:.2} mm with 400 vs {few:.2} mm with 20");
}
