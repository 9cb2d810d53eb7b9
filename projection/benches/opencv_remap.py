#!/usr/bin/env python3
"""OpenCV baseline for benches/remap.rs: the same 15 crops of the paper grid from a
1024x512 ERP with cv2.remap (bilinear, cached fixed-point maps), and the splat back
(cv2.remap nearest with cached inverse maps, composited by nearest crop centre).

Prints milliseconds per panorama (median of repeats) at OpenCV's default threads and at 1.
"""
import math
import statistics
import sys
import time

import cv2
import numpy as np

W, H = 1024, 512
VIEWS, ROWS, CW, CH, OH, OV = 5, 3, 256, 192, 85, 64


def focal():
    half = CW / 2
    delta = 2 * math.pi / VIEWS
    lo, hi = 1.0, 1e4
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        o = half - mid * math.tan(delta - math.atan(half / mid))
        lo, hi = (mid, hi) if o > OH else (lo, mid)
    return math.sqrt(lo * hi)


def cameras(f):
    view_h = ROWS * CH - (ROWS - 1) * OV
    for v in range(VIEWS):
        yaw = 2 * math.pi * v / VIEWS
        R = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, -1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
        for r in range(ROWS):
            yield R, CW / 2, view_h / 2 - r * (CH - OV)


def forward_maps(f):
    xs, ys = np.meshgrid(np.arange(CW) + 0.5, np.arange(CH) + 0.5)
    maps = []
    for R, cx, cy in cameras(f):
        d = np.stack([(xs - cx) / f, (ys - cy) / f, np.ones_like(xs)], -1) @ R.T
        lon = np.arctan2(d[..., 0], d[..., 2])
        lat = np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2]))
        mx = ((lon / (2 * math.pi) + 0.5) * W - 0.5).astype(np.float32)
        my = ((0.5 - lat / math.pi) * H - 0.5).astype(np.float32)
        maps.append(cv2.convertMaps(mx, my, cv2.CV_16SC2))
    return maps


def inverse_maps(f):
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    lon = 2 * math.pi * (u / W - 0.5)
    lat = math.pi * (0.5 - v / H)
    ray = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], -1)
    maps, best, owner = [], np.full((H, W), -np.inf), np.full((H, W), -1)
    for k, (R, cx, cy) in enumerate(cameras(f)):
        c = ray @ R  # camera-frame rays (R^T applied to row vectors)
        z = c[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = f * c[..., 0] / z + cx
            y = f * c[..., 1] / z + cy
        inside = (z > 0) & (x >= 0) & (y >= 0) & (x < CW) & (y < CH)
        mx = np.where(inside, np.floor(x), -1).astype(np.float32)
        my = np.where(inside, np.floor(y), -1).astype(np.float32)
        maps.append(cv2.convertMaps(mx, my, cv2.CV_16SC2))
        centre = np.array([0.0, 0.0, 1.0]) @ R.T  # crop centre ray approx (row offset ignored below)
        cx_ray = np.array([0.0, (CH / 2 - cy) / f, 1.0]) @ R.T
        cos = (ray @ cx_ray) / np.linalg.norm(cx_ray)
        take = inside & (cos > best)
        best = np.where(take, cos, best)
        owner = np.where(take, k, owner)
    return maps, owner


def timeit(fn, n):
    fn()
    t = []
    for _ in range(n):
        s = time.perf_counter()
        fn()
        t.append((time.perf_counter() - s) * 1e3)
    return statistics.median(t)


def main():
    pano_path = sys.argv[1] if len(sys.argv) > 1 else "fixtures/images/real_indoor_pano_1024x512.png"
    erp = cv2.imread(pano_path)
    f = focal()
    fmaps = forward_maps(f)
    imaps, owner = inverse_maps(f)
    labels = [np.full((CH, CW), k, np.uint8) for k in range(15)]
    masks = [owner == k for k in range(15)]

    def crops():
        return [cv2.remap(erp, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP) for m1, m2 in fmaps]

    def splat():
        out = np.full((H, W), 255, np.uint8)
        for k, (m1, m2) in enumerate(imaps):
            s = cv2.remap(labels[k], m1, m2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
            out[masks[k]] = s[masks[k]]
        return out

    for threads in (cv2.getNumThreads(), 1):
        cv2.setNumThreads(threads)
        print(f"opencv {cv2.__version__} threads={threads}: sample_15_crops {timeit(crops, 200):.3f} ms, "
              f"splat_15_crops_nearest {timeit(splat, 50):.3f} ms")


if __name__ == "__main__":
    main()
