//! World points seen from another panorama: the inverse of [`crate::lift`] — a world point
//! to the camera frame of a panorama, its range, and the ERP pixel its ray falls in.

use std::f64::consts::{PI, TAU};

use crate::error::GeometryError;
use crate::lift::{PixelOrigin, RigidTransform, check_depth_len};
use crate::math::Vec3;

/// A world point as a panorama sees it: the ERP pixel its ray falls in and its range
/// (metres from the camera centre).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErpHit {
    /// Column, `0..width`.
    pub ix: u32,
    /// Row, `0..height`.
    pub iy: u32,
    /// Distance from the camera centre, metres.
    pub range_m: f64,
}

/// The ERP pixel of a camera-frame point (x right, y down, z forward; the convention of
/// [`crate::ray_in_camera_at_erp_pos`]) in a `width`×`height` panorama whose pixel rays pass
/// through `origin`: the pixel whose ray is nearest in longitude and latitude. `None` for
/// the camera centre itself (no direction) or a non-finite point.
pub fn erp_hit_of_camera_point(
    p_in_camera: Vec3,
    width: u32,
    height: u32,
    origin: PixelOrigin,
) -> Option<ErpHit> {
    let [x, y, z] = p_in_camera;
    let range_m = (x * x + y * y + z * z).sqrt();
    if !range_m.is_finite() || range_m < 1e-9 {
        return None;
    }
    let lon = x.atan2(z);
    let lat = (y / range_m).clamp(-1.0, 1.0).asin();
    // Pixel k's ray sits at position k + o; the nearest pixel to position q is
    // floor(q - o + 0.5).
    let o = match origin {
        PixelOrigin::Corner => 0.0,
        PixelOrigin::Centre => 0.5,
    };
    let qx = (lon / TAU + 0.5) * width as f64;
    let qy = (lat / PI + 0.5) * height as f64;
    let ix = ((qx - o + 0.5).floor() as i64).rem_euclid(width as i64) as u32;
    let iy = ((qy - o + 0.5).floor() as i64).clamp(0, height as i64 - 1) as u32;
    Some(ErpHit { ix, iy, range_m })
}

/// The ERP pixel and range of a world point seen from the panorama with pose
/// `world_from_camera`.
pub fn erp_hit_of_world_point(
    p_in_world: Vec3,
    camera_from_world: &RigidTransform,
    width: u32,
    height: u32,
    origin: PixelOrigin,
) -> Option<ErpHit> {
    erp_hit_of_camera_point(camera_from_world.apply(p_in_world), width, height, origin)
}

/// One panorama of a transfer: its depth (metres along the ray, row-major, `≤ 0` or not
/// finite where there is none), its size, its pose and where its pixel rays pass.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// `width × height` ranges in metres.
    pub depth_m: &'a [f32],
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The camera's pose.
    pub world_from_camera: &'a RigidTransform,
    /// The pixel convention of its depth (and of its maps).
    pub origin: PixelOrigin,
}

/// When a point another panorama lifted counts as seen by this one: this panorama's depth
/// at the pixel the point falls in must agree with the point's range to within
/// `abs_m + rel · range` (the point is the surface this panorama sees there, not something
/// behind it, nor something a nearer surface hides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Occlusion {
    /// Absolute tolerance, metres.
    pub abs_m: f64,
    /// Tolerance relative to the range.
    pub rel: f64,
}

/// For every pixel of `from`, the pixel of `to` that sees the same surface point: the pixel
/// lifted through `from`'s depth and pose, projected into `to`, and kept only when `to`'s
/// depth there agrees with the point's range ([`Occlusion`]). `None` where `from` has no
/// depth, where `to` has none, and where the point is hidden from `to` or is beyond what
/// `to` sees. Row-major indices into `to`'s pixels, one per pixel of `from`.
pub fn corresponding_pixels(
    from: &DepthView<'_>,
    to: &DepthView<'_>,
    occlusion: Occlusion,
) -> Result<Vec<Option<u32>>, GeometryError> {
    corresponding_pixels_every(from, to, occlusion, 1)
}

