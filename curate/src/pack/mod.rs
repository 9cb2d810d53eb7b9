//! `curate pack`: a self-contained, training-ready dataset from a work directory — images at
//! the label size, labels, splits by scene, class statistics and a dataset card, in a layout
//! that a trainer's own loader reads (Hugging Face `imagefolder`, MMSegmentation, COCO
//! panoptic), or that an annotation tool imports (Pascal VOC for CVAT, Label Studio tasks),
//! with relative paths only. Only maps that are fresh under the work directory's
//! configuration are packed; the others are counted and named.

mod card;
mod checks;
mod clouds;
mod error;
pub mod import;
mod index;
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

use crate::config::Config;
use crate::freshness::ItemStates;
use crate::imageio::{decode_rgb, jpeg_rgb, png_gray, png_rgb};
use crate::pipeline::plan;
use crate::stages::StageId;
use crate::stages::export::{LabelSource, component_instances, label_source};
use crate::stages::verify::VerifyRecord;
use crate::store::{StageRecord, write_atomic};
use crate::vocab::Vocabulary;
use crate::workdir::WorkDir;
pub use error::PackError;
use error::{io_err, json_bytes};
pub use layout::PackFormat;
use panoptic::StuffClasses;
use split::{Split, split_of};
use stats::Counts;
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
    /// Scene point clouds packed (`scenes/<dataset>/<scene>/points.ply`; the consensus map).
    #[serde(skip_serializing_if = "is_zero")]
    pub point_clouds: usize,
    /// Packed scenes whose point cloud is missing or not made from the packed results.
    #[serde(skip_serializing_if = "is_zero")]
    pub point_clouds_missing: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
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
    checks::options(work, opts)?;
    let vocab = Vocabulary::load(&config.vocabulary.classes).map_err(PackError::Usage)?;
    let stuff = stuff_classes(opts, &vocab)?;
    let stages = plan(config, work)?;
    let source = opts.stage.unwrap_or_else(|| label_source(config));
    let needed = source.stage();
    checks::source(config, &stages, source)?;
    let states: Vec<ItemStates> = work
        .known_items()
        .into_par_iter()
        .map(|r| ItemStates::evaluate(&stages, work, r))
        .collect();
    let (fresh, left_out) = fresh_items(work, states, needed, source)?;
    // In item order, so that the error reported is the first item's, however threads ran.
    let planned: Vec<Result<Item, PackError>> =
        fresh.into_par_iter().map(|s| plan_item(s, config, opts)).collect();
    let mut items: Vec<Item> = planned.into_iter().collect::<Result<_, _>>()?;
    items.sort_by(|a, b| a.name.cmp(&b.name));
    checks::items(&items, opts)?;
    let built = Built { items: &items, source, vocab: &vocab, stuff: &stuff };
    // Built beside `--to`, renamed into place at the end.
    let staging = sibling(&opts.to, "partial");
    let _ = std::fs::remove_dir_all(&staging);
    std::fs::create_dir_all(&staging).map_err(io_err("creating directory", &staging))?;
    let built_and_clouds = build(&staging, &built, config, opts, &left_out).and_then(|mut r| {
        // The consensus map's scenes carry their labelled point clouds.
        if source == LabelSource::Consensus {
            let c = clouds::copy_clouds(work, &staging, &items, config)?;
            (r.point_clouds, r.point_clouds_missing) = (c.packed.len(), c.missing);
        }
        Ok(r)
    });
    let report = match built_and_clouds {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    replace_dir(&staging, &opts.to)?;
    Ok(report)
}

/// The stuff classes of coco-panoptic: `--stuff`, else the built-in list.
fn stuff_classes(opts: &PackOptions, vocab: &Vocabulary) -> Result<StuffClasses, PackError> {
    Ok(match &opts.stuff {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| PackError::Usage(format!("--stuff {}: {e}", p.display())))?;
            StuffClasses::parse(&text, vocab, true)
                .map_err(|e| PackError::Usage(format!("--stuff {}: {e}", p.display())))?
        }
        None => {
            StuffClasses::parse(panoptic::BUILTIN_STUFF, vocab, false).map_err(PackError::Usage)?
        }
    })
}

/// The items whose `needed` stage is fresh, and how many were left out for what reason;
/// an error when none is.
fn fresh_items(
    work: &WorkDir,
    states: Vec<ItemStates>,
    needed: StageId,
    source: LabelSource,
) -> Result<(Vec<ItemStates>, BTreeMap<String, usize>), PackError> {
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
    Ok((fresh, left_out))
}

/// What every item's files are written from.
struct Built<'a> {
    items: &'a [Item],
    source: LabelSource,
    vocab: &'a Vocabulary,
    stuff: &'a StuffClasses,
}

/// Writes the items (as files or parquet shards) and the pack's index into `staging`.
fn build(
    staging: &Path,
    b: &Built<'_>,
    config: &Config,
    opts: &PackOptions,
    left_out: &BTreeMap<String, usize>,
) -> Result<PackReport, PackError> {
    let (items, source, vocab, stuff) = (b.items, b.source, b.vocab, b.stuff);
    let write = |item: &Item| write_item(item, staging, source, config, opts, vocab, stuff);
    let (written, shards) = if opts.shards.is_some() {
        let limit = opts.shard_size.unwrap_or(shards::DEFAULT_SHARD_BYTES);
        let (w, s) = shards::write_shards(items, staging, limit, write)?;
        (w, Some(s))
    } else {
        let written: Vec<Result<Written, PackError>> = items.par_iter().map(write).collect();
        (written.into_iter().collect::<Result<_, _>>()?, None)
    };
    let ctx = layout::IndexCtx {
        items,
        written: &written,
        vocab,
        stuff,
        source,
        opts,
        shards: shards.as_ref(),
    };
    index::write_index(staging, &ctx, config, left_out)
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
