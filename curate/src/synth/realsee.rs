//! `curate synth --layout realsee3d`: the rooms as Realsee3D scenes — per viewpoint an
//! ERP panorama, an exact 16-bit depth map with its scale, an exact camera-to-world pose,
//! and per scene `viewpoints.txt` and `covisibility.txt` (docs/datasets.md).

use std::path::Path;

use projection::{Mat3, PixelOrigin, RigidTransform, ray_in_camera_from_erp_px};

use super::render::{Lighting, RenderedView, range_along, render_view};
use super::scene::{Rng, Scene};

/// `metres = value / DEPTH_SCALE`: 0.25 mm steps, 16.4 m at most (a synthetic room's
/// diagonal is under 10.5 m).
pub const DEPTH_SCALE: f64 = 4000.0;

/// One viewpoint of a scene: where it stands, how it is turned, how it is lit.
#[derive(Debug, Clone)]
pub struct Viewpoint {
    /// The viewpoint id (`0`, `1`, … as Realsee3D's synthetic scenes name them).
    pub id: String,
    /// Camera centre, room frame (x right, y up, z forward, floor at y = 0).
    pub camera_in_room: [f64; 3],
    /// Yaw about the vertical axis (radians).
    pub yaw: f64,
    /// The view's light.
    pub lighting: Lighting,
}

/// The room frame has y up; the Realsee3D camera frame has y down (x right, z forward). The
/// exported world frame is the room frame with y flipped (y down, ceiling at y = −height),
/// so that camera-to-world is a rotation about y and a translation: rigid, det +1.
fn world_from_room(p: [f64; 3]) -> [f64; 3] {
    [p[0], -p[1], p[2]]
}

impl Viewpoint {
    /// `p_world = world_from_camera · p_camera` in the exported (y-down) world frame.
    pub fn world_from_camera(&self) -> RigidTransform {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        RigidTransform {
            rotation: Mat3([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]),
            translation: world_from_room(self.camera_in_room),
        }
    }

    /// Camera-frame directions to room-frame directions (the y flip after the rotation).
    fn room_from_camera(&self) -> Mat3 {
        let r = self.world_from_camera().rotation.0;
        Mat3([r[0], [-r[1][0], -r[1][1], -r[1][2]], r[2]])
    }

