//! `labels/manifest.jsonl` and `labels/classes.json` over every exported item, made from
//! the typed records of its `export`, `match` and `verify` stages; removing an item's labels.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{LabelSource, RECORD as EXPORT, classes_json};
use crate::config::ExportFormat;
use crate::stages::matching::RECORD as MATCH;
use crate::stages::verify::RECORD as VERIFY;
use crate::stages::{RecordError, StageId};
use crate::store::{StageRecord, StageStatus, StoreError, write_atomic};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;

/// One line of `manifest.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestLine {
    /// Dataset.
    pub dataset: String,
    /// Scene id.
    pub scene_id: String,
    /// Image id.
    pub image_id: String,
    /// The source panorama.
    pub source: String,
    /// The label file, relative to `labels/`.
    pub label: String,
    /// Label size.
    pub width: u32,
    /// Label size.
    pub height: u32,
    /// `semantic` or `panoptic`.
    pub format: ExportFormat,
    /// `raw`, `matched` or `verified`.
    pub label_source: LabelSource,
    /// Counts of the item's stages (masks kept and removed, labelled fraction…).
    pub stats: BTreeMap<String, serde_json::Value>,
    /// Fingerprint of every stage that produced the labels.
    pub fingerprints: BTreeMap<String, String>,
    /// The camera pose, where the dataset provides one (for multi-view sampling).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<crate::datasets::Pose>,
}

/// Why the manifest could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// A stage record of an item does not read as its stage's typed record.
    #[error("{item}: the {stage} record cannot be read ({source}); rerun with `--from {stage}`")]
    Record {
        /// `dataset/scene/image`.
        item: String,
        /// The stage.
        stage: StageId,
        /// Why.
        #[source]
        source: RecordError,
    },
    /// Writing failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Serialising failed.
    #[error("serialising the manifest: {0}")]
    Serialise(#[source] serde_json::Error),
}

/// The manifest line of one item from its export, match and verify records; `None` when
/// its export is not done.
fn manifest_line(
    work: &WorkDir,
    record: &crate::datasets::Record,
    fps: &BTreeMap<String, String>,
) -> Result<Option<ManifestLine>, ManifestError> {
    let dir = work.item_dir(&record.key());
    let item = record.key().as_path();
    let Some(exp) = StageRecord::read(&dir.join(StageId::Export.name())).ok().flatten() else {
        return Ok(None);
    };
    if exp.status != StageStatus::Done {
        return Ok(None);
    }
    let typed = |stage: StageId| {
        let item = item.clone();
        move |source| ManifestError::Record { item, stage, source }
    };
    let exp_out = EXPORT.read(&exp).map_err(typed(StageId::Export))?;
    let mut stats: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    // Counts of the stages that made these labels (a stale record of a stage this
    // configuration does not run is not theirs).
    let made_by = |stage: StageId| fps.contains_key(stage.name());
    if made_by(StageId::Match)
        && let Ok(Some(r)) = StageRecord::read(&dir.join(StageId::Match.name()))
    {
        let m = MATCH.read(&r).map_err(typed(StageId::Match))?;
        for (k, v) in
            [("labelled_masks", m.labelled_masks), ("unlabelled_masks", m.unlabelled_masks)]
        {
            if let Some(v) = v {
                stats.insert(format!("match.{k}"), v.into());
            }
        }
    }
    if made_by(StageId::Verify)
        && let Ok(Some(r)) = StageRecord::read(&dir.join(StageId::Verify.name()))
    {
        let v = VERIFY.read(&r).map_err(typed(StageId::Verify))?;
        for (k, n) in [
            ("kept", v.kept),
            ("removed", v.removed),
            ("unparsed", v.unparsed),
            ("failed", v.failed),
        ] {
            stats.insert(format!("verify.{k}"), n.into());
        }
    }
    stats.insert("labelled_fraction".into(), exp_out.labelled_fraction.into());
    stats.insert("classes".into(), exp_out.classes.into());
    if let Some(n) = exp_out.instances {
        stats.insert("instances".into(), n.into());
    }
    Ok(Some(ManifestLine {
        dataset: record.dataset.clone(),
        scene_id: record.scene_id.clone(),
        image_id: record.image_id.clone(),
        // Discovery makes record paths absolute, so this makes no system call.
        source: std::path::absolute(&record.rgb)
            .unwrap_or_else(|_| record.rgb.clone())
            .display()
            .to_string(),
        label: exp_out.label.trim_start_matches("labels/").to_string(),
        width: exp_out.width,
        height: exp_out.height,
        format: exp_out.format,
        label_source: exp_out.label_source,
        stats,
        fingerprints: fps.clone(),
        pose: record.pose.clone(),
    }))
}

/// Removes the label files an item's export wrote (its record's outputs), and folders that
/// become empty: the item is no longer in the manifest.
pub fn remove_labels(work: &WorkDir, record: &crate::datasets::Record) {
    let stage_dir = work.item_dir(&record.key()).join(StageId::Export.name());
    let Ok(Some(r)) = StageRecord::read(&stage_dir) else { return };
    for rel in r.outputs() {
        let path = work.root().join(rel);
        if std::fs::remove_file(&path).is_ok() {
            let mut dir = path.parent();
            while let Some(d) = dir {
                if d == work.labels_dir()
                    || d == work.previews_dir()
                    || d == work.root()
                    || std::fs::remove_dir(d).is_err()
                {
                    break;
                }
                dir = d.parent();
            }
        }
    }
}

/// Writes `labels/classes.json` and `labels/manifest.jsonl` for `items` (records with the
/// fingerprints of their fresh stages), sorted by dataset, scene and image.
pub fn write_manifest(
    work: &WorkDir,
    vocab: &Vocabulary,
    items: &[(crate::datasets::Record, BTreeMap<String, String>)],
) -> Result<usize, ManifestError> {
    use rayon::prelude::*;
    let classes = classes_json(vocab).map_err(ManifestError::Serialise)?;
    // Under the manifest lock: temporaries beside these files are a killed writer's.
    crate::store::remove_leftover_tmp_of(&work.classes_file());
    crate::store::remove_leftover_tmp_of(&work.manifest_file());
    write_atomic(&work.classes_file(), &classes)?;
    let lines: Result<Vec<Option<ManifestLine>>, ManifestError> =
        items.par_iter().map(|(record, fps)| manifest_line(work, record, fps)).collect();
    let mut lines: Vec<ManifestLine> = lines?.into_iter().flatten().collect();
    lines.sort_by(|a, b| {
        (&a.dataset, &a.scene_id, &a.image_id).cmp(&(&b.dataset, &b.scene_id, &b.image_id))
    });
    let mut text = String::new();
    for l in &lines {
        text.push_str(&serde_json::to_string(l).map_err(ManifestError::Serialise)?);
        text.push('\n');
    }
    write_atomic(&work.manifest_file(), text.as_bytes())?;
    Ok(lines.len())
}
