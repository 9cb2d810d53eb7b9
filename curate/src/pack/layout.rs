//! The three layouts: where each file of a pack goes, and the index files each framework's
//! own loader reads (`metadata.jsonl` and `id2label.json` for Hugging Face `imagefolder`;
//! `panoptic_{train,val}.json` for COCO panoptic; MMSegmentation needs none; VOC's lists and
//! label map; Label Studio's tasks and labelling config).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::panoptic::{self, SegmentInfo, StuffClasses};
use super::shards::ShardLayout;
use super::split::Split;
use super::{Item, PackError, PackOptions, Written, json_bytes};
use crate::stages::export::LabelSource;
use crate::store::write_atomic;
use crate::vocab::Vocabulary;

/// A pack's layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PackFormat {
    /// Hugging Face `datasets` imagefolder: `{train,validation}/{images,labels}/`,
    /// `metadata.jsonl`.
    Hf,
    /// MMSegmentation: `img_dir/{train,val}/`, `ann_dir/{train,val}/`, identical stems.
    Mmseg,
    /// COCO panoptic: `{train,val}/`, `annotations/panoptic_{train,val}{.json,/}`.
    CocoPanoptic,
    /// Pascal VOC segmentation (CVAT's "Segmentation mask 1.1"): `JPEGImages/`,
    /// `SegmentationClass/` painted with `labelmap.txt`'s colours, `ImageSets/Segmentation/`.
    Voc,
    /// Label Studio: `images/`, `tasks.json` (predictions as brush regions),
    /// `labeling-config.xml`.
    LabelStudio,
}

impl std::str::FromStr for PackFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "hf" => Ok(PackFormat::Hf),
            "mmseg" => Ok(PackFormat::Mmseg),
            "coco-panoptic" => Ok(PackFormat::CocoPanoptic),
            "voc" => Ok(PackFormat::Voc),
            "label-studio" => Ok(PackFormat::LabelStudio),
            _ => Err(format!("`{s}`: expected hf, mmseg, coco-panoptic, voc or label-studio")),
        }
    }
}

