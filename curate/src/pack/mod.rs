//! `curate pack`: a self-contained, training-ready dataset from a work directory — images at
//! the label size, labels, splits by scene, class statistics and a dataset card, in a layout
//! that a trainer's own loader reads (Hugging Face `imagefolder`, MMSegmentation, COCO
//! panoptic), or that an annotation tool imports (Pascal VOC for CVAT, Label Studio tasks),
//! with relative paths only. Only maps that are fresh under the work directory's
//! configuration are packed; the others are counted and named.

mod card;
pub mod import;
pub mod labelstudio;
mod layout;
mod mmseg;
pub mod panoptic;
pub mod shards;
pub mod split;
pub mod stats;
pub mod voc;
mod write;
mod zip;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::artifacts::ArtifactError;
use crate::config::Config;
use crate::datasets::Pose;
use crate::freshness::ItemStates;
use crate::imageio::{ImageError, decode_rgb, jpeg_rgb, png_gray, png_rgb};
use crate::pipeline::{Mode, plan};
use crate::stages::export::{LabelSource, component_instances, label_source};
use crate::stages::verify::VerifyRecord;
use crate::stages::{LoadError, StageId};
use crate::store::{StageRecord, StoreError, hash_canonical, write_atomic};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;
pub use layout::PackFormat;
use panoptic::StuffClasses;
use split::{Split, split_of};
use stats::{Counts, Tally};
pub(crate) use write::working_map;
use write::write_item;

/// The marker file of a pack: a folder holding it may be replaced by a new pack.
pub const PACK_MARKER: &str = crate::datasets::PACK_MARKER;

/// How images get into the pack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageMode {
    /// The source bytes where the source is stored upright at the label size, else the
    /// area-resized image as PNG.
    Copy,
    /// A hard link to the source (same filesystem; only where no resize is needed).
    Link,
    /// Re-encoded as JPEG (resized with the area filter where needed).
    Jpeg,
}

impl std::str::FromStr for ImageMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "copy" => Ok(ImageMode::Copy),
            "link" => Ok(ImageMode::Link),
            "jpeg" => Ok(ImageMode::Jpeg),
            _ => Err(format!("`{s}`: expected copy, link or jpeg")),
        }
    }
}

impl ImageMode {
    fn name(self) -> &'static str {
        match self {
            ImageMode::Copy => "copy",
            ImageMode::Link => "link",
            ImageMode::Jpeg => "jpeg",
        }
    }
}

/// An item's name in a pack's flat folders: `<dataset>__<scene>__<image>` (the sanitised
/// key), which `review import` maps back to the item.
pub fn item_name(key: &crate::datasets::ItemKey) -> String {
    format!("{}__{}__{}", key.dataset, key.scene, key.image)
}

/// What `curate pack` was asked for (`cli::PackArgs` holds the flags and their help).
#[derive(Debug, Clone)]
pub struct PackOptions {
    /// The pack's folder (new, empty, or an earlier pack, which is replaced).
    pub to: PathBuf,
    /// The layout.
    pub format: PackFormat,
    /// Fraction of scenes (not panoramas) in the validation split, in [0, 1].
    pub val_fraction: f64,
    /// How images get into the pack.
    pub images: ImageMode,
    /// Which map (`None`: the map the work directory exports).
    pub stage: Option<LabelSource>,
    /// JPEG quality of `ImageMode::Jpeg`, 1..=100.
    pub jpeg_quality: u8,
    /// Stuff classes for coco-panoptic (one name per line; default: the built-in list).
    pub stuff: Option<PathBuf>,
    /// label-studio: the LOCAL_FILES_DOCUMENT_ROOT Label Studio runs with, when the pack is
    /// a folder below it (default: the document root is the pack itself).
    pub label_studio_root: Option<PathBuf>,
    /// hf: the rows as parquet shards (`data/{split}-NNNNN-of-NNNNN.parquet`) instead of an
    /// imagefolder.
    pub shards: Option<shards::Shards>,
    /// With parquet shards: the largest shard file in bytes (`None`: 500 MB).
    pub shard_size: Option<u64>,
    /// With parquet shards: the card's `license`, as the user confirmed it (`None`: `other`,
    /// flagged as not confirmed).
    pub license: Option<String>,
}

