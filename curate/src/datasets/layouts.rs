//! The dataset layouts: each adapter turns the listing of an input folder into records,
//! claiming the files it recognises (docs/datasets.md).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use super::geometry::{SceneCovisibility, geometry_or_skip, read_covisibility, realsee_geometry};
use super::{Pose, PoseFrame, Record, Skipped, components, file_name, is_image, parent, stem};

/// Reads a pose file with `parse`; a file that is there but unreadable is named in
/// `skipped` (the panorama is kept, without a pose), never dropped silently.
fn read_pose(
    input: &Path,
    rel: &str,
    set: &BTreeSet<&str>,
    skipped: &mut Vec<Skipped>,
    parse: impl FnOnce(&str) -> Result<Pose, String>,
) -> Option<Pose> {
    if !set.contains(rel) {
        return None;
    }
    let path = input.join(rel);
    let parsed = std::fs::read_to_string(&path).map_err(|e| e.to_string()).and_then(|t| parse(&t));
    match parsed {
        Ok(mut pose) => {
            pose.file = rel.to_string();
            Some(pose)
        }
        Err(e) => {
            skipped.push(Skipped {
                path,
                reason: format!(
                    "pose file not readable ({e}); the panorama is used without a pose"
                ),
            });
            None
        }
    }
}

/// Realsee3D `extrinsics.txt`: 16 numbers, a row-major 4×4 camera-to-world matrix.
pub(super) fn parse_realsee_extrinsics(text: &str) -> Result<Pose, String> {
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse::<f64>().map_err(|_| format!("`{t}` is not a number")))
        .collect::<Result<_, _>>()?;
    if v.len() != 16 || v.iter().any(|x| !x.is_finite()) {
        return Err(format!("expected 16 finite numbers (a 4×4 matrix), found {}", v.len()));
    }
    Ok(Pose {
        frame: PoseFrame::CameraToWorld,
        matrix: v.chunks(4).map(<[f64]>::to_vec).collect(),
        location: Some([v[3], v[7], v[11]]),
        file: String::new(),
    })
}

/// Stanford2D3D `pano/pose/*_pose.json`: `camera_rt_matrix` (3×4 `[R | t]`, world to
/// camera) and `camera_location`.
pub(super) fn parse_stanford_pose(text: &str) -> Result<Pose, String> {
    #[derive(serde::Deserialize)]
    struct Raw {
        camera_rt_matrix: Vec<Vec<f64>>,
        #[serde(default)]
        camera_location: Option<[f64; 3]>,
    }
    let raw: Raw = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let m = raw.camera_rt_matrix;
    let shape_ok = (m.len() == 3 || m.len() == 4) && m.iter().all(|r| r.len() == 4);
    if !shape_ok || m.iter().flatten().any(|x| !x.is_finite()) {
        return Err("camera_rt_matrix is not a finite 3×4 (or 4×4) matrix".into());
    }
    Ok(Pose {
        frame: PoseFrame::WorldToCamera,
        matrix: m,
        location: raw.camera_location,
        file: String::new(),
    })
}

pub(super) fn synth_records(
    input: &Path,
    files: &[String],
    set: &BTreeSet<&str>,
    claimed: &mut BTreeSet<String>,
) -> Vec<Record> {
    if !set.contains("synth.json") {
        return Vec::new();
    }
    let mut out = Vec::new();
    for f in files {
        let c = components(f);
        if c.len() == 3 && (c[2] == "rgb.png" || c[2] == "rgb.jpg") {
            let dir = parent(f);
            let sem = format!("{dir}/semantic.png");
            out.push(Record {
                dataset: "synth".into(),
                scene_id: c[0].into(),
                image_id: c[1].into(),
                rgb: input.join(f),
                gt_label: set.contains(sem.as_str()).then(|| input.join(&sem)),
                gt_codec: set.contains(sem.as_str()).then(|| "synth".into()),
                pose: None,
                geometry: None,
            });
            claimed.insert(f.clone());
        }
    }
    out
}

