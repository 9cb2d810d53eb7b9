#!/usr/bin/env python3
"""A tiny random SAM3 tracker (transformers' Sam3TrackerModel) exported in the
onnx-community/sam3-tracker-ONNX split, for `make test-models` (docs/models.md).

The architecture is the real one: the vision encoder at the real 1008 input and patch 14
(72x72 tokens, FPN neck, conv_s0/conv_s1 and the no-memory embedding as
`get_image_embeddings` applies them), the prompt encoder and mask decoder at their real
sizes (hidden 256, MLP 2048); only the ViT trunk is shrunk (width 64, 2 layers). Weights
are random (seeded), nothing is downloaded.

Written into --out (outside git):
  hf/                                    the model (save_pretrained), the reference
  vision_encoder.onnx                    pixel_values -> image_embeddings.0/1/2
  exact/prompt_encoder_mask_decoder.onnx box tokens reshaped to [B,P,-1,C] before the
                                         Concat: exact for empty input_boxes [B,0,4]
  flawed/prompt_encoder_mask_decoder.onnx the straight Concat of point and box tokens (the
                                         empty-box flaw: ONNX Runtime sizes the Concat from
                                         the empty input's other dims, uninitialised tokens)
  gain/prompt_encoder_mask_decoder.onnx  exact, with pred_masks x MASK_GAIN and
                                         iou_scores ** IOU_POWER so that random masks pass
                                         the generator's thresholds
  {exact,flawed,gain}/vision_encoder.onnx hard links (or copies) of the encoder, so each
                                         directory is a pair
  manifest.json                          what was built, with versions

Each decoder is checked against the model in PyTorch for one prompt on a random image.
"""

import argparse
import json
import os
import shutil
import sys

import numpy as np
import torch
from torch import nn

import onnx
import onnxruntime as ort
import transformers
from transformers import Sam3TrackerConfig, Sam3TrackerModel

SEED = 1234
MASK_GAIN = 12000.0
IOU_POWER = 0.05


def tiny_config():
    """Real prompt encoder / mask decoder, real input size; a 64-wide 2-layer ViT trunk."""
    vision = {
        "model_type": "sam3_vision_model",
        "backbone_config": {
            "model_type": "sam3_vit_model",
            "hidden_size": 64,
            "intermediate_size": 256,
            "num_hidden_layers": 2,
            "num_attention_heads": 2,
            "image_size": 1008,
            "patch_size": 14,
            "window_size": 24,
            "global_attn_indexes": [1],
        },
        "fpn_hidden_size": 256,
        "backbone_feature_sizes": [[288, 288], [144, 144], [72, 72]],
    }
    return Sam3TrackerConfig(vision_config=vision)


