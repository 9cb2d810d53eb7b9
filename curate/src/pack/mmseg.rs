//! The MMSegmentation (1.x) dataset config of an `mmseg` pack, `mmseg_config.py`: a user
//! copies it as is (`_base_` of a model config) — `METAINFO` with the classes and their
//! palette, `num_classes`, the train/val dataloaders over `img_dir`/`ann_dir` with the pack's
//! `img_suffix`, `reduce_zero_label=False` and `ignore_index=255`, and the `IoUMetric`
//! evaluator. `data_root` is mmengine's predefined `{{ fileDirname }}` (the folder of the
//! config file, substituted when the config is loaded), so the pack moves with its config.

use std::fmt::Write;

use super::Item;
use super::split::Split;
use crate::stages::export::class_color;
use crate::vocab::Vocabulary;

/// The config's Python text. `items` are the packed items (for the image suffix and size).
pub(super) fn config(items: &[Item], vocab: &Vocabulary) -> String {
    let ext = items.first().map(|i| i.image.ext()).unwrap_or("jpg");
    let (w, h) = items.first().map(|i| (i.label_w, i.label_h)).unwrap_or((1024, 512));
    let has_val = items.iter().any(|i| i.split == Split::Val);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# MMSegmentation 1.x dataset config of this curate pack. Use it as `_base_` of a model\n\
         # config (or copy its contents); `data_root` is the folder of this file (mmengine's\n\
         # predefined variable): if you copy the file elsewhere, set it to the pack's folder.\n\
         # Set your model's decode (and auxiliary) head to `num_classes` classes.\n"
    );
    let _ = writeln!(s, "dataset_type = \"BaseSegDataset\"");
    let _ = writeln!(s, "data_root = \"{{{{ fileDirname }}}}\"");
    let _ = writeln!(s, "num_classes = {}", vocab.len());
    let _ = writeln!(s, "METAINFO = dict(\n    classes=(");
    for name in vocab.names() {
        let _ = writeln!(s, "        {},", py_str(name));
    }
    let _ = writeln!(s, "    ),\n    palette=[");
    for id in 0..vocab.len() {
        let [r, g, b] = class_color(id);
        let _ = writeln!(s, "        [{r}, {g}, {b}],");
    }
    let _ = writeln!(s, "    ],\n)");
    let _ = writeln!(
        s,
        r#"
# Labels: 8-bit class ids, 255 = ignore; class 0 is a real class.
train_pipeline = [
    dict(type="LoadImageFromFile"),
    dict(type="LoadAnnotations", reduce_zero_label=False),
    dict(type="RandomResize", scale=({w}, {h}), ratio_range=(0.5, 2.0), keep_ratio=True),
    dict(type="RandomCrop", crop_size=({h}, {h}), cat_max_ratio=0.75),
    dict(type="RandomFlip", prob=0.5),
    dict(type="PhotoMetricDistortion"),
    dict(type="PackSegInputs"),
]
test_pipeline = [
    dict(type="LoadImageFromFile"),
    dict(type="Resize", scale=({w}, {h}), keep_ratio=True),
    dict(type="LoadAnnotations", reduce_zero_label=False),
    dict(type="PackSegInputs"),
]


def _dataset(split, pipeline):
    return dict(
        type=dataset_type,
        data_root=data_root,
        metainfo=METAINFO,
        data_prefix=dict(img_path="img_dir/" + split, seg_map_path="ann_dir/" + split),
        img_suffix=".{ext}",
        seg_map_suffix=".png",
        reduce_zero_label=False,
        ignore_index=255,
        pipeline=pipeline,
    )


train_dataloader = dict(
    batch_size=2,
    num_workers=2,
    persistent_workers=True,
    sampler=dict(type="InfiniteSampler", shuffle=True),
    dataset=_dataset("train", train_pipeline),
)"#
    );
    if has_val {
        let _ = writeln!(
            s,
            r#"val_dataloader = dict(
    batch_size=1,
    num_workers=2,
    persistent_workers=True,
    sampler=dict(type="DefaultSampler", shuffle=False),
    dataset=_dataset("val", test_pipeline),
)
test_dataloader = val_dataloader
val_evaluator = dict(type="IoUMetric", iou_metrics=["mIoU"])
test_evaluator = val_evaluator"#
        );
    } else {
        let _ = writeln!(
            s,
            "# The validation split is empty (--val-fraction 0): no val dataloader.\n\
             val_dataloader = None\nval_evaluator = None\nval_cfg = None\n\
             test_dataloader = None\ntest_evaluator = None\ntest_cfg = None"
        );
    }
    s
}

/// A Python string literal (JSON's escaping is valid Python for these names).
fn py_str(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| format!("{s:?}"))
}
