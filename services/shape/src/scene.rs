//! The paper's test object for benchmarks and accuracy checks: a box resting on a table,
//! seeded contacts on the faces a hand can touch, and the Chamfer distance of a mesh to it.
//!
//! Chamfer distance here is the mean of both directions: from points sampled uniformly (by
//! area) on the mesh to the box's touchable surface, and from points sampled uniformly on that
//! surface to the mesh (exact point–triangle distances). The touchable surface is the box
//! without its bottom face, which rests on the table. The mesh is first clipped to the half
//! space above the table plane (triangles whose centroid lies below it are dropped): what
//! the GP puts under the table is never seen or touched, and no contact constrains it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mesh::Mesh;

/// An axis-aligned box standing on the plane z = `center.z − half.z`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxObject {
    pub center_m: [f64; 3],
    pub half_extent_m: [f64; 3],
}

impl BoxObject {
    /// The paper's box lying on its lateral face (O1): 15.5 × 5.5 cm footprint, 8.25 cm
    /// tall, its footprint centred on `footprint_center` on the table plane z = `table_z`.
    #[must_use]
    pub fn paper_o1(footprint_center_xy: [f64; 2], table_z: f64) -> Self {
        let half = [0.155 / 2.0, 0.055 / 2.0, 0.0825 / 2.0];
        Self { center_m: [footprint_center_xy[0], footprint_center_xy[1], table_z + half[2]], half_extent_m: half }
    }

    #[must_use]
    pub fn table_z(&self) -> f64 {
        self.center_m[2] - self.half_extent_m[2]
    }

    /// The five touchable faces as (origin, edge u, edge v).
    fn faces(&self) -> [([f64; 3], [f64; 3], [f64; 3]); 5] {
        let c = self.center_m;
        let h = self.half_extent_m;
        let lo = [c[0] - h[0], c[1] - h[1], c[2] - h[2]];
        let (sx, sy, sz) = (2.0 * h[0], 2.0 * h[1], 2.0 * h[2]);
        [
            ([lo[0], lo[1], lo[2] + sz], [sx, 0.0, 0.0], [0.0, sy, 0.0]), // top
            ([lo[0], lo[1], lo[2]], [sx, 0.0, 0.0], [0.0, 0.0, sz]),      // −y
            ([lo[0], lo[1] + sy, lo[2]], [sx, 0.0, 0.0], [0.0, 0.0, sz]), // +y
            ([lo[0], lo[1], lo[2]], [0.0, sy, 0.0], [0.0, 0.0, sz]),      // −x
            ([lo[0] + sx, lo[1], lo[2]], [0.0, sy, 0.0], [0.0, 0.0, sz]), // +x
        ]
    }

    /// `n` points uniformly distributed (by area) over the touchable faces, seeded.
    #[must_use]
    pub fn sample_touchable(&self, n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let faces = self.faces();
        let areas: Vec<f64> = faces.iter().map(|(_, u, v)| crate::kernel::norm(*u) * crate::kernel::norm(*v)).collect();
        let total: f64 = areas.iter().sum();
        (0..n)
            .map(|_| {
                let mut pick = rng.random::<f64>() * total;
                let mut f = 0;
                while f + 1 < faces.len() && pick >= areas[f] {
                    pick -= areas[f];
                    f += 1;
                }
                let (o, u, v) = faces[f];
                let (a, b) = (rng.random::<f64>(), rng.random::<f64>());
                [0, 1, 2].map(|i| o[i] + a * u[i] + b * v[i])
            })
            .collect()
    }