/// [`corresponding_pixels`] for every `step`-th pixel of `from` along each axis only
/// (`ix, iy = 0, step, 2·step, …`): row-major over that grid, `ceil(width / step)` per row.
/// `step = 1` is [`corresponding_pixels`].
pub fn corresponding_pixels_every(
    from: &DepthView<'_>,
    to: &DepthView<'_>,
    occlusion: Occlusion,
    step: u32,
) -> Result<Vec<Option<u32>>, GeometryError> {
    for v in [from, to] {
        check_depth_len(v.depth_m, v.width, v.height)?;
    }
    let step = step.max(1);
    // from's camera frame straight to to's: one transform per point.
    let to_from_from = to.world_from_camera.inverse().compose(from.world_from_camera);
    let (fw, fh) = (from.width, from.height);
    let mut out = Vec::with_capacity((fw.div_ceil(step) * fh.div_ceil(step)) as usize);
    for iy in (0..fh).step_by(step as usize) {
        for ix in (0..fw).step_by(step as usize) {
            let d = from.depth_m[(iy * fw + ix) as usize] as f64;
            if !(d.is_finite() && d > 0.0) {
                out.push(None);
                continue;
            }
            let ray = crate::ray_in_camera_from_erp_px(ix, iy, fw, fh, from.origin);
            let p = to_from_from.apply([ray[0] * d, ray[1] * d, ray[2] * d]);
            let hit = erp_hit_of_camera_point(p, to.width, to.height, to.origin);
            out.push(hit.and_then(|h| {
                let k = h.iy * to.width + h.ix;
                let seen = to.depth_m[k as usize] as f64;
                let tol = occlusion.abs_m + occlusion.rel * h.range_m;
                (seen.is_finite() && seen > 0.0 && (seen - h.range_m).abs() <= tol).then_some(k)
            }));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lift::point_in_world_from_erp_depth;

    fn pose(yaw: f64, t: Vec3) -> RigidTransform {
        let (s, c) = yaw.sin_cos();
        let rows =
            [[c, 0.0, s, t[0]], [0.0, 1.0, 0.0, t[1]], [-s, 0.0, c, t[2]], [0.0, 0.0, 0.0, 1.0]];
        RigidTransform::from_rows(&rows).unwrap()
    }

    #[test]
    fn a_lifted_pixel_projects_back_to_itself_in_both_pixel_conventions() {
        let (w, h) = (64, 32);
        let world_from_camera = pose(0.7, [1.0, -0.2, 3.0]);
        let camera_from_world = world_from_camera.inverse();
        for origin in [PixelOrigin::Corner, PixelOrigin::Centre] {
            for iy in 0..h {
                for ix in 0..w {
                    let p = point_in_world_from_erp_depth(
                        ix,
                        iy,
                        w,
                        h,
                        2.5,
                        &world_from_camera,
                        origin,
                    );
                    let hit = erp_hit_of_world_point(p, &camera_from_world, w, h, origin).unwrap();
                    // At the poles every longitude is one direction: only the row is kept.
                    let pole = origin == PixelOrigin::Corner && iy == 0;
                    assert_eq!((hit.iy, pole || hit.ix == ix), (iy, true), "{origin:?} {ix},{iy}");
                    assert!((hit.range_m - 2.5).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn a_point_seen_from_a_second_panorama_lands_where_its_direction_says() {
        // Second camera 2 m along +x of the first, same orientation: a point 2 m ahead (+z)
        // of the first camera is at 45° to the left of the second one's forward axis.
        let (w, h) = (360, 180);
        let second = pose(0.0, [2.0, 0.0, 0.0]).inverse();
        let hit =
            erp_hit_of_world_point([0.0, 0.0, 2.0], &second, w, h, PixelOrigin::Centre).unwrap();
        // lon = atan2(-2, 2) = -45° → column (−45/360 + 0.5)·360 − 0.5 → 134.5, nearest 135.
        assert_eq!((hit.ix, hit.iy), (135, 90));
        assert!((hit.range_m - 8f64.sqrt()).abs() < 1e-12);
        assert!(erp_hit_of_camera_point([0.0; 3], w, h, PixelOrigin::Centre).is_none());
    }

    #[test]
    fn every_step_th_pixel_is_the_full_map_subsampled() {
        let (w, h) = (64, 32);
        let half = [3.0, 1.5, 2.5];
        let (a, b) = (pose(0.3, [0.4, 0.1, -0.5]), pose(-1.1, [-0.8, -0.2, 0.9]));
        let (da, db) = (box_depth(&a, w, h, half), box_depth(&b, w, h, half));
        let from = DepthView {
            depth_m: &da,
            width: w,
            height: h,
            world_from_camera: &a,
            origin: PixelOrigin::Centre,
        };
        let to = DepthView { depth_m: &db, world_from_camera: &b, ..from };
        let occ = Occlusion { abs_m: 0.05, rel: 0.02 };
        let full = corresponding_pixels(&from, &to, occ).unwrap();
        for step in [2u32, 3, 5] {
            let every = corresponding_pixels_every(&from, &to, occ, step).unwrap();
            let sw = w.div_ceil(step);
            assert_eq!(every.len() as u32, sw * h.div_ceil(step));
            for (k, got) in every.iter().enumerate() {
                let (sx, sy) = (k as u32 % sw, k as u32 / sw);
                assert_eq!(*got, full[((sy * step) * w + sx * step) as usize], "step {step}");
            }
        }
        let found = full.iter().filter(|c| c.is_some()).count();
        assert!(found > (w * h / 2) as usize, "{found} of {} pixels found", w * h);
    }

    /// Range along `ray` from `c` to the walls of the box `[-hx, hx] × [-hy, hy] × [-hz, hz]`
    /// (the camera inside it).
    fn box_range(c: Vec3, ray: Vec3, half: Vec3) -> f64 {
        (0..3)
            .filter(|&a| ray[a].abs() > 1e-12)
            .map(|a| ((if ray[a] > 0.0 { half[a] } else { -half[a] }) - c[a]) / ray[a])
            .fold(f64::INFINITY, f64::min)
    }

    /// The exact depth map of a camera at `pose` inside the box `half`.
    fn box_depth(pose: &RigidTransform, w: u32, h: u32, half: Vec3) -> Vec<f32> {
        let mut d = Vec::new();
        for iy in 0..h {
            for ix in 0..w {
                let r = crate::ray_in_camera_from_erp_px(ix, iy, w, h, PixelOrigin::Centre);
                let r = pose.rotation.mul_vec(r);
                d.push(box_range(pose.translation, r, half) as f32);
            }
        }
        d
    }

    fn view<'a>(d: &'a [f32], p: &'a RigidTransform, w: u32, h: u32) -> DepthView<'a> {
        DepthView {
            depth_m: d,
            width: w,
            height: h,
            world_from_camera: p,
            origin: PixelOrigin::Centre,
        }
    }

    #[test]
    fn compose_applies_the_inner_transform_first() {
        let a = pose(0.4, [1.0, 2.0, 3.0]);
        let b = pose(-1.1, [0.5, 0.0, -2.0]);
        let p = [0.3, -0.7, 1.9];
        let (x, y) = (a.compose(&b).apply(p), a.apply(b.apply(p)));
        assert!((0..3).all(|i| (x[i] - y[i]).abs() < 1e-12), "{x:?} {y:?}");
    }

    #[test]
    fn every_wall_pixel_of_one_room_panorama_is_found_in_another_at_the_same_point() {
        let (w, h) = (128, 64);
        let half = [2.0, 1.4, 2.5];
        let a = pose(0.3, [0.2, 0.1, -0.4]);
        let b = pose(-0.9, [-1.0, -0.3, 1.1]);
        let (da, db) = (box_depth(&a, w, h, half), box_depth(&b, w, h, half));
        let tol = Occlusion { abs_m: 0.05, rel: 0.05 };
        let found = corresponding_pixels(&view(&da, &a, w, h), &view(&db, &b, w, h), tol).unwrap();
        let mut seen = 0;
        for (i, k) in found.iter().enumerate() {
            // A convex room: every surface point is in sight of every camera inside it, so
            // only pixels near the room's edges may miss the tolerance.
            let Some(k) = *k else { continue };
            seen += 1;
            let (ix, iy) = (i as u32 % w, i as u32 / w);
            let pa =
                point_in_world_from_erp_depth(ix, iy, w, h, da[i] as f64, &a, PixelOrigin::Centre);
            let (kx, ky) = (k % w, k / w);
            // The point lies in b's pixel k: the angle between b's ray to it and the ray of
            // pixel k is at most half a pixel in each direction (√2/2 px, π/h per px).
            let to_p: Vec3 = std::array::from_fn(|j| pa[j] - b.translation[j]);
            let ray_k = b.rotation.mul_vec(crate::ray_in_camera_from_erp_px(
                kx,
                ky,
                w,
                h,
                PixelOrigin::Centre,
            ));
            let n = (0..3).map(|j| to_p[j] * to_p[j]).sum::<f64>().sqrt();
            let cos = (0..3).map(|j| to_p[j] * ray_k[j]).sum::<f64>() / n;
            let angle = cos.clamp(-1.0, 1.0).acos();
            assert!(angle <= 0.71 * PI / h as f64, "pixel {ix},{iy} → {kx},{ky}: {angle} rad");
            // And b's depth there is that point's range.
            assert!((db[k as usize] as f64 - n).abs() <= tol.abs_m + tol.rel * n);
        }
        assert!(seen as f64 > 0.97 * found.len() as f64, "{seen} of {}", found.len());
    }

    #[test]
    fn a_point_hidden_behind_a_nearer_surface_or_without_depth_has_no_counterpart() {
        let (w, h) = (64, 32);
        let half = [2.0, 1.4, 2.5];
        let a = pose(0.0, [0.0, 0.0, 0.0]);
        let b = pose(0.0, [0.5, 0.0, 0.0]);
        let (mut da, mut db) = (box_depth(&a, w, h, half), box_depth(&b, w, h, half));
        let tol = Occlusion { abs_m: 0.05, rel: 0.02 };
        let before = corresponding_pixels(&view(&da, &a, w, h), &view(&db, &b, w, h), tol).unwrap();
        // The pixel straight ahead of a (forward wall) is seen by b.
        let ahead = (h / 2 * w + w / 2) as usize;
        let k = before[ahead].expect("the forward wall is in sight of both");
        // Something 0.5 m in front of b where it looks at that point hides it from b.
        db[k as usize] = 0.5;
        // And a pixel of a without depth has no counterpart.
        da[ahead + 1] = 0.0;
        let after = corresponding_pixels(&view(&da, &a, w, h), &view(&db, &b, w, h), tol).unwrap();
        assert_eq!(after[ahead], None, "occluded in b");
        assert_eq!(after[ahead + 1], None, "no depth in a");
        assert_eq!(after[ahead - 1], before[ahead - 1]);
        // Depth maps of the wrong size are refused.
        assert!(
            corresponding_pixels(&view(&da[1..], &a, w, h), &view(&db, &b, w, h), tol).is_err()
        );
    }
}
