//! Stage `export`: the training labels a panoramic segmentation trainer reads (docs/curation.md,
//! "Stage `export`"): `labels/<dataset>/<scene>/<image>.png` (uint8 class id, 255 = ignore) or the panoptic
//! RGB encoding, optional colour previews, and — after the run — `classes.json` and
//! `manifest.jsonl` over every exported item.

mod labels;
mod manifest;

use serde::{Deserialize, Serialize};

pub use self::labels::{LabelSource, class_color, classes_json, label_source};
pub use self::manifest::{ManifestError, remove_labels, write_manifest};
use super::consensus::{INSTANCES_CONSENSUS, SEMANTIC_CONSENSUS};
use super::matching::{INSTANCES_MATCHED, MATCHES, SEMANTIC_MATCHED, SEMANTIC_RAW};
use super::sam3::MASKS;
use super::verify::{INSTANCES_VERIFIED, SEMANTIC_VERIFIED};
use super::{
    ItemCtx, LoadError, RecordDecl, Recorded, StageError, StageId, StageRun, StageSpec, round6,
};
use crate::config::{Config, ErpConfig, ExportConfig, ExportFormat};
use crate::imageio::png_rgb;
use crate::masks::{BitMask, components};
use crate::workdir::WorkDir;
use projection::{Rgb8, resize_nearest};

/// The `export` record in `stage.json` (the manifest line is made from it).
pub static RECORD: RecordDecl<ExportRecord> = RecordDecl::new(StageId::Export);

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
        LabelSource::Consensus => vec![StageId::Match, StageId::Consensus],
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
    ) -> Result<Recorded, StageError> {
        let erp = item.erp()?;
        let (w, h) = (erp.rgb.width(), erp.rgb.height());
        let (sem, inst) = match self.source {
            LabelSource::Raw => (&SEMANTIC_RAW, None),
            LabelSource::Matched => (&SEMANTIC_MATCHED, Some(&INSTANCES_MATCHED)),
            LabelSource::Verified => (&SEMANTIC_VERIFIED, Some(&INSTANCES_VERIFIED)),
            LabelSource::Consensus => (&SEMANTIC_CONSENSUS, Some(&INSTANCES_CONSENSUS)),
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
        Ok(RECORD.record(&ExportRecord {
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
        })?)
    }
}

/// The matched map recomposed with the curator's mask decisions: (classes, instances).
/// (`curate pack` composes the same way, so a pack holds what the export writes.)
pub fn compose_with(
    item: &dyn crate::artifacts::ItemView,
    ov: &crate::overrides::ItemOverrides,
) -> Result<(Vec<u8>, Vec<u16>), StageError> {
    let records = MASKS.read(item)?;
    let matches = MATCHES.read(item)?;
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