/// Why a pack could not be written. Nothing is left half-written under `--to`: the pack is
/// built beside it and renamed into place.
#[derive(Debug, thiserror::Error)]
pub enum PackError {
    /// Usage: the request cannot be served as asked (exit 1).
    #[error("{0}")]
    Usage(String),
    /// The stages of the work directory could not be planned.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// `--images link` where an image must be resized.
    #[error(
        "{item}: --images link needs the source at the label size, but {source_path} is \
         {source_w}x{source_h}{turned} and the labels are {label_w}x{label_h}; set \
         export.original_size = true (and rerun `curate run`), or use --images copy|jpeg"
    )]
    LinkNeedsResize {
        /// `dataset/scene/image`.
        item: String,
        /// The source image.
        source_path: PathBuf,
        /// Its stored width.
        source_w: u32,
        /// Its stored height.
        source_h: u32,
        /// `" (stored rotated)"` when EXIF turns it.
        turned: &'static str,
        /// Label width.
        label_w: u32,
        /// Label height.
        label_h: u32,
    },
    /// A hard link could not be made.
    #[error(
        "{item}: --images link: hard-linking {from} as {to} failed: {source}. Hard links need \
         the source and --to on one filesystem; use --images copy"
    )]
    Link {
        /// `dataset/scene/image`.
        item: String,
        /// The source.
        from: PathBuf,
        /// The link.
        to: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// An artifact of an item could not be read.
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
    /// A source image or label could not be decoded or encoded.
    #[error("{item}: {source}")]
    Image {
        /// `dataset/scene/image`.
        item: String,
        /// Why.
        #[source]
        source: ImageError,
    },
    /// A label map holds a value that is no class.
    #[error(
        "{item}: the {stage} map holds label {value}, which is no class of the {classes}-class \
         vocabulary; rerun with `curate run --from match`"
    )]
    ForeignLabel {
        /// `dataset/scene/image`.
        item: String,
        /// The map.
        stage: LabelSource,
        /// The value.
        value: u8,
        /// Vocabulary size.
        classes: usize,
    },
    /// Writing the pack failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Writing a parquet shard failed.
    #[error("writing the parquet shard {path}: {source}")]
    Parquet {
        /// The shard (its temporary name).
        path: PathBuf,
        /// Why.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Serialising an index file failed.
    #[error("serialising {what}: {source}")]
    Json {
        /// Which file.
        what: &'static str,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
}

impl PackError {
    /// The exit code: 1 for what the user asked, 2 for what failed while writing.
    pub fn exit_code(&self) -> u8 {
        match self {
            PackError::Usage(_) | PackError::LinkNeedsResize { .. } => 1,
            PackError::Load(e) => e.exit_code(),
            _ => 2,
        }
    }
}

fn io_err<'a>(
    action: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    move |source| StoreError { action, path: path.to_path_buf(), source }
}

fn json_bytes<T: Serialize>(what: &'static str, v: &T) -> Result<Vec<u8>, PackError> {
    let mut b = serde_json::to_vec_pretty(v).map_err(|source| PackError::Json { what, source })?;
    b.push(b'\n');
    Ok(b)
}

/// What `curate pack` did.
#[derive(Debug, Clone, Serialize)]
pub struct PackReport {
    /// The pack's folder.
    pub to: PathBuf,
    /// Items per split.
    pub items: BTreeMap<&'static str, usize>,
    /// Scenes per split.
    pub scenes: BTreeMap<&'static str, usize>,
    /// Items left out because their map is not fresh, by reason.
    pub left_out: BTreeMap<String, usize>,
    /// The packed map.
    pub label_source: LabelSource,
    /// Parquet shards per split (`--shards parquet`).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub shards: BTreeMap<&'static str, usize>,
    /// What the user must confirm before publishing the pack (the licence), if anything.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confirm: Option<String>,
}

/// How one item's image gets into the pack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ImagePlan {
    /// The stored bytes, copied (`jpg`/`png`).
    Copy(&'static str),
    /// The stored bytes, hard-linked.
    Link(&'static str),
    /// Decoded, resized to the label size, and encoded as PNG.
    Png,
    /// Decoded, resized to the label size, and encoded as JPEG.
    Jpeg,
}

impl ImagePlan {
    fn ext(self) -> &'static str {
        match self {
            ImagePlan::Copy(e) | ImagePlan::Link(e) => e,
            ImagePlan::Png => "png",
            ImagePlan::Jpeg => "jpg",
        }
    }
}

