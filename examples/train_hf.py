#!/usr/bin/env python3
"""Trains a randomly initialised small UNet for a few steps on a `curate pack --format hf`
folder, read with Hugging Face `datasets` and nothing of curate's: the glue a trainer needs
is `load_dataset("imagefolder", data_dir=PACK)` and `ignore_index=255`.

    python examples/train_hf.py PACK [--steps 20] [--size 256x128] [--batch 2] [--seed 0]

Prints one line per step (`step 1 loss 4.6052`) and, at the end, the validation loss and
pixel accuracy when the pack has a validation split. `make train-example` makes a pack from
the fixtures and runs this on it (torch lives in its own venv, outside `make test`).
"""
import argparse
import json
import os

import datasets
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

IGNORE = 255


def block(cin, cout):
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


class SmallUNet(nn.Module):
    """Three levels, 16-32-64 channels: enough to see the loss fall, small enough for a CPU."""

    def __init__(self, classes):
        super().__init__()
        self.e1, self.e2, self.e3 = block(3, 16), block(16, 32), block(32, 64)
        self.d2, self.d1 = block(64 + 32, 32), block(32 + 16, 16)
        self.head = nn.Conv2d(16, classes, 1)

    def forward(self, x):
        x1 = self.e1(x)
        x2 = self.e2(F.max_pool2d(x1, 2))
        x3 = self.e3(F.max_pool2d(x2, 2))
        y = self.d2(torch.cat([F.interpolate(x3, scale_factor=2.0), x2], 1))
        y = self.d1(torch.cat([F.interpolate(y, scale_factor=2.0), x1], 1))
        return self.head(y)


def to_tensors(rows, size):
    """A batch of `datasets` rows (PIL `image`, PIL `label`) → float images, long labels."""
    w, h = size
    images, labels = [], []
    for img, lab in zip(rows["image"], rows["label"]):
        img = img.convert("RGB").resize((w, h), resample=2)  # bilinear
        lab = lab.resize((w, h), resample=0)  # nearest: labels are ids
        images.append(torch.from_numpy(np.asarray(img, dtype=np.float32) / 127.5 - 1.0).permute(2, 0, 1))
        labels.append(torch.from_numpy(np.asarray(lab, dtype=np.int64)))
    return torch.stack(images), torch.stack(labels)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("pack")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--size", default="256x128", help="training size WxH (ERP, 2:1)")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    size = tuple(int(v) for v in a.size.split("x"))
    torch.manual_seed(a.seed)
    torch.use_deterministic_algorithms(True)

    ds = datasets.load_dataset("imagefolder", data_dir=a.pack)
    with open(os.path.join(a.pack, "id2label.json")) as f:
        id2label = {int(k): v for k, v in json.load(f).items()}
    train = ds["train"]
    print(f"train {len(train)} rows, validation {len(ds['validation']) if 'validation' in ds else 0}, "
          f"{len(id2label)} classes, columns {train.column_names}")

    model = SmallUNet(len(id2label))
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr)
    loss_fn = nn.CrossEntropyLoss(ignore_index=IGNORE)
    g = torch.Generator().manual_seed(a.seed)
    curve = []
    step = 0
    while step < a.steps:
        order = torch.randperm(len(train), generator=g).tolist()
        for i in range(0, len(order), a.batch):
            if step == a.steps:
                break
            x, y = to_tensors(train[order[i:i + a.batch]], size)
            model.train()
            loss = loss_fn(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            curve.append(round(loss.item(), 4))
            print(f"step {step} loss {loss.item():.4f}", flush=True)
    if "validation" in ds and len(ds["validation"]):
        model.eval()
        with torch.no_grad():
            x, y = to_tensors(ds["validation"][:], size)
            logits = model(x)
            valid = y != IGNORE
            acc = (logits.argmax(1)[valid] == y[valid]).float().mean().item()
            print(f"validation loss {loss_fn(logits, y).item():.4f} pixel accuracy {acc:.4f}")
    print(json.dumps({"loss": curve}))


if __name__ == "__main__":
    main()