impl PackFormat {
    /// `hf`, `mmseg`, `coco-panoptic`.
    pub fn name(self) -> &'static str {
        match self {
            PackFormat::Hf => "hf",
            PackFormat::Mmseg => "mmseg",
            PackFormat::CocoPanoptic => "coco-panoptic",
            PackFormat::Voc => "voc",
            PackFormat::LabelStudio => "label-studio",
        }
    }

    /// The split's folder name: `datasets` infers the `validation` split from a folder of
    /// that name; MMSegmentation and COCO say `val`.
    pub fn split_dir(self, split: Split) -> &'static str {
        match (self, split) {
            (PackFormat::Hf, Split::Val) => "validation",
            (_, s) => s.name(),
        }
    }

    /// An item's image, relative to the pack.
    pub fn image_rel(self, split: Split, name: &str, ext: &str) -> String {
        let s = self.split_dir(split);
        match self {
            PackFormat::Hf => format!("{s}/images/{name}.{ext}"),
            PackFormat::Mmseg => format!("img_dir/{s}/{name}.{ext}"),
            PackFormat::CocoPanoptic => format!("{s}/{name}.{ext}"),
            // VOC keeps one image folder; the split is in `ImageSets/Segmentation/`.
            PackFormat::Voc => format!("JPEGImages/{name}.{ext}"),
            // Label Studio serves the folder `images/` (its local-files storage).
            PackFormat::LabelStudio => format!("images/{name}.{ext}"),
        }
    }

    /// An item's semantic label PNG (uint8 class id, 255 = ignore), relative to the pack.
    pub fn label_rel(self, split: Split, name: &str) -> String {
        let s = self.split_dir(split);
        match self {
            PackFormat::Hf => format!("{s}/labels/{name}.png"),
            PackFormat::Mmseg => format!("ann_dir/{s}/{name}.png"),
            // Mask2Former's semantic companion of COCO panoptic.
            PackFormat::CocoPanoptic => format!("annotations/panoptic_semseg_{s}/{name}.png"),
            // RGB, painted with the colours of `labelmap.txt` (see `voc`).
            PackFormat::Voc => format!("SegmentationClass/{name}.png"),
            PackFormat::LabelStudio => format!("labels/{name}.png"),
        }
    }

    /// An item's panoptic PNG (COCO `rgb2id`), for `coco-panoptic`.
    pub fn panoptic_rel(self, split: Split, name: &str) -> Option<String> {
        (self == PackFormat::CocoPanoptic)
            .then(|| format!("annotations/panoptic_{}/{name}.png", self.split_dir(split)))
    }

    /// An item's panoptic-FPN stuff map (things 0, stuff 1.., void 255), for `coco-panoptic`:
    /// `sem_seg_root` of detectron2's `register_coco_panoptic_separated`.
    pub fn panoptic_stuff_rel(self, split: Split, name: &str) -> String {
        format!("annotations/panoptic_stuff_{}/{name}.png", self.split_dir(split))
    }

    /// Refuses image extensions the format's loader cannot take: MMSegmentation pairs by one
    /// `img_suffix`, detectron2's COCO panoptic loader opens `<stem>.jpg`.
    pub fn check_images(
        self,
        images: impl Iterator<Item = (String, &'static str)>,
    ) -> Result<(), PackError> {
        let mut by_ext: BTreeMap<&'static str, (usize, String)> = BTreeMap::new();
        for (item, ext) in images {
            by_ext.entry(ext).or_insert((0, item)).0 += 1;
        }
        let list = || {
            by_ext
                .iter()
                .map(|(e, (n, first))| format!("{n} .{e} (e.g. {first})"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        match self {
            PackFormat::Mmseg if by_ext.len() > 1 => Err(PackError::Usage(format!(
                "--format mmseg: the images would mix extensions ({}), but MMSegmentation pairs \
                 images and labels by one img_suffix; use --images jpeg",
                list()
            ))),
            PackFormat::Voc if by_ext.keys().any(|&e| e != "jpg") => {
                Err(PackError::Usage(format!(
                    "--format voc: the images would be {}, but VOC's JPEGImages/ holds <name>.jpg; \
                 use --images jpeg",
                    list()
                )))
            }
            PackFormat::CocoPanoptic if by_ext.keys().any(|&e| e != "jpg") => {
                Err(PackError::Usage(format!(
                    "--format coco-panoptic: the images would be {}, but detectron2's COCO \
                     panoptic loader opens <name>.jpg; use --images jpeg",
                    list()
                )))
            }
            _ => Ok(()),
        }
    }
}

/// What the index files are made from.
pub(super) struct IndexCtx<'a> {
    pub items: &'a [Item],
    pub written: &'a [Written],
    pub vocab: &'a Vocabulary,
    pub stuff: &'a StuffClasses,
    pub source: LabelSource,
    pub opts: &'a PackOptions,
    /// The parquet shards (`--shards parquet`).
    pub shards: Option<&'a ShardLayout>,
}

impl IndexCtx<'_> {
    /// An item's image: its file in the pack, or in a parquet pack the `path` of the
    /// embedded image (its name in the imagefolder layout, below a split).
    pub fn image_rel(&self, item: &Item) -> String {
        match self.shards {
            Some(_) => format!("images/{}.{}", item.name, item.image.ext()),
            None => self.opts.format.image_rel(item.split, &item.name, item.image.ext()),
        }
    }

    /// An item's label: as [`Self::image_rel`].
    pub fn label_rel(&self, item: &Item) -> String {
        match self.shards {
            Some(_) => format!("labels/{}.png", item.name),
            None => self.opts.format.label_rel(item.split, &item.name),
        }
    }
}

/// One row of Hugging Face's `metadata.jsonl`: `file_name` becomes the `image` column and
/// `label_file_name` the `label` column; the pose is JSON text ("" without one), so every
/// row has the same schema.
#[derive(Serialize)]
struct HfRow<'a> {
    file_name: String,
    label_file_name: String,
    dataset: &'a str,
    scene_id: &'a str,
    image_id: &'a str,
    pose: String,
}

