#!/usr/bin/env python3
"""Export PanSt3R (naver/panst3r) to the ONNX graph curate's `panst3r` stage accepts (docs/models.md, "PanSt3R").

NOT RUN BY CI. Checked by hand against the upstream code (naver/panst3r 0253909, naver/must3r 0c0d76b,
naver/dust3r 4c24a6e, naver/croco d7de070) on randomly initialised, reduced-depth v1 and v2 models in
upstream's checkpoint format; never run on the released checkpoints (no weights could be downloaded
where it was written). Run --check on your checkpoint before trusting a graph.

Needs
  * the PanSt3R code importable (`pip install -e .` of naver/panst3r, which pulls must3r, dust3r and croco;
    or the "development" layout: must3r cloned --recursive, PYTHONPATH=<must3r>:<panst3r>/src);
    upstream also imports faiss and asmk at import time (retrieval), install them even though unused;
  * torch 2.7 (upstream's README pins torch==2.7.0; other versions are refused unless --any-torch),
    transformers, onnx, onnxruntime (for --check);
  * a checkpoint PanSt3R.from_checkpoint reads ({'args': Namespace of constructor strings, 'weights': ...}),
    e.g. PanSt3R_v1_512_5ds.pth (PixelShuffle upscaler) or PanSt3R_v2_512_5ds.pth (InputMixer + LoftUp);
  * DINOv2: upstream's DinoV2Encoder calls AutoModel.from_pretrained('facebook/dinov2-large') before the
    checkpoint weights are loaded (HF cache or network needed). Offline, pass --dino-config <config.json>
    (HF Dinov2Config) to build it from the config; its weights must then come from the checkpoint
    (the export refuses if any dino_encoder.* key is missing).
  * not the cuRoPE CUDA extension: if croco's RoPE2D resolves to cuRoPE2D the export is refused (it is a
    custom autograd op, in-place on a transposed view, not traceable). Uninstall/unbuild curope.

Graph produced ("graph A"):
  in  images      f32 [1, V, 3, H, W]  RGB, (x/255 - 0.5)/0.5 (upstream ImgNorm), V crops in curate's order
  in  class_emb   f32 [C, 768]         SigLIP text embeddings (pooler_output; L2-normalised again in-graph),
                                       C dynamic; absent with --bake-classes
  out pred_logits f32 [1, Q, C]        class logits (sigmoid -> probability; label_mode sigmoid, no no-object)
  out pred_masks  f32 [1, V, Q, H/2, W/2] mask logits
  V, H, W are fixed at export (--views, --height, --width). The graph is upstream
  `PanSt3R.forward(imgs [B,N,3,H,W], true_shape [B,N,2], classes)` -> `(panout, pointmaps)` with B = 1,
  true_shape a constant [[H, W]] * V, pointmaps dropped. Ops are fp32, opset --opset (18).

View order (upstream semantics, kept as given): view 0 is the reference frame, the only view without
MUSt3R's image2_embed while the memory is built; views 0 and 1 initialise the memory together (each
cross-attends only to the other's tokens); views 2..V-1 are then added one at a time, each seeing only the
memory of the views before it; finally every view (view 0 included, now with image2_embed) is decoded
("rendered") against the full memory of all V views, and the panoptic decoder attends jointly over all V
views (one query set, one mask per view; it has no per-view embedding, so order acts only through MUSt3R).
`PanSt3R.forward` equals the demo's `forward_inference_multi_ar` with every view a keyframe (checked on
random reduced models: bit-identical for v1; for v2 once LoftUp runs per view, see 4. below).

What the export changes in upstream, at run time only (instance-level patches, undone afterwards):
  1. text encoder: `PanopticDecoder.text_encoder` takes class *names* (TextEncoder.forward: looks up or
     computes SigLIP pooler_output, divides by its L2 norm). It is replaced by a small module of ours
     taking the embeddings tensor [C, 768] and applying the same L2 normalisation; `classes` is that
     tensor. (Feeding upstream's lookup instead would iterate over the rows and fix C in the graph.)
  2. patch positions: croco's PositionGetter builds them with torch.cartesian_prod on traced sizes
     (no ONNX symbolic); every module's `position_getter` (two croco copies are imported) is replaced by
     a callable of ours returning a constant (y, x) index tensor for the fixed patch grid (same values,
     same row-major order).
  3. MUSt3R memory update: `MUSt3R.forward` asks `make_mem_mask` for a boolean mask [nimgs, Nm + nimgs*N]
     (built with torch.block_diag: no ONNX symbolic) and gathers the memory with it as `mem[:, mem_mask]`,
     which exports to a graph ONNX Runtime refuses to load (Squeeze shape-inference error). Only
     `make_mem_mask` is replaced, on the decoder instance; upstream's forward runs unchanged. The
     replacement returns a small object (not a tensor) holding the constant flat positions of the mask's
     True entries, row-major (per view: all earlier memory tokens, then the new tokens of the other views;
     a view never attends to its own tokens). It defines __torch_function__, so Tensor.__getitem__ hands
     `mem[:, obj]` to it (PyTorch's indexing routes to __torch_function__ when an index element has one;
     checked on torch 2.7.0), and it answers `mem.flatten(1, 2).index_select(1, positions)`: the values,
     order and shape of the boolean indexing. Upstream's `mem_mask is not None` branches and the reshape
     that follows are untouched; any other use of the object raises. No block_diag and no boolean index
     reach the tracer. Under the tracer nimgs, N, Nm arrive as 0-dim traced tensors, not ints; the
     replacement turns them into constants (the graph is fixed-size), while upstream's own reshape/expand
     keep them as small shape computations in the graph (harmless). Single aspect ratio only (the list
     form used by multi-aspect-ratio decoding gets upstream's own mask; never exported); MUSt3R only
     (CausalMUSt3R, the training class, uses the mask otherwise and is refused).
  4. LoftUp (v2 only): `MinMaxScaler` min-max normalises the guidance image per channel over the whole
     batch, i.e. over all V views in PanSt3R.forward, while the demo (max_bs=1) normalises each view alone.
     --loftup-norm per-view (default) runs PanopticDecoder's upscaler (upstream code, unchanged) on one
     view at a time and concatenates, as upstream's batched_map does with max_bs=1; this also bounds
     memory (LoftUp's cross-attention is [views, 4 heads, H/2*W/2, H/16*W/16] floats: ~9 GB for 15 views
     at 384x512 when batched). --loftup-norm batch keeps upstream PanSt3R.forward's batch statistics.
  5. xFormers off (must3r toggle_memory_efficient_attention(False)) so attention is plain SDPA.
Export: torch.onnx.export(..., dynamo=False) (TorchScript tracer; the dynamo exporter is not used).
Checkpoint keys: loaded by upstream with strict=False; missing / unexpected keys are printed here.

Resolution: the released checkpoints are "512" models and the demo resizes to a 512 long side
(256x192 -> 512x384 with torchvision Resize, bilinear). Export with --height 384 --width 512 to feed
crops upsampled to 512x384; the default stays 192x256 (curate's native crops).

--check: runs the exported graph with ONNX Runtime and the UNPATCHED upstream model in PyTorch on the same
inputs (--check-images: V image files in view order, resized bilinearly to HxW if needed; otherwise
uniform random images), with the class embeddings given to upstream's own fixed-vocabulary text encoder.
Reference: with --loftup-norm per-view the demo path forward_inference_multi_ar(all views keyframes,
max_bs=1), with batch PanSt3R.forward (--check-ref overrides). Prints, for the patched PyTorch graph and for
ONNX Runtime against that reference: max abs difference of pred_logits and pred_masks and the fraction of
decisions at probability 0.5 (logit sign) that flip, plus the spread of the reference logits (a check on
near-zero outputs means nothing) and the ONNX Runtime time. Expect "patched torch vs upstream" = 0 (the
replacements are exact) and, for ONNX Runtime on CPU (hand check, random reduced models, 15 real crops):
v1 ~1e-5 max abs, v2 ~1e-2 max abs with ~5e-5 of mask decisions flipped. Measured, ORT 1.31.1, ORT vs
upstream, max abs pred_logits / pred_masks (fraction of mask decisions flipped):
  v1 192x256           4.5e-6 / 9.4e-6 (1.4e-7)
  v1 384x512           1.3e-5 / 1.4e-5 (2.4e-7)
  v2 192x256 per-view  8.8e-3 / 1.6e-2 (5.2e-5; class decisions: 2 of 20000 flip)
  v2 384x512 per-view  4.3e-3 / 8.3e-3 (4.7e-5)
  v2 192x256 batch     4.3e-3 / 7.6e-3 (4.4e-5)
The v2 figure is LoftUp's own fp32 sensitivity (its Fourier features reach exp(10) ~ 2.2e4 rad per unit,
then the masked attention's sigmoid < 0.5 threshold amplifies): PyTorch fp32 differs from PyTorch fp64 by
as much.

usage:
  panst3r_to_onnx.py --checkpoint PanSt3R_v2_512_5ds.pth --out models/panst3r/panst3r.onnx \\
      [--views 15] [--height 192 --width 256] [--loftup-norm per-view|batch] \\
      [--bake-classes class_emb.npy] [--dino-config dinov2-large.json] [--check [--check-images crops/*.png]]
"""
import argparse
import contextlib
import glob
import hashlib
import os
import shutil
import sys
import tempfile
import time
import types