/// An item that will be packed.
struct Item {
    states: ItemStates,
    name: String,
    split: Split,
    label_w: u32,
    label_h: u32,
    source_w: u32,
    source_h: u32,
    image: ImagePlan,
}

impl Item {
    fn key(&self) -> String {
        self.states.record.key().as_path()
    }
}

/// What writing one item gave.
struct Written {
    counts: Counts,
    segments: Vec<panoptic::SegmentInfo>,
    /// The RLE of each thing segment, by segment id (coco-panoptic).
    rles: Vec<(u32, panoptic::Rle)>,
    verify: Option<VerifyRecord>,
    /// The item's task, one line of `tasks.json` (label-studio).
    ls_task: Option<String>,
    /// The item's `SegmentationObject/` PNG for the CVAT archive (voc).
    cvat_object: Option<Vec<u8>>,
    /// The item's row, its files embedded, until it is written to a shard (hf parquet).
    row: Option<shards::Row>,
}

/// The stored extension of a source file that a reader can take as it is.
fn stored_ext(path: &Path) -> Option<&'static str> {
    let ext = path.extension()?.to_string_lossy().to_ascii_lowercase();
    match ext.as_str() {
        "jpg" | "jpeg" => Some("jpg"),
        "png" => Some("png"),
        _ => None,
    }
}

fn plan_item(states: ItemStates, config: &Config, opts: &PackOptions) -> Result<Item, PackError> {
    let record = &states.record;
    let item = record.key().as_path();
    let image_err = |source| PackError::Image { item: item.clone(), source };
    // One header read for both the stored and the oriented geometry.
    let geometry = crate::imageio::HeaderGeometry::read(&record.rgb).map_err(image_err)?;
    let (stored_w, stored_h, upright) = (geometry.width, geometry.height, geometry.upright());
    let (source_w, source_h) = geometry.oriented();
    let (label_w, label_h) = if config.export.original_size {
        (source_w, source_h)
    } else {
        (config.erp.width, config.erp.width / 2)
    };
    let as_stored =
        upright && (stored_w, stored_h) == (label_w, label_h) && stored_ext(&record.rgb).is_some();
    let image = match opts.images {
        ImageMode::Jpeg => ImagePlan::Jpeg,
        ImageMode::Copy => match stored_ext(&record.rgb) {
            Some(ext) if as_stored => ImagePlan::Copy(ext),
            _ => ImagePlan::Png,
        },
        ImageMode::Link => match stored_ext(&record.rgb) {
            Some(ext) if as_stored => ImagePlan::Link(ext),
            _ => {
                return Err(PackError::LinkNeedsResize {
                    item,
                    source_path: record.rgb.clone(),
                    source_w: stored_w,
                    source_h: stored_h,
                    turned: if upright { "" } else { " (stored rotated)" },
                    label_w,
                    label_h,
                });
            }
        },
    };
    let name = item_name(&record.key());
    let split = split_of(&record.dataset, &record.scene_id, opts.val_fraction);
    Ok(Item { states, name, split, label_w, label_h, source_w, source_h, image })
}

/// Checks that `to` may receive a pack: absent, empty, or an earlier pack.
fn check_target(to: &Path, work: &WorkDir) -> Result<(), PackError> {
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let (to_abs, work_abs) = (abs(to), abs(work.root()));
    if to_abs.starts_with(&work_abs) || work_abs.starts_with(&to_abs) {
        return Err(PackError::Usage(format!(
            "--to {} overlaps the work directory {}; write the pack elsewhere",
            to.display(),
            work.root().display()
        )));
    }
    match std::fs::read_dir(to) {
        Err(_) if !to.exists() => Ok(()),
        Err(e) => Err(PackError::Usage(format!("--to {}: {e}", to.display()))),
        Ok(mut entries) => {
            if to.join(PACK_MARKER).is_file() || entries.next().is_none() {
                Ok(())
            } else {
                Err(PackError::Usage(format!(
                    "--to {} is a folder that is neither empty nor a curate pack (no {PACK_MARKER}); \
                     choose an empty or new folder",
                    to.display()
                )))
            }
        }
    }
}

const FRACTION: &str = "expected a fraction of the scenes in [0, 1], e.g. 0.1";

