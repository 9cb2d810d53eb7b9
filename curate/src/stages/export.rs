//! Stage `export`: the training labels a panoramic segmentation trainer reads (docs/curation.md,
//! "Stage `export`"): `labels/<dataset>/<scene>/<image>.png` (uint8 class id, 255 = ignore) or the panoptic
//! RGB encoding, optional colour previews, and — after the run — `classes.json` and
//! `manifest.jsonl` over every exported item.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::matching::MatchRecord;
use super::verify::VerifyRecord;
use super::{ItemCtx, LoadError, StageError, StageId, StageRun, StageSpec, Stats, round6};
use crate::artifacts;
use crate::config::{Config, ErpConfig, ExportConfig, ExportFormat};
use crate::imageio::png_rgb;
use crate::masks::{BitMask, components};
use crate::store::{StageRecord, StageStatus, StoreError, write_atomic};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;
use projection::{Rgb8, resize_nearest};

/// Which label map an item's export came from (and which `eval --stage` scores).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LabelSource {
    /// PanSt3R splatted (no SAM3).
    Raw,
    /// SAM3 masks with matched labels.
    Matched,
    /// After VLM verification.
    Verified,
}

impl LabelSource {
    /// Every map, in pipeline order.
    pub const ALL: [LabelSource; 3] =
        [LabelSource::Raw, LabelSource::Matched, LabelSource::Verified];

    /// Its name (`raw`, `matched`, `verified`).
    pub fn name(self) -> &'static str {
        match self {
            LabelSource::Raw => "raw",
            LabelSource::Matched => "matched",
            LabelSource::Verified => "verified",
        }
    }

    /// The artifact holding this map.
    pub fn artifact(self) -> &'static crate::artifacts::Artifact<crate::artifacts::GrayPng> {
        match self {
            LabelSource::Raw => &artifacts::SEMANTIC_RAW,
            LabelSource::Matched => &artifacts::SEMANTIC_MATCHED,
            LabelSource::Verified => &artifacts::SEMANTIC_VERIFIED,
        }
    }
}

impl std::fmt::Display for LabelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LabelSource {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        LabelSource::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| format!("`{s}`: expected raw, matched or verified"))
    }
}

/// A deterministic, well-spread colour per class id (golden-angle hues).
pub fn class_color(id: usize) -> [u8; 3] {
    let h = (id as f64 * 0.618_033_988_75).fract();
    let s = 0.55 + 0.45 * ((id * 7 % 3) as f64 / 2.0);
    let v = 0.95 - 0.3 * ((id * 5 % 3) as f64 / 2.0);
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    let (r, g, b) = match i as u32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0).round() as u8, (g * 255.0).round() as u8, (b * 255.0).round() as u8]
}

/// `classes.json`: the vocabulary with ids and colours.
pub fn classes_json(vocab: &Vocabulary) -> Result<Vec<u8>, serde_json::Error> {
    #[derive(Serialize)]
    struct C<'a> {
        id: usize,
        name: &'a str,
        color: [u8; 3],
    }
    let v: Vec<C<'_>> = vocab
        .names()
        .iter()
        .enumerate()
        .map(|(id, name)| C { id, name, color: class_color(id) })
        .collect();
    let mut bytes = serde_json::to_vec_pretty(&v)?;
    bytes.push(b'\n');
    Ok(bytes)
}

/// How labels are brought to the source size with `export.original_size`: nearest
/// neighbour on pixel centres ([`projection::resize_nearest`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Upsample {
    NearestCentres,
}

/// What decides the exported labels: the export keys, which map is exported, the working
/// size, how labels are upsampled and where previews go (only when there are any).
#[derive(Debug, Clone, Serialize)]
struct ExportParams {
    export: ExportConfig,
    source: LabelSource,
    erp: ErpConfig,
    #[serde(skip_serializing_if = "Option::is_none")]
    upsample: Option<Upsample>,
    /// The preview folder: its own tree, so that a loader globbing `labels/**/*.png` never
    /// picks a preview up. (Earlier exports wrote `<image>.color.png` beside the labels; the
    /// changed parameter reruns those exports, and the rerun sweeps the old previews.)
    #[serde(skip_serializing_if = "Option::is_none")]
    previews: Option<&'static str>,
}

