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
              equal, no orphan annotation, flat folders, `reduce_zero_label = False` in the card;
              then `mmseg_config.py` executed as mmengine's Config reads it (`{{ fileDirname }}`
              substituted): METAINFO classes and palette = classes.json, num_classes, each
              dataloader's data_root + data_prefix + img_suffix finding every image and its
              annotation, the IoUMetric evaluator.
  coco DIR    COCO panoptic: `panopticapi.evaluation.pq_compute` (the real reader) of each
              split against itself — it raises on a PNG id missing from the JSON, a JSON id
              missing from the PNG, or an unknown category — and PQ must be 1; then per segment
              its area and bbox against the PNG, categories, `isthing`, the images by
              detectron2's rule (`load_coco_panoptic_json`: `<image_root>/<stem>.jpg` of each
              annotation's `file_name`), and the semantic PNGs against the segments; no
              category id 0 (COCO's void: detectron2's prepare_panoptic_fpn.py maps it to 255),
              image ids unique across the splits; and panopticapi's panoptic -> semantic
              conversion (converters/panoptic2semantic_segmentation.py @ 140e3bb, not on PyPI,
              its contract reproduced: zeros, then `category_id` under each segment) minus 1
              (0 -> 255) equals the semantic PNG pixel for pixel; instances_{split}.json:
              each thing segment's RLE decoded by pycocotools (the real decoder) equals its
              pixels, and re-encoded gives the same string.
  detectron2 DIR
              The card's detectron2/Mask2Former snippet, executed as written (the `PACK = ...`
              line pointed at DIR) with stand-ins for what it imports: detectron2's
              DatasetCatalog/MetadataCatalog (a registry) and Mask2Former's
              `load_coco_panoptic_json` (mask2former/data/datasets/
              register_coco_panoptic_annos_semseg.py @ 161be51; its contract reproduced, the
              same `_convert_category_id` as detectron2's data/datasets/coco_panoptic.py:
              thing map first, else the stuff map; image `<stem>.jpg`; `int(image_id)`).
              Checks: contiguous ids unique over thing + stuff, the thing map agrees with the
              stuff map, door != ceiling, colours per class; every registered record's
              segments, painted with their converted `category_id`, equal the semantic PNG
              (`sem_seg_file_name`) pixel for pixel. Then the card's "Panoptic FPN" snippet,
              with a stand-in for detectron2's `register_coco_panoptic_separated`
              (detectron2 @ 02b5c4e2, data/datasets/coco_panoptic.py: `load_coco_json` of the
              instances JSON, which numbers its categories in sorted id order and sets that
              map on the metadata, where `Metadata.set` refuses a different value already
              there; `load_sem_seg` pairing `<stem>.png` with `<stem>.jpg`): the thing map
              equals load_coco_json's, and every stuff PNG equals what
              datasets/prepare_panoptic_fpn.py (`_process_panoptic_to_semantic`, things 0,
              stuff 1.. in category order, id 0 -> 255) writes from the panoptic JSON and PNG,
              and names each pixel's class as the semantic PNG does.

  hf-parquet DIR [WORK]
              An `hf --shards parquet` pack with the real `datasets`: `load_dataset(DIR)`
              (the card's YAML `configs` name the shards) and, without the card,
              `load_dataset("parquet", data_dir=DIR/data)` (the features then come from the
              shards' `huggingface` schema metadata alone); both: splits and rows = splits/*.txt
              in order (dataset, scene_id, image_id of the manifest), `image` and `label`
              decoded as `Image` features (not raw structs), label mode L, image size = label
              size, label values within the class ids and 255; shard names
              `{split}-NNNNN-of-NNNNN.parquet` numbered 0..N-1 of N, the rows pyarrow counts;
              the card's YAML read by huggingface_hub: license, task_categories, id2label =
              id2label.json, id2color = classes.json. With WORK: each split's first label equals
              WORK/labels/<dataset>/<scene>/<image>.png pixel for pixel.

  voc DIR     Pascal VOC segmentation as CVAT's "Segmentation mask 1.1" importer reads it
              through Datumaro's `voc` format, transcribed (openvinotoolkit/datumaro @ 3d533b9,
              plugins/data_formats/voc/format.py `parse_label_map`, base.py `_parse_masks`,
              util/mask_tools.py `unpaint_mask`; Datumaro pulls in too much for the test venv):
              labelmap.txt lines of exactly four `:` fields, `#` comments, unique names; every
              `SegmentationClass/<id>.png` decoded as colour, each colour looked up in the label
              map ("Undeclared color" otherwise); ids from `ImageSets/Segmentation/*.txt`, each
              with `JPEGImages/<id>.jpg` of the mask's size; `cvat-labels.json` = the label
              map without background, as CVAT mask labels (`#rrggbb`).
  datumaro DIR
              PyPI Datumaro 1.x (the real package, run with .venv-datumaro's python: it pins
              opencv < 5 and pillow 12, which the test venv cannot take) imports the VOC pack
              with the documented command, `dm.Dataset.import_from(DIR, "voc_segmentation")`
              (1.x names the VOC tasks apart; plain "voc" finds no segmentation source):
              subsets train/val with the items of ImageSets/Segmentation, the label
              categories = labelmap.txt, and per item its class masks, painted back with
              their labels, equal SegmentationClass/<id>.png unpainted pixel for pixel.
  cvat-archive DIR
              DIR/cvat-annotations.zip as CVAT's "Segmentation mask 1.1" importer reads it
              (cvat/apps/dataset_manager/formats/mask.py @ 0097fd1: the zip extracted, then
              Datumaro's `voc` format of cvat-ai/datumaro @ 8970bb7, transcribed):
              Python's zipfile opens it and every CRC matches; it holds exactly labelmap.txt,
              ImageSets/Segmentation/default.txt (CVAT's one subset, every item) and per item
              SegmentationClass/ and SegmentationObject/ PNGs; the VOC rules above on the class
              masks; `VocSegmentationExtractor._load_annotations` with object masks: every
              object colour is one of `VocInstColormap = generate_colormap(256)`
              (util/mask_tools.py, the PASCAL colour map), `CompiledMask.get_instance_labels`
              gives each nonzero instance the class of its pixels (one class per instance,
              else Datumaro would keep an arbitrary one), instance 0 (black) is exactly the
              background pixels, so no `background` mask is made; the union of each class's
              instances = its pixels of the class mask.

usage: pack_readers.py hf|hf-parquet|mmseg|coco|detectron2|voc|datumaro|cvat-archive DIR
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


def hf_parquet(root, work=None):
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
    import hashlib
    import re

    import datasets
    import pyarrow.parquet as pq
    from huggingface_hub import DatasetCard

    datasets.disable_progress_bars()
    classes = n_classes(root)
    with open(os.path.join(root, "manifest.jsonl")) as f:
        manifest = [json.loads(l) for l in f]
    out = {"ok": True, "splits": {}, "shards": {}}
    # The shards: names, numbering, rows.
    names = sorted(os.listdir(os.path.join(root, "data")))
    by_split = {}
    for n in names:
        m = re.fullmatch(r"(train|validation)-(\d{5})-of-(\d{5})\.parquet", n)
        check(m is not None, f"data/{n}: not a shard name")
        by_split.setdefault(m.group(1), []).append((int(m.group(2)), int(m.group(3)), n))
    for split, lst in by_split.items():
        check([i for i, _, _ in lst] == list(range(len(lst))), f"{split}: shards {lst}")
        check(all(c == len(lst) for _, c, _ in lst), f"{split}: shard counts {lst}")
        for _, _, n in lst:
            p = os.path.join(root, "data", n)
            out["shards"][n] = {"rows": pq.read_metadata(p).num_rows, "bytes": os.path.getsize(p)}
    card = DatasetCard.load(os.path.join(root, "README.md")).data
    check(card.license == "other", f"card license {card.license}")
    check(card.task_categories == ["image-segmentation"], f"task_categories {card.task_categories}")
    with open(os.path.join(root, "id2label.json")) as f:
        check(card.id2label == json.load(f), "the card's id2label is not id2label.json")
    with open(os.path.join(root, "classes.json")) as f:
        colors = {str(c["id"]): c["color"] for c in json.load(f)}
    check(card.id2color == colors, "the card's id2color is not classes.json's colours")
    loads = {
        "card": lambda: datasets.load_dataset(root),
        "parquet": lambda: datasets.load_dataset("parquet", data_dir=os.path.join(root, "data")),
    }
    for how, load in loads.items():
        ds = load()
        for split, names_file in (("train", "train"), ("validation", "val")):
            items = [l for l in manifest if l["split"] == names_file]
            check([l["name"] for l in items] == split_names(root, names_file), f"{split}: manifest order")
            if not items:
                check(split not in ds, f"{how}: {split} is empty in splits/ but loaded: {ds}")
                out["splits"][split] = 0
                continue
            check(split in ds, f"{how}: no {split} split in {ds}")
            d = ds[split]
            check(len(d) == len(items), f"{how}: {split}: {len(d)} rows for {len(items)} items")
            check(d.column_names == ["image", "label", "dataset", "scene_id", "image_id", "pose"],
                  f"{how}: {split}: columns {d.column_names}")
            for col in ("image", "label"):
                check(isinstance(d.features[col], datasets.Image), f"{how}: {split}: {col} is {d.features[col]}")
            for i, (row, item) in enumerate(zip(d, items)):
                key = (row["dataset"], row["scene_id"], row["image_id"])
                check(key == (item["dataset"], item["scene_id"], item["image_id"]),
                      f"{how}: {split} row {i}: {key}, the manifest has {item['name']}")
                img, lab = row["image"], row["label"]
                check(img.size == lab.size, f"{how}: {split} row {i}: image {img.size}, label {lab.size}")
                check(lab.mode == "L", f"{how}: {split} row {i}: label mode {lab.mode}")
                v = np.unique(np.asarray(lab))
                check(all(x < classes or x == IGNORE for x in v), f"{how}: {split} row {i}: values {v}")
            out["splits"][split] = len(d)
            raw = d.cast_column("image", datasets.Image(decode=False))[0]["image"]
            out.setdefault("first", {})[split] = {
                "name": items[0]["name"], "path": raw["path"],
                "image_sha256": hashlib.sha256(raw["bytes"]).hexdigest()}
            if work is not None:
                r = d[0]
                ref = os.path.join(work, "labels", r["dataset"], r["scene_id"], r["image_id"] + ".png")
                with Image.open(ref) as im:
                    want = np.asarray(im)
                check(np.array_equal(np.asarray(r["label"]), want), f"{how}: {split} row 0: label != {ref}")
                out.setdefault("compared", []).append(os.path.relpath(ref, work))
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
    mmseg_config(root, out)
    print(json.dumps(out))


def mmseg_config(root, out):
    """mmseg_config.py as mmengine's Config.fromfile reads a pure-Python config: the
    predefined `{{ fileDirname }}` replaced by the file's folder, then executed (mmengine
    itself is not installed: it pulls opencv-python beside the venv's headless OpenCV)."""
    import ast

    path = os.path.join(root, "mmseg_config.py")
    with open(path) as f:
        text = f.read()
    ast.parse(text)
    scope = {"dict": dict}
    exec(compile(text.replace("{{ fileDirname }}", root), path, "exec"), scope)
    with open(os.path.join(root, "classes.json")) as f:
        classes = json.load(f)
    meta = scope["METAINFO"]
    check(list(meta["classes"]) == [c["name"] for c in classes], "mmseg_config.py: METAINFO classes differ from classes.json")
    check([list(p) for p in meta["palette"]] == [c["color"] for c in classes], "mmseg_config.py: palette differs from classes.json")
    check(scope["num_classes"] == len(classes), f"mmseg_config.py: num_classes {scope['num_classes']}")
    for split in ("train", "val"):
        loader = scope.get(f"{split}_dataloader")
        if not out["splits"][split]:
            check(loader is None, f"mmseg_config.py: a {split} dataloader over an empty split")
            continue
        ds = loader["dataset"]
        check(ds["type"] == "BaseSegDataset" and ds["reduce_zero_label"] is False and ds["ignore_index"] == 255,
              f"mmseg_config.py: {split} dataset {ds['type']}")
        img_dir = os.path.join(ds["data_root"], ds["data_prefix"]["img_path"])
        ann_dir = os.path.join(ds["data_root"], ds["data_prefix"]["seg_map_path"])
        found = list_dir_or_file(img_dir, ds["img_suffix"])
        check(len(found) == out["splits"][split], f"mmseg_config.py: {split}: {len(found)} images with {ds['img_suffix']}")
        for img in found:
            check(os.path.isfile(os.path.join(ann_dir, img.replace(ds["img_suffix"], ds["seg_map_suffix"]))), f"{split}: {img} has no annotation")
        steps = [d["type"] for d in ds["pipeline"]]
        check(steps[0] == "LoadImageFromFile" and steps[-1] == "PackSegInputs", f"{split} pipeline {steps}")
    if out["splits"]["val"]:
        check(scope["val_evaluator"]["type"] == "IoUMetric", "mmseg_config.py: no IoUMetric evaluator")
    out["config"] = "mmseg_config.py"


def rgb2id(a):
    a = a.astype(np.int64)
    return a[..., 0] + 256 * a[..., 1] + 65536 * a[..., 2]


def coco(root):
    from panopticapi.evaluation import pq_compute

    out = {"ok": True, "splits": {}}
    all_image_ids = []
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
        check(0 not in cats, f"{split}: category id 0 ({cats.get(0, {}).get('name')}) is COCO's void")
        all_image_ids += [im["id"] for im in js["images"]]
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
                # COCO category id = class id + 1 (0 is COCO's void).
                check(classes.tolist() == [s["category_id"] - 1], f"segment {s['id']}: classes {classes}, category {s['category_id']}")
                segments += 1
            # panopticapi's panoptic2semantic_segmentation (save_as_png): 0 = void.
            semantic = np.zeros(ids.shape, dtype=np.uint8)
            for s in ann["segments_info"]:
                semantic[ids == s["id"]] = s["category_id"]
            back = np.where(semantic == 0, IGNORE, semantic.astype(np.int64) - 1)
            check(np.array_equal(back, sem), f"{ann['file_name']}: panopticapi's semantic - 1 differs from the semantic PNG")
            stuff = [s["category_id"] for s in ann["segments_info"] if cats[s["category_id"]]["isthing"] == 0]
            check(len(stuff) == len(set(stuff)), f"{ann['file_name']}: a stuff class in several segments")
        instances(root, split, js, pan_dir)
        out["splits"][split] = len(js["annotations"])
        check(len(set(all_image_ids)) == len(all_image_ids), f"image ids repeat across the splits: {sorted(all_image_ids)}")
        out.setdefault("segments", 0)
        out["segments"] += segments
    print(json.dumps(out))


def instances(root, split, panoptic, pan_dir):
    """instances_{split}.json: the panoptic images, the thing categories, one object per thing
    segment whose RLE pycocotools decodes to that segment's pixels and re-encodes to the same
    string."""
    from pycocotools import mask as mask_util

    with open(os.path.join(root, "annotations", f"instances_{split}.json")) as f:
        js = json.load(f)
    check(js["images"] == panoptic["images"], f"instances_{split}.json: images differ from the panoptic JSON")
    things = {c["id"] for c in panoptic["categories"] if c["isthing"]}
    check({c["id"] for c in js["categories"]} == things, f"instances_{split}.json: categories are not the things")
    by_image = {}
    for o in js["annotations"]:
        by_image.setdefault(o["image_id"], []).append(o)
    ids = [o["id"] for o in js["annotations"]]
    check(len(set(ids)) == len(ids), f"instances_{split}.json: object ids repeat")
    for ann in panoptic["annotations"]:
        pan = rgb2id(np.asarray(Image.open(os.path.join(pan_dir, ann["file_name"])).convert("RGB")))
        segs = [s for s in ann["segments_info"] if s["category_id"] in things]
        objs = by_image.get(ann["image_id"], [])
        check(len(objs) == len(segs), f"{ann['file_name']}: {len(objs)} instances for {len(segs)} thing segments")
        for s, o in zip(segs, objs):
            want = (pan == s["id"]).astype(np.uint8)
            got = mask_util.decode(o["segmentation"])
            check(np.array_equal(got, want), f"{ann['file_name']} segment {s['id']}: RLE decodes to other pixels")
            again = mask_util.encode(np.asfortranarray(want))["counts"].decode()
            check(again == o["segmentation"]["counts"], f"{ann['file_name']} segment {s['id']}: RLE string differs from pycocotools'")
            check((o["category_id"], o["area"], o["bbox"], o["iscrowd"]) == (s["category_id"], s["area"], s["bbox"], s["iscrowd"]),
                  f"{ann['file_name']} segment {s['id']}: instance fields differ")


def card_snippet(root, heading="## Loading"):
    """The first ```python block after `heading` in the pack's README.md."""
    with open(os.path.join(root, "README.md")) as f:
        card = f.read()
    rest = card[card.index(heading):]
    start = rest.index("```python\n") + len("```python\n")
    return rest[start:rest.index("```", start)]


def detectron2(root):
    import types

    code = card_snippet(root)
    check('PACK = "PACK"' in code, "the snippet has no `PACK = \"PACK\"` line")
    code = code.replace('PACK = "PACK"', f"PACK = {root!r}", 1)

    class Catalog(dict):
        def register(self, name, fn):
            check(name not in self, f"{name} registered twice")
            self[name] = fn

        def get(self, name):
            return self[name]()

    class Meta(dict):
        def get(self, name):
            return self.setdefault(name, types.SimpleNamespace(set=lambda **kw: self[name].__dict__.update(kw)))

    dataset_catalog, metadata_catalog = Catalog(), Meta()

    def load_coco_panoptic_json(json_file, image_dir, gt_dir, semseg_dir, meta):
        # Mask2Former's loader, its contract (see the module docstring).
        def _convert_category_id(segment_info, meta):
            if segment_info["category_id"] in meta["thing_dataset_id_to_contiguous_id"]:
                segment_info["category_id"] = meta["thing_dataset_id_to_contiguous_id"][segment_info["category_id"]]
                segment_info["isthing"] = True
            else:
                segment_info["category_id"] = meta["stuff_dataset_id_to_contiguous_id"][segment_info["category_id"]]
                segment_info["isthing"] = False
            return segment_info

        with open(json_file) as f:
            json_info = json.load(f)
        ret = []
        for ann in json_info["annotations"]:
            ret.append(dict(
                file_name=os.path.join(image_dir, os.path.splitext(ann["file_name"])[0] + ".jpg"),
                image_id=int(ann["image_id"]),
                pan_seg_file_name=os.path.join(gt_dir, ann["file_name"]),
                sem_seg_file_name=os.path.join(semseg_dir, ann["file_name"]),
                segments_info=[_convert_category_id(x, meta) for x in ann["segments_info"]],
            ))
        check(len(ret), f"No images found in {image_dir}!")
        for k in ("file_name", "pan_seg_file_name", "sem_seg_file_name"):
            check(os.path.isfile(ret[0][k]), ret[0][k])
        return ret

    mods = {
        "detectron2": types.ModuleType("detectron2"),
        "detectron2.data": types.ModuleType("detectron2.data"),
        "mask2former": types.ModuleType("mask2former"),
        "mask2former.data": types.ModuleType("mask2former.data"),
        "mask2former.data.datasets": types.ModuleType("mask2former.data.datasets"),
        "mask2former.data.datasets.register_coco_panoptic_annos_semseg": types.ModuleType("r"),
    }
    mods["detectron2.data"].DatasetCatalog = dataset_catalog
    mods["detectron2.data"].MetadataCatalog = metadata_catalog
    mods["mask2former.data.datasets.register_coco_panoptic_annos_semseg"].load_coco_panoptic_json = load_coco_panoptic_json
    sys.modules.update(mods)
    scope = {}
    exec(compile(code, "README.md snippet", "exec"), scope)
    meta = scope["meta"]
    with open(os.path.join(root, "classes.json")) as f:
        classes = json.load(f)
    names = [c["name"] for c in classes]
    stuff_map, thing_map = meta["stuff_dataset_id_to_contiguous_id"], meta["thing_dataset_id_to_contiguous_id"]
    check(len(set(stuff_map.values())) == len(stuff_map) == len(classes), f"stuff contiguous ids not unique: {stuff_map}")
    for k, v in thing_map.items():
        check(stuff_map.get(k) == v, f"category {k}: thing contiguous {v}, stuff contiguous {stuff_map.get(k)}")
    contiguous = {meta["stuff_classes"][v]: v for v in stuff_map.values()}
    check(contiguous.get("door") != contiguous.get("ceiling"), f"door and ceiling share contiguous id {contiguous.get('door')}")
    check(len(meta["stuff_colors"]) == len(classes) and len(meta["thing_colors"]) == len(thing_map), "colours per class")
    check(meta["stuff_classes"] == names, "stuff_classes differ from classes.json")
    out = {"ok": True, "registered": {}, "segments": 0}
    for name in sorted(dataset_catalog):
        records = dataset_catalog.get(name)
        md = metadata_catalog[name].__dict__
        check(md.get("ignore_label") == 255 and md.get("evaluator_type") == "coco_panoptic_seg", f"{name}: metadata {sorted(md)}")
        for k in ("image_root", "panoptic_root", "sem_seg_root"):
            check(os.path.isdir(md.get(k, "")), f"{name}: {k} {md.get(k)} is no folder")
        for k in ("panoptic_json", "json_file"):
            check(os.path.isfile(md.get(k, "")), f"{name}: {k} {md.get(k)} is no file")
        ids = [r["image_id"] for r in records]
        check(len(set(ids)) == len(ids), f"{name}: image ids repeat")
        for r in records:
            check(os.path.isfile(r["file_name"]), f"no image {r['file_name']}")
            pan = rgb2id(np.asarray(Image.open(r["pan_seg_file_name"]).convert("RGB")))
            sem = np.asarray(Image.open(r["sem_seg_file_name"]))
            painted = np.full(sem.shape, IGNORE, dtype=np.int64)
            for s in r["segments_info"]:
                c = s["category_id"]
                check(s["isthing"] == (c in thing_map.values()), f"{r['file_name']}: segment {s['id']} isthing")
                painted[pan == s["id"]] = c
                out["segments"] += 1
            check(np.array_equal(painted, sem), f"{r['pan_seg_file_name']}: the converted category ids differ from the semantic PNG at {int((painted != sem).sum())} pixels")
        out["registered"][name] = len(records)
    check(out["registered"], "the snippet registered no dataset")
    out["separated"] = panoptic_fpn(root, names)
    print(json.dumps(out))


def panoptic_fpn(root, names):
    """The card's Panoptic FPN snippet against detectron2's separated registration."""
    import types

    registered = {}

    def register_coco_panoptic_separated(name, metadata, image_root, panoptic_root, panoptic_json, sem_seg_root, instances_json):
        with open(instances_json) as f:
            inst = json.load(f)
        # load_coco_json: id_map = {v: i for i, v in enumerate(sorted(cat ids))}, set on the
        # metadata, which refuses a different value already set there.
        cat_ids = sorted(c["id"] for c in inst["categories"])
        id_map = {v: i for i, v in enumerate(cat_ids)}
        check(metadata["thing_dataset_id_to_contiguous_id"] == id_map,
              f"{name}: the thing map differs from load_coco_json's {id_map}: Metadata.set would refuse it")
        by_id = {c["id"]: c["name"] for c in inst["categories"]}
        check(metadata["thing_classes"] == [by_id[i] for i in cat_ids], f"{name}: thing_classes")
        registered[name] = (metadata, image_root, panoptic_root, panoptic_json, sem_seg_root)

    mods = {"detectron2.data.datasets": types.ModuleType("detectron2.data.datasets")}
    mods["detectron2.data.datasets"].register_coco_panoptic_separated = register_coco_panoptic_separated
    sys.modules.update(mods)
    code = card_snippet(root, "### Panoptic FPN")
    check('PACK = "PACK"' in code, "the Panoptic FPN snippet has no `PACK = \"PACK\"` line")
    exec(compile(code.replace('PACK = "PACK"', f"PACK = {root!r}", 1), "README.md snippet", "exec"), {})
    check(registered, "the Panoptic FPN snippet registered nothing")
    maps = 0
    for name, (meta, image_root, pan_root, pan_json, sem_root) in registered.items():
        with open(pan_json) as f:
            js = json.load(f)
        cats = js["categories"]
        # prepare_panoptic_fpn.separate_coco_semantic_from_panoptic's id map.
        stuff_ids = [c["id"] for c in cats if c["isthing"] == 0]
        id_map = {k: i + 1 for i, k in enumerate(stuff_ids)}
        id_map.update({c["id"]: 0 for c in cats if c["isthing"] == 1})
        id_map[0] = 255
        # builtin_meta._get_coco_panoptic_separated_meta: stuff i + 1, and 0 ("things") -> 0.
        want_meta = {k: i + 1 for i, k in enumerate(stuff_ids)}
        want_meta[0] = 0
        check(meta["stuff_dataset_id_to_contiguous_id"] == want_meta,
              f"{name}: stuff_dataset_id_to_contiguous_id differs from detectron2's separated metadata")
        check(len(meta["stuff_classes"]) == len(meta["stuff_colors"]) == len(stuff_ids) + 1, f"{name}: stuff classes/colours")
        pngs = sorted(os.listdir(sem_root))
        jpgs = sorted(os.listdir(image_root))
        # load_sem_seg pairs by file stem.
        check([os.path.splitext(x)[0] for x in pngs] == [os.path.splitext(x)[0] for x in jpgs],
              f"{name}: {sem_root} and {image_root} do not pair by stem")
        sem_dir = os.path.join(root, "annotations", os.path.basename(sem_root).replace("panoptic_stuff_", "panoptic_semseg_"))
        for ann in js["annotations"]:
            ids = rgb2id(np.asarray(Image.open(os.path.join(pan_root, ann["file_name"])).convert("RGB")))
            want = np.full(ids.shape, 255, dtype=np.uint8)
            for s in ann["segments_info"]:
                want[ids == s["id"]] = id_map[s["category_id"]]
            got = np.asarray(Image.open(os.path.join(sem_root, ann["file_name"])))
            check(got.dtype == np.uint8 and np.array_equal(got, want),
                  f"{ann['file_name']}: the stuff map differs from prepare_panoptic_fpn's at {int((got != want).sum())} pixels")
            sem = np.asarray(Image.open(os.path.join(sem_dir, ann["file_name"])))
            stuff_px = (got != 0) & (got != 255)
            named = np.array(meta["stuff_classes"])[got[stuff_px]]
            check(np.array_equal(named, np.array(names)[sem[stuff_px]]), f"{ann['file_name']}: stuff classes named differently")
            maps += 1
    return maps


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
    # cvat-labels.json (CVAT's raw label format): every labelmap label but background, as a
    # mask label with the same colour.
    with open(os.path.join(root, "cvat-labels.json"), encoding="utf-8") as f:
        cvat = json.load(f)
    want = [(n, "#%02x%02x%02x" % c) for n, c in label_map.items() if n != "background"]
    check([(l["name"], l["color"]) for l in cvat] == want, "cvat-labels.json differs from labelmap.txt")
    check(all(l["type"] == "mask" and l["attributes"] == [] for l in cvat), "cvat-labels.json: not mask labels")
    on_disk = {os.path.splitext(f)[0] for f in os.listdir(os.path.join(root, "SegmentationClass"))}
    check(on_disk == set(ids), "SegmentationClass/ and ImageSets/Segmentation/ list different ids")
    print(json.dumps({"ok": True, "labels": len(label_map), "masks": masks, "pixels": pixels}))


def datumaro(root):
    import logging

    logging.disable(logging.WARNING)
    import datumaro as dm
    from datumaro.components.annotation import AnnotationType, Mask

    ds = dm.Dataset.import_from(root, "voc_segmentation")  # the documented command
    labels = [l.name for l in ds.categories()[AnnotationType.label]]
    colors = []
    with open(os.path.join(root, "labelmap.txt"), encoding="utf-8") as f:
        for line in f:
            if line.strip() and not line.startswith("#"):
                name, rgb, _, _ = line.strip().split(":")
                colors.append((name, tuple(int(c) for c in rgb.split(","))))
    check(labels == [n for n, _ in colors], f"Datumaro's labels differ from labelmap.txt: {labels[:5]}...")
    out = {"ok": True, "datumaro": dm.__version__, "labels": len(labels), "subsets": {}, "pixels": {}}
    for subset in ("train", "val"):
        sets = os.path.join(root, "ImageSets", "Segmentation", f"{subset}.txt")
        with open(sets) as f:
            names = sorted(l.strip() for l in f if l.strip())
        items = sorted(ds.get_subset(subset), key=lambda i: i.id) if names else []
        check([i.id for i in items] == names, f"{subset}: Datumaro items {[i.id for i in items][:3]} vs {names[:3]}")
        for item in items:
            painted = np.asarray(Image.open(os.path.join(root, "SegmentationClass", item.id + ".png")).convert("RGB"))
            want = np.full(painted.shape[:2], -1, dtype=np.int64)
            for k, (_, c) in enumerate(colors):
                want[(painted == c).all(axis=2)] = k
            got = np.full(painted.shape[:2], 0, dtype=np.int64)  # background: no mask
            masks = [a for a in item.annotations if isinstance(a, Mask)]
            for a in masks:
                got[a.image.astype(bool)] = a.label
                out["pixels"][labels[a.label]] = out["pixels"].get(labels[a.label], 0) + int(a.image.astype(bool).sum())
            check(np.array_equal(got, want), f"{item.id}: Datumaro's masks differ from the PNG at {int((got != want).sum())} pixels")
        out["subsets"][subset] = len(items)
    print(json.dumps(out))


def voc_colormap(n=256):
    """Datumaro's `generate_colormap` (util/mask_tools.py), the PASCAL VOC palette."""
    out = {}
    for i in range(n):
        c, idx = [0, 0, 0], i
        for j in range(7, -1, -1):
            for ch in range(3):
                c[ch] |= ((idx >> ch) & 1) << j
            idx >>= 3
        out[i] = tuple(c)
    return out


def cvat_archive(root):
    import tempfile
    import zipfile

    path = os.path.join(root, "cvat-annotations.zip")
    with zipfile.ZipFile(path) as z:
        check(z.testzip() is None, "cvat-annotations.zip: a member's CRC does not match")
        names = z.namelist()
        with tempfile.TemporaryDirectory() as tmp:
            z.extractall(tmp)
            ids = [l.strip() for l in open(os.path.join(tmp, "ImageSets/Segmentation/default.txt")) if l.strip()]
            listed = sorted(set(split_names(root, "train") + split_names(root, "val")))
            check(sorted(ids) == listed, "default.txt does not list every item of the pack")
            want = {"labelmap.txt", "ImageSets/Segmentation/default.txt"}
            want |= {f"SegmentationClass/{i}.png" for i in ids} | {f"SegmentationObject/{i}.png" for i in ids}
            check(set(names) == want and len(names) == len(want), f"archive members: {sorted(set(names) ^ want)}")
            label_map = {}
            for line in open(os.path.join(tmp, "labelmap.txt"), encoding="utf-8"):
                line = line.strip()
                if line and line[0] != "#":
                    desc = line.split(":")
                    check(len(desc) == 4, f"labelmap.txt: {line!r}")
                    label_map[desc[0]] = tuple(int(c) for c in desc[1].split(","))
            inverse = {c: i for i, c in enumerate(label_map.values())}
            inst_inverse = {c: i for i, c in voc_colormap().items()}
            instances = 0
            for item in ids:
                # The class mask must be the pack's own, byte for byte.
                with open(os.path.join(root, "SegmentationClass", item + ".png"), "rb") as f:
                    same = f.read() == z.read(f"SegmentationClass/{item}.png")
                check(same, f"{item}: the archive's class mask is not the pack's")
                def unpaint(p, inv, what):
                    a = np.asarray(Image.open(p).convert("RGB")).astype(np.int64)
                    packed = a[:, :, 0] << 16 | a[:, :, 1] << 8 | a[:, :, 2]
                    out = np.zeros(packed.shape, dtype=np.int64)
                    for v in np.unique(packed):
                        c = (int(v >> 16) & 255, int(v >> 8) & 255, int(v) & 255)
                        check(c in inv, f"{p}: Undeclared {what} color {c}")
                        out[packed == v] = inv[c]
                    return out
                cls = unpaint(os.path.join(tmp, "SegmentationClass", item + ".png"), inverse, "class")
                obj = unpaint(os.path.join(tmp, "SegmentationObject", item + ".png"), inst_inverse, "instance")
                check(cls.shape == obj.shape, f"{item}: class and object masks differ in size")
                # CompiledMask.get_instance_labels: {instance: class} over the nonzero instances.
                pairs = np.unique((cls << 16) + obj)
                labels = {}
                for k in pairs:
                    inst, c = int(k & 0xFFFF), int(k >> 16)
                    if inst:
                        check(inst not in labels, f"{item}: instance {inst} has pixels of two classes")
                        labels[inst] = c
                check(all(c != 0 for c in labels.values()), f"{item}: an instance of the background label")
                check(np.array_equal(obj == 0, cls == 0), f"{item}: instance 0 is not exactly the background")
                painted = np.zeros_like(cls)
                for inst, c in labels.items():
                    painted[obj == inst] = c
                check(np.array_equal(painted, cls), f"{item}: the instances do not paint the class mask")
                instances += len(labels)
    print(json.dumps({"ok": True, "items": len(ids), "instances": instances, "members": len(names)}))


if __name__ == "__main__":
    readers = {"hf": hf, "hf-parquet": hf_parquet, "mmseg": mmseg, "coco": coco, "detectron2": detectron2, "voc": voc, "datumaro": datumaro,
               "cvat-archive": cvat_archive}
    if sys.argv[1:2] == ["hf-parquet"] and len(sys.argv) == 4:
        hf_parquet(sys.argv[2], sys.argv[3])
        sys.exit(0)
    if len(sys.argv) != 3 or sys.argv[1] not in readers:
        sys.exit(__doc__)
    readers[sys.argv[1]](sys.argv[2])
