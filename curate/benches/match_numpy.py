#!/usr/bin/env python3
"""A straightforward numpy implementation of the `match` computation on the inputs that
benches/matching.rs writes to target/bench-match/: splat every crop region, merge
same-class regions across crops where they agree (iteratively), IoU inside the merged
footprint of every mask against every merged region, the strict tau test, composition
(largest first) and the raw map (nearest crop centre). Prints ms per panorama and the
number of labelled masks (to compare with the Rust result).
"""
import os
import statistics
import sys
import time

import numpy as np

D = sys.argv[1] if len(sys.argv) > 1 else "target/bench-match"
TAU, MERGE = 0.7, 0.5


def run(crops, masks, pairs, offsets, nearest):
    H, W = 512, 1024
    n = H * W
    regions, fps = [], []
    raw = np.full(n, 255, np.uint8)
    for k in range(len(crops)):
        e, c = pairs[offsets[k]:offsets[k + 1], 0], pairs[offsets[k]:offsets[k + 1], 1]
        fp = np.zeros(n, bool)
        fp[e] = True
        fps.append(fp)
        lab = crops[k].ravel()[c]
        own = nearest.ravel()[e] == k
        raw[e[own]] = lab[own]
        for cls in np.unique(lab[lab != 255]):
            m = np.zeros(n, bool)
            m[e[lab == cls]] = True
            regions.append([int(cls), m, fp.copy()])
    merged = True
    while merged:
        merged = False
        i = 0
        while i < len(regions):
            j = i + 1
            while j < len(regions):
                a, b = regions[i], regions[j]
                if a[0] == b[0]:
                    a_in, b_in = (a[1] & b[2]).sum(), (b[1] & a[2]).sum()
                    small = min(a_in, b_in)
                    if small > 0 and (a[1] & b[1]).sum() / small >= MERGE:
                        a[1] |= b[1]
                        a[2] |= b[2]
                        regions.pop(j)
                        merged = True
                        continue
                j += 1
            i += 1
    flat = masks.reshape(len(masks), -1)
    labels = []
    for m in flat:
        best, cls = 0.0, None
        for r in regions:
            inter = (m & r[1]).sum()
            if inter == 0:
                continue
            iou = inter / ((m & r[2]).sum() + r[1].sum() - inter)
            if iou > best:
                best, cls = iou, r[0]
        labels.append(cls if best > TAU else None)
    out = np.full(n, 255, np.uint8)
    areas = flat.sum(1)
    for k in sorted((k for k in range(len(flat)) if labels[k] is not None), key=lambda k: -areas[k]):
        out[flat[k]] = labels[k]
    return out, raw, labels


def main():
    crops = np.load(os.path.join(D, "crops.npy"))
    masks = np.load(os.path.join(D, "masks.npy")).astype(bool)
    pairs, offsets = np.load(os.path.join(D, "footprints.npy")), np.load(os.path.join(D, "offsets.npy"))
    nearest = np.load(os.path.join(D, "nearest.npy"))
    times = []
    for _ in range(3):
        t = time.perf_counter()
        _, _, labels = run(crops, masks, pairs, offsets, nearest)
        times.append((time.perf_counter() - t) * 1e3)
    print(f"numpy {np.__version__}: match_1024x512/{len(masks)}_masks_15_crops {statistics.median(times):.1f} ms; labelled masks {sum(l is not None for l in labels)}")


if __name__ == "__main__":
    main()