/// An entry of `images`: `id` is unique across the splits (the item's position in the
/// pack's name order, from 1), so train and val can be merged; the dataset's own image
/// name is `source_image_id` (a string, unlike COCO's integer ids).
#[derive(Serialize)]
struct CocoImage<'a> {
    id: usize,
    file_name: String,
    width: u32,
    height: u32,
    dataset: &'a str,
    scene_id: &'a str,
    source_image_id: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pose: Option<&'a crate::datasets::Pose>,
}

#[derive(Serialize)]
struct CocoAnnotation<'a> {
    image_id: usize,
    file_name: String,
    segments_info: &'a [SegmentInfo],
}

/// An object of `instances_{split}.json` (COCO instances: the thing segments).
#[derive(Serialize)]
struct CocoInstance<'a> {
    id: u64,
    image_id: usize,
    category_id: usize,
    segmentation: &'a panoptic::Rle,
    area: u64,
    bbox: [u32; 4],
    iscrowd: u8,
}

#[derive(Serialize)]
struct CocoInstances<'a> {
    info: CocoInfo,
    licenses: Vec<()>,
    images: &'a [CocoImage<'a>],
    annotations: Vec<CocoInstance<'a>>,
    categories: Vec<&'a panoptic::Category>,
}

#[derive(Serialize)]
struct CocoInfo {
    description: String,
    version: &'static str,
}

#[derive(Serialize)]
struct CocoPanoptic<'a> {
    info: CocoInfo,
    licenses: Vec<()>,
    images: Vec<CocoImage<'a>>,
    annotations: Vec<CocoAnnotation<'a>>,
    categories: &'a [panoptic::Category],
}

/// Writes the format's own index files into `dir`.
pub(super) fn write_format_index(dir: &Path, ctx: &IndexCtx<'_>) -> Result<(), PackError> {
    let fmt = ctx.opts.format;
    match fmt {
        PackFormat::Hf => write_hf_index(dir, ctx)?,
        PackFormat::Mmseg => {
            let text = super::mmseg::config(ctx.items, ctx.vocab);
            write_atomic(&dir.join("mmseg_config.py"), text.as_bytes())?;
        }
        PackFormat::Voc => super::voc::write_index(dir, ctx.items, ctx.written, ctx.vocab)?,
        PackFormat::LabelStudio => super::labelstudio::write_index(dir, ctx.written, ctx.vocab)?,
        PackFormat::CocoPanoptic => write_coco_index(dir, ctx)?,
    }
    Ok(())
}

/// hf: each split's `metadata.jsonl` (unless parquet shards carry the columns) and
/// `id2label.json`.
fn write_hf_index(dir: &Path, ctx: &IndexCtx<'_>) -> Result<(), PackError> {
    let fmt = ctx.opts.format;
    // Parquet shards carry the metadata columns themselves.
    for split in Split::ALL.into_iter().filter(|_| ctx.shards.is_none()) {
        let s = fmt.split_dir(split);
        let mut text = String::new();
        for item in ctx.items.iter().filter(|i| i.split == split) {
            let r = &item.states.record;
            let pose = match &r.pose {
                Some(p) => serde_json::to_string(p)
                    .map_err(|source| PackError::Json { what: "a pose", source })?,
                None => String::new(),
            };
            let row = HfRow {
                file_name: format!("images/{}.{}", item.name, item.image.ext()),
                label_file_name: format!("labels/{}.png", item.name),
                dataset: &r.dataset,
                scene_id: &r.scene_id,
                image_id: &r.image_id,
                pose,
            };
            text.push_str(
                &serde_json::to_string(&row)
                    .map_err(|source| PackError::Json { what: "metadata.jsonl", source })?,
            );
            text.push('\n');
        }
        // An empty split gets no folder: `datasets` then has no such split.
        if !text.is_empty() {
            write_atomic(&dir.join(format!("{s}/metadata.jsonl")), text.as_bytes())?;
        }
    }
    // transformers' `id2label`: string keys, written in id order (a sorted map of
    // strings would put "10" before "2").
    let mut text = String::from("{\n");
    for (id, name) in ctx.vocab.names().iter().enumerate() {
        let name = serde_json::to_string(name)
            .map_err(|source| PackError::Json { what: "id2label.json", source })?;
        let comma = if id + 1 < ctx.vocab.len() { "," } else { "" };
        text.push_str(&format!("  \"{id}\": {name}{comma}\n"));
    }
    text.push_str("}\n");
    write_atomic(&dir.join("id2label.json"), text.as_bytes())?;
    Ok(())
}

