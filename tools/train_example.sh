#!/usr/bin/env bash
# `make train-example`: the fixtures through the pipeline (fixture models, no verifier), a
# Hugging Face pack of the result, and examples/train_hf.py training on it for 20 steps.
set -euo pipefail
out=${1:-out/train-example}
py=${TRAIN_PYTHON:-.venv-train/bin/python}
bin=${CURATE_BIN:-target/release/curate}
rm -rf "$out"
"$bin" run --input fixtures/synth --out "$out/work" --config configs/fixtures.toml \
  --set verify.enabled=false --quiet
"$bin" pack --out "$out/work" --to "$out/pack" --format hf --val-fraction 0.2
HF_HUB_OFFLINE=1 HF_DATASETS_CACHE="$out/hf-cache" "$py" examples/train_hf.py "$out/pack" --steps 20
