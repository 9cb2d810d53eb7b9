#!/usr/bin/env python3
"""Loads a `curate pack` with each framework's own reader, none of curate's code, and checks
what a trainer relies on. Test equipment for tests/cli/pack.rs; prints one JSON line.

  hf DIR      Hugging Face `datasets.load_dataset("imagefolder", data_dir=DIR)` (the real
              loader): rows = items of splits/*.txt, columns image + label (+ metadata),
              image size = label size, label values within the class ids and 255.
  mmseg DIR   MMSegmentation's pairing rule, transcribed from `BaseSegDataset.load_data_list`
              (mmseg/datasets/basesegdataset.py, v1.x: list `img_dir` recursively for files
              ending in `img_suffix`, not hidden; `seg_map = img.replace(img_suffix,
              seg_map_suffix)` under `ann_dir`; sorted by path). mmseg itself needs torch and
              mmcv, too heavy for the test venv. Every image must find its annotation, sizes
              equal, no orphan annotation, flat folders, `reduce_zero_label = False` in the card.
  coco DIR    COCO panoptic: `panopticapi.evaluation.pq_compute` (the real reader) of each
              split against itself — it raises on a PNG id missing from the JSON, a JSON id
              missing from the PNG, or an unknown category — and PQ must be 1; then per segment
              its area and bbox against the PNG, categories, `isthing`, the images by
              detectron2's rule (`load_coco_panoptic_json`: `<image_root>/<stem>.jpg` of each
              annotation's `file_name`), and the semantic PNGs against the segments.

  voc DIR     Pascal VOC segmentation as CVAT's "Segmentation mask 1.1" importer reads it
              through Datumaro's `voc` format, transcribed (openvinotoolkit/datumaro @ 3d533b9,
              plugins/data_formats/voc/format.py `parse_label_map`, base.py `_parse_masks`,
              util/mask_tools.py `unpaint_mask`; Datumaro pulls in too much for the test venv):
              labelmap.txt lines of exactly four `:` fields, `#` comments, unique names; every
              `SegmentationClass/<id>.png` decoded as colour, each colour looked up in the label
              map ("Undeclared color" otherwise); ids from `ImageSets/Segmentation/*.txt`, each
              with `JPEGImages/<id>.jpg` of the mask's size.

usage: pack_readers.py hf|mmseg|coco|voc DIR
"""
import contextlib
import io
import json
import os
import sys

import numpy as np
from PIL import Image

IGNORE = 255


def fail(msg):
    print(json.dumps({"ok": False, "error": msg}))
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def split_names(root, split):
    p = os.path.join(root, "splits", f"{split}.txt")
    with open(p) as f:
        return [l.strip() for l in f if l.strip()]


def n_classes(root):
    with open(os.path.join(root, "classes.json")) as f:
        return len(json.load(f))


def hf(root):
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
    import datasets

    datasets.disable_progress_bars()
    ds = datasets.load_dataset("imagefolder", data_dir=root)
    classes = n_classes(root)
    out = {"ok": True, "splits": {}}
    for split, names_file in (("train", "train"), ("validation", "val")):
        names = split_names(root, names_file)
        if not names:
            check(split not in ds, f"{split}: empty in splits/ but loaded: {ds}")
            out["splits"][split] = 0
            continue
        check(split in ds, f"no {split} split in {ds}")
        d = ds[split]
        check(len(d) == len(names), f"{split}: {len(d)} rows for {len(names)} items")
        check({"image", "label"} <= set(d.column_names), f"{split}: columns {d.column_names}")
        values = set()
        for i, row in enumerate(d):
            img, lab = row["image"], row["label"]
            check(img.size == lab.size, f"{split} row {i}: image {img.size}, label {lab.size}")
            check(lab.mode == "L", f"{split} row {i}: label mode {lab.mode}")
            v = np.unique(np.asarray(lab))
            check(all(x < classes or x == IGNORE for x in v), f"{split} row {i}: values {v}")
            values |= set(int(x) for x in v)
            # The row is the item of the metadata line: its label is that file's.
            check(row["scene_id"] != "", f"{split} row {i}: no scene_id")
        out["splits"][split] = len(d)
        out.setdefault("values", sorted(values))
        out.setdefault("columns", sorted(d.column_names))
    print(json.dumps(out))


def list_dir_or_file(dir_path, suffix):
    """mmengine.fileio.list_dir_or_file(list_dir=False, suffix=..., recursive=True) on a local
    folder: relative paths of non-hidden files whose name ends with `suffix`."""
    out = []
    for base, dirs, files in os.walk(dir_path):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for f in sorted(files):
            if not f.startswith(".") and f.endswith(suffix):
                out.append(os.path.relpath(os.path.join(base, f), dir_path))
    return out