/// `--license`: a Hub licence identifier as the dataset card's `license` takes it (lower
/// case letters, digits, `-`, `.`, `+`; e.g. `cc-by-nc-4.0`, `mit`, `other`).
pub fn parse_license(text: &str) -> Result<String, String> {
    let t = text.trim();
    let ok = !t.is_empty()
        && t.len() <= 64
        && t.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || "-.+".contains(c));
    if ok {
        Ok(t.to_string())
    } else {
        Err(format!(
            "`{text}` is not a licence identifier: use the Hub's, in lower case (e.g. cc-by-nc-4.0, mit, other)"
        ))
    }
}

/// `--val-fraction`: a number in [0, 1] (a negative one is refused here, not read as a flag).
pub fn parse_fraction(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(f) if (0.0..=1.0).contains(&f) => Ok(f),
        _ => Err(FRACTION.into()),
    }
}

/// Packs the work directory `work` judged with `config` (its effective configuration).
pub fn pack(work: &WorkDir, config: &Config, opts: &PackOptions) -> Result<PackReport, PackError> {
    if !(0.0..=1.0).contains(&opts.val_fraction) {
        return Err(PackError::Usage(format!("--val-fraction {}: {FRACTION}", opts.val_fraction)));
    }
    if !work.items_root().is_dir() {
        return Err(PackError::Usage(format!(
            "{} has no work/ folder: run `curate run --out {}` first",
            work.root().display(),
            work.root().display()
        )));
    }
    check_target(&opts.to, work)?;
    if opts.label_studio_root.is_some() && opts.format != PackFormat::LabelStudio {
        return Err(PackError::Usage("--label-studio-root is for --format label-studio".into()));
    }
    labelstudio::url_prefix(opts)?;
    if opts.shards.is_some() && opts.format != PackFormat::Hf {
        return Err(PackError::Usage("--shards parquet is for --format hf".into()));
    }
    if opts.shard_size.is_some() && opts.shards.is_none() {
        return Err(PackError::Usage("--shard-size is for --shards parquet".into()));
    }
    if opts.license.is_some() && opts.shards.is_none() {
        return Err(PackError::Usage(
            "--license is for the Hub card of --format hf --shards parquet".into(),
        ));
    }
    if opts.shards.is_some() && opts.images == ImageMode::Link {
        return Err(PackError::Usage(
            "--images link makes hard links, but --shards parquet embeds the image bytes in the \
             shards; use --images copy (the same bytes) or --images jpeg"
                .into(),
        ));
    }
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(PackError::Usage)?;
    let stuff = match &opts.stuff {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| PackError::Usage(format!("--stuff {}: {e}", p.display())))?;
            StuffClasses::parse(&text, &vocab, true)
                .map_err(|e| PackError::Usage(format!("--stuff {}: {e}", p.display())))?
        }
        None => {
            StuffClasses::parse(panoptic::BUILTIN_STUFF, &vocab, false).map_err(PackError::Usage)?
        }
    };
    let stages = plan(config, &Mode::Evaluate, work)?;
    let source = opts.stage.unwrap_or_else(|| label_source(config));
    let needed = match source {
        LabelSource::Verified => StageId::Verify,
        _ => StageId::Match,
    };
    if source == LabelSource::Verified && !stages.iter().any(|s| s.id() == StageId::Verify) {
        return Err(PackError::Usage(
            "--stage verified: the verifier is not part of this work directory's configuration \
             (verify.enabled = false, or no SAM3); use --stage matched"
                .into(),
        ));
    }
    if source == LabelSource::Matched && !config.sam3.enabled {
        return Err(PackError::Usage(
            "--stage matched: this work directory runs without SAM3, so it has no matched map"
                .into(),
        ));
    }
    let states: Vec<ItemStates> = work
        .known_items()
        .into_par_iter()
        .map(|r| ItemStates::evaluate(&stages, work, r))
        .collect();
    let mut left_out: BTreeMap<String, usize> = BTreeMap::new();
    let mut fresh = Vec::new();
    for s in states {
        match s.decision(needed) {
            Some(d) if d.is_fresh() => fresh.push(s),
            Some(d) => *left_out.entry(format!("{needed} {}", d.state().name())).or_default() += 1,
            None => *left_out.entry(format!("{needed} not in the pipeline")).or_default() += 1,
        }
    }
    if fresh.is_empty() {
        let why: Vec<String> = left_out.iter().map(|(k, n)| format!("{n} × {k}")).collect();
        return Err(PackError::Usage(format!(
            "nothing to pack in {}: no item has a fresh {source} map ({}); run `curate run` first",
            work.root().display(),
            if why.is_empty() { "no items".to_string() } else { why.join(", ") }
        )));
    }
    // In item order, so that the error reported is the first item's, however threads ran.
    let planned: Vec<Result<Item, PackError>> =
        fresh.into_par_iter().map(|s| plan_item(s, config, opts)).collect();
    let mut items: Vec<Item> = planned.into_iter().collect::<Result<_, _>>()?;
    items.sort_by(|a, b| a.name.cmp(&b.name));
    for pair in items.windows(2) {
        if pair[0].name == pair[1].name {
            return Err(PackError::Usage(format!(
                "{} and {} both become `{}` in the pack's flat folders; rename one scene or image",
                pair[0].key(),
                pair[1].key(),
                pair[0].name
            )));
        }
    }
    opts.format.check_images(items.iter().map(|i| (i.key(), i.image.ext())))?;
    if opts.val_fraction < 1.0 && !items.iter().any(|i| i.split == Split::Train) {
        let scenes: std::collections::BTreeSet<(&str, &str)> = items
            .iter()
            .map(|i| (i.states.record.dataset.as_str(), i.states.record.scene_id.as_str()))
            .collect();
        return Err(PackError::Usage(format!(
            "the train split would be empty: all {} scene(s) ({} panoramas) fall in validation \
             at --val-fraction {} (the split is by scene); lower --val-fraction, pack more \
             scenes, or pass --val-fraction 1 to pack everything as validation on purpose",
            scenes.len(),
            items.len(),
            opts.val_fraction
        )));
    }

    // Built beside `--to`, renamed into place at the end.
    let staging = sibling(&opts.to, "partial");
    let _ = std::fs::remove_dir_all(&staging);
    std::fs::create_dir_all(&staging).map_err(io_err("creating directory", &staging))?;
    let result = (|| {
        let write = |item: &Item| write_item(item, &staging, source, config, opts, &vocab, &stuff);
        let (written, shards) = if opts.shards.is_some() {
            let limit = opts.shard_size.unwrap_or(shards::DEFAULT_SHARD_BYTES);
            let (w, s) = shards::write_shards(&items, &staging, limit, write)?;
            (w, Some(s))
        } else {
            let written: Vec<Result<Written, PackError>> = items.par_iter().map(write).collect();
            (written.into_iter().collect::<Result<_, _>>()?, None)
        };
        let ctx = layout::IndexCtx {
            items: &items,
            written: &written,
            vocab: &vocab,
            stuff: &stuff,
            source,
            opts,
            shards: shards.as_ref(),
        };
        let report = write_index(&staging, &ctx, config, &left_out)?;
        Ok::<_, PackError>(report)
    })();
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    replace_dir(&staging, &opts.to)?;
    Ok(report)
}