class VisionEncoder(nn.Module):
    """pixel_values -> the three embeddings, as `get_image_embeddings` returns them."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, pixel_values):
        e = self.model.get_image_embeddings(pixel_values)
        return e[0], e[1], e[2]


class PromptDecoder(nn.Module):
    """Points, labels, boxes and the embeddings -> iou_scores, pred_masks,
    object_score_logits, through the model's own prompt encoder and mask decoder
    (multimask output)."""

    def __init__(self, model, flawed, mask_gain=1.0, iou_power=1.0):
        super().__init__()
        self.model = model
        self.flawed = flawed
        self.mask_gain = mask_gain
        self.iou_power = iou_power

    def forward(self, input_points, input_labels, input_boxes, emb0, emb1, emb2):
        m = self.model
        pe = m.prompt_encoder
        points = pe._embed_points(input_points, input_labels, pad=False)
        boxes = pe._embed_boxes(input_boxes)  # [B, nb, 3, C]
        if not self.flawed:
            # One box per prompt, or none: [B,P,-1,C] makes an empty box list [B,P,0,C].
            boxes = boxes.reshape(points.shape[0], points.shape[1], -1, points.shape[3])
        sparse = torch.cat([points, boxes], dim=2)
        b = emb2.shape[0]
        dense = pe.no_mask_embed.weight.reshape(1, -1, 1, 1).expand(b, -1, emb2.shape[2], emb2.shape[3])
        pos = m.get_image_wide_positional_embeddings().repeat(b, 1, 1, 1)
        masks, iou, _, obj = m.mask_decoder(
            image_embeddings=emb2,
            image_positional_embeddings=pos,
            sparse_prompt_embeddings=sparse,
            dense_prompt_embeddings=dense,
            multimask_output=True,
            high_resolution_features=[emb0, emb1],
        )
        if self.mask_gain != 1.0:
            masks = masks * self.mask_gain
        if self.iou_power != 1.0:
            iou = iou.clamp(min=1e-6) ** self.iou_power
        return iou, masks, obj


def reference(model, embeddings, point, mask_gain=1.0, iou_power=1.0):
    """Hugging Face's own no-box path for one point prompt (it pads the (0,0)/-1 point
    itself): iou [3], masks [3,288,288], object [1]."""
    with torch.no_grad():
        out = model(
            image_embeddings=[torch.as_tensor(e) for e in embeddings],
            input_points=torch.tensor([[[point]]], dtype=torch.float32),
            input_labels=torch.tensor([[[1]]], dtype=torch.int64),
            multimask_output=True,
        )
    iou = out.iou_scores[0, 0].clamp(min=1e-6) ** iou_power if iou_power != 1.0 else out.iou_scores[0, 0]
    return iou.numpy(), (out.pred_masks[0, 0] * mask_gain).numpy(), out.object_score_logits[0, 0].numpy()


def export(module, args, path, input_names, output_names, dynamic_axes):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.onnx.export(
        module,
        args,
        path,
        input_names=input_names,
        output_names=output_names,
        dynamic_axes=dynamic_axes,
        opset_version=17,
        do_constant_folding=True,
        dynamo=False,
    )
    onnx.checker.check_model(path)


def decoder_call(sess, embeddings, points):
    n = len(points)
    coords = np.array([[[p, [0.0, 0.0]] for p in points]], dtype=np.float32)
    labels = np.array([[[1, -1]] * n], dtype=np.int64)
    feed = {
        "input_points": coords,
        "input_labels": labels,
        "input_boxes": np.zeros((1, 0, 4), dtype=np.float32),
        "image_embeddings.0": embeddings[0],
        "image_embeddings.1": embeddings[1],
        "image_embeddings.2": embeddings[2],
    }
    return sess.run(["iou_scores", "pred_masks", "object_score_logits"], feed)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = a.out
    if os.path.isdir(out):
        shutil.rmtree(out)
    os.makedirs(out)
    torch.manual_seed(SEED)
    model = Sam3TrackerModel(tiny_config()).eval()
    # Random weights, but a no-memory embedding that is not zero, so that leaving it out
    # of image_embeddings.2 would show.
    with torch.no_grad():
        model.no_memory_embedding.normal_(0.0, 0.02)
    model.save_pretrained(os.path.join(out, "hf"))

    pixels = torch.rand(1, 3, 1008, 1008) * 2 - 1
    enc_path = os.path.join(out, "vision_encoder.onnx")
    emb_names = ["image_embeddings.0", "image_embeddings.1", "image_embeddings.2"]
    export(
        VisionEncoder(model),
        (pixels,),
        enc_path,
        ["pixel_values"],
        emb_names,
        {"pixel_values": {0: "batch_size"}, **{n: {0: "batch_size", 2: f"height_{i}", 3: f"width_{i}"} for i, n in enumerate(emb_names)}},
    )
    with torch.no_grad():
        embeddings = [e.numpy() for e in model.get_image_embeddings(pixels)]
    # The encoder against the model, no-memory embedding included (the exporter folds that
    # add into the last conv's bias, so the graph does not show it).
    enc = ort.InferenceSession(enc_path, providers=["CPUExecutionProvider"])
    onnx_emb = enc.run(emb_names, {"pixel_values": pixels.numpy()})
    enc_diffs = [float(np.max(np.abs(o - e))) for o, e in zip(onnx_emb, embeddings)]
    no_mem = float(model.no_memory_embedding.abs().max())
    print(f"encoder: vs HF {enc_diffs}; no-memory embedding up to {no_mem}", file=sys.stderr)
    if max(enc_diffs) > 1e-4 or enc_diffs[2] > no_mem / 10:
        sys.exit("the ONNX encoder does not match the PyTorch model")

    # Traced with one box per prompt (eager torch cannot Concat an empty box list); the
    # prompt, point and box axes are dynamic.
    dummy = (
        torch.tensor([[[[500.0, 400.0], [0.0, 0.0]], [[100.0, 900.0], [0.0, 0.0]]]]),
        torch.tensor([[[1, -1], [1, -1]]], dtype=torch.int64),
        torch.tensor([[[10.0, 10.0, 300.0, 300.0], [50.0, 60.0, 700.0, 800.0]]]),
        *[torch.as_tensor(e) for e in embeddings],
    )
    dyn = {
        "input_points": {0: "batch_size", 1: "point_batch_size", 2: "num_points"},
        "input_labels": {0: "batch_size", 1: "point_batch_size", 2: "num_points"},
        "input_boxes": {0: "batch_size", 1: "num_boxes"},
        **{n: {0: "batch_size", 2: f"height_{i}", 3: f"width_{i}"} for i, n in enumerate(emb_names)},
        "iou_scores": {0: "batch_size", 1: "point_batch_size"},
        "pred_masks": {0: "batch_size", 1: "point_batch_size", 3: "mask_height", 4: "mask_width"},
        "object_score_logits": {0: "batch_size", 1: "point_batch_size"},
    }
    variants = {
        "exact": PromptDecoder(model, flawed=False),
        "flawed": PromptDecoder(model, flawed=True),
        "gain": PromptDecoder(model, flawed=False, mask_gain=MASK_GAIN, iou_power=IOU_POWER),
    }
    inputs = ["input_points", "input_labels", "input_boxes", *emb_names]
    outputs = ["iou_scores", "pred_masks", "object_score_logits"]
    checks = {}
    point = [500.0, 400.0]
    for name, module in variants.items():
        d = os.path.join(out, name)
        export(module.eval(), dummy, os.path.join(d, "prompt_encoder_mask_decoder.onnx"), inputs, outputs, dyn)
        try:
            os.link(enc_path, os.path.join(d, "vision_encoder.onnx"))
        except OSError:
            shutil.copy(enc_path, os.path.join(d, "vision_encoder.onnx"))
        sess = ort.InferenceSession(os.path.join(d, "prompt_encoder_mask_decoder.onnx"), providers=["CPUExecutionProvider"])
        ref = reference(model, embeddings, point, module.mask_gain, module.iou_power)
        one = decoder_call(sess, embeddings, [point])
        decoder_call(sess, embeddings, [[100.0, 100.0]] * 5)
        again = decoder_call(sess, embeddings, [point, [700.0, 200.0], [300.0, 800.0]])
        diffs = [float(np.max(np.abs(o[0, 0] - r))) for o, r in zip(one, ref)]
        repeat = [float(np.max(np.abs(o[0, 0] - g[0, 0]))) for o, g in zip(one, again)]
        checks[name] = {"max_abs_diff_vs_hf": diffs, "max_abs_diff_one_vs_three_prompts": repeat}
        print(f"{name}: vs HF {diffs}, one prompt vs three {repeat}", file=sys.stderr)
        ok = max(diffs) < 1e-3 * max(1.0, float(np.abs(ref[1]).max())) and max(repeat) < 1e-3 * max(1.0, float(np.abs(ref[1]).max()))
        if name != "flawed" and not ok:
            sys.exit(f"{name}: the ONNX decoder does not match the PyTorch model")
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(
            {
                "seed": SEED,
                "mask_gain": MASK_GAIN,
                "iou_power": IOU_POWER,
                "torch": torch.__version__,
                "transformers": transformers.__version__,
                "onnx": onnx.__version__,
                "onnxruntime": ort.__version__,
                "encoder_max_abs_diff_vs_hf": enc_diffs,
                "no_memory_embedding_max_abs": no_mem,
                "checks": checks,
            },
            f,
            indent=1,
        )


if __name__ == "__main__":
    main()
