//! The labelled 3D scene: every panorama's consensus map lifted through its depth and pose
//! into one point cloud per scene, `scenes/<dataset>/<scene>/points.ply` (binary PLY: xyz,
//! rgb, class, instance, source view), voxel-downsampled by `consensus.voxel_m`; written after
//! a run for each scene whose panoramas' consensus is fresh (docs/consensus.md, "The labelled
//! 3D scene").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{INSTANCES_CONSENSUS, SEMANTIC_CONSENSUS};
use crate::datasets::{Record, load_depth};
use crate::store::{StoreError, write_atomic};

/// `scenes/` under `--out`.
pub const SCENES_DIR: &str = "scenes";

/// One point of the cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// World position, metres (the dataset's world frame).
    pub xyz: [f32; 3],
    /// Colour from the panorama.
    pub rgb: [u8; 3],
    /// Class id (255: unlabelled).
    pub class: u8,
    /// The mask it belongs to in its source panorama (mask index + 1; 0: none).
    pub instance: u16,
    /// Its source panorama's position in the scene (image folders sorted).
    pub view: u16,
}

/// The points of one panorama: every depth pixel with a point, with the label, mask and colour
/// of the label pixel at its centre (`width × width/2` maps). Empty without depth.
fn panorama_points(
    record: &Record,
    dir: &Path,
    view: u16,
    width: u32,
) -> Result<Vec<Point>, String> {
    let Ok(d) = load_depth(record) else { return Ok(Vec::new()) };
    let (w, h) = (width, width / 2);
    let member = crate::stages::Sibling { dir: dir.to_path_buf(), name: record.key().as_path() };
    let labels = SEMANTIC_CONSENSUS.read(&member, w, h).map_err(|e| e.to_string())?;
    let inst = INSTANCES_CONSENSUS.read(&member, w, h).map_err(|e| e.to_string())?;
    let erp = projection::Erp::new(width).map_err(|e| e.to_string())?;
    let rgb = crate::imageio::load_erp(&record.rgb, erp, 0).map_err(|e| e.to_string())?.rgb;
    let world = d.world_points().map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    for (k, p) in world.iter().enumerate() {
        let Some(p) = p else { continue };
        let (lx, ly) = d.map_pixel(k as u32, w, h);
        let i = (ly * w + lx) as usize;
        let c = rgb.pixel(lx, ly);
        out.push(Point {
            xyz: [p[0] as f32, p[1] as f32, p[2] as f32],
            rgb: c,
            class: labels.as_raw()[i],
            instance: inst[i],
            view,
        });
    }
    Ok(out)
}

/// One point per voxel of edge `voxel_m`: the mean position and colour of its points, their
/// majority class (lowest id on a tie), the majority mask among the points of that class, and
/// the first source view; voxels in key order. `voxel_m = 0`: every point, in view and pixel
/// order.
pub fn downsample(points: Vec<Point>, voxel_m: f64) -> Vec<Point> {
    if voxel_m <= 0.0 {
        return points;
    }
    #[derive(Default)]
    struct Acc {
        xyz: [f64; 3],
        rgb: [u64; 3],
        n: u64,
        classes: BTreeMap<u8, u32>,
        instances: BTreeMap<(u8, u16), u32>,
        view: Option<u16>,
    }
    let mut voxels: BTreeMap<(i64, i64, i64), Acc> = BTreeMap::new();
    for p in &points {
        let key = |v: f32| (v as f64 / voxel_m).floor() as i64;
        let a = voxels.entry((key(p.xyz[0]), key(p.xyz[1]), key(p.xyz[2]))).or_default();
        for j in 0..3 {
            a.xyz[j] += p.xyz[j] as f64;
            a.rgb[j] += p.rgb[j] as u64;
        }
        a.n += 1;
        *a.classes.entry(p.class).or_default() += 1;
        *a.instances.entry((p.class, p.instance)).or_default() += 1;
        a.view.get_or_insert(p.view);
    }
    let top = |m: &BTreeMap<u8, u32>| {
        m.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0))).map(|(c, _)| *c).unwrap_or(255)
    };
    voxels
        .into_values()
        .map(|a| {
            let n = a.n as f64;
            let class = top(&a.classes);
            let instance = a
                .instances
                .iter()
                .filter(|((c, _), _)| *c == class)
                .max_by(|x, y| x.1.cmp(y.1).then(y.0.cmp(x.0)))
                .map(|((_, i), _)| *i)
                .unwrap_or(0);
            Point {
                xyz: [(a.xyz[0] / n) as f32, (a.xyz[1] / n) as f32, (a.xyz[2] / n) as f32],
                rgb: [0, 1, 2].map(|j| ((a.rgb[j] as f64 / n).round()) as u8),
                class,
                instance,
                view: a.view.unwrap_or(0),
            }
        })
        .collect()
}