/// coco-panoptic: per split the panoptic and the instances JSON, and the folders.
fn write_coco_index(dir: &Path, ctx: &IndexCtx<'_>) -> Result<(), PackError> {
    let fmt = ctx.opts.format;
    let categories = panoptic::categories(ctx.vocab, ctx.stuff);
    for split in Split::ALL {
        let s = fmt.split_dir(split);
        let mut images = Vec::new();
        let mut annotations = Vec::new();
        let mut objects = Vec::new();
        // Ids over the whole pack (items are in name order), not per split.
        let chosen =
            ctx.items.iter().zip(ctx.written).enumerate().filter(|(_, (i, _))| i.split == split);
        for (n, (item, w)) in chosen {
            let r = &item.states.record;
            images.push(CocoImage {
                id: n + 1,
                file_name: format!("{}.{}", item.name, item.image.ext()),
                width: item.label_w,
                height: item.label_h,
                dataset: &r.dataset,
                scene_id: &r.scene_id,
                source_image_id: &r.image_id,
                pose: r.pose.as_ref(),
            });
            for (seg, rle) in &w.rles {
                let Some(info) = w.segments.iter().find(|s| s.id == *seg) else { continue };
                objects.push(CocoInstance {
                    // Unique over the pack: image id × 2^20 + segment id.
                    id: ((n as u64 + 1) << 20) + u64::from(*seg),
                    image_id: n + 1,
                    category_id: info.category_id,
                    segmentation: rle,
                    area: info.area,
                    bbox: info.bbox,
                    iscrowd: info.iscrowd,
                });
            }
            annotations.push(CocoAnnotation {
                image_id: n + 1,
                file_name: format!("{}.png", item.name),
                segments_info: &w.segments,
            });
        }
        let info = || CocoInfo {
            description: format!("curate pack ({} labels), {s} split", ctx.source.name()),
            version: crate::store::TOOL_VERSION,
        };
        let instances = CocoInstances {
            info: info(),
            licenses: Vec::new(),
            images: &images,
            annotations: objects,
            categories: categories.iter().filter(|c| c.isthing == 1).collect(),
        };
        let rel = format!("annotations/instances_{s}.json");
        write_atomic(&dir.join(&rel), &json_bytes("instances json", &instances)?)?;
        let json = CocoPanoptic {
            info: info(),
            licenses: Vec::new(),
            images,
            annotations,
            categories: &categories,
        };
        let rel = format!("annotations/panoptic_{s}.json");
        write_atomic(&dir.join(&rel), &json_bytes("panoptic json", &json)?)?;
        // The folders exist even for an empty split.
        for d in [
            format!("annotations/panoptic_{s}"),
            format!("annotations/panoptic_semseg_{s}"),
            format!("annotations/panoptic_stuff_{s}"),
            s.to_string(),
        ] {
            std::fs::create_dir_all(dir.join(&d)).map_err(|source| crate::store::StoreError {
                action: "creating directory",
                path: dir.join(&d),
                source,
            })?;
        }
    }
    Ok(())
}