fn sibling(to: &Path, what: &str) -> PathBuf {
    let name = to.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    to.with_file_name(format!(".{name}.{what}-{}", std::process::id()))
}

/// Puts the finished pack at `to`, replacing an earlier pack there.
fn replace_dir(staging: &Path, to: &Path) -> Result<(), PackError> {
    let old = sibling(to, "old");
    let had = to.exists();
    if had {
        std::fs::rename(to, &old).map_err(io_err("moving the earlier pack aside", to))?;
    }
    std::fs::rename(staging, to).map_err(io_err("renaming the new pack into place", to))?;
    if had {
        let _ = std::fs::remove_dir_all(&old);
    }
    Ok(())
}

/// The manifest line of one packed item (`manifest.jsonl`, relative paths only).
#[derive(Debug, Serialize)]
struct PackLine<'a> {
    name: &'a str,
    split: Split,
    dataset: &'a str,
    scene_id: &'a str,
    image_id: &'a str,
    image: String,
    label: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    panoptic: Option<String>,
    /// hf parquet: the shard holding the row (`image` and `label` are then the `path` of
    /// its embedded files) and the row's index in it.
    #[serde(skip_serializing_if = "Option::is_none")]
    shard: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    row: Option<usize>,
    width: u32,
    height: u32,
    source_width: u32,
    source_height: u32,
    label_source: LabelSource,
    labelled_fraction: f64,
    classes: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pose: Option<&'a Pose>,
}

/// `stats.json`.
#[derive(Debug, Serialize)]
struct StatsFile {
    label_source: LabelSource,
    ignore_index: u8,
    total: stats::SplitStats,
    splits: BTreeMap<&'static str, stats::SplitStats>,
    left_out: BTreeMap<String, usize>,
}

