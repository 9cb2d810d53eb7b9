//! Dataset adapters: detect a layout by its signature files and yield records in a
//! deterministic order (docs/datasets.md).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::store::sanitize_component;

/// One panorama to process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Dataset name (`synth`, `realsee3d`, `omniscenes`, `stanford2d3d`, `matterport3d`, `folder`).
    pub dataset: String,
    /// Scene identifier as the dataset names it.
    pub scene_id: String,
    /// Image identifier within the scene.
    pub image_id: String,
    /// The RGB panorama.
    pub rgb: PathBuf,
    /// Ground-truth label image, when the dataset has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_label: Option<PathBuf>,
    /// How `gt_label` is encoded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_codec: Option<String>,
    /// The camera pose, where the dataset provides one (absent: `item.json` is as before).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
    /// Depth (and its validity mask) that passed discovery's checks, where the dataset has
    /// them and a rigid pose (absent: `item.json` is as before).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<Geometry>,
}

/// Which way a pose matrix maps points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseFrame {
    /// `p_world = M · [p_camera, 1]` (Realsee3D `extrinsics.txt`).
    CameraToWorld,
    /// `p_camera = M · [p_world, 1]` (Stanford2D3D `camera_rt_matrix`).
    WorldToCamera,
}

/// A camera pose exactly as the dataset gives it: its matrix rows, which way it maps, and
/// the file it came from. Nothing is converted: each dataset's camera axes differ, and
/// `docs/datasets.md` names them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Which way `matrix` maps.
    pub frame: PoseFrame,
    /// Row-major rows: 4×4 (Realsee3D) or 3×4 `[R | t]` (Stanford2D3D).
    pub matrix: Vec<Vec<f64>>,
    /// The camera centre in world coordinates, where the dataset states it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub location: Option<[f64; 3]>,
    /// The pose file, relative to the input folder.
    pub file: String,
}

impl Record {
    /// Path-safe key `dataset/scene/image`.
    pub fn key(&self) -> ItemKey {
        ItemKey {
            dataset: sanitize_component(&self.dataset),
            scene: sanitize_component(&self.scene_id),
            image: sanitize_component(&self.image_id),
        }
    }
}

/// The sanitised identity of an item: three safe path components.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ItemKey {
    /// Dataset component.
    pub dataset: String,
    /// Scene component.
    pub scene: String,
    /// Image component.
    pub image: String,
}

impl ItemKey {
    /// `dataset/scene/image`, the form used in messages, filters and manifests.
    pub fn as_path(&self) -> String {
        format!("{}/{}/{}", self.dataset, self.scene, self.image)
    }

    /// The relative directory of the item.
    pub fn rel_dir(&self) -> PathBuf {
        PathBuf::from(&self.dataset).join(&self.scene).join(&self.image)
    }

    /// Parses `dataset/scene/image` back into a key; `None` unless it is three components
    /// that are already safe (so a key read from a file can never leave the work directory).
    pub fn parse(s: &str) -> Option<ItemKey> {
        let parts: Vec<&str> = s.split('/').collect();
        let [d, sc, i] = parts.as_slice() else { return None };
        let safe = |c: &str| sanitize_component(c) == c;
        (safe(d) && safe(sc) && safe(i)).then(|| ItemKey {
            dataset: d.to_string(),
            scene: sc.to_string(),
            image: i.to_string(),
        })
    }
}

impl std::fmt::Display for ItemKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.as_path())
    }
}

/// A dataset layout that was recognised.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Found {
    /// Dataset name.
    pub dataset: String,
    /// The signature that matched, in words.
    pub signature: String,
    /// Number of scenes.
    pub scenes: usize,
    /// Number of panoramas.
    pub images: usize,
    /// Panoramas with ground truth.
    pub with_gt: usize,
    /// Panoramas with depth and a rigid pose ([`Record::geometry`]).
    #[serde(skip_serializing_if = "is_zero")]
    pub with_geometry: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Inputs that map to one item key (only one of them could be processed).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Collision {
    /// The key, `dataset/scene/image`.
    pub key: String,
    /// The inputs.
    pub files: Vec<PathBuf>,
}

/// A file that looked relevant but was not used, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Skipped {
    /// The file.
    pub path: PathBuf,
    /// Why.
    pub reason: String,
}

/// The result of looking at an input folder.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Discovery {
    /// Layouts found, in order.
    pub found: Vec<Found>,
    /// Files passed over.
    pub skipped: Vec<Skipped>,
    /// All records, in processing order.
    pub records: Vec<Record>,
    /// Inputs that map to one item key (`discover` refuses them; `discover_listing` lists).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub collisions: Vec<Collision>,
    /// Scenes' covisibility matrices that passed their checks (Realsee3D `covisibility.txt`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub covisibility: Vec<SceneCovisibility>,
}

