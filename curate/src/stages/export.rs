//! Stage `export`: the training labels a panoramic segmentation trainer reads (SPEC section
//! 7): `labels/<dataset>/<scene>/<image>.png` (uint8 class id, 255 = ignore) or the panoptic
//! RGB encoding, optional colour previews, and — after the run — `classes.json` and
//! `manifest.jsonl` over every exported item.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{ItemCtx, Stage, StageError, StageId, Stats};
use crate::config::Config;
use crate::imageio::{decode_gray, png_rgb};
use crate::masks::{BitMask, components};
use crate::store::{StageRecord, StageStatus, StoreError, write_atomic};
use crate::vocab::Vocabulary;
use projection::Rgb8;

/// Which label map an item's export came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LabelSource {
    /// PanSt3R splatted (no SAM3).
    Raw,
    /// SAM3 masks with matched labels.
    Matched,
    /// After VLM verification.
    Verified,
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
pub fn classes_json(vocab: &Vocabulary) -> Vec<u8> {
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
    super::to_json(&v)
}

/// Upsamples (nearest) a row-major map to `w × h`.
fn nearest<T: Copy>(src: &[T], sw: u32, sh: u32, w: u32, h: u32) -> Vec<T> {
    let mut out = Vec::with_capacity(w as usize * h as usize);
    for y in 0..h {
        let sy = ((y as u64 * sh as u64) / h as u64) as u32;
        for x in 0..w {
            let sx = ((x as u64 * sw as u64) / w as u64) as u32;
            out.push(src[(sy * sw + sx) as usize]);
        }
    }
    out
}

/// The `export` stage.
pub struct ExportStage {
    panoptic: bool,
    color: bool,
    original_size: bool,
    source: LabelSource,
    params_json: serde_json::Value,
}

impl ExportStage {
    /// From the config; `verify_runs` says whether a verified map will exist.
    pub fn new(config: &Config, verify_runs: bool) -> Self {
        let source = if verify_runs && config.sam3.enabled {
            LabelSource::Verified
        } else if config.sam3.enabled {
            LabelSource::Matched
        } else {
            LabelSource::Raw
        };
        let e = &config.export;
        let params_json = serde_json::json!({ "export": e, "source": source, "erp": config.erp });
        Self {
            panoptic: e.format == "panoptic",
            color: e.color_preview,
            original_size: e.original_size,
            source,
            params_json,
        }
    }

    /// The label-map source this stage exports.
    pub fn source(&self) -> LabelSource {
        self.source
    }
}

impl Stage for ExportStage {
    fn id(&self) -> StageId {
        StageId::Export
    }

    fn params(&self) -> serde_json::Value {
        self.params_json.clone()
    }

    fn upstream(&self) -> Vec<StageId> {
        match self.source {
            LabelSource::Verified => vec![StageId::Match, StageId::Verify],
            _ => vec![StageId::Match],
        }
    }

    fn uses_source(&self) -> bool {
        true
    }

    fn run(
        &self,
        item: &ItemCtx<'_>,
        out: &mut crate::store::StageWriter,
    ) -> Result<Stats, StageError> {
        let erp = item.erp()?;
        let (w, h) = (erp.rgb.width(), erp.rgb.height());
        let (sem_path, inst_path) = match self.source {
            LabelSource::Raw => (item.artifact(StageId::Match, "semantic_raw.png"), None),
            LabelSource::Matched => (
                item.artifact(StageId::Match, "semantic_matched.png"),
                Some(item.artifact(StageId::Match, "instances_matched.png")),
            ),
            LabelSource::Verified => (
                item.artifact(StageId::Verify, "semantic_verified.png"),
                Some(item.artifact(StageId::Verify, "instances_verified.png")),
            ),
        };
        let sem = decode_gray(&sem_path, w, h)?;
        let mut labels = sem.as_raw().to_vec();
        let (mut ow, mut oh) = (w, h);
        if self.original_size {
            (ow, oh) = (erp.source_width, erp.source_height);
            labels = nearest(&labels, w, h, ow, oh);
        }
        let key = item.key;
        let base = format!("labels/{}/{}/{}", key.dataset, key.scene, key.image);
        let label_rel = format!("{base}.png");
        let mut instances = 0usize;
        if self.panoptic {
            let inst: Vec<u16> = match &inst_path {
                Some(p) => {
                    let img = image::open(p)
                        .map_err(|e| StageError::Item(format!("decoding {}: {e}", p.display())))?
                        .into_luma16();
                    img.into_raw()
                }
                // The raw map has no SAM3 masks: each connected component of a class is an
                // instance.
                None => {
                    let mut ids = vec![0u16; (w * h) as usize];
                    let mut next = 1u32;
                    let present: std::collections::BTreeSet<u8> =
                        sem.as_raw().iter().copied().filter(|&c| c != 255).collect();
                    for c in present {
                        let (lab, sizes) = components(&BitMask::from_labels(sem.as_raw(), w, h, c));
                        for (i, &l) in lab.iter().enumerate() {
                            if l != 0 {
                                ids[i] = (next + l - 1).min(u16::MAX as u32) as u16;
                            }
                        }
                        next += sizes.len() as u32;
                    }
                    ids
                }
            };
            let inst = if self.original_size { nearest(&inst, w, h, ow, oh) } else { inst };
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
            out.write_output(&item.root, &label_rel, &png_rgb(&label_rel, &rgb)?)?;
        } else {
            let img = projection::Gray8::from_raw(ow, oh, labels.clone())
                .map_err(|e| StageError::Item(e.to_string()))?;
            out.write_output(&item.root, &label_rel, &crate::imageio::png_gray(&label_rel, &img)?)?;
        }
        if self.color {
            let mut rgb = Rgb8::filled(ow, oh, [0; 3]);
            for (i, &c) in labels.iter().enumerate() {
                if c != 255 {
                    rgb.set_pixel(i as u32 % ow, i as u32 / ow, class_color(c as usize));
                }
            }
            let rel = format!("{base}.color.png");
            out.write_output(&item.root, &rel, &png_rgb(&rel, &rgb)?)?;
        }
        let labelled = labels.iter().filter(|&&c| c != 255).count();
        let classes: std::collections::BTreeSet<u8> =
            labels.iter().copied().filter(|&c| c != 255).collect();
        let mut stats = Stats::new();
        stats.insert("label".into(), label_rel.into());
        stats.insert("width".into(), ow.into());
        stats.insert("height".into(), oh.into());
        stats.insert("source_width".into(), erp.source_width.into());
        stats.insert("source_height".into(), erp.source_height.into());
        stats.insert("label_source".into(), serde_json::to_value(self.source).unwrap_or_default());
        stats.insert("format".into(), if self.panoptic { "panoptic" } else { "semantic" }.into());
        stats.insert(
            "labelled_fraction".into(),
            serde_json::json!((labelled as f64 / labels.len().max(1) as f64 * 1e6).round() / 1e6),
        );
        stats.insert("classes".into(), classes.len().into());
        if self.panoptic {
            stats.insert("instances".into(), instances.into());
        }
        Ok(stats)
    }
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
    /// "semantic" or "panoptic".
    pub format: String,
    /// "raw", "matched" or "verified".
    pub label_source: String,
    /// Counts of the item's stages (masks kept and removed, labelled fraction…).
    pub stats: BTreeMap<String, serde_json::Value>,
    /// Fingerprint of every stage that produced the labels.
    pub fingerprints: BTreeMap<String, String>,
}