/// The files that describe the whole pack: splits, stats, classes, manifest, the format's
/// index files, the card and the marker.
fn write_index(
    dir: &Path,
    ctx: &layout::IndexCtx<'_>,
    config: &Config,
    left_out: &BTreeMap<String, usize>,
) -> Result<PackReport, PackError> {
    let fmt = ctx.opts.format;
    let mut total = Tally::default();
    let mut per_split: BTreeMap<Split, Tally> =
        Split::ALL.iter().map(|&s| (s, Tally::default())).collect();
    let mut names: BTreeMap<Split, String> =
        Split::ALL.iter().map(|&s| (s, String::new())).collect();
    let mut manifest = String::new();
    for (n, (item, w)) in ctx.items.iter().zip(ctx.written).enumerate() {
        let r = &item.states.record;
        total.add(&w.counts, &r.dataset, &r.scene_id);
        if let Some(t) = per_split.get_mut(&item.split) {
            t.add(&w.counts, &r.dataset, &r.scene_id);
        }
        if let Some(n) = names.get_mut(&item.split) {
            n.push_str(&item.name);
            n.push('\n');
        }
        let pixels = u64::from(item.label_w) * u64::from(item.label_h);
        let line = PackLine {
            name: &item.name,
            split: item.split,
            dataset: &r.dataset,
            scene_id: &r.scene_id,
            image_id: &r.image_id,
            image: ctx.image_rel(item),
            label: ctx.label_rel(item),
            panoptic: fmt.panoptic_rel(item.split, &item.name),
            shard: ctx.shards.map(|s| s.item_shard(n, item.split)),
            row: ctx.shards.map(|s| s.rows[n].1),
            width: item.label_w,
            height: item.label_h,
            source_width: item.source_w,
            source_height: item.source_h,
            label_source: ctx.source,
            labelled_fraction: crate::stages::round6(
                (pixels - w.counts.0[255]) as f64 / pixels.max(1) as f64,
            ),
            classes: w.counts.0[..255].iter().filter(|&&n| n > 0).count(),
            pose: r.pose.as_ref(),
        };
        manifest.push_str(
            &serde_json::to_string(&line)
                .map_err(|source| PackError::Json { what: "manifest.jsonl", source })?,
        );
        manifest.push('\n');
    }
    for (split, text) in &names {
        write_atomic(&dir.join(format!("splits/{}.txt", split.name())), text.as_bytes())?;
    }
    write_atomic(&dir.join("manifest.jsonl"), manifest.as_bytes())?;
    let classes = if fmt == PackFormat::CocoPanoptic {
        json_bytes("classes.json", &panoptic::pack_classes(ctx.vocab, ctx.stuff))?
    } else {
        crate::stages::export::classes_json(ctx.vocab)
            .map_err(|source| PackError::Json { what: "classes.json", source })?
    };
    write_atomic(&dir.join("classes.json"), &classes)?;
    let stats = StatsFile {
        label_source: ctx.source,
        ignore_index: 255,
        total: total.summary(ctx.vocab),
        splits: per_split.iter().map(|(s, t)| (s.name(), t.summary(ctx.vocab))).collect(),
        left_out: left_out.clone(),
    };
    write_atomic(&dir.join("stats.json"), &json_bytes("stats.json", &stats)?)?;
    layout::write_format_index(dir, ctx)?;
    let fingerprint = hash_canonical(config)
        .map_err(|source| PackError::Json { what: "the configuration", source })?;
    let card = card::card(ctx, &stats.total, &stats.splits, left_out, &fingerprint);
    let confirm =
        ctx.shards.filter(|_| ctx.opts.license.is_none()).map(|_| card::licence_note(ctx));
    write_atomic(&dir.join("README.md"), card.as_bytes())?;
    let marker = format!("curate {} pack\n", crate::store::TOOL_VERSION);
    write_atomic(&dir.join(PACK_MARKER), marker.as_bytes())?;
    Ok(PackReport {
        to: ctx.opts.to.clone(),
        items: stats.splits.iter().map(|(k, s)| (*k, s.items)).collect(),
        scenes: stats.splits.iter().map(|(k, s)| (*k, s.scenes)).collect(),
        left_out: left_out.clone(),
        label_source: ctx.source,
        shards: ctx
            .shards
            .map(|s| s.splits.iter().map(|(k, v)| (k.name(), v.len())).collect())
            .unwrap_or_default(),
        confirm,
    })
}