/// Why an input folder cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The input could not be read: missing, not permitted, a link loop (exit 2).
    #[error("input {path} cannot be read: {source}")]
    Unreadable {
        /// The input.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The input is a file, not a directory.
    #[error("input {path} is not a readable directory: {detail}")]
    NotADirectory {
        /// The input.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// Nothing recognisable under the input.
    #[error(
        "no panoramas found under {path}. Looked for: {looked_for}.{skipped} \
         Point --input at a dataset root or a folder of 2:1 equirectangular images."
    )]
    NothingFound {
        /// The input.
        path: PathBuf,
        /// The signatures tried.
        looked_for: String,
        /// Summary of skipped files.
        skipped: String,
    },
    /// `--dataset` named an unknown adapter.
    #[error("unknown dataset `{name}`; known: {known}")]
    UnknownDataset {
        /// The name given.
        name: String,
        /// Known adapters.
        known: String,
    },
    /// Inputs map to the same sanitised key.
    #[error(
        "{count} item name(s) are taken by more than one input: {list}; rename all but one of each"
    )]
    Collision {
        /// How many keys collide.
        count: usize,
        /// The keys and their files, in words.
        list: String,
    },
}

impl DatasetError {
    /// The exit code of a command that stops on it: 2 for an input that cannot be read (an
    /// I/O error), 1 for the rest (usage: nothing ran).
    pub fn exit_code(&self) -> u8 {
        match self {
            DatasetError::Unreadable { .. } => 2,
            _ => 1,
        }
    }
}

mod geometry;
mod layouts;
mod walk;

use walk::walk;

pub use geometry::{DepthMap, Geometry, SceneCovisibility, load_depth};

use layouts::{
    folder_records, matterport_records, omniscenes_records, realsee_records, stanford_records,
    synth_records,
};

/// Adapter names, in detection order.
pub const ADAPTERS: &[&str] =
    &["synth", "realsee3d", "omniscenes", "stanford2d3d", "matterport3d", "folder"];

const SIGNATURES: &[&str] = &[
    "synth: synth.json + <scene>/<image>/rgb.(png|jpg)",
    "realsee3d: **/viewpoints/<vp>/panoImage_*.jpg",
    "omniscenes: **/<split>_pano/<video>/seq_<n>.jpg",
    "stanford2d3d: **/area_*/pano/rgb/*_rgb.png",
    "matterport3d (360FV): <scan>/rgb/*.png with <scan>/semantic/*.png",
    "folder: any 2:1 .jpg/.jpeg/.png",
];

/// The file that marks a folder as a curate work directory (`--out`); discovery never
/// descends into such a folder, wherever it sits under `--input`.
pub const WORKDIR_MARKER: &str = ".curate-workdir";

/// The marker file of a `curate pack` folder (`crate::pack::PACK_MARKER`); discovery
/// never descends into a pack either: its images and label maps are no panoramas.
pub const PACK_MARKER: &str = ".curate-pack";

/// Whether `dir` is a curate work directory: it has the marker, or (work directories made
/// before the marker existed) both `work/` and `runs/`.
pub fn is_work_dir(dir: &Path) -> bool {
    dir.join(WORKDIR_MARKER).is_file() || (dir.join("work").is_dir() && dir.join("runs").is_dir())
}

pub(super) fn is_image(name: &str) -> bool {
    let l = name.to_ascii_lowercase();
    l.ends_with(".jpg") || l.ends_with(".jpeg") || l.ends_with(".png")
}

pub(super) fn parent(rel: &str) -> &str {
    rel.rsplit_once('/').map(|(p, _)| p).unwrap_or("")
}

pub(super) fn file_name(rel: &str) -> &str {
    rel.rsplit_once('/').map(|(_, n)| n).unwrap_or(rel)
}

pub(super) fn stem(name: &str) -> &str {
    name.rsplit_once('.').map(|(s, _)| s).unwrap_or(name)
}

pub(super) fn components(rel: &str) -> Vec<&str> {
    rel.split('/').collect()
}

/// Discovers the panoramas under `input`; `only` restricts to one adapter.
pub fn discover(input: &Path, only: Option<&str>) -> Result<Discovery, DatasetError> {
    discover_with(input, only, false)
}

/// [`discover`] for `curate datasets`: inputs that collide are listed in
/// [`Discovery::collisions`] instead of refused.
pub fn discover_listing(input: &Path, only: Option<&str>) -> Result<Discovery, DatasetError> {
    discover_with(input, only, true)
}

