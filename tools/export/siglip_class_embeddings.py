#!/usr/bin/env python3
"""SigLIP text embeddings of a vocabulary, as PanSt3R computes them, for panst3r.class_embeddings.

NOT RUN BY CI (needs `transformers`, `torch` and the google/siglip-base-patch16-224 weights).
PanSt3R's text encoder (src/panst3r/model/text_encoder.py) embeds "This is a photo of {}."
with padding="max_length", takes pooler_output and L2-normalises it; rows are written in
vocabulary order, so row i is class id i.

usage: siglip_class_embeddings.py [--vocab configs/vocab/scannetpp_top100.txt] --out class_emb.npy
"""
import argparse


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vocab", default="configs/vocab/scannetpp_top100.txt")
    ap.add_argument("--model", default="google/siglip-base-patch16-224")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    import numpy as np
    import torch
    from transformers import AutoTokenizer, SiglipTextModel

    names = [l.strip() for l in open(a.vocab) if l.strip()]
    tok = AutoTokenizer.from_pretrained(a.model)
    model = SiglipTextModel.from_pretrained(a.model).eval()
    with torch.no_grad():
        batch = tok([f"This is a photo of {n}." for n in names], padding="max_length", return_tensors="pt")
        emb = model(**batch).pooler_output
        emb = torch.nn.functional.normalize(emb, dim=-1)
    np.save(a.out, emb.numpy().astype(np.float32))
    print(f"wrote {a.out}: {tuple(emb.shape)}")


if __name__ == "__main__":
    main()