TORCH_PIN = "2.7"


def fail(msg):
    sys.exit(f"panst3r_to_onnx: {msg}")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="PanSt3R checkpoint (args + weights)")
    ap.add_argument("--out", required=True, help="output .onnx")
    ap.add_argument("--views", type=int, default=15, help="number of crops V (fixed in the graph)")
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--loftup-norm", choices=["per-view", "batch"], default="per-view",
                    help="LoftUp min-max normalisation: per view (as the upstream demo) or over all views "
                         "(as upstream PanSt3R.forward); v1 checkpoints have no LoftUp")
    ap.add_argument("--bake-classes", help=".npy [C,768] baked in as a constant (no class_emb input)")
    ap.add_argument("--dino-config", help="HF Dinov2Config json: build DINOv2 from it instead of downloading "
                                          "facebook/dinov2-large (weights must be in the checkpoint)")
    ap.add_argument("--opset", type=int, default=18)
    ap.add_argument("--device", default="cpu", help="torch device for tracing and the check")
    ap.add_argument("--external-data", choices=["auto", "always", "never"], default="auto",
                    help="weights in <out>_data: auto = only when the graph exceeds 2 GB")
    ap.add_argument("--any-torch", action="store_true", help=f"allow torch other than {TORCH_PIN}")
    ap.add_argument("--check", action="store_true", help="compare ONNX Runtime against upstream PyTorch")
    ap.add_argument("--check-images", nargs="+", help="V images (or one glob) in view order for --check")
    ap.add_argument("--check-class-emb", help=".npy [C,768] for --check (default: random unit rows, C=100)")
    ap.add_argument("--check-ref", choices=["auto", "demo", "forward"], default="auto",
                    help="upstream reference for --check (auto: demo for per-view, forward for batch)")
    ap.add_argument("--check-threads", type=int, default=0, help="ONNX Runtime intra-op threads (0 = default)")
    a = ap.parse_args(argv)
    if a.height % 16 or a.width % 16:
        fail("height and width must be multiples of 16 (PatchEmbedDust3R asserts it)")
    if a.width < a.height:
        fail("landscape only (width >= height): upstream transposes portrait views, curate never sends them")
    if a.views < 2:
        fail("PanSt3R needs at least 2 views (the memory starts from 2)")
    return a