def mmseg(root):
    with open(os.path.join(root, "README.md")) as f:
        card = f.read()
    check("reduce_zero_label=False" in card.replace(" ", ""), "the card does not state reduce_zero_label = False")
    classes = n_classes(root)
    out = {"ok": True, "splits": {}}
    for split in ("train", "val"):
        names = split_names(root, split)
        img_dir = os.path.join(root, "img_dir", split)
        ann_dir = os.path.join(root, "ann_dir", split)
        if not names:
            check(not os.path.exists(img_dir), f"{split}: empty but {img_dir} exists")
            out["splits"][split] = 0
            continue
        exts = {os.path.splitext(f)[1] for f in os.listdir(img_dir)}
        check(len(exts) == 1, f"{split}: image extensions {exts}: one img_suffix cannot pair them")
        img_suffix, seg_map_suffix = exts.pop(), ".png"
        check(img_suffix in card, f"the card does not name img_suffix {img_suffix}")
        for d in (img_dir, ann_dir):
            nested = [e for e in os.listdir(d) if os.path.isdir(os.path.join(d, e))]
            check(not nested, f"{d}: nested folders {nested}")
        data_list = []
        for img in list_dir_or_file(img_dir, img_suffix):
            seg_map = img.replace(img_suffix, seg_map_suffix)
            data_list.append(dict(img_path=os.path.join(img_dir, img), seg_map_path=os.path.join(ann_dir, seg_map)))
        data_list = sorted(data_list, key=lambda x: x["img_path"])
        check(len(data_list) == len(names), f"{split}: {len(data_list)} images for {len(names)} items")
        stems = sorted(os.path.splitext(os.path.basename(d["img_path"]))[0] for d in data_list)
        check(stems == sorted(names), f"{split}: stems differ from splits/{split}.txt")
        anns = set(os.listdir(ann_dir))
        for d in data_list:
            check(os.path.isfile(d["seg_map_path"]), f"no annotation {d['seg_map_path']}")
            anns.discard(os.path.basename(d["seg_map_path"]))
            img, lab = Image.open(d["img_path"]), Image.open(d["seg_map_path"])
            check(img.size == lab.size, f"{d['img_path']}: image {img.size}, label {lab.size}")
            v = np.unique(np.asarray(lab))
            check(all(x < classes or x == IGNORE for x in v), f"{d['seg_map_path']}: values {v}")
        check(not anns, f"{split}: annotations without an image: {sorted(anns)[:3]}")
        out["splits"][split] = len(data_list)
    print(json.dumps(out))


def rgb2id(a):
    a = a.astype(np.int64)
    return a[..., 0] + 256 * a[..., 1] + 65536 * a[..., 2]