    /// Distance from `p` to the touchable surface.
    #[must_use]
    pub fn distance_to_touchable(&self, p: [f64; 3]) -> f64 {
        self.faces()
            .iter()
            .map(|(o, u, v)| {
                let uu = crate::kernel::norm(*u);
                let vv = crate::kernel::norm(*v);
                let d = crate::kernel::sub(p, *o);
                let a = (dot(d, *u) / (uu * uu)).clamp(0.0, 1.0);
                let b = (dot(d, *v) / (vv * vv)).clamp(0.0, 1.0);
                let q = [0, 1, 2].map(|i| o[i] + a * u[i] + b * v[i]);
                crate::kernel::distance(p, q)
            })
            .fold(f64::INFINITY, f64::min)
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Both directions of the Chamfer distance and their mean (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chamfer {
    pub mesh_to_truth_m: f64,
    pub truth_to_mesh_m: f64,
}

impl Chamfer {
    #[must_use]
    pub fn mean_m(&self) -> f64 {
        0.5 * (self.mesh_to_truth_m + self.truth_to_mesh_m)
    }
}

/// Chamfer distance between `mesh` (clipped above the table) and the touchable surface.
#[must_use]
pub fn chamfer_to_box(mesh: &Mesh, object: &BoxObject, samples: usize, seed: u64) -> Chamfer {
    let table = object.table_z();
    let tris: Vec<[[f64; 3]; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| mesh.vertices[i as usize]))
        .filter(|t| (t[0][2] + t[1][2] + t[2][2]) / 3.0 >= table)
        .collect();
    if tris.is_empty() {
        return Chamfer { mesh_to_truth_m: f64::INFINITY, truth_to_mesh_m: f64::INFINITY };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Mesh → truth: area-weighted samples on the clipped mesh.
    let areas: Vec<f64> =
        tris.iter().map(|t| 0.5 * crate::kernel::norm(cross(sub(t[1], t[0]), sub(t[2], t[0])))).collect();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a;
        cumulative.push(acc);
    }
    let mut m2t = 0.0;
    for _ in 0..samples {
        let pick = rng.random::<f64>() * acc;
        let t = tris[cumulative.partition_point(|c| *c < pick).min(tris.len() - 1)];
        let (mut a, mut b) = (rng.random::<f64>(), rng.random::<f64>());
        if a + b > 1.0 {
            a = 1.0 - a;
            b = 1.0 - b;
        }
        let p = [0, 1, 2].map(|i| t[0][i] + a * (t[1][i] - t[0][i]) + b * (t[2][i] - t[0][i]));
        m2t += object.distance_to_touchable(p);
    }
    // Truth → mesh.
    let index = TriangleIndex::new(&tris, 0.01);
    let truth = object.sample_touchable(samples, seed ^ 0x5eed);
    let t2m: f64 = truth.iter().map(|p| index.distance(*p)).sum();
    #[allow(clippy::cast_precision_loss)]
    let n = samples as f64;
    Chamfer { mesh_to_truth_m: m2t / n, truth_to_mesh_m: t2m / n }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// Exact distance from a point to a triangle (Ericson's region tests).
#[must_use]
pub fn point_triangle_distance(p: [f64; 3], t: &[[f64; 3]; 3]) -> f64 {
    let [a, b, c] = *t;
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return crate::kernel::distance(p, a);
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return crate::kernel::distance(p, b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return crate::kernel::distance(p, [0, 1, 2].map(|i| a[i] + v * ab[i]));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return crate::kernel::distance(p, c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return crate::kernel::distance(p, [0, 1, 2].map(|i| a[i] + w * ac[i]));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return crate::kernel::distance(p, [0, 1, 2].map(|i| b[i] + w * (c[i] - b[i])));
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    crate::kernel::distance(p, [0, 1, 2].map(|i| a[i] + ab[i] * v + ac[i] * w))
}

/// Uniform bins of triangles by bounding box, searched in growing shells.
struct TriangleIndex<'a> {
    tris: &'a [[[f64; 3]; 3]],
    origin: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    bins: Vec<Vec<u32>>,
}

impl<'a> TriangleIndex<'a> {
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
    fn new(tris: &'a [[[f64; 3]; 3]], cell: f64) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for t in tris {
            for v in t {
                for a in 0..3 {
                    lo[a] = lo[a].min(v[a]);
                    hi[a] = hi[a].max(v[a]);
                }
            }
        }
        let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / cell).floor() as usize + 1).min(512));
        let mut bins = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        let bin_of = |x: f64, a: usize| (((x - lo[a]) / cell).floor().max(0.0) as usize).min(dims[a] - 1);
        for (n, t) in tris.iter().enumerate() {
            let b0 = [0, 1, 2].map(|a| bin_of(t.iter().map(|v| v[a]).fold(f64::INFINITY, f64::min), a));
            let b1 = [0, 1, 2].map(|a| bin_of(t.iter().map(|v| v[a]).fold(f64::NEG_INFINITY, f64::max), a));
            for k in b0[2]..=b1[2] {
                for j in b0[1]..=b1[1] {
                    for i in b0[0]..=b1[0] {
                        bins[i + dims[0] * (j + dims[1] * k)].push(n as u32);
                    }
                }
            }
        }
        Self { tris, origin: lo, cell, dims, bins }
    }

    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_possible_wrap,
        clippy::cast_precision_loss
    )]
    fn distance(&self, p: [f64; 3]) -> f64 {
        let centre = [0, 1, 2].map(|a| ((p[a] - self.origin[a]) / self.cell).floor() as i64);
        let max_shell = self.dims.iter().max().copied().unwrap_or(1) as i64 + 1;
        let mut best = f64::INFINITY;
        for shell in 0..=max_shell {
            // Everything outside shells < `shell` is at least (shell − 1)·cell away.
            if best <= (shell as f64 - 1.0).max(0.0) * self.cell {
                break;
            }
            for k in centre[2] - shell..=centre[2] + shell {
                for j in centre[1] - shell..=centre[1] + shell {
                    for i in centre[0] - shell..=centre[0] + shell {
                        let on_shell = (i - centre[0]).abs() == shell
                            || (j - centre[1]).abs() == shell
                            || (k - centre[2]).abs() == shell;
                        if !on_shell || i < 0 || j < 0 || k < 0 {
                            continue;
                        }
                        let (i, j, k) = (i as usize, j as usize, k as usize);
                        if i >= self.dims[0] || j >= self.dims[1] || k >= self.dims[2] {
                            continue;
                        }
                        for &t in &self.bins[i + self.dims[0] * (j + self.dims[1] * k)] {
                            best = best.min(point_triangle_distance(p, &self.tris[t as usize]));
                        }
                    }
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_lie_on_the_touchable_faces() {
        let b = BoxObject::paper_o1([0.0, 0.0], 0.0);
        for p in b.sample_touchable(500, 3) {
            assert!(b.distance_to_touchable(p) < 1e-12);
            assert!(p[2] >= -1e-12 && p[2] <= 0.0825 + 1e-12);
        }
        assert!((b.distance_to_touchable([0.0, 0.0, 0.2]) - (0.2 - 0.0825)).abs() < 1e-12);
    }

    #[test]
    fn point_triangle_distance_regions() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!((point_triangle_distance([0.2, 0.2, 0.5], &t) - 0.5).abs() < 1e-12);
        assert!((point_triangle_distance([-1.0, 0.0, 0.0], &t) - 1.0).abs() < 1e-12);
        assert!((point_triangle_distance([1.0, 1.0, 0.0], &t) - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((point_triangle_distance([0.5, -2.0, 0.0], &t) - 2.0).abs() < 1e-12);
    }
}