# --------------------------------------------------------------------------------------------------
# upstream import and checks
# --------------------------------------------------------------------------------------------------

def import_upstream(a):
    try:
        import numpy  # noqa: F401
        import torch
    except ImportError as e:
        fail(f"needs torch and numpy: {e}")
    if not torch.__version__.startswith(TORCH_PIN + ".") and not a.any_torch:
        fail(f"torch {torch.__version__}: upstream pins torch=={TORCH_PIN}.0 (README); "
             "use it, or pass --any-torch to try anyway")
    try:
        import panst3r.model.dino as dino
        from panst3r import PanSt3R
    except ImportError as e:
        fail(f"cannot import the PanSt3R code ({e}); see the module docstring for the layout")
    if a.dino_config:
        from transformers import Dinov2Config, Dinov2Model

        cfg = Dinov2Config.from_json_file(a.dino_config)
        dino.get_dinov2_model = lambda model_path=None: Dinov2Model(cfg).eval()
    return torch, PanSt3R


def refuse_curope(model):
    """cuRoPE2D applies RoPE in place through a custom autograd op (croco models/curope/curope2d.py)."""
    bad = sorted({type(m).__module__ + "." + type(m).__name__ for m in model.modules()
                  if "curope" in type(m).__name__.lower() or "curope" in type(m).__module__.lower()})
    if bad:
        fail(f"the cuRoPE CUDA extension is active ({', '.join(bad)}): it is a custom autograd op that does not "
             "export. Uninstall the `curope` package (or remove the built croco models/curope extension) so croco "
             "falls back to its PyTorch RoPE2D, then re-run")


