//! Triangle meshes built here: the GP prior's hemisphere (for the synthetic scene) and test
//! and benchmark meshes of a chosen size. Nothing here is the GP itself.

/// An indexed triangle mesh in the wire's layout.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    pub vertices: Vec<f32>,
    pub normals: Vec<f32>,
    pub indices: Vec<u32>,
}

impl TriMesh {
    #[must_use]
    pub fn vertex_count(&self) -> usize {
        self.vertices.len() / 3
    }
    #[must_use]
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }
}

/// A latitude-longitude grid whose `rings` × `segments` quads cover polar angle
/// 0..`theta_max`; about `triangles` triangles (2 per quad, 1 per quad at the pole).
fn lat_long(triangles: usize, center: [f32; 3], radius: f32, theta_max: f32) -> TriMesh {
    // 2·rings·segments ≈ triangles with segments ≈ 2·rings keeps the quads near square.
    let rings = ((triangles as f32 / 4.0).sqrt().round() as usize).max(2);
    let segments = (triangles / (2 * rings)).max(3);
    let mut m = TriMesh::default();
    for i in 0..=rings {
        let theta = theta_max * i as f32 / rings as f32;
        for j in 0..=segments {
            let phi = std::f32::consts::TAU * j as f32 / segments as f32;
            let n = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
            m.vertices.extend([center[0] + radius * n[0], center[1] + radius * n[1], center[2] + radius * n[2]]);
            m.normals.extend(n);
        }
    }
    let row = segments as u32 + 1;
    for i in 0..rings as u32 {
        for j in 0..segments as u32 {
            let a = i * row + j;
            let b = a + row;
            // Counter-clockwise seen from outside (normals point away from the centre).
            m.indices.extend([a, b, a + 1]);
            m.indices.extend([a + 1, b, b + 1]);
        }
    }
    m
}

/// Upper hemisphere (z ≥ centre) of about `triangles` triangles: how the GP prior looks.
#[must_use]
pub fn hemisphere(triangles: usize, center: [f32; 3], radius: f32) -> TriMesh {
    lat_long(triangles, center, radius, std::f32::consts::FRAC_PI_2)
}

/// Closed sphere of about `triangles` triangles.
#[must_use]
pub fn sphere(triangles: usize, center: [f32; 3], radius: f32) -> TriMesh {
    lat_long(triangles, center, radius, std::f32::consts::PI)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_close_to_the_request() {
        for n in [1_000, 5_000, 20_000] {
            let m = sphere(n, [0.0; 3], 1.0);
            let t = m.triangle_count();
            assert!(t.abs_diff(n) * 10 < n, "{t} for {n}");
            assert!(m.indices.iter().all(|&i| (i as usize) < m.vertex_count()));
        }
        let h = hemisphere(500, [0.0, 0.0, 0.2], 0.1);
        assert!(h.vertices.chunks(3).all(|v| v[2] >= 0.2 - 1e-6));
    }
}
