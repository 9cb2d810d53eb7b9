#!/usr/bin/env bash
# End-to-end demo on the shipped fixtures: every stage this build has, then status.
set -euo pipefail
out=${1:-out/demo}
bin=./target/release/curate
rm -rf "$out"
"$bin" datasets --input fixtures/synth
"$bin" project --explain
"$bin" run --input fixtures/synth --out "$out" --config configs/fixtures.toml
"$bin" status --out "$out"
"$bin" eval --out "$out" --gt fixtures/synth --dataset synth --stage raw
"$bin" eval --out "$out" --gt fixtures/synth --dataset synth --stage matched
python_bin=${CURATE_PYTHON:-.venv/bin/python}
"$python_bin" examples/load_labels.py "$out/labels"
echo "demo artifacts in $out"