def load_model(a, torch, PanSt3R):
    model = PanSt3R.from_checkpoint(a.checkpoint)
    try:
        ckpt = torch.load(a.checkpoint, map_location="cpu", weights_only=False, mmap=True)
    except RuntimeError:  # legacy (non-zip) checkpoints cannot be memory-mapped
        ckpt = torch.load(a.checkpoint, map_location="cpu", weights_only=False)
    have, want = set(ckpt["weights"].keys()), set(model.state_dict().keys())
    missing, unexpected = sorted(want - have), sorted(have - want)

    def show(keys):
        return "none" if not keys else ", ".join(keys[:20]) + (f", ... ({len(keys) - 20} more)" if len(keys) > 20 else "")

    print(f"checkpoint: {len(have)} tensors; upstream loads it with strict=False, so check these:")
    print(f"  missing keys ({len(missing)}): {show(missing)}")
    print(f"  unexpected keys ({len(unexpected)}): {show(unexpected)}")
    if a.dino_config and any(k.startswith("dino_encoder.") for k in missing):
        fail("--dino-config builds DINOv2 from its config, but the checkpoint lacks dino_encoder weights")
    args = {k: getattr(ckpt["args"], k, None) for k in ("must3r_encoder", "must3r_decoder", "dino_encoder",
                                                        "panoptic_decoder")}
    for k, v in args.items():
        print(f"  args.{k} = {v}")
    del ckpt
    model = model.to(a.device).eval()
    refuse_curope(model)
    from must3r.model.decoder import MUSt3R

    if type(model.must3r_decoder) is not MUSt3R:
        fail(f"must3r_decoder is {type(model.must3r_decoder).__name__}; the export's make_mem_mask "
             "replacement is written for MUSt3R.forward only (upstream configs use MUSt3R)")
    pd = model.panoptic_decoder
    if pd.label_mode != "sigmoid":
        fail(f"label_mode={pd.label_mode!r}: pred_logits would carry a no-object column; curate expects sigmoid")
    if pd.mask_transformer.two_stage:
        print("warning: two_stage=True (query selection by top-k); not covered by the hand check", file=sys.stderr)
    return model


# --------------------------------------------------------------------------------------------------
# export-time replacements
# --------------------------------------------------------------------------------------------------

