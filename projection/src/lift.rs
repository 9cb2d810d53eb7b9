//! Lifting ERP pixels with a depth to 3D points: the datasets' pixel conventions, rigid
//! camera-to-world poses, and depth maps to world points (docs/geometry.md, "Lifting").

use std::f64::consts::{PI, TAU};

use crate::error::GeometryError;
use crate::math::{Mat3, Vec3};

/// Which position inside pixel `(ix, iy)` its ray passes through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelOrigin {
    /// The pixel's top-left corner: `lon = (ix/w − 0.5)·2π`, `lat = (iy/h − 0.5)·π`, no
    /// half-pixel offset. Realsee3D (`scripts/generate_pcd.py`) and Argus lift this way.
    Corner,
    /// The pixel's centre, `(ix + 0.5, iy + 0.5)`: curate's own ERP convention
    /// ([`crate::Erp`]).
    Centre,
}

impl PixelOrigin {
    fn offset(self) -> f64 {
        match self {
            PixelOrigin::Corner => 0.0,
            PixelOrigin::Centre => 0.5,
        }
    }
}

/// Unit ray of the continuous ERP position `(x, y)` (pixels) of a `width`×`height` panorama
/// in the camera frame of the Realsee3D convention: x right, y down, z forward,
/// `lon = (x/w − 0.5)·2π`, `lat = (y/h − 0.5)·π` (positive downward),
/// `ray = (cos lat · sin lon, sin lat, cos lat · cos lon)`.
#[inline]
pub fn ray_in_camera_at_erp_pos(x: f64, y: f64, width: u32, height: u32) -> Vec3 {
    let lon = (x / width as f64 - 0.5) * TAU;
    let lat = (y / height as f64 - 0.5) * PI;
    [lat.cos() * lon.sin(), lat.sin(), lat.cos() * lon.cos()]
}

/// Unit ray of ERP pixel `(ix, iy)` ([`ray_in_camera_at_erp_pos`] at the pixel's corner or
/// centre, as `origin` says).
#[inline]
pub fn ray_in_camera_from_erp_px(
    ix: u32,
    iy: u32,
    width: u32,
    height: u32,
    origin: PixelOrigin,
) -> Vec3 {
    let o = origin.offset();
    ray_in_camera_at_erp_pos(ix as f64 + o, iy as f64 + o, width, height)
}

/// A rigid transform `p_to = R · p_from + t`, with `R` a rotation (orthonormal, det +1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    /// The rotation `R`.
    pub rotation: Mat3,
    /// The translation `t`.
    pub translation: Vec3,
}

/// How far a pose may be from a rigid transform: `‖RᵀR − I‖∞`, `|det R − 1|` and the last
/// row's distance from `0 0 0 1`.
pub const RIGID_TOLERANCE: f64 = 1e-3;

