#!/usr/bin/env python3
"""Independent ERP -> perspective-crop reference, written from the convention in docs/geometry.md only.

Used by the golden test: the Rust `project` stage must agree with this to within
bilinear rounding. Float64 bilinear sampling, longitude wraps, latitude clamps.

usage: erp_to_crops.py ERP.png OUTDIR [views rows crop_w crop_h overlap_h overlap_v]
"""
import math
import os
import sys

import numpy as np
from PIL import Image


def focal_from_overlap(view_w, views, overlap):
    half = view_w / 2.0
    delta = 2.0 * math.pi / views

    def overlap_at(f):
        theta = math.atan(half / f)
        return half - f * math.tan(delta - theta)

    lo, hi = 1e-3, 1e5  # overlap decreases as f grows
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        try:
            o = overlap_at(mid)
        except ValueError:
            o = -math.inf
        if o > overlap:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


def main():
    erp_path, out = sys.argv[1], sys.argv[2]
    views, rows, cw, ch, oh, ov = (int(x) for x in (sys.argv[3:9] or [5, 3, 256, 192, 85, 64]))
    erp = np.asarray(Image.open(erp_path).convert("RGB"), dtype=np.float64)
    H, W, _ = erp.shape
    view_h = rows * ch - (rows - 1) * ov
    f = focal_from_overlap(cw, views, oh)
    os.makedirs(out, exist_ok=True)
    xs, ys = np.meshgrid(np.arange(cw) + 0.5, np.arange(ch) + 0.5)
    for v in range(views):
        yaw = 2 * math.pi * v / views
        # camera x right, y down, z forward; world x right, y up, z forward
        right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
        down = np.array([0.0, -1.0, 0.0])
        fwd = np.array([math.sin(yaw), 0.0, math.cos(yaw)])
        for r in range(rows):
            top = r * (ch - ov)
            cx, cy = cw / 2.0, view_h / 2.0 - top
            X = (xs - cx) / f
            Y = (ys - cy) / f
            d = X[..., None] * right + Y[..., None] * down + fwd
            lon = np.arctan2(d[..., 0], d[..., 2])
            lat = np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2]))
            u = (lon / (2 * math.pi) + 0.5) * W - 0.5
            w = (0.5 - lat / math.pi) * H - 0.5
            u0 = np.floor(u)
            w0 = np.floor(w)
            fu = (u - u0)[..., None]
            fw = (w - w0)[..., None]
            u0 = u0.astype(int)
            w0 = w0.astype(int)
            c0, c1 = u0 % W, (u0 + 1) % W
            r0, r1 = np.clip(w0, 0, H - 1), np.clip(w0 + 1, 0, H - 1)
            val = (erp[r0, c0] * (1 - fu) + erp[r0, c1] * fu) * (1 - fw) + (erp[r1, c0] * (1 - fu) + erp[r1, c1] * fu) * fw
            img = np.clip(np.round(val), 0, 255).astype(np.uint8)
            Image.fromarray(img).save(os.path.join(out, f"{v * rows + r:02d}.png"))
    print(f"{f:.6f}")


if __name__ == "__main__":
    main()
