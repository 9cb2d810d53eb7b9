#!/usr/bin/env bash
# Runs the Rust bench and the OpenCV baseline back to back, at default threads and at one,
# so that both figures come from the same machine in the same run.
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${CURATE_PYTHON:-.venv/bin/python}
for threads in default 1; do
  if [ "$threads" = 1 ]; then export RAYON_NUM_THREADS=1; else unset RAYON_NUM_THREADS; fi
  echo "== curate projection, threads=$threads"
  cargo bench -q -p projection --bench remap -- --warm-up-time 1 --measurement-time 4 2>/dev/null \
    | grep -E "^paper|time:" | paste - - | awk '{print $1, $5, $6}'
done
unset RAYON_NUM_THREADS
echo "== OpenCV"
"$py" projection/benches/opencv_remap.py fixtures/images/real_indoor_pano_1024x512.png
