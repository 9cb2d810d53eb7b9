//! The labelled point clouds of the packed scenes (`scenes/<dataset>/<scene>/points.ply`,
//! docs/consensus.md "The labelled 3D scene"): with the consensus map, each scene whose
//! cloud was made from exactly the consensus results being packed is copied into the pack at
//! the same relative path; a scene whose cloud is missing or older is counted, not packed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::Item;
use super::error::{PackError, io_err};
use crate::config::Config;
use crate::stages::StageId;
use crate::stages::consensus::points::{SCENES_DIR, current_cloud, scene_stamp};
use crate::workdir::{WorkDir, scene_dirs};

/// What the pack got of the scenes' clouds.
#[derive(Debug, Default)]
pub(super) struct Clouds {
    /// Packed, relative to the pack.
    pub(super) packed: Vec<String>,
    /// Scenes whose cloud is missing, or not made from the packed results.
    pub(super) missing: usize,
}

/// Copies the current cloud of every scene of `items` into `staging`.
pub(super) fn copy_clouds(
    work: &WorkDir,
    staging: &Path,
    items: &[Item],
    config: &Config,
) -> Result<Clouds, PackError> {
    // Each packed panorama's consensus fingerprint, by its item folder, grouped by scene.
    let mut scenes: BTreeMap<PathBuf, (String, String)> = BTreeMap::new();
    let mut fingerprints: BTreeMap<PathBuf, String> = BTreeMap::new();
    for item in items {
        let r = &item.states.record;
        let dir = work.item_dir(&r.key());
        if let Some(fp) = item.states.fresh().remove(&StageId::Consensus) {
            fingerprints.insert(dir.clone(), fp);
        }
        if let Some(scene) = dir.parent() {
            let key = r.key();
            scenes.insert(scene.to_path_buf(), (key.dataset, key.scene));
        }
    }
    let mut out = Clouds::default();
    for (scene_dir, (dataset, scene)) in scenes {
        // Every panorama of the scene in the work directory is in the cloud.
        let fps: Option<Vec<&String>> =
            scene_dirs(&scene_dir).iter().map(|d| fingerprints.get(d)).collect();
        let stamp = fps.map(|f| scene_stamp(&f, config.consensus.voxel_m, config.erp.width));
        let Some(ply) = stamp.and_then(|s| current_cloud(work.root(), &dataset, &scene, &s)) else {
            out.missing += 1;
            continue;
        };
        let rel = format!("{SCENES_DIR}/{dataset}/{scene}/points.ply");
        let to = staging.join(&rel);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(io_err("creating directory", parent))?;
        }
        std::fs::copy(&ply, &to).map_err(io_err("copying the point cloud", &ply))?;
        out.packed.push(rel);
    }
    Ok(out)
}