def coco(root):
    from panopticapi.evaluation import pq_compute

    out = {"ok": True, "splits": {}}
    for split in ("train", "val"):
        jf = os.path.join(root, "annotations", f"panoptic_{split}.json")
        pan_dir = os.path.join(root, "annotations", f"panoptic_{split}")
        sem_dir = os.path.join(root, "annotations", f"panoptic_semseg_{split}")
        image_root = os.path.join(root, split)
        with open(jf) as f:
            js = json.load(f)
        names = split_names(root, split)
        check(len(js["images"]) == len(js["annotations"]) == len(names), f"{split}: counts differ")
        cats = {c["id"]: c for c in js["categories"]}
        check(len(cats) == len(js["categories"]), "duplicate category ids")
        check(all(c["isthing"] in (0, 1) and c["name"] for c in cats.values()), "bad categories")
        check(any(c["isthing"] == 0 for c in cats.values()) and any(c["isthing"] == 1 for c in cats.values()),
              "no thing/stuff split")
        if js["annotations"]:
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    res = pq_compute(jf, jf, pan_dir, pan_dir)
            except Exception as e:  # its sanity checks raise KeyError / Exception
                fail(f"{split}: panopticapi pq_compute: {e}")
            check(abs(res["All"]["pq"] - 1.0) < 1e-9, f"{split}: PQ of the pack against itself {res['All']}")
        images = {im["id"]: im for im in js["images"]}
        segments = 0
        for ann in js["annotations"]:
            image_id = int(ann["image_id"])
            check(image_id in images, f"annotation for unknown image {image_id}")
            # detectron2 load_coco_panoptic_json: image = image_root/<stem>.jpg
            image_file = os.path.join(image_root, os.path.splitext(ann["file_name"])[0] + ".jpg")
            check(os.path.isfile(image_file), f"no image {image_file}")
            im = Image.open(image_file)
            pan = np.asarray(Image.open(os.path.join(pan_dir, ann["file_name"])).convert("RGB"))
            check(im.size == (pan.shape[1], pan.shape[0]) == (images[image_id]["width"], images[image_id]["height"]),
                  f"{ann['file_name']}: image {im.size}, panoptic {pan.shape}")
            ids = rgb2id(pan)
            sem = np.asarray(Image.open(os.path.join(sem_dir, ann["file_name"])))
            found, counts = np.unique(ids, return_counts=True)
            area = dict(zip(found.tolist(), counts.tolist()))
            area.pop(0, None)
            seg_ids = [s["id"] for s in ann["segments_info"]]
            check(len(set(seg_ids)) == len(seg_ids), f"{ann['file_name']}: duplicate segment ids")
            check(set(seg_ids) == set(area), f"{ann['file_name']}: PNG ids {sorted(area)} vs JSON {sorted(seg_ids)}")
            check(np.array_equal(sem == IGNORE, ids == 0), f"{ann['file_name']}: void differs from 255")
            for s in ann["segments_info"]:
                check(s["category_id"] in cats, f"unknown category {s['category_id']}")
                check(s["area"] == area[s["id"]], f"{ann['file_name']} segment {s['id']}: area {s['area']} vs {area[s['id']]}")
                ys, xs = np.nonzero(ids == s["id"])
                bbox = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]
                check(s["bbox"] == bbox, f"{ann['file_name']} segment {s['id']}: bbox {s['bbox']} vs {bbox}")
                check(s["iscrowd"] in (0, 1), "iscrowd")
                classes = np.unique(sem[ids == s["id"]])
                check(classes.tolist() == [s["category_id"]], f"segment {s['id']}: classes {classes}")
                segments += 1
            stuff = [s["category_id"] for s in ann["segments_info"] if cats[s["category_id"]]["isthing"] == 0]
            check(len(stuff) == len(set(stuff)), f"{ann['file_name']}: a stuff class in several segments")
        out["splits"][split] = len(js["annotations"])
        out.setdefault("segments", 0)
        out["segments"] += segments
    print(json.dumps(out))


def voc(root):
    label_map = {}
    with open(os.path.join(root, "labelmap.txt"), encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line or line[0] == "#":
                continue
            desc = line.split(":")
            check(len(desc) == 4, f"labelmap.txt: {len(desc)} fields in {line!r}, expected 4")
            check(desc[0] not in label_map, f"labelmap.txt: label {desc[0]!r} twice")
            color = tuple(int(c) for c in desc[1].split(",")) if desc[1] else None
            check(color is None or len(color) == 3, f"labelmap.txt: {desc[0]!r} colour {desc[1]!r}")
            label_map[desc[0]] = color
    inverse = {c: i for i, (name, c) in enumerate(label_map.items()) if c is not None}
    check(len(inverse) == len(label_map), "labelmap.txt: labels without a colour, or shared colours")
    sets = os.path.join(root, "ImageSets", "Segmentation")
    ids = []
    for name in sorted(os.listdir(sets)):
        with open(os.path.join(sets, name)) as f:
            ids += [l.strip() for l in f if l.strip()]
    check(ids, "ImageSets/Segmentation lists no image")
    masks = 0
    pixels = {}
    for item in ids:
        seg = os.path.join(root, "SegmentationClass", item + ".png")
        img = os.path.join(root, "JPEGImages", item + ".jpg")
        check(os.path.isfile(seg), f"no mask {seg}")
        check(os.path.isfile(img), f"no image {img}")
        painted = np.asarray(Image.open(seg).convert("RGB")).astype(np.int64)
        check(Image.open(img).size == (painted.shape[1], painted.shape[0]), f"{item}: image and mask sizes differ")
        packed = painted[:, :, 0] << 16 | painted[:, :, 1] << 8 | painted[:, :, 2]
        for v in np.unique(packed):
            c = (int(v >> 16) & 255, int(v >> 8) & 255, int(v) & 255)
            check(c in inverse, f"{seg}: Undeclared color {c}")
            name = list(label_map)[inverse[c]]
            pixels[name] = pixels.get(name, 0) + int((packed == v).sum())
        masks += 1
    on_disk = {os.path.splitext(f)[0] for f in os.listdir(os.path.join(root, "SegmentationClass"))}
    check(on_disk == set(ids), "SegmentationClass/ and ImageSets/Segmentation/ list different ids")
    print(json.dumps({"ok": True, "labels": len(label_map), "masks": masks, "pixels": pixels}))


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("hf", "mmseg", "coco", "voc"):
        sys.exit(__doc__)
    {"hf": hf, "mmseg": mmseg, "coco": coco, "voc": voc}[sys.argv[1]](sys.argv[2])
