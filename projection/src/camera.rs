//! Pinhole crop cameras: camera-frame rays ⇄ crop pixels, and their orientation in the world.

use crate::math::{Mat3, Vec3};

/// Why a world ray does not land on a crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProjectionReject {
    /// The ray points behind the camera (or sideways, z ≤ 0).
    BehindCamera,
    /// The ray projects outside the crop's pixel rectangle.
    OutOfBounds,
}

/// One perspective crop: a pinhole camera with square pixels.
///
/// `cx, cy` are in the crop's own pixel frame, where pixel `(x, y)` has its centre at
/// `(x + 0.5, y + 0.5)`. `world_from_camera` maps camera-frame rays (x right, y down,
/// z forward) to world-frame rays (x right, y up, z forward).
#[derive(Debug, Clone, PartialEq)]
pub struct PinholeCrop {
    /// Crop index, `view · rows + row`.
    pub index: u32,
    /// Azimuth view index.
    pub view: u32,
    /// Row within the view (0 = high).
    pub row: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Focal length in pixels along x.
    pub fx: f64,
    /// Focal length in pixels along y.
    pub fy: f64,
    /// Principal point x in the crop pixel frame.
    pub cx: f64,
    /// Principal point y in the crop pixel frame.
    pub cy: f64,
    /// Yaw of the view, radians, positive to the right (towards +x).
    pub yaw: f64,
    /// Pitch of the view, radians (0 for the paper's grids).
    pub pitch: f64,
    /// Rotation from camera-frame rays to world-frame rays.
    pub world_from_camera: Mat3,
}

impl PinholeCrop {
    /// Camera-frame ray (z = 1) through a continuous crop position.
    #[inline]
    pub fn ray_in_camera_from_px(&self, x_px: f64, y_px: f64) -> Vec3 {
        [(x_px - self.cx) / self.fx, (y_px - self.cy) / self.fy, 1.0]
    }

    /// World-frame ray through the centre of crop pixel `(x, y)`.
    #[inline]
    pub fn ray_in_world_from_pixel(&self, x: u32, y: u32) -> Vec3 {
        self.world_from_camera.mul_vec(self.ray_in_camera_from_px(x as f64 + 0.5, y as f64 + 0.5))
    }

    /// Continuous crop position of a camera-frame ray, or why there is none.
    #[inline]
    pub fn px_from_ray_in_camera(
        &self,
        ray_in_camera: Vec3,
    ) -> Result<(f64, f64), ProjectionReject> {
        let z = ray_in_camera[2];
        if z <= 1e-12 {
            return Err(ProjectionReject::BehindCamera);
        }
        let x = self.fx * ray_in_camera[0] / z + self.cx;
        let y = self.fy * ray_in_camera[1] / z + self.cy;
        if x >= 0.0 && y >= 0.0 && x < self.width as f64 && y < self.height as f64 {
            Ok((x, y))
        } else {
            Err(ProjectionReject::OutOfBounds)
        }
    }

    /// Crop pixel hit by a world-frame ray (nearest: the pixel whose square contains it).
    #[inline]
    pub fn pixel_from_ray_in_world(
        &self,
        ray_in_world: Vec3,
    ) -> Result<(u32, u32), ProjectionReject> {
        let ray_in_camera = self.world_from_camera.transpose().mul_vec(ray_in_world);
        let (x, y) = self.px_from_ray_in_camera(ray_in_camera)?;
        Ok(((x as u32).min(self.width - 1), (y as u32).min(self.height - 1)))
    }

    /// Unit world-frame ray through the crop's centre.
    pub fn centre_ray_in_world(&self) -> Vec3 {
        let r = self
            .world_from_camera
            .mul_vec(self.ray_in_camera_from_px(self.width as f64 / 2.0, self.height as f64 / 2.0));
        let n = crate::math::norm(r);
        [r[0] / n, r[1] / n, r[2] / n]
    }

    /// Horizontal field of view in radians.
    pub fn hfov(&self) -> f64 {
        2.0 * (self.width as f64 / 2.0 / self.fx).atan()
    }
}

/// Rotation of a camera that looks at `yaw` (positive to the right) and `pitch` (positive
/// up), with no roll: columns are the camera's right, down and forward axes in the world.
pub fn world_from_camera_yaw_pitch(yaw: f64, pitch: f64) -> Mat3 {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let forward = [cp * sy, sp, cp * cy];
    let right = [cy, 0.0, -sy];
    // down = right × forward, so (right, down, forward) is the camera's x, y, z.
    let down = [
        right[1] * forward[2] - right[2] * forward[1],
        right[2] * forward[0] - right[0] * forward[2],
        right[0] * forward[1] - right[1] * forward[0],
    ];
    Mat3::from_columns(right, down, forward)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_yaw_matches_the_spec_example() {
        let m = world_from_camera_yaw_pitch(0.0, 0.0);
        let want = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]];
        for r in 0..3 {
            for c in 0..3 {
                assert!((m.0[r][c] - want[r][c]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn positive_yaw_turns_right_and_pitch_up() {
        let m = world_from_camera_yaw_pitch(std::f64::consts::FRAC_PI_2, 0.0);
        let f = m.mul_vec([0.0, 0.0, 1.0]);
        assert!((f[0] - 1.0).abs() < 1e-12, "forward at yaw 90° is +x: {f:?}");
        let m = world_from_camera_yaw_pitch(0.0, 0.3);
        let f = m.mul_vec([0.0, 0.0, 1.0]);
        assert!(f[1] > 0.0);
        let down = m.mul_vec([0.0, 1.0, 0.0]);
        assert!(down[1] < 0.0);
    }
}
