//! The output mesh and its topology checks.

use std::collections::HashMap;

/// Indexed triangle mesh with per-vertex outward normal and posterior variance.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<[f64; 3]>,
    /// Counter-clockwise seen from outside (right-hand normal points to μ > 0).
    pub triangles: Vec<[u32; 3]>,
    pub normals: Vec<[f64; 3]>,
    pub variance: Vec<f64>,
}

/// How often each undirected edge is used, and whether each directed edge appears once.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Topology {
    pub edges: usize,
    /// Edges used by exactly one triangle: the mesh's boundary.
    pub boundary_edges: usize,
    /// Edges used by more than two triangles.
    pub non_manifold_edges: usize,
    /// Interior edges walked in the same direction by both triangles (inconsistent winding).
    pub misoriented_edges: usize,
}

impl Topology {
    /// Closed: every edge used by exactly two triangles, in opposite directions.
    #[must_use]
    pub fn is_watertight(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0 && self.misoriented_edges == 0
    }
}

impl Mesh {
    #[must_use]
    pub fn topology(&self) -> Topology {
        topology(&self.triangles)
    }

    /// Right-hand normal of a triangle (not normalised; length = 2 × area).
    #[must_use]
    pub fn face_normal(&self, t: usize) -> [f64; 3] {
        let [a, b, c] = self.triangles[t].map(|i| self.vertices[i as usize]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
    }

    #[must_use]
    pub fn area_m2(&self) -> f64 {
        (0..self.triangles.len()).map(|t| 0.5 * crate::kernel::norm(self.face_normal(t))).sum()
    }
}

#[must_use]
pub fn topology(triangles: &[[u32; 3]]) -> Topology {
    // (low, high) → (uses, uses walked low → high)
    let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(triangles.len() * 2);
    for t in triangles {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            let key = (a.min(b), a.max(b));
            let entry = edges.entry(key).or_insert((0, 0));
            entry.0 += 1;
            if a < b {
                entry.1 += 1;
            }
        }
    }
    let mut topo = Topology { edges: edges.len(), ..Topology::default() };
    for (uses, forward) in edges.values() {
        match uses {
            1 => topo.boundary_edges += 1,
            2 => {
                if *forward != 1 {
                    topo.misoriented_edges += 1;
                }
            }
            _ => topo.non_manifold_edges += 1,
        }
    }
    topo
}
