#!/usr/bin/env python3
"""Python onnxruntime on the same fixture graphs and inputs as benches/ort_calls.rs.

Prints the median milliseconds per call.
"""
import os
import statistics
import time

import numpy as np
import onnxruntime as ort

ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "fixtures", "models")


def pattern(n, phase):
    return np.sin(np.arange(n, dtype=np.float32) * np.float32(0.001) + np.float32(phase)).astype(np.float32)


def timeit(fn, n=20):
    fn()
    t = []
    for _ in range(n):
        s = time.perf_counter()
        fn()
        t.append((time.perf_counter() - s) * 1e3)
    return statistics.median(t)


def main():
    dec = ort.InferenceSession(os.path.join(ROOT, "sam3/prompt_encoder_mask_decoder.onnx"), providers=["CPUExecutionProvider"])
    p = 64
    pts = np.array([[((i % 8) + 0.5) * 126.0, ((i // 8) + 0.5) * 126.0, 0.0, 0.0] for i in range(p)], np.float32).reshape(1, p, 2, 2)
    feeds = {
        "input_points": pts,
        "input_labels": np.tile(np.array([1, -1], np.int64), (1, p, 1)),
        "input_boxes": np.zeros((1, 0, 4), np.float32),
        "image_embeddings.0": pattern(32 * 288 * 288, 0.0).reshape(1, 32, 288, 288),
        "image_embeddings.1": pattern(64 * 144 * 144, 0.5).reshape(1, 64, 144, 144),
        "image_embeddings.2": pattern(256 * 72 * 72, 1.0).reshape(1, 256, 72, 72),
    }
    d = timeit(lambda: dec.run(None, feeds))
    pan = ort.InferenceSession(os.path.join(ROOT, "panst3r/panst3r.onnx"), providers=["CPUExecutionProvider"])
    pf = {"images": pattern(15 * 3 * 192 * 256, 0.25).reshape(1, 15, 3, 192, 256), "class_emb": pattern(100 * 768, 2.0).reshape(100, 768)}
    q = timeit(lambda: pan.run(None, pf))
    print(f"python onnxruntime {ort.__version__}: sam3_decoder_64_prompts {d:.2f} ms, panst3r_15_views {q:.2f} ms")


if __name__ == "__main__":
    main()