/// The manifest line of one item from its export, match and verify records.
fn manifest_line(
    root: &Path,
    record: &crate::datasets::Record,
    fps: &BTreeMap<String, String>,
) -> Option<ManifestLine> {
    let dir = root.join("work").join(record.key().rel_dir());
    let exp = StageRecord::read(&dir.join("export")).ok().flatten()?;
    if exp.status != StageStatus::Done {
        return None;
    }
    let mut stats: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    for (name, keys) in [
        ("match", &["labelled_masks", "unlabelled_masks"][..]),
        ("verify", &["kept", "removed", "unparsed", "failed"][..]),
    ] {
        let Ok(Some(r)) = StageRecord::read(&dir.join(name)) else { continue };
        for k in keys {
            if let Some(v) = r.stats.get(*k) {
                stats.insert(format!("{name}.{k}"), v.clone());
            }
        }
    }
    for k in ["labelled_fraction", "classes", "instances"] {
        if let Some(v) = exp.stats.get(k) {
            stats.insert(k.into(), v.clone());
        }
    }
    let get = |k: &str| exp.stats.get(k).cloned().unwrap_or_default();
    let label = get("label").as_str().unwrap_or_default().trim_start_matches("labels/").to_string();
    Some(ManifestLine {
        dataset: record.dataset.clone(),
        scene_id: record.scene_id.clone(),
        image_id: record.image_id.clone(),
        // Discovery makes record paths absolute, so this makes no system call.
        source: std::path::absolute(&record.rgb)
            .unwrap_or_else(|_| record.rgb.clone())
            .display()
            .to_string(),
        label,
        width: get("width").as_u64().unwrap_or(0) as u32,
        height: get("height").as_u64().unwrap_or(0) as u32,
        format: get("format").as_str().unwrap_or_default().into(),
        label_source: get("label_source").as_str().unwrap_or_default().into(),
        stats,
        fingerprints: fps.clone(),
    })
}

/// Writes `labels/classes.json` and `labels/manifest.jsonl` for `items` (records with the
/// fingerprints of their fresh stages), sorted by dataset, scene and image.
pub fn write_manifest(
    root: &Path,
    vocab: &Vocabulary,
    items: &[(crate::datasets::Record, BTreeMap<String, String>)],
) -> Result<usize, StoreError> {
    let labels = root.join("labels");
    write_atomic(&labels.join("classes.json"), &classes_json(vocab))?;
    use rayon::prelude::*;
    let mut lines: Vec<ManifestLine> =
        items.par_iter().filter_map(|(record, fps)| manifest_line(root, record, fps)).collect();
    lines.sort_by(|a, b| {
        (&a.dataset, &a.scene_id, &a.image_id).cmp(&(&b.dataset, &b.scene_id, &b.image_id))
    });
    let mut text = String::new();
    for l in &lines {
        text.push_str(&serde_json::to_string(l).unwrap_or_default());
        text.push('\n');
    }
    write_atomic(&labels.join("manifest.jsonl"), text.as_bytes())?;
    Ok(lines.len())
}
