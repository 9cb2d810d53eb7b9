#!/usr/bin/env python3
"""What transformers' Sam3TrackerModel itself gives for the prompts of a `sam3`
masks.json (tests/cli/sam3_tracker_tiny.rs, `make test-models`).

For each record whose crop box is the whole panorama (and that does not come from the
rolled seam pass), the record's point goes through the PyTorch model (the tiny model of
tools/export/sam3_tracker_tiny.py, with the same output gain as the graph the stage ran);
of its three masks, the one whose predicted IoU is the record's is upsampled to the panorama
as SAM3's SAM2Transforms.postprocess_masks does (bilinear, align_corners=False, no hole
filling: run the stage with sam3.max_hole_area = 0) and thresholded at 0. Prints JSON: per
record the COCO RLE string of the reference mask (encoded here, pycocotools' format) and
the count of pixels whose upsampled logit is within 1e-4 of the threshold.

The image is preprocessed exactly as curate's resize_normalize_chw (a float32 port with the
same operation order), so both sides see the same pixel values.
"""

import argparse
import json
import sys

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from transformers import Sam3TrackerModel


def resize_normalize_chw(img, out_w, out_h, mean=0.5, std=0.5):
    """curate/src/models/preprocess.rs, in float32 with the same order of operations."""
    h, w, _ = img.shape

    def taps(n_dst, n_src):
        s = np.maximum((np.arange(n_dst, dtype=np.float64) + 0.5) * n_src / n_dst - 0.5, 0.0)
        i0 = np.minimum(np.floor(s).astype(np.int64), n_src - 1)
        return i0, np.minimum(i0 + 1, n_src - 1), (s - i0).astype(np.float32)

    x0, x1, fx = taps(out_w, w)
    y0, y1, fy = taps(out_h, h)
    src = img.astype(np.float32)
    scale = np.float32(1.0 / (255.0 * std))
    bias = np.float32(mean / std)
    one = np.float32(1.0)
    r0, r1 = src[y0], src[y1]  # [out_h, w, 3]
    fxc = fx[None, :, None]
    top = r0[:, x0] * (one - fxc) + r0[:, x1] * fxc
    bottom = r1[:, x0] * (one - fxc) + r1[:, x1] * fxc
    fyc = fy[:, None, None]
    out = (top * (one - fyc) + bottom * fyc) * scale - bias
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def coco_rle(mask):
    """pycocotools' compressed RLE string of a bool [h, w] mask (column-major runs)."""
    flat = mask.T.reshape(-1)
    counts, run, prev = [], 0, False
    for v in flat:
        if v != prev:
            counts.append(run)
            run, prev = 0, v
        run += 1
    counts.append(run)
    out = []
    for i, x in enumerate(counts):
        if i > 2:
            x -= counts[i - 2]
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="the hf/ folder of sam3_tracker_tiny.py")
    ap.add_argument("--image", required=True, help="the panorama the stage ran on")
    ap.add_argument("--masks", required=True, help="the stage's masks.json")
    ap.add_argument("--mask-gain", type=float, default=1.0)
    ap.add_argument("--iou-power", type=float, default=1.0)
    ap.add_argument("--limit", type=int, default=4)
    a = ap.parse_args()
    torch.set_num_threads(1)
    model = Sam3TrackerModel.from_pretrained(a.model).eval()
    img = np.asarray(Image.open(a.image).convert("RGB"))
    h, w, _ = img.shape
    side = model.config.prompt_encoder_config.image_size
    pixels = torch.from_numpy(resize_normalize_chw(img, side, side))[None]
    with torch.no_grad():
        embeddings = model.get_image_embeddings(pixels)
    records = json.load(open(a.masks))
    picked = [r for r in records if r["crop_box"] == [0, 0, w, h] and not r["seam"]][: a.limit]
    if not picked:
        sys.exit("no whole-panorama record to compare")
    out = []
    for r in picked:
        if r["segmentation"]["size"] != [h, w]:
            sys.exit(f"mask {r['id']} is {r['segmentation']['size']}, the image {h}x{w}")
        x, y = r["point"]
        point = [np.float32(x * side / w), np.float32(y * side / h)]
        with torch.no_grad():
            o = model(
                image_embeddings=embeddings,
                input_points=torch.tensor([[[point]]], dtype=torch.float32),
                input_labels=torch.tensor([[[1]]], dtype=torch.int64),
                multimask_output=True,
            )
        iou = o.iou_scores[0, 0]
        if a.iou_power != 1.0:
            iou = iou.clamp(min=1e-6) ** a.iou_power
        k = int(np.argmin(np.abs(iou.numpy().astype(np.float64) - r["predicted_iou"])))
        logits = o.pred_masks[0, 0, k] * a.mask_gain
        up = F.interpolate(logits[None, None], (h, w), mode="bilinear", align_corners=False)[0, 0].numpy()
        mask = up > 0.0
        out.append(
            {
                "id": r["id"],
                "mask_index": k,
                "predicted_iou": float(iou[k]),
                "counts": coco_rle(mask),
                "area": int(mask.sum()),
                "fragile": int((np.abs(up) < 1e-4).sum()),
            }
        )
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
