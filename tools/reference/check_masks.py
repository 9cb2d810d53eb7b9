#!/usr/bin/env python3
"""Checks masks.json files against pycocotools (the reference COCO RLE implementation).

For every mask: pycocotools.mask.decode must give a mask whose pixel count is `area`, whose
bounding box is `bbox`, and re-encoding it with pycocotools.mask.encode must give exactly
the same `counts` string. Prints a JSON summary; exits 1 on any mismatch.

usage: check_masks.py masks.json [more.json ...]
"""
import json
import sys

import numpy as np
import pycocotools.mask as M


def bbox(mask):
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def main():
    problems, n = [], 0
    for path in sys.argv[1:]:
        for m in json.load(open(path)):
            n += 1
            seg = m["segmentation"]
            rle = {"size": seg["size"], "counts": seg["counts"].encode()}
            d = M.decode(rle)
            if d.shape != tuple(seg["size"]):
                problems.append(f"{path} mask {m['id']}: decoded shape {d.shape} != size {seg['size']}")
                continue
            if int(d.sum()) != m["area"] or int(M.area(rle)) != m["area"]:
                problems.append(f"{path} mask {m['id']}: area {m['area']} but decoded {int(d.sum())}")
            if bbox(d) != m["bbox"]:
                problems.append(f"{path} mask {m['id']}: bbox {m['bbox']} but decoded {bbox(d)}")
            again = M.encode(np.asfortranarray(d))["counts"].decode()
            if again != seg["counts"]:
                problems.append(f"{path} mask {m['id']}: pycocotools re-encodes to a different string")
    print(json.dumps({"masks": n, "problems": problems}))
    sys.exit(1 if problems or n == 0 else 0)


if __name__ == "__main__":
    main()
