//! The work directory (`--out`): where every file lives, the items it holds, the cached
//! source hashes, and the run records (README, "The work directory"). Every other module asks here for a
//! path instead of joining names by hand.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::datasets::{ItemKey, Record};
use crate::store::{StampedHash, StoreError, stamped_hash, write_atomic};

/// `item.json`: the dataset record an item directory was made for.
pub const ITEM_RECORD: &str = "item.json";
/// `source.json`: the source image's content hash, cached by size and mtime.
pub const SOURCE_RECORD: &str = "source.json";
/// `labels-color/`: colour previews of the labels, outside `labels/` so that nothing
/// globbing the label tree picks them up.
pub const PREVIEWS_DIR: &str = "labels-color";

/// The work directory layout.
#[derive(Debug, Clone)]
pub struct WorkDir {
    root: PathBuf,
}

impl WorkDir {
    /// A work directory rooted at `root` (created on first write).
    pub fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }

    /// `--out`.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `work/`.
    pub fn items_root(&self) -> PathBuf {
        self.root.join("work")
    }

    /// `work/<dataset>/<scene>/<image>`.
    pub fn item_dir(&self, key: &ItemKey) -> PathBuf {
        self.items_root().join(key.rel_dir())
    }

    /// `runs/`.
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join("runs")
    }

    /// `labels/`.
    pub fn labels_dir(&self) -> PathBuf {
        self.root.join("labels")
    }

    /// `audit/`.
    pub fn audit_dir(&self) -> PathBuf {
        self.root.join("audit")
    }

    /// `cache/`.
    pub fn cache_dir(&self) -> PathBuf {
        self.root.join("cache")
    }

    /// `cache/model-hashes.json`: model file hashes by size and mtime.
    pub fn model_hash_cache(&self) -> PathBuf {
        self.cache_dir().join("model-hashes.json")
    }

    /// Marks the folder as a work directory (discovery never reads one as input) and saves
    /// the run's effective configuration, both before any work: `status` and `audit` judge
    /// with the config of the run even when it was killed before it finished.
    pub fn begin_run(&self, config_toml: &str) -> Result<(), StoreError> {
        let marker = self.root.join(crate::datasets::WORKDIR_MARKER);
        if !marker.is_file() {
            let text = format!("curate {} work directory\n", crate::store::TOOL_VERSION);
            write_atomic(&marker, text.as_bytes())?;
        }
        write_atomic(&self.config_file(), config_toml.as_bytes())?;
        Ok(())
    }

    /// `config.toml`: the effective configuration of the latest run.
    pub fn config_file(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// An item's label file relative to `--out`: `labels/<dataset>/<scene>/<image>.<suffix>`.
    pub fn label_rel(key: &ItemKey, suffix: &str) -> String {
        format!("labels/{}/{}/{}.{suffix}", key.dataset, key.scene, key.image)
    }

    /// An item's colour preview relative to `--out`:
    /// `labels-color/<dataset>/<scene>/<image>.png`.
    pub fn preview_rel(key: &ItemKey) -> String {
        format!("{PREVIEWS_DIR}/{}/{}/{}.png", key.dataset, key.scene, key.image)
    }

    /// `labels-color/`.
    pub fn previews_dir(&self) -> PathBuf {
        self.root.join(PREVIEWS_DIR)
    }

    /// `labels/classes.json`.
    pub fn classes_file(&self) -> PathBuf {
        self.labels_dir().join("classes.json")
    }

    /// `labels/manifest.jsonl`.
    pub fn manifest_file(&self) -> PathBuf {
        self.labels_dir().join("manifest.jsonl")
    }

    /// Every item directory under `work/` (`dataset/scene/image`), sorted.
    pub fn item_dirs(&self) -> Vec<PathBuf> {
        let mut dirs: Vec<PathBuf> = Vec::new();
        let Ok(datasets) = std::fs::read_dir(self.items_root()) else { return dirs };
        for d in datasets.flatten() {
            for s in std::fs::read_dir(d.path()).into_iter().flatten().flatten() {
                for i in std::fs::read_dir(s.path()).into_iter().flatten().flatten() {
                    dirs.push(i.path());
                }
            }
        }
        dirs.sort();
        dirs
    }

    /// Every item of the work directory (the directories that have an `item.json`), sorted.
    pub fn known_items(&self) -> Vec<Record> {
        use rayon::prelude::*;
        self.item_dirs().par_iter().filter_map(|d| read_item(d)).collect()
    }

    /// Writes a run record `runs/<name>` and the effective config `config.toml`.
    pub fn write_run_record<T: Serialize>(
        &self,
        name: &str,
        summary: &T,
        config_toml: &str,
    ) -> Result<PathBuf, StoreError> {
        let path = self.runs_dir().join(name);
        // Run records of this shard that a killed run of it left half-written.
        if let Some(shard) = name.split("-shard-").nth(1).and_then(|r| r.rsplit_once('-')) {
            let tag = format!("-shard-{}-", shard.0);
            for entry in std::fs::read_dir(self.runs_dir()).into_iter().flatten().flatten() {
                let n = entry.file_name().to_string_lossy().into_owned();
                if n.starts_with('.') && n.ends_with(".tmp") && n.contains(&tag) {
                    let _ = std::fs::remove_file(entry.path());
                }
            }
        }
        let mut bytes = serde_json::to_vec_pretty(summary).map_err(|e| StoreError {
            action: "serialising",
            path: path.clone(),
            source: std::io::Error::other(e),
        })?;
        bytes.push(b'\n');
        write_atomic(&path, &bytes)?;
        write_atomic(&self.config_file(), config_toml.as_bytes())?;
        Ok(path)
    }

    /// The newest run record that parses, if any.
    pub fn latest_run<T: DeserializeOwned>(&self) -> Option<T> {
        let mut names: Vec<PathBuf> = std::fs::read_dir(self.runs_dir())
            .ok()?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        names.sort();
        names
            .iter()
            .rev()
            .find_map(|p| std::fs::read(p).ok().and_then(|b| serde_json::from_slice(&b).ok()))
    }
}

