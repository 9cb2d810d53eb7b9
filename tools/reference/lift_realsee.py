#!/usr/bin/env python3
"""Independent Realsee3D depth lifting, written from the dataset's documented convention
(Realsee3D DATASET_STRUCTURE.md and scripts/generate_pcd.py, as summarised in
docs/datasets.md), not from curate's Rust.

For pixel (ix, iy) of an h x w depth map:
    lon = (ix / w - 0.5) * 2 pi,  lat = (iy / h - 0.5) * pi     (no half-pixel offset)
    ray = (cos(lat) sin(lon), sin(lat), cos(lat) cos(lon))      (x right, y down, z forward)
    metres = value / depth_scale;  p_cam = ray * metres;  p_world = ext @ [p_cam, 1]
Pixels with value 0 (or masked out: pano_mask.png != 255, channel 0) have no point.

usage: lift_realsee.py VIEWPOINT_DIR OUT.f64
Writes h*w*3 little-endian float64 (row-major, NaN where there is no point).
"""
import os
import sys

import numpy as np
from PIL import Image


def lift(vp_dir):
    depth = np.array(Image.open(os.path.join(vp_dir, "depth_image.png"))).astype(np.float64)
    with open(os.path.join(vp_dir, "depth_scale.txt")) as f:
        scale = float(f.read().strip())
    with open(os.path.join(vp_dir, "extrinsics.txt")) as f:
        ext = np.array([float(t) for t in f.read().split()], dtype=np.float64).reshape(4, 4)
    h, w = depth.shape
    metres = depth / scale
    valid = depth > 0
    mask_path = os.path.join(vp_dir, "pano_mask.png")
    if os.path.exists(mask_path):
        m = np.array(Image.open(mask_path))
        if m.ndim == 3:
            m = m[..., 0]
        valid &= m == 255
    iy, ix = np.meshgrid(np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij")
    lon = (ix / w - 0.5) * 2.0 * np.pi
    lat = (iy / h - 0.5) * np.pi
    ray = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)
    p_cam = ray * metres[..., None]
    homo = np.concatenate([p_cam, np.ones((h, w, 1))], axis=-1).reshape(-1, 4)
    p_world = (ext @ homo.T).T[:, :3].reshape(h, w, 3)
    p_world[~valid] = np.nan
    return p_world


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    pts = lift(sys.argv[1])
    pts.astype("<f8").tofile(sys.argv[2])


if __name__ == "__main__":
    main()