def make_replacements(torch, np):
    nn = torch.nn

    class ClassEmbeddingText(nn.Module):
        """Stands in for PanopticDecoder.text_encoder: takes the SigLIP pooler_output rows themselves and
        L2-normalises them as upstream TextEncoder.forward does."""

        def __init__(self, embed_dim):
            super().__init__()
            self.embed_dim = embed_dim

        def forward(self, class_emb):
            return class_emb / class_emb.norm(dim=-1, keepdim=True)

    class ConstantPositions:
        """croco PositionGetter without torch.cartesian_prod: (y, x) of every patch, row-major, int64."""

        def __call__(self, b, h, w, device):
            h, w = int(h), int(w)
            yx = np.stack(np.meshgrid(np.arange(h), np.arange(w), indexing="ij"), -1).reshape(1, h * w, 2)
            return torch.from_numpy(yx.astype(np.int64)).to(device).expand(b, -1, -1).clone()

    def one_view_at_a_time(upscale):
        """Runs PanopticDecoder's upscaler wrapper (transpose_to_landscape(upscaler)) on each view alone and
        concatenates, as upstream's batched_map does with max_bs=1 (the demo)."""

        def run(inputs, true_shape):
            feats, imgs = inputs
            outs = [upscale((feats[i:i + 1], imgs[i:i + 1]), true_shape[i:i + 1]) for i in range(int(feats.shape[0]))]
            fpn = [torch.cat([o[0][k] for o in outs], dim=0) for k in range(len(outs[0][0]))]
            return fpn, torch.cat([o[1] for o in outs], dim=0)

        return run

    def memory_gather_index(nimgs, n, nm):
        """Flat (row-major) positions of the True entries of upstream's mem_mask [nimgs, nm + nimgs*n]: row j
        keeps the nm earlier memory tokens and the new tokens of the other views (a view never attends to
        its own tokens)."""
        width = nm + nimgs * n
        rows = []
        for j in range(nimgs):
            own = np.arange(nm + j * n, nm + (j + 1) * n)
            rows.append(j * width + np.setdiff1d(np.arange(width), own))
        return np.concatenate(rows).astype(np.int64)

    class MemoryGather:
        """Returned by the patched make_mem_mask in place of the boolean mask. Upstream only uses the mask as
        `mem[:, mem_mask]` with mem [B, nimgs, Nm + nimgs*N, D]; since this object defines __torch_function__,
        Tensor.__getitem__ hands that indexing to it, and it answers with an index_select at constant flat
        positions: same values, same order, shape [B, nimgs*K, D]. Any other use raises."""

        def __init__(self, nimgs, n, nm, device):
            self.shape = (nimgs, nm + nimgs * n)
            self.index = torch.from_numpy(memory_gather_index(nimgs, n, nm)).to(device)

        @classmethod
        def __torch_function__(cls, func, types_, args=(), kwargs=None):
            if func is torch.Tensor.__getitem__ and not kwargs and len(args) == 2:
                t, index = args
                if (isinstance(index, tuple) and len(index) == 2 and isinstance(index[0], slice)
                        and index[0] == slice(None)
                        and isinstance(index[1], cls) and isinstance(t, torch.Tensor) and t.dim() == 4):
                    return index[1].gather(t)
            raise TypeError(f"MemoryGather stands in for MUSt3R's mem_mask in `mem[:, mem_mask]` only; got {func}"
                            " (upstream changed?)")

        def gather(self, t):
            got = tuple(int(s) for s in t.shape[1:3])  # traced 0-dim tensors under the tracer
            if got != self.shape:
                raise ValueError(f"MemoryGather built for a [{self.shape[0]}, {self.shape[1]}] mask, "
                                 f"applied to dims {got}")
            return t.flatten(1, 2).index_select(1, self.index)

    def memory_mask_as_gather(upstream_make_mem_mask):
        """MUSt3R.make_mem_mask replacement (instance attribute, called as self.make_mem_mask(nimgs, N, Nm,
        device)): a MemoryGather for one aspect ratio; upstream's own mask for the list (multi-AR) form."""

        def make_mem_mask(nimgs, N, Nm, device):
            if isinstance(nimgs, list):
                return upstream_make_mem_mask(nimgs, N, Nm, device)
            # under the tracer nimgs, N, Nm arrive as 0-dim tensors (traced shapes); the graph is fixed-size
            return MemoryGather(int(nimgs), int(N), int(Nm), device)

        return make_mem_mask

    return types.SimpleNamespace(ClassEmbeddingText=ClassEmbeddingText, ConstantPositions=ConstantPositions,
                                 one_view_at_a_time=one_view_at_a_time, MemoryGather=MemoryGather,
                                 memory_mask_as_gather=memory_mask_as_gather)


