#!/usr/bin/env python3
"""Cost of the SAM3 tracker decoder (prompt encoder + mask decoder at the real size, from
tools/export/sam3_tracker_tiny.py's exact export) per 64 prompts on CPU, under ONNX Runtime
settings: intra-op threads, the CPU memory arena, IO binding, prompt batch
(docs/performance.md). Each setting runs in its own process, so its peak RSS is its own.

    .venv-torch/bin/python tools/bench/sam3_decoder.py --graphs .cache/models/sam3_tracker_tiny/exact
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def one(graphs, threads, arena, iobind, batch, reps):
    import numpy as np
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.enable_cpu_mem_arena = arena
    enc = ort.InferenceSession(os.path.join(graphs, "vision_encoder.onnx"), so, providers=["CPUExecutionProvider"])
    dec = ort.InferenceSession(os.path.join(graphs, "prompt_encoder_mask_decoder.onnx"), so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    pixels = rng.uniform(-1, 1, (1, 3, 1008, 1008)).astype(np.float32)
    names = ["image_embeddings.0", "image_embeddings.1", "image_embeddings.2"]
    emb = dict(zip(names, enc.run(names, {"pixel_values": pixels})))
    outs = ["iou_scores", "pred_masks", "object_score_logits"]

    def feed(n):
        pts = rng.uniform(0, 1008, (1, n, 2, 2)).astype(np.float32)
        pts[:, :, 1] = 0
        lab = np.tile(np.array([1, -1], dtype=np.int64), (1, n, 1))
        return {"input_points": pts, "input_labels": lab, "input_boxes": np.zeros((1, 0, 4), np.float32), **emb}

    if iobind:
        binding = dec.io_binding()
        for k, v in emb.items():
            binding.bind_cpu_input(k, v)

    def call(n):
        f = feed(n)
        if iobind:
            for k in ("input_points", "input_labels", "input_boxes"):
                binding.bind_cpu_input(k, f[k])
            for o in outs:
                binding.bind_output(o, "cpu")
            dec.run_with_iobinding(binding)
            return binding.copy_outputs_to_cpu()
        return dec.run(outs, f)

    calls = max(1, 64 // batch)
    for _ in range(calls):
        call(batch)  # warm-up
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(calls):
            call(batch)
        times.append((time.perf_counter() - t) * 64 / (calls * batch))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 / 1024
    return {"threads": threads, "arena": arena, "iobinding": iobind, "batch": batch,
            "s_per_64": round(min(times), 2), "s_per_64_all": [round(t, 2) for t in times], "peak_rss_gib": round(peak, 2)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--graphs", required=True)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        t, ar, io, b = json.loads(a.child)
        print(json.dumps(one(a.graphs, t, ar, io, b, a.reps)))
        return
    cores = os.cpu_count()
    settings = [
        (cores, True, False, 64),
        (1, True, False, 64),
        (cores, False, False, 64),
        (cores, True, True, 64),
        (cores, True, False, 16),
        (cores, True, False, 32),
        (cores, True, False, 128),
    ]
    print(f"# {cores} cores, load average {os.getloadavg()[0]:.1f} at start", flush=True)
    for s in settings:
        r = subprocess.run([sys.executable, __file__, "--graphs", a.graphs, "--reps", str(a.reps), "--child", json.dumps(s)],
                           capture_output=True, text=True)
        print(r.stdout.strip() or r.stderr.strip()[-500:], flush=True)
    print(f"# load average {os.getloadavg()[0]:.1f} at end", flush=True)


if __name__ == "__main__":
    main()
