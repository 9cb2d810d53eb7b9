//! The card's "Loading" section: how each framework loads the pack with its own code, and
//! Label Studio's setup.

use std::fmt::Write;

use crate::pack::layout::{IndexCtx, PackFormat};
use crate::pack::shards::ShardLayout;

pub(super) fn loading(fmt: PackFormat, classes: usize) -> String {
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
        PackFormat::CocoPanoptic => loading_coco_panoptic(classes),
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

/// How detectron2 and other COCO-panoptic readers load the pack.
fn loading_coco_panoptic(classes: usize) -> String {
    format!(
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
    )
}

/// The Label Studio setup steps, with this pack's document-root layout.
pub(super) fn label_studio_setup(ctx: &IndexCtx<'_>) -> String {
    let prefix = crate::pack::labelstudio::url_prefix(ctx.opts).unwrap_or_default();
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

pub(super) fn loading_parquet(ctx: &IndexCtx<'_>, shards: &ShardLayout) -> String {
    let classes = ctx.vocab.len();
    let mut files = String::new();
    for (split, list) in &shards.splits {
        let total: u64 = list.iter().map(|sh| sh.bytes).sum();
        let rows: usize = list.iter().map(|sh| sh.rows).sum();
        let name = crate::pack::shards::split_name(*split);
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