@contextlib.contextmanager
def export_patches(model, torch, np, loftup_norm):
    """Applies the replacements 1-5 of the module docstring to this model instance; undoes them on exit."""
    r = make_replacements(torch, np)
    undo = []

    def setattr_undo(obj, name, value):
        had = name in vars(obj) or name in getattr(obj, "_modules", {})
        old = getattr(obj, name) if had else None
        setattr(obj, name, value)
        undo.append((obj, name, had, old))

    pd = model.panoptic_decoder
    # 1. class embeddings in, instead of class names
    setattr_undo(pd, "text_encoder", r.ClassEmbeddingText(pd.text_encoder.embed_dim))
    # 2. patch positions without cartesian_prod
    n_pos = 0
    for m in model.modules():
        if hasattr(m, "position_getter"):
            setattr_undo(m, "position_getter", r.ConstantPositions())
            n_pos += 1
    if n_pos == 0:
        fail("no PositionGetter found in the model (upstream changed?)")
    # 3. MUSt3R memory mask -> constant-index gather; upstream's forward runs unchanged
    dec = model.must3r_decoder
    setattr_undo(dec, "make_mem_mask", r.memory_mask_as_gather(dec.make_mem_mask))
    # 4. LoftUp normalisation per view: the upscaler sees one view at a time, as in the demo
    if type(pd.upscaler).__name__ == "LoftUpUpscaler" and loftup_norm == "per-view":
        setattr_undo(pd, "_upscaler_wrapper", r.one_view_at_a_time(pd._upscaler_wrapper))
    # 5. no xFormers
    try:
        from must3r.model.blocks import attention

        was = attention.is_memory_efficient_attention_enabled()
        attention.toggle_memory_efficient_attention(False)
    except ImportError:
        attention, was = None, False
    try:
        yield
    finally:
        if attention is not None:
            attention.toggle_memory_efficient_attention(was)
        for obj, name, had, old in reversed(undo):
            if had:
                setattr(obj, name, old)
            else:
                delattr(obj, name)


def graph_module(torch, model, views, height, width, baked):
    class PanSt3RGraph(torch.nn.Module):
        """images [1,V,3,H,W] (+ class_emb [C,768]) -> pred_logits [1,Q,C], pred_masks [1,V,Q,H/2,W/2]."""

        def __init__(self):
            super().__init__()
            self.panst3r = model
            if baked is not None:
                self.register_buffer("class_emb_const", baked)

        def forward(self, images, class_emb=None):
            if baked is not None:
                class_emb = self.class_emb_const
            true_shape = torch.tensor([[[height, width]] * views], device=images.device)
            panout, _pointmaps = self.panst3r(images, true_shape, class_emb)
            return panout["pred_logits"], panout["pred_masks"]

    return PanSt3RGraph().eval()


def md5(path):
    h = hashlib.md5()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 24), b""):
            h.update(chunk)
    return h.hexdigest()