/// The bytes of a binary little-endian PLY of `points`: 24 bytes a point. The mask and the
/// view are 32-bit `int`s: Open3D's reader (0.20) skips `ushort` properties.
pub fn ply_bytes(points: &[Point]) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment curate scene consensus\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty uchar red\n\
         property uchar green\nproperty uchar blue\nproperty uchar class\n\
         property int instance\nproperty int view\nend_header\n",
        points.len()
    );
    let mut out = Vec::with_capacity(header.len() + points.len() * 24);
    out.extend_from_slice(header.as_bytes());
    for p in points {
        for v in p.xyz {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&p.rgb);
        out.push(p.class);
        out.extend_from_slice(&i32::from(p.instance).to_le_bytes());
        out.extend_from_slice(&i32::from(p.view).to_le_bytes());
    }
    out
}

/// The PLY layout written (2: `int` instance and view; 1 had `ushort`, which Open3D skips).
const PLY_FORMAT: u32 = 2;

/// What a scene's cloud is made from: its panoramas' consensus fingerprints (image-folder
/// order), the voxel, the map width and the PLY layout (a cloud of an earlier layout is
/// written again).
pub fn scene_stamp(fingerprints: &[&String], voxel_m: f64, width: u32) -> String {
    crate::store::hash_canonical(&(fingerprints, voxel_m, width, PLY_FORMAT)).unwrap_or_default()
}

/// A scene's `points.ply`, where its `points.json` says it was made from `stamp`.
pub fn current_cloud(root: &Path, dataset: &str, scene: &str, stamp: &str) -> Option<PathBuf> {
    let dir = root.join(SCENES_DIR).join(dataset).join(scene);
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("points.json")).ok()?).ok()?;
    let ply = dir.join("points.ply");
    (meta["made_from"] == stamp && ply.is_file()).then_some(ply)
}

/// Writes `scenes/<dataset>/<scene>/points.ply` for a scene's panoramas (`(record, item
/// dir)`, in image-folder order) and a `points.json` naming what it was made from; a scene
/// whose `points.json` already says `stamp` is left as it is. Returns the file, and whether
/// it was written.
pub fn write_scene(
    root: &Path,
    members: &[(&Record, PathBuf)],
    width: u32,
    voxel_m: f64,
    stamp: &str,
) -> Result<(PathBuf, bool), String> {
    let Some((first, _)) = members.first() else { return Err("no panorama".into()) };
    let key = first.key();
    let dir = root.join(SCENES_DIR).join(&key.dataset).join(&key.scene);
    let ply = dir.join("points.ply");
    let meta = dir.join("points.json");
    let meta_bytes = serde_json::to_vec_pretty(&serde_json::json!({
        "made_from": stamp,
        "voxel_m": voxel_m,
        "panoramas": members.iter().map(|(r, _)| r.image_id.clone()).collect::<Vec<_>>(),
    }))
    .map_err(|e| e.to_string())?;
    // A run killed while writing left its temporaries here.
    crate::store::remove_leftover_tmp(&dir);
    if ply.is_file() && std::fs::read(&meta).ok().as_deref() == Some(&meta_bytes[..]) {
        return Ok((ply, false));
    }
    let mut points = Vec::new();
    for (view, (record, item_dir)) in members.iter().enumerate() {
        points.extend(panorama_points(record, item_dir, view as u16, width)?);
    }
    let bytes = ply_bytes(&downsample(points, voxel_m));
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let io = |e: StoreError| e.to_string();
    write_atomic(&ply, &bytes).map_err(io)?;
    write_atomic(&meta, &meta_bytes).map_err(io)?;
    Ok((ply, true))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f32, class: u8, view: u16) -> Point {
        Point { xyz: [x, 0.0, 0.0], rgb: [10, 20, 30], class, instance: class as u16, view }
    }

    #[test]
    fn a_voxel_keeps_the_mean_position_and_the_majority_class() {
        let pts = vec![p(0.01, 3, 1), p(0.03, 3, 0), p(0.02, 5, 0), p(0.51, 5, 2)];
        let d = downsample(pts, 0.1);
        assert_eq!(d.len(), 2);
        assert!((d[0].xyz[0] - 0.02).abs() < 1e-6);
        assert_eq!((d[0].class, d[0].instance, d[0].view), (3, 3, 1));
        assert_eq!((d[1].class, d[1].view), (5, 2));
        assert_eq!(downsample(vec![p(0.0, 1, 0), p(0.0, 2, 0)], 0.0).len(), 2);
    }

    #[test]
    fn the_ply_header_names_every_property_and_the_body_is_24_bytes_a_point() {
        let b = ply_bytes(&[p(1.0, 2, 3)]);
        let text = String::from_utf8_lossy(&b);
        let end = text.find("end_header\n").unwrap() + "end_header\n".len();
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(text[..end].contains("element vertex 1\n"));
        assert_eq!(b.len() - end, 24);
        assert!(text[..end].contains("property int instance\nproperty int view\n"));
        assert_eq!(&b[end..end + 4], &1.0f32.to_le_bytes());
    }
}
