//! The operator's estimate of the box's pose from what the VR scene shows: the GP mesh with
//! its variance. Vertices the GP is confident about (low variance) and that stand above the
//! table are projected onto the table; their principal axis is the footprint's long axis, and
//! the middle of their extent along both axes is the footprint's centre. It reads the mesh
//! stream only, never the ground truth.

use nalgebra::{Isometry3, Matrix2, Translation3, UnitQuaternion, Vector2, Vector3};
use teleop_msgs::{convert, v1};

/// Which vertices count.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshPoseConfig {
    /// Vertices with a larger posterior variance (normalised kernel) are not trusted.
    pub max_variance: f64,
    /// Vertices lower than this above the table top are the table or the base (m).
    pub min_height_m: f64,
    /// Extents are taken between these quantiles, so a few stray vertices do not widen them.
    pub extent_quantile: f64,
    pub min_vertices: usize,
    /// The side walls' vertices that give the long axis: no more uncertain than this (the
    /// contacts' noise variance is 1e-4; between contacts a few centimetres apart a wall's
    /// vertices reach 2e-3-2e-2).
    pub wall_max_variance: f64,
}

impl Default for MeshPoseConfig {
    fn default() -> Self {
        Self {
            max_variance: 0.3,
            min_height_m: 0.015,
            extent_quantile: 0.02,
            min_vertices: 20,
            wall_max_variance: 5e-4,
        }
    }
}

