//! The equirectangular (ERP) pixel ⇄ longitude/latitude ⇄ ray convention.

use std::f64::consts::{PI, TAU};

use crate::error::GeometryError;
use crate::math::Vec3;

/// An equirectangular image size. Height is always width / 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Erp {
    width: u32,
    height: u32,
}

impl Erp {
    /// An ERP of the given width (height = width / 2). The width must be even and ≥ 4.
    pub fn new(width: u32) -> Result<Self, GeometryError> {
        if width < 4 || !width.is_multiple_of(2) {
            return Err(GeometryError::InvalidErp { width, height: width / 2 });
        }
        Ok(Self { width, height: width / 2 })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Always false: an ERP has at least 4×2 pixels.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Longitude and latitude (radians) of a continuous ERP position, where pixel `(u, v)`
    /// covers `[u, u+1) × [v, v+1)` and has its centre at `(u + 0.5, v + 0.5)`.
    #[inline]
    pub fn lonlat_from_px(&self, x_px: f64, y_px: f64) -> (f64, f64) {
        let lon = TAU * (x_px / self.width as f64 - 0.5);
        let lat = PI * (0.5 - y_px / self.height as f64);
        (lon, lat)
    }

    /// Continuous ERP position of a longitude/latitude; the inverse of [`Self::lonlat_from_px`].
    #[inline]
    pub fn px_from_lonlat(&self, lon: f64, lat: f64) -> (f64, f64) {
        let x = (lon / TAU + 0.5) * self.width as f64;
        let y = (0.5 - lat / PI) * self.height as f64;
        (x, y)
    }

    /// Unit ray in the world frame through the centre of pixel `(u, v)`.
    #[inline]
    pub fn ray_in_world_from_pixel(&self, u: u32, v: u32) -> Vec3 {
        let (lon, lat) = self.lonlat_from_px(u as f64 + 0.5, v as f64 + 0.5);
        ray_from_lonlat(lon, lat)
    }

    /// Continuous ERP position hit by a world-frame ray (need not be unit length).
    #[inline]
    pub fn px_from_ray_in_world(&self, ray_in_world: Vec3) -> (f64, f64) {
        let (lon, lat) = lonlat_from_ray(ray_in_world);
        self.px_from_lonlat(lon, lat)
    }

    /// Solid angle (steradians) covered by one pixel of row `v`.
    pub fn pixel_solid_angle(&self, v: u32) -> f64 {
        let (_, lat_top) = self.lonlat_from_px(0.0, v as f64);
        let (_, lat_bottom) = self.lonlat_from_px(0.0, v as f64 + 1.0);
        (TAU / self.width as f64) * (lat_top.sin() - lat_bottom.sin())
    }
}

/// Unit world-frame ray of a longitude/latitude.
#[inline]
pub fn ray_from_lonlat(lon: f64, lat: f64) -> Vec3 {
    let (sin_lat, cos_lat) = lat.sin_cos();
    let (sin_lon, cos_lon) = lon.sin_cos();
    [cos_lat * sin_lon, sin_lat, cos_lat * cos_lon]
}

/// Longitude in (−π, π] and latitude in [−π/2, π/2] of a world-frame ray.
#[inline]
pub fn lonlat_from_ray(ray: Vec3) -> (f64, f64) {
    let lon = ray[0].atan2(ray[2]);
    let lat = ray[1].atan2(ray[0].hypot(ray[2]));
    (lon, lat)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn image_centre_looks_forward_and_top_row_looks_up() {
        let erp = Erp::new(1024).unwrap();
        // The image centre is the corner between columns 511 and 512: lon 0 there.
        let (lon, lat) = erp.lonlat_from_px(512.0, 256.0);
        assert!(close(lon, 0.0) && close(lat, 0.0));
        let r = ray_from_lonlat(lon, lat);
        assert!(close(r[2], 1.0));
        // Pixel column 767.5 is lon +90°: +x.
        let (lon, _) = erp.lonlat_from_px(768.0, 256.0);
        assert!(close(lon, PI / 2.0));
        // Top edge is +90° latitude.
        let (_, lat) = erp.lonlat_from_px(0.0, 0.0);
        assert!(close(lat, PI / 2.0));
    }

    #[test]
    fn py360convert_golden_vectors() {
        // docs/geometry.md, "ERP convention": py360convert's centres sit at integers, ours at +0.5, so
        // its erp (x, y) is our continuous (x + 0.5, y + 0.5).
        let erp = Erp::new(1024).unwrap();
        let cases = [
            (-45.0f64, 35.26439f64, 383.5f64, 155.192413f64),
            (45.0, 0.0, 639.5, 255.5),
            (30.0, -20.0, 596.833313, 312.388885),
            (76.0287, 10.728917, 727.759399, 224.982193),
        ];
        for (lon_deg, lat_deg, x, y) in cases {
            let (px, py) = erp.px_from_lonlat(lon_deg.to_radians(), lat_deg.to_radians());
            assert!((px - 0.5 - x).abs() < 1e-3, "{lon_deg}: {px} vs {x}");
            assert!((py - 0.5 - y).abs() < 1e-3, "{lat_deg}: {py} vs {y}");
        }
    }

    #[test]
    fn solid_angles_sum_to_sphere() {
        let erp = Erp::new(64).unwrap();
        let total: f64 = (0..erp.height()).map(|v| erp.pixel_solid_angle(v) * 64.0).sum();
        assert!((total - 4.0 * PI).abs() < 1e-9);
    }

    #[test]
    fn odd_or_tiny_widths_are_refused() {
        assert!(Erp::new(1023).is_err());
        assert!(Erp::new(2).is_err());
    }
}