impl RigidTransform {
    /// The transform of a row-major 4×4 matrix (`p_to = M · [p_from, 1]`), refused unless it
    /// is rigid within [`RIGID_TOLERANCE`]: `R` orthonormal, `det R = +1`, last row
    /// `0 0 0 1`, every entry finite.
    pub fn from_rows(rows: &[[f64; 4]; 4]) -> Result<Self, GeometryError> {
        let not_rigid = |reason: String| GeometryError::NotRigid { reason };
        if rows.iter().flatten().any(|x| !x.is_finite()) {
            return Err(not_rigid("an entry is not a finite number".into()));
        }
        let last = rows[3];
        let last_err =
            last[0].abs().max(last[1].abs()).max(last[2].abs()).max((last[3] - 1.0).abs());
        if last_err > RIGID_TOLERANCE {
            return Err(not_rigid(format!(
                "the last row is {} {} {} {}, not 0 0 0 1",
                last[0], last[1], last[2], last[3]
            )));
        }
        let r = Mat3([
            [rows[0][0], rows[0][1], rows[0][2]],
            [rows[1][0], rows[1][1], rows[1][2]],
            [rows[2][0], rows[2][1], rows[2][2]],
        ]);
        let rt = r.transpose();
        let mut ortho_err: f64 = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| rt.0[i][k] * r.0[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                ortho_err = ortho_err.max((dot - want).abs());
            }
        }
        if ortho_err > RIGID_TOLERANCE {
            return Err(not_rigid(format!(
                "its 3×3 part is not orthonormal (RᵀR differs from I by {ortho_err:.2e}; scale or shear?)"
            )));
        }
        let det = determinant(&r);
        if (det - 1.0).abs() > RIGID_TOLERANCE {
            return Err(not_rigid(format!(
                "its 3×3 part has determinant {det:.4}, not +1 (a reflection?)"
            )));
        }
        Ok(Self { rotation: r, translation: [rows[0][3], rows[1][3], rows[2][3]] })
    }

    /// `R · p + t`.
    #[inline]
    pub fn apply(&self, p: Vec3) -> Vec3 {
        let q = self.rotation.mul_vec(p);
        [q[0] + self.translation[0], q[1] + self.translation[1], q[2] + self.translation[2]]
    }

    /// `self ∘ inner`: the transform that applies `inner`, then `self`
    /// (`b_from_c = b_from_a.compose(&a_from_c)`).
    pub fn compose(&self, inner: &RigidTransform) -> Self {
        let (a, b) = (&self.rotation.0, &inner.rotation.0);
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        Self { rotation: Mat3(r), translation: self.apply(inner.translation) }
    }

    /// The inverse transform `p_from = Rᵀ · (p_to − t)`.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        let t = rt.mul_vec(self.translation);
        Self { rotation: rt, translation: [-t[0], -t[1], -t[2]] }
    }
}