pub(super) fn realsee_records(
    input: &Path,
    files: &[String],
    set: &BTreeSet<&str>,
    claimed: &mut BTreeSet<String>,
    skipped: &mut Vec<Skipped>,
    covisibility: &mut Vec<SceneCovisibility>,
) -> Vec<Record> {
    // scene dir -> viewpoint -> chosen panorama file
    let mut scenes: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    for f in files {
        let c = components(f);
        let n = c.len();
        if n >= 3 && c[n - 3] == "viewpoints" {
            let name = c[n - 1];
            if name.starts_with("panoImage_") && name.to_ascii_lowercase().ends_with(".jpg") {
                let scene_dir = c[..n - 3].join("/");
                let vp = c[n - 2].to_string();
                let entry =
                    scenes.entry(scene_dir).or_default().entry(vp).or_insert_with(|| f.clone());
                // Prefer the documented 1600-wide file when several sizes are present.
                if name == "panoImage_1600.jpg" {
                    *entry = f.clone();
                }
            }
        }
    }
    let mut out = Vec::new();
    for (scene_dir, vps) in scenes {
        let scene_id = if scene_dir.is_empty() {
            input
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scene".into())
        } else {
            file_name(&scene_dir).to_string()
        };
        let subset = if scene_dir.contains("synthetic") || scene_id.starts_with("synthetic_") {
            "realsee3d-synthetic"
        } else {
            "realsee3d-real"
        };
        // Native order from viewpoints.txt when present, then any others sorted.
        let list_path = sibling(&scene_dir, "viewpoints.txt");
        let listed: Vec<(usize, String)> = std::fs::read_to_string(input.join(&list_path))
            .map(|t| {
                t.lines()
                    .enumerate()
                    .map(|(i, l)| (i + 1, l.trim().to_string()))
                    .filter(|(_, l)| !l.is_empty())
                    .collect()
            })
            .unwrap_or_default();
        let listed_ids: Vec<String> = listed.iter().map(|(_, v)| v.clone()).collect();
        let order = viewpoint_order(listed, &vps, &input.join(&list_path), skipped);
        let cov_rel = sibling(&scene_dir, "covisibility.txt");
        if set.contains(cov_rel.as_str()) {
            let file = input.join(&cov_rel);
            match read_covisibility(&file, &listed_ids) {
                Ok(matrix) => covisibility.push(SceneCovisibility {
                    dataset: "realsee3d".into(),
                    scene_id: scene_id.clone(),
                    viewpoints: listed_ids,
                    matrix,
                    file,
                }),
                Err(e) => skipped
                    .push(Skipped { path: file, reason: format!("covisibility not used: {e}") }),
            }
        }
        // A viewpoint without depth in a scene whose other viewpoints have it is bad input;
        // a scene without any depth (the fixtures, a partial download) is merely without.
        let depth_expected =
            vps.values().any(|f| set.contains(format!("{}/depth_image.png", parent(f)).as_str()));
        for vp in order {
            let f = &vps[&vp];
            let ext = format!("{}/extrinsics.txt", parent(f));
            let (gt_label, gt_codec) = realsee_ground_truth(input, parent(f), set, subset);
            let pose = read_pose(input, &ext, set, skipped, parse_realsee_extrinsics);
            let rgb = input.join(f);
            let geometry = geometry_or_skip(
                realsee_geometry(input, parent(f), &rgb, pose.as_ref(), set, depth_expected),
                &input.join(parent(f)),
                skipped,
            );
            out.push(Record {
                dataset: "realsee3d".into(),
                scene_id: scene_id.clone(),
                image_id: vp.clone(),
                rgb,
                gt_label,
                gt_codec,
                pose,
                geometry,
            });
            claimed.insert(f.clone());
        }
    }
    out
}

/// A viewpoint's ground truth: the dataset's `segment.png` in its subset's label space, or
/// the exact `semantic.png` that `curate synth --layout realsee3d` writes (synth codec).
fn realsee_ground_truth(
    input: &Path,
    vp_dir: &str,
    set: &BTreeSet<&str>,
    subset: &str,
) -> (Option<std::path::PathBuf>, Option<String>) {
    let seg = format!("{vp_dir}/segment.png");
    let synth = format!("{vp_dir}/semantic.png");
    if set.contains(seg.as_str()) {
        (Some(input.join(seg)), Some(subset.into()))
    } else if set.contains(synth.as_str()) {
        (Some(input.join(synth)), Some("synth".into()))
    } else {
        (None, None)
    }
}

