//! PLY writer (ASCII): vertex x, y, z, normal, `variance` and its colour; triangle faces.

use std::io::Write;

use crate::{mesh::Mesh, variance::ColourMap};

/// Writes `mesh` as ASCII PLY.
pub fn write_ply<W: Write>(out: &mut W, mesh: &Mesh, colours: &ColourMap) -> std::io::Result<()> {
    writeln!(out, "ply")?;
    writeln!(out, "format ascii 1.0")?;
    writeln!(out, "comment GP implicit surface; variance of the normalised kernel (k(0) = 1)")?;
    writeln!(out, "element vertex {}", mesh.vertices.len())?;
    for p in ["x", "y", "z", "nx", "ny", "nz", "variance"] {
        writeln!(out, "property float {p}")?;
    }
    for p in ["red", "green", "blue"] {
        writeln!(out, "property uchar {p}")?;
    }
    writeln!(out, "element face {}", mesh.triangles.len())?;
    writeln!(out, "property list uchar int vertex_indices")?;
    writeln!(out, "end_header")?;
    for (i, v) in mesh.vertices.iter().enumerate() {
        let n = mesh.normals.get(i).copied().unwrap_or([0.0; 3]);
        let var = mesh.variance.get(i).copied().unwrap_or(1.0);
        let [r, g, b] = colours.rgb(var);
        writeln!(
            out,
            "{} {} {} {} {} {} {:e} {r} {g} {b}",
            v[0] as f32, v[1] as f32, v[2] as f32, n[0] as f32, n[1] as f32, n[2] as f32, var as f32
        )?;
    }
    for t in &mesh.triangles {
        writeln!(out, "3 {} {} {}", t[0], t[1], t[2])?;
    }
    Ok(())
}