/// What `export` records per item; the manifest line is made from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportRecord {
    /// The label file, relative to `--out` (`labels/<dataset>/<scene>/<image>.png`).
    pub label: String,
    /// Label width.
    pub width: u32,
    /// Label height.
    pub height: u32,
    /// Source panorama width on disk.
    pub source_width: u32,
    /// Source panorama height on disk.
    pub source_height: u32,
    /// Which map was exported.
    pub label_source: LabelSource,
    /// The encoding.
    pub format: ExportFormat,
    /// Fraction of labelled pixels.
    pub labelled_fraction: f64,
    /// Classes present.
    pub classes: usize,
    /// Instances (panoptic only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instances: Option<usize>,
}

/// Which map `export` writes under this configuration.
pub fn label_source(config: &Config) -> LabelSource {
    if config.sam3.enabled && config.verify.enabled {
        LabelSource::Verified
    } else if config.sam3.enabled {
        LabelSource::Matched
    } else {
        LabelSource::Raw
    }
}

/// The `export` stage's spec.
pub fn spec(config: &Config) -> Result<StageSpec, LoadError> {
    let source = label_source(config);
    let e = &config.export;
    let params = ExportParams {
        export: e.clone(),
        source,
        erp: config.erp.clone(),
        upsample: e.original_size.then_some(Upsample::NearestCentres),
        previews: e.color_preview.then_some(crate::workdir::PREVIEWS_DIR),
    };
    let upstream = match source {
        LabelSource::Verified => vec![StageId::Match, StageId::Verify],
        _ => vec![StageId::Match],
    };
    Ok(StageSpec::new(StageId::Export, params, |p, _| {
        let stage = ExportStage {
            panoptic: p.export.format == ExportFormat::Panoptic,
            color: p.export.color_preview,
            original_size: p.export.original_size,
            source: p.source,
        };
        Ok(Box::new(stage) as Box<dyn StageRun>)
    })?
    .with_source()
    .with_overrides()
    .with_upstream(upstream))
}

/// The `export` stage.
pub struct ExportStage {
    panoptic: bool,
    color: bool,
    original_size: bool,
    source: LabelSource,
}

impl StageRun for ExportStage {
    fn run(
        &self,
        item: &ItemCtx<'_>,
        out: &mut crate::store::StageWriter,
    ) -> Result<Stats, StageError> {
        let erp = item.erp()?;
        let (w, h) = (erp.rgb.width(), erp.rgb.height());
        let (sem, inst) = match self.source {
            LabelSource::Raw => (&artifacts::SEMANTIC_RAW, None),
            LabelSource::Matched => {
                (&artifacts::SEMANTIC_MATCHED, Some(&artifacts::INSTANCES_MATCHED))
            }
            LabelSource::Verified => {
                (&artifacts::SEMANTIC_VERIFIED, Some(&artifacts::INSTANCES_VERIFIED))
            }
        };
        let overrides = crate::overrides::ItemOverrides::read(&item.dir)
            .map_err(|e| StageError::item_from("reading the item's overrides", e))?;
        let mut labels = sem.read(item, w, h)?.into_raw();
        let mut composed_inst = None;
        if let Some(ov) = &overrides {
            // Without the verifier the curator's mask decisions apply here (with it, the
            // verified map already has them).
            if self.source == LabelSource::Matched && !ov.masks.is_empty() {
                let (sem, inst) = compose_with(item, ov)?;
                labels = sem;
                composed_inst = Some(inst);
            }
            ov.apply_pixels(&item.dir, &mut labels, w, h).map_err(StageError::item)?;
        }
        let sem = projection::Gray8::from_raw(w, h, labels.clone())
            .map_err(|e| StageError::item_from("the label map", e))?;
        let (mut ow, mut oh) = (w, h);
        if self.original_size {
            (ow, oh) = (erp.source_width, erp.source_height);
            labels = resize_nearest(&labels, w, h, ow, oh);
        }
        let label_rel = WorkDir::label_rel(item.key, "png");
        let mut instances = 0usize;
        if self.panoptic {
            let inst: Vec<u16> = match (&inst, composed_inst) {
                (_, Some(composed)) => composed,
                (Some(a), None) => a.read(item, w, h)?,
                (None, None) => component_instances(sem.as_raw(), w, h),
            };
            let inst = if self.original_size { resize_nearest(&inst, w, h, ow, oh) } else { inst };
            // PanSt3R's training encoding: id = instance·256 + class, as RGB R + 256·G + 65536·B,
            // so R = class and G + 256·B = instance; 0 = void.
            let mut rgb = Rgb8::filled(ow, oh, [0; 3]);
            let mut seen = std::collections::BTreeSet::new();
            for (i, (&c, &k)) in labels.iter().zip(&inst).enumerate() {
                if c == 255 || k == 0 {
                    continue;
                }
                seen.insert(k);
                let (x, y) = (i as u32 % ow, i as u32 / ow);
                rgb.set_pixel(x, y, [c, (k & 0xFF) as u8, (k >> 8) as u8]);
            }
            instances = seen.len();
            out.write_output(item.root(), &label_rel, &png_rgb(&label_rel, &rgb)?)?;
        } else {
            let img = projection::Gray8::from_raw(ow, oh, labels.clone())
                .map_err(|e| StageError::item_from("the label map", e))?;
            out.write_output(
                item.root(),
                &label_rel,
                &crate::imageio::png_gray(&label_rel, &img)?,
            )?;
        }
        if self.color {
            let mut rgb = Rgb8::filled(ow, oh, [0; 3]);
            for (i, &c) in labels.iter().enumerate() {
                if c != 255 {
                    rgb.set_pixel(i as u32 % ow, i as u32 / ow, class_color(c as usize));
                }
            }
            let rel = WorkDir::preview_rel(item.key);
            out.write_output(item.root(), &rel, &png_rgb(&rel, &rgb)?)?;
        }
        let labelled = labels.iter().filter(|&&c| c != 255).count();
        let classes: std::collections::BTreeSet<u8> =
            labels.iter().copied().filter(|&c| c != 255).collect();
        Stats::of(&ExportRecord {
            label: label_rel,
            width: ow,
            height: oh,
            source_width: erp.source_width,
            source_height: erp.source_height,
            label_source: self.source,
            format: if self.panoptic { ExportFormat::Panoptic } else { ExportFormat::Semantic },
            labelled_fraction: round6(labelled as f64 / labels.len().max(1) as f64),
            classes: classes.len(),
            instances: self.panoptic.then_some(instances),
        })
    }
}