/// `name` in the scene folder `scene_dir` (the input itself when empty).
fn sibling(scene_dir: &str, name: &str) -> String {
    if scene_dir.is_empty() { name.to_string() } else { format!("{scene_dir}/{name}") }
}

/// The viewpoints in `viewpoints.txt` order, then any others sorted; an entry naming no
/// panorama (a typo, a viewpoint deleted since) is said, not dropped without a word.
fn viewpoint_order(
    listed: Vec<(usize, String)>,
    vps: &BTreeMap<String, String>,
    list_path: &Path,
    skipped: &mut Vec<Skipped>,
) -> Vec<String> {
    let mut order: Vec<String> = Vec::new();
    for (line, v) in listed {
        let reason = if order.contains(&v) {
            format!("line {line}: viewpoint `{v}` is listed twice (the first is used)")
        } else if !vps.contains_key(&v) {
            format!("line {line}: viewpoint `{v}` has no viewpoints/{v}/panoImage_*.jpg")
        } else {
            order.push(v);
            continue;
        };
        skipped.push(Skipped { path: list_path.to_path_buf(), reason });
    }
    for v in vps.keys() {
        if !order.contains(v) {
            order.push(v.clone());
        }
    }
    order
}

pub(super) fn omniscenes_records(
    input: &Path,
    files: &[String],
    claimed: &mut BTreeSet<String>,
) -> Vec<Record> {
    // (split, video) -> [(n, file)]
    let mut videos: BTreeMap<(String, String), Vec<(u64, String)>> = BTreeMap::new();
    for f in files {
        let c = components(f);
        let n = c.len();
        if n >= 3 && c[n - 3].ends_with("_pano") {
            let name = c[n - 1];
            if let Some(num) = name
                .strip_prefix("seq_")
                .and_then(|s| s.strip_suffix(".jpg"))
                .and_then(|s| s.parse().ok())
            {
                let split = c[n - 3].trim_end_matches("_pano").to_string();
                videos.entry((split, c[n - 2].to_string())).or_default().push((num, f.clone()));
            }
        }
    }
    let mut name_count: BTreeMap<String, usize> = BTreeMap::new();
    for (_, v) in videos.keys() {
        *name_count.entry(v.clone()).or_default() += 1;
    }
    let mut out = Vec::new();
    for ((split, video), mut frames) in videos {
        frames.sort();
        let scene_id =
            if name_count[&video] > 1 { format!("{split}_{video}") } else { video.clone() };
        for (num, f) in frames {
            out.push(Record {
                dataset: "omniscenes".into(),
                scene_id: scene_id.clone(),
                image_id: format!("seq_{num}"),
                rgb: input.join(&f),
                gt_label: None,
                gt_codec: None,
                pose: None,
                geometry: None,
            });
            claimed.insert(f);
        }
    }
    out
}

pub(super) fn stanford_records(
    input: &Path,
    files: &[String],
    set: &BTreeSet<&str>,
    claimed: &mut BTreeSet<String>,
    skipped: &mut Vec<Skipped>,
) -> Vec<Record> {
    let mut out = Vec::new();
    for f in files {
        let c = components(f);
        let n = c.len();
        if n >= 4
            && c[n - 4].starts_with("area_")
            && c[n - 3] == "pano"
            && c[n - 2] == "rgb"
            && c[n - 1].ends_with("_rgb.png")
        {
            let area = c[n - 4];
            let base = c[n - 1].trim_end_matches("rgb.png");
            let root = c[..n - 3].join("/");
            let sem = format!("{root}/pano/semantic/{base}semantic.png");
            let pose = format!("{root}/pano/pose/{base}pose.json");
            out.push(Record {
                dataset: "stanford2d3d".into(),
                scene_id: area.into(),
                image_id: base.trim_end_matches('_').into(),
                rgb: input.join(f),
                gt_label: set.contains(sem.as_str()).then(|| input.join(&sem)),
                gt_codec: set.contains(sem.as_str()).then(|| "stanford2d3d".into()),
                pose: read_pose(input, &pose, set, skipped, parse_stanford_pose),
                geometry: None,
            });
            claimed.insert(f.clone());
        }
    }
    out
}