/// Why no estimate could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshPoseError {
    #[error("the mesh is malformed: {0}")]
    Malformed(&'static str),
    #[error("only {got} confident vertices above the table (need {need})")]
    TooFew { got: usize, need: usize },
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Estimates the footprint pose (centre on the table, x axis along the long side) and the
/// box's size from a mesh.
pub fn estimate(mesh: &v1::ShapeMesh, config: &MeshPoseConfig) -> Result<v1::PoseEstimate, MeshPoseError> {
    if !mesh.vertices_m.len().is_multiple_of(3) {
        return Err(MeshPoseError::Malformed("vertex array length is not a multiple of 3"));
    }
    let n = mesh.vertices_m.len() / 3;
    if !mesh.variance.is_empty() && mesh.variance.len() != n {
        return Err(MeshPoseError::Malformed("one variance per vertex expected"));
    }
    let mut pts: Vec<Vector3<f64>> = Vec::new();
    for i in 0..n {
        let v = Vector3::new(
            f64::from(mesh.vertices_m[3 * i]),
            f64::from(mesh.vertices_m[3 * i + 1]),
            f64::from(mesh.vertices_m[3 * i + 2]),
        );
        if !v.iter().all(|c| c.is_finite()) {
            return Err(MeshPoseError::Malformed("a vertex is not finite"));
        }
        let var = mesh.variance.get(i).map_or(0.0, |v| f64::from(*v));
        if var <= config.max_variance && v.z >= config.min_height_m {
            pts.push(v);
        }
    }
    if pts.len() < config.min_vertices.max(3) {
        return Err(MeshPoseError::TooFew { got: pts.len(), need: config.min_vertices.max(3) });
    }
    let m = pts.len() as f64;
    let c: Vector2<f64> = pts.iter().map(|p| p.xy()).sum::<Vector2<f64>>() / m;
    let cov: Matrix2<f64> = pts.iter().map(|p| (p.xy() - c) * (p.xy() - c).transpose()).sum::<Matrix2<f64>>() / m;
    let eig = cov.symmetric_eigen();
    let (i_long, _) = if eig.eigenvalues[0] >= eig.eigenvalues[1] { (0, 1) } else { (1, 0) };
    let long = eig.eigenvectors.column(i_long).into_owned().normalize();
    let short = Vector2::new(-long.y, long.x);
    let mut along: Vec<f64> = pts.iter().map(|p| (p.xy() - c).dot(&long)).collect();
    let mut across: Vec<f64> = pts.iter().map(|p| (p.xy() - c).dot(&short)).collect();
    let mut heights: Vec<f64> = pts.iter().map(|p| p.z).collect();
    along.sort_by(f64::total_cmp);
    across.sort_by(f64::total_cmp);
    heights.sort_by(f64::total_cmp);
    let q = config.extent_quantile;
    let (a0, a1) = (quantile(&along, q), quantile(&along, 1.0 - q));
    let (b0, b1) = (quantile(&across, q), quantile(&across, 1.0 - q));
    let centre = c + long * (0.5 * (a0 + a1)) + short * (0.5 * (b0 + b1));
    let size = Vector3::new(a1 - a0, b1 - b0, quantile(&heights, 1.0 - q));
    let yaw = long.y.atan2(long.x);
    let pose = Isometry3::from_parts(
        Translation3::new(centre.x, centre.y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    );
    // RMS distance of the used vertices to the fitted box's surface (walls and top).
    let inv = pose.inverse();
    let half = Vector3::new(0.5 * size.x, 0.5 * size.y, 0.5 * size.z);
    let sq: f64 = pts
        .iter()
        .map(|p| {
            let l = inv * nalgebra::Point3::from(*p);
            let d = Vector3::new(l.x.abs() - half.x, l.y.abs() - half.y, (l.z - half.z).abs() - half.z);
            let outside = Vector3::new(d.x.max(0.0), d.y.max(0.0), d.z.max(0.0)).norm();
            let inside = d.x.max(d.y).max(d.z).min(0.0);
            (outside + inside).powi(2)
        })
        .sum();
    Ok(v1::PoseEstimate {
        header: None,
        trial_id: String::new(),
        footprint_pose: Some(convert::pose(&pose)),
        size_m: Some(convert::vec3(&size)),
        fit_rms_m: (sq / m).sqrt(),
        vertices_used: pts.len() as u32,
        contact_count: mesh.contact_count,
        yaw_from_base: false,
    })
}

/// What the operator knows of the box besides the mesh: the footprint the target marker shows
/// (the box's own), and the height of its top face found by the first touch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxKnowledge {
    pub length_m: f64,
    pub width_m: f64,
    pub top_z_m: f64,
    /// The long axis's yaw believed before the fit (the marker's): the fit's axis is taken
    /// modulo the half turn nearest it.
    pub long_yaw_guess: f64,
    /// The start base's long axis, and how far the box's can be from it (rad): the base's
    /// pocket holds the box within this ([`pocket_max_turn`]); `INFINITY` for no bound.
    pub base_yaw: f64,
    pub max_turn_rad: f64,
}

/// The largest turn (rad) of a `length` × `width` footprint about its centre inside a pocket
/// `clearance` wider on every side, before a corner meets a wall.
#[must_use]
pub fn pocket_max_turn(length_m: f64, width_m: f64, clearance_m: f64) -> f64 {
    let (a, b) = (0.5 * length_m, 0.5 * width_m);
    let fits = |t: f64| {
        let (s, c) = t.sin_cos();
        a * c + b * s <= a + clearance_m && a * s + b * c <= b + clearance_m
    };
    let mut t = 0.0;
    while t < std::f64::consts::FRAC_PI_4 && fits(t + 1e-3) {
        t += 1e-3;
    }
    t
}

/// The footprint pose from a mesh, using the known footprint: the confident vertices on the
/// side walls (below the top face) are split into the two long sides of a first principal-axis
/// fit; the long axis is the principal direction of their scatter about each side's own mean
/// (a wall is a line seen from above, whatever the box's length), the centre across it is
/// midway between the two sides (or a half width inside a single side), and the centre along
/// it is the middle of the confident vertices' extent.
pub fn estimate_box(
    mesh: &v1::ShapeMesh,
    config: &MeshPoseConfig,
    known: &BoxKnowledge,
) -> Result<v1::PoseEstimate, MeshPoseError> {
    let first = estimate(mesh, config)?;
    let pose = first
        .footprint_pose
        .as_ref()
        .and_then(|p| convert::to_isometry(p).ok())
        .ok_or(MeshPoseError::Malformed("pose"))?;
    let c0 = pose.translation.vector.xy();
    let x0 = pose.rotation * Vector3::x();
    let mut yaw0 = x0.y.atan2(x0.x);
    // The first fit's axis may be the short one for a squat footprint: take the guess's side.
    let half = std::f64::consts::FRAC_PI_2;
    let wrap = |a: f64, r: f64| r + (a - r + half).rem_euclid(std::f64::consts::PI) - half;
    yaw0 = wrap(yaw0, known.long_yaw_guess);
    if (yaw0 - known.long_yaw_guess).abs() > std::f64::consts::FRAC_PI_4 {
        yaw0 = known.long_yaw_guess;
    }
    let n = mesh.vertices_m.len() / 3;
    let mut walls: [Vec<Vector2<f64>>; 2] = [Vec::new(), Vec::new()];
    // The walls' vertices near contacts: they give the axis. (A wall felt by the thumb alone
    // bulges between its contacts, and its scatter turned O3's axis 5-8° off in half the
    // blind runs; near the contacts, the far wall's three fingers hold it to within 4°.)
    let mut sure: [Vec<Vector2<f64>>; 2] = [Vec::new(), Vec::new()];
    let mut all: Vec<Vector2<f64>> = Vec::new();
    let long0 = Vector2::new(yaw0.cos(), yaw0.sin());
    let across0 = Vector2::new(-long0.y, long0.x);
    for i in 0..n {
        let v = Vector3::new(
            f64::from(mesh.vertices_m[3 * i]),
            f64::from(mesh.vertices_m[3 * i + 1]),
            f64::from(mesh.vertices_m[3 * i + 2]),
        );
        let var = mesh.variance.get(i).map_or(0.0, |v| f64::from(*v));
        if var > config.max_variance || v.z < config.min_height_m || v.z > known.top_z_m + 0.01 {
            continue;
        }
        all.push(v.xy());
        let a = (v.xy() - c0).dot(&across0);
        // Wall vertices: below the top face's rounded edge, near a long side.
        if v.z < known.top_z_m - 0.012 && (a.abs() - 0.5 * known.width_m).abs() < 0.015 {
            walls[usize::from(a > 0.0)].push(v.xy());
            if var <= config.wall_max_variance {
                sure[usize::from(a > 0.0)].push(v.xy());
            }
        }
    }
    let means: Vec<Option<Vector2<f64>>> =
        walls.iter().map(|w| (w.len() >= 3).then(|| w.iter().sum::<Vector2<f64>>() / w.len() as f64)).collect();
    let mut cov = Matrix2::zeros();
    let mut used = 0usize;
    for w in &sure {
        if w.len() >= 3 {
            let m = w.iter().sum::<Vector2<f64>>() / w.len() as f64;
            for p in w {
                cov += (p - m) * (p - m).transpose();
                used += 1;
            }
        }
    }
    let long = if used >= 6 {
        let eig = cov.symmetric_eigen();
        let i = if eig.eigenvalues[0] >= eig.eigenvalues[1] { 0 } else { 1 };
        let l = eig.eigenvectors.column(i).into_owned().normalize();
        let yaw = wrap(l.y.atan2(l.x), yaw0);
        Vector2::new(yaw.cos(), yaw.sin())
    } else {
        long0
    };
    let across = Vector2::new(-long.y, long.x);
    let across_c = match (means[0], means[1]) {
        (Some(m0), Some(m1)) => 0.5 * (m0 + m1).dot(&across),
        (Some(m0), None) => m0.dot(&across) + 0.5 * known.width_m,
        (None, Some(m1)) => m1.dot(&across) - 0.5 * known.width_m,
        (None, None) => c0.dot(&across),
    };
    let mut along: Vec<f64> = all.iter().map(|p| p.dot(&long)).collect();
    along.sort_by(f64::total_cmp);
    let q = config.extent_quantile;
    let along_c =
        if along.is_empty() { c0.dot(&long) } else { 0.5 * (quantile(&along, q) + quantile(&along, 1.0 - q)) };
    let centre = long * along_c + across * across_c;
    // A long axis the start base would not allow is the mesh's error (too few or too
    // clustered contacts: O3's 15 in a band below its small top leave a rounded blob, every
    // vertex of it "confident"): the base's axis stands in, and the estimate says so. The
    // centre stays the mesh's (its walls' midpoints are symmetric about it either way).
    let fitted_yaw = long.y.atan2(long.x);
    let yaw_from_base = (wrap(fitted_yaw, known.base_yaw) - known.base_yaw).abs() > known.max_turn_rad;
    let yaw = if yaw_from_base { known.base_yaw } else { fitted_yaw };
    let pose = Isometry3::from_parts(
        Translation3::new(centre.x, centre.y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    );
    Ok(v1::PoseEstimate {
        footprint_pose: Some(convert::pose(&pose)),
        size_m: Some(v1::Vector3 { x: known.length_m, y: known.width_m, z: known.top_z_m }),
        vertices_used: u32::try_from(used).unwrap_or(u32::MAX),
        yaw_from_base,
        ..first
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `l` × `w` footprint, `h` tall, believed along world y, free to turn.
    fn known_along_y(l: f64, w: f64, h: f64) -> BoxKnowledge {
        BoxKnowledge {
            length_m: l,
            width_m: w,
            top_z_m: h,
            long_yaw_guess: std::f64::consts::FRAC_PI_2,
            base_yaw: std::f64::consts::FRAC_PI_2,
            max_turn_rad: f64::INFINITY,
        }
    }

    /// Points on the four walls and the top of a box on the table, and a few stray vertices
    /// with a high variance.
    fn box_mesh(centre: [f64; 2], yaw_deg: f64, size: [f64; 3]) -> v1::ShapeMesh {
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
        let mut verts = Vec::new();
        let mut var = Vec::new();
        let k = 24;
        let [sx, sy, sz] = size;
        for i in 0..=k {
            for j in 0..=k {
                let u = i as f64 / k as f64 - 0.5;
                let w = j as f64 / k as f64;
                let local = [
                    Vector3::new(u * sx, -0.5 * sy, w * sz),
                    Vector3::new(u * sx, 0.5 * sy, w * sz),
                    Vector3::new(-0.5 * sx, u * sy, w * sz),
                    Vector3::new(0.5 * sx, u * sy, w * sz),
                    Vector3::new(u * sx, (w - 0.5) * sy, sz),
                ];
                for l in local {
                    let p = rot * l + Vector3::new(centre[0], centre[1], 0.0);
                    verts.extend([p.x as f32, p.y as f32, p.z as f32]);
                    var.push(0.05);
                }
            }
        }
        // Uncertain far-away vertices (the prior's remains) must not count.
        for i in 0..30 {
            verts.extend([centre[0] as f32 + 0.1, centre[1] as f32 + 0.002 * i as f32, 0.05]);
            var.push(0.9);
        }
        v1::ShapeMesh { vertices_m: verts, variance: var, contact_count: 60, ..Default::default() }
    }

    #[test]
    fn a_box_mesh_gives_its_footprint_pose() {
        for (yaw, size) in
            [(0.0, [0.155, 0.055, 0.0825]), (93.0, [0.155, 0.0825, 0.055]), (-20.0, [0.0825, 0.055, 0.155])]
        {
            let mesh = box_mesh([0.45, -0.11], yaw, size);
            let e = estimate(&mesh, &MeshPoseConfig::default()).expect("estimate");
            let p = convert::to_isometry(e.footprint_pose.as_ref().expect("pose")).expect("valid");
            assert!((p.translation.vector.xy() - Vector2::new(0.45, -0.11)).norm() < 0.002, "{p}");
            let long = p.rotation * Vector3::x();
            let est_yaw = long.y.atan2(long.x).to_degrees();
            let diff = (est_yaw - yaw + 90.0).rem_euclid(180.0) - 90.0;
            let diff = diff.abs();
            assert!(diff < 0.5, "yaw {est_yaw} vs {yaw}");
            let s = e.size_m.expect("size");
            assert!((s.x - size[0]).abs() < 0.005 && (s.y - size[1]).abs() < 0.005, "{s:?}");
            assert!((s.z - size[2]).abs() < 0.005, "{s:?}");
            assert!(e.fit_rms_m < 0.002, "{}", e.fit_rms_m);
            assert_eq!(e.contact_count, 60);
        }
    }

    /// Only the two long walls near the middle and a patch of the top: the length is unseen,
    /// the known footprint and the walls still give the pose.
    #[test]
    fn the_known_footprint_fits_partial_walls() {
        for (yaw, centre) in [(90.0_f64, [0.45, -0.11]), (93.0, [0.452, -0.108]), (88.5, [0.448, -0.111])] {
            let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw.to_radians());
            let (l, w, h) = (0.155, 0.055, 0.0925);
            let mut verts = Vec::new();
            for i in 0..=20 {
                for j in 0..=6 {
                    let u = (i as f64 / 20.0 - 0.5) * 0.10;
                    let z = h - 0.015 - 0.04 * j as f64 / 6.0;
                    for side in [-0.5, 0.5] {
                        let p = rot * Vector3::new(u, side * w, z) + Vector3::new(centre[0], centre[1], 0.0);
                        verts.extend([p.x as f32, p.y as f32, p.z as f32]);
                    }
                    let v = (j as f64 / 6.0 - 0.5) * w;
                    let p = rot * Vector3::new(u, v, h) + Vector3::new(centre[0], centre[1], 0.0);
                    verts.extend([p.x as f32, p.y as f32, p.z as f32]);
                }
            }
            let n = verts.len() / 3;
            // The mesh's frame has the long axis along the box's x: the long side along u.
            let mesh = v1::ShapeMesh { vertices_m: verts, variance: vec![1e-4; n], ..Default::default() };
            let known = known_along_y(l, w, h);
            let cfg = MeshPoseConfig { min_height_m: 0.03, ..MeshPoseConfig::default() };
            let e = estimate_box(&mesh, &cfg, &known).expect("estimate");
            let p = convert::to_isometry(e.footprint_pose.as_ref().expect("pose")).expect("valid");
            assert!((p.translation.vector.xy() - Vector2::new(centre[0], centre[1])).norm() < 0.002, "{p}");
            let long = p.rotation * Vector3::x();
            let diff = ((long.y.atan2(long.x).to_degrees() - yaw + 90.0).rem_euclid(180.0) - 90.0).abs();
            assert!(diff < 0.5, "yaw {diff}");
        }
    }

    /// The two long walls of a box lying at `yaw_deg` (deg) about `centre`, confident.
    fn long_walls(yaw_deg: f64, centre: [f64; 2], l: f64, w: f64, h: f64) -> v1::ShapeMesh {
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
        let mut verts = Vec::new();
        for i in 0..=20 {
            for j in 0..=6 {
                let u = (i as f64 / 20.0 - 0.5) * 0.8 * l;
                let z = h - 0.015 - 0.04 * j as f64 / 6.0;
                for side in [-0.5, 0.5] {
                    let p = rot * Vector3::new(u, side * w, z) + Vector3::new(centre[0], centre[1], 0.0);
                    verts.extend([p.x as f32, p.y as f32, p.z as f32]);
                }
            }
        }
        let n = verts.len() / 3;
        v1::ShapeMesh { vertices_m: verts, variance: vec![1e-4; n], ..Default::default() }
    }

    #[test]
    fn the_axis_follows_the_wall_near_its_contacts_not_a_bulging_one() {
        let (l, w, h) = (0.0825, 0.055, 0.165);
        let (yaw, centre) = (92.0_f64, [0.45, -0.11]);
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw.to_radians());
        let (mut verts, mut var) = (Vec::new(), Vec::new());
        let mut push = |p: Vector3<f64>, v: f32| {
            let p = rot * p + Vector3::new(centre[0], centre[1], 0.0);
            verts.extend([p.x as f32, p.y as f32, p.z as f32]);
            var.push(v);
        };
        for i in 0..=20 {
            for j in 0..=6 {
                let u = (i as f64 / 20.0 - 0.5) * 0.9 * l;
                let z = h - 0.015 - 0.04 * j as f64 / 6.0;
                // The far wall, felt by three fingers: straight and sure.
                push(Vector3::new(u, 0.5 * w, z), 1e-4);
                // The near wall, felt by the thumb at its middle only: sure there, bulging
                // out and skewed (a turn of about 10°) away from it.
                let bulge = if u.abs() < 0.008 { 0.0 } else { 0.18 * u + 0.004 };
                push(Vector3::new(u, -0.5 * w - bulge, z), if u.abs() < 0.008 { 1e-4 } else { 5e-3 });
            }
        }
        let mesh = v1::ShapeMesh { vertices_m: verts, variance: var, ..Default::default() };
        let known = known_along_y(l, w, h);
        let yaw_with = |cfg: &MeshPoseConfig| {
            let e = estimate_box(&mesh, cfg, &known).expect("estimate");
            let p = convert::to_isometry(e.footprint_pose.as_ref().expect("pose")).expect("valid");
            let x = p.rotation * Vector3::x();
            x.y.atan2(x.x).to_degrees()
        };
        let cfg = MeshPoseConfig { min_height_m: 0.03, ..MeshPoseConfig::default() };
        assert!((yaw_with(&cfg) - yaw).abs() < 0.5, "{}", yaw_with(&cfg));
        // Every wall vertex counted: the bulge turns the axis.
        let all = MeshPoseConfig { wall_max_variance: 1.0, ..cfg };
        assert!((yaw_with(&all) - yaw).abs() > 2.0, "{}", yaw_with(&all));
    }

    #[test]
    fn the_start_bases_pocket_bounds_the_turn_and_a_mesh_beyond_it_is_not_believed() {
        // O1's footprint turns about 3.8° in a pocket 5 mm wider each side, O3's about 7.6°.
        let o1 = pocket_max_turn(0.155, 0.055, 0.005).to_degrees();
        let o3 = pocket_max_turn(0.0825, 0.055, 0.005).to_degrees();
        assert!((3.3..4.3).contains(&o1) && (6.5..8.5).contains(&o3), "O1 {o1}°, O3 {o3}°");
        assert_eq!(pocket_max_turn(0.155, 0.055, 0.0), 0.0);
        let (l, w, h) = (0.155, 0.055, 0.0925);
        let base = std::f64::consts::FRAC_PI_2;
        let known = BoxKnowledge {
            length_m: l,
            width_m: w,
            top_z_m: h,
            long_yaw_guess: base,
            base_yaw: base,
            max_turn_rad: pocket_max_turn(l, w, 0.005),
        };
        let cfg = MeshPoseConfig { min_height_m: 0.03, ..MeshPoseConfig::default() };
        let yaw_of = |e: &v1::PoseEstimate| {
            let p = convert::to_isometry(e.footprint_pose.as_ref().expect("pose")).expect("valid");
            let x = p.rotation * Vector3::x();
            x.y.atan2(x.x).to_degrees()
        };
        // Within the pocket's turn: the mesh's yaw.
        let e = estimate_box(&long_walls(92.5, [0.45, -0.11], l, w, h), &cfg, &known).expect("estimate");
        assert!(!e.yaw_from_base && (yaw_of(&e) - 92.5).abs() < 0.5, "{} {}", e.yaw_from_base, yaw_of(&e));
        // Beyond it: the base's, and the estimate says so; the centre is still the mesh's.
        let e = estimate_box(&long_walls(100.0, [0.452, -0.108], l, w, h), &cfg, &known).expect("estimate");
        assert!(e.yaw_from_base && (yaw_of(&e) - 90.0).abs() < 1e-9, "{} {}", e.yaw_from_base, yaw_of(&e));
        let p = convert::to_isometry(e.footprint_pose.as_ref().expect("pose")).expect("valid");
        assert!((p.translation.vector.xy() - Vector2::new(0.452, -0.108)).norm() < 0.003, "{p}");
    }

    #[test]
    fn bad_or_empty_meshes_are_refused() {
        let mut m = box_mesh([0.4, 0.0], 0.0, [0.155, 0.055, 0.0825]);
        m.vertices_m.pop();
        assert!(matches!(estimate(&m, &MeshPoseConfig::default()), Err(MeshPoseError::Malformed(_))));
        let prior = v1::ShapeMesh {
            vertices_m: vec![0.0, 0.0, 0.1, 0.1, 0.0, 0.1, 0.0, 0.1, 0.1],
            variance: vec![0.9; 3],
            ..Default::default()
        };
        assert!(matches!(estimate(&prior, &MeshPoseConfig::default()), Err(MeshPoseError::TooFew { .. })));
        let mut m = box_mesh([0.4, 0.0], 0.0, [0.155, 0.055, 0.0825]);
        m.vertices_m[0] = f32::NAN;
        assert!(estimate(&m, &MeshPoseConfig::default()).is_err());
    }
}
