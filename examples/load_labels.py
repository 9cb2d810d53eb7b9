#!/usr/bin/env python3
"""Load curate's `labels/` the way a PyTorch `Dataset` would: one (image, label) pair per
manifest line, as numpy arrays. Only numpy and Pillow are needed; wrap it in
`torch.utils.data.Dataset` (it already has `__len__` and `__getitem__`).

    ds = CurateLabels("out/labels")
    image, label = ds[0]        # uint8 [H, W, 3], uint8 [H, W] (0..99, 255 = ignore)
    ds.classes[label[0, 0]]     # class name

Panoptic exports (`export.format = "panoptic"`) give `label` as class ids and `instance`
as instance ids: `ds.item(i)["instance"]`.

usage (a quick check): load_labels.py LABELS_DIR
"""
import json
import os
import sys

import numpy as np
from PIL import Image

IGNORE = 255


class CurateLabels:
    def __init__(self, root):
        self.root = root
        with open(os.path.join(root, "classes.json")) as f:
            self.classes = [c["name"] for c in json.load(f)]
        with open(os.path.join(root, "manifest.jsonl")) as f:
            self.items = [json.loads(line) for line in f if line.strip()]

    def __len__(self):
        return len(self.items)

    def item(self, i):
        m = self.items[i]
        lab = np.asarray(Image.open(os.path.join(self.root, m["label"])))
        out = {"meta": m}
        if m["format"] == "panoptic":
            # id = instance * 256 + class, stored as R + 256 G + 65536 B: R = class.
            rgb = lab.astype(np.int64)
            pan = rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]
            out["instance"] = (pan // 256).astype(np.int32)
            out["label"] = np.where(pan == 0, IGNORE, pan % 256).astype(np.uint8)
        else:
            out["label"] = lab.astype(np.uint8)
        img = Image.open(m["source"]).convert("RGB")
        if img.size != (m["width"], m["height"]):
            img = img.resize((m["width"], m["height"]), Image.BILINEAR)
        out["image"] = np.asarray(img)
        return out

    def __getitem__(self, i):
        it = self.item(i)
        return it["image"], it["label"]


if __name__ == "__main__":
    ds = CurateLabels(sys.argv[1])
    summary = []
    for i in range(len(ds)):
        image, label = ds[i]
        assert image.shape[:2] == label.shape and image.dtype == np.uint8 and label.dtype == np.uint8
        ids = np.unique(label)
        assert all(v < len(ds.classes) or v == IGNORE for v in ids), ids
        summary.append({"label": ds.items[i]["label"], "shape": list(label.shape), "classes": [ds.classes[v] for v in ids if v != IGNORE]})
    print(json.dumps({"items": len(ds), "first": summary[:1]}))