/// The matched map recomposed with the curator's mask decisions: (classes, instances).
/// (`curate pack` composes the same way, so a pack holds what the export writes.)
pub fn compose_with(
    item: &dyn crate::artifacts::ItemView,
    ov: &crate::overrides::ItemOverrides,
) -> Result<(Vec<u8>, Vec<u16>), StageError> {
    let records = artifacts::MASKS.read(item)?;
    let matches = artifacts::MATCHES.read(item)?;
    let masks = super::sam3::decode_masks(&records)?;
    let ids: Vec<u32> = records.iter().map(|r| r.id).collect();
    let matched: Vec<Option<u32>> = matches.masks.iter().map(|m| m.label).collect();
    let mut labels = matched.clone();
    ov.apply(&ids, &matched, &mut labels);
    let (w, h) = masks.first().map_or((0, 0), |m| (m.width(), m.height()));
    let refs: Vec<&BitMask> = masks.iter().collect();
    Ok(super::matching::core::compose(&refs, &labels, w, h))
}

/// Instances of a map without SAM3 masks (the raw map): each 8-connected component of a
/// class is one, numbered from 1 class by class; 0 where unlabelled.
pub fn component_instances(sem: &[u8], w: u32, h: u32) -> Vec<u16> {
    let mut ids = vec![0u16; (w * h) as usize];
    let mut next = 1u32;
    let present: std::collections::BTreeSet<u8> =
        sem.iter().copied().filter(|&c| c != 255).collect();
    for c in present {
        let (lab, sizes) = components(&BitMask::from_labels(sem, w, h, c));
        for (i, &l) in lab.iter().enumerate() {
            if l != 0 {
                ids[i] = (next + l - 1).min(u16::MAX as u32) as u16;
            }
        }
        next += sizes.len() as u32;
    }
    ids
}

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
        source: serde_json::Error,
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
    let exp_out: ExportRecord = exp.output().map_err(typed(StageId::Export))?;
    let mut stats: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    // Counts of the stages that made these labels (a stale record of a stage this
    // configuration does not run is not theirs).
    let made_by = |stage: StageId| fps.contains_key(stage.name());
    if made_by(StageId::Match)
        && let Ok(Some(r)) = StageRecord::read(&dir.join(StageId::Match.name()))
    {
        let m: MatchRecord = r.output().map_err(typed(StageId::Match))?;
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
        let v: VerifyRecord = r.output().map_err(typed(StageId::Verify))?;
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
    for rel in r.outputs.keys() {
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
