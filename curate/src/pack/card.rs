//! The dataset card (`README.md` of a pack): where the data came from, how it was made, the
//! label encoding, the split rule (so a user can recompute it), the classes, and how each
//! framework loads the pack with its own code.

use std::collections::BTreeMap;
use std::fmt::Write;

use super::layout::{IndexCtx, PackFormat};
use super::shards::ShardLayout;
use super::split::Split;
use super::stats::SplitStats;
use crate::stages::export::LabelSource;

fn pct(x: f64) -> String {
    format!("{:.2}%", 100.0 * x)
}

/// The card's Markdown.
pub(super) fn card(
    ctx: &IndexCtx<'_>,
    total: &SplitStats,
    splits: &BTreeMap<&'static str, SplitStats>,
    left_out: &BTreeMap<String, usize>,
    config_fingerprint: &str,
) -> String {
    let fmt = ctx.opts.format;
    let mut s = String::new();
    let (w, h) = ctx.items.first().map(|i| (i.label_w, i.label_h)).unwrap_or((0, 0));
    let same_size = ctx.items.iter().all(|i| (i.label_w, i.label_h) == (w, h));
    let size =
        if same_size { format!("{w}×{h}") } else { "the source size of each panorama".into() };
    if let Some(shards) = ctx.shards {
        s.push_str(&front_matter(ctx, shards, splits));
    }
    let title = if ctx.shards.is_some() { "hf, parquet shards" } else { fmt.name() };
    let _ = writeln!(s, "# curate pack ({title})\n");
    let _ = writeln!(
        s,
        "Semantic pseudo-labels of indoor 360° equirectangular panoramas, made by `curate` {} \
         (the PanoSeg3R curation pipeline: PanSt3R crop labels matched onto SAM3 masks, \
         optionally checked by a VLM verifier; which map this pack holds is said below). Packed on {} (the only date in this pack: its data files carry none). \
         Every path inside is relative: the folder can be moved or copied to another machine.\n",
        crate::store::TOOL_VERSION,
        &crate::timefmt::iso_utc(crate::timefmt::now_unix_ms())[..10],
    );

    let _ = writeln!(s, "## Sources\n");
    let _ = writeln!(s, "| dataset | scenes | panoramas | train | val | with pose |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    let mut by_ds: BTreeMap<&str, (std::collections::BTreeSet<&str>, usize, usize, usize, usize)> =
        BTreeMap::new();
    for item in ctx.items {
        let r = &item.states.record;
        let e = by_ds.entry(&r.dataset).or_default();
        e.0.insert(&r.scene_id);
        e.1 += 1;
        match item.split {
            Split::Train => e.2 += 1,
            Split::Val => e.3 += 1,
        }
        e.4 += usize::from(r.pose.is_some());
    }
    for (ds, (scenes, n, tr, va, posed)) in &by_ds {
        let _ = writeln!(s, "| {ds} | {} | {n} | {tr} | {va} | {posed} |", scenes.len());
    }
    let _ = writeln!(
        s,
        "\nPoses, where the dataset has them (Realsee3D `extrinsics.txt`, camera to world; \
         Stanford2D3D `camera_rt_matrix`, world to camera), are carried as the dataset gives \
         them in `manifest.jsonl` (`pose`: `frame`, `matrix`, `location`, `file`){}. \
         Matterport3D as 360FV has no poses.\n",
        match fmt {
            PackFormat::Hf =>
                " and in each `metadata.jsonl` (`pose`, JSON text, empty without one)",
            PackFormat::CocoPanoptic => " and in each image entry of the panoptic JSON",
            PackFormat::Mmseg | PackFormat::Voc | PackFormat::LabelStudio => "",
        }
    );

    if ctx.shards.is_some() {
        match ctx.opts.license.as_deref() {
            Some(id) => {
                let _ = writeln!(
                    s,
                    "## Licence\n\n`{id}`, as set with `curate pack --license {id}` by whoever packed \
                     it, after checking the terms of the source datasets ({}): the labels are \
                     derived from their panoramas.\n",
                    datasets(ctx).join(", ")
                );
            }
            None => {
                let _ = writeln!(s, "## Licence\n\n**Not confirmed.** {}\n", licence_text(ctx));
            }
        }
    }

    let _ = writeln!(s, "## How it was made\n");
    let _ = writeln!(s, "- curate version: {}", crate::store::TOOL_VERSION);
    let _ = writeln!(
        s,
        "- configuration fingerprint: `{config_fingerprint}` (blake3 of the canonical JSON of the \
         work directory's effective configuration)"
    );
    let _ = writeln!(
        s,
        "- labels: the `{}` map ({})",
        ctx.source,
        match ctx.source {
            LabelSource::Verified => "SAM3 masks with matched PanSt3R labels, after the verifier",
            LabelSource::Matched => "SAM3 masks with matched PanSt3R labels, before any verifier",
            LabelSource::Raw => "PanSt3R crop labels splatted onto the panorama, without SAM3",
        }
    );
    let _ = writeln!(s, "- images: `--images {}`", ctx.opts.images.name());
    let n_left: usize = left_out.values().sum();
    if n_left == 0 {
        let _ = writeln!(s, "- left out: none (every item of the work directory had a fresh map)");
    } else {
        let why: Vec<String> = left_out.iter().map(|(k, n)| format!("{n} × {k}")).collect();
        let _ = writeln!(
            s,
            "- left out: {n_left} panorama(s) whose map is not fresh under this configuration \
             ({}); `curate status` lists them",
            why.join(", ")
        );
    }
    if ctx.source == LabelSource::Verified {
        let mut t = [0u64; 5];
        for v in ctx.written.iter().filter_map(|w| w.verify.as_ref()) {
            for (i, n) in
                [v.labelled, v.kept, v.removed, v.unparsed, v.failed].into_iter().enumerate()
            {
                t[i] += n;
            }
        }
        let _ = writeln!(
            s,
            "- the verifier judged {} labelled masks: kept {}, removed {} (their pixels are 255), \
             unparsed {}, failed {}; `curate audit` shows the removed ones with their crops and replies",
            t[0], t[1], t[2], t[3], t[4]
        );
    }

    let _ = writeln!(s, "\n## Labels\n");
    let _ = writeln!(
        s,
        "- size: {size}; the images are written at the label size (area filter where resized, \
         the pipeline's own resize)"
    );
    let _ = writeln!(
        s,
        "- semantic PNG: 8-bit grey, value = class id 0..{} in the order of `classes.json` and \
         `id2label.json`; **255 = ignore** (no kept mask covers the pixel). Class 0 is `{}`, a \
         real class: `reduce_zero_label = False`",
        ctx.vocab.len().saturating_sub(1),
        ctx.vocab.name(0)
    );
    if fmt == PackFormat::CocoPanoptic {
        let _ = writeln!(
            s,
            "- panoptic PNG: RGB, segment id = R + 256·G + 65536·B (COCO's `rgb2id`), 0 = void; ids \
             1.. per image in raster order of first appearance; `segments_info` maps each id to \
             its `category_id` (= the class id + 1: COCO's 0 is void) with `area`, `bbox` [x, y, w, h] and `iscrowd` \
             (1 only for thing pixels without an instance). Stuff classes ({}) are one segment \
             per image; every kept SAM3 mask of a thing class is its own segment. The stuff \
             list and its rationale: `configs/vocab/scannetpp_top100_stuff.txt` in curate",
            ctx.vocab
                .names()
                .iter()
                .enumerate()
                .filter(|(id, _)| !ctx.stuff.is_thing(*id))
                .map(|(_, n)| n.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        s,
        "- unlabelled share: {} of all label pixels; `stats.json` has per class its pixels, \
         the images it appears in and its share of the labelled pixels, per split",
        pct(total.unlabelled_share)
    );

    let _ = writeln!(s, "\n## Split\n");
    let _ = writeln!(
        s,
        "By scene, never by panorama: every panorama of a scene is on the same side. A scene \
         (`dataset`, `scene_id`) is in validation when `(h >> 11) / 2^53 < {}`, where `h` is the \
         first 8 bytes, little-endian, of `blake3(dataset + \"\\0\" + scene_id)` — the hash \
         `curate` shards by. In Python: `(int.from_bytes(blake3.blake3(f\"{{dataset}}\\0{{scene_id}}\".encode()).digest()[:8], \"little\") >> 11) / 2**53 < {}`. \
         `splits/train.txt` and `splits/val.txt` list the item names.\n",
        ctx.opts.val_fraction, ctx.opts.val_fraction
    );
    let _ = writeln!(s, "| split | scenes | panoramas | unlabelled |");
    let _ = writeln!(s, "|---|---|---|---|");
    for (name, st) in splits {
        let _ =
            writeln!(s, "| {name} | {} | {} | {} |", st.scenes, st.items, pct(st.unlabelled_share));
    }
    if splits.get("val").is_some_and(|v| v.items == 0) {
        let _ = writeln!(
            s,
            "\nThe validation split is empty (`--val-fraction {}`).{}",
            ctx.opts.val_fraction,
            match fmt {
                PackFormat::Hf =>
                    " There is no `validation/` folder, so `datasets` returns a `train` split only.",
                PackFormat::Mmseg =>
                    " `img_dir/val` and `ann_dir/val` do not exist: configure no val dataloader.",
                PackFormat::CocoPanoptic =>
                    " `panoptic_val.json` has no images: do not register it (detectron2's loader asserts at least one).",
                PackFormat::Voc => " `ImageSets/Segmentation/val.txt` is empty.",
                PackFormat::LabelStudio => " No task has `split` = `val`.",
            }
        );
    }

    let _ = writeln!(s, "\n## Classes\n");
    let _ = writeln!(
        s,
        "| id | name |{} share of labelled pixels | images |",
        if fmt == PackFormat::CocoPanoptic { " COCO id | kind |" } else { "" }
    );
    let _ = writeln!(
        s,
        "|---|---|{}---|---|",
        if fmt == PackFormat::CocoPanoptic { "---|---|" } else { "" }
    );
    for c in &total.classes {
        let kind = if fmt == PackFormat::CocoPanoptic {
            let kind = if ctx.stuff.is_thing(c.id) { "thing" } else { "stuff" };
            format!(" {} | {kind} |", super::panoptic::coco_id(c.id))
        } else {
            String::new()
        };
        let _ = writeln!(s, "| {} | {} |{kind} {} | {} |", c.id, c.name, pct(c.share), c.images);
    }

    let _ = writeln!(s, "\n## Loading\n");
    match ctx.shards {
        Some(shards) => s.push_str(&loading_parquet(ctx, shards)),
        None => s.push_str(&loading(fmt, ctx.vocab.len())),
    }
    if fmt == PackFormat::LabelStudio {
        s.push_str(&label_studio_setup(ctx));
    }
    s
}

fn loading(fmt: PackFormat, classes: usize) -> String {
    match fmt {
        PackFormat::Hf => format!(
            r#"Hugging Face `datasets` (the layout transformers' semantic-segmentation example reads):

```python
import json, datasets
ds = datasets.load_dataset("imagefolder", data_dir="PACK")   # splits: train, validation
id2label = {{int(k): v for k, v in json.load(open("PACK/id2label.json")).items()}}
row = ds["train"][0]          # row["image"]: PIL RGB, row["label"]: PIL "L", values 0..{} and 255
```

Train with `ignore_index=255` (`torch.nn.CrossEntropyLoss(ignore_index=255)`), `num_labels={classes}`,
`reduce_labels=False`. `examples/train_hf.py` in curate is a 20-step PyTorch example.
"#,
            classes - 1
        ),
        PackFormat::Mmseg => format!(
            r#"MMSegmentation 1.x: `mmseg_config.py` in this folder is the whole dataset config
(`METAINFO` classes and palette, `num_classes = {classes}`, train/val dataloaders, the
`IoUMetric` evaluator); use it as `_base_` of a model config — its `data_root` is
mmengine's `{{{{ fileDirname }}}}`, this folder. By hand (`BaseSegDataset` pairs
`img_dir/<split>/<name>.jpg|png` with `ann_dir/<split>/<name>.png` by stem):

```python
import json
train_dataloader = dict(dataset=dict(
    type="BaseSegDataset", data_root="PACK",
    data_prefix=dict(img_path="img_dir/train", seg_map_path="ann_dir/train"),
    img_suffix=".jpg",        # the pack's image extension (see img_dir/)
    seg_map_suffix=".png",
    reduce_zero_label=False,  # class 0 is a real class
    ignore_index=255,
    metainfo=dict(classes=[c["name"] for c in json.load(open("PACK/classes.json"))],
                  palette=[c["color"] for c in json.load(open("PACK/classes.json"))]),
))
# val: img_dir/val, ann_dir/val; model.decode_head.num_classes = {classes}
```

`splits/{{train,val}}.txt` list the stems, usable as `ann_file` with the split's `data_prefix`.
"#
        ),
        PackFormat::CocoPanoptic => format!(
            r#"detectron2 and Mask2Former. COCO reserves category id 0 for void, so the JSON's
`category_id` is the class id + 1 (wall = 1; `classes.json` has both, `id` and `coco_id`);
the semantic PNGs keep the class ids. The metadata is Mask2Former's `get_metadata()`
(`register_coco_panoptic_annos_semseg.py`): one contiguous id space over things and stuff,
contiguous id = position in `categories` = the class id of the semantic PNGs, so after
`_convert_category_id` every segment's `category_id` is the semantic PNG's value.

```python
import json, os
PACK = "PACK"   # this folder

def get_metadata(pack=PACK):
    with open(os.path.join(pack, "annotations", "panoptic_train.json")) as f:
        cats = json.load(f)["categories"]     # in class order, id = class id + 1
    return dict(
        thing_classes=[c["name"] for c in cats if c["isthing"]],
        thing_colors=[c["color"] for c in cats if c["isthing"]],
        stuff_classes=[c["name"] for c in cats],
        stuff_colors=[c["color"] for c in cats],
        thing_dataset_id_to_contiguous_id={{c["id"]: i for i, c in enumerate(cats) if c["isthing"]}},
        stuff_dataset_id_to_contiguous_id={{c["id"]: i for i, c in enumerate(cats)}},
    )

from detectron2.data import DatasetCatalog, MetadataCatalog
from mask2former.data.datasets.register_coco_panoptic_annos_semseg import load_coco_panoptic_json

meta = get_metadata()
for split in ("train", "val"):
    p = lambda *a: os.path.join(PACK, *a)
    panoptic_json = p("annotations", f"panoptic_{{split}}.json")
    with open(panoptic_json) as f:
        if not json.load(f)["images"]:
            continue                          # an empty split: detectron2 asserts images
    name = f"curate_{{split}}_panoptic_with_sem_seg"
    DatasetCatalog.register(name, lambda s=split, j=panoptic_json: load_coco_panoptic_json(
        j, p(s), p("annotations", f"panoptic_{{s}}"), p("annotations", f"panoptic_semseg_{{s}}"), meta))
    MetadataCatalog.get(name).set(
        image_root=p(split), panoptic_root=p("annotations", f"panoptic_{{split}}"),
        panoptic_json=panoptic_json, sem_seg_root=p("annotations", f"panoptic_semseg_{{split}}"),
        json_file=p("annotations", f"instances_{{split}}.json"),   # COCO instances, RLE
        evaluator_type="coco_panoptic_seg", ignore_label=255, label_divisor=1000, **meta)
```

Without Mask2Former, detectron2's own `register_coco_panoptic(name, meta, image_root,
panoptic_root, panoptic_json)` takes the same `meta`. `panopticapi` reads the same JSON and
PNGs (`rgb2id`); its `panoptic2semantic_segmentation` writes class id + 1 with 0 = void.
`annotations/panoptic_semseg_{{train,val}}/` holds the class-id PNGs (255 = ignore,
{classes} classes) that Mask2Former's semantic evaluator and its
`prepare_coco_semantic_annos_from_panoptic_annos.py` numbering give.

### Panoptic FPN

`annotations/panoptic_stuff_{{train,val}}/` holds what detectron2's
`datasets/prepare_panoptic_fpn.py` would write from the panoptic JSON: every thing 0, the
stuff classes 1, 2, … in category order, void 255. detectron2's "separated" registration
numbers things among themselves (its `load_coco_json` does, from `instances_*.json`) and
stuff apart, with 0 for "things":

```python
import json, os
from detectron2.data.datasets import register_coco_panoptic_separated
PACK = "PACK"   # this folder
p = lambda *a: os.path.join(PACK, *a)
with open(p("annotations", "panoptic_train.json")) as f:
    cats = json.load(f)["categories"]
things = [c for c in cats if c["isthing"]]
stuff = [c for c in cats if not c["isthing"]]
separated_meta = dict(
    thing_classes=[c["name"] for c in things],
    thing_colors=[c["color"] for c in things],
    thing_dataset_id_to_contiguous_id={{c["id"]: i for i, c in enumerate(things)}},
    stuff_classes=["things"] + [c["name"] for c in stuff],
    stuff_colors=[[82, 18, 128]] + [c["color"] for c in stuff],
    stuff_dataset_id_to_contiguous_id={{0: 0, **{{c["id"]: i + 1 for i, c in enumerate(stuff)}}}},
)
for split in ("train", "val"):
    with open(p("annotations", f"panoptic_{{split}}.json")) as f:
        if not json.load(f)["images"]:
            continue
    register_coco_panoptic_separated(
        f"curate_{{split}}_panoptic", separated_meta, p(split),
        p("annotations", f"panoptic_{{split}}"), p("annotations", f"panoptic_{{split}}.json"),
        p("annotations", f"panoptic_stuff_{{split}}"), p("annotations", f"instances_{{split}}.json"))
```
"#
        ),
        PackFormat::Voc => format!(
            r#"Pascal VOC segmentation, as CVAT imports it ("Segmentation mask 1.1", a zip of this
folder) and Datumaro reads it: PyPI Datumaro 1.x with
`datumaro.Dataset.import_from("PACK", "voc_segmentation")` (1.x names the VOC tasks apart;
plain `"voc"` finds no source there), CVAT's bundled Datumaro through its "Segmentation mask
1.1" importer (its `voc` format):

- `JPEGImages/<name>.jpg`, `SegmentationClass/<name>.png` (RGB, each pixel painted with its
  label's colour from `labelmap.txt`), `ImageSets/Segmentation/{{train,val}}.txt`.
- `labelmap.txt`: `background:0,0,0::` first — curate's unlabelled / ignore pixels (255 in the
  other formats) are painted black, the colour CVAT reads as "no annotation" — then the
  {classes} classes in id order, `name:r,g,b::` (the colours of `classes.json`).

In CVAT: create a task (or a project) and paste `cvat-labels.json` into the label
constructor's "Raw" tab (the {classes} classes as mask labels with their colours; CVAT adds
`background` itself), upload `JPEGImages/`, then
Actions → Upload annotations → "Segmentation mask 1.1" with `cvat-annotations.zip` as it is
(`labelmap.txt`, `ImageSets/Segmentation/default.txt`, `SegmentationClass/`, and
`SegmentationObject/`: one object per instance, so the unlabelled pixels are no annotation);
turn off "Convert masks to polygons" (on by default) to keep the masks pixel-exact. Correct
the masks, export them in the same format, unzip, and bring the corrections back with
`curate review import --format voc UNZIPPED --out WORK`, then `curate run`.
"#
        ),
        PackFormat::LabelStudio => format!(
            r#"Label Studio: `tasks.json` holds one task per panorama (`data.image`, served from
`images/` by Label Studio's local-files storage) with the labels as a prediction — one brush
region (`brushlabels`, RLE) per instance, labelled with its class — and
`labeling-config.xml` is the project's labelling interface: `<Image name="image">` and
`<BrushLabels name="tag">` with the {classes} classes in their `classes.json` colours.
`labels/` holds the same maps as class-id PNGs (255 = unlabelled).
"#
        ),
    }
}

/// The Label Studio setup steps, with this pack's document-root layout.
fn label_studio_setup(ctx: &IndexCtx<'_>) -> String {
    let prefix = super::labelstudio::url_prefix(ctx.opts).unwrap_or_default();
    let (root, images) = if prefix.is_empty() {
        ("PACK (this folder, absolute)".to_string(), "PACK/images".to_string())
    } else {
        (
            format!("ROOT (this folder is ROOT/{})", prefix.trim_end_matches('/')),
            format!("ROOT/{prefix}images"),
        )
    };
    format!(
        r#"
Setup (Label Studio 1.x, local files):

1. Start Label Studio with local-file serving on and the document root {root}:
   `LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED=true LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT=<root> label-studio start`.
   Each task's `data.image` is `/data/local-files/?d={prefix}images/<name>.<ext>`, a path
   below that root.
2. Create a project; Settings → Labeling Interface → Code: paste `labeling-config.xml`.
3. Settings → Cloud Storage → Add Source Storage → Local files, absolute local path
   {images}. Do not sync it (that would add a second task per image): it grants access
   to the folder, which Label Studio checks for every file it serves.
4. Import `tasks.json` (Data Import). The predictions show as pre-annotations.
5. Correct the regions (a region later in the list paints over an earlier one), submit,
   then Export → JSON, and bring the corrections back with
   `curate review import --format label-studio EXPORT.json --out WORK`, then `curate run`.
   Only tasks with an annotation are read, one annotation per task.
"#
    )
}

/// The source datasets of the pack, in name order.
fn datasets<'a>(ctx: &IndexCtx<'a>) -> Vec<&'a str> {
    let set: std::collections::BTreeSet<&str> =
        ctx.items.iter().map(|i| i.states.record.dataset.as_str()).collect();
    set.into_iter().collect()
}

/// Why the licence is `other`: curate records no dataset's terms.
fn licence_text(ctx: &IndexCtx<'_>) -> String {
    format!(
        "The card's `license` is `other` because curate records no licence for its source \
         datasets ({}): the labels are derived from their panoramas, which each dataset \
         publishes under its own terms (several of them for research use only). Check those \
         terms, then pack again with `--license ID` (a Hub licence identifier), or set \
         `license` in the YAML block above (an identifier, or `other` with `license_name` and \
         `license_link`) before publishing this dataset.",
        datasets(ctx).join(", ")
    )
}

/// The line `curate pack` prints: what the user must confirm.
pub(super) fn licence_note(ctx: &IndexCtx<'_>) -> String {
    format!(
        "licence not confirmed: README.md says `license: other`, as curate records no licence \
         for {}; check the source datasets' terms and pack with --license ID, or set it in the \
         card, before publishing",
        datasets(ctx).join(", ")
    )
}

/// A YAML string (JSON's double-quoted strings are YAML's too).
fn yaml_str(v: &str) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| format!("\"{}\"", v.escape_default()))
}

/// The YAML block the Hub and `datasets` read: licence, task, features, splits, the
/// `default` config naming the shards of each split, and the classes.
fn front_matter(
    ctx: &IndexCtx<'_>,
    shards: &ShardLayout,
    splits: &BTreeMap<&'static str, SplitStats>,
) -> String {
    let mut s = String::from("---\n");
    match ctx.opts.license.as_deref() {
        Some(id) => {
            let _ = writeln!(s, "license: {id}");
        }
        None => {
            let _ = writeln!(s, "# Not confirmed: see Licence below. Set it before publishing.");
            let _ = writeln!(s, "license: other");
        }
    }
    let _ = writeln!(s, "task_categories:\n- image-segmentation");
    let _ = writeln!(s, "tags:\n- panorama\n- equirectangular\n- indoor\n- pseudo-labels");
    let _ = writeln!(s, "dataset_info:");
    s.push_str(&super::shards::yaml_features());
    let present: Vec<Split> =
        Split::ALL.into_iter().filter(|sp| shards.splits.contains_key(sp)).collect();
    let _ = writeln!(s, "  splits:");
    for sp in &present {
        let n = splits.get(sp.name()).map_or(0, |st| st.items);
        let _ = writeln!(s, "  - name: {}\n    num_examples: {n}", super::shards::split_name(*sp));
    }
    let _ = writeln!(s, "  download_size: {}", shards.bytes());
    let _ = writeln!(s, "configs:\n- config_name: default\n  data_files:");
    for sp in &present {
        let name = super::shards::split_name(*sp);
        let _ = writeln!(s, "  - split: {name}\n    path: data/{name}-*");
    }
    // transformers' `id2label`, and each class's colour (`classes.json`'s), by id.
    let _ = writeln!(s, "id2label:");
    for (id, name) in ctx.vocab.names().iter().enumerate() {
        let _ = writeln!(s, "  \"{id}\": {}", yaml_str(name));
    }
    let _ = writeln!(s, "id2color:");
    for id in 0..ctx.vocab.len() {
        let [r, g, b] = crate::stages::export::class_color(id);
        let _ = writeln!(s, "  \"{id}\": [{r}, {g}, {b}]");
    }
    let _ = writeln!(s, "ignore_index: 255");
    s.push_str("---\n\n");
    s
}

fn loading_parquet(ctx: &IndexCtx<'_>, shards: &ShardLayout) -> String {
    let classes = ctx.vocab.len();
    let mut files = String::new();
    for (split, list) in &shards.splits {
        let total: u64 = list.iter().map(|sh| sh.bytes).sum();
        let rows: usize = list.iter().map(|sh| sh.rows).sum();
        let name = super::shards::split_name(*split);
        let _ = writeln!(
            files,
            "- {name}: {rows} rows in {} shard(s), `data/{name}-NNNNN-of-{:05}.parquet`, {total} bytes",
            list.len(),
            list.len(),
        );
    }
    format!(
        r#"Hugging Face `datasets` reads the shards under `data/` through the `configs` of this
card (the Hub's layout: what `push_to_hub` writes). Each row embeds its files as `datasets`'
`Image` feature (`{{"bytes", "path"}}`): `image` (the panorama, as `--images` made it) and
`label` (the semantic PNG), with `dataset`, `scene_id`, `image_id` and `pose` (JSON text,
empty without one). No shard is over the size limit (`--shard-size`); a row is never split.

{files}
```python
import json, datasets
ds = datasets.load_dataset("PACK")            # this folder: splits train, validation
# without the card: datasets.load_dataset("parquet", data_dir="PACK/data")
id2label = {{int(k): v for k, v in json.load(open("PACK/id2label.json")).items()}}
row = ds["train"][0]          # row["image"]: PIL RGB, row["label"]: PIL "L", values 0..{} and 255
```

On the Hub: upload the folder as a dataset repository (`hf upload USER/NAME PACK --repo-type
dataset`, after setting `license`), then `datasets.load_dataset("USER/NAME")`. Train with
`ignore_index=255`, `num_labels={classes}`, `reduce_labels=False`.
"#,
        classes - 1
    )
}
