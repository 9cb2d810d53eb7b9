#!/usr/bin/env python3
"""Export PanSt3R to the ONNX contract curate's `panst3r` stage accepts (SPEC section 4).

NOT RUN BY CI. This needs the PanSt3R code (github.com/naver/panst3r, with must3r, dust3r
and croco importable), a checkpoint (PanSt3R_v1_512_5ds.pth or PanSt3R_v2_512_5ds.pth),
PyTorch and a GPU or a lot of patience. It was written from the steps in
reference/panst3r-onnx.md and has not been run in this repository's environment (no
weights can be downloaded here); validate its output against PyTorch on a few scenes
before trusting it (see --check).

Contract produced ("graph A"):
  in  images     f32 [1, V, 3, 192, 256]   RGB, (x/255 - 0.5)/0.5, V = number of crops (15)
  in  class_emb  f32 [C, 768]              SigLIP text embeddings (unless --bake-classes)
  out pred_logits f32 [1, Q, C]            class logits (sigmoid -> probability)
  out pred_masks  f32 [1, V, Q, 96, 128]   mask logits at half resolution

Steps (reference/panst3r-onnx.md §3):
  1. no cuRoPE: croco's pure-PyTorch RoPE2D is used (fixed shapes under tracing);
  2. xFormers off: must3r's toggle_memory_efficient_attention(False) -> SDPA;
  3. the MUSt3R memory loop unrolls for fixed V (2 + (V-2) update steps, then V renders);
  4. the in-place attention-mask fix in MaskTransformer becomes a functional expression;
  5. LoftUp's per-batch MinMax normalisation is run per view (max_bs=1 semantics);
  6. true_shape is a constant [[192, 256]] * V inside the graph (landscape only);
  7. the single-aspect-ratio PanSt3R.forward is exported (no nested tensors);
  8. class embeddings come in as an input (or are baked in as a constant);
  9. weights > 2 GB go to ONNX external data (panst3r.onnx + panst3r.onnx_data).

usage:
  panst3r_to_onnx.py --checkpoint PanSt3R_v2_512_5ds.pth --out models/panst3r/panst3r.onnx \
      [--views 15] [--height 192 --width 256] [--bake-classes class_emb.npy] [--check]
"""
import argparse
import os
import sys


def patch_model(model, torch):
    """Applies the export-time rewrites of steps 2, 4 and 5."""
    try:
        from must3r.model.blocks.attention import toggle_memory_efficient_attention

        toggle_memory_efficient_attention(False)
    except ImportError:
        print("warning: must3r attention toggle not found; make sure xFormers is not used", file=sys.stderr)
    decoder = getattr(model, "panoptic_decoder", None)
    mt = getattr(decoder, "mask_transformer", None) or getattr(decoder, "transformer", None)
    if mt is not None and hasattr(mt, "_fix_attn_mask"):
        mt._fix_attn_mask = lambda m: m & ~m.all(-1, keepdim=True)
    return model


class Graph:
    """PanSt3R.forward for a fixed number of views with constant true_shape."""

    def __init__(self, torch, model, views, height, width, baked):
        self.torch, self.model, self.views = torch, model, views
        self.shape = torch.tensor([[height, width]] * views)
        self.baked = baked

    def module(self):
        torch, outer = self.torch, self

        class M(torch.nn.Module):
            def __init__(self):
                super().__init__()
                self.inner = outer.model
                if outer.baked is not None:
                    self.register_buffer("class_emb_const", outer.baked)

            def forward(self, images, class_emb=None):
                emb = self.class_emb_const if outer.baked is not None else class_emb
                views = [images[:, v] for v in range(outer.views)]
                true_shape = [outer.shape[v : v + 1] for v in range(outer.views)]
                out = self.inner(views, true_shape=true_shape, class_embeddings=emb)
                return out["pred_logits"], out["pred_masks"]

        return M()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--views", type=int, default=15)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--bake-classes", help=".npy [C,768] to bake in as a constant (no class_emb input)")
    ap.add_argument("--opset", type=int, default=18)
    ap.add_argument("--check", action="store_true", help="compare ONNX Runtime against PyTorch on random input")
    a = ap.parse_args()
    try:
        import numpy as np
        import torch
        from panst3r import PanSt3R
    except ImportError as e:
        sys.exit(f"needs torch, numpy and the PanSt3R code on PYTHONPATH: {e}")
    if a.height % 16 or a.width % 16:
        sys.exit("height and width must be multiples of 16 (patch size)")
    model = PanSt3R.from_checkpoint(a.checkpoint).eval()
    model = patch_model(model, torch)
    baked = torch.from_numpy(np.load(a.bake_classes)).float() if a.bake_classes else None
    module = Graph(torch, model, a.views, a.height, a.width, baked).module().eval()
    images = torch.zeros(1, a.views, 3, a.height, a.width)
    emb = baked if baked is not None else torch.nn.functional.normalize(torch.randn(100, 768), dim=-1)
    args = (images,) if baked is not None else (images, emb)
    names = ["images"] + ([] if baked is not None else ["class_emb"])
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with torch.no_grad():
        torch.onnx.export(
            module, args, a.out, input_names=names, output_names=["pred_logits", "pred_masks"],
            dynamic_axes={"class_emb": {0: "classes"}, "pred_logits": {2: "classes"}} if baked is None else None,
            opset_version=a.opset, do_constant_folding=True,
        )
    import onnx

    m = onnx.load(a.out, load_external_data=True)
    onnx.save(m, a.out, save_as_external_data=True, all_tensors_to_one_file=True,
              location=os.path.basename(a.out) + "_data", size_threshold=1024)
    print(f"wrote {a.out}")
    if a.check:
        import onnxruntime as ort

        x = torch.rand(1, a.views, 3, a.height, a.width) * 2 - 1
        with torch.no_grad():
            ref = [t.numpy() for t in module(*((x,) if baked is not None else (x, emb)))]
        feeds = {"images": x.numpy()} | ({} if baked is not None else {"class_emb": emb.numpy()})
        got = ort.InferenceSession(a.out).run(None, feeds)
        for name, r, g in zip(["pred_logits", "pred_masks"], ref, got):
            print(f"{name}: max abs diff {float(np.abs(r - g).max()):.4g} (shape {g.shape})")


if __name__ == "__main__":
    main()