pub(super) fn matterport_records(
    input: &Path,
    files: &[String],
    set: &BTreeSet<&str>,
    claimed: &mut BTreeSet<String>,
) -> Vec<Record> {
    let mut out = Vec::new();
    for f in files {
        let c = components(f);
        let n = c.len();
        if n >= 3 && c[n - 2] == "rgb" && c[n - 1].ends_with(".png") {
            let scan = c[n - 3];
            let is_scan_id = scan.len() == 11 && scan.chars().all(|ch| ch.is_ascii_alphanumeric());
            let root = c[..n - 2].join("/");
            let sem = format!("{root}/semantic/{}", c[n - 1]);
            if is_scan_id && set.contains(sem.as_str()) {
                out.push(Record {
                    dataset: "matterport3d".into(),
                    scene_id: scan.into(),
                    image_id: stem(c[n - 1]).into(),
                    rgb: input.join(f),
                    gt_label: Some(input.join(&sem)),
                    gt_codec: Some("mpcat40".into()),
                    // 360FV-Matterport ships rgb/, depth/ and semantic/ only: no poses.
                    pose: None,
                    geometry: None,
                });
                claimed.insert(f.clone());
            }
        }
    }
    out
}

/// Directory names whose images are never panoramas to label.
const EXCLUDED_DIRS: &[&str] = &[
    "pretty",
    "semantic",
    "semantic_pretty",
    "semantic_visualize",
    "depth",
    "normal",
    "normals",
    "hha",
    "mask",
    "masks",
    "instance",
    "labels",
];

fn excluded_reason(rel: &str) -> Option<String> {
    let c = components(rel);
    for d in &c[..c.len().saturating_sub(1)] {
        let l = d.to_ascii_lowercase();
        if EXCLUDED_DIRS.contains(&l.as_str()) || l.starts_with("depth") || l.contains("mask") {
            return Some(format!("inside a `{d}` folder (not RGB panoramas)"));
        }
    }
    let name = file_name(rel).to_ascii_lowercase();
    let s = stem(&name);
    if s.ends_with(".label")
        || s.ends_with("_label")
        || s.ends_with(".color")
        || s.ends_with("_semantic")
        || s.ends_with("_depth")
        || s.ends_with("_mask")
    {
        return Some("named like a label, depth or mask image".into());
    }
    None
}

pub(super) fn folder_records(
    input: &Path,
    files: &[String],
    set: &BTreeSet<&str>,
    skipped: &mut Vec<Skipped>,
) -> Vec<Record> {
    let mut out = Vec::new();
    for f in files.iter().filter(|f| is_image(f)) {
        if let Some(reason) = excluded_reason(f) {
            skipped.push(Skipped { path: input.join(f), reason });
            continue;
        }
        match crate::imageio::oriented_dimensions(&input.join(f)) {
            Ok((w, h)) if w == 2 * h => {}
            Ok((w, h)) => {
                skipped.push(Skipped {
                    path: input.join(f),
                    reason: format!("{w}x{h} is not 2:1, so not a full equirectangular panorama"),
                });
                continue;
            }
            // Unreadable headers still become records: the item fails with a clear message
            // (and can be fixed and rerun) instead of silently disappearing.
            Err(_) => {}
        }
        let dir = parent(f);
        let scene_id = if dir.is_empty() { "root".to_string() } else { dir.replace('/', "_") };
        let name = file_name(f);
        let label = format!(
            "{}{}.label.png",
            if dir.is_empty() { String::new() } else { format!("{dir}/") },
            stem(name)
        );
        out.push(Record {
            dataset: "folder".into(),
            scene_id,
            image_id: stem(name).into(),
            rgb: input.join(f),
            gt_label: set.contains(label.as_str()).then(|| input.join(&label)),
            gt_codec: set.contains(label.as_str()).then(|| "folder".into()),
            pose: None,
            geometry: None,
        });
    }
    out
}
