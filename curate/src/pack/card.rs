//! The dataset card (`README.md` of a pack): where the data came from, how it was made, the
//! label encoding, the split rule (so a user can recompute it), the classes, and how each
//! framework loads the pack with its own code.

use std::collections::BTreeMap;
use std::fmt::Write;

use super::layout::{IndexCtx, PackFormat};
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
    let _ = writeln!(s, "# curate pack ({})\n", fmt.name());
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
            PackFormat::Mmseg | PackFormat::Voc => "",
        }
    );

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
             its `category_id` (= the class id) with `area`, `bbox` [x, y, w, h] and `iscrowd` \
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
            }
        );
    }

    let _ = writeln!(s, "\n## Classes\n");
    let _ = writeln!(
        s,
        "| id | name |{} share of labelled pixels | images |",
        if fmt == PackFormat::CocoPanoptic { " kind |" } else { "" }
    );
    let _ = writeln!(
        s,
        "|---|---|{}---|---|",
        if fmt == PackFormat::CocoPanoptic { "---|" } else { "" }
    );
    for c in &total.classes {
        let kind = if fmt == PackFormat::CocoPanoptic {
            if ctx.stuff.is_thing(c.id) { " thing |" } else { " stuff |" }
        } else {
            ""
        };
        let _ = writeln!(s, "| {} | {} |{kind} {} | {} |", c.id, c.name, pct(c.share), c.images);
    }

    let _ = writeln!(s, "\n## Loading\n");
    s.push_str(&loading(fmt, ctx.vocab.len()));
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
            r#"MMSegmentation (`BaseSegDataset` pairs `img_dir/<split>/<name>.jpg|png` with
`ann_dir/<split>/<name>.png` by stem):

```python
import json
train_dataloader = dict(dataset=dict(
    type="BaseSegDataset", data_root="PACK",
    data_prefix=dict(img_path="img_dir/train", seg_map_path="ann_dir/train"),
    img_suffix=".jpg",        # the pack's image extension (see img_dir/)
    seg_map_suffix=".png",
    reduce_zero_label=False,  # class 0 is a real class
    ignore_index=255,
    metainfo=dict(classes=[c["name"] for c in json.load(open("PACK/classes.json"))]),
))
# val: img_dir/val, ann_dir/val; model.decode_head.num_classes = {classes}
```

`splits/{{train,val}}.txt` list the stems, usable as `ann_file` with the split's `data_prefix`.
"#
        ),
        PackFormat::CocoPanoptic => format!(
            r#"detectron2 (and Mask2Former):

```python
import json
from detectron2.data.datasets import register_coco_panoptic
cats = json.load(open("PACK/annotations/panoptic_train.json"))["categories"]
meta = dict(
    thing_classes=[c["name"] for c in cats if c["isthing"]],
    stuff_classes=[c["name"] for c in cats],
    thing_dataset_id_to_contiguous_id={{c["id"]: i for i, c in enumerate(c for c in cats if c["isthing"])}},
    stuff_dataset_id_to_contiguous_id={{c["id"]: c["id"] for c in cats}},
)
register_coco_panoptic("curate_train", meta, "PACK/train",
                       "PACK/annotations/panoptic_train", "PACK/annotations/panoptic_train.json")
```

`panopticapi` reads the same JSON and PNGs (`rgb2id`). Mask2Former's semantic companion
`annotations/panoptic_semseg_{{train,val}}/` holds the class-id PNGs (255 = ignore,
{classes} classes).
"#
        ),
        PackFormat::Voc => format!(
            r#"Pascal VOC segmentation, as CVAT imports it ("Segmentation mask 1.1", a zip of this
folder) and Datumaro reads it (`datum import -f voc PACK`):

- `JPEGImages/<name>.jpg`, `SegmentationClass/<name>.png` (RGB, each pixel painted with its
  label's colour from `labelmap.txt`), `ImageSets/Segmentation/{{train,val}}.txt`.
- `labelmap.txt`: `background:0,0,0::` first — curate's unlabelled / ignore pixels (255 in the
  other formats) are painted black, the colour CVAT reads as "no annotation" — then the
  {classes} classes in id order, `name:r,g,b::` (the colours of `classes.json`).

In CVAT: create a task with these labels (or a project), upload `JPEGImages/`, then
Actions → Upload annotations → "Segmentation mask 1.1" with a zip of `labelmap.txt`,
`SegmentationClass/` and `ImageSets/`. Correct the masks, export them in the same format,
unzip, and bring the corrections back with
`curate review import --format voc UNZIPPED --out WORK`, then `curate run`.
"#
        ),
    }
}