fn discover_with(
    input: &Path,
    only: Option<&str>,
    listing: bool,
) -> Result<Discovery, DatasetError> {
    if let Some(name) = only
        && !ADAPTERS.contains(&name)
    {
        return Err(DatasetError::UnknownDataset { name: name.into(), known: ADAPTERS.join(", ") });
    }
    // Records carry absolute paths: `item.json` outlives the working directory it was
    // written from (status, audit and later runs may start elsewhere).
    let absolute = std::path::absolute(input).unwrap_or_else(|_| input.to_path_buf());
    let input = absolute.as_path();
    let mut disc = Discovery::default();
    let files = walk(input, &mut disc.skipped)?;
    let set: BTreeSet<&str> = files.iter().map(String::as_str).collect();
    let wants = |name: &str| only.is_none_or(|o| o == name);
    let mut claimed: BTreeSet<String> = BTreeSet::new();

    let add = |disc: &mut Discovery, dataset: &str, signature: &str, records: Vec<Record>| {
        // A file that is empty or whose first bytes match no image format is no panorama.
        let records: Vec<Record> = records
            .into_iter()
            .filter_map(|r| match not_an_image(&r.rgb) {
                None => Some(r),
                Some(reason) => {
                    disc.skipped.push(Skipped { path: r.rgb, reason });
                    None
                }
            })
            .collect();
        if records.is_empty() {
            return;
        }
        let scenes: BTreeSet<&str> = records.iter().map(|r| r.scene_id.as_str()).collect();
        disc.found.push(Found {
            dataset: dataset.into(),
            signature: signature.into(),
            scenes: scenes.len(),
            images: records.len(),
            with_gt: records.iter().filter(|r| r.gt_label.is_some()).count(),
            with_geometry: records.iter().filter(|r| r.geometry.is_some()).count(),
        });
        disc.records.extend(records);
    };

    if wants("synth") {
        let records = synth_records(input, &files, &set, &mut claimed);
        add(&mut disc, "synth", SIGNATURES[0], records);
    }
    if wants("realsee3d") {
        let records = realsee_records(
            input,
            &files,
            &set,
            &mut claimed,
            &mut disc.skipped,
            &mut disc.covisibility,
        );
        add(&mut disc, "realsee3d", SIGNATURES[1], records);
    }
    if wants("omniscenes") {
        let records = omniscenes_records(input, &files, &mut claimed);
        add(&mut disc, "omniscenes", SIGNATURES[2], records);
    }
    if wants("stanford2d3d") {
        let records = stanford_records(input, &files, &set, &mut claimed, &mut disc.skipped);
        add(&mut disc, "stanford2d3d", SIGNATURES[3], records);
    }
    if wants("matterport3d") {
        let records = matterport_records(input, &files, &set, &mut claimed);
        add(&mut disc, "matterport3d", SIGNATURES[4], records);
    }
    // A plain folder only when no dataset layout claimed anything: inside a dataset, other
    // 2:1 images (depth, labels, masks) are not panoramas to label.
    if (only == Some("folder") || (only.is_none() && disc.records.is_empty())) && wants("folder") {
        let records = folder_records(input, &files, &set, &mut disc.skipped);
        add(&mut disc, "folder", SIGNATURES[5], records);
    }
    disc.collisions = collisions(&disc.records);
    if !listing {
        check_collisions(&disc)?;
    }
    if disc.records.is_empty() {
        let skipped = if disc.skipped.is_empty() {
            String::new()
        } else {
            let first: Vec<String> = disc
                .skipped
                .iter()
                .take(3)
                .map(|s| format!("{} ({})", s.path.display(), s.reason))
                .collect();
            format!(" Skipped {} file(s), e.g. {}.", disc.skipped.len(), first.join("; "))
        };
        return Err(DatasetError::NothingFound {
            path: input.to_path_buf(),
            looked_for: SIGNATURES.join("; "),
            skipped,
        });
    }
    Ok(disc)
}

/// Why `path` is no image file: unreadable, empty, or first bytes of no image format.
fn not_an_image(path: &Path) -> Option<String> {
    use std::io::Read;
    let mut head = [0u8; 32];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(|e| format!("not readable: {e}"));
    match n {
        Err(e) => Some(e),
        Ok(0) => Some("empty file (0 bytes)".into()),
        Ok(n) if image::guess_format(&head[..n]).is_err() => {
            Some("not an image (its first bytes match no image format)".into())
        }
        Ok(_) => None,
    }
}

/// Every set of inputs that map to one item key.
fn collisions(records: &[Record]) -> Vec<Collision> {
    let mut by_key: BTreeMap<ItemKey, Vec<PathBuf>> = BTreeMap::new();
    for r in records {
        by_key.entry(r.key()).or_default().push(r.rgb.clone());
    }
    by_key
        .into_iter()
        .filter(|(_, files)| files.len() > 1)
        .map(|(key, files)| Collision { key: key.as_path(), files })
        .collect()
}

fn check_collisions(disc: &Discovery) -> Result<(), DatasetError> {
    if disc.collisions.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = disc
        .collisions
        .iter()
        .take(10)
        .map(|c| {
            let files: Vec<String> = c.files.iter().map(|f| f.display().to_string()).collect();
            format!("{} ← {}", c.key, files.join(", "))
        })
        .collect();
    let more = disc.collisions.len().saturating_sub(10);
    Err(DatasetError::Collision {
        count: disc.collisions.len(),
        list: format!(
            "{}{}",
            list.join("; "),
            if more > 0 {
                format!("; … and {more} more (`curate datasets` lists all)")
            } else {
                String::new()
            }
        ),
    })
}

#[cfg(test)]
mod tests;