/// Every panorama of the scene folder `scene` in the work directory (folders with an
/// `item.json`), sorted.
pub fn scene_dirs(scene: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(scene)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join(ITEM_RECORD).is_file())
        .collect();
    out.sort();
    out
}

/// The other panoramas of `item_dir`'s scene in the work directory: `(image folder name,
/// folder)`, sorted, each with an `item.json`.
pub fn scene_siblings(item_dir: &Path) -> Vec<(String, PathBuf)> {
    let Some(scene) = item_dir.parent() else { return Vec::new() };
    scene_dirs(scene)
        .into_iter()
        .filter(|p| p != item_dir)
        .filter_map(|p| Some((p.file_name()?.to_str()?.to_string(), p)))
        .collect()
}

/// The record an item directory was made for (its `item.json`).
pub fn read_item(dir: &Path) -> Option<Record> {
    let bytes = std::fs::read(dir.join(ITEM_RECORD)).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// The content hash of an item's source image, reusing `source.json` while the file's size
/// and mtime are unchanged; with `remember`, a new hash is written back (a run does, `status`
/// does not).
pub fn source_hash(item_dir: &Path, record: &Record, remember: bool) -> Result<String, StoreError> {
    let path = item_dir.join(SOURCE_RECORD);
    let cached: Option<StampedHash> =
        std::fs::read(&path).ok().and_then(|b| serde_json::from_slice(&b).ok());
    let h = stamped_hash(&record.rgb, cached.as_ref())?;
    if remember && cached.as_ref() != Some(&h) {
        let bytes = serde_json::to_vec_pretty(&h).map_err(|e| StoreError {
            action: "serialising",
            path: path.clone(),
            source: std::io::Error::other(e),
        })?;
        write_atomic(&path, &bytes)?;
    }
    Ok(h.hash)
}
