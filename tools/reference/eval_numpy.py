#!/usr/bin/env python3
"""Independent mIoU / mAcc for the synthetic world, from the PNGs alone (numpy).

Ground truth: <gt>/<scene>/<image>/semantic.png (ScanNet++ ids, 255 void). Predictions:
<out>/work/synth/<scene>/<image>/<stage file>. Unlabelled prediction pixels (255) count as
wrong; void ground truth is ignored; classes without ground-truth pixels are left out.
Prints JSON {"miou", "macc", "images", "per_class": {id: {"iou", "acc", "gt_pixels"}}}.

usage: eval_numpy.py OUT GT raw|matched|verified
"""
import glob
import json
import os
import sys

import numpy as np
from PIL import Image

FILES = {"raw": "match/semantic_raw.png", "matched": "match/semantic_matched.png", "verified": "verify/semantic_verified.png"}


def main():
    out, gt_root, stage = sys.argv[1], sys.argv[2], sys.argv[3]
    conf = np.zeros((256, 256), np.int64)
    n = 0
    for d in sorted(glob.glob(os.path.join(out, "work", "synth", "*", "*"))):
        scene, image = d.split(os.sep)[-2:]
        pred_path = os.path.join(d, FILES[stage])
        if not os.path.exists(pred_path):
            continue
        gt = np.asarray(Image.open(os.path.join(gt_root, scene, image, "semantic.png")), np.int64)
        pred = np.asarray(Image.open(pred_path), np.int64)
        conf += np.bincount((gt * 256 + pred).ravel(), minlength=65536).reshape(256, 256)
        n += 1
    per = {}
    for c in range(255):
        g = int(conf[c, :].sum())
        if g == 0:
            continue
        tp = int(conf[c, c])
        fp = int(conf[:255, c].sum()) - tp
        per[c] = {"iou": tp / (g + fp), "acc": tp / g, "gt_pixels": g}
    print(json.dumps({"images": n, "miou": float(np.mean([v["iou"] for v in per.values()])), "macc": float(np.mean([v["acc"] for v in per.values()])), "per_class": per}))


if __name__ == "__main__":
    main()