    /// The 4×4 `extrinsics.txt` rows.
    pub fn extrinsics_rows(&self) -> [[f64; 4]; 4] {
        let t = self.world_from_camera();
        let r = t.rotation.0;
        let p = t.translation;
        [
            [r[0][0], r[0][1], r[0][2], p[0]],
            [r[1][0], r[1][1], r[1][2], p[1]],
            [r[2][0], r[2][1], r[2][2], p[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}

/// The viewpoints of a scene: its camera positions, each turned and lit by its own seeded
/// draw (a generator of its own, so the curate layout's scenes are unchanged).
pub fn viewpoints(scene: &Scene, seed: u64, index: u32) -> Vec<Viewpoint> {
    let mut rng = Rng::new(seed ^ 0x5EA1_5EE3_D000_0000 ^ (index as u64).wrapping_mul(0x9E37_79B9));
    let [w, h, d] = scene.room;
    scene
        .cameras
        .iter()
        .enumerate()
        .map(|(k, &c)| {
            let yaw = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            let light = [rng.range(-w / 3.0, w / 3.0), h - 0.3, rng.range(-d / 3.0, d / 3.0)];
            // A warm or cool cast of up to ±9% per channel: enough to move a colour-based
            // model's decisions differently in each view.
            let white = [rng.range(0.91, 1.09), rng.range(0.95, 1.05), rng.range(0.91, 1.09)];
            Viewpoint {
                id: k.to_string(),
                camera_in_room: c,
                yaw,
                lighting: Lighting { light, white },
            }
        })
        .collect()
}

/// Renders a viewpoint.
pub fn render_viewpoint(scene: &Scene, vp: &Viewpoint, width: u32) -> RenderedView {
    render_view(scene, vp.camera_in_room, &vp.room_from_camera(), &vp.lighting, width)
}

/// The 16-bit depth values of a range map (`round(range · DEPTH_SCALE)`, 0 for no hit).
pub fn depth_u16(range_m: &[f64]) -> Vec<u16> {
    range_m
        .iter()
        .map(|&t| {
            if t.is_finite() && t > 0.0 { (t * DEPTH_SCALE).round().min(65535.0) as u16 } else { 0 }
        })
        .collect()
}

/// The share of `from`'s pixels (every `step`-th row and column) whose surface point `to`
/// sees unoccluded: Realsee3D's covisibility, computed exactly from the scene.
pub fn covisibility(
    scene: &Scene,
    from: (&Viewpoint, &RenderedView),
    to: &Viewpoint,
    width: u32,
    step: u32,
) -> f64 {
    let (vp, view) = from;
    let (w, h) = (width, width / 2);
    let room_from_camera = vp.room_from_camera();
    let (mut seen, mut total) = (0u64, 0u64);
    for iy in (0..h).step_by(step as usize) {
        for ix in (0..w).step_by(step as usize) {
            let t = view.range_m[(iy * w + ix) as usize];
            let ray = room_from_camera.mul_vec(ray_in_camera_from_erp_px(
                ix,
                iy,
                w,
                h,
                PixelOrigin::Corner,
            ));
            let c = vp.camera_in_room;
            let p = [c[0] + t * ray[0], c[1] + t * ray[1], c[2] + t * ray[2]];
            let o = to.camera_in_room;
            let v = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
            let dist = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            total += 1;
            if dist < 1e-9 {
                continue;
            }
            let dir = v.map(|x| x / dist);
            if (range_along(scene, o, dir) - dist).abs() < 1e-6 * dist.max(1.0) + 1e-6 {
                seen += 1;
            }
        }
    }
    if total == 0 { 0.0 } else { seen as f64 / total as f64 }
}

/// The text of `extrinsics.txt`: four rows of four numbers, each printed exactly (the
/// shortest decimal that reads back as the same `f64`).
pub fn extrinsics_text(rows: &[[f64; 4]; 4]) -> String {
    rows.iter()
        .map(|r| r.iter().map(|x| format!("{x}")).collect::<Vec<_>>().join(" ") + "\n")
        .collect()
}

/// The text of `covisibility.txt`, rows and columns in viewpoint order.
pub fn covisibility_text(m: &[Vec<f64>]) -> String {
    m.iter()
        .map(|r| r.iter().map(|x| format!("{x:.6}")).collect::<Vec<_>>().join(" ") + "\n")
        .collect()
}

/// The scene folder of `scene` in the Realsee3D layout under `out`.
pub fn scene_dir(out: &Path, scene: &Scene) -> std::path::PathBuf {
    out.join(&scene.id)
}

/// Writes one scene in the Realsee3D layout and returns its viewpoints' manifest entries.
pub(super) fn write_scene(
    out: &Path,
    scene: &Scene,
    seed: u64,
    index: u32,
    width: u32,
) -> Result<Vec<super::ManifestPano>, super::SynthError> {
    use crate::imageio::{jpeg_rgb, png_gray, png_gray16};
    use crate::store::write_atomic;
    let dir = scene_dir(out, scene);
    let vps = viewpoints(scene, seed, index);
    let views: Vec<RenderedView> =
        vps.iter().map(|vp| render_viewpoint(scene, vp, width)).collect();
    let (w, h) = (width, width / 2);
    let mut entries = Vec::new();
    for (vp, view) in vps.iter().zip(&views) {
        let vdir = dir.join("viewpoints").join(&vp.id);
        write_atomic(
            &vdir.join(format!("panoImage_{w}.jpg")),
            &jpeg_rgb("rgb", &view.maps.rgb, 92)?,
        )?;
        write_atomic(
            &vdir.join("depth_image.png"),
            &png_gray16("depth", w, h, &depth_u16(&view.range_m))?,
        )?;
        write_atomic(&vdir.join("depth_scale.txt"), format!("{DEPTH_SCALE}\n").as_bytes())?;
        let rows = vp.extrinsics_rows();
        write_atomic(&vdir.join("extrinsics.txt"), extrinsics_text(&rows).as_bytes())?;
        write_atomic(&vdir.join("semantic.png"), &png_gray("semantic", &view.maps.semantic)?)?;
        write_atomic(
            &vdir.join("instance.png"),
            &png_gray16("instance", w, h, &view.maps.instance)?,
        )?;
        entries.push(super::ManifestPano {
            id: vp.id.clone(),
            camera: vp.camera_in_room,
            world_from_camera: Some(rows),
            yaw: Some(vp.yaw),
            light: Some(vp.lighting.light),
            white_balance: Some(vp.lighting.white),
        });
    }
    let ids: String = vps.iter().map(|v| format!("{}\n", v.id)).collect();
    write_atomic(&dir.join("viewpoints.txt"), ids.as_bytes())?;
    let matrix: Vec<Vec<f64>> = (0..vps.len())
        .map(|i| {
            (0..vps.len())
                .map(|j| {
                    if i == j {
                        1.0
                    } else {
                        covisibility(scene, (&vps[i], &views[i]), &vps[j], w, 4)
                    }
                })
                .collect()
        })
        .collect();
    write_atomic(&dir.join("covisibility.txt"), covisibility_text(&matrix).as_bytes())?;
    Ok(entries)
}
