#!/usr/bin/env bash
# Rust (ort) and Python (onnxruntime) calling the same fixture graphs with the same inputs,
# back to back on one machine; prints both and the ratio.
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${CURATE_PYTHON:-.venv/bin/python}
rust=$(cargo bench -q -p curate --bench ort_calls -- --warm-up-time 1 --measurement-time 5 2>/dev/null | grep -E "^ort_call|time:" | paste - - | awk '{print $1, $5, $6}')
echo "$rust"
python=$("$py" curate/benches/ort_python.py)
echo "$python"
to_ms() { case "$2" in ms) echo "$1";; µs|us) awk "BEGIN{print $1/1000}";; s) awk "BEGIN{print $1*1000}";; esac; }
for name in sam3_decoder_64_prompts panst3r_15_views; do
  r=$(echo "$rust" | awk -v n="ort_call/$name" '$1==n {print $2, $3}')
  r_ms=$(to_ms $r)
  p_ms=$(echo "$python" | sed -E "s/.*$name ([0-9.]+) ms.*/\1/")
  awk -v n="$name" -v r="$r_ms" -v p="$p_ms" 'BEGIN{printf "%s: rust %.2f ms, python %.2f ms, rust/python %.2f\n", n, r, p, r/p}'
done