def export(a, torch, np, model, baked):
    import onnx

    module = graph_module(torch, model, a.views, a.height, a.width, baked)
    images = torch.zeros(1, a.views, 3, a.height, a.width, device=a.device)
    emb = baked if baked is not None else torch.nn.functional.normalize(
        torch.randn(100, 768, device=a.device), dim=-1)
    args = (images,) if baked is not None else (images, emb)
    names = ["images"] + ([] if baked is not None else ["class_emb"])
    dyn = None if baked is not None else {"class_emb": {0: "classes"}, "pred_logits": {2: "classes"}}
    out_dir = os.path.dirname(os.path.abspath(a.out))
    os.makedirs(out_dir, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="panst3r_onnx_", dir=out_dir)
    try:
        raw = os.path.join(tmp, "raw.onnx")
        t = time.time()
        import warnings

        # the tracer warns wherever a shape becomes a constant: intended, the graph is for fixed V, H, W
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        with torch.no_grad(), export_patches(model, torch, np, a.loftup_norm):
            torch.onnx.export(module, args, raw, input_names=names, output_names=["pred_logits", "pred_masks"],
                              dynamic_axes=dyn, opset_version=a.opset, do_constant_folding=True, dynamo=False)
        print(f"traced and exported in {time.time() - t:.1f} s")
        m = onnx.load(raw, load_external_data=True)
        pd = model.panoptic_decoder
        meta = {
            "panst3r.checkpoint": os.path.basename(a.checkpoint),
            "panst3r.checkpoint_md5": md5(a.checkpoint),
            "panst3r.views": str(a.views),
            "panst3r.input_hw": f"{a.height}x{a.width}",
            "panst3r.normalization": "RGB (x/255-0.5)/0.5",
            "panst3r.label_mode": pd.label_mode,
            "panst3r.num_queries": str(pd.mask_transformer.num_queries),
            "panst3r.upscaler": type(pd.upscaler).__name__,
            "panst3r.loftup_norm": a.loftup_norm if type(pd.upscaler).__name__ == "LoftUpUpscaler" else "n/a",
            "panst3r.class_emb": "baked" if baked is not None else "input",
            "panst3r.view_order": "view 0 = reference; memory: views 0+1, then 2..V-1 one at a time",
            "exporter": f"tools/export/panst3r_to_onnx.py torch {torch.__version__} dynamo=False opset {a.opset}",
        }
        for k, v in meta.items():
            p = m.metadata_props.add()
            p.key, p.value = k, v
        size = sum(t.ByteSize() for t in m.graph.initializer)
        external = a.external_data == "always" or (a.external_data == "auto" and size > 1_900_000_000)
        data_name = os.path.basename(a.out) + "_data"
        for stale in (a.out, os.path.join(out_dir, data_name)):
            if os.path.exists(stale):
                os.remove(stale)
        if external:
            onnx.save(m, a.out, save_as_external_data=True, all_tensors_to_one_file=True, location=data_name,
                      size_threshold=1024)
        else:
            onnx.save(m, a.out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {a.out}" + (f" (+ {data_name})" if external else "") + f": {size / 1e6:.1f} MB of weights")
    return module


# --------------------------------------------------------------------------------------------------
# --check
# --------------------------------------------------------------------------------------------------

def check_inputs(a, torch, np):
    if a.check_images:
        files = a.check_images
        if len(files) == 1 and any(c in files[0] for c in "*?["):
            files = sorted(glob.glob(files[0]))
        if len(files) != a.views:
            fail(f"--check-images: {len(files)} files for {a.views} views")
        from PIL import Image

        x = np.stack([np.asarray(Image.open(f).convert("RGB"), dtype=np.float32) for f in files])
        x = torch.from_numpy((x / 255.0 - 0.5) / 0.5).permute(0, 3, 1, 2).contiguous()
        if tuple(x.shape[-2:]) != (a.height, a.width):
            print(f"check: resizing {tuple(x.shape[-2:])} -> {(a.height, a.width)} (bilinear, half-pixel)")
            x = torch.nn.functional.interpolate(x, size=(a.height, a.width), mode="bilinear", align_corners=False)
        x = x[None]
    else:
        g = torch.Generator().manual_seed(0)
        x = torch.rand(1, a.views, 3, a.height, a.width, generator=g) * 2 - 1
    if a.bake_classes:
        emb = torch.from_numpy(np.load(a.bake_classes)).float()
    elif a.check_class_emb:
        emb = torch.from_numpy(np.load(a.check_class_emb)).float()
    else:
        g = torch.Generator().manual_seed(1)
        emb = torch.nn.functional.normalize(torch.randn(100, 768, generator=g), dim=-1)
    return x, emb


def upstream_reference(model, torch, x, emb, how):
    """The unpatched upstream model; class embeddings go through its own fixed-vocabulary text encoder."""
    names = [f"class_{i}" for i in range(emb.shape[0])]
    te = model.panoptic_decoder.text_encoder
    old = getattr(te, "class_embeddings", None)
    te.class_embeddings = {n: e for n, e in zip(names, emb)}
    try:
        with torch.no_grad():
            V, H, W = x.shape[1], x.shape[3], x.shape[4]
            if how == "demo":
                true_shape = torch.tensor([[H, W]] * V, device=x.device)
                _, pan = model.forward_inference_multi_ar([x[0, i] for i in range(V)], true_shape, names,
                                                          num_keyframes=V, max_bs=1, outdevice=x.device)
                return pan["pred_logits"], torch.cat(list(pan["pred_masks"]), 0)[None]
            true_shape = torch.tensor([[[H, W]] * V], device=x.device)
            pan, _ = model(x, true_shape, names)
            return pan["pred_logits"], pan["pred_masks"]
    finally:
        if old is None:
            del te.class_embeddings
        else:
            te.class_embeddings = old


def report(label, ref, got, np):
    for name, r, g in zip(("pred_logits", "pred_masks"), ref, got):
        r, g = np.asarray(r, dtype=np.float32), np.asarray(g, dtype=np.float32)
        if r.shape != g.shape:
            print(f"  {label} {name}: SHAPE MISMATCH {g.shape} vs reference {r.shape}")
            continue
        d = np.abs(r - g)
        flips = float(np.mean((r > 0) != (g > 0)))
        print(f"  {label} {name}: max abs diff {d.max():.3g}, mean {d.mean():.3g}, "
              f"p=0.5 decisions flipped {flips:.3g} ({int(round(flips * r.size))} of {r.size})")


def run_check(a, torch, np, model, module):
    import onnxruntime as ort

    x, emb = check_inputs(a, torch, np)
    x, emb = x.to(a.device), emb.to(a.device)
    how = a.check_ref if a.check_ref != "auto" else ("forward" if a.loftup_norm == "batch" else "demo")
    t = time.time()
    ref = [t_.cpu().numpy() for t_ in upstream_reference(model, torch, x, emb, how)]
    print(f"check: upstream reference ({how}) in {time.time() - t:.1f} s")
    lg, mk = ref
    print(f"  reference spread: pred_logits std {lg.std():.3g} range [{lg.min():.3g}, {lg.max():.3g}]; "
          f"pred_masks std {mk.std():.3g} range [{mk.min():.3g}, {mk.max():.3g}], "
          f"|logit| < 0.05 for {float(np.mean(np.abs(mk) < 0.05)):.3g} of mask logits")
    with torch.no_grad(), export_patches(model, torch, np, a.loftup_norm):
        patched = [t_.cpu().numpy() for t_ in module(*((x,) if a.bake_classes else (x, emb)))]
    report("patched torch vs upstream", ref, patched, np)
    so = ort.SessionOptions()
    if a.check_threads:
        so.intra_op_num_threads = a.check_threads
    t = time.time()
    sess = ort.InferenceSession(a.out, so, providers=["CPUExecutionProvider"])
    t_load = time.time() - t
    feeds = {"images": x.cpu().numpy()}
    if not a.bake_classes:
        feeds["class_emb"] = emb.cpu().numpy()
    t = time.time()
    got = sess.run(["pred_logits", "pred_masks"], feeds)
    t_run = time.time() - t
    print(f"check: onnxruntime {ort.__version__} CPU: session {t_load:.1f} s, run {t_run:.1f} s")
    report("onnxruntime vs upstream", ref, got, np)
    report("onnxruntime vs patched torch", patched, got, np)


def main(argv=None):
    a = parse_args(argv)
    torch, PanSt3R = import_upstream(a)
    import numpy as np

    model = load_model(a, torch, PanSt3R)
    baked = torch.from_numpy(np.load(a.bake_classes)).float().to(a.device) if a.bake_classes else None
    if baked is not None and (baked.ndim != 2 or baked.shape[1] != model.panoptic_decoder.text_encoder.embed_dim):
        fail(f"--bake-classes: shape {tuple(baked.shape)}, expected [C, "
             f"{model.panoptic_decoder.text_encoder.embed_dim}]")
    module = export(a, torch, np, model, baked)
    if a.check:
        run_check(a, torch, np, model, module)


if __name__ == "__main__":
    main()
