//! Where the tactile taxels sit on a fingertip.
//!
//! The fingertip surface is the distal phalanx's capsule: a cylinder of radius
//! [`FINGERTIP_RADIUS_M`](super::FINGERTIP_RADIUS_M) around the phalanx axis, ending in a
//! hemisphere centred on the `*_tip` frame. A taxel is placed by two surface coordinates:
//! - `arc` (m): distance along the surface from the hemisphere's equator (the tip frame's xy
//!   plane), positive towards the apex over the hemisphere, negative back along the cylinder;
//! - `azimuth` (rad): angle around the finger axis from the palmar direction (+x of the tip
//!   frame, the side the finger closes towards), positive towards +y.
//!
//! Each taxel frame has its origin on the surface, z along the outward normal (the direction
//! a normal force pushes the sensor from outside is −z), and x along the surface towards the
//! apex. Taxel `k` of a `rows × cols` layout is row `k / cols`, column `k % cols`, row by row
//! as the tactile stream orders its readings.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::FINGERTIP_RADIUS_M;

/// A grid of taxels on each fingertip: rows at surface arcs, columns at azimuths.
#[derive(Debug, Clone, PartialEq)]
pub struct TaxelLayout {
    name: String,
    rows_arc_m: Vec<f64>,
    cols_azimuth_rad: Vec<f64>,
}

impl TaxelLayout {
    /// The shortest distal phalanx (index/middle/ring: 0.0267 m); arcs along the cylinder
    /// must stay on it.
    const MIN_DISTAL_LENGTH_M: f64 = 0.0267;

    /// A layout from its row arcs and column azimuths, checked to lie on the fingertip.
    pub fn new(name: impl Into<String>, rows_arc_m: Vec<f64>, cols_azimuth_rad: Vec<f64>) -> Result<Self, String> {
        let name = name.into();
        if rows_arc_m.is_empty() || cols_azimuth_rad.is_empty() {
            return Err(format!("taxel layout '{name}': needs at least one row and one column"));
        }
        let apex_arc = FINGERTIP_RADIUS_M * std::f64::consts::FRAC_PI_2;
        for &s in &rows_arc_m {
            if !(s.is_finite() && s > -Self::MIN_DISTAL_LENGTH_M && s < apex_arc) {
                return Err(format!(
                    "taxel layout '{name}': row arc {s} m is off the fingertip (must be in ({}, {apex_arc}))",
                    -Self::MIN_DISTAL_LENGTH_M
                ));
            }
        }
        for &a in &cols_azimuth_rad {
            if !(a.is_finite() && a.abs() <= std::f64::consts::PI) {
                return Err(format!("taxel layout '{name}': azimuth {a} rad outside [-pi, pi]"));
            }
        }
        Ok(Self { name, rows_arc_m, cols_azimuth_rad })
    }

    /// The seed system's fingertips: four MLX90393 3-axis Hall chips under the palmar pad,
    /// as a 2 × 2 grid (rows at the hemisphere's equator and 7.5 mm towards the apex, columns
    /// 30° either side of the palmar midline). The default of `urdf/ur5_allegro.urdf`.
    #[must_use]
    pub fn mlx90393_2x2() -> Self {
        let d = std::f64::consts::PI / 180.0;
        Self { name: "mlx90393_2x2".into(), rows_arc_m: vec![0.0075, 0.0], cols_azimuth_rad: vec![-30.0 * d, 30.0 * d] }
    }

    /// A uSkin-style 4 × 4 patch (XELA uSPa44 layout) wrapped on the palmar side of the tip:
    /// rows 5 mm apart from 7.5 mm towards the apex to 7.5 mm down the phalanx, columns 30°
    /// apart across ±45°. Generate an assembly with it with
    /// `cargo run -p teleop-kinematics --example generate_urdf -- <dir> --taxels uskin_4x4`.
    #[must_use]
    pub fn uskin_4x4() -> Self {
        let d = std::f64::consts::PI / 180.0;
        Self {
            name: "uskin_4x4".into(),
            rows_arc_m: vec![0.0075, 0.0025, -0.0025, -0.0075],
            cols_azimuth_rad: vec![-45.0 * d, -15.0 * d, 15.0 * d, 45.0 * d],
        }
    }

    #[must_use]
    pub fn name(&self) -> &str {
        &self.name
    }

    #[must_use]
    pub fn rows(&self) -> usize {
        self.rows_arc_m.len()
    }

    #[must_use]
    pub fn cols(&self) -> usize {
        self.cols_azimuth_rad.len()
    }

    /// Taxels per fingertip.
    #[must_use]
    pub fn count(&self) -> usize {
        self.rows() * self.cols()
    }

    /// Pose of taxel `k` in the `*_tip` frame: (origin, rotation whose columns are the taxel
    /// frame's x, y, z axes).
    #[must_use]
    pub fn taxel_in_tip(&self, k: usize) -> (Vector3<f64>, Rotation3<f64>) {
        let r = FINGERTIP_RADIUS_M;
        let s = self.rows_arc_m[k / self.cols()];
        let phi = self.cols_azimuth_rad[k % self.cols()];
        let (sp, cp) = phi.sin_cos();
        let (p, normal, towards_apex) = if s >= 0.0 {
            let (st, ct) = (s / r).sin_cos();
            let n = Vector3::new(ct * cp, ct * sp, st);
            (n * r, n, Vector3::new(-st * cp, -st * sp, ct))
        } else {
            let n = Vector3::new(cp, sp, 0.0);
            (Vector3::new(r * cp, r * sp, s), n, Vector3::z())
        };
        let y = normal.cross(&towards_apex);
        let m = Matrix3::from_columns(&[towards_apex, y, normal]);
        (p, Rotation3::from_matrix_unchecked(m))
    }

    pub(crate) fn describe(&self) -> String {
        format!(
            "layout {} ({} rows x {} cols per fingertip); frames <finger>_taxel_<k>, k = row * cols + col, \
z = outward normal; see src/urdf_gen/taxels.rs",
            self.name,
            self.rows(),
            self.cols()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taxel_frames_are_right_handed_and_normal() {
        for layout in [TaxelLayout::mlx90393_2x2(), TaxelLayout::uskin_4x4()] {
            for k in 0..layout.count() {
                let (p, rot) = layout.taxel_in_tip(k);
                let m = rot.matrix();
                assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
                assert!((m.determinant() - 1.0).abs() < 1e-12);
                // Outward normal: along the offset from the capsule axis (or the tip centre).
                let radial = if p.z > 0.0 { p } else { Vector3::new(p.x, p.y, 0.0) };
                assert!((radial.norm() - FINGERTIP_RADIUS_M).abs() < 1e-12);
                assert!((m.column(2) - radial / radial.norm()).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn rejects_layouts_off_the_fingertip() {
        assert!(TaxelLayout::new("x", vec![0.05], vec![0.0]).is_err());
        assert!(TaxelLayout::new("x", vec![-0.03], vec![0.0]).is_err());
        assert!(TaxelLayout::new("x", vec![0.0], vec![f64::NAN]).is_err());
        assert!(TaxelLayout::new("x", vec![], vec![0.0]).is_err());
        assert!(TaxelLayout::new("x", vec![0.001, -0.01], vec![0.0, 1.0]).is_ok());
    }
}