fn determinant(m: &Mat3) -> f64 {
    let a = &m.0;
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

/// The world point of ERP pixel `(ix, iy)` at range `depth_m` (metres along the ray, as
/// Realsee3D's depth is): `world_from_camera · (ray_in_camera · depth_m)`.
#[inline]
pub fn point_in_world_from_erp_depth(
    ix: u32,
    iy: u32,
    width: u32,
    height: u32,
    depth_m: f64,
    world_from_camera: &RigidTransform,
    origin: PixelOrigin,
) -> Vec3 {
    let ray = ray_in_camera_from_erp_px(ix, iy, width, height, origin);
    world_from_camera.apply([ray[0] * depth_m, ray[1] * depth_m, ray[2] * depth_m])
}

/// A row-major depth map of `width × height` values, or the size mismatch (its length as the
/// width of one row).
pub(crate) fn check_depth_len(
    depth_m: &[f32],
    width: u32,
    height: u32,
) -> Result<(), GeometryError> {
    if depth_m.len() == width as usize * height as usize {
        return Ok(());
    }
    Err(GeometryError::SizeMismatch {
        expected_width: width,
        expected_height: height,
        found_width: depth_m.len() as u32,
        found_height: 1,
    })
}

/// Every pixel of a row-major `width`×`height` depth map (metres) lifted to the world, row by
/// row; pixels with no depth (`≤ 0` or not finite) are `None`.
pub fn points_in_world_from_depth_map(
    depth_m: &[f32],
    width: u32,
    height: u32,
    world_from_camera: &RigidTransform,
    origin: PixelOrigin,
) -> Result<Vec<Option<Vec3>>, GeometryError> {
    check_depth_len(depth_m, width, height)?;
    let mut out = Vec::with_capacity(depth_m.len());
    for iy in 0..height {
        for ix in 0..width {
            let d = depth_m[iy as usize * width as usize + ix as usize] as f64;
            out.push((d.is_finite() && d > 0.0).then(|| {
                point_in_world_from_erp_depth(ix, iy, width, height, d, world_from_camera, origin)
            }));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
    }

    #[test]
    fn corner_origin_puts_pixel_zero_at_lon_minus_pi_and_the_top() {
        // ix = 0, iy = 0: lon = −π, lat = −π/2 (straight up in a y-down frame).
        let r = ray_in_camera_from_erp_px(0, 0, 8, 4, PixelOrigin::Corner);
        assert!(close(r, [0.0, -1.0, 0.0]), "{r:?}");
        // The image centre looks forward (+z).
        let r = ray_in_camera_from_erp_px(4, 2, 8, 4, PixelOrigin::Corner);
        assert!(close(r, [0.0, 0.0, 1.0]), "{r:?}");
        // A quarter to the right looks along +x.
        let r = ray_in_camera_from_erp_px(6, 2, 8, 4, PixelOrigin::Corner);
        assert!(close(r, [1.0, 0.0, 0.0]), "{r:?}");
        // The row below the centre row looks down (+y), by a quarter of π for h = 4.
        let r = ray_in_camera_from_erp_px(4, 3, 8, 4, PixelOrigin::Corner);
        assert!(r[1] > 0.7 && r[2] > 0.7, "{r:?}");
    }

    #[test]
    fn centre_origin_is_curate_erp_with_y_flipped() {
        let erp = crate::Erp::new(16).unwrap();
        for (u, v) in [(0, 0), (3, 5), (15, 7), (8, 4)] {
            let a = ray_in_camera_from_erp_px(u, v, 16, 8, PixelOrigin::Centre);
            let b = erp.ray_in_world_from_pixel(u, v);
            assert!(close(a, [b[0], -b[1], b[2]]), "{u},{v}: {a:?} vs {b:?}");
        }
    }

    #[test]
    fn rigid_poses_are_checked() {
        let yaw: f64 = 0.7;
        let (c, s) = (yaw.cos(), yaw.sin());
        let good =
            [[c, 0.0, s, 1.0], [0.0, 1.0, 0.0, -1.5], [-s, 0.0, c, 2.0], [0.0, 0.0, 0.0, 1.0]];
        let t = RigidTransform::from_rows(&good).unwrap();
        let p = [0.3, -0.2, 4.0];
        assert!(close(t.inverse().apply(t.apply(p)), p));
        let mut scaled = good;
        scaled[0][0] *= 1.01;
        let e = RigidTransform::from_rows(&scaled).unwrap_err().to_string();
        assert!(e.contains("orthonormal"), "{e}");
        let mut mirror = good;
        mirror[1][1] = -1.0;
        let e = RigidTransform::from_rows(&mirror).unwrap_err().to_string();
        assert!(e.contains("determinant"), "{e}");
        let mut last = good;
        last[3][0] = 0.5;
        let e = RigidTransform::from_rows(&last).unwrap_err().to_string();
        assert!(e.contains("last row"), "{e}");
        let mut nan = good;
        nan[2][3] = f64::NAN;
        assert!(RigidTransform::from_rows(&nan).is_err());
    }

    #[test]
    fn lifting_puts_the_point_at_its_range_from_the_camera_centre() {
        let rows = [
            [0.0, 0.0, 1.0, 2.0],
            [0.0, 1.0, 0.0, 0.5],
            [-1.0, 0.0, 0.0, -1.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let t = RigidTransform::from_rows(&rows).unwrap();
        let depth = vec![2.5_f32, 0.0, 1.0, f32::NAN, 3.0, 4.0, 0.25, 7.0];
        let pts = points_in_world_from_depth_map(&depth, 4, 2, &t, PixelOrigin::Corner).unwrap();
        assert!(pts[1].is_none() && pts[3].is_none());
        for (k, p) in pts.iter().enumerate() {
            if let Some(p) = p {
                let d = ((p[0] - 2.0).powi(2) + (p[1] - 0.5).powi(2) + (p[2] + 1.0).powi(2)).sqrt();
                assert!((d - depth[k] as f64).abs() < 1e-6, "{k}: {d}");
            }
        }
        assert!(points_in_world_from_depth_map(&depth, 4, 3, &t, PixelOrigin::Corner).is_err());
    }
}
